"""PPO: masking of padded slots, checkpoints and resume, logs, and quick runs that learn."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import RandomPolicy
from torchrl.modules import ValueOperator

from torchrl_atc.envs import ATCEnv
from torchrl_atc.envs.transforms import deep_observation
from torchrl_atc.evaluation import fly_days
from torchrl_atc.keys import ACTION, EVENT_VALUES, EVENTS, FLIGHT, GROUP, MASK, OBSERVATION, REWARD
from torchrl_atc.modules.ensemble import (ARBITER_ACTION, DEEP_ACTION, DIFFER, KBSF_ACTION, ChooseAction,
                                          Proposals, policy_terms_where_differ, prefer_kbsf)
from torchrl_atc.modules.ppo import (KEYS, aircraft_transitions, categorical_actor, minibatch_keys, mlp,
                                     normalise_advantage, ppo_loss, shared_actor, shared_critic)
from torchrl_atc.recipes import configs, ppo
from torchrl_atc.training import checkpoint, methods
from torchrl_atc.training.checkpoint import RunDir
from torchrl_atc.training.metrics import DayTotals
from torchrl_atc.training.methods import ARBITER_OBSERVATION


def _grads(loss, gae, batch):
    batch = batch.clone()
    with torch.no_grad():
        gae(batch)
    normalise_advantage(batch)
    parts = loss(batch)
    total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
    loss.zero_grad()
    total.backward()
    return [p.grad.clone() for p in loss.parameters()]


def test_padded_slots_change_no_gradient(synthetic_day):
    env = TransformedEnv(ATCEnv(synthetic_day, split="train", num_scenarios=2, backend="inproc"), deep_observation())
    torch.manual_seed(0)
    dim = env.observation_spec[OBSERVATION].shape[-1]
    actor, critic = shared_actor(dim, hidden=32), shared_critic(dim, hidden=32)
    loss, gae = ppo_loss(actor, critic)
    env.set_seed(0)
    with torch.no_grad():
        batch = env.rollout(60, actor, break_when_any_done=False)
    env.close()
    mask = batch.get(MASK)
    assert mask.any() and (~mask).any()
    reference = _grads(loss, gae, batch)
    noisy = batch.clone()
    pad = ~mask
    for key in [OBSERVATION, ("next", *OBSERVATION)]:
        value = noisy.get(key)
        slot_pad = pad if key[0] != "next" else ~noisy.get(("next", *MASK))
        value[slot_pad] = torch.randn_like(value[slot_pad]) * 100
    noisy.get(ACTION)[pad] = 2
    noisy.get(KEYS["sample_log_prob"])[pad] = -5.0
    noisy.get(("next", *REWARD))[pad] = 1e4
    for g, h in zip(reference, _grads(loss, gae, noisy)):
        torch.testing.assert_close(g, h, rtol=1e-5, atol=1e-7)
    # ...while a change to a real aircraft's reward does change them
    moved = batch.clone()
    moved.get(("next", *REWARD))[mask] += 100.0
    assert any(not torch.allclose(g, h) for g, h in zip(reference, _grads(loss, gae, moved)))


def test_day_totals_add_up_whole_days_per_row():
    reward = torch.tensor([[[2.0, 9.0], [1.0, 1.0], [3.0, 0.0]], [[1.0, 1.0], [4.0, 4.0], [5.0, 5.0]]])  # [2, 3, S=2]
    mask = torch.tensor([[[True, False], [True, True], [True, False]], [[True, True]] * 3])
    done = torch.tensor([[False, True, False], [False, False, True]])
    events = torch.zeros(2, 3, 2, len(EVENTS))
    events[0, 1, :, EVENTS.index("conflict")] = 1.0  # both slots of row 0 lose separation at t=1
    events[1, 0, 1, EVENTS.index("conflict")] = 1.0
    events[0, 0, 1, EVENTS.index("conflict")] = 1.0  # an empty slot: never counted
    batch = TensorDict({MASK: mask, ("next", *REWARD): reward.unsqueeze(-1) * 0.01, ("next", "done"): done.unsqueeze(-1),
                        ("next", *EVENT_VALUES): events}, batch_size=[2, 3])
    days = DayTotals(rows=2, n_flights=4, reward_scale=0.01)
    # row 0: (2 + 1 + 1) / 4 ends at t=1, then 3 carries over; row 1: (2 + 8 + 10) / 4 ends at t=2
    ended = days.update(batch)
    assert ended["day_reward_per_aircraft"] == pytest.approx([1.0, 5.0])
    assert ended["day_losses_of_separation"] == [2.0, 1.0]
    assert days.running[:, 0].tolist() == pytest.approx([3.0, 0.0])
    assert days.update(batch)["day_reward_per_aircraft"] == pytest.approx([(3 + 4) / 4, 5.0])


def test_minibatches_of_aircraft_hold_the_real_aircraft_only(synthetic_day):
    env = ATCEnv(synthetic_day, split="train", num_scenarios=2, backend="inproc")
    env.set_seed(0)
    batch = env.rollout(30, break_when_any_done=False)
    env.close()
    mask = batch.get(MASK)
    flat = aircraft_transitions(batch)
    assert flat.batch_size == (int(mask.sum()),) and flat.get(MASK).all()
    torch.testing.assert_close(flat.get(ACTION), batch.get(ACTION)[mask])
    assert set(flat.get(FLIGHT).tolist()) == set(batch.get(FLIGHT)[mask].tolist()) and (flat.get(FLIGHT) >= 0).all()
    # only what an update reads, the same rows
    loss, _ = ppo_loss(shared_actor(batch.get(OBSERVATION).shape[-1]), shared_critic(batch.get(OBSERVATION).shape[-1]))
    keys = minibatch_keys(loss, DIFFER)
    assert set(keys) == {OBSERVATION, ACTION, KEYS["sample_log_prob"], KEYS["advantage"], KEYS["value_target"],
                         KEYS["value"], MASK, DIFFER}
    some = aircraft_transitions(batch, [OBSERVATION, ACTION])
    assert set(some.keys(True, True)) == {OBSERVATION, ACTION, MASK}
    assert torch.equal(some.get(OBSERVATION), flat.get(OBSERVATION)) and torch.equal(some.get(ACTION), flat.get(ACTION))


def test_a_checkpoint_keeps_the_run_and_resume_trains_on_from_it(synthetic_day, tmp_path):
    cfg = ppo.Config(source=synthetic_day, runs=str(tmp_path), frames=320, steps_per_batch=40, scenarios_per_env=2,
                     epochs=1, validation_scenarios=1)
    first = ppo.train(cfg)
    run = RunDir(tmp_path, "ppo", "medium")
    saved = checkpoint.load(run.checkpoint)
    assert saved["iteration"] == first["iterations"] == 4 and saved["frames"] == first["frames"] == 320
    resumed = ppo.train(ppo.Config(**{**cfg.__dict__, "frames": 400, "resume": True}))
    assert resumed["iterations"] == 5 and resumed["frames"] == 400
    after = checkpoint.load(run.checkpoint)
    # one more iteration moved the saved weights a little; a fresh start would be far from them
    fresh = shared_actor(saved["actor"]["module.0.module.0.weight"].shape[1]).state_dict()
    for key, value in saved["actor"].items():
        step = (after["actor"][key] - value).abs().max()
        assert 0 < step < 0.05, key
    assert max((fresh[k] - v).abs().max() for k, v in saved["actor"].items()) > 0.1


def test_the_learner_device_is_checked_before_any_work(synthetic_day, tmp_path):
    from torchrl_atc.training.devices import learner_device

    assert learner_device("cpu").type == "cpu"
    assert learner_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            ppo.train(ppo.Config(source=synthetic_day, runs=str(tmp_path), device="cuda"))
        assert not (tmp_path / "ppo").exists()  # refused before the run folder was made


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_a_cuda_learner_trains_and_its_checkpoint_loads_on_the_cpu(synthetic_day, tmp_path):
    cfg = ppo.Config(source=synthetic_day, runs=str(tmp_path), frames=160, steps_per_batch=40, scenarios_per_env=2,
                     epochs=1, validation_scenarios=1, device="cuda")
    summary = ppo.train(cfg)
    assert summary["device"].startswith("cuda") and summary["iterations"] == 2
    saved = checkpoint.load(RunDir(tmp_path, "ppo", "medium").checkpoint)
    assert all(v.device.type == "cpu" for v in saved["actor"].values())


@pytest.fixture(scope="module")
def random_reward(data_dir):
    """Reward per aircraft of the random policy on the quick runs' validation scenarios."""
    env = ATCEnv("elsa", split="validation", scenarios=[0, 1], num_scenarios=2, backend="inproc")
    value = fly_days(env, RandomPolicy(env.full_action_spec), seed=0).per_aircraft(env.layout["flights"]).mean().item()
    env.close()
    return value  # measured: -710 (baseline -673)


def _validation(summary: dict, method: str) -> float:
    return summary["validation"][method]["reward_per_aircraft"]


def test_quick_ppo_beats_random_on_validation(trained, random_reward):
    _, summaries = trained
    assert summaries["ppo"]["frames"] >= configs.PPO_QUICK["frames"]
    assert _validation(summaries["ppo"], "ppo") > random_reward + 0.04 * abs(random_reward)  # measured: about -640


def test_training_logs_the_reward_of_each_training_day(trained):
    runs, _ = trained
    steps, values = RunDir(runs, "ppo", "medium").scalars("day_reward_per_aircraft").T
    assert len(values) >= 4  # 2,400 steps over 4 rows: a whole day each at least (~345 steps a day; measured: 4)
    assert (steps[1:] >= steps[:-1]).all() and ((values < -300) & (values > -1000)).all()  # baseline days: about -650


def test_quick_ddmarl_beats_random_on_validation(trained, random_reward):
    summary = trained[1]["ddmarl"]
    assert summary["method"] == "ddmarl"
    assert _validation(summary, "ddmarl") > random_reward + 0.04 * abs(random_reward)  # measured: about -656


def test_quick_ensemble_beats_random_and_records_its_choices(trained, random_reward):
    _, summaries = trained
    row = summaries["ensemble"]["validation"]["ensemble"]
    assert row["reward_per_aircraft"] > random_reward + 0.04 * abs(random_reward)  # measured: about -600
    assert set(row["arbitration"]) == {"kbsf", "deep_marl"}
    assert abs(sum(row["arbitration"].values()) - 1) < 1e-9 and min(row["arbitration"].values()) > 0


def test_the_ensemble_executes_exactly_the_chosen_subpolicy_action(trained):
    runs, _ = trained
    method = methods.build("ensemble", runs, "medium")
    env = methods.make_env(methods.EnvSettings(source="elsa"), method, "validation", 2, 0, scenarios=[0, 1])
    models = method.make_models(env)
    td = env.reset()
    seen = torch.zeros(2, dtype=torch.long)
    for _ in range(150):
        with torch.no_grad():
            td = models.policy(td)
        td_seen = td
        mask = td[MASK]
        choice, action = td[ARBITER_ACTION][mask], td[ACTION][mask]
        assert torch.equal(action[choice == 0], td[KBSF_ACTION][mask][choice == 0])
        assert torch.equal(action[choice == 1], td[DEEP_ACTION][mask][choice == 1])
        seen += torch.bincount(choice, minlength=2)
        td = env.step(td)["next"]
    env.close()
    assert (seen > 0).all()  # both sub-policies were used
    # the arbitrator saw the state and both proposals, one-hot
    state, seen_by_arbiter = td_seen[methods.KBSF_OBSERVATION], td_seen[methods.ARBITER_OBSERVATION]
    n = state.shape[-1]
    assert torch.equal(seen_by_arbiter[..., :n], state)
    for proposal, key in ((seen_by_arbiter[..., n:n + 3], KBSF_ACTION), (seen_by_arbiter[..., n + 3:], DEEP_ACTION)):
        assert torch.equal(proposal.sum(-1), torch.ones_like(proposal[..., 0]))
        assert torch.equal(proposal.argmax(-1), td_seen[key])
    # the sub-policies are frozen: only the arbitrator and its critic train
    assert all(not p.requires_grad for p in models.frozen["kbsf"].parameters())
    assert all(not p.requires_grad for p in models.frozen["deep"].parameters())


def _arbiter_minibatch(n: int = 64, features: int = 5, seed: int = 0) -> TensorDict:
    """[n] aircraft transitions of an arbitrator, as the recipe's minibatches hold them; the
    proposals differ on about half of them."""
    g = torch.Generator().manual_seed(seed)
    kbsf, deep = torch.randint(0, 3, (n,), generator=g), torch.randint(0, 3, (n,), generator=g)
    return TensorDict({GROUP: TensorDict({
        "state": torch.randn(n, features, generator=g), "arbiter_observation": torch.randn(n, features + 6, generator=g),
        "arbiter_action": torch.randint(0, 2, (n,), generator=g), "arbiter_log_prob": -torch.rand(n, generator=g),
        "advantage": torch.randn(n, 1, generator=g), "value_target": torch.randn(n, 1, generator=g),
        "mask": torch.ones(n, dtype=torch.bool), "proposals_differ": kbsf != deep,
    }, batch_size=[n])}, batch_size=[n])


def _arbiter_loss(where_differ: bool):
    torch.manual_seed(0)
    actor = categorical_actor(mlp(11, 2, hidden=16), in_keys=[ARBITER_OBSERVATION], action_key=ARBITER_ACTION,
                              log_prob_key=(GROUP, "arbiter_log_prob"))
    critic = ValueOperator(mlp(5, 1, hidden=16), in_keys=[(GROUP, "state")], out_keys=[KEYS["value"]])
    loss, _ = ppo_loss(actor, critic)
    loss.set_keys(action=ARBITER_ACTION, sample_log_prob=(GROUP, "arbiter_log_prob"))
    if where_differ:
        loss.reduction = "none"
    return loss, actor, critic


def _terms(loss, batch, where_differ: bool):
    parts = loss(batch)
    return policy_terms_where_differ(parts, batch) if where_differ else parts


def _grad(term, module):
    return torch.autograd.grad(term, [p for p in module.parameters()], allow_unused=True)


def test_the_arbitrators_policy_terms_can_ignore_the_steps_where_the_proposals_agree():
    batch = _arbiter_minibatch()
    differ = batch.get(DIFFER)
    assert differ.any() and (~differ).any()
    loss, actor, critic = _arbiter_loss(True)
    parts = _terms(loss, batch, True)
    # the policy terms are the loss's own over the steps where the proposals differ...
    reference, _, _ = _arbiter_loss(False)
    only = _terms(reference, batch[differ], False)
    for name in ("loss_objective", "loss_entropy"):
        torch.testing.assert_close(parts[name], only[name])
    # ...the critic's over every aircraft (the whole batch)
    torch.testing.assert_close(parts["loss_critic"], _terms(reference, batch, False)["loss_critic"])
    # the steps where they agree change no gradient of the policy terms
    noisy = batch.clone()
    agree = ~differ
    noisy.get((GROUP, "advantage"))[agree] = 1e3
    noisy.get((GROUP, "arbiter_log_prob"))[agree] = -8.0
    noisy.get((GROUP, "arbiter_action"))[agree] = 1 - noisy.get((GROUP, "arbiter_action"))[agree]
    moved = _terms(loss, noisy, True)
    policy = lambda p: p["loss_objective"] + p["loss_entropy"]  # noqa: E731
    for g, h in zip(_grad(policy(parts), actor), _grad(policy(moved), actor)):
        torch.testing.assert_close(g, h)
    # without the option they do: the recipe's default trains on every aircraft-step
    plain, plain_actor, _ = _arbiter_loss(False)
    assert any(not torch.allclose(g, h) for g, h in zip(_grad(policy(_terms(plain, batch, False)), plain_actor),
                                                        _grad(policy(_terms(plain, noisy, False)), plain_actor)))
    # a minibatch where they always agree gives no policy term, and still a critic one
    agreed = batch.clone()
    agreed.get(DIFFER).zero_()
    parts = _terms(loss, agreed, True)
    assert parts["loss_objective"] == 0 and parts["loss_entropy"] == 0 and parts["loss_critic"] > 0


def test_the_ensemble_records_where_its_proposals_differ():
    td = TensorDict({GROUP: TensorDict({
        "arbiter_action": torch.tensor([0, 1, 0, 1]), "kbsf_action": torch.tensor([2, 2, 0, 1]),
        "deep_action": torch.tensor([2, 0, 1, 0]), "mask": torch.tensor([True, True, True, False]),
    }, batch_size=[4])}, batch_size=[])
    ChooseAction()(td)
    assert td.get(DIFFER).tolist() == [False, True, True, False]  # an empty slot never differs
    assert td.get(ACTION).tolist() == [2, 0, 0, 1]


@pytest.mark.parametrize("option", [dict(arbiter_where_differ=True), dict(arbiter_kbsf_prior=0.8)])
def test_the_arbitrators_options_are_refused_for_other_methods(tmp_path, option):
    with pytest.raises(ValueError, match="ensemble"):
        ppo.train(ppo.Config(method="ppo", runs=str(tmp_path), **option))
    assert not (tmp_path / "ppo").exists()  # before any work


def test_the_arbitrator_can_start_preferring_kbsf():
    torch.manual_seed(0)
    actor = categorical_actor(mlp(11, 2, hidden=16), in_keys=[ARBITER_OBSERVATION], action_key=ARBITER_ACTION,
                              log_prob_key=(GROUP, "arbiter_log_prob"))
    last = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    prefer_kbsf(actor, 0.8)
    td = actor(TensorDict({ARBITER_OBSERVATION: torch.randn(5, 11)}, batch_size=[5]))
    torch.testing.assert_close(td.get((GROUP, "arbiter_action_logits")).softmax(-1)[:, 0], torch.full((5,), 0.8))


@pytest.mark.parametrize("option", [{"arbiter_where_differ": True}, {"arbiter_kbsf_prior": 0.8}])
def test_the_arbitrators_options_are_refused_for_another_method_before_any_work(option):
    from torchrl_atc.recipes import ppo

    flag = "--" + next(iter(option)).replace("_", "-")
    with pytest.raises(ValueError, match=f"{flag} is an option of the ensemble's arbitrator"):
        ppo.train(ppo.Config(method="ppo", **option))


def test_the_ensembles_parts_take_the_keys_of_any_env():
    td = TensorDict({"obs": torch.zeros(4, 3), "arbiter": torch.tensor([0, 1, 0, 1]), "a": torch.tensor([1, 1, 0, 1]),
                     "b": torch.tensor([1, 0, 1, 0])}, batch_size=[4])
    Proposals("obs", "arbiter_in", proposal_keys=("a", "b"), n_actions=2)(td)
    assert td["arbiter_in"].shape == (4, 3 + 2 * 2) and td["arbiter_in"][1].tolist() == [0, 0, 0, 0, 1, 1, 0]
    ChooseAction("arbiter", ("a", "b"), mask_key=None, action_key="action", differ_key="differ")(td)
    assert td["action"].tolist() == [1, 0, 0, 0] and td["differ"].tolist() == [False, True, True, True]
