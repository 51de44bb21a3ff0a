"""Evaluating policies on ``ATCEnv``: whole days of held-out scenarios, scored and reported.

- :mod:`~torchrl_atc.evaluation.days`: fly whole days with a policy (:func:`fly_days`);
- :mod:`~torchrl_atc.evaluation.scoring`: the figures of one method (:func:`score`);
- :mod:`~torchrl_atc.evaluation.registry`: the methods by name, and how to load each;
- :mod:`~torchrl_atc.evaluation.compare`: every method on the same scenarios (:func:`evaluate`);
- :mod:`~torchrl_atc.evaluation.report`: Markdown tables, figures, training curves.
"""

from torchrl_atc.evaluation.days import DayScores, fly_days
from torchrl_atc.evaluation.scoring import add_gains, score

__all__ = ["DayScores", "add_gains", "fly_days", "score"]
