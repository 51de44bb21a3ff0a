"""examples/: TorchRL's multi-agent PPO recipe, adapted to ATCEnv, trains for real."""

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
