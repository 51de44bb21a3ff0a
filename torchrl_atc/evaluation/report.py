"""Results as people read them: Markdown tables, the paper's figures, and the training curves."""

from __future__ import annotations

import json
from pathlib import Path

from torchrl_atc.keys import ACTIONS
from torchrl_atc.training.checkpoint import RunDir
from torchrl_atc.training.methods import PPO_METHODS

COLUMNS = ("reward / aircraft", "gain over baseline", "paper's gain", "slow / keep / speed up", "LoS aircraft-steps",
           "mean lateness (min)", "conflict-only score")
"""The figures of each row of a results table, after the columns that name the row."""


def _cells(row: dict, paper_gain: float | None) -> list[str]:
    gain = row.get("gain_over_baseline_percent", float("nan"))
    return [f"{row['reward_per_aircraft']:.1f} ± {row['stderr']:.1f}", f"{gain:+.1f} %",
            "" if paper_gain is None else f"{paper_gain:+.1f} %", " / ".join(f"{row['actions'][a]:.2f}" for a in ACTIONS),
            f"{row['losses_of_separation']:.0f}", f"{row['mean_lateness_min']:.1f}",
            f"{row['conflict_only_reward_per_aircraft']:.3f}"]


def table(rows: dict[str, dict], first: dict[str, str], paper: dict | None = None) -> list[str]:
    """Markdown lines of a table with a row per method: the columns ``first`` (header →
    cell, e.g. the fuel preset), the method, then :data:`COLUMNS` (the paper's gain only when
    ``paper`` gives the gains by method)."""
    keep = [i for i, c in enumerate(COLUMNS) if paper is not None or c != "paper's gain"]
    header = [*first, "method", *(COLUMNS[i] for i in keep)]
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for method, row in rows.items():
        cells = _cells(row, (paper or {}).get(method))
        lines.append("| " + " | ".join([*first.values(), method, *(cells[i] for i in keep)]) + " |")
    return lines


def markdown(results: dict, paper: dict | None = None) -> str:
    """The results of :func:`~torchrl_atc.evaluation.compare.evaluate` as one Markdown table
    (a row per preset and method), with the paper's gains beside ours when given."""
    lines = [f"Reward per aircraft-agent on {results['episodes']} {results['split']} scenarios (mean ± standard error).", ""]
    for i, (preset, rows) in enumerate(results["presets"].items()):
        part = table(rows, {"fuel": preset}, None if paper is None else paper.get(preset, {}))
        lines += part if i == 0 else part[2:]
    return "\n".join(lines) + "\n"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figures(results: dict, out: Path) -> list[Path]:
    """PNGs like the paper's: test rewards with error bars, and action distributions."""
    plt = _pyplot()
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
        for name in ACTIONS:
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


def training_curves(runs: str | Path, presets: list[str], out: Path, window: int = 10) -> Path | None:
    """``training_curves.png`` from the training runs under ``runs``, one column per preset:
    the PPO-trained methods' reward per aircraft of each training day (moving average over
    ``window`` days) against environment steps, and KBSF's validation reward per aircraft
    against the kernel width. None if no run has logs."""
    import numpy as np

    plt = _pyplot()
    fig, axes = plt.subplots(2, len(presets), figsize=(4.5 * len(presets), 6.5), squeeze=False)
    found = False
    for column, preset in enumerate(presets):
        top, bottom = axes[0][column], axes[1][column]
        for method in PPO_METHODS:
            rows = RunDir(runs, method, preset).scalars("day_reward_per_aircraft")
            if rows is None:
                continue
            steps, reward = rows.T
            smooth = np.convolve(reward, np.ones(window) / window, mode="valid") if len(reward) >= window else reward
            top.plot(steps[len(steps) - len(smooth):] / 1000, smooth, label=method)
            found = True
        top.set_title(f"{preset} fuel: training")
        top.set_xlabel("environment steps (thousands)")
        top.set_ylabel("reward per aircraft (training days)")
        grid = RunDir(runs, "kbsf", preset).grid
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


def write(results: dict, out: str | Path, paper: dict | None = None, runs: str | Path | None = None) -> list[Path]:
    """results.json, results.md and the figures into ``out`` (with the training curves
    when ``runs`` holds training logs)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "results.md").write_text(markdown(results, paper))
    written = [out / "results.json", out / "results.md", *figures(results, out)]
    curves = training_curves(runs, list(results["presets"]), out) if runs is not None else None
    return written + ([curves] if curves else [])
