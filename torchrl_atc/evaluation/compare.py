"""Every method on the same held-out scenarios, by reward preset: the paper's comparison."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_atc.evaluation.days import fly_days
from torchrl_atc.evaluation.registry import METHODS, PAIRED, Target, check
from torchrl_atc.evaluation.scoring import add_avoidable, add_gains, paired, score


def evaluate(methods: list[str], presets: list[str], split: str = "test", episodes: int = 30,
             runs: str | Path = "logs", source: str | None = None, seed: int = 0, recorder=None,
             record: str | None = None, progress: bool = True, headroom: bool = True) -> dict:
    """Results of every method on the first ``episodes`` scenarios of ``split``, by preset
    (greedy policies, the same seed for all), with a bar per method on stderr (unless not
    ``progress``). With a ``recorder``
    (:class:`~torchrl_atc.record.RolloutRecorder`), the days of the method ``record`` are
    logged, each preset on its own topics. With ``headroom``, the scenarios' unavoidable
    losses of separation are estimated first (:mod:`~torchrl_atc.evaluation.headroom`, the
    day read on this machine) and every row also gets its avoidable ones."""
    check(methods, presets, Path(runs), split, episodes, record if recorder is not None else None)
    scenarios = tuple(range(episodes))
    results: dict = {"split": split, "episodes": episodes, "presets": {}}
    if headroom:
        results["unavoidable_losses_of_separation"] = unavoidable(source, split, scenarios, progress)
    for preset in presets:
        table = {}
        for method in methods:
            env, policy = METHODS[method](Target(preset, split, scenarios, Path(runs), source))
            base = env.base_env if hasattr(env, "base_env") else env
            on_step = partial(recorder.record, preset=preset) if recorder is not None and method == record else None
            with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
                days = fly_days(env, policy, seed=seed, on_step=on_step,
                                progress=f"{preset} {method}" if progress else None)
            env.close()
            table[method] = score(days, base.layout["flights"])
        if "baseline" in table:
            add_gains(table)
        if headroom:
            add_avoidable(table, results["unavoidable_losses_of_separation"])
        results["presets"][preset] = table
        results.setdefault("paired", {})[preset] = {
            f"{a} - {b}": paired(table, a, b) for a, b in PAIRED if a in table and b in table}
    return results


def unavoidable(source: str | None, split: str, scenarios: tuple[int, ...], progress: bool = False) -> list[int]:
    """[len(scenarios)] the scenarios' unavoidable losses of separation (aircraft-steps)."""
    import numpy as np

    from torchrl_atc.data import ScenarioSet, default_source, load_source
    from torchrl_atc.evaluation.headroom import unavoidable_conflicts

    plans = load_source(source or default_source())
    shifts = ScenarioSet.of_split(plans, split).shifts_batch(np.array(scenarios))
    label = "unavoidable losses of separation" if progress else None
    return unavoidable_conflicts(plans, shifts, progress=label)["unavoidable"]
