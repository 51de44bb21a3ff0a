"""KBSF on a real day, end to end: collect → fit → grid search → save → evaluate.

    python recipes/kbsf.py                 # the paper's budget: 600,000 samples, 1,000 states
    python recipes/kbsf.py --quick         # a one-minute smoke run
    python recipes/kbsf.py --reward low --widths 1,3,10

1. Collect random-policy transitions on training scenarios (a TorchRL Collector).
2. Standardise the KBSF features and pick representative states by k-means.
3. For each kernel width (the paper: a grid from 0.001 to 1000), build the kernel MDP,
   solve it by policy iteration and fly the validation scenarios with its greedy policy.
4. Keep the best width; save the policy (tensors only) and every candidate's score.
5. Compare it with the scheduled baseline and local search on the validation scenarios.

Outputs go to logs/kbsf/<reward>/: kbsf.pt, grid.json, summary.json, and TorchRL CSV logs.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import torch
from torchrl.record.loggers import CSVLogger
from tqdm import tqdm

from torchrl_atc.envs import ATCEnv
from torchrl_atc.evaluation import fly_days
from torchrl_atc.modules.reference import LocalSearch, ScheduledBaseline
from torchrl_atc.objectives.kbsf import KBSFModel, collect_random_transitions, width_grid


@dataclass
class Config:
    source: str | None = None  # elsa when its file is in the data dir, else so6:italy
    reward: str = "medium"
    samples: int = 600_000
    states: int = 1000
    widths: list[float] = field(default_factory=lambda: width_grid().tolist())
    validation_scenarios: int = 4
    collect_scenarios: int = 16  # scenarios stepped at once while collecting
    seed: int = 0
    out: str = "logs/kbsf"


QUICK = dict(samples=40_000, states=150, widths=[1.0, 3.0, 10.0], validation_scenarios=2, collect_scenarios=8)


def parse_args(argv=None) -> Config:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    defaults = Config()
    p.add_argument("--source", default=defaults.source)
    p.add_argument("--reward", default=defaults.reward, help="high, medium, low or conflict_only")
    p.add_argument("--samples", type=int, default=None)
    p.add_argument("--states", type=int, default=None)
    p.add_argument("--widths", default=None, help="comma-separated kernel widths (standardised units)")
    p.add_argument("--validation-scenarios", type=int, default=None)
    p.add_argument("--seed", type=int, default=defaults.seed)
    p.add_argument("--out", default=defaults.out)
    p.add_argument("--quick", action="store_true", help="a small budget that runs in about a minute")
    args = p.parse_args(argv)
    cfg = Config(source=args.source, reward=args.reward, seed=args.seed, out=args.out, **(QUICK if args.quick else {}))
    for name in ("samples", "states", "validation_scenarios"):
        if getattr(args, name) is not None:
            setattr(cfg, name, getattr(args, name))
    if args.widths:
        cfg.widths = [float(w) for w in args.widths.split(",")]
    return cfg


def main(argv=None) -> dict:
    cfg = parse_args(argv)
    out = Path(cfg.out) / cfg.reward
    out.mkdir(parents=True, exist_ok=True)
    logger = CSVLogger(exp_name="kbsf", log_dir=str(out))
    torch.manual_seed(cfg.seed)

    # 1. random-policy transitions on training scenarios
    start = time.perf_counter()
    make_env = partial(ATCEnv, cfg.source, split="train", num_scenarios=cfg.collect_scenarios,
                       reward=cfg.reward, backend="inproc", seed=cfg.seed)
    samples = collect_random_transitions(make_env, cfg.samples, seed=cfg.seed, progress=True)
    collect_s = time.perf_counter() - start

    # 2. standardisation and representative states
    model = KBSFModel(samples, n_states=cfg.states, seed=cfg.seed)
    print(f"{len(samples)} transitions in {collect_s:.1f} s; k-means to {len(model.centres)} states in {model.kmeans_seconds:.1f} s")

    # 3. grid search over the kernel width on validation scenarios
    validation = ATCEnv(cfg.source, split="validation", scenarios=list(range(cfg.validation_scenarios)),
                        num_scenarios=cfg.validation_scenarios, reward=cfg.reward, backend="inproc", lookahead=True)
    n_flights = validation.layout["flights"]

    def score(policy) -> float:
        return fly_days(validation, policy, seed=cfg.seed).per_aircraft(n_flights).mean().item()

    grid = []
    for i, width in enumerate(tqdm(cfg.widths, desc="kernel widths")):
        fit = model.fit(width)
        reward = score(fit.policy)
        grid.append({"width": width, "validation_reward_per_aircraft": reward, "iterations": fit.iterations,
                     "kernel_seconds": fit.kernel_seconds, "solve_seconds": fit.solve_seconds})
        logger.log_scalar("validation_reward_per_aircraft", reward, step=i)
        logger.log_scalar("width", width, step=i)
        tqdm.write(f"width {width:g}: {reward:.1f} per aircraft")
        if reward > max((g["validation_reward_per_aircraft"] for g in grid[:-1]), default=-float("inf")):
            # a tie keeps the narrower kernel (the more local policy)
            best, best_policy = grid[-1], fit.policy

    # 4. save the best policy and every candidate's score
    best_policy.save(out / "kbsf.pt")
    (out / "grid.json").write_text(json.dumps(grid, indent=2))

    # 5. against the paper's two simplest benchmarks on the same scenarios
    baseline, local = score(ScheduledBaseline()), score(LocalSearch())
    validation.close()
    summary = {
        "config": asdict(cfg),
        "source": validation.layout["source"],
        "samples": len(samples),
        "best_width": best["width"],
        "validation_reward_per_aircraft": {"baseline": baseline, "local_search": local,
                                           "kbsf": best["validation_reward_per_aircraft"]},
        "gain_over_baseline_percent": {
            name: 100 * (value - baseline) / abs(baseline)
            for name, value in (("local_search", local), ("kbsf", best["validation_reward_per_aircraft"]))
        },
        "collect_seconds": collect_s,
        "kmeans_seconds": model.kmeans_seconds,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary["validation_reward_per_aircraft"], indent=2))
    print(f"best width {best['width']:g}; policy, grid and summary in {out}/")
    return summary


if __name__ == "__main__":
    main()
