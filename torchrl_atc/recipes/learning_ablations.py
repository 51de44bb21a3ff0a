"""What makes the learned methods learn: each change against the setting before it, seeded,
on validation scenarios, in pairs.

    python -m torchrl_atc.recipes.learning_ablations                        # every question, two seeds
    python -m torchrl_atc.recipes.learning_ablations --only ppo_minibatch --seeds 0,1,2
    python -m torchrl_atc.recipes.learning_ablations --quick --only kbsf_features   # a smoke run

Each question compares variants of one recipe's settings (``ppo`` or ``kbsf``), the first
being the reference. Every variant trains once per seed,
then flies the first validation scenarios greedily (the test scenarios stay for the paper's
table). The table gives each variant's reward per aircraft and losses of separation (means
over seeds and scenarios), and its paired difference to the reference: the mean over seeds
and scenarios of (variant − reference) on the same scenario with the same seed, ± its
standard error. Variants are trained at the paper pipeline's budgets unless a question says
otherwise.

Writes <out>/results.json and results.md, and keeps every run under <out>/runs/.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_atc.console.errors import exit_code
from torchrl_atc.console.options import option, parse
from torchrl_atc.data import ensure_default_source
from torchrl_atc.data.scenarios import SPLITS
from torchrl_atc.envs import ATCEnv
from torchrl_atc.evaluation import fly_days, score
from torchrl_atc.evaluation.scoring import paired
from torchrl_atc.keys import ACTIONS
from torchrl_atc.modules.kbsf import KBSFPolicy
from torchrl_atc.recipes import configs, kbsf, ppo  # the sibling recipes and their settings
from torchrl_atc.sim.config import REWARD_PRESETS
from torchrl_atc.training import methods
from torchrl_atc.training.checkpoint import RunDir

PROG = "python -m torchrl_atc.recipes.learning_ablations"


@dataclass(frozen=True)
class Variant:
    """One setting of a recipe: ``changes`` to its config, as (field, value) pairs."""

    name: str
    changes: tuple = ()


QUESTIONS = {
    "ppo_minibatch": ("ppo", [
        Variant("minibatch of 128 environment steps (every slot; the loop before)", (("minibatch_of", "steps"),)),
        Variant("minibatch of 128 aircraft transitions (RLlib's unit)"),
    ]),
    "ppo_features": ("ppo", [
        Variant("the paper's features", (("features", "paper"),)),
        Variant("+ speed offset, neighbours' relative position and straight-line closest approach",
                (("features", "straight"),)),
        Variant("+ closest pass predicted along the flight plans"),
    ]),
    "kbsf_features": ("kbsf", [
        Variant("the paper's local + neighbour vector", (("features", "raw"),)),
        Variant("compact state: lateness, speed offset, distance to go, most threatening neighbour"),
    ]),
    "kbsf_behaviour": ("kbsf", [
        Variant("random-policy samples (the paper's)"),
        Variant("speed up, half the actions random", (("behaviour", "speed_up"), ("epsilon", 0.5))),
    ]),
}
"""question → (recipe, variants, the first the reference)."""


@dataclass
class Config:
    """Which questions, on what."""

    only: list[str] = option(list(QUESTIONS), f"questions to answer, comma-separated, of {', '.join(QUESTIONS)}")
    seeds: list[int] = option([0, 1], "training seeds; every variant trains once per seed")
    validation_scenarios: int = option(8, "validation scenarios every variant flies", at_least=1,
                                     at_most=SPLITS["validation"][1])
    reward: str = option("medium", "reward preset", choices=tuple(REWARD_PRESETS))
    quick: bool = option(False, "the recipes' quick budgets and 2 validation scenarios")
    source: str | None = option(None, "traffic (default: the README's default day)")
    data_dir: str | None = option(None, "the data directory (default: $TORCHRL_ATC_DATA or the user cache)")
    out: str = option("logs/learning_ablations", "where the runs, results.json and results.md go")


def train_and_fly(recipe: str, variant: Variant, seed: int, cfg: Config, source: str, runs: Path) -> dict:
    """Train one variant with one seed; its greedy figures on the validation scenarios."""
    scenarios = list(range(cfg.validation_scenarios))
    common = dict(source=source, reward=cfg.reward, runs=str(runs), seed=seed)
    if recipe == "kbsf":
        budget = dict(configs.KBSF_QUICK) if cfg.quick else {}
        kbsf.fit(replace(kbsf.Config(**common, **budget), **dict(variant.changes)))
        env = ATCEnv(source, split="validation", scenarios=scenarios, num_scenarios=len(scenarios), reward=cfg.reward,
                     backend="inproc")
        policy = KBSFPolicy.load(RunDir(runs, "kbsf", cfg.reward).policy)
        n_flights = env.layout["flights"]
    else:
        budget = dict(configs.PPO_QUICK) if cfg.quick else {}
        train_cfg = replace(ppo.Config(**common, **budget), **dict(variant.changes))
        ppo.train(train_cfg)
        run = RunDir(runs, train_cfg.method, cfg.reward)
        method = methods.build(train_cfg.method, runs, cfg.reward, **methods.parts_of(run))
        env, policy = methods.load_trained(methods.EnvSettings(source, cfg.reward), method, run, "validation", scenarios)
        n_flights = env.base_env.layout["flights"]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        row = score(fly_days(env, policy, seed=0), n_flights)
    env.close()
    return row


def compare(rows: dict[str, list[dict]]) -> dict:
    """Per variant: means over seeds and scenarios, and the paired difference to the first."""
    names = list(rows)
    pooled = {name: {"per_scenario": [x for r in rows[name] for x in r["per_scenario"]]} for name in names}
    out = {}
    for name in names:
        values = pooled[name]["per_scenario"]
        difference = paired(pooled, name, names[0])  # (seed, scenario) pairs in the same order for every variant
        out[name] = {
            "reward_per_aircraft": sum(values) / len(values),
            "per_seed": [r["reward_per_aircraft"] for r in rows[name]],
            "losses_of_separation": sum(r["losses_of_separation"] for r in rows[name]) / len(rows[name]),
            "actions": {a: sum(r["actions"][a] for r in rows[name]) / len(rows[name]) for a in ACTIONS},
            "paired_difference": difference["mean"],
            "paired_stderr": difference["stderr"],
        }
    return out


def markdown(results: dict) -> str:
    lines = [f"{results['reward']} fuel; {results['validation_scenarios']} validation scenarios; seeds "
             f"{', '.join(map(str, results['seeds']))}. Paired difference: (variant − the first variant) on the "
             "same scenario and seed, mean ± standard error.", ""]
    for question, variants in results["questions"].items():
        lines += [f"## {question}", "", "| variant | reward / aircraft | per seed | paired difference | "
                  "LoS aircraft-steps | slow / keep / speed up |", "|---|---|---|---|---|---|"]
        for name, row in variants.items():
            shares = " / ".join(f"{row['actions'][a]:.2f}" for a in ACTIONS)
            seeds = ", ".join(f"{v:.1f}" for v in row["per_seed"])
            lines.append(f"| {name} | {row['reward_per_aircraft']:.1f} | {seeds} | {row['paired_difference']:+.1f} ± "
                         f"{row['paired_stderr']:.1f} | {row['losses_of_separation']:.0f} | {shares} |")
        lines.append("")
    return "\n".join(lines)


def run(cfg: Config, command: str) -> dict:
    unknown = set(cfg.only) - set(QUESTIONS)
    if unknown:
        raise ValueError(f"unknown questions {sorted(unknown)}; choose from {list(QUESTIONS)}")
    if cfg.quick:
        cfg = replace(cfg, validation_scenarios=2)
    source = cfg.source or ensure_default_source(cfg.data_dir)
    out = Path(cfg.out)
    start = time.perf_counter()
    answers = {}
    for question in cfg.only:
        recipe, variants = QUESTIONS[question]
        rows = {}
        for k, variant in enumerate(variants):
            rows[variant.name] = [train_and_fly(recipe, variant, seed, cfg, source,
                                                out / "runs" / question / f"variant{k}" / f"seed{seed}")
                                  for seed in cfg.seeds]
        answers[question] = compare(rows)
        print(markdown({**asdict(cfg), "questions": {question: answers[question]}}), flush=True)
    minutes = (time.perf_counter() - start) / 60
    results = {**asdict(cfg), "command": command, "minutes": minutes, "source": source, "questions": answers}
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "results.md").write_text(f"`{command}`: {minutes:.1f} min.\n\n" + markdown(results))
    print(f"{minutes:.1f} min; wrote {out / 'results.md'} and {out / 'results.json'}")
    return results


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """Answer the questions of the command line ``argv`` (results.md names it)."""
    argv = sys.argv[1:] if argv is None else argv
    run(parse(Config, argv, __doc__, prog=prog), " ".join([prog, *argv]))
    return 0


if __name__ == "__main__":
    sys.exit(exit_code(PROG, main))
