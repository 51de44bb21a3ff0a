"""KBSF: the kernels, the MDP solve, the policy module, and policies that beat the baselines."""

import re
from functools import partial

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs.utils import RandomPolicy

from torchrl_atc.envs import ATCEnv
from torchrl_atc.evaluation import fly_days
from torchrl_atc.modules.kbsf import KBSFPolicy, normalised_kernel
from torchrl_atc.modules.reference import LocalSearch, ScheduledBaseline
from torchrl_atc.objectives.kbsf import KBSFModel, Transitions, kernel_mdp, policy_iteration, width_grid
from torchrl_atc.training import checkpoint


def chain_transitions(n: int, seed: int = 0) -> Transitions:
    """A continuous chain: x in [0, 1]; left / stay / right move x by -0.1 / 0 / +0.1 (plus
    noise); reaching x >= 0.95 pays 1 and ends the episode. Optimal: always go right."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, generator=g, dtype=torch.float64) * 0.95
    a = torch.randint(0, 3, (n,), generator=g)
    x_next = (x + 0.1 * (a - 1) + 0.01 * torch.randn(n, generator=g, dtype=torch.float64)).clamp(0.0, 1.0)
    terminal = x_next >= 0.95
    return Transitions(x[:, None], a, terminal.double(), x_next[:, None], terminal)


def test_kbsf_recovers_the_optimal_policy_of_a_chain():
    model = KBSFModel(chain_transitions(6000), n_states=40, seed=0)
    fit = model.fit(width=0.2)
    grid = torch.linspace(0.0, 0.9, 50, dtype=torch.float64)[:, None]
    q = fit.policy.q_values(grid)
    assert (q.argmax(-1) == 2).all()  # "right" everywhere
    assert fit.iterations < 20
    # values grow towards the goal
    v = q.max(-1).values
    assert (v[1:] >= v[:-1] - 1e-6).all() and v[-1] > v[0]


def _small_problem(n=500, m=25, d=4, seed=1):
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(n, d, generator=g, dtype=torch.float64)
    z_next = z + 0.3 * torch.randn(n, d, generator=g, dtype=torch.float64)
    action = torch.arange(n) % 3
    reward = torch.randn(n, generator=g, dtype=torch.float64)
    terminal = torch.rand(n, generator=g) < 0.1
    centres = torch.randn(m, d, generator=g, dtype=torch.float64)
    return z, action, reward, z_next, terminal, centres


def _dense_mdp(z, action, reward, z_next, terminal, centres, width, next_width):
    """Algorithm 1 written out with the full n×m matrices."""
    P, R = [], []
    for a in range(3):
        s = action == a
        K = torch.softmax(-torch.cdist(centres, z[s]).square() / width**2, dim=1)  # [m, n_a]
        D = torch.softmax(-torch.cdist(z_next[s], centres).square() / next_width**2, dim=1)  # [n_a, m]
        D[terminal[s]] = 0.0
        P.append(K @ D)
        R.append(K @ reward[s])
    return torch.stack(P), torch.stack(R)


@pytest.mark.parametrize("width", [0.05, 1.0, 30.0])
def test_chunked_kernels_match_the_dense_computation(width):
    problem = _small_problem()
    P, R = kernel_mdp(*problem, width, 2 * width, chunk=37)
    P_dense, R_dense = _dense_mdp(*problem, width, 2 * width)
    torch.testing.assert_close(P, P_dense, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(R, R_dense, rtol=1e-9, atol=1e-12)


def test_kernel_rows_are_stochastic():
    z, action, reward, z_next, terminal, centres = _small_problem()
    assert torch.allclose(normalised_kernel(z, centres, 0.7).sum(-1), torch.ones(len(z), dtype=torch.float64))
    P, _ = kernel_mdp(z, action, reward, z_next, torch.zeros_like(terminal), centres, 0.7, 0.7)
    torch.testing.assert_close(P.sum(-1), torch.ones(3, len(centres), dtype=torch.float64), rtol=1e-5, atol=1e-6)
    P, _ = kernel_mdp(z, action, reward, z_next, terminal, centres, 0.7, 0.7)
    assert (P.sum(-1) <= 1 + 1e-5).all() and (P.sum(-1) < 1 - 1e-3).any()  # terminals leak mass


def test_policy_iteration_reaches_the_bellman_optimum():
    g = torch.Generator().manual_seed(4)
    P = torch.softmax(3 * torch.randn(3, 40, 40, generator=g, dtype=torch.float64), dim=-1)
    R = torch.randn(3, 40, generator=g, dtype=torch.float64)
    q, iterations = policy_iteration(P, R, gamma=0.99)
    residual = (R + 0.99 * P @ q.max(1).values).T - q
    assert residual.abs().max() < 1e-8 and iterations < 40
    # value iteration from scratch agrees
    v = torch.zeros(40, dtype=torch.float64)
    for _ in range(5000):
        v = (R + 0.99 * P @ v).max(0).values
    torch.testing.assert_close(q.max(1).values, v, rtol=1e-6, atol=1e-4)


def test_a_saved_policy_loads_back_into_the_same_policy(tmp_path):
    model = KBSFModel(chain_transitions(2000), n_states=20, seed=0)
    policy = model.fit(width=0.3).policy
    path = tmp_path / "kbsf.pt"
    checkpoint.save(policy.state_dict(), path)
    loaded = KBSFPolicy.load(path, action_key=("aircraft", "kbsf_action"))
    assert float(loaded.width) == 0.3 and loaded.out_keys == [("aircraft", "kbsf_action")]
    x = torch.rand(100, 1, dtype=torch.float64)
    assert torch.equal(loaded.q_values(x), policy.q_values(x))


def test_width_grid_spans_the_papers_range():
    grid = width_grid()
    assert grid[0] == pytest.approx(1e-3) and grid[-1] == pytest.approx(1e3) and len(grid) == 7


def test_policies_write_actions_only_from_their_keys():
    mask = torch.tensor([[True, False, True]])
    td = TensorDict({("aircraft", "mask"): mask,
                     ("aircraft", "lookahead"): torch.tensor([[[1.0, 2.0, 0.0], [9.0, 0.0, 0.0], [5.0, 5.0, 5.0]]])},
                    batch_size=[1])
    assert ScheduledBaseline()(td.clone())["aircraft", "action"].tolist() == [[1, 1, 1]]
    assert LocalSearch()(td)["aircraft", "action"].tolist() == [[1, 1, 1]]  # a tie keeps the speed
    td["aircraft", "lookahead"][0, 0] = torch.tensor([3.0, 2.0, 0.0])
    td["aircraft", "lookahead"][0, 2] = torch.tensor([0.0, 1.0, 4.0])
    assert LocalSearch()(td)["aircraft", "action"].tolist() == [[0, 1, 2]]


@pytest.fixture(scope="module")
def validation_env(data_dir):
    env = ATCEnv("elsa", split="validation", scenarios=[0, 1], num_scenarios=2, backend="inproc", lookahead=True)
    yield env
    env.close()


def _per_aircraft(env, policy, seed=0):
    return fly_days(env, policy, seed=seed).per_aircraft(env.layout["flights"]).mean().item()


def test_local_search_beats_the_baseline_and_kbsf_beats_random(validation_env):
    env = validation_env
    baseline = _per_aircraft(env, ScheduledBaseline())
    local = _per_aircraft(env, LocalSearch())
    random = _per_aircraft(env, RandomPolicy(env.full_action_spec))

    collector = Collector(partial(ATCEnv, "elsa", split="train", num_scenarios=8, backend="inproc"),
                          policy=None, frames_per_batch=8 * 60, total_frames=8 * 420)
    samples = Transitions.cat([Transitions.from_batch(b) for b in collector])
    collector.shutdown()
    assert len(samples) > 80_000
    model = KBSFModel(samples, n_states=300, seed=0)
    kbsf = max(_per_aircraft(env, model.fit(width=w).policy) for w in (3.0, 10.0))
    # measured: baseline -673, local search -600, random -710 (another seed: -696), KBSF -600;
    # the margins are several times the spread between random seeds
    assert local > baseline + 0.05 * abs(baseline)
    assert kbsf > random + 0.08 * abs(random)


def test_the_compact_state_reads_the_predicted_closest_pass():
    from torchrl_atc.keys import LOCAL_FEATURES, NEIGHBOUR_FEATURES
    from torchrl_atc.modules.kbsf import KBSF_FEATURES, kbsf_features

    values = dict(lateness_s=120.0, speed_offset_mps=-5.0, distance_to_go_m=300e3, predicted_miss_m=8000.0,
                  predicted_miss_s=600.0, predicted_miss_faster_m=11000.0, predicted_miss_slower_m=5000.0)
    local = torch.tensor([[values.get(n, 7.0) for n in LOCAL_FEATURES]])
    neighbours = torch.zeros(1, 4, len(NEIGHBOUR_FEATURES))
    state = dict(zip(KBSF_FEATURES, kbsf_features(local, neighbours)[0].tolist()))
    assert state == {"lateness_s": 120.0, "speed_offset_mps": -5.0, "distance_to_go_m": 300e3,
                     "predicted_miss_m": 8000.0, "predicted_miss_s": 600.0,
                     "faster_gain_m": 3000.0, "slower_gain_m": -3000.0}  # speeding up would pass 3 km farther


def test_the_raw_state_is_the_papers_and_sees_no_prediction():
    from torchrl_atc.keys import LOCAL_FEATURES, NEIGHBOUR_FEATURES, PAPER_LOCAL_FEATURES, PAPER_NEIGHBOUR_FEATURES
    from torchrl_atc.modules.kbsf import raw_features

    # every feature's value is its own index, so the state names what it selected
    local = torch.arange(len(LOCAL_FEATURES), dtype=torch.float32)[None]
    neighbours = 100 + torch.arange(2 * len(NEIGHBOUR_FEATURES), dtype=torch.float32).reshape(1, 2, -1)
    state = raw_features(local, neighbours)[0].tolist()
    paper_local = [float(LOCAL_FEATURES.index(n)) for n in PAPER_LOCAL_FEATURES]
    paper_neighbours = [100.0 + k * len(NEIGHBOUR_FEATURES) + NEIGHBOUR_FEATURES.index(n)
                        for k in range(2) for n in PAPER_NEIGHBOUR_FEATURES]
    assert state == paper_local + paper_neighbours  # 7 + 2·3 values, no predicted pass, no closest approach


def test_a_perturbed_policy_takes_random_actions_at_its_rate():
    from torchrl_atc.keys import ACTION, MASK, SPEED_UP
    from torchrl_atc.modules.reference import ConstantAction, Perturbed

    td = TensorDict({MASK: torch.ones(50, 200, dtype=torch.bool)}, batch_size=[50])
    action = Perturbed(ConstantAction(SPEED_UP), epsilon=0.3, seed=1)(td)[ACTION]
    share = torch.bincount(action.flatten(), minlength=3).double() / action.numel()
    # 70 % speed up, and the random 30 % spread evenly over the three actions
    assert share.tolist() == pytest.approx([0.1, 0.1, 0.8], abs=0.01)


def test_the_collection_bar_counts_aircraft_transitions_up_to_the_request(synthetic_day, capsys):
    from torchrl_atc.objectives.kbsf import collect_transitions

    make_env = partial(ATCEnv, synthetic_day, split="train", num_scenarios=2, backend="inproc")
    torch.manual_seed(0)  # the random policy's actions, so how many transitions each batch holds
    samples = collect_transitions(make_env, 300, frames_per_batch=20, progress=True)
    bar = capsys.readouterr().err.replace("\r", "\n").strip().splitlines()[-1]
    collected = int(re.search(r"([\d,]+) collected, 300 drawn from them", bar).group(1).replace(",", ""))
    # the count stops at the request; what the last batch brought beyond it is said beside
    assert len(samples) == 300 <= collected and " 300/300 [" in bar
