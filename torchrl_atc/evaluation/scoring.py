"""The figures of one method from its day scores, as the paper reports them (and a few more)."""

from __future__ import annotations

import math

from torchrl_atc.evaluation.days import SITUATIONS, DayScores
from torchrl_atc.keys import ACTIONS, REWARD_TERMS
from torchrl_atc.modules.ensemble import SUBPOLICIES


def score(scores: DayScores, n_flights: int) -> dict:
    """The reward per aircraft-agent (mean and standard error over the scenarios, and each
    scenario's), the action distribution, the ATC figures behind the reward (losses of
    separation and congestion events in aircraft-steps per day, mean lateness, terms per
    aircraft), an ensemble's arbitration shares, and the Brittain & Wei conflict-only score
    (−1 per aircraft-step in loss of separation, per aircraft)."""
    per_aircraft = scores.per_aircraft(n_flights)
    n = len(per_aircraft)
    actions = scores.actions.sum(0).double()
    conflicts = scores.event("conflict")
    out = {
        "reward_per_aircraft": per_aircraft.mean().item(),
        "stderr": (per_aircraft.std().item() / math.sqrt(n)) if n > 1 else 0.0,
        "per_scenario": per_aircraft.tolist(),
        "actions": dict(zip(ACTIONS, (actions / actions.sum()).tolist())),
        "losses_of_separation": conflicts.mean().item(),
        "losses_of_separation_per_scenario": conflicts.tolist(),
        "congestion_events": scores.event("congested").mean().item(),
        "mean_lateness_min": (scores.lateness_s.sum() / scores.aircraft_steps.sum()).item() / 60.0,
        "terms_per_aircraft": dict(zip(REWARD_TERMS, (scores.reward_terms.mean(0) / n_flights).tolist())),
        "conflict_only_reward_per_aircraft": (-conflicts / n_flights).mean().item(),
    }
    if scores.arbitration is not None:
        counts = scores.arbitration.sum(0).double()  # [situations, sub-policies]
        differ = scores.arbitration_differ.sum(0).double()
        out["arbitration"] = dict(zip(SUBPOLICIES, (counts.sum(0) / counts.sum()).tolist()))
        out["arbitration_by_situation"] = {
            situation: {"share_of_aircraft_steps": (row.sum() / counts.sum()).item(),
                        **dict(zip(SUBPOLICIES, (row / row.sum().clamp_min(1)).tolist())),
                        "proposals_differ": (d.sum() / row.sum().clamp_min(1)).item(),
                        "kbsf_where_they_differ": (d[0] / d.sum().clamp_min(1)).item()}
            for situation, row, d in zip(SITUATIONS, counts, differ)}
    return out


def add_avoidable(table: dict, unavoidable: list[float]) -> None:
    """Each row's avoidable losses of separation: its own per scenario, less the scenario's
    unavoidable ones (:mod:`~torchrl_atc.evaluation.headroom`), averaged."""
    for row in table.values():
        own = row["losses_of_separation_per_scenario"]
        row["avoidable_losses_of_separation"] = sum(a - u for a, u in zip(own, unavoidable)) / len(own)


def paired(table: dict, a: str, b: str) -> dict:
    """Method ``a`` against ``b`` on the same scenarios: the mean per-scenario difference of
    their rewards per aircraft, its standard error (of the differences: the comparison the
    scenario-to-scenario spread does not blur) and their ratio."""
    d = [x - y for x, y in zip(table[a]["per_scenario"], table[b]["per_scenario"])]
    n = len(d)
    mean = sum(d) / n
    se = math.sqrt(sum((x - mean) ** 2 for x in d) / (n - 1) / n) if n > 1 else 0.0
    return {"mean": mean, "stderr": se, "paired_stderrs": mean / se if se > 0 else math.inf * (1 if mean > 0 else -1)}


def add_gains(table: dict) -> None:
    """Each row's gain over the ``"baseline"`` row in percent, as the paper reports it."""
    base = table["baseline"]["reward_per_aircraft"]
    for row in table.values():
        row["gain_over_baseline_percent"] = 100 * (row["reward_per_aircraft"] - base) / abs(base)
