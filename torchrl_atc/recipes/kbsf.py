"""KBSF on a real day, end to end: collect → fit → grid search → save → evaluate.

    torchrl-atc train kbsf                 # the paper's budget: 600,000 samples, 1,000 states
    torchrl-atc train kbsf --quick         # a one-minute smoke run
    torchrl-atc train kbsf --reward low --widths 1,3,10

``torchrl-atc train kbsf`` runs this recipe as ``python -m torchrl_atc.recipes.kbsf``.

1. Collect transitions of a behaviour policy (random, as the paper) on training scenarios (a TorchRL Collector).
2. Standardise the KBSF features and pick representative states by k-means.
3. For each kernel width (the paper: a grid from 0.001 to 1000), build the kernel MDP,
   solve it by policy iteration and fly the validation scenarios with its greedy policy.
4. Keep the best width; save the policy (tensors only) and every candidate's score.
5. Compare it with the scheduled baseline, local search and the constant policies on the validation scenarios.

Outputs go to <runs>/kbsf/<reward>/: kbsf.pt, grid.json, summary.json, and the logger's files.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from functools import partial

import torch
from tqdm import tqdm

from torchrl_atc.console.errors import exit_code
from torchrl_atc.console.options import parse
from torchrl_atc.envs import ATCEnv
from torchrl_atc.evaluation import fly_days
from torchrl_atc.keys import SLOW_DOWN, SPEED_UP
from torchrl_atc.modules.reference import ConstantAction, LocalSearch, Perturbed, ScheduledBaseline
from torchrl_atc.objectives.kbsf import KBSFModel, collect_transitions
from torchrl_atc.progress import progress_bar
from torchrl_atc.recipes.configs import KBSF_PRESETS as PRESETS, KBSFConfig as Config
from torchrl_atc.training import checkpoint
from torchrl_atc.training.checkpoint import RunDir

PROG = "python -m torchrl_atc.recipes.kbsf"


def fit(cfg: Config) -> dict:
    """Collect, fit every width, keep the best on validation; returns the summary."""
    run = RunDir(cfg.runs, "kbsf", cfg.reward).create()
    logger = run.logger(cfg.logger)  # first: a logger whose package is missing is refused before any work
    torch.manual_seed(cfg.seed)

    # 1. transitions of the behaviour policy (random by default) on training scenarios
    start = time.perf_counter()
    make_env = partial(ATCEnv, cfg.source, split="train", num_scenarios=cfg.collect_scenarios,
                       reward=cfg.reward, backend="inproc", seed=cfg.seed, lookahead=cfg.behaviour == "local_search")
    samples = collect_transitions(make_env, cfg.samples, seed=cfg.seed, progress=True, policy=behaviour(cfg),
                                  features=cfg.features)
    collect_s = time.perf_counter() - start

    # 2. standardisation and representative states
    model = KBSFModel(samples, n_states=cfg.states, seed=cfg.seed, features=cfg.features)
    print(f"{len(samples)} transitions in {collect_s:.1f} s; k-means to {len(model.centres)} states in {model.kmeans_seconds:.1f} s")

    # 3. grid search over the kernel width on validation scenarios
    validation = ATCEnv(cfg.source, split="validation", scenarios=list(range(cfg.validation_scenarios)),
                        num_scenarios=cfg.validation_scenarios, reward=cfg.reward, backend="inproc", lookahead=True)
    n_flights = validation.layout["flights"]

    def validation_reward(policy) -> float:
        return fly_days(validation, policy, seed=cfg.seed).per_aircraft(n_flights).mean().item()

    grid = []
    for i, width in enumerate(progress_bar(cfg.widths, desc="kernel widths")):
        fitted = model.fit(width)
        reward = validation_reward(fitted.policy)
        grid.append({"width": width, "validation_reward_per_aircraft": reward, "iterations": fitted.iterations,
                     "kernel_seconds": fitted.kernel_seconds, "solve_seconds": fitted.solve_seconds})
        logger.log_scalar("validation_reward_per_aircraft", reward, step=i)
        logger.log_scalar("width", width, step=i)
        tqdm.write(f"width {width:g}: {reward:.1f} per aircraft")
        if reward > max((g["validation_reward_per_aircraft"] for g in grid[:-1]), default=-float("inf")):
            # a tie keeps the narrower kernel (the more local policy)
            best, best_policy = grid[-1], fitted.policy

    # 4. save the best policy and every candidate's score
    checkpoint.save(best_policy.state_dict(), run.policy)
    run.grid.write_text(json.dumps(grid, indent=2))

    # 5. against the paper's two simplest benchmarks and the constant policies, on the same scenarios
    references = {"baseline": ScheduledBaseline(), "local_search": LocalSearch(),
                  "speed_up": ConstantAction(SPEED_UP), "slow_down": ConstantAction(SLOW_DOWN)}
    scores = {name: validation_reward(policy) for name, policy in references.items()}
    scores["kbsf"] = best["validation_reward_per_aircraft"]
    validation.close()
    base = scores["baseline"]
    summary = {
        "config": asdict(cfg),
        "source": validation.layout["source"],
        "samples": len(samples),
        "best_width": best["width"],
        "validation_reward_per_aircraft": scores,
        "gain_over_baseline_percent": {name: 100 * (value - base) / abs(base) for name, value in scores.items()},
        "beats_best_constant": scores["kbsf"] > max(scores["speed_up"], scores["slow_down"], base),
        "collect_seconds": collect_s,
        "kmeans_seconds": model.kmeans_seconds,
    }
    run.write_summary(summary)
    print(json.dumps(summary["validation_reward_per_aircraft"], indent=2))
    print(f"best width {best['width']:g}; policy, grid and summary in {run.path}/")
    return summary


def behaviour(cfg: Config):
    """The behaviour policy of the samples (None: TorchRL's random policy)."""
    if cfg.behaviour == "random":
        return None
    base = ConstantAction(SPEED_UP) if cfg.behaviour == "speed_up" else LocalSearch()
    return Perturbed(base, cfg.epsilon, cfg.seed)


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """Fit with the settings of the command line ``argv``."""
    fit(parse(Config, argv, __doc__, PRESETS, prog=prog))
    return 0


if __name__ == "__main__":
    sys.exit(exit_code(PROG, main))
