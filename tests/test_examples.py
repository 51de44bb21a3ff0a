"""examples/: TorchRL's multi-agent PPO recipe adapted to ATCEnv, and KBSF on CartPole, train for real."""

import math
import runpy
from pathlib import Path

import pytest
import torch

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.parametrize("variant", [[], ["--ippo"]], ids=["mappo", "ippo"])
def test_mappo_ippo_example_trains_and_logs(synthetic_day, tmp_path, variant):
    main = runpy.run_path(str(EXAMPLES / "mappo_ippo.py"))["main"]
    args = ["--source", synthetic_day, "--iters", "3", "--num-scenarios", "2", "--frames-per-batch", "60",
            "--max-steps", "30", "--minibatch-size", "20", "--epochs", "2", "--log-dir", str(tmp_path), *variant]
    torch.manual_seed(0)
    out = main(args)
    history = out["history"]
    assert len(history) == 3
    assert all(math.isfinite(row["eval/reward_per_aircraft"]) and row["eval/reward_per_aircraft"] < 0 for row in history)
    assert all(math.isfinite(row["train/loss_critic"]) and row["train/grad_norm"] > 0 for row in history)
    logged = list(tmp_path.rglob("reward_per_aircraft.csv"))
    assert {p.parent.name for p in logged} == {"train", "eval"}
    assert all(len(p.read_text().splitlines()) == 3 for p in logged)  # one row per iteration


def test_kbsf_learns_cartpole_through_torchrls_gym_env():
    # KBSF's modules on an env that is not ATCEnv: only their keys change (examples/kbsf_cartpole.py)
    main = runpy.run_path(str(EXAMPLES / "kbsf_cartpole.py"))["main"]
    out = main(["--samples", "10000", "--states", "200", "--episodes", "5", "--seed", "0"])
    scores = out["scores"]
    assert max(v for k, v in scores.items() if k != "random") > 3 * scores["random"]  # random: ~22 steps up
    make_env = runpy.run_path(str(EXAMPLES / "kbsf_cartpole.py"))["make_env"]
    env = make_env(7)
    rollout = env.rollout(50, out["policy"])  # a TensorDictModule that writes the action's index
    assert rollout["action"].dtype == torch.int64 and set(rollout["action"].tolist()) <= {0, 1}
    env.close()
