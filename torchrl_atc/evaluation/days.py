"""Fly whole days of every scenario of an ``ATCEnv`` batch with a policy, and score them.

Each scenario of the batch is flown from its reset to the end of its day exactly once; a
scenario that ends first is restarted by TorchRL's auto-reset while the others finish, and
nothing after its end is counted. Scores are per scenario, so means and standard errors come out directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

A = "aircraft"
LATENESS = 6  # index of lateness_s in the local features (torchrl_atc.sim.LOCAL_FEATURES)


@dataclass
class DayScores:
    """Per-scenario totals of one day each (B scenarios)."""

    scenario: torch.Tensor  # [B] index of each scenario in its split
    reward: torch.Tensor  # [B] summed over aircraft and steps
    reward_terms: torch.Tensor  # [B, 4]
    actions: torch.Tensor  # [B, 3] how often each action was chosen
    conflicts: torch.Tensor  # [B] aircraft-steps in loss of separation
    aircraft_steps: torch.Tensor  # [B]
    lateness_s: torch.Tensor | None = None  # [B] summed over aircraft-steps, late only (s)
    arbitration: torch.Tensor | None = None  # [B, 2] an ensemble's choices: KBSF, deep MARL

    def per_aircraft(self, n_flights: int) -> torch.Tensor:
        """[B] the paper's figure: reward per aircraft-agent."""
        return self.reward / n_flights


@torch.no_grad()
def fly_days(env: EnvBase, policy: TensorDictModuleBase, seed: int | None = None, recorder=None) -> DayScores:
    """Reset ``env`` (seeding it first if ``seed`` is given) and fly every scenario's day once;
    ``recorder`` (a :class:`~torchrl_atc.record.RolloutRecorder`) logs every step."""
    if seed is not None:
        env.set_seed(seed)
        torch.manual_seed(seed)
    td = env.reset()
    b = env.batch_size[0]
    running = torch.ones(b, dtype=torch.bool)
    scenario = td.get("scenario").clone()
    reward = torch.zeros(b, dtype=torch.float64)
    terms = torch.zeros(b, 4, dtype=torch.float64)
    actions = torch.zeros(b, 3, dtype=torch.int64)
    conflicts = torch.zeros(b, dtype=torch.int64)
    aircraft_steps = torch.zeros(b, dtype=torch.int64)
    lateness = torch.zeros(b, dtype=torch.float64)
    arbitration = None
    while running.any():
        td = policy(td)
        mask = td.get((A, "mask")) & running[:, None]
        if (A, "arbiter_action") in td.keys(True):
            arbitration = torch.zeros(b, 2, dtype=torch.int64) if arbitration is None else arbitration
            choice = td.get((A, "arbiter_action"))
            for a in range(2):
                arbitration[:, a] += ((choice == a) & mask).sum(1)
        chosen = torch.where(mask, td.get((A, "action")), torch.full_like(mask, -1, dtype=torch.int64))
        for a in range(3):
            actions[:, a] += (chosen == a).sum(1)
        aircraft_steps += mask.sum(1)
        late = td.get((A, "local"))[..., LATENESS].double().clamp_min(0.0)
        lateness += (late * mask).sum(1)
        td, root = env.step_and_maybe_reset(td)
        if recorder is not None:
            recorder.record(td[running])
        nxt = td.get("next")
        live = running[:, None]
        reward += (nxt.get((A, "reward")).squeeze(-1) * live).sum(1).double()
        terms += (nxt.get((A, "reward_terms")) * live[..., None]).sum(1).double()
        conflicts += (nxt.get((A, "conflict")) & live).sum(1)
        running &= ~nxt.get("done").reshape(-1)
        td = root
    return DayScores(scenario, reward, terms, actions, conflicts, aircraft_steps, lateness, arbitration)
