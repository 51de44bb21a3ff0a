"""The ensemble's arbitrator taught by the planner: the teacher's targets, the confidence, and
the recipe's quick run (``torchrl-atc paper --quick`` trains it)."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_atc.cli.main import main
from torchrl_atc.evaluation.compare import fly_method
from torchrl_atc.evaluation.registry import Target
from torchrl_atc.keys import MASK, PLAN
from torchrl_atc.modules.ensemble import (ARBITER_ACTION, DEEP_ACTION, KBSF_ACTION, PlannerArbiter, prefer_kbsf,
                                          teacher_targets)
from torchrl_atc.modules.ppo import categorical_actor, mlp
from torchrl_atc.recipes import arbiter, configs
from torchrl_atc.training import checkpoint
from torchrl_atc.training.checkpoint import RunDir


def _step():
    """One step of 6 slots: (KBSF, deep, planner) actions; the last slot is empty."""
    kbsf = torch.tensor([[2, 2, 2, 2, 0, 2]])
    deep = torch.tensor([[2, 1, 1, 0, 1, 1]])
    plan = torch.tensor([[1, 2, 1, 1, 1, 1]])
    mask = torch.tensor([[True, True, True, True, True, False]])
    return TensorDict({KBSF_ACTION: kbsf, DEEP_ACTION: deep, PLAN: plan, MASK: mask}, batch_size=[1])


def test_the_teacher_labels_only_the_choices_that_matter_and_it_can_judge():
    td = _step()
    where, target = teacher_targets(td)
    # slot 0: the proposals agree; 1: the planner takes KBSF's; 2: deep's; 3: neither (the third action);
    # 4: deep's; 5: an empty slot
    assert where.tolist() == [[False, True, True, False, True, False]]
    assert target[where].tolist() == [0, 1, 1]
    assert PlannerArbiter()(td).get(ARBITER_ACTION).tolist() == [[0, 0, 1, 0, 1, 0]]  # KBSF wherever it says nothing


def test_the_confidence_hands_deep_marl_exactly_the_aircraft_above_it():
    torch.manual_seed(0)
    actor = categorical_actor(mlp(5, 2, hidden=16), in_keys=[("aircraft", "x")], action_key=ARBITER_ACTION)
    x = torch.randn(400, 5) * 3
    with torch.no_grad():
        actor.module[0].module[-1].weight.mul_(30)  # probabilities spread from near 0 to near 1
        p_deep = actor.module[0].module(x).softmax(-1)[:, 1]
        for tau in (0.5, 0.8, 0.99):
            shifted = categorical_actor(mlp(5, 2, hidden=16), in_keys=[("aircraft", "x")], action_key=ARBITER_ACTION)
            shifted.load_state_dict(actor.state_dict())
            prefer_kbsf(shifted, tau)
            greedy = shifted.module[0].module(x).argmax(-1)
            assert torch.equal(greedy == 1, p_deep > tau)
            assert 0 < (p_deep > tau).sum() < len(x)  # both sides of the threshold are tested


def test_too_many_training_scenarios_are_refused_in_one_line(tmp_path, capsys):
    assert main(["train", "ensemble_taught", "--runs", str(tmp_path), "--rounds", "4", "--days", "300"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--rounds × --days = 1200 training scenarios, more than the 1000" in err
    assert not (tmp_path / arbiter.NAME).exists()


@pytest.fixture(scope="module")
def taught(trained):
    runs, summaries = trained
    return RunDir(runs, arbiter.NAME, "medium"), summaries[arbiter.NAME]


def test_quick_taught_arbitrator_predicts_the_teacher_on_days_it_has_not_seen(taught):
    _, summary = taught
    rounds = summary["rounds"]
    assert len(rounds) == configs.ARBITER_QUICK["rounds"] and rounds[-1]["rows"] > rounds[0]["rows"] > 1000
    later = rounds[-1]
    # better than always naming the commoner choice of that round's teacher (measured: 0.84 against 0.56)
    assert later["teacher_agreement"] > max(later["labelled_deep_share"], 1 - later["labelled_deep_share"]) + 0.05


def test_quick_taught_arbitrator_keeps_the_confidence_validation_picked(taught):
    run, summary = taught
    scores = {tau: summary["validation"][f"confidence {tau:g}"]["reward_per_aircraft"]
              for tau in configs.ARBITER_QUICK["confidences"]}
    assert summary["confidence"] == max(scores, key=scores.get)
    saved = checkpoint.load(run.checkpoint)
    assert saved["confidence"] == summary["confidence"] and saved["rounds"] == configs.ARBITER_QUICK["rounds"]
    assert set(summary["validation_vs_kbsf"]) == {f"confidence {tau:g}" for tau in configs.ARBITER_QUICK["confidences"]}


def test_evaluation_flies_the_taught_arbitrator_with_its_confidence(taught, trained):
    # the registry's ensemble_taught, flown on the validation days that picked τ, scores what the
    # recipe measured at that τ: the checkpoint carries it
    _, summary = taught
    n = configs.ARBITER_QUICK["validation_scenarios"]
    row = fly_method(arbiter.NAME, Target("medium", "validation", tuple(range(n)), trained[0], "elsa"))
    assert row["reward_per_aircraft"] == pytest.approx(summary["validation"][arbiter.NAME]["reward_per_aircraft"])
    if summary["confidence"] != 0.5:
        assert row["reward_per_aircraft"] != pytest.approx(summary["validation"]["confidence 0.5"]["reward_per_aircraft"])
