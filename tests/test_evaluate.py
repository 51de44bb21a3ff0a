"""``torchrl-atc evaluate``: every method on the same held-out scenarios, with its figures."""

import json
import re

import pytest
import torch

from torchrl_atc.cli.main import main as cli
from torchrl_atc.keys import EVENTS
from torchrl_atc.record import read_steps


def test_evaluate_scores_every_method_and_writes_table_json_figures(trained, tmp_path, capsys):
    runs, _ = trained
    out, log = tmp_path / "eval", tmp_path / "ensemble.mcap"
    code = cli(["evaluate", "--methods", "baseline,speed_up,local_search,kbsf,ppo,ensemble", "--reward", "medium",
                "--split", "validation", "--episodes", "2", "--runs", str(runs), "--out", str(out),
                "--record", str(log)])
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    table = results["presets"]["medium"]
    assert list(table) == ["baseline", "speed_up", "local_search", "kbsf", "ppo", "ensemble"]
    assert table["baseline"]["actions"]["keep"] == 1.0 and table["speed_up"]["actions"]["speed_up"] == 1.0
    assert table["local_search"]["reward_per_aircraft"] > table["baseline"]["reward_per_aircraft"]
    assert len(table["kbsf"]["per_scenario"]) == 2 and table["kbsf"]["stderr"] > 0
    shares = table["ensemble"]["arbitration"]
    assert abs(shares["kbsf"] + shares["deep_marl"] - 1) < 1e-9
    by_situation = table["ensemble"]["arbitration_by_situation"]
    assert sum(row["share_of_aircraft_steps"] for row in by_situation.values()) == pytest.approx(1)
    overall = sum(row["share_of_aircraft_steps"] * row["kbsf"] for row in by_situation.values())
    assert overall == pytest.approx(shares["kbsf"])  # the situations split the same choices
    for row in by_situation.values():
        assert 0 < row["proposals_differ"] <= 1 and 0 <= row["kbsf_where_they_differ"] <= 1
    # hurrying all day costs fuel and wins back lateness; local search trades them step by step
    speed_up, baseline = table["speed_up"], table["baseline"]
    assert speed_up["terms_per_aircraft"]["fuel"] < baseline["terms_per_aircraft"]["fuel"] == 0.0
    assert speed_up["mean_lateness_min"] < baseline["mean_lateness_min"]
    md = (out / "results.md").read_text()
    assert "| medium | ensemble |" in md and md in capsys.readouterr().out
    assert "| medium | ensemble | threatened |" in md  # where the ensemble uses which
    assert "paper's gain" not in md  # no paper figures given: no empty column
    for png in ("test_rewards.png", "action_distribution.png", "training_curves.png"):  # the last from the logs
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    days = read_steps(log)
    assert sorted(days) == [("medium", 0), ("medium", 1)]  # the last method's two days, under their preset
    recorded = sum(float(st["events"][:, EVENTS.index("conflict")].sum()) for seq in days.values() for st in seq)
    assert recorded == pytest.approx(2 * table["ensemble"]["losses_of_separation"])  # the ensemble's, not another's
    assert table["ensemble"]["losses_of_separation"] != table["kbsf"]["losses_of_separation"]


def test_evaluate_names_every_missing_run_before_flying_anything(tmp_path, capsys):
    code = cli(["evaluate", "--methods", "baseline,kbsf,ensemble", "--reward", "medium,low", "--runs", str(tmp_path),
                "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1  # one line
    named = [err.index(str(tmp_path / run)) for run in ("kbsf/medium/kbsf.pt", "kbsf/low/kbsf.pt",
                                                         "ppo/medium/checkpoint.pt", "ensemble/low/checkpoint.pt")]
    assert named == sorted(named)  # in the order they are to be trained
    for method, preset in (("kbsf", "low"), ("ppo", "medium"), ("ensemble", "medium")):
        assert f"(torchrl-atc train {method} --reward {preset} --runs {tmp_path})" in err
    assert "ddmarl" not in err and not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, message", [
    (["--reward", "medium,hgih"], "unknown reward presets hgih; choose from"),
    (["--split", "tset"], "unknown split 'tset'; choose from train, validation, test"),
    (["--episodes", "31"], "episodes must be 1 to 30 (the scenarios of test), got 31"),
    (["--jobs", "0"], "--jobs must be at least 1, got 0"),
    (["--record-method", "kbsf"], "--record-method names the method that --record FILE logs"),
    (["--record", "x.mcap", "--record-method", "ppo"], "the method to record must be one of those flown"),
])
def test_evaluate_refuses_a_mistake_in_one_line_before_anything_runs(argv, message, tmp_path, capsys):
    code = cli(["evaluate", "--methods", "baseline,kbsf", "--runs", str(tmp_path), "--out", str(tmp_path / "out"),
                *argv])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "out").exists() and not (tmp_path / "x.mcap").exists()


def test_evaluate_refuses_an_unknown_method_in_one_line(capsys):
    assert cli(["evaluate", "--methods", "baseline,magic"]) == 2
    from torchrl_atc.evaluation.registry import METHODS

    assert capsys.readouterr().err.strip() == (
        f"torchrl-atc evaluate: error: unknown methods magic; choose from {', '.join(METHODS)}")
    assert "planner" in METHODS and "speed_up" in METHODS


def test_an_ensemble_is_evaluated_with_the_sub_policies_it_was_trained_with(trained, tmp_path):
    import shutil

    from torchrl_atc.evaluation.compare import evaluate

    runs, _ = trained
    alone = tmp_path / "runs"
    shutil.copytree(runs / "ensemble", alone / "ensemble")  # no kbsf/ or ppo/ runs beside it
    # flown here with two torch threads, and in a process of its own with one (--jobs 2): the same days
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        both = [evaluate(["ensemble", "baseline"], ["medium"], "validation", 1, root, progress=False, headroom=False,
                         jobs=jobs)["presets"]["medium"]["ensemble"] for root, jobs in ((runs, 1), (alone, 2))]
    finally:
        torch.set_num_threads(threads)
    assert both[0] == both[1]


def test_evaluate_shows_a_bar_per_method_over_the_days_on_stderr(synthetic_day, tmp_path, capsys):
    from torchrl_atc.evaluation.compare import evaluate

    results = evaluate(["baseline", "speed_up"], ["medium"], "validation", 2, tmp_path, synthetic_day)
    captured = capsys.readouterr()
    assert captured.out == ""
    bars = captured.err.replace("\r", "\n")
    for label in ("unavoidable losses of separation: 100%", "medium baseline: 100%", "medium speed_up: 100%"):
        assert label in bars
    assert re.search(r"2/2 \[.*, step \d+\]", bars)  # days, and the step reached beside them
    assert len(results["presets"]["medium"]["speed_up"]["per_scenario"]) == 2
    evaluate(["baseline"], ["medium"], "validation", 1, tmp_path, synthetic_day, progress=False)
    assert capsys.readouterr().err == ""
