"""The recipes' quick settings run end to end and leave what they promise."""

import json

import pytest
import torch

from conftest import load_recipe
from torchrl_atc.modules.kbsf import KBSFPolicy
from torchrl_atc.record import read_steps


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


def test_ablations_recipe_quick(tmp_path):
    ablations = load_recipe("ablations")
    results = ablations.main(["--quick", "--only", "band", "--out", str(tmp_path)])
    narrow, wide = (results["settings"][s.name]["methods"] for s in ablations.QUESTIONS["band"])
    # the schedule never leaves the band, so the baseline is the same in both
    assert wide["baseline"]["reward_per_aircraft"] == narrow["baseline"]["reward_per_aircraft"]
    # a wider band lets "speed up" fly faster: more fuel, less lateness
    assert wide["speed up"]["terms_per_aircraft"]["fuel"] < narrow["speed up"]["terms_per_aircraft"]["fuel"]
    assert wide["speed up"]["mean_lateness_min"] < narrow["speed up"]["mean_lateness_min"]
    assert narrow["slow down"]["gain_over_baseline_percent"] < 0 < narrow["local search"]["gain_over_baseline_percent"]
    for methods in (narrow, wide):
        picked = [m for m, row in methods.items() if row.get("picked_on_validation")]
        assert len(picked) == 1 and picked[0].startswith("kbsf width")
    md = (tmp_path / "results.md").read_text()
    assert "### low, band ± 40 m/s" in md and json.loads((tmp_path / "results.json").read_text())["questions"] == {
        "band": ["low", "low, band ± 40 m/s"]}


def test_paper_recipe_quick_is_the_readme_main_command(tmp_path, capsys):
    paper = load_recipe("paper")
    results = paper.main(["--quick", "--out", str(tmp_path)])
    table = results["presets"]["medium"]
    assert list(table) == ["baseline", "local_search", "kbsf", "ppo", "ddmarl", "ensemble"]
    md = (tmp_path / "results.md").read_text()
    assert md.startswith("`python recipes/paper.py --quick") and "| medium | ensemble |" in md
    assert "+12.1 %" in md  # the paper's ensemble gain sits beside ours
    for png in ("test_rewards.png", "action_distribution.png", "training_curves.png"):
        assert (tmp_path / png).read_bytes()[:4] == b"\x89PNG"
    steps = read_steps(tmp_path / "rollouts.mcap")
    assert len(steps) == paper.QUICK["episodes"]
    assert "logs inspect" in capsys.readouterr().out  # it says how to open the log
