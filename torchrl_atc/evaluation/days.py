"""Fly whole days of every scenario of an ``ATCEnv`` batch with a policy, and score them.

Each scenario of the batch is flown from its reset to the end of its day exactly once; a
scenario that ends first is restarted by TorchRL's auto-reset while the others finish, and
nothing after its end is counted. Scores are per scenario, so means and standard errors
come out directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from torchrl_atc.keys import (ACTION, EVENT_VALUES, EVENTS, LOCAL, LOCAL_FEATURES, MASK, N_ACTIONS, REWARD,
                              REWARD_TERM_VALUES, REWARD_TERMS)
from torchrl_atc.modules.ensemble import ARBITER_ACTION, DEEP_ACTION, KBSF_ACTION, SUBPOLICIES
from torchrl_atc.sim.prediction import MISS_CAP_M

LATENESS = LOCAL_FEATURES.index("lateness_s")
SITUATIONS = ("clear", "threatened")
"""An aircraft is threatened when its predicted closest pass to anyone within the prediction
horizon is under :data:`~torchrl_atc.sim.prediction.MISS_CAP_M`, clear otherwise."""
_MISS = LOCAL_FEATURES.index("predicted_miss_m")


@dataclass
class DayScores:
    """Per-scenario totals of one day each (B scenarios), summed over aircraft and steps."""

    scenario: torch.Tensor  # [B] index of each scenario in its split
    reward: torch.Tensor  # [B]
    reward_terms: torch.Tensor  # [B, len(REWARD_TERMS)]
    events: torch.Tensor  # [B, len(EVENTS)]: LoS aircraft-steps, congested aircraft-steps, km late, (m/s)²
    actions: torch.Tensor  # [B, N_ACTIONS] how often each action was chosen
    aircraft_steps: torch.Tensor  # [B]
    lateness_s: torch.Tensor  # [B] late aircraft-steps' lateness at their decision instants (s)
    arbitration: torch.Tensor | None = None  # [B, len(SITUATIONS), len(SUBPOLICIES)] an ensemble's choices
    arbitration_differ: torch.Tensor | None = None  # the same, only where its sub-policies' proposals differ

    def per_aircraft(self, n_flights: int) -> torch.Tensor:
        """[B] the paper's figure: reward per aircraft-agent."""
        return self.reward / n_flights

    def event(self, name: str) -> torch.Tensor:
        """[B] the day's total of one of :data:`~torchrl_atc.keys.EVENTS`."""
        return self.events[:, EVENTS.index(name)]


@torch.no_grad()
def fly_days(env: EnvBase, policy: TensorDictModuleBase, seed: int | None = None, on_step=None,
             progress: str | None = None) -> DayScores:
    """Reset ``env`` (seeding it first if ``seed`` is given) and fly every scenario's day once;
    ``on_step`` (a callable taking each step's TensorDict, e.g. a bound
    :meth:`~torchrl_atc.record.RolloutRecorder.record`) logs every step. ``progress``: the
    description of a bar over the days (on stderr, the 4-min step reached beside it), none
    when None."""
    from torchrl_atc.progress import progress_bar

    if seed is not None:
        env.set_seed(seed)
        torch.manual_seed(seed)
    td = env.reset()
    b = env.batch_size[0]
    running = torch.ones(b, dtype=torch.bool)
    scenario = td.get("scenario").clone()
    reward = torch.zeros(b, dtype=torch.float64)
    terms = torch.zeros(b, len(REWARD_TERMS), dtype=torch.float64)
    events = torch.zeros(b, len(EVENTS), dtype=torch.float64)
    actions = torch.zeros(b, N_ACTIONS, dtype=torch.int64)
    aircraft_steps = torch.zeros(b, dtype=torch.int64)
    lateness = torch.zeros(b, dtype=torch.float64)
    arbitration = arbitration_differ = None
    bar, steps = progress_bar(total=b, desc=progress, unit="day", disable=progress is None), 0
    while running.any():
        td = policy(td)
        mask = td.get(MASK) & running[:, None]
        if ARBITER_ACTION in td.keys(True):
            if arbitration is None:
                arbitration = torch.zeros(b, len(SITUATIONS), len(SUBPOLICIES), dtype=torch.int64)
                arbitration_differ = torch.zeros_like(arbitration)
            choice = td.get(ARBITER_ACTION)
            threatened = td.get(LOCAL)[..., _MISS] < MISS_CAP_M
            differ = td.get(KBSF_ACTION) != td.get(DEEP_ACTION)  # only there does the choice matter
            for s, where in enumerate((~threatened, threatened)):
                for a in range(len(SUBPOLICIES)):
                    picked = (choice == a) & mask & where
                    arbitration[:, s, a] += picked.sum(1)
                    arbitration_differ[:, s, a] += (picked & differ).sum(1)
        chosen = torch.where(mask, td.get(ACTION), torch.full_like(mask, -1, dtype=torch.int64))
        for a in range(N_ACTIONS):
            actions[:, a] += (chosen == a).sum(1)
        aircraft_steps += mask.sum(1)
        late = td.get(LOCAL)[..., LATENESS].double().clamp_min(0.0)
        lateness += (late * mask).sum(1)
        td, root = env.step_and_maybe_reset(td)
        if on_step is not None:
            on_step(td[running])
        nxt = td.get("next")
        live = running[:, None]
        reward += (nxt.get(REWARD).squeeze(-1) * live).sum(1).double()
        terms += (nxt.get(REWARD_TERM_VALUES) * live[..., None]).sum(1).double()
        events += (nxt.get(EVENT_VALUES).double() * live[..., None]).sum(1)
        ended = running & nxt.get("done").reshape(-1)
        running &= ~ended
        steps += 1
        bar.set_postfix_str(f"step {steps}", refresh=False)
        bar.update(int(ended.sum()))
        td = root
    bar.close()
    return DayScores(scenario, reward, terms, events, actions, aircraft_steps, lateness, arbitration,
                     arbitration_differ)
