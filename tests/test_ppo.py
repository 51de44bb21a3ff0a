"""Shared PPO: masking of padded slots, checkpoints, and a quick run that learns."""

import json

import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import RandomPolicy

from conftest import load_recipe
from torchrl_atc.envs import ATCEnv
from torchrl_atc.envs.transforms import deep_observation
from torchrl_atc.evaluation import fly_days
from torchrl_atc.modules.ppo import normalise_advantage, ppo_loss, shared_actor, shared_critic

A = "aircraft"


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


def test_padded_slots_change_no_gradient():
    env = TransformedEnv(ATCEnv("elsa", split="train", num_scenarios=2, backend="inproc"), deep_observation())
    torch.manual_seed(0)
    actor, critic = shared_actor(37, hidden=32), shared_critic(37, hidden=32)
    loss, gae = ppo_loss(actor, critic)
    env.set_seed(0)
    with torch.no_grad():
        batch = env.rollout(150, actor, break_when_any_done=False)
    env.close()
    mask = batch.get((A, "mask"))
    assert mask.any() and (~mask).any()
    reference = _grads(loss, gae, batch)
    noisy = batch.clone()
    pad = ~mask
    for key in [(A, "observation"), ("next", A, "observation")]:
        value = noisy.get(key)
        slot_pad = pad if key[0] != "next" else ~noisy.get(("next", A, "mask"))
        value[slot_pad] = torch.randn_like(value[slot_pad]) * 100
    noisy.get((A, "action"))[pad] = 2
    noisy.get((A, "action_log_prob"))[pad] = -5.0
    noisy.get(("next", A, "reward"))[pad] = 1e4
    for g, h in zip(reference, _grads(loss, gae, noisy)):
        torch.testing.assert_close(g, h, rtol=1e-5, atol=1e-7)
    # ...while a change to a real aircraft's reward does change them
    moved = batch.clone()
    moved.get(("next", A, "reward"))[mask] += 100.0
    assert any(not torch.allclose(g, h) for g, h in zip(reference, _grads(loss, gae, moved)))


@pytest.fixture(scope="module")
def random_reward():
    """Reward per aircraft of the random policy on the quick runs' validation scenarios."""
    env = ATCEnv("elsa", split="validation", scenarios=[0, 1], num_scenarios=2, backend="inproc")
    value = fly_days(env, RandomPolicy(env.full_action_spec), seed=0).per_aircraft(1668).mean().item()
    env.close()
    return value  # measured: -710 (baseline -673)


def test_quick_ppo_beats_random_on_validation(quick_run, random_reward):
    ppo, out, summary = quick_run
    learned = summary["validation_reward_per_aircraft"]["ppo"]
    assert learned > random_reward + 0.04 * abs(random_reward)  # measured: about -640
    assert json.loads((out / "medium" / "summary.json").read_text())["frames"] >= ppo.QUICK["frames"]


def test_day_returns_add_up_whole_days_per_row():
    from tensordict import TensorDict

    from torchrl_atc.training.ppo import DayReturns

    reward = torch.tensor([[[2.0, 9.0], [1.0, 1.0], [3.0, 0.0]], [[1.0, 1.0], [4.0, 4.0], [5.0, 5.0]]])  # [2, 3, S=2]
    mask = torch.tensor([[[True, False], [True, True], [True, False]], [[True, True]] * 3])
    done = torch.tensor([[False, True, False], [False, False, True]])
    batch = TensorDict({"aircraft": {"mask": mask},
                        "next": {"aircraft": {"reward": reward.unsqueeze(-1) * 0.01}, "done": done.unsqueeze(-1)}},
                       batch_size=[2, 3])
    days = DayReturns(rows=2, n_flights=4, reward_scale=0.01)
    # row 0: (2 + 1 + 1) / 4 ends at t=1, then 3 carries over; row 1: (2 + 8 + 10) / 4 ends at t=2
    assert days.update(batch) == pytest.approx([1.0, 5.0])
    assert days.running.tolist() == pytest.approx([3.0, 0.0])
    assert days.update(batch) == pytest.approx([(3 + 4) / 4, 5.0])


def test_training_logs_the_reward_of_each_training_day(quick_run):
    _, out, _ = quick_run
    steps, values = torch.tensor([[float(x) for x in line.split(",")]
                                  for line in (out / "medium" / "ppo" / "scalars" / "day_reward_per_aircraft.csv")
                                  .read_text().split()]).T
    assert len(values) >= 8  # 4,800 steps over 4 rows: several whole days each
    assert (steps.diff() >= 0).all() and ((values < -300) & (values > -1000)).all()  # baseline days: about -650


def test_quick_ddmarl_beats_random_on_validation(tmp_path, random_reward):
    summary = load_recipe("ddmarl").main(["--quick", "--out", str(tmp_path)])
    assert summary["method"] == "ddmarl"
    learned = summary["validation_reward_per_aircraft"]["ddmarl"]
    assert learned > random_reward + 0.04 * abs(random_reward)  # measured: about -656


def test_quick_ensemble_beats_random_and_records_its_choices(quick_ensemble, random_reward):
    _, _, summary = quick_ensemble
    learned = summary["validation_reward_per_aircraft"]["ensemble"]
    assert learned > random_reward + 0.04 * abs(random_reward)  # measured: about -600
    shares = summary["validation_arbitration"]
    assert len(shares) == 2 and abs(sum(shares) - 1) < 1e-9


def test_the_ensemble_executes_exactly_the_chosen_subpolicy_action(quick_ensemble):
    from torchrl_atc.modules.ensemble import ARBITER_ACTION, DEEP_ACTION, KBSF_ACTION
    from torchrl_atc.training.methods import ensemble
    from torchrl_atc.training.ppo import PPOConfig, make_env

    kbsf, deep, _ = quick_ensemble
    method = ensemble(kbsf, deep)
    cfg = PPOConfig()
    env = make_env(cfg, method, "validation", 2, 0, scenarios=[0, 1])
    models = method.make_models(env)
    td = env.reset()
    seen = torch.zeros(2, dtype=torch.long)
    for _ in range(150):
        with torch.no_grad():
            td = models.policy(td)
        mask = td[A, "mask"]
        choice, action = td[ARBITER_ACTION][mask], td[A, "action"][mask]
        assert torch.equal(action[choice == 0], td[KBSF_ACTION][mask][choice == 0])
        assert torch.equal(action[choice == 1], td[DEEP_ACTION][mask][choice == 1])
        seen += torch.bincount(choice, minlength=2)
        td = env.step(td)["next"]
    env.close()
    assert (seen > 0).all()  # both sub-policies were used
    # the sub-policies are frozen: only the arbitrator and its critic train
    assert all(not p.requires_grad for p in models.frozen["kbsf"].parameters())
    assert all(not p.requires_grad for p in models.frozen["deep"].parameters())


def test_checkpoint_resumes_to_the_saved_state(quick_run):
    ppo, out, summary = quick_run
    path = out / "medium" / "checkpoint.pt"
    saved = torch.load(path, weights_only=True)
    assert saved["iteration"] == summary["iterations"] and saved["frames"] == summary["frames"]
    # resuming loads every tensor exactly, then trains on from the saved counters
    actor = shared_actor(37)
    actor.load_state_dict(saved["actor"])
    for key, value in saved["actor"].items():
        assert torch.equal(actor.state_dict()[key], value)
    resumed = ppo.main(["--quick", "--out", str(out), "--resume", "--frames", str(saved["frames"] + 160)])
    assert resumed["iterations"] == saved["iteration"] + 1
    assert resumed["frames"] == saved["frames"] + 160
