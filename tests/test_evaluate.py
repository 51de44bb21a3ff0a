"""``torchrl-atc evaluate``: every method on the same held-out scenarios, with its figures."""

import json

from torchrl_atc.cli.main import main as cli
from torchrl_atc.record import read_steps


def test_evaluate_scores_every_method_and_writes_table_json_figures(trained, tmp_path, capsys):
    root, _ = trained
    out, log = tmp_path / "eval", tmp_path / "ensemble.mcap"
    code = cli(["evaluate", "--methods", "baseline,local_search,kbsf,ppo,ensemble", "--fuel", "medium",
                "--split", "validation", "--episodes", "2", "--checkpoints", str(root), "--out", str(out),
                "--record", str(log)])
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    table = results["presets"]["medium"]
    assert list(table) == ["baseline", "local_search", "kbsf", "ppo", "ensemble"]
    assert table["baseline"]["gain_over_baseline_percent"] == 0.0
    assert table["baseline"]["actions"]["keep"] == 1.0
    assert table["local_search"]["reward_per_aircraft"] > table["baseline"]["reward_per_aircraft"]
    assert len(table["kbsf"]["per_scenario"]) == 2 and table["kbsf"]["stderr"] > 0
    shares = table["ensemble"]["arbitration"]
    assert abs(shares["kbsf"] + shares["deep_marl"] - 1) < 1e-9
    for row in table.values():  # the conflict-only score is -LoS aircraft-steps per aircraft
        assert abs(row["conflict_only_reward_per_aircraft"] + row["losses_of_separation"] / 1668) < 1e-9
    md = (out / "results.md").read_text()
    assert "| medium | ensemble |" in md and md in capsys.readouterr().out
    for png in ("test_rewards.png", "action_distribution.png", "training_curves.png"):  # the last from the logs
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    assert sum(len(v) for v in read_steps(log).values()) > 600  # the ensemble's two days
