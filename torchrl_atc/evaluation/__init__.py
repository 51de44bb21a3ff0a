"""Evaluating policies on ``ATCEnv``: whole days of held-out scenarios, scored and reported.

- :mod:`~torchrl_atc.evaluation.days`: fly whole days with a policy (:func:`fly_days`);
- :mod:`~torchrl_atc.evaluation.scoring`: the figures of one method (:func:`score`);
- :mod:`~torchrl_atc.evaluation.registry`: the methods by name, and how to load each;
- :mod:`~torchrl_atc.evaluation.compare`: every method on the same scenarios (:func:`evaluate`);
- :mod:`~torchrl_atc.evaluation.report`: Markdown tables, figures, training curves.

Its names are imported on first use, so that reading the method registry (what the command
line lists in its help) imports no torch.
"""

import importlib

_HOMES = {"DayScores": "days", "fly_days": "days", "add_gains": "scoring", "score": "scoring"}
__all__ = sorted(_HOMES)


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOMES[name]}"), name)
