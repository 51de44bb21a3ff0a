"""What speed control can do at all: unavoidable losses of separation, and the planner reference."""

import numpy as np
import pytest

from torchrl_atc.data import ScenarioSet, load_source
from torchrl_atc.evaluation.headroom import unavoidable_conflicts
from torchrl_atc.keys import KEEP, SLOW_DOWN, SPEED_UP
from torchrl_atc.sim import Simulator
from torchrl_atc.sim.planning import PLANS, plan, plans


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


def test_the_plans_are_each_action_at_every_step_or_once_then_the_base():
    assert PLANS == ("slow_down_each_step", "slow_down_once", "keep_each_step", "speed_up_once", "speed_up_each_step")
    names, first, later = plans(SPEED_UP)
    assert names == ("slow_down_each_step", "slow_down_once", "keep_each_step", "keep_once", "speed_up_each_step")
    assert first.tolist() == [SLOW_DOWN, SLOW_DOWN, KEEP, KEEP, SPEED_UP]
    assert later.tolist() == [SLOW_DOWN, SPEED_UP, KEEP, SPEED_UP, SPEED_UP]


def test_the_planner_over_a_speed_up_base_improves_on_speeding_up(day_and_shifts):
    """With base "speed up" the planner is a rollout improvement on that constant policy: it
    gains reward over it and leaves fewer losses of separation, and it differs from the
    planner over the scheduled speeds."""
    day, shifts = day_and_shifts
    sim = Simulator(day)
    fast, fast_reward = _conflict_steps(sim, shifts, lambda obs, s: np.full(len(obs.ids), SPEED_UP))
    planned, planned_reward = _conflict_steps(sim, shifts, lambda obs, s: plan(s, horizon=5, base=SPEED_UP))
    assert planned_reward > fast_reward and len(planned) < len(fast)
    r = sim.reset(shifts)
    for _ in range(40):  # into the day, where aircraft meet
        r = sim.step(np.full(len(r.observation.ids), SPEED_UP))
    over_fast, over_keep = plan(sim, base=SPEED_UP), plan(sim)
    assert len(over_fast) > 0 and (over_fast != over_keep).any()
    assert (over_fast == SPEED_UP).mean() > (over_keep == SPEED_UP).mean()
    with pytest.raises(ValueError, match="base must be an action"):
        plan(sim, base=3)


def test_the_registrys_planner_over_speed_up_observes_that_plan_through_atcenv(synthetic_day, tmp_path):
    """``planner_speed_up`` builds an environment whose session plans over "speed up", and the
    plan ATCEnv observes in each slot is that planner's action for the slot's aircraft."""
    from torchrl_atc.envs import ATCEnv
    from torchrl_atc.evaluation.registry import METHODS, Target
    from torchrl_atc.keys import ACTION, MASK

    env, policy = METHODS["planner_speed_up"](Target("low", "test", (0, 1), tmp_path, synthetic_day))
    assert env.session_config.plan_base == "speed_up" and env.session_config.plan_horizon == 5
    env.close()
    env = ATCEnv(synthetic_day, split="test", num_scenarios=2, backend="inproc", plan_horizon=5, plan_base="speed_up")
    td = env.reset()
    for _ in range(30):
        td = env.step(policy(td))["next"]
    sim = env._session.sim  # the in-process session's simulator, at the observed step
    planned = dict(zip(sim.active_ids.tolist(), plan(sim, base=SPEED_UP).tolist()))  # by scenario * flights + flight
    scenario, slot = td[MASK].nonzero(as_tuple=True)
    flight = td["aircraft", "flight"][scenario, slot]
    assert len(planned) == len(slot) > 0
    assert policy(td)[ACTION][scenario, slot].tolist() == [planned[k] for k in (scenario * sim.n_flights + flight).tolist()]
    assert not np.array_equal(np.array(list(planned.values())), plan(sim))  # over keep it plans otherwise
    env.close()
