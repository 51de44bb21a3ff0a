"""Conflict prediction from flight plans: how close each aircraft will pass anyone in the
next minutes if all keep their speeds, and if it alone flies a speed step faster or slower.

What medium-term conflict detection tools show a controller: every aircraft's trajectory
along its planned route (turns and level changes included, not a straight extrapolation),
those that will enter the sector in that time included (their flight plans are known), and
the smallest horizontal distance to anyone at less than the vertical minimum. The
trajectories are flown with the simulator's own kinematics (:func:`~torchrl_atc.sim.kinematics.fly`,
speeds held) and sampled every ``horizon / samples``; between samples relative motion is
linear, so each interval's closest approach is exact.

**What is computed.** For agent ``x`` flying one of its three speeds and a partner ``y``
keeping its own (anyone of the same scenario, airborne or inbound), each sampling interval
gives the instant of the closest approach of the linear relative motion inside it, which
counts when both are airborne then (and, under the vertical rule, less than the vertical
minimum apart); the pair's pass is the closest of these, the agent's the closest over its
partners, capped at :data:`MISS_CAP_M`. Its time is that of the pass that sets it.

**How it is made cheap** (issue 28) without changing one value of that:

1. Trajectories are flown as route distances first, by the step's own motion model
   (:func:`~torchrl_atc.sim.kinematics.walk`: no trigonometry, every route walked once);
   positions on the sphere are computed only where a pair needs them, and at the chunks' ends.
2. Over every chunk of the horizon (:data:`CHUNK_S`, a decision step) each aircraft gets a
   straight *track*, from its position at the chunk's first sample to its last, flown at a
   constant rate, and how far it may stray from it at any instant (bounded from the route
   distances flown, :func:`_tracks`); the
   agent's other speeds stray farther by how far along its route the speed step puts it (a
   chord is no longer than the route between its ends). Two aircraft pass no closer in a
   chunk than their tracks do, less both strays.
3. Pairs come chunk by chunk from strips across the two axes of widest spread, each as wide
   as the widest box around a track (its stray and half the cap around it), swept along
   their length against their own and the next strip's aircraft; a pair is measured only in
   chunks where both are airborne, their altitudes may come within the vertical minimum, and
   their tracks come within the cap and their strays.
4. A chunk is skipped once its bound exceeds the closest pass found so far for that agent
   (or within that pair): it cannot change the minimum, nor which pass sets its time.

Every bound carries a metre of slack for rounding, so the pruned measurement equals the
exhaustive one (every pair, every interval) to the bit: ``predict(..., exhaustive=True)``,
which the tests compare. The kernels are compiled with numba (once per machine, ~15 s, then
loaded from numba's cache next to this file or in the user's cache directory): the work is a
few loops over a few dozen pairs on a regional day and a few thousand over Europe, too small
and too irregular for whole-array numpy calls to pay (measured: the numpy version spent most of
a regional day's prediction on call overhead, and most of a Europe day's on a KD-tree over
every sample's positions).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from torchrl_atc.geodesy import EARTH_RADIUS_M
from torchrl_atc.sim.kinematics import walk
from torchrl_atc.sim.proximity import VERTICAL_EPS_M
from torchrl_atc.sim.routes import TABLE_COLUMNS

MISS_CAP_M = 50_000.0
"""Choice: a predicted miss of more than 50 km (five separation minima) is reported as 50 km:
nothing to act on, and a bounded feature."""

CHUNK_S = 240.0
"""The span of the horizon one straight track covers: a decision step (4 samples of the default
1-min sampling). Measured on this machine at busy instants: 2-min chunks took the ELSA day's
prediction 1.7x as long (twice the sweeps and pairs for little less measuring), 8-min ones the
same as 4 within the noise (the strips are wider, the tracks stray farther)."""

_SLACK_M = 1.0
"""Slack on every distance bound (m), far above the rounding of positions ~6,400 km from the
Earth's centre (~1e-9 m)."""
_SLACK_S = 1e-6
"""Slack on every time bound (s)."""
_MIN_WIDTH_M = 1.0
"""The narrowest strip of the probe's sweep (m): the cap and the tracks make them far wider."""

_JIT = dict(cache=True, nogil=True, error_model="numpy")
"""The kernels' compilation: cached on disk, numpy's floating-point errors (inf and NaN, not
exceptions); the small helpers are also inlined where they are called (``inline="always"``:
measured, a call to place one sample's position cost more than the position)."""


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


def predict(sim, horizon_steps: int, samples_per_step: int, exhaustive: bool = False) -> Prediction:
    """The :class:`Prediction` of every current agent of ``sim`` (a
    :class:`~torchrl_atc.sim.simulator.Simulator`), aligned with its active ids.

    ``exhaustive``: measure every pair of the same scenario in every interval, without the
    bounds (the definition the pruned measurement reproduces; for the tests)."""
    cfg = sim.config
    agents = sim.active_ids
    horizon_s = horizon_steps * cfg.step_s
    if horizon_steps <= 0 or len(agents) == 0:
        return Prediction.nothing(len(agents), horizon_s)
    upto = int(np.searchsorted(sim._key_sorted, sim._clock_s + horizon_s, side="right"))
    present = np.concatenate((agents, sim._order[sim._admitted:upto]))  # the agents, then who enters in time
    # rows [0, n): everyone keeps its speed; [n, n + n_a): each agent faster; then slower
    band, own = cfg.max_speed_offset_mps, sim.offset_mps[agents]
    ids = np.concatenate((present, agents, agents))
    offset = np.concatenate((sim.offset_mps[present], np.minimum(own + cfg.speed_step_mps, band),
                             np.maximum(own - cfg.speed_step_mps, -band)))
    substeps = horizon_steps * samples_per_step
    per_chunk = max(1, round(CHUNK_S / (horizon_s / substeps)))
    vertical = cfg.vertical_separation_m - VERTICAL_EPS_M if cfg.vertical_rule else -1.0
    miss, when, faster, slower = _probe(
        sim.routes.table, sim.routes.last_point, sim.flight_of[ids], sim.seg[ids], sim.dist_m[ids], offset,
        sim.entry_s[ids], sim._t0(ids), sim.scenario_of[present], len(agents), horizon_s, substeps, per_chunk,
        MISS_CAP_M, vertical, exhaustive)
    return Prediction(miss, when, faster, slower)


# ------------------------------------------------------------------------ kernels
# Each reproduces the floating-point operations of the numpy code it replaces (Routes.along,
# the numpy measurement of a pass), in their order, so that every number comes out as that
# code computed it; the trajectories are kinematics.walk's, the step's own motion model.

_ENDS, _ANGLE, _SIN = (TABLE_COLUMNS.index(name) for name in ("start_x", "seg_angle", "sin_angle"))


@numba.njit(**_JIT)
def _probe(table, last_point, flight, seg0, dist0, offset, entry, t0, scenario, n_a, horizon_s, substeps, per_chunk,
           cap, vertical, exhaustive):
    """The four arrays of a :class:`Prediction` from the routes (:attr:`Routes.table`, the
    last point of each flight) and the rows of :func:`predict` (keeping speed for the n
    present aircraft, then each of the n_a agents faster, then slower); ``vertical`` the
    vertical minimum less its rounding slack, negative for the horizontal rule alone."""
    dist, seg, frac, alt, start, end, _, _ = walk(table, last_point, flight, seg0, dist0, offset, entry, t0, horizon_s,
                                                  substeps)
    flown = (dist, seg, frac, alt, start, end)
    pos = np.empty((len(flight), substeps + 1, 3))  # unit vectors, computed where needed (placed)
    placed = np.zeros((len(flight), substeps + 1), dtype=np.bool_)
    tracks = _tracks(table, flown, len(scenario), n_a, per_chunk, pos, placed)
    near = _screen(flown, tracks, t0, scenario, n_a, horizon_s / substeps, per_chunk, cap, vertical, exhaustive)
    return _measure(table, flown, tracks, near, pos, placed, offset, t0, n_a, horizon_s, per_chunk, cap, vertical,
                    exhaustive)


@numba.njit(inline="always", **_JIT)
def _dot3(x0, x1, x2, y0, y1, y2):
    """A 3-vector dot product summed as numpy's ``einsum`` sums one (the first and third
    products, then the second: two SIMD lanes and a tail), so that a kernel's numbers are
    those of the numpy code it replaces to the bit. It matters beyond the last bit: two
    aircraft in trail at one speed keep one distance, and which of the tied instants is the
    closest pass is decided by that bit."""
    return (x0 * y0 + x2 * y2) + x1 * y1


@numba.njit(inline="always", **_JIT)
def _chunk(c, per_chunk, substeps):
    """The first and last sample of chunk ``c``."""
    return c * per_chunk, min((c + 1) * per_chunk, substeps)


@numba.njit(inline="always", **_JIT)
def _place(table, seg, frac, r, k0, k1, pos, placed):
    """The unit vectors of row ``r`` at samples ``k0..k1`` into ``pos`` [R, S+1, 3], where not
    ``placed`` yet: what :meth:`Routes.along` computes (a fraction along the segment's great
    circle)."""
    for k in range(k0, k1 + 1):
        if placed[r, k]:
            continue
        sj, f = seg[r, k], frac[r, k]
        rest = 1.0 - f
        if table[sj, _ANGLE] < 1e-12:  # a zero-length segment
            wa, wb = rest, f
        else:
            om, s = table[sj, _ANGLE], table[sj, _SIN]
            wa, wb = math.sin(rest * om) / s, math.sin(f * om) / s
        ux = wa * table[sj, _ENDS] + wb * table[sj, _ENDS + 3]
        uy = wa * table[sj, _ENDS + 1] + wb * table[sj, _ENDS + 4]
        uz = wa * table[sj, _ENDS + 2] + wb * table[sj, _ENDS + 5]
        nrm = math.sqrt(_dot3(ux, uy, uz, ux, uy, uz))
        pos[r, k, 0], pos[r, k, 1], pos[r, k, 2] = ux / nrm, uy / nrm, uz / nrm
        placed[r, k] = True


@numba.njit(**_JIT)
def _tracks(table, flown, n, n_a, per_chunk, pos, placed):
    """Per chunk of the horizon, each present aircraft's straight track keeping its speed: from
    its position at the chunk's first sample to the one at its last, flown at a constant rate
    (``head``, ``tail`` [n, C, 3], m, ECEF); how far each row strays from its track at any
    instant (m) [R, C]; and each row's lowest and highest altitude (m) [R, C].

    A sample is within route distance ``s`` of the track's head and ``L - s`` of its tail
    (``L`` the route flown in the chunk; a chord is no longer than the route between its ends):
    so it lies within ``sqrt(L² - C²) / 2`` of the line through both (``C`` the track's length)
    at a foot between ``s - (L - C)`` and ``s`` from the head, and the track's point of its
    instant is ``w·C`` from the head. The chords between samples stray no farther (both are
    linear in between). Only the heads and tails are placed. An agent's faster or slower row
    strays as far as its keep row plus how far along its route the other speed puts it."""
    dist, seg, frac, alt = flown[:4]
    n_rows, substeps = dist.shape[0], dist.shape[1] - 1
    n_c = (substeps + per_chunk - 1) // per_chunk
    head, tail = np.empty((n, n_c, 3)), np.empty((n, n_c, 3))
    stray, alt_lo, alt_hi = np.empty((n_rows, n_c)), np.empty((n_rows, n_c)), np.empty((n_rows, n_c))
    for r in range(n_rows):  # a row at a time: its route's segments stay in the cache
        for c in range(n_c):
            k0, k1 = _chunk(c, per_chunk, substeps)
            lo, hi = np.inf, -np.inf
            for k in range(k0, k1 + 1):
                lo, hi = min(lo, alt[r, k]), max(hi, alt[r, k])
            alt_lo[r, c], alt_hi[r, c] = lo, hi
            if r < n:
                _place(table, seg, frac, r, k0, k0, pos, placed)
                _place(table, seg, frac, r, k1, k1, pos, placed)
                for a in range(3):
                    head[r, c, a], tail[r, c, a] = pos[r, k0, a] * EARTH_RADIUS_M, pos[r, k1, a] * EARTH_RADIUS_M
                chord = math.sqrt((tail[r, c, 0] - head[r, c, 0]) ** 2 + (tail[r, c, 1] - head[r, c, 1]) ** 2
                                  + (tail[r, c, 2] - head[r, c, 2]) ** 2)
                route = dist[r, k1] - dist[r, k0]
                slack = max(route - chord, 0.0)  # how much longer the route is than the chord
                off_line = 0.25 * slack * (route + chord)  # squared
                far = 0.0
                for k in range(k0 + 1, k1):
                    s_k, q = dist[r, k] - dist[r, k0], chord * (k - k0) / (k1 - k0)
                    along = max(abs(s_k - q), abs(s_k - slack - q))
                    far = max(far, math.sqrt(off_line + along * along))
                stray[r, c] = far + _SLACK_M
            else:
                x = (r - n) % n_a
                drift = 0.0
                for k in range(k0, k1 + 1):
                    drift = max(drift, abs(dist[r, k] - dist[x, k]))
                stray[r, c] = stray[x, c] + drift + _SLACK_M
    return head, tail, stray, alt_lo, alt_hi


@numba.njit(**_JIT)
def _screen(flown, tracks, t0, scenario, n_a, sample_s, per_chunk, cap, vertical, exhaustive):
    """Who each agent may pass within the cap of, and when: per agent x (in CSR form, its
    entries ``first[x]:first[x + 1]``), its partners ``partner`` and the chunks ``chunk`` in
    which they may, with how close their straight tracks come there (``gap``, m); ordered as
    the exhaustive measurement meets them (partners after x first, ascending, then those
    before it; each partner's chunks in time order).

    A pair may pass within the cap in a chunk where both are airborne, their altitudes are not
    a vertical minimum apart throughout, and their tracks come within the cap and their
    strays. What is checked holds for an aircraft at any of its speeds: its widest stray, its
    latest exit, the altitudes any of them flies. The pairs to check come chunk by chunk from
    strips across one of the two axes of widest spread, each as wide as the widest box around
    a track (its stray and half the cap around it), sorted along the other: boxes that
    overlap lie in one strip or two neighbouring ones, within that width along them.
    ``exhaustive``: every pair of the same scenario, every chunk."""
    start, end = flown[4], flown[5]
    head, tail, stray, alt_lo, alt_hi = tracks
    n, n_c, n_rows = head.shape[0], head.shape[1], stray.shape[0]
    substeps = flown[0].shape[1] - 1
    reach, last, low, high = stray[:n].copy(), end[:n].copy(), alt_lo[:n].copy(), alt_hi[:n].copy()
    for r in range(n, n_rows):
        x = (r - n) % n_a
        last[x] = max(last[x], end[r])
        for c in range(n_c):
            reach[x, c] = max(reach[x, c], stray[r, c])
            low[x, c], high[x, c] = min(low[x, c], alt_lo[r, c]), max(high[x, c], alt_hi[r, c])
    centre, half = np.empty((n, n_c, 3)), np.empty((n, n_c))  # of each track's box
    for p in range(n):
        for c in range(n_c):
            for a in range(3):
                centre[p, c, a] = 0.5 * (head[p, c, a] + tail[p, c, a])
            half[p, c] = 0.5 * math.sqrt((tail[p, c, 0] - head[p, c, 0]) ** 2 + (tail[p, c, 1] - head[p, c, 1]) ** 2
                                         + (tail[p, c, 2] - head[p, c, 2]) ** 2) + reach[p, c] + 0.5 * cap + _SLACK_M

    room = max(64, 16 * n)
    ex, ey, ec, eg = np.empty(room, np.int64), np.empty(room, np.int64), np.empty(room, np.int64), np.empty(room)
    m = 0  # entries (agent, partner, chunk, gap) so far
    lo3, hi3 = np.full(3, np.inf), np.full(3, -np.inf)
    for p in range(n):
        for c in range(n_c):
            for a in range(3):
                lo3[a], hi3[a] = min(lo3[a], centre[p, c, a]), max(hi3[a], centre[p, c, a])
    narrow = int(np.argmin(hi3 - lo3))  # the grid spans the other two axes
    a1, a2 = (1, 2) if narrow == 0 else ((0, 2) if narrow == 1 else (0, 1))
    order = np.arange(n)  # by strip, then along it: kept from chunk to chunk, which changes it little
    key, up = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.bool_)
    strip_of, id_of, up_of = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.bool_)
    along_of, across_of, half_of = np.empty(n), np.empty(n), np.empty(n)
    low_of, high_of, reach_of, at_of, move_of = np.empty(n), np.empty(n), np.empty(n), np.empty((n, 3)), np.empty((n, 3))
    along = np.empty(n)
    n_sc = scenario.max() + 1
    apart = vertical + _SLACK_M if vertical >= 0.0 and not exhaustive else np.inf  # altitudes this far apart never meet
    for c in range(n_c):
        k0, k1 = _chunk(c, per_chunk, substeps)
        t_begin, t_end = sample_s * k0 - _SLACK_S, sample_s * k1 + _SLACK_S
        width, base1, top1 = _MIN_WIDTH_M, np.inf, -np.inf
        for p in range(n):
            up[p] = exhaustive or (start[p] - t0[p] <= t_end and last[p] - t0[p] >= t_begin)  # airborne now
            width = max(width, 2.0 * half[p, c])
            base1, top1 = min(base1, centre[p, c, a1]), max(top1, centre[p, c, a1])
        if exhaustive:
            width = np.inf  # one strip, one window: every pair
        strips = int((top1 - base1) / width) + 2 if not exhaustive else 2  # in each scenario, one more than it has
        for p in range(n):
            key[p] = scenario[p] * strips + (int((centre[p, c, a1] - base1) / width) if not exhaustive else 0)
            along[p] = centre[p, c, a2]
        # by strip, then along it: the last chunk's order, regrouped by strip (stably), is nearly sorted
        order = _grouped(order, key, n_sc * strips)
        _insertion_sort(order, key, along)
        for u in range(n):  # this chunk's numbers in that order: the sweeps below read them in turn
            p = order[u]
            strip_of[u], id_of[u], up_of[u], along_of[u] = key[p], p, up[p], centre[p, c, a2]
            across_of[u], half_of[u] = centre[p, c, a1], half[p, c]
            low_of[u], high_of[u], reach_of[u] = low[p, c], high[p, c], reach[p, c]
            for a in range(3):
                at_of[u, a], move_of[u, a] = head[p, c, a], tail[p, c, a] - head[p, c, a]
        # each aircraft against those after it in its strip and those of the next strip, within
        # a window along the strip as wide as the widest box (pointers that only move forward)
        u0 = 0
        while u0 < n:
            u1 = u0
            while u1 < n and strip_of[u1] == strip_of[u0]:
                u1 += 1
            v1 = u1
            while v1 < n and strip_of[v1] == strip_of[u0] + 1:
                v1 += 1
            j = u1
            for u in range(u0, u1):
                if not up_of[u]:
                    continue
                while j < v1 and along_of[j] < along_of[u] - width:
                    j += 1
                for first_v, last_v in ((u + 1, u1), (j, v1)):  # this strip, then the next
                    for v in range(first_v, last_v):
                        if along_of[v] - along_of[u] > width:
                            break
                        p, q = id_of[u], id_of[v]
                        if (not up_of[v] or (p >= n_a and q >= n_a)
                                or abs(along_of[v] - along_of[u]) > half_of[u] + half_of[v]
                                or abs(across_of[v] - across_of[u]) > half_of[u] + half_of[v]
                                or low_of[v] - high_of[u] >= apart or low_of[u] - high_of[v] >= apart):
                            continue
                        # how close the straight tracks come: the closest approach of their linear relative motion
                        r0x, r0y, r0z = at_of[v, 0] - at_of[u, 0], at_of[v, 1] - at_of[u, 1], at_of[v, 2] - at_of[u, 2]
                        dx, dy, dz = move_of[v, 0] - move_of[u, 0], move_of[v, 1] - move_of[u, 1], move_of[v, 2] - move_of[u, 2]
                        tau = min(max(-(r0x * dx + r0y * dy + r0z * dz) / max(dx * dx + dy * dy + dz * dz, 1e-9), 0.0), 1.0)
                        g = math.sqrt((r0x + dx * tau) ** 2 + (r0y + dy * tau) ** 2 + (r0z + dz * tau) ** 2)
                        if exhaustive or g - reach_of[u] - reach_of[v] - _SLACK_M <= cap:
                            if m + 2 > len(ex):
                                ex, ey, ec, eg = _grown(ex), _grown(ey), _grown(ec), _grown(eg)
                            for agent, other in ((p, q), (q, p)):
                                if agent < n_a:
                                    ex[m], ey[m], ec[m], eg[m] = agent, other, c, g
                                    m += 1
            u0 = u1
    return _by_agent(ex[:m], ey[:m], ec[:m], eg[:m], n_a, n, n_c)


@numba.njit(**_JIT)
def _by_agent(agent, other, chunk, gap, n_a, n, n_c):
    """(first, partner, chunk, gap) of the entries (agent, partner, chunk, gap): grouped by agent
    (agent x's are ``first[x]:first[x + 1]``), each agent's ordered by partner (those after it
    first, then those before) and chunk, as the exhaustive measurement meets them."""
    m = len(agent)
    first = np.zeros(n_a + 1, dtype=np.int64)
    for e in range(m):
        first[agent[e] + 1] += 1
    first = np.cumsum(first)
    partner, chunk_of, gap_of, rank = np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m), np.empty(m, np.int64)
    fill = first[:-1].copy()
    for e in range(m):
        x = agent[e]
        f = fill[x]
        partner[f], chunk_of[f], gap_of[f] = other[e], chunk[e], gap[e]
        rank[f] = (other[e] + (0 if other[e] > x else n)) * n_c + chunk[e]
        fill[x] += 1
    for x in range(n_a):  # few entries each: an insertion sort
        for u in range(first[x] + 1, first[x + 1]):
            r, p, c, g = rank[u], partner[u], chunk_of[u], gap_of[u]
            v = u - 1
            while v >= first[x] and rank[v] > r:
                rank[v + 1], partner[v + 1], chunk_of[v + 1], gap_of[v + 1] = rank[v], partner[v], chunk_of[v], gap_of[v]
                v -= 1
            rank[v + 1], partner[v + 1], chunk_of[v + 1], gap_of[v + 1] = r, p, c, g
    return first, partner, chunk_of, gap_of


@numba.njit(**_JIT)
def _grown(a):
    """``a`` with twice the room (its first half kept)."""
    out = np.empty(2 * len(a), dtype=a.dtype)
    out[:len(a)] = a
    return out


@numba.njit(**_JIT)
def _grouped(order, key, n_keys):
    """``order`` sorted by ``key[order]`` (``0 <= key < n_keys``), keeping its order within a key:
    a counting sort."""
    first = np.zeros(n_keys + 1, dtype=np.int64)
    for p in order:
        first[key[p] + 1] += 1
    for k in range(n_keys):
        first[k + 1] += first[k]
    out = np.empty_like(order)
    for p in order:
        out[first[key[p]]] = p
        first[key[p]] += 1
    return out


@numba.njit(**_JIT)
def _insertion_sort(order, key, then):
    """Sort ``order`` in place by ``key[order]``, then ``then[order]``: linear when it is nearly
    sorted already."""
    for u in range(1, len(order)):
        p = order[u]
        v = u - 1
        while v >= 0 and (key[order[v]] > key[p] or (key[order[v]] == key[p] and then[order[v]] > then[p])):
            order[v + 1] = order[v]
            v -= 1
        order[v + 1] = p


@numba.njit(**_JIT)
def _measure(table, flown, tracks, near, pos, placed, offset, t0, n_a, horizon_s, per_chunk, cap, vertical,
             exhaustive):
    """Each agent's closest passes at its three speeds (and when, keeping speed) over what
    :func:`_screen` found: interval by interval in the chunks a partner may pass in, skipping a
    chunk whose bound exceeds the closest pass found so far."""
    dist, seg, frac, alt, start, end = flown
    stray, alt_lo, alt_hi = tracks[2:]
    first, partner, chunk, gap = near
    n = tracks[0].shape[0]
    substeps = dist.shape[1] - 1
    sample_s = horizon_s / substeps
    out = np.empty((4, n_a))
    for x in range(n_a):
        for variant in range(3):
            row = x if variant == 0 else n + (variant - 1) * n_a + x
            slot = (0, 2, 3)[variant]  # miss, (when,) faster, slower
            if variant and offset[row] == offset[x]:  # at the edge of its band: the same trajectory
                out[slot, x] = out[0, x]
                continue
            best, when = cap, horizon_s
            e = first[x]
            while e < first[x + 1]:  # a partner at a time
                y = partner[e]
                pair_min, pair_at = np.inf, np.inf
                while e < first[x + 1] and partner[e] == y:
                    c = chunk[e]
                    k0, k1 = _chunk(c, per_chunk, substeps)
                    if exhaustive or not (
                            t0[y] + sample_s * k1 + _SLACK_S < max(start[row], start[y])  # not both airborne
                            or t0[y] + sample_s * k0 - _SLACK_S > min(end[row], end[y])
                            or (vertical >= 0.0 and (alt_lo[y, c] - alt_hi[row, c] >= vertical + _SLACK_M
                                                     or alt_lo[row, c] - alt_hi[y, c] >= vertical + _SLACK_M))
                            or gap[e] - stray[row, c] - stray[y, c] - _SLACK_M > min(pair_min, best)):
                        _place(table, seg, frac, row, k0, k1, pos, placed)
                        _place(table, seg, frac, y, k0, k1, pos, placed)
                        for s in range(k0, k1):
                            d, at = _interval_pass(pos, alt, row, y, s, t0[y], sample_s, vertical)
                            if d < pair_min and at >= max(start[row], start[y]) and at <= min(end[row], end[y]):
                                pair_min, pair_at = d, at
                    e += 1
                if pair_min < cap and pair_min <= best:
                    best, when = pair_min, pair_at - t0[y]
            out[slot, x] = best
            if variant == 0:
                out[1, x] = when
    return out[0], out[1], out[2], out[3]


@numba.njit(inline="always", **_JIT)
def _interval_pass(pos, alt, a, b, s, t0, sample_s, vertical):
    """The closest approach of rows ``a`` and ``b`` in sampling interval ``s`` (m) and its
    instant (s), inf where the vertical rule separates them then: the numpy measurement's
    operations (relative positions in metres, linear between samples)."""
    r0x = (pos[b, s, 0] - pos[a, s, 0]) * EARTH_RADIUS_M
    r0y = (pos[b, s, 1] - pos[a, s, 1]) * EARTH_RADIUS_M
    r0z = (pos[b, s, 2] - pos[a, s, 2]) * EARTH_RADIUS_M
    dx = (pos[b, s + 1, 0] - pos[a, s + 1, 0]) * EARTH_RADIUS_M - r0x
    dy = (pos[b, s + 1, 1] - pos[a, s + 1, 1]) * EARTH_RADIUS_M - r0y
    dz = (pos[b, s + 1, 2] - pos[a, s + 1, 2]) * EARTH_RADIUS_M - r0z
    tau = -_dot3(r0x, r0y, r0z, dx, dy, dz) / max(_dot3(dx, dy, dz, dx, dy, dz), 1e-9)
    tau = min(max(tau, 0.0), 1.0)
    if vertical >= 0.0:
        dh = (alt[b, s] + tau * (alt[b, s + 1] - alt[b, s])) - (alt[a, s] + tau * (alt[a, s + 1] - alt[a, s]))
        if not abs(dh) < vertical:
            return np.inf, np.inf
    px, py, pz = r0x + dx * tau, r0y + dy * tau, r0z + dz * tau
    ts = t0 + sample_s * s
    return math.sqrt(px * px + py * py + pz * pz), ts + tau * ((t0 + sample_s * (s + 1)) - ts)
