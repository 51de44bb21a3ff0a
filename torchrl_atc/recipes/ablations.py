"""Ablations: do our explanations of where the paper's ordering differs from ours hold?

    python -m torchrl_atc.recipes.ablations                      # every question, full budgets
    python -m torchrl_atc.recipes.ablations --quick --only band  # a smoke run of one question

docs/results/paper/README.md explains three differences between our table and the paper's.
Each question below tests one, on the scenarios of the paper's table (the first 30 test
scenarios of the day) with the methods that need no deep training: the baseline, the
constant policies "speed up" and "slow down", local search, and KBSF at the paper's budget
(600,000 random-policy samples, 1,000 states) at several kernel widths, plus the width the
validation scenarios pick (as the kbsf recipe does).

- ``width``: is KBSF at the width the validation picks (10) only "always speed up"? Every
  width's test score and action mix next to the constant policies, medium and low fuel.
- ``fuel``: was our first "high" (−0.02 per (m/s)²) too cheap to keep a far-sighted policy
  near the schedule? The same methods with that weight, doubled (today's "high") and
  quadrupled.
- ``band``: does the speed band (schedule ± 20 m/s) cap what low fuel lets a policy win
  back? The same methods with ± 40 m/s.
- ``centre``: does centring fuel on the scheduled speed of each stretch (ours) instead of
  the aircraft's average scheduled speed over its route (the paper's literal words,
  ``fuel_centre="mean"``) change the table? The same methods under both, medium, low and
  high fuel (high, where the mean centre charges the schedule's own speed changes most).

Writes logs/ablations/results.json and results.md (one table per setting).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

from torchrl_atc.console.errors import exit_code
from torchrl_atc.console.options import option, parse
from torchrl_atc.data import ensure_default_source
from torchrl_atc.envs import ATCEnv
from torchrl_atc.evaluation import add_gains, fly_days, score
from torchrl_atc.evaluation.report import table
from torchrl_atc.keys import SLOW_DOWN, SPEED_UP
from torchrl_atc.modules.reference import ConstantAction, LocalSearch, ScheduledBaseline
from torchrl_atc.objectives.kbsf import KBSFModel, collect_transitions
from torchrl_atc.sim.config import REWARD_PRESETS

PROG = "python -m torchrl_atc.recipes.ablations"


@dataclass(frozen=True)
class Setting:
    """A reward and simulator options to fly every method under."""

    name: str
    # a preset; RewardWeights fields as (name, value) pairs (the others at their defaults);
    # or a preset followed by such pairs, which override its weights
    reward: str | tuple = "medium"
    options: tuple = ()  # SimConfig fields to override, as (name, value) pairs

    @property
    def reward_arg(self) -> str | dict:
        """The reward as ATCEnv takes it: a preset's name, or RewardWeights fields."""
        if isinstance(self.reward, str):
            return self.reward
        if isinstance(self.reward[0], str):  # a preset and its overrides
            preset, *pairs = self.reward
            return asdict(REWARD_PRESETS[preset]) | dict(pairs)
        return dict(self.reward)


HIGH, DEAR, DEARER = (Setting(f"fuel {w:g}", (("fuel_per_mps2", w),)) for w in (-0.02, -0.04, -0.08))
MEDIUM, LOW = Setting("medium"), Setting("low", "low")
LOW_WIDE = Setting("low, band ± 40 m/s", "low", (("max_speed_offset_mps", 40.0),))
HIGH_PRESET = Setting("high", "high")  # today's "high", the same weights as DEAR
MEDIUM_MEAN, LOW_MEAN, HIGH_MEAN = (Setting(f"{p}, mean centre", (p, ("fuel_centre", "mean")))
                                    for p in ("medium", "low", "high"))
QUESTIONS = {"width": [MEDIUM, LOW], "fuel": [HIGH, DEAR, DEARER], "band": [LOW, LOW_WIDE],
             "centre": [MEDIUM, MEDIUM_MEAN, LOW, LOW_MEAN, HIGH_PRESET, HIGH_MEAN]}


@dataclass
class Budget:
    samples: int = 600_000
    states: int = 1000
    widths: list[float] = field(default_factory=lambda: [0.1, 0.3, 1.0, 3.0, 10.0])
    validation_scenarios: int = 4
    test_scenarios: int = 30
    collect_scenarios: int = 16


QUICK = Budget(samples=40_000, states=150, widths=[1.0, 10.0], validation_scenarios=2, test_scenarios=4,
               collect_scenarios=8)


def run_setting(setting: Setting, budget: Budget, source: str, seed: int = 0) -> dict:
    """Every method's test figures under ``setting`` (and KBSF's validation scores)."""
    env_kw = dict(reward=setting.reward_arg, sim_options=dict(setting.options), backend="inproc", seed=seed)

    def fly(policy, split: str, n: int, lookahead: bool = False) -> dict:
        env = ATCEnv(source, split=split, scenarios=list(range(n)), num_scenarios=n, lookahead=lookahead, **env_kw)
        row = score(fly_days(env, policy, seed=seed), env.layout["flights"])
        env.close()
        return row

    rows = {
        "baseline": fly(ScheduledBaseline(), "test", budget.test_scenarios),
        "slow down": fly(ConstantAction(SLOW_DOWN), "test", budget.test_scenarios),
        "speed up": fly(ConstantAction(SPEED_UP), "test", budget.test_scenarios),
        "local search": fly(LocalSearch(), "test", budget.test_scenarios, lookahead=True),
    }
    make_env = partial(ATCEnv, source, split="train", num_scenarios=budget.collect_scenarios, **env_kw)
    model = KBSFModel(collect_transitions(make_env, budget.samples, seed=seed), budget.states, seed)
    validation = {}
    for width in budget.widths:
        policy = model.fit(width).policy
        validation[width] = fly(policy, "validation", budget.validation_scenarios)["reward_per_aircraft"]
        rows[f"kbsf width {width:g}"] = fly(policy, "test", budget.test_scenarios)
    picked = max(budget.widths, key=lambda w: (validation[w], -w))  # a tie keeps the narrower kernel
    rows[f"kbsf width {picked:g}"]["picked_on_validation"] = True
    add_gains(rows)
    return {"reward": setting.reward_arg, "options": dict(setting.options), "methods": rows,
            "kbsf_validation_reward_per_aircraft": {f"{w:g}": v for w, v in validation.items()}}


def markdown(results: dict) -> str:
    """One table per setting, grouped by question."""
    lines = [f"Reward per aircraft-agent on {results['test_scenarios']} test scenarios of {results['source']} "
             f"(mean ± standard error); ★ the width the validation scenarios pick.", ""]
    for question, names in results["questions"].items():
        lines += [f"## {question}", ""]
        for name in names:
            rows = {f"{method}{' ★' if row.get('picked_on_validation') else ''}": row
                    for method, row in results["settings"][name]["methods"].items()}
            lines += [f"### {name}", "", *table(rows, {}), ""]
    return "\n".join(lines)


@dataclass
class Config:
    """Which questions to ask, on what."""

    only: list[str] = option(list(QUESTIONS), f"questions to answer, comma-separated, of {', '.join(QUESTIONS)}")
    quick: bool = option(False, "small budgets and 4 test scenarios")
    source: str | None = option(None, "traffic (default: the README's default day)")
    data_dir: str | None = option(None, "the data directory (default: $TORCHRL_ATC_DATA or the user cache)")
    seed: int = option(0, "seed of everything random")
    out: str = option("logs/ablations", "where results.json and results.md go")


def run(cfg: Config, command: str) -> dict:
    unknown = set(cfg.only) - set(QUESTIONS)
    if unknown:
        raise ValueError(f"unknown questions {sorted(unknown)}; choose from {list(QUESTIONS)}")
    budget = QUICK if cfg.quick else Budget()
    source = cfg.source or ensure_default_source(cfg.data_dir)
    start = time.perf_counter()
    settings = {}
    for question in cfg.only:
        for setting in QUESTIONS[question]:
            if setting.name not in settings:  # a setting shared by two questions runs once
                print(f"{question}: {setting.name}", flush=True)
                settings[setting.name] = run_setting(setting, budget, source, cfg.seed)
    minutes = (time.perf_counter() - start) / 60
    results = {"command": command, "minutes": minutes, "source": source, "seed": cfg.seed,
               "test_scenarios": budget.test_scenarios, "budget": asdict(budget),
               "questions": {q: [s.name for s in QUESTIONS[q]] for q in cfg.only}, "settings": settings}
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "results.md").write_text(f"`{command}`: {minutes:.1f} min.\n\n" + markdown(results))
    print(markdown(results))
    print(f"{minutes:.1f} min; wrote {out / 'results.md'} and {out / 'results.json'}")
    return results


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """Answer the questions of the command line ``argv`` (results.md names it)."""
    argv = sys.argv[1:] if argv is None else argv
    run(parse(Config, argv, __doc__, prog=prog), " ".join([prog, *argv]))
    return 0


if __name__ == "__main__":
    sys.exit(exit_code(PROG, main))
