"""Run whole episodes on a :class:`Simulator` with a numpy policy, and sum up what happened.

This is the simulator-level loop that the command line's ``sim run``, the benchmarks and the
tests share; learning code goes through :class:`torchrl_atc.envs.ATCEnv` instead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from torchrl_atc.keys import ACTIONS, KEEP, REWARD_TERMS
from torchrl_atc.sim.observations import Observation
from torchrl_atc.sim.simulator import Simulator

Policy = Callable[[Observation, Simulator], np.ndarray]
"""Maps the agents' observation (and the simulator, for look-ahead) to one action each."""


def keep_schedule(obs: Observation, sim: Simulator) -> np.ndarray:
    """The paper's baseline: every aircraft keeps its scheduled speed."""
    return np.full(len(obs.ids), KEEP, dtype=np.int64)


@dataclass
class RolloutSummary:
    """Totals of an episode over a batch of B scenarios."""

    scenarios: int
    flights: int  # per scenario
    steps: int
    aircraft_steps: int  # agent transitions, all scenarios together
    conflict_aircraft_steps: int
    conflict_pairs: int
    congested_aircraft_steps: int
    reward_terms: dict[str, float]  # summed over all agents and steps
    actions: list[int]  # how often each action was chosen, in keys.ACTIONS order
    left: int  # aircraft that reached their last point
    truncated: int  # scenarios the horizon cap ended
    unfinished: int  # aircraft still waiting or airborne when the horizon cap ended them
    seconds: float = 0.0

    @property
    def reward_per_aircraft(self) -> float:
        """Total reward divided by the number of aircraft (the paper's per-agent figure)."""
        return sum(self.reward_terms.values()) / (self.flights * self.scenarios)

    def as_dict(self) -> dict:
        out = dict(self.__dict__)
        out["reward_per_aircraft"] = self.reward_per_aircraft
        out["reward_terms_per_aircraft"] = {
            k: v / (self.flights * self.scenarios) for k, v in self.reward_terms.items()
        }
        return out


def rollout(sim: Simulator, shifts_s: np.ndarray, policy: Policy = keep_schedule) -> RolloutSummary:
    """Run one episode of every scenario in ``shifts_s`` [B, F] to its end."""
    start = time.perf_counter()
    result = sim.reset(shifts_s)
    terms = np.zeros(len(REWARD_TERMS))
    actions = np.zeros(len(ACTIONS), dtype=np.int64)
    n_steps = agent_steps = conflicts = pairs = congested = 0
    while not (result.done | result.truncated).all():
        act = policy(result.observation, sim)
        actions += np.bincount(act, minlength=len(ACTIONS))
        result = sim.step(act)
        tr = result.transition
        n_steps += 1
        agent_steps += len(tr.ids)
        terms += tr.terms.sum(axis=0)
        conflicts += int(tr.conflict.sum())
        congested += int(tr.congested.sum())
        pairs += int(result.conflict_pairs.sum())
    return RolloutSummary(
        scenarios=len(result.done),
        flights=sim.n_flights,
        steps=n_steps,
        aircraft_steps=agent_steps,
        conflict_aircraft_steps=conflicts,
        conflict_pairs=pairs,
        congested_aircraft_steps=congested,
        reward_terms=dict(zip(REWARD_TERMS, terms.tolist())),
        actions=actions.tolist(),
        left=int(result.left.sum()),
        truncated=int(result.truncated.sum()),
        unfinished=int((result.waiting + result.active).sum()),
        seconds=time.perf_counter() - start,
    )
