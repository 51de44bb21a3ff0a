"""Every method on the same held-out scenarios, scored as the paper reports them.

For each fuel preset and method: the reward per aircraft-agent (mean and standard error over
the scenarios), the gain over the scheduled baseline in percent, the action distribution,
the ATC figures behind the reward (losses of separation, congestion events, mean lateness,
fuel term), an ensemble's arbitration shares, and the Brittain & Wei conflict-only score
(−1 per aircraft-step in loss of separation, per aircraft). Trained methods are read from a
checkpoint directory laid out as the recipes write it: ``kbsf/<preset>/kbsf.pt`` and
``<ppo|ddmarl|ensemble>/<preset>/checkpoint.pt``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_atc.envs import ATCEnv
from torchrl_atc.evaluation.days import DayScores, fly_days

METHODS = ("baseline", "local_search", "kbsf", "ppo", "ddmarl", "ensemble")
TERMS = ("conflict", "congestion", "delay", "fuel")


def policy_and_env(method: str, preset: str, split: str, scenarios: list[int], checkpoints: Path, source=None):
    """The environment a method needs and its policy (trained ones loaded from ``checkpoints``)."""
    from torchrl_atc.modules.kbsf import KBSFPolicy
    from torchrl_atc.modules.reference import LocalSearch, ScheduledBaseline
    from torchrl_atc.training import methods
    from torchrl_atc.training.ppo import PPOConfig, load_trained

    def plain(lookahead=False):
        return ATCEnv(source, split=split, scenarios=scenarios, num_scenarios=len(scenarios), reward=preset,
                      backend="spawn", lookahead=lookahead)

    if method == "baseline":
        return plain(), ScheduledBaseline()
    if method == "local_search":
        return plain(lookahead=True), LocalSearch()
    if method == "kbsf":
        return plain(), KBSFPolicy.load(checkpoints / "kbsf" / preset / "kbsf.pt")
    cfg = PPOConfig(source=source, reward=preset)
    if method == "ensemble":
        built = methods.ensemble(checkpoints / "kbsf" / preset / "kbsf.pt", checkpoints / "ppo" / preset / "checkpoint.pt")
    else:
        built = {"ppo": methods.deep_marl, "ddmarl": methods.ddmarl}[method]()
    return load_trained(cfg, built, checkpoints / method / preset / "checkpoint.pt", split, scenarios)


def score(scores: DayScores, n_flights: int, congestion_weight: float) -> dict:
    """The figures of one method on one preset from its per-scenario day scores."""
    per_aircraft = scores.per_aircraft(n_flights)
    n = len(per_aircraft)
    actions = scores.actions.sum(0).double()
    out = {
        "reward_per_aircraft": per_aircraft.mean().item(),
        "stderr": (per_aircraft.std().item() / math.sqrt(n)) if n > 1 else 0.0,
        "per_scenario": per_aircraft.tolist(),
        "actions": dict(zip(("slow_down", "keep", "speed_up"), (actions / actions.sum()).tolist())),
        "losses_of_separation": scores.conflicts.double().mean().item(),
        "congestion_events": (scores.reward_terms[:, 1] / congestion_weight).mean().item() if congestion_weight else 0.0,
        "mean_lateness_min": (scores.lateness_s.sum() / scores.aircraft_steps.sum()).item() / 60.0,
        "terms_per_aircraft": dict(zip(TERMS, (scores.reward_terms.mean(0) / n_flights).tolist())),
        "conflict_only_reward_per_aircraft": (-scores.conflicts.double() / n_flights).mean().item(),
    }
    if scores.arbitration is not None:
        shares = scores.arbitration.sum(0).double()
        out["arbitration"] = dict(zip(("kbsf", "deep_marl"), (shares / shares.sum()).tolist()))
    return out


def evaluate(methods: list[str], presets: list[str], split: str = "test", episodes: int = 30,
             checkpoints: str | Path = "logs", source: str | None = None, seed: int = 0, recorder=None) -> dict:
    """Results of every method on the first ``episodes`` scenarios of ``split``, by preset."""
    from torchrl_atc.sim import REWARD_PRESETS

    checkpoints = Path(checkpoints)
    scenarios = list(range(episodes))
    results: dict = {"split": split, "episodes": episodes, "presets": {}}
    for preset in presets:
        table = {}
        for method in methods:
            env, policy = policy_and_env(method, preset, split, scenarios, checkpoints, source)
            base = env.base_env if hasattr(env, "base_env") else env
            n_flights = base.layout["flights"]
            with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
                days = fly_days(env, policy, seed=seed, recorder=recorder if method == methods[-1] else None)
            env.close()
            table[method] = score(days, n_flights, REWARD_PRESETS[preset].congestion)
        if "baseline" in table:
            add_gains(table)
        results["presets"][preset] = table
    return results


def add_gains(table: dict) -> None:
    """Each row's gain over the ``"baseline"`` row in percent, as the paper reports it."""
    base = table["baseline"]["reward_per_aircraft"]
    for row in table.values():
        row["gain_over_baseline_percent"] = 100 * (row["reward_per_aircraft"] - base) / abs(base)


def markdown(results: dict, paper: dict | None = None) -> str:
    """The results as a Markdown table (one row per preset and method)."""
    lines = [
        f"Reward per aircraft-agent on {results['episodes']} {results['split']} scenarios (mean ± standard error).",
        "",
        "| fuel | method | reward / aircraft | gain over baseline | paper's gain | slow / keep / speed up | LoS aircraft-steps | mean lateness (min) | conflict-only score |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for preset, table in results["presets"].items():
        for method, row in table.items():
            a = row["actions"]
            paper_gain = (paper or {}).get(preset, {}).get(method)
            lines.append(
                f"| {preset} | {method} | {row['reward_per_aircraft']:.1f} ± {row['stderr']:.1f} | "
                f"{row.get('gain_over_baseline_percent', float('nan')):+.1f} % | "
                f"{'' if paper_gain is None else f'{paper_gain:+.1f} %'} | "
                f"{a['slow_down']:.2f} / {a['keep']:.2f} / {a['speed_up']:.2f} | {row['losses_of_separation']:.0f} | "
                f"{row['mean_lateness_min']:.1f} | {row['conflict_only_reward_per_aircraft']:.3f} |"
            )
    return "\n".join(lines) + "\n"


def figures(results: dict, out: Path) -> list[Path]:
    """PNGs like the paper's: test rewards with error bars, and action distributions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    presets = list(results["presets"])
    methods = list(next(iter(results["presets"].values())))
    fig, ax = plt.subplots(figsize=(8, 4))
    width = 0.8 / len(methods)
    lows, highs = [], []
    for i, method in enumerate(methods):
        values = [results["presets"][p][method]["reward_per_aircraft"] for p in presets]
        errors = [results["presets"][p][method]["stderr"] for p in presets]
        ax.bar([j + i * width for j in range(len(presets))], values, width, yerr=errors, capsize=3, label=method,
               error_kw={"ecolor": "red"})
        lows += [v - e for v, e in zip(values, errors)]
        highs += [v + e for v, e in zip(values, errors)]
    span = max(highs) - min(lows) or 1.0
    ax.set_ylim(min(lows) - 0.3 * span, max(highs) + 0.1 * span)  # the differences, not the zero line
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(presets))], presets)
    ax.set_ylabel("reward per aircraft-agent")
    ax.legend(fontsize=8)
    path = out / "test_rewards.png"
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    written.append(path)
    fig, axes = plt.subplots(1, len(presets), figsize=(4 * len(presets), 3.5), squeeze=False)
    for ax, preset in zip(axes[0], presets):
        bottom = [0.0] * len(methods)
        for name in ("slow_down", "keep", "speed_up"):
            share = [results["presets"][preset][m]["actions"][name] for m in methods]
            ax.bar(methods, share, bottom=bottom, label=name)
            bottom = [b + s for b, s in zip(bottom, share)]
        ax.set_title(f"{preset} fuel")
        ax.tick_params(axis="x", rotation=45)
    axes[0][0].legend(fontsize=8)
    path = out / "action_distribution.png"
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    written.append(path)
    return written


DEEP_METHODS = ("ppo", "ddmarl", "ensemble")


def training_curves(checkpoints: str | Path, presets: list[str], out: Path, window: int = 10) -> Path | None:
    """``training_curves.png`` from the training logs under ``checkpoints`` (laid out as
    the recipes write them), one column per preset: the deep methods' reward per aircraft of
    each training day (TorchRL's CSV logs, moving average over ``window`` days) against
    environment steps, and KBSF's validation reward per aircraft against the kernel width
    (``kbsf/<preset>/grid.json``). None if no log is there."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    checkpoints = Path(checkpoints)
    fig, axes = plt.subplots(2, len(presets), figsize=(4.5 * len(presets), 6.5), squeeze=False)
    found = False
    for column, preset in enumerate(presets):
        top, bottom = axes[0][column], axes[1][column]
        for method in DEEP_METHODS:
            csv = checkpoints / method / preset / method / "scalars" / "day_reward_per_aircraft.csv"
            if not csv.exists():
                continue
            steps, reward = np.loadtxt(csv, delimiter=",", ndmin=2).T
            smooth = np.convolve(reward, np.ones(window) / window, mode="valid") if len(reward) >= window else reward
            top.plot(steps[len(steps) - len(smooth):] / 1000, smooth, label=method)
            found = True
        top.set_title(f"{preset} fuel: training")
        top.set_xlabel("environment steps (thousands)")
        top.set_ylabel("reward per aircraft (training days)")
        grid = checkpoints / "kbsf" / preset / "grid.json"
        if grid.exists():
            points = json.loads(grid.read_text())
            bottom.semilogx([g["width"] for g in points], [g["validation_reward_per_aircraft"] for g in points], "o-")
            found = True
        bottom.set_title(f"{preset} fuel: KBSF width search")
        bottom.set_xlabel("kernel width (standardised units)")
        bottom.set_ylabel("validation reward per aircraft")
    if not found:
        plt.close(fig)
        return None
    axes[0][0].legend(fontsize=8)
    path = out / "training_curves.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write(results: dict, out: str | Path, paper: dict | None = None, checkpoints: str | Path | None = None) -> list[Path]:
    """results.json, results.md and the figures into ``out`` (with the training curves
    when ``checkpoints`` holds training logs)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "results.md").write_text(markdown(results, paper))
    written = [out / "results.json", out / "results.md", *figures(results, out)]
    curves = training_curves(checkpoints, list(results["presets"]), out) if checkpoints is not None else None
    return written + ([curves] if curves else [])
