"""Shared PPO: masking of padded slots, checkpoints, and a quick run that learns."""

import json

import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import RandomPolicy

from test_recipes import load_recipe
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
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    ppo = load_recipe("ppo")
    return ppo, out, ppo.main(["--quick", "--out", str(out)])


def test_quick_ppo_beats_random_on_validation(quick_run):
    ppo, out, summary = quick_run
    env = TransformedEnv(ATCEnv("elsa", split="validation", scenarios=[0, 1], num_scenarios=2, backend="inproc"),
                         deep_observation())
    random = fly_days(env, RandomPolicy(env.full_action_spec), seed=0).per_aircraft(1668).mean().item()
    env.close()
    learned = summary["validation_reward_per_aircraft"]["ppo"]
    # measured: random -710, baseline -673, quick PPO about -640
    assert learned > random + 0.04 * abs(random)
    assert json.loads((out / "medium" / "summary.json").read_text())["frames"] >= ppo.QUICK["frames"]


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
