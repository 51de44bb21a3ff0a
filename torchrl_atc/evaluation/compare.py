"""Every method on the same held-out scenarios, by reward preset: the paper's comparison."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_atc.evaluation.days import fly_days
from torchrl_atc.evaluation.registry import METHODS, PAIRED, Target, check
from torchrl_atc.evaluation.scoring import add_avoidable, add_gains, paired, score
from torchrl_atc.training.jobs import Jobs


def evaluate(methods: list[str], presets: list[str], split: str = "test", episodes: int = 30,
             runs: str | Path = "logs", source: str | None = None, seed: int = 0, recorder=None,
             record: str | None = None, progress: bool = True, headroom: bool = True, jobs: int = 1) -> dict:
    """Results of every method on the first ``episodes`` scenarios of ``split``, by preset
    (greedy policies, the same seed for all), with a bar per method on stderr (unless not
    ``progress``). With a ``recorder``
    (:class:`~torchrl_atc.record.RolloutRecorder`), the days of the method ``record`` are
    logged, each preset on its own topics; that method is flown in this process (the
    recorder is its own), last. With ``headroom``, the scenarios' unavoidable losses of separation
    are estimated (:mod:`~torchrl_atc.evaluation.headroom`, the day read on this machine) and
    every row also gets its avoidable ones. ``jobs`` > 1: that many processes of their own
    (:class:`~torchrl_atc.training.jobs.Jobs`) fly the other methods and the headroom
    meanwhile (so ``jobs`` + 1 at once while the recorded method flies); each method's days
    are seeded, so the results are those of ``jobs`` 1 (tests/test_evaluate.py compares them)."""
    check(methods, presets, Path(runs), split, episodes, record if recorder is not None else None)
    from torchrl_atc.data import default_source

    scenarios = tuple(range(episodes))
    source = source or default_source()  # named in the results: what the table was flown on
    results: dict = {"source": source, "split": split, "episodes": episodes, "presets": {}}
    recorded = record if recorder is not None else None
    flights = {(preset, method): (method, Target(preset, split, scenarios, Path(runs), source), seed,
                                  f"{preset} {method}" if progress else None)
               for preset in presets for method in methods}
    with Jobs(jobs) as pool:
        later = {"headroom": pool.submit(unavoidable, source, split, scenarios, progress)} if headroom else {}
        later |= {key: pool.submit(fly_method, *args) for key, args in flights.items() if key[1] != recorded}
        # the recorded method here, meanwhile: the recorder is this process's
        own = {preset: fly_method(*flights[preset, recorded], on_step=partial(recorder.record, preset=preset))
               for preset in presets} if recorded else {}
        if headroom:
            results["unavoidable_losses_of_separation"] = later.pop("headroom").result()
        for preset in presets:
            table = {method: own[preset] if method == recorded else later.pop((preset, method)).result()
                     for method in methods}
            if "baseline" in table:
                add_gains(table)
            if headroom:
                add_avoidable(table, results["unavoidable_losses_of_separation"])
            results["presets"][preset] = table
            results.setdefault("paired", {})[preset] = {
                f"{a} - {b}": paired(table, a, b) for a, b in PAIRED if a in table and b in table}
    return results


def fly_method(method: str, target: Target, seed: int = 0, progress: str | None = None, on_step=None) -> dict:
    """``method``'s greedy days on ``target``, scored (:func:`~torchrl_atc.evaluation.scoring.score`);
    ``on_step`` sees every step (a recorder's), ``progress`` labels a bar on stderr."""
    env, policy = METHODS[method](target)
    base = env.base_env if hasattr(env, "base_env") else env
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        days = fly_days(env, policy, seed=seed, on_step=on_step, progress=progress)
    env.close()
    return score(days, base.layout["flights"])


def unavoidable(source: str | None, split: str, scenarios: tuple[int, ...], progress: bool = False) -> list[int]:
    """[len(scenarios)] the scenarios' unavoidable losses of separation (aircraft-steps)."""
    import numpy as np

    from torchrl_atc.data import ScenarioSet, default_source, load_source
    from torchrl_atc.evaluation.headroom import unavoidable_conflicts

    plans = load_source(source or default_source())
    shifts = ScenarioSet.of_split(plans, split).shifts_batch(np.array(scenarios))
    label = "unavoidable losses of separation" if progress else None
    return unavoidable_conflicts(plans, shifts, progress=label)["unavoidable"]
