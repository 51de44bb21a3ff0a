"""The recipes' quick settings run end to end and leave what they promise."""

import json

import pytest
import torch

from conftest import load_recipe
from torchrl_atc.modules.kbsf import KBSFPolicy

def test_kbsf_recipe_quick(tmp_path):
    kbsf = load_recipe("kbsf")
    summary = kbsf.main(["--quick", "--out", str(tmp_path)])
    out = tmp_path / "medium"
    policy = KBSFPolicy.load(out / "kbsf.pt")
    grid = json.loads((out / "grid.json").read_text())
    assert [g["width"] for g in grid] == kbsf.QUICK["widths"]
    best = max(grid, key=lambda g: g["validation_reward_per_aircraft"])
    assert summary["best_width"] == best["width"] == pytest.approx(float(policy.width))
    scores = summary["validation_reward_per_aircraft"]
    assert scores["local_search"] > scores["baseline"]
    assert json.loads((out / "summary.json").read_text())["samples"] == kbsf.QUICK["samples"]
    assert any(out.rglob("*.csv"))  # TorchRL's CSV logger wrote the grid
    assert torch.isfinite(policy.q).all()
