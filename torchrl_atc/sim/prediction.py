"""Conflict prediction from flight plans: how close each aircraft will pass anyone in the
next minutes if all keep their speeds, and if it alone flies a speed step faster or slower
(numpy only).

What medium-term conflict detection tools show a controller: every aircraft's trajectory
along its planned route (turns and level changes included, not a straight extrapolation),
those that will enter the sector in that time included (their flight plans are known), and
the smallest horizontal distance to anyone at less than the vertical minimum. The
trajectories are flown with the simulator's own kinematics over the whole horizon at once
(:func:`~torchrl_atc.sim.kinematics.fly`, speeds held); between samples relative motion is
linear, so each interval's closest approach is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torchrl_atc.geodesy import EARTH_RADIUS_M
from torchrl_atc.sim.kinematics import fly
from torchrl_atc.sim import proximity
from torchrl_atc.sim.proximity import VERTICAL_EPS_M, ScenarioTree, arc_m, levels_apart, norm

MISS_CAP_M = 50_000.0
"""Choice: a predicted miss of more than 50 km (five separation minima) is reported as 50 km:
nothing to act on, and a bounded feature."""

PRUNE_FROM_PAIRS = 1000
"""From this many candidate pairs, those that cannot pass within :data:`MISS_CAP_M` are
dropped before their closest pass is measured (:func:`_pass_bound`). Measured: over Europe
(~10,000 pairs a step) the filter halves the day; on the ELSA day (~50) its extra calls cost
more than the rows it saves."""


@dataclass
class Prediction:
    """Per agent: the predicted closest pass to anyone within the horizon (capped at
    :data:`MISS_CAP_M`), when it happens (s from now; the horizon when nothing passes within
    the cap), and the closest pass if the agent alone held a speed step more or less."""

    miss_m: np.ndarray
    miss_s: np.ndarray
    miss_faster_m: np.ndarray
    miss_slower_m: np.ndarray

    @classmethod
    def nothing(cls, n: int, horizon_s: float) -> "Prediction":
        cap = np.full(n, MISS_CAP_M)
        return cls(cap, np.full(n, horizon_s), cap.copy(), cap.copy())


def predict(sim, horizon_steps: int, samples_per_step: int, window: int) -> tuple[Prediction, int]:
    """The :class:`Prediction` of every current agent of ``sim`` (a
    :class:`~torchrl_atc.sim.simulator.Simulator`), aligned with its active ids, and a
    guess of the route window for the next call (``window``: this call's guess, see
    :func:`~torchrl_atc.sim.kinematics.fly`).

    One pass for all: the trajectories of everyone keeping its speed and of each agent a
    speed step faster and slower are flown together, the pairs near each other at some
    sample come from one tree over every sample's positions, and the closest passes of all
    three from one evaluation over the pairs that may pass within the cap."""
    cfg = sim.config
    agents = sim.active_ids
    horizon_s = horizon_steps * cfg.step_s
    if horizon_steps <= 0 or len(agents) == 0:
        return Prediction.nothing(len(agents), horizon_s), window
    upto = int(np.searchsorted(sim._key_sorted, sim._clock_s + horizon_s, side="right"))
    inbound = sim._order[sim._admitted:upto]
    present = np.concatenate((agents, inbound))
    n, n_a, substeps = len(present), len(agents), horizon_steps * samples_per_step

    # rows [0, n): everyone keeps its speed; [n, n + n_a): each agent faster; then slower
    # (kinematics does not depend on who else is flown)
    band, own = cfg.max_speed_offset_mps, sim.offset_mps[agents]
    ids = np.concatenate((present, agents, agents))
    offset = np.concatenate((sim.offset_mps[present], np.minimum(own + cfg.speed_step_mps, band),
                             np.maximum(own - cfg.speed_step_mps, -band)))
    traj, window = fly(sim.routes, sim.flight_of[ids], sim.dist_m[ids], sim.seg[ids], offset, sim.entry_s[ids],
                       sim._t0(ids), horizon_s, substeps, window, summary=False)

    # how far each agent's faster and slower trajectories are from the one keeping its speed, at
    # every sample [n_a, S+1] (m): the gap along its route, no shorter than the chord between
    # the positions (routes are great-circle arcs with distance as arc length, extended the
    # same way before entry and past the end). Not a speed step times the time flown: the
    # faster one may reach a faster segment first (so6 has 15 m/s stretches before 200 m/s ones)
    d = traj.sample_dist_m
    gap = np.maximum(np.abs(d[n:n + n_a] - d[:n_a]), np.abs(d[n + n_a:] - d[:n_a]))

    # pairs that may pass within the cap: near each other at some sample, give or take how far
    # two aircraft fly apart in the time to the nearest sample (the fastest of all three
    # trajectories: a bound is all this needs, and a pair farther apart passes farther than the
    # cap) and how far a speed step usually moves the agent (a speed step times the horizon);
    # the few agents it moves farther take part with their faster and slower trajectories too.
    # The samples are told apart as scenarios are, so one tree finds the pairs of all of them.
    # For the few aircraft of a regional day, the step boundaries alone and matrix products
    # instead (a wider reach, many fewer layers).
    tree = n_a * n * (horizon_steps + 1) > proximity.DIRECT_PAIRS_MAX
    stride = 1 if tree else samples_per_step
    usual = cfg.speed_step_mps * horizon_s
    far = np.flatnonzero(gap.max(axis=1, initial=0.0) > usual)
    rows = np.concatenate((np.arange(n_a), n + far, n + n_a + far, np.arange(n_a, n)))  # agents first
    owner = np.concatenate((np.arange(n_a), far, far, np.arange(n_a, n)))  # the aircraft of each row
    seg, frac = traj.sample_seg[rows, ::stride], traj.sample_frac[rows, ::stride]
    layers = sim.routes.along(seg.ravel(), frac.ravel()).reshape(*seg.shape, 3).transpose(1, 0, 2)  # [L, rows, 3]
    scenario = sim.scenario_of[present][owner]
    # the searches take great-circle radii and compare chords: the arc of the chord wanted
    reach = arc_m(MISS_CAP_M + traj.max_speed_mps * stride * horizon_s / substeps + usual) + 1.0
    if not tree:
        p, q = proximity.pairs_within(layers, scenario, n_a + 2 * len(far), reach)
    else:
        layer = np.arange(len(layers))[:, None] * sim.n_scenarios + scenario
        p, q = ScenarioTree(layers.reshape(-1, 3), layer.ravel()).pairs(reach)
        p, q = p % len(rows), q % len(rows)
    p, q = owner[p], owner[q]
    p, q = np.minimum(p, q)[p != q], np.maximum(p, q)[p != q]
    key = np.sort(p * n + q)
    key = np.concatenate((key[:1], key[1:][key[1:] != key[:-1]]))  # each pair i < j once, in key order
    i, j = np.divmod(key[key < n_a * n], n)  # two inbound aircraft concern no agent
    i, j = np.concatenate((i, j)), np.concatenate((j, i))  # both ways round: each agent against each partner
    mine = i < n_a
    i, j = i[mine], j[mine]
    if cfg.vertical_rule:  # a pair apart at every sample never meets
        alt, vertical = traj.altitude_m, cfg.vertical_separation_m
        apart = levels_apart(alt[i], alt[j], vertical)
        # the faster and slower trajectories have levels of their own where the agent climbs or
        # descends: a pair is dropped only if all three are apart
        climbs = ((alt[n:n + n_a] != alt[:n_a]) | (alt[n + n_a:] != alt[:n_a])).any(axis=1)
        check = np.flatnonzero(apart & climbs[i])
        apart[check] = (levels_apart(alt[n + i[check]], alt[j[check]], vertical)
                        & levels_apart(alt[n + n_a + i[check]], alt[j[check]], vertical))
        i, j = i[~apart], j[~apart]
    if len(i) == 0:
        return Prediction.nothing(n_a, horizon_s), window

    # each agent's row in the three trajectories against its partner keeping its speed
    sample_s = horizon_s / substeps
    need = np.zeros(len(traj), dtype=bool)  # every sample's position, of the rows some pair needs only
    need[i], need[n + i], need[n + n_a + i], need[j] = True, True, True, True
    units = traj.sample_units(np.flatnonzero(need))  # [R, S+1, 3]
    slot = np.cumsum(need) - 1  # each needed row's place in units
    def relative(own, other):  # [M, S+1, 3] other's positions less own's (m)
        return (units[slot[other]] - units[slot[own]]) * EARTH_RADIUS_M

    r = relative(i, j)  # keeping speed
    prune = len(i) >= PRUNE_FROM_PAIRS
    if prune:  # first the pairs whose passes keeping speed no speed step brings within the cap
        bound = _pass_bound(r)
        # in an interval, the faster or slower trajectory is no farther from the one keeping
        # speed than at either end (both are linear between samples); a metre for rounding
        drift = np.maximum(gap[:, :-1], gap[:, 1:]) + 1.0  # [n_a, S]
        maybe = (bound - drift[i] < MISS_CAP_M + 1.0).any(axis=1)
        i, j, r, bound = i[maybe], j[maybe], r[maybe], bound[maybe]
    m = len(i)
    a, b = np.concatenate((i, n + i, n + n_a + i)), np.concatenate((j, j, j))
    r = np.concatenate((r, relative(n + i, j), relative(n + n_a + i, j)))  # [3m, S+1, 3]
    t = traj.t0_s[b, None] + sample_s * np.arange(substeps + 1)  # [3m, S+1]
    # measured only where they may pass within the cap: the others are capped alike
    near = slice(None)
    if prune:
        near = (np.concatenate((bound, _pass_bound(r[m:]))) < MISS_CAP_M + 1.0).any(axis=1)
    miss, when = np.full(3 * m, np.inf), np.full(3 * m, np.inf)
    miss[near], when[near] = _closest(r[near], traj.altitude_m[a[near]], (traj.start_s[a[near]], traj.end_s[a[near]]),
                                      traj.altitude_m[b[near]], (traj.start_s[b[near]], traj.end_s[b[near]]), t[near],
                                      cfg.vertical_separation_m if cfg.vertical_rule else None)
    best = np.full(3 * n_a, MISS_CAP_M)
    np.minimum.at(best, np.repeat(np.arange(3) * n_a, m) + np.concatenate((i, i, i)), np.minimum(miss, MISS_CAP_M))
    best = best.reshape(3, n_a)
    at = np.full(n_a, horizon_s)
    hit = (miss[:m] <= best[0, i]) & (miss[:m] < MISS_CAP_M)  # the pair that sets each agent's closest pass
    at[i[hit]] = (when[:m] - t[:m, 0])[hit]
    return Prediction(best[0], at, best[1], best[2]), window


def _pass_bound(r):
    """[M, S] a lower bound of how close pairs pass in each sampling interval, from their
    relative positions ``r`` [M, S+1, 3] (m, linear between samples): a point of a chord is
    no farther from either end than half its length, so no pass is closer than the nearer
    end less half the chord.

    A filter, cheaper than the measurement: over Europe four out of five candidate pairs
    never come within the cap of one another (measured: 2.0 of 11.6 million pair
    trajectories a day)."""
    d = norm(r)
    return np.minimum(d[:, :-1], d[:, 1:]) - 0.5 * norm(r[:, 1:] - r[:, :-1])


def _closest(r, alt_a, window_a, alt_b, window_b, t, vertical_m):
    """[M] the smallest horizontal distance of pairs over their sampled trajectories (``r``
    [M, S+1, 3]: b's position less a's, m), at instants when both are airborne (and closer
    than ``vertical_m`` vertically, if given), and [M] when it happens (inf where never)."""
    r0 = r[:, :-1]
    dr = r[:, 1:] - r0
    tau = np.clip(-np.einsum("msk,msk->ms", r0, dr) / np.maximum(np.einsum("msk,msk->ms", dr, dr), 1e-9), 0.0, 1.0)
    dist = norm(r0 + dr * tau[..., None])
    at = t[:, :-1] + tau * (t[:, 1:] - t[:, :-1])
    ok = (at >= np.maximum(window_a[0], window_b[0])[:, None]) & (at <= np.minimum(window_a[1], window_b[1])[:, None])
    if vertical_m is not None:
        dh = (alt_b[:, :-1] + tau * (alt_b[:, 1:] - alt_b[:, :-1])) - (alt_a[:, :-1] + tau * (alt_a[:, 1:] - alt_a[:, :-1]))
        ok &= np.abs(dh) < vertical_m - VERTICAL_EPS_M
    dist = np.where(ok, dist, np.inf)
    k = dist.argmin(axis=1)
    rows = np.arange(len(dist))
    return dist[rows, k], np.where(np.isfinite(dist[rows, k]), at[rows, k], np.inf)
