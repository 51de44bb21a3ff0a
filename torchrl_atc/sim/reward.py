"""The reward of the paper, per aircraft and decision step (numpy only): the one file to read.

    r = conflict · I[lost separation with someone during the step]
      + congestion · I[more than N_c others within R_c at the step's end]
      + delay_per_km · (km behind schedule at the step's end)
      + fuel_per_mps2 · (v − v0)²

with the weights of :class:`~torchrl_atc.sim.config.RewardWeights` and ``v`` the mean ground
speed flown during the step. The simulator measures what happened (who lost separation, who
is where); this module turns that into the unweighted *events* (:data:`~torchrl_atc.keys.EVENTS`,
what evaluation counts), weights them into the *terms* (:data:`~torchrl_atc.keys.REWARD_TERMS`)
and sums those into the reward. For the look-ahead it says how one agent's deviation changes
its scenario's summed reward, from the pairs whose status the deviation changes.

Changing the reward is this file and :mod:`torchrl_atc.sim.config` only: everything above
the simulator reads events, terms and rewards by the names in :mod:`torchrl_atc.keys`.
"""

from __future__ import annotations

import numpy as np

from torchrl_atc.sim.config import RewardWeights
from torchrl_atc.sim.kinematics import Trajectory
from torchrl_atc.sim.routes import Routes


def weights(reward: RewardWeights) -> np.ndarray:
    """[4] the weight of each event, in :data:`~torchrl_atc.keys.REWARD_TERMS` order."""
    return np.array([reward.conflict, reward.congestion, reward.delay_per_km, reward.fuel_per_mps2])


def others_within(i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """[n] how many others each of ``n`` aircraft has within a radius, from the pairs
    (``i`` < ``j``) closer than it."""
    return np.bincount(i, minlength=n) + np.bincount(j, minlength=n)


def delay_and_fuel(routes: Routes, flight: np.ndarray, dist0_m: np.ndarray, seg0: np.ndarray, traj: Trajectory,
                   step_s: float, fuel_centre: str) -> tuple[np.ndarray, np.ndarray]:
    """The events of an aircraft's own flight over one step: (km behind schedule at the
    step's end, (v − v0)² in (m/s)²), from its state at the step's start (distance flown
    ``dist0_m``, segment ``seg0``) and its trajectory ``traj`` over the step.

    ``v0`` is the fuel-optimal speed: the scheduled speed of the stretch flown during the
    step (``fuel_centre="schedule"``), or the route's mean scheduled speed (``"mean"``)."""
    sched = routes.scheduled_distance(flight, traj.t0_s + step_s)
    behind_km = np.maximum(sched - traj.dist_m, 0.0) / 1000.0
    if fuel_centre == "mean":
        v0 = routes.mean_speed_mps[flight]
    else:  # the scheduled speed over the stretch flown during the step
        d1 = traj.dist_m
        sched_s = routes.scheduled_time(traj.seg, d1) - routes.scheduled_time(seg0, dist0_m)
        v0 = np.where(sched_s > 0, (d1 - dist0_m) / np.where(sched_s > 0, sched_s, 1.0), traj.mean_speed_mps)
    return behind_km, (traj.mean_speed_mps - v0) ** 2


def events(conflict: np.ndarray, congested: np.ndarray, delay_km: np.ndarray, fuel_mps2: np.ndarray) -> np.ndarray:
    """[A, 4] the unweighted events of A aircraft, in :data:`~torchrl_atc.keys.EVENTS` order."""
    return np.stack((conflict, congested, delay_km, fuel_mps2), axis=-1).astype(np.float64)


def terms(event_values: np.ndarray, w: np.ndarray) -> np.ndarray:
    """[A, 4] the weighted terms of events [A, 4]; the reward is their sum over the last axis."""
    return event_values * w


# --------------------------------------------------------------- look-ahead
def keep_reward(w: np.ndarray, conflict: np.ndarray, congested: np.ndarray, delay_km: np.ndarray,
                fuel_mps2: np.ndarray) -> np.ndarray:
    """[A] each agent's reward when everyone keeps its speed."""
    return w[0] * conflict + w[1] * congested + w[2] * delay_km + w[3] * fuel_mps2


def flagged_change(x: np.ndarray, y: np.ndarray, y_is_agent: np.ndarray, pair_keep: np.ndarray,
                   pair_new: np.ndarray, count_keep: np.ndarray, flag_keep: np.ndarray, threshold: int,
                   n_agents: int, up_new: np.ndarray | None = None, up_keep: np.ndarray | None = None) -> np.ndarray:
    """[n_agents] the change in the number of flagged aircraft of each agent's scenario when
    that agent alone deviates (everyone else keeps its speed).

    An aircraft is flagged when its count of partners exceeds ``threshold`` (conflicts:
    partners in loss of separation, threshold 0; congestion: others within R_c, threshold
    N_c) and, where ``up_*`` are given, it is still airborne at the step's end. The pairs
    (``x`` the deviating agent, ``y`` its partner) are every pair that may involve a
    deviating agent, with their status when both keep (``pair_keep``) and when ``x``
    deviates (``pair_new``); ``count_keep`` and ``flag_keep`` are every aircraft's count and
    flag when everyone keeps. Only agents' flags count towards an agent's change of reward
    (``y_is_agent``): an aircraft entering during the step gets no reward for it.
    """
    own = np.bincount(x, pair_new, n_agents) > threshold
    partner = (count_keep[y] - pair_keep + pair_new) > threshold
    if up_new is not None:
        own = up_new[:n_agents] & own
        partner = up_keep[y] & partner
    return (own.astype(float) - flag_keep[:n_agents]) + np.bincount(
        x, y_is_agent * (partner.astype(float) - flag_keep[y]), n_agents
    )


def deviation_reward(keep_total: np.ndarray, w: np.ndarray, d_conflict: np.ndarray, d_congested: np.ndarray,
                     delay_km: np.ndarray, fuel_mps2: np.ndarray, keep_delay_km: np.ndarray,
                     keep_fuel_mps2: np.ndarray) -> np.ndarray:
    """[A] the summed reward of each agent's scenario when that agent deviates: the
    everyone-keeps total plus the weighted changes of the events."""
    d_own = w[2] * (delay_km - keep_delay_km) + w[3] * (fuel_mps2 - keep_fuel_mps2)
    return keep_total + w[0] * d_conflict + w[1] * d_congested + d_own
