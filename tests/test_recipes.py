"""The recipes' quick settings run end to end and leave what they promise."""

import json
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch

from torchrl_atc.cli.main import main as cli
from torchrl_atc.console.options import parse
from torchrl_atc.modules.kbsf import KBSFPolicy
from torchrl_atc.recipes import ablations, configs, kbsf, learning_ablations, ppo
from torchrl_atc.record import read_steps
from torchrl_atc.sim.config import REWARD_PRESETS, SimConfig
from torchrl_atc.training.checkpoint import RunDir


def test_kbsf_recipe_quick(trained):
    # the paper recipe's quick KBSF run: kbsf.fit with configs.KBSF_QUICK on the ELSA day, what
    # `torchrl-atc train kbsf --quick` runs (the options' parsing is tested below)
    runs, summaries = trained
    run = RunDir(runs, "kbsf", "medium")
    summary = summaries["kbsf"]
    policy = KBSFPolicy.load(run.policy)
    grid = json.loads(run.grid.read_text())
    assert [g["width"] for g in grid] == configs.KBSF_QUICK["widths"]
    best = max(grid, key=lambda g: g["validation_reward_per_aircraft"])
    assert summary["best_width"] == best["width"] == pytest.approx(float(policy.width))
    scores = summary["validation_reward_per_aircraft"]
    assert scores["local_search"] > scores["baseline"]
    assert summary["samples"] == configs.KBSF_QUICK["samples"]
    assert run.scalars("validation_reward_per_aircraft") is not None  # TorchRL's CSV logger wrote the grid
    assert torch.isfinite(policy.q).all()


def test_recipe_options_come_from_the_config_with_help_and_presets(capsys):
    cfg = parse(kbsf.Config, ["--quick", "--states", "77", "--widths", "0.5,2"], presets={"quick": (configs.KBSF_QUICK, "q")})
    assert (cfg.samples, cfg.states, cfg.widths) == (configs.KBSF_QUICK["samples"], 77, [0.5, 2.0])  # explicit wins
    with pytest.raises(SystemExit):
        kbsf.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--validation-scenarios INT validation scenarios that score each width (default: 4)" in text
    assert "--quick a smoke-test budget: 20 s on the ELSA day, 28 s on so6:italy (2 cores) (samples=40000," in text
    with pytest.raises(SystemExit):
        kbsf.main(["--states", "many"])
    assert "invalid int value: 'many'" in capsys.readouterr().err


def test_the_csv_logger_of_a_run_is_torchrls_and_reads_back(tmp_path):
    run = RunDir(tmp_path, "ppo", "medium").create()
    logger = run.logger("csv")
    for step, value in ((0, -650.0), (160, -640.5)):
        logger.log_scalar("day_reward_per_aircraft", value, step=step)
    assert type(logger).__name__ == "CSVLogger"
    assert np.array_equal(run.scalars("day_reward_per_aircraft"), [[0, -650.0], [160, -640.5]])


@pytest.mark.parametrize("method, work", [("ppo", (ppo.methods, "build")), ("kbsf", (kbsf, "collect_transitions"))])
def test_a_logger_whose_package_is_missing_is_one_line_before_any_work(method, work, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "wandb", None)  # not installed, even where it is

    def started(*args, **kwargs):
        raise AssertionError("training started")

    monkeypatch.setattr(*work, started)
    assert cli(["train", method, "--logger", "wandb", "--runs", str(tmp_path)]) == 2
    assert capsys.readouterr().err == (f"torchrl-atc train {method}: error: the wandb logger needs the wandb package, "
                                       "which is not installed: pip install wandb\n")
    with pytest.raises(SystemExit):
        cli(["train", method, "--logger", "neptune"])
    assert "argument --logger: invalid choice: 'neptune'" in capsys.readouterr().err


@pytest.mark.slow  # about a minute each; the default suite must stay under 15 min on 2 cores
def test_ablations_recipe_quick(tmp_path, data_dir):
    assert ablations.main(["--quick", "--only", "band", "--out", str(tmp_path)]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    narrow, wide = (results["settings"][s.name]["methods"] for s in ablations.QUESTIONS["band"])
    # the schedule never leaves the band, so the baseline flies the same days in both (the
    # environments' slot counts differ with the band, and so the order of float32 sums)
    assert wide["baseline"]["reward_per_aircraft"] == pytest.approx(narrow["baseline"]["reward_per_aircraft"], rel=1e-9)
    # a wider band lets "speed up" fly faster: more fuel, less lateness
    assert wide["speed up"]["terms_per_aircraft"]["fuel"] < narrow["speed up"]["terms_per_aircraft"]["fuel"]
    assert wide["speed up"]["mean_lateness_min"] < narrow["speed up"]["mean_lateness_min"]
    assert narrow["slow down"]["gain_over_baseline_percent"] < 0 < narrow["local search"]["gain_over_baseline_percent"]
    for methods in (narrow, wide):
        picked = [m for m, row in methods.items() if row.get("picked_on_validation")]
        assert len(picked) == 1 and picked[0].startswith("kbsf width")
    md = (tmp_path / "results.md").read_text()
    assert "### low, band ± 40 m/s" in md and results["questions"] == {"band": ["low", "low, band ± 40 m/s"]}


def test_an_ablation_reward_can_be_a_preset_with_overrides():
    low_mean = ablations.Setting("low, mean centre", ("low", ("fuel_centre", "mean")))
    weights = SimConfig().with_reward(low_mean.reward_arg).reward
    assert weights == replace(REWARD_PRESETS["low"], fuel_centre="mean") != REWARD_PRESETS["low"]
    assert ablations.Setting("dear", (("fuel_per_mps2", -0.04),)).reward_arg == {"fuel_per_mps2": -0.04}


@pytest.mark.slow  # six settings, about three minutes
def test_ablations_centre_quick_charges_the_schedule_only_under_the_mean_centre(tmp_path, data_dir):
    assert ablations.main(["--quick", "--only", "centre", "--out", str(tmp_path)]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    baseline = {s.name: results["settings"][s.name]["methods"]["baseline"] for s in ablations.QUESTIONS["centre"]}
    # the baseline flies the same days under every reward: only its fuel term changes
    for row in baseline.values():
        assert row["losses_of_separation"] == baseline["medium"]["losses_of_separation"]
        assert row["terms_per_aircraft"]["delay"] == pytest.approx(baseline["medium"]["terms_per_aircraft"]["delay"])
    # centred on the schedule, flying it costs no fuel; centred on the route's mean, its speed
    # changes from stretch to stretch do, at the preset's own weight (low 1/5 of medium, high 4 times)
    fuel = {name: row["terms_per_aircraft"]["fuel"] for name, row in baseline.items()}
    assert fuel["medium"] == fuel["low"] == fuel["high"] == 0 > fuel["medium, mean centre"]
    for preset in ("low", "high"):
        scale = REWARD_PRESETS[preset].fuel_per_mps2 / REWARD_PRESETS["medium"].fuel_per_mps2
        assert fuel[f"{preset}, mean centre"] == pytest.approx(fuel["medium, mean centre"] * scale)
    assert "### high, mean centre" in (tmp_path / "results.md").read_text()


@pytest.mark.slow  # about a minute each; the default suite must stay under 15 min on 2 cores
def test_learning_ablations_recipe_quick_pairs_each_variant_with_the_reference(tmp_path, data_dir):
    argv = ["--quick", "--only", "kbsf_features", "--seeds", "0", "--out", str(tmp_path)]
    assert learning_ablations.main(argv) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    raw, compact = (results["questions"]["kbsf_features"][v.name] for v in learning_ablations.QUESTIONS["kbsf_features"][1])
    assert raw["paired_difference"] == 0 and raw["paired_stderr"] == 0  # the first variant is the reference
    assert compact["paired_difference"] == pytest.approx(compact["reward_per_aircraft"] - raw["reward_per_aircraft"])
    assert len(compact["per_seed"]) == 1 and sum(compact["actions"].values()) == pytest.approx(1)
    # each variant trained with its own settings, in its own run folder
    runs = tmp_path / "runs" / "kbsf_features"
    assert [KBSFPolicy.load(RunDir(runs / f"variant{k}" / "seed0", "kbsf", "medium").policy).features
            for k in (0, 1)] == ["raw", "compact"]
    assert "## kbsf_features" in (tmp_path / "results.md").read_text()


def test_paper_recipe_quick_is_the_readme_main_command(paper_quick):
    tmp_path, results, printed = paper_quick
    table = results["presets"]["medium"]
    assert list(table) == ["baseline", "speed_up", "slow_down", "local_search", "kbsf", "ppo", "ddmarl",
                           "ensemble", "ensemble_taught"]  # every method against the baseline; no planner (slowest)
    assert printed.startswith("traffic: elsa; trains kbsf, ppo, ddmarl, ensemble, ensemble_taught for medium fuel on "
                              f"quick budgets, then flies 9 methods on 4 test scenarios (about "
                              f"{configs.QUICK_MINUTES['elsa']:g} min on 2 idle cores)")  # what, and how long
    assert set(table["ensemble_taught"]["arbitration"]) == {"kbsf", "deep_marl"}  # flown as an ensemble
    unavoidable = results["unavoidable_losses_of_separation"]
    assert len(unavoidable) == configs.PAPER_QUICK["episodes"]
    for row in table.values():  # no policy goes below what no speed choice can prevent
        assert all(los >= u for los, u in zip(row["losses_of_separation_per_scenario"], unavoidable))
    assert set(results["paired"]["medium"]) >= {"ensemble - kbsf", "ensemble - ppo", "kbsf - speed_up",
                                                "ensemble_taught - kbsf", "ensemble_taught - ensemble"}
    md = (tmp_path / "results.md").read_text()
    assert md.startswith("`torchrl-atc paper --quick") and "| medium | ensemble |" in md
    assert "+12.1 %" in md  # the paper's ensemble gain sits beside ours
    for png in ("test_rewards.png", "action_distribution.png", "training_curves.png"):
        assert (tmp_path / png).read_bytes()[:4] == b"\x89PNG"
    steps = read_steps(tmp_path / "rollouts.mcap")
    assert sorted(steps) == [("medium", s) for s in range(4)]
    assert "logs inspect" in printed  # it says how to open the log


@pytest.mark.parametrize("ensemble", ["ensemble", "ensemble_taught"])
def test_an_ensemble_without_its_parts_names_both_and_their_commands_before_any_work(ensemble, tmp_path, capsys):
    assert cli(["train", ensemble, "--runs", str(tmp_path), "--reward", "low"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.index("kbsf.pt") < err.index("checkpoint.pt")
    for method in ("kbsf", "ppo"):
        assert f"(torchrl-atc train {method} --reward low --runs {tmp_path})" in err
    assert not RunDir(tmp_path, ensemble, "low").checkpoint.exists()
