"""ATCEnv: specs on every backend, reproducibility, the slot layout, resets, TorchRL tooling."""

import pickle
import time
from functools import partial

import pytest
import torch
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import EnvBase, ObservationNorm, ParallelEnv, RewardSum, SerialEnv, TransformedEnv, VecNormV2
from torchrl.envs.utils import check_env_specs

from torchrl_atc.bridge import RemoteError, ServerUnavailable
from torchrl_atc.envs import ATCEnv
from torchrl_atc.keys import EVENT_VALUES, EVENTS, GROUP, LOCAL_FEATURES, MASK, REWARD_TERM_VALUES, REWARD_TERMS, SPEED_UP
from torchrl_atc.sim.slots import SlotsExhaustedError

A = GROUP


def _env(day, **kw):
    kw.setdefault("split", "test")
    kw.setdefault("backend", "inproc")
    return ATCEnv(day, **kw)


@pytest.fixture
def make_env(synthetic_day):
    """ATCEnv over the synthetic day: test split and in-process unless told otherwise."""
    return partial(_env, synthetic_day)


@pytest.fixture
def spawn_env(synthetic_day):
    """An env factory that worker processes (spawn start method) can unpickle."""
    return partial(ATCEnv, synthetic_day, split="test", backend="spawn")


@pytest.mark.parametrize("backend", ["inproc", "spawn", "connect"])
def test_specs_hold_on_every_backend(backend, request, make_env):
    url = request.getfixturevalue("standalone_server")()[0] if backend == "connect" else None
    env = make_env(backend=backend, url=url, num_scenarios=2)
    try:
        check_env_specs(env)
        td = env.reset()
        assert td[A, "local"].shape[-1] == len(LOCAL_FEATURES) and env.layout["source"].endswith("crossing.dat")
        assert env.full_done_spec[A, "done"].shape == (2, env.n_slots, 1)
    finally:
        env.close()


def _rollout(env, steps=60, seed=5):
    env.set_seed(seed)
    torch.manual_seed(0)
    return env.rollout(steps, break_when_any_done=False)


def test_same_seed_gives_bit_identical_rollouts_inproc_and_spawn(make_env):
    inproc, spawn = make_env(num_scenarios=2), make_env(backend="spawn", num_scenarios=2)
    try:
        a, b = _rollout(inproc), _rollout(spawn)
        assert (a == b).all()
        c = _rollout(inproc, seed=6)
        assert not torch.equal(a["scenario"], c["scenario"])  # another seed draws other scenarios
    finally:
        inproc.close()
        spawn.close()


def test_a_slot_never_carries_two_aircraft_and_padding_is_zero(make_env):
    env = make_env(num_scenarios=2)
    td = _rollout(env, steps=200)  # each row flies more than one day
    mask, flight = td[A, "mask"], td[A, "flight"]
    nxt = td["next", A]
    done = nxt["done"].squeeze(-1)
    assert mask.any() and done.any()
    stays = mask & ~done
    assert torch.equal(nxt["flight"][stays], flight[stays])  # same aircraft next step
    assert (nxt["flight"][mask & done] == -1).all()  # a leaver's slot is empty next step
    assert (nxt["reward"].squeeze(-1)[~mask] == 0).all() and not done[~mask].any()
    for t in range(td.shape[1]):
        for b in range(2):
            seated = flight[b, t][mask[b, t]]
            assert len(seated.unique()) == len(seated)
    empty = ~mask
    for key in ("local", "neighbours", "grids"):
        assert (td[A, key][empty] == 0).all()
    assert (mask == (flight >= 0)).all()
    env.close()


def _fly_until_error(env, steps=200):
    td = env.reset()
    for _ in range(steps):
        td = env.rand_step(td)["next"]


def test_too_few_slots_is_a_clear_error(make_env):
    # the day fills 5 slots within a few hours: an error, never a dropped aircraft
    with pytest.raises(SlotsExhaustedError, match="needs .* aircraft slots but has 5"):
        _fly_until_error(make_env(slots=5))
    env = make_env(backend="spawn", slots=5)
    try:
        with pytest.raises(RemoteError, match="SlotsExhaustedError.*slots"):
            _fly_until_error(env)
    finally:
        env.close()


def test_partial_reset_restarts_only_the_chosen_scenario(make_env):
    env = make_env(num_scenarios=2)
    td = env.reset()
    for _ in range(40):  # into the busy part of the day
        td = env.rand_step(td)["next"]
    before = td.clone()
    after = env.reset(td.set("_reset", torch.tensor([[True], [False]])))
    assert after["time_s"][0] < before["time_s"][0] - 3600  # back to the start of a day
    assert after["scenario"][0] != before["scenario"][0]  # the next scenario of the split
    assert not after["done"].any() and not after[A, "done"][0].any()
    # scenario 1 goes on where it was: same clock, same aircraft in the same slots
    nxt = env.rand_step(after)["next"]
    assert nxt["time_s"][1] == before["time_s"][1] + 240.0
    kept = before[A, "mask"][1] & nxt[A, "mask"][1]
    assert kept.sum() >= 2 and torch.equal(nxt[A, "flight"][1][kept], before[A, "flight"][1][kept])
    env.close()


def _well_formed(td, device):
    """Every entry of every nested TensorDict has its batch size as leading dims, on ``device``:
    what tensordict's validated constructor enforces and ``_new_unsafe`` does not."""
    for value in td.values():
        assert value.shape[: td.batch_dims] == td.batch_size and value.device == device
        if hasattr(value, "batch_size"):
            _well_formed(value, device)


def _complete(env, out):
    """ATCEnv skips TorchRL's completion of missing done entries: there is never one to add,
    and none to reshape."""
    completed = EnvBase._complete_done(env.full_done_spec, out.clone(recurse=False))
    assert set(completed.keys(True, True)) == set(out.keys(True, True)) >= set(env.done_keys)
    assert all(completed[k] is out[k] for k in env.done_keys)


def test_outputs_built_without_validation_are_well_formed_and_their_own(make_env):
    env = make_env(num_scenarios=2)
    td = env.reset()
    assert td[A, "terminated"].data_ptr() != td[A, "truncated"].data_ptr()  # a reset's flags are three tensors
    for _ in range(20):  # into the day: aircraft in the air, some of them leaving
        td = env.rand_step(td)["next"]
    stepped = env.rand_step(td)
    for out in (env.reset(), td, stepped["next"]):
        _complete(env, out)
        _well_formed(out, env.device)
        assert out[A].batch_size == (2, env.n_slots) and out[A, "info"].batch_size == (2, env.n_slots)
        assert env.full_observation_spec.is_in(out.select(*env.full_observation_spec.keys(True, True)))
    # outputs of two steps share no memory: a collector may keep both
    first = stepped["next"]
    later = env.rand_step(first.clone())["next"]
    assert later[A, "local"].data_ptr() != first[A, "local"].data_ptr()
    # an aircraft-level reset only: nothing restarts, and no aircraft is done any more
    agent_reset = later.clone().set((A, "_reset"), later[A, "mask"].unsqueeze(-1).clone())
    agent_reset[A, "done"] = agent_reset[A, "_reset"].clone()
    again = env.reset(agent_reset)
    _complete(env, again)
    assert torch.equal(again["time_s"], later["time_s"]) and torch.equal(again[A, "local"], later[A, "local"])
    assert not again[A, "done"].any()
    kept = later[A, "local"].clone()
    again[A, "local"].mul_(0)  # the reset's output is its own: the step's is unchanged
    assert torch.equal(later[A, "local"], kept)
    env.close()


def test_horizon_cap_truncates_and_auto_reset_starts_a_new_day(make_env):
    env = make_env(max_steps=3)
    assert env.max_steps == 3
    td = env.reset()
    for _ in range(3):
        out, td = env.step_and_maybe_reset(td.update(env.full_action_spec.rand()))
    assert out["next", "truncated"].all() and out["next", "done"].all() and not out["next", "terminated"].any()
    seated, nxt = out[A, "mask"], out["next", A]
    assert nxt["done"].squeeze(-1)[seated].all()  # every aircraft's episode ends there
    assert torch.equal(nxt["truncated"].squeeze(-1), seated)  # cut off in flight: truncated...
    assert not nxt["terminated"].any()  # ...not terminated (none of them left)
    assert not td["done"].any()  # auto-reset
    env.close()


def test_multi_agent_conventions_of_vmas_and_pettingzoo(make_env):
    env = make_env(num_scenarios=2)
    assert env.group_map == {A: [f"{A}_{i}" for i in range(env.n_agents)]} and env.n_agents == env.n_slots
    td = env.rollout(40, break_when_any_done=False)
    nxt = td["next", A]
    # the flat observation is local, neighbours and grids, in that order
    parts = torch.cat([nxt["local"], nxt["neighbours"].flatten(-2), nxt["grids"].flatten(-3)], -1)
    assert torch.equal(nxt["observation"], parts) and parts.abs().sum() > 0
    assert env.observation_spec[A, "observation"].shape == (2, env.n_agents, parts.shape[-1])
    # what happened sits under ("aircraft", "info"): generic loggers find it
    assert set(env.observation_spec[A, "info"].keys()) == {"reward_terms", "events"}
    terms = nxt["info", "reward_terms"].sum(-1, keepdim=True)
    assert torch.allclose(terms, nxt["reward"], atol=1e-4) and nxt["reward"].abs().sum() > 0
    assert {(A, "done"), (A, "terminated"), (A, "truncated")} <= set(env.done_keys)
    env.close()


def test_the_slot_count_is_the_same_for_every_split_and_pool(make_env):
    from torchrl.modules import MultiAgentMLP

    envs = [make_env(split=split) for split in ("train", "validation", "test")] + [make_env(scenarios=[0])]
    assert len({env.n_agents for env in envs}) == 1
    dim = envs[0].observation_spec[A, "observation"].shape[-1]
    net = MultiAgentMLP(dim, 3, n_agents=envs[0].n_agents, centralized=False, share_params=True)
    for env in envs:  # a network built on train's layout reads every split
        assert net(env.reset()[A, "observation"]).shape == (1, env.n_agents, 3)
        env.close()


def test_aircraft_return_starts_again_with_each_aircraft(make_env):
    from collections import defaultdict

    from torchrl_atc.envs.transforms import AircraftReturn, aircraft_returns

    env = TransformedEnv(make_env(num_scenarios=2), AircraftReturn())
    check_env_specs(env)
    td = _rollout(env, steps=200)  # slots are reused by several aircraft
    day = td["next", "done"].squeeze(-1).long().cumsum(1) - td["next", "done"].squeeze(-1).long()  # [B, T]
    by_hand = defaultdict(float)  # (row, day, flight) -> the sum of its rewards
    for b, t, slot in td[A, "mask"].nonzero().tolist():
        by_hand[b, int(day[b, t]), int(td[A, "flight"][b, t, slot])] += float(td["next", A, "reward"][b, t, slot])
    ended = td["next", A, "done"].squeeze(-1) & td[A, "mask"]
    returns, where = aircraft_returns(td), ended.nonzero()
    assert len(returns) > 2 * env.n_agents  # more aircraft than slots ended: slots were reused
    for ret, (b, t, slot) in zip(returns.tolist(), where.tolist()):
        assert ret == pytest.approx(by_hand[b, int(day[b, t]), int(td[A, "flight"][b, t, slot])], rel=1e-4, abs=1e-3)
    env.close()


def test_render_draws_the_traffic_on_a_map(make_env):
    env = make_env()
    with pytest.raises(RuntimeError, match="reset"):
        env.render()
    td = env.reset()
    for _ in range(30):
        td = env.rand_step(td)["next"]
    first = env.render(size_px=(320, 240))
    assert first.shape == (240, 320, 3) and first.dtype.name == "uint8"
    for _ in range(5):
        td = env.rand_step(td)["next"]
    assert (env.render(size_px=(320, 240)) != first).any()  # the aircraft moved
    with pytest.raises(ValueError, match="rgb_array"):
        env.render(mode="human")
    env.close()


def test_render_takes_torchrls_vmas_arguments(make_env):
    env = make_env(num_scenarios=2)
    td = env.reset()
    for _ in range(30):
        td = env.rand_step(td)["next"]
    assert (env.render(mode="rgb_array", agent_index_focus=None, size_px=(160, 120)) ==
            env.render(env_index=0, size_px=(160, 120))).all()  # the recipes' call: the whole airspace
    slot = int(td[A, "mask"][1].nonzero()[0])
    focus = env.render(env_index=1, agent_index_focus=slot, size_px=(160, 120))
    assert focus.shape == (120, 160, 3) and (focus != env.render(env_index=1, size_px=(160, 120))).any()
    empty = int((~td[A, "mask"][1]).nonzero()[0])
    with pytest.raises(ValueError, match=f"agent_index_focus={empty}: slot holds no airborne aircraft"):
        env.render(env_index=1, agent_index_focus=empty)
    with pytest.raises(ValueError, match="two scenarios"):
        env.render(scenario=0, env_index=1)
    env.close()


def test_the_group_takes_the_name_torchrls_recipes_use(make_env):
    from torchrl_atc.envs.transforms import AircraftReturn, aircraft_returns

    env = TransformedEnv(make_env(group="agents"), AircraftReturn(group="agents"))
    check_env_specs(env)
    assert list(env.group_map) == ["agents"] and env.action_key == ("agents", "action")
    assert env.reward_key == ("agents", "reward") and ("agents", "done") in env.done_keys
    td = env.rollout(120, break_when_any_done=False)
    assert A not in td.keys() and td["agents", "mask"].any() and len(aircraft_returns(td, group="agents")) > 0
    env.close()
    with pytest.raises(ValueError, match="group must be a name"):
        make_env(group="done")


def test_lookahead_is_observed_when_asked(make_env):
    env = make_env(lookahead=True)
    check_env_specs(env)
    td = env.reset()
    for _ in range(40):
        td = env.rand_step(td)["next"]
    value, mask = td[A, "lookahead"][0], td[A, "mask"][0]
    keep = value[mask][:, 1]
    # with everyone keeping speed the global reward is the same whichever agent asks
    assert torch.allclose(keep, keep[0].expand_as(keep))
    assert (value[~mask] == 0).all()
    env.close()


@pytest.mark.filterwarnings("ignore:Support of VecNormV2:UserWarning")  # TorchRL calls it experimental
def test_torchrl_transforms(make_env):
    env = TransformedEnv(
        make_env(),
        RewardSum(in_keys=[(A, "reward")], out_keys=[(A, "episode_reward")], reset_keys=["_reset"]),
    )
    env.append_transform(ObservationNorm(in_keys=[(A, "local")], loc=0.0, scale=1.0))
    check_env_specs(env)
    td = env.rollout(30, break_when_any_done=False)
    # RewardSum adds up per slot until the scenario resets (a reused slot sums both aircraft)
    total = td["next", A, "reward"].sum(1)
    assert total.abs().sum() > 0
    assert torch.allclose(td["next", A, "episode_reward"][:, -1], total, rtol=1e-5, atol=1e-2)
    vn = TransformedEnv(make_env(), VecNormV2(in_keys=[(A, "local")]))
    check_env_specs(vn)
    env.close()
    vn.close()


def test_serial_and_parallel_env_with_spawned_servers(spawn_env):
    serial = SerialEnv(2, spawn_env)
    check_env_specs(serial)
    serial.close()
    parallel = ParallelEnv(2, spawn_env)
    try:
        check_env_specs(parallel)
        td = parallel.rollout(10, break_when_any_done=False)
        assert td.shape == (2, 1, 10)
    finally:
        parallel.close()


def test_an_env_is_never_pickled(make_env):
    env = make_env()
    with pytest.raises(TypeError, match="never pickled"):
        pickle.dumps(env)
    env.close()


def test_collectors(spawn_env):
    collector = Collector(spawn_env, policy=None, frames_per_batch=20, total_frames=40)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0]["next", A, "reward"].shape[-2:] == (batches[0].get((A, "mask")).shape[-1], 1)
    multi = MultiSyncCollector([spawn_env, spawn_env], policy=None, frames_per_batch=20, total_frames=40)
    batches = list(multi)
    multi.shutdown()
    assert len(batches) == 2 and batches[0][A, "mask"].any()


def test_a_dead_server_fails_fast(make_env):
    env = make_env(backend="spawn", timeout_s=2.0)
    td = env.reset()
    env._session.process.kill()
    start = time.monotonic()
    with pytest.raises(ServerUnavailable, match="exited with code"):
        env.rand_step(td)
    assert time.monotonic() - start < 10
    env.close()


def test_local_search_over_nng_flies_exactly_as_in_process(make_env):
    from torchrl_atc.evaluation import fly_days
    from torchrl_atc.modules.reference import LocalSearch

    scores = []
    for backend in ("inproc", "spawn"):
        env = make_env(backend=backend, split="validation", scenarios=[3], lookahead=True)
        scores.append(fly_days(env, LocalSearch(), seed=0))
        env.close()
    assert torch.equal(scores[0].reward, scores[1].reward) and torch.equal(scores[0].actions, scores[1].actions)
    assert scores[0].actions[0, 0] + scores[0].actions[0, 2] > 0  # it does deviate from the schedule


def test_reward_weights_of_ones_own_cross_the_bridge_and_events_stay_unweighted(make_env):
    from torchrl_atc.modules.reference import ConstantAction

    def terms_and_events(reward, backend):
        env = make_env(reward=reward, backend=backend)
        td, terms, events = env.reset(), [], []
        policy = ConstantAction(SPEED_UP)  # every aircraft speeds up: a fuel cost at every step
        for _ in range(80):
            td = env.step(policy(td))
            terms.append(td["next", *REWARD_TERM_VALUES][td[MASK]].double().sum(0))
            events.append(td["next", *EVENT_VALUES][td[MASK]].double().sum(0))
            td = td["next"]
        env.close()
        return torch.stack(terms).sum(0), torch.stack(events).sum(0)

    fuel = REWARD_TERMS.index("fuel")
    medium, medium_events = terms_and_events("medium", "inproc")
    dear, dear_events = terms_and_events({"fuel_per_mps2": -0.03}, "spawn")
    assert medium[fuel] < 0
    assert dear[fuel].item() == pytest.approx(3 * medium[fuel].item(), rel=1e-5)  # medium's fuel weight is −0.01
    others = [i for i in range(len(REWARD_TERMS)) if i != fuel]
    assert torch.allclose(dear[others], medium[others])
    # the events are what happened, whatever it costs: the same flight gives the same events
    torch.testing.assert_close(dear_events, medium_events)
    assert medium_events[EVENTS.index("conflict")] > 0 and medium_events[EVENTS.index("fuel_mps2")] > 0
    with pytest.raises(RemoteError, match="unknown reward weights \\['fuel'\\]"):
        make_env(reward={"fuel": -0.04}, backend="spawn")


def test_a_feature_subset_is_selected_by_name(make_env):
    from torchrl_atc.envs.transforms import deep_observation
    from torchrl_atc.keys import LOCAL, NEIGHBOUR_FEATURES, NEIGHBOURS, OBSERVATION

    env = TransformedEnv(make_env(), deep_observation(with_grids=False, local=("lateness_s", "speed_mps"),
                                                      neighbours=("distance_m",)))
    check_env_specs(env)
    td = env.rollout(20, break_when_any_done=False)
    obs, local, neighbours = td[OBSERVATION], td[LOCAL], td[NEIGHBOURS]
    n = neighbours.shape[-2]
    assert obs.shape[-1] == 2 + n
    torch.testing.assert_close(obs[..., 0], local[..., LOCAL_FEATURES.index("lateness_s")])
    torch.testing.assert_close(obs[..., 1], local[..., LOCAL_FEATURES.index("speed_mps")])
    torch.testing.assert_close(obs[..., 2:], neighbours[..., NEIGHBOUR_FEATURES.index("distance_m")])
    env.close()
    with pytest.raises(ValueError, match="unknown features \\['bearing'\\]"):
        deep_observation(local=("bearing",))
