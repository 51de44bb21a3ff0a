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

from torchrl_atc.keys import EVENTS, REWARD_TERMS
from torchrl_atc.sim.config import RewardWeights
from torchrl_atc.sim.kinematics import Trajectory
from torchrl_atc.sim.routes import Routes


TERM_WEIGHTS = {"conflict": "conflict", "congestion": "congestion", "delay": "delay_per_km", "fuel": "fuel_per_mps2"}
"""The :class:`~torchrl_atc.sim.config.RewardWeights` field that weighs each term."""
OWN_EVENTS = ("delay_km", "fuel_mps2")
"""The events of an aircraft's own flight, which only its own speed changes (the others,
conflict and congestion, depend on who is near whom)."""


def weights(reward: RewardWeights) -> np.ndarray:
    """[len(REWARD_TERMS)] the weight of each event, in :data:`~torchrl_atc.keys.REWARD_TERMS` order."""
    return np.array([getattr(reward, TERM_WEIGHTS[term]) for term in REWARD_TERMS])


def others_within(i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """[n] how many others each of ``n`` aircraft has within a radius, from the pairs
    (``i`` < ``j``) closer than it."""
    return np.bincount(i, minlength=n) + np.bincount(j, minlength=n)


def own_events(routes: Routes, flight: np.ndarray, dist0_m: np.ndarray, seg0: np.ndarray, traj: Trajectory,
               step_s: float, reward: RewardWeights) -> np.ndarray:
    """[A, len(OWN_EVENTS)] the events of each aircraft's own flight over one step, from
    its state at the step's start (distance flown ``dist0_m``, segment ``seg0``) and its
    trajectory ``traj`` over the step:

    - ``delay_km``: km behind schedule at the step's end;
    - ``fuel_mps2``: (v − v0)² in (m/s)², ``v0`` the fuel-optimal speed: the scheduled speed of
      the stretch flown during the step (``fuel_centre="schedule"``), or the route's mean
      scheduled speed (``"mean"``).
    """
    sched = routes.scheduled_distance(flight, traj.t0_s + step_s)
    behind_km = np.maximum(sched - traj.dist_m, 0.0) / 1000.0
    if reward.fuel_centre == "mean":
        v0 = routes.mean_speed_mps[flight]
    else:  # the scheduled speed over the stretch flown during the step
        d1 = traj.dist_m
        sched_s = routes.scheduled_time(traj.seg, d1) - routes.scheduled_time(seg0, dist0_m)
        v0 = np.where(sched_s > 0, (d1 - dist0_m) / np.where(sched_s > 0, sched_s, 1.0), traj.mean_speed_mps)
    return np.stack((behind_km, (traj.mean_speed_mps - v0) ** 2), axis=-1)


def congested(others_within_rc: np.ndarray, threshold: int) -> np.ndarray:
    """Whether an aircraft has more than N_c (``threshold``) others within R_c."""
    return others_within_rc > threshold


def events(conflict: np.ndarray, is_congested: np.ndarray, own: np.ndarray) -> np.ndarray:
    """[A, len(EVENTS)] the unweighted events of A aircraft, in :data:`~torchrl_atc.keys.EVENTS`
    order: its conflict and congestion flags, and its :func:`own_events`."""
    named = {"conflict": conflict, "congested": is_congested, **{name: own[:, k] for k, name in enumerate(OWN_EVENTS)}}
    return np.stack([named[name] for name in EVENTS], axis=-1).astype(np.float64)


def terms(event_values: np.ndarray, w: np.ndarray) -> np.ndarray:
    """[A, len(REWARD_TERMS)] the weighted terms of events; the reward is their sum over the last axis."""
    return event_values * w


# --------------------------------------------------------------- look-ahead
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
                     own: np.ndarray, own_keep: np.ndarray) -> np.ndarray:
    """[A] the summed reward of each agent's scenario when that agent deviates: the
    everyone-keeps total plus the weighted changes of its flags (``d_*``, from
    :func:`flagged_change`) and of its own events (``own`` against ``own_keep``)."""
    at = {name: w[EVENTS.index(name)] for name in EVENTS}
    d_own = sum(at[name] * (own[:, k] - own_keep[:, k]) for k, name in enumerate(OWN_EVENTS))
    return keep_total + at["conflict"] * d_conflict + at["congested"] * d_congested + d_own
