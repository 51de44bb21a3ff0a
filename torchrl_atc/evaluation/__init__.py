"""Evaluating policies on ``ATCEnv``: whole days of held-out scenarios, summed up."""

from torchrl_atc.evaluation.days import DayScores, fly_days

__all__ = ["DayScores", "fly_days"]
