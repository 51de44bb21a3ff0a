"""The recipes' quick settings run end to end and leave what they promise."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch

from torchrl_atc.modules.kbsf import KBSFPolicy

RECIPES = Path(__file__).resolve().parents[1] / "recipes"


def load_recipe(name: str):
    """A recipe script as a module (recipes are scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(f"recipe_{name}", RECIPES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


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
