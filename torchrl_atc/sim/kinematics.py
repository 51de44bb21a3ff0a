"""Aircraft motion over one decision step, for many aircraft at once: the one motion model of
the step, the look-ahead and the conflict probe.

Within a decision step an aircraft's speed offset is constant, so on each route segment it
flies at ``scheduled segment speed + offset``: distance is a piecewise-linear function of
time, with breaks where it passes route points. :func:`fly` evaluates that function exactly
at the step's sample instants (every ``substep_s``) for all aircraft together: :func:`walk`,
compiled with numba, walks each route once from the aircraft's state to the last sample (and
on to its exit if that falls within the step), so no Python loop runs over aircraft or over
points.

Before an aircraft enters, and after it leaves, its samples are extrapolated along its
first / last segment at its speed there: relative motion stays linear inside every
sub-interval, and the conflict test then clips to the instants the aircraft is actually
airborne (:attr:`Trajectory.start_s`, :attr:`Trajectory.end_s`). Altitude is linear in
distance along each segment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from torchrl_atc.sim.routes import TABLE_COLUMNS, Routes

MIN_SPEED_MPS = 10.0
"""Floor on any flown speed, so that a (malformed) very slow segment cannot stall an aircraft."""


@dataclass
class Trajectory:
    """N aircraft over one step, sampled at ``t0 + j·substep_s``, j = 0..S.

    Positions along the route (``seg``/``dist`` per sample) are exact for every sample;
    the positions on the sphere are computed only where needed: at the step's middle and
    end for everyone, at every sample for the pairs a conflict test looks at
    (:meth:`sample_units`).

    Attributes:
        t0_s: [N] the step's start on each aircraft's scenario clock.
        sample_seg, sample_dist_m: [N, S+1] segment and route distance at each sample
            (extrapolated before entry / after exit).
        sample_frac: [N, S+1] how far along its segment each sample lies (unclipped: the
            positions on the sphere extrapolate along the segment's great circle).
        altitude_m: [N, S+1].
        start_s, end_s: [N] the part of the step during which the aircraft is airborne.
        dist_m: [N] route distance at the end of the step (clipped to the route length).
        seg: [N] segment at the end of the step.
        left: [N] the aircraft reached its last point during the step.
        mean_speed_mps: [N] distance flown over time airborne during the step (the
            current speed for an aircraft airborne for no time at all).
        max_speed_mps: the fastest any of them flies during the step.
    """

    routes: Routes
    t0_s: np.ndarray
    sample_seg: np.ndarray
    sample_dist_m: np.ndarray
    altitude_m: np.ndarray
    start_s: np.ndarray
    end_s: np.ndarray
    dist_m: np.ndarray
    seg: np.ndarray
    left: np.ndarray
    mean_speed_mps: np.ndarray
    sample_frac: np.ndarray
    max_speed_mps: float

    def __len__(self) -> int:
        return len(self.t0_s)

    def head(self, n: int) -> "Trajectory":
        """The first ``n`` aircraft."""
        return Trajectory(
            self.routes, *(getattr(self, f)[:n] for f in _PER_AIRCRAFT), max_speed_mps=self.max_speed_mps
        )

    def unit_at(self, sample: int) -> np.ndarray:
        """[N, 3] positions (unit vectors) of everyone at one sample."""
        return self.routes.along(self.sample_seg[:, sample], self.sample_frac[:, sample])

    def sample_units(self, rows: np.ndarray) -> np.ndarray:
        """[M, S+1, 3] positions at every sample of the aircraft ``rows``."""
        seg, frac = self.sample_seg[rows], self.sample_frac[rows]
        return self.routes.along(seg.ravel(), frac.ravel()).reshape(*seg.shape, 3)


_PER_AIRCRAFT = (
    "t0_s", "sample_seg", "sample_dist_m", "altitude_m", "start_s", "end_s", "dist_m", "seg", "left", "mean_speed_mps",
    "sample_frac",
)


def speed_mps(routes: Routes, seg: np.ndarray, offset_mps: np.ndarray) -> np.ndarray:
    """Ground speed flown on segment ``seg`` with speed offset ``offset_mps``."""
    return np.maximum(routes.seg_speed_mps[seg] + offset_mps, MIN_SPEED_MPS)


def fly(
    routes: Routes,
    flight: np.ndarray,
    dist_m: np.ndarray,
    seg: np.ndarray,
    offset_mps: np.ndarray,
    entry_s: np.ndarray,
    t0_s: np.ndarray,
    step_s: float,
    substeps: int,
) -> Trajectory:
    """Fly N aircraft from their times ``t0_s`` [N] for one step.

    ``dist_m``/``seg`` are each aircraft's state at ``t0_s`` (distance 0 on the first
    segment for an aircraft that enters during the step, at ``entry_s``). Each scenario
    has its own clock, hence one ``t0_s`` per aircraft.
    """
    d_j, seg_j, along, alt, start, end, exits, fastest = walk(
        routes.table, routes.last_point, np.asarray(flight), np.asarray(seg), np.asarray(dist_m, dtype=np.float64),
        np.asarray(offset_mps, dtype=np.float64), np.asarray(entry_s, dtype=np.float64),
        np.asarray(t0_s, dtype=np.float64), float(step_s), int(substeps))
    dist_end = np.minimum(d_j[:, -1], routes.total_dist_m[flight])
    airborne = end - start
    current = speed_mps(routes, seg, offset_mps)
    mean_speed = np.where(airborne > 0, (dist_end - dist_m) / np.where(airborne > 0, airborne, 1.0), current)
    return Trajectory(
        routes=routes,
        t0_s=t0_s,
        sample_seg=seg_j,
        sample_dist_m=d_j,
        altitude_m=alt,
        start_s=start,
        end_s=end,
        dist_m=dist_end,
        seg=seg_j[:, -1],
        left=exits,
        mean_speed_mps=mean_speed,
        sample_frac=along,
        max_speed_mps=float(fastest),
    )


_CUM, _NEXT_CUM, _LEN, _SPEED, _SAFE_LEN, _HAS_LEN, _ALT, _NEXT_ALT = (
    TABLE_COLUMNS.index(name) for name in ("cum_dist_m", "next_cum_dist_m", "seg_len_m", "seg_speed_mps",
                                            "safe_len_m", "has_len", "altitude_m", "next_altitude_m"))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def walk(table, last_point, flight, seg0, dist0, offset, entry, t0, step_s, substeps):
    """Every aircraft flown over the step, sampled every ``step_s / substeps``: route distance,
    segment, fraction along it (unclipped: positions extrapolate along the segment's great
    circle) and altitude at every sample [N, S+1]; the part of the step it is airborne (start,
    end [N]); whether it reaches its last point within the step (``1e-6`` s of rounding
    allowed: whole-second schedules end on grid instants) [N]; and the fastest anyone flies
    during the step (m/s).

    Each route is walked once, from the aircraft's segment to the last sample's, and on to its
    exit if that comes within the step: the times to each segment's end are summed in order,
    and a sample's distance is the distance where its segment starts plus the speed times the
    time since (:attr:`Routes.table` holds each segment's numbers in one row)."""
    n = len(flight)
    dist, frac, alt = np.empty((n, substeps + 1)), np.empty((n, substeps + 1)), np.empty((n, substeps + 1))
    seg = np.empty((n, substeps + 1), dtype=np.int64)
    start, end, exits = np.empty(n), np.empty(n), np.zeros(n, dtype=np.bool_)
    fastest = 0.0
    h = step_s / substeps
    for r in range(n):
        s0, d0, off = seg0[r], dist0[r], offset[r]
        begin = max(entry[r], t0[r])
        t1 = t0[r] + step_s
        n_valid = last_point[flight[r]] - s0  # segments from s0 to the route's last one
        w, v = 0, max(table[s0, _SPEED] + off, MIN_SPEED_MPS)
        fastest = max(fastest, v)
        before, reach = 0.0, (table[s0, _NEXT_CUM] - d0) / v  # time to the start and the end of segment s0 + w
        for k in range(substeps + 1):
            el = (t0[r] + h * k) - begin  # < 0 before entry
            while w < n_valid - 1 and reach <= el:
                w += 1
                before = reach
                v = max(table[s0 + w, _SPEED] + off, MIN_SPEED_MPS)
                fastest = max(fastest, v)
                reach = before + table[s0 + w, _LEN] / v
            sj = s0 + w
            if reach <= el:  # past the route's end: extrapolated along its last segment
                d = table[sj, _NEXT_CUM] + v * (el - reach)
            elif w > 0:
                d = table[sj, _CUM] + v * (el - before)
            else:
                d = d0 + v * (el - before)
            f = (d - table[sj, _CUM]) / table[sj, _SAFE_LEN] if table[sj, _HAS_LEN] > 0.0 else 0.0
            fc = min(max(f, 0.0), 1.0)
            dist[r, k], seg[r, k], frac[r, k] = d, sj, f
            alt[r, k] = table[sj, _ALT] + fc * (table[sj, _NEXT_ALT] - table[sj, _ALT])
        while w < n_valid - 1 and begin + reach <= t1 + 1e-6:  # does it leave within the step?
            w += 1
            v = max(table[s0 + w, _SPEED] + off, MIN_SPEED_MPS)
            fastest = max(fastest, v)
            reach = reach + table[s0 + w, _LEN] / v
        start[r] = begin
        if w == n_valid - 1:
            end[r], exits[r] = min(begin + reach, t1), begin + reach <= t1 + 1e-6
        else:
            end[r] = t1
    return dist, seg, frac, alt, start, end, exits, fastest
