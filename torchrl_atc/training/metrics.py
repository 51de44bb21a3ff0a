"""What the training loop logs about each batch it collected (per aircraft, padded slots excluded)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_atc.keys import ACTION, ACTIONS, EVENT_VALUES, EVENTS, MASK, REWARD, REWARD_TERM_VALUES, REWARD_TERMS


class DayReturns:
    """The reward per aircraft of each training day as it ends: the evaluation's figure
    (a whole day's reward over the day's flights), on the training scenarios.

    Per-batch means swing with the hour of the day that the batch covers; whole days do
    not, so these make the learning curve. Rows are the collector's scenario rows, which
    keep their order from batch to batch."""

    def __init__(self, rows: int, n_flights: int, reward_scale: float):
        self.running = torch.zeros(rows, dtype=torch.float64)
        self.n_flights, self.reward_scale = n_flights, reward_scale

    def update(self, batch: TensorDictBase) -> list[float]:
        """Add a [rows, T] batch; the reward per aircraft of every day that ended in it."""
        nxt = batch.get("next")
        reward = (nxt.get(REWARD).squeeze(-1) * batch.get(MASK)).sum(-1).double() / self.reward_scale
        done = nxt.get("done").reshape(reward.shape)
        ended = []
        for t in range(reward.shape[1]):
            self.running += reward[:, t]
            ended += (self.running[done[:, t]] / self.n_flights).tolist()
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
