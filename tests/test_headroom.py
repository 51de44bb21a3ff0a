"""What speed control can do at all: unavoidable losses of separation, and the planner reference."""

import numpy as np
import pytest

from torchrl_atc.data import ScenarioSet, load_source
from torchrl_atc.evaluation.headroom import unavoidable_conflicts
from torchrl_atc.keys import KEEP, SLOW_DOWN, SPEED_UP
from torchrl_atc.sim import Simulator
from torchrl_atc.sim.planning import plan


@pytest.fixture(scope="module")
def day_and_shifts(synthetic_day):
    day = load_source(synthetic_day)
    return day, ScenarioSet.of_split(day, "test").shifts_batch(np.arange(4))


def _conflict_steps(sim, shifts, policy):
    """(step, id) of every agent's loss of separation, and the total reward."""
    result, steps, total, t = sim.reset(shifts), [], 0.0, 0
    while not (result.done | result.truncated).all():
        result = sim.step(policy(result.observation, sim))
        tr = result.transition
        steps += [(t, i) for i in tr.ids[tr.conflict]]
        total += tr.reward.sum()
        t += 1
    return set(steps), total


def test_unavoidable_losses_of_separation_happen_whatever_the_speeds(day_and_shifts):
    day, shifts = day_and_shifts
    found = unavoidable_conflicts(day, shifts)
    hard = {tuple(row) for row in found["unavoidable_steps"].tolist()}
    assert 0 < sum(found["unavoidable"]) < sum(found["losses_of_separation"])
    sim = Simulator(day)
    schedule, _ = _conflict_steps(sim, shifts, lambda obs, s: np.full(len(obs.ids), KEEP))
    assert len(schedule) == sum(found["losses_of_separation"]) and hard <= schedule
    rng = np.random.default_rng(0)
    policies = [lambda obs, s: rng.integers(0, 3, len(obs.ids))] * 3 + [
        lambda obs, s: np.full(len(obs.ids), SPEED_UP), lambda obs, s: np.full(len(obs.ids), SLOW_DOWN),
        lambda obs, s: np.where(obs.flight % 2 == 0, SPEED_UP, SLOW_DOWN)]
    for policy in policies:  # random, constant and mixed speeds: every one still meets every unavoidable conflict
        steps, _ = _conflict_steps(sim, shifts, policy)
        assert hard <= steps


def test_the_planner_avoids_most_avoidable_conflicts_and_gains_reward(day_and_shifts):
    day, shifts = day_and_shifts
    sim = Simulator(day)
    schedule, schedule_reward = _conflict_steps(sim, shifts, lambda obs, s: np.full(len(obs.ids), KEEP))
    planned, planned_reward = _conflict_steps(sim, shifts, lambda obs, s: plan(s, horizon=5))
    unavoidable = sum(unavoidable_conflicts(day, shifts)["unavoidable"])
    assert planned_reward > schedule_reward
    # measured: half of the avoidable ones left (the synthetic routes all meet at one point); on the ELSA day a third
    assert len(planned) - unavoidable < 0.6 * (len(schedule) - unavoidable)
