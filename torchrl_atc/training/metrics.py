"""What the training loop logs about each batch it collected (per aircraft, padded slots
excluded), and the TorchRL loggers it can log to."""

from __future__ import annotations

import importlib.util

import torch
from tensordict import TensorDictBase

from torchrl_atc.keys import ACTION, ACTIONS, EVENT_VALUES, EVENTS, MASK, REWARD, REWARD_TERM_VALUES, REWARD_TERMS

LOGGERS = {"csv": None, "tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}
"""The loggers of :func:`torchrl.record.loggers.get_logger` a run can write to, and the pip
package each needs besides torchrl (the CSV logger needs none)."""


def check_logger(kind: str) -> None:
    """Raise one error for a logger that is not one of :data:`LOGGERS`, or whose package is not
    installed; a recipe calls it before any work."""
    if kind not in LOGGERS:
        raise ValueError(f"unknown logger {kind!r}; choose from {', '.join(LOGGERS)}")
    package = LOGGERS[kind]
    if package is not None and importlib.util.find_spec(package) is None:
        raise ValueError(f"the {kind} logger needs the {package} package, which is not installed: pip install {package}")


class DayTotals:
    """The figures of each training day as it ends, as the evaluation reports them: its
    reward per aircraft (a whole day's reward over the day's flights) and its losses of
    separation (aircraft-steps), on the training scenarios.

    Per-batch means swing with the hour of the day that the batch covers; whole days do
    not, so these make the learning curves. Rows are the collector's scenario rows, which
    keep their order from batch to batch."""

    def __init__(self, rows: int, n_flights: int, reward_scale: float):
        self.running = torch.zeros(rows, 2, dtype=torch.float64)
        self.n_flights, self.reward_scale = n_flights, reward_scale

    def update(self, batch: TensorDictBase) -> dict[str, list[float]]:
        """Add a [rows, T] batch; ``day_reward_per_aircraft`` and ``day_losses_of_separation``
        of every day that ended in it."""
        nxt = batch.get("next")
        mask = batch.get(MASK)
        reward = (nxt.get(REWARD).squeeze(-1) * mask).sum(-1).double() / self.reward_scale
        conflicts = (nxt.get(EVENT_VALUES)[..., EVENTS.index("conflict")] * mask).sum(-1).double()
        step = torch.stack((reward, conflicts), dim=-1)  # [rows, T, 2]
        done = nxt.get("done").reshape(reward.shape)
        ended = {"day_reward_per_aircraft": [], "day_losses_of_separation": []}
        for t in range(reward.shape[1]):
            self.running += step[:, t]
            finished = self.running[done[:, t]]
            ended["day_reward_per_aircraft"] += (finished[:, 0] / self.n_flights).tolist()
            ended["day_losses_of_separation"] += finished[:, 1].tolist()
            self.running[done[:, t]] = 0.0
        return ended


def batch_metrics(batch: TensorDictBase, reward_scale: float) -> dict[str, float]:
    """Means over the batch's aircraft-steps: the reward (unscaled), each term and event,
    losses of separation per environment step, and the share of each action."""
    mask = batch.get(MASK)
    nxt = batch.get("next")
    terms = nxt.get(REWARD_TERM_VALUES)[mask]
    events = nxt.get(EVENT_VALUES)[mask]
    actions = torch.bincount(batch.get(ACTION)[mask], minlength=len(ACTIONS)).double()
    conflict = nxt.get(EVENT_VALUES)[..., EVENTS.index("conflict")] * mask
    return {
        "reward_per_aircraft_step": nxt.get(REWARD)[mask].mean().item() / reward_scale,
        **{f"term_{name}": terms[:, i].mean().item() for i, name in enumerate(REWARD_TERMS)},
        **{f"event_{name}": events[:, i].mean().item() for i, name in enumerate(EVENTS)},
        "conflicts_per_step": conflict.sum(-1).mean().item(),
        **{f"action_{name}": (actions[i] / actions.sum()).item() for i, name in enumerate(ACTIONS)},
    }
