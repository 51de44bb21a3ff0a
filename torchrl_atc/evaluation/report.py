"""Results as people read them: Markdown tables, the paper's figures, and the training curves."""

from __future__ import annotations

import json
from pathlib import Path

from torchrl_atc.keys import ACTIONS
from torchrl_atc.sim.prediction import MISS_CAP_M
from torchrl_atc.training.checkpoint import RunDir
from torchrl_atc.training.methods import PPO_METHODS

COLUMNS = ("reward / aircraft", "gain over baseline", "paper's gain", "slow / keep / speed up",
           "LoS aircraft-steps (avoidable)", "mean lateness (min)", "conflict-only score")
"""The figures of each row of a results table, after the columns that name the row."""


def _cells(row: dict, paper_gain: float | None) -> list[str]:
    gain = row.get("gain_over_baseline_percent", float("nan"))
    return [f"{row['reward_per_aircraft']:.1f} ± {row['stderr']:.1f}", f"{gain:+.1f} %",
            "" if paper_gain is None else f"{paper_gain:+.1f} %", " / ".join(f"{row['actions'][a]:.2f}" for a in ACTIONS),
            f"{row['losses_of_separation']:.0f}" + (f" ({row['avoidable_losses_of_separation']:.0f})"
                                                     if "avoidable_losses_of_separation" in row else ""),
            f"{row['mean_lateness_min']:.1f}",
            f"{row['conflict_only_reward_per_aircraft']:.3f}"]


def table(rows: dict[str, dict], first: dict[str, str], paper: dict | None = None) -> list[str]:
    """Markdown lines of a table with a row per method: the columns ``first`` (header →
    cell, e.g. the fuel preset), the method, then :data:`COLUMNS` (the paper's gain only when
    ``paper`` gives the gains by method)."""
    keep = [i for i, c in enumerate(COLUMNS) if paper is not None or c != "paper's gain"]
    columns = [c.removesuffix(" (avoidable)") if not all("avoidable_losses_of_separation" in r for r in rows.values())
               else c for c in COLUMNS]
    header = [*first, "method", *(columns[i] for i in keep)]
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for method, row in rows.items():
        cells = _cells(row, (paper or {}).get(method))
        lines.append("| " + " | ".join([*first.values(), method, *(cells[i] for i in keep)]) + " |")
    return lines


def markdown(results: dict, paper: dict | None = None) -> str:
    """The results of :func:`~torchrl_atc.evaluation.compare.evaluate` as one Markdown table
    (a row per preset and method), with the paper's gains beside ours when given."""
    of = f" of {results['source']}" if "source" in results else ""  # results written before it was kept
    lines = [f"Reward per aircraft-agent on {results['episodes']} {results['split']} scenarios{of} "
             "(mean ± standard error).", ""]
    if "unavoidable_losses_of_separation" in results:
        u = results["unavoidable_losses_of_separation"]
        lines[-1:] = [f"Unavoidable losses of separation, which no speed choice prevents (an estimate): {sum(u) / len(u):.0f} "
                      "aircraft-steps per day; the LoS column gives each method's avoidable ones in brackets.", ""]
    for i, (preset, rows) in enumerate(results["presets"].items()):
        part = table(rows, {"fuel": preset}, None if paper is None else paper.get(preset, {}))
        lines += part if i == 0 else part[2:]
    comparisons = results.get("paired", {})
    if any(comparisons.values()):
        lines += ["", "Paired comparisons on the same scenarios: mean difference of reward per aircraft ± its standard "
                  "error, and that difference in standard errors.", "",
                  "| fuel | comparison | difference | in standard errors |", "|---|---|---|---|"]
        for preset, pairs in comparisons.items():
            for name, p in pairs.items():
                lines.append(f"| {preset} | {name} | {p['mean']:+.1f} ± {p['stderr']:.1f} | {p['paired_stderrs']:+.1f} |")
    arbitrated = {(preset, m): row["arbitration_by_situation"] for preset, rows in results["presets"].items()
                  for m, row in rows.items() if "arbitration_by_situation" in row}
    if arbitrated:
        lines += ["", "Where the ensemble uses which sub-policy: *threatened* aircraft-steps have a closest pass under "
                  f"{MISS_CAP_M / 1000:.0f} km predicted along the flight plans, the others are *clear*. Its choice "
                  "matters only where the two proposals differ: how often they do, and whom it follows there.", "",
                  "| fuel | method | situation | share of aircraft-steps | KBSF | deep MARL | proposals differ "
                  "| KBSF where they differ |", "|---|---|---|---|---|---|---|---|"]
        for (preset, method), situations in arbitrated.items():
            for name, row in situations.items():
                differ = " | ".join(f"{row[k]:.2f}" if k in row else "–"  # results written before these columns
                                    for k in ("proposals_differ", "kbsf_where_they_differ"))
                lines.append(f"| {preset} | {method} | {name} | {row['share_of_aircraft_steps']:.2f} | {row['kbsf']:.2f} | "
                             f"{row['deep_marl']:.2f} | {differ} |")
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
               error_kw={"ecolor": "red"}, color=f"C{i % 10}", hatch="//" if i >= 10 else None)  # 10 colours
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


CURVES = (
    ("day_reward_per_aircraft", "reward per aircraft (training days)", 10, None),
    ("day_losses_of_separation", "LoS aircraft-steps (training days)", 10, None),
    ("explained_variance", "critic's explained variance", 1, (-0.5, 1.05)),
    ("entropy", "policy entropy (nats)", 1, None),
    ("kl_approx", "approximate KL per update", 1, None),
)
"""What the training curves show of each PPO-trained run: (logged scalar, axis label, moving
average window in points, y range or None for the data's). Whole training days for the
outcome; per-iteration PPO diagnostics for whether the critic and the policy learn (the
explained variance of a fresh critic starts far below zero: its axis is cut at −0.5)."""


def training_curves(runs: str | Path, presets: list[str], out: Path) -> Path | None:
    """``training_curves.png`` from the training runs under ``runs``, one column per preset:
    each of :data:`CURVES` for the PPO-trained methods against environment steps, and KBSF's
    validation reward per aircraft against the kernel width. None if no run has logs."""
    import numpy as np

    plt = _pyplot()
    fig, axes = plt.subplots(len(CURVES) + 1, len(presets), figsize=(4.5 * len(presets), 2.6 * (len(CURVES) + 1)),
                             squeeze=False)
    found = False
    for column, preset in enumerate(presets):
        for row, (name, label, window, y_range) in enumerate(CURVES):
            ax = axes[row][column]
            for method in PPO_METHODS:
                rows = RunDir(runs, method, preset).scalars(name)
                if rows is None:
                    continue
                steps, value = rows.T
                smooth = np.convolve(value, np.ones(window) / window, mode="valid") if len(value) >= window else value
                ax.plot(steps[len(steps) - len(smooth):] / 1000, smooth, label=method)
                found = True
            ax.set_ylabel(label, fontsize=8)
            if y_range is not None:
                ax.set_ylim(*y_range)
            if row == 0:
                ax.set_title(f"{preset} fuel: training")
        axes[len(CURVES) - 1][column].set_xlabel("environment steps (thousands)")
        bottom = axes[len(CURVES)][column]
        grid = RunDir(runs, "kbsf", preset).grid
        if grid.exists():
            points = json.loads(grid.read_text())
            bottom.semilogx([g["width"] for g in points], [g["validation_reward_per_aircraft"] for g in points], "o-")
            found = True
        bottom.set_title(f"{preset} fuel: KBSF width search", fontsize=9)
        bottom.set_xlabel("kernel width (standardised units)")
        bottom.set_ylabel("validation reward per aircraft", fontsize=8)
    if not found:
        plt.close(fig)
        return None
    axes[0][0].legend(fontsize=8)
    path = out / "training_curves.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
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
