"""Aircraft motion over one decision step, for many aircraft at once.

Within a decision step an aircraft's speed offset is constant, so on each route segment it
flies at ``scheduled segment speed + offset``: distance is a piecewise-linear function of
time, with breaks where it passes route points. :func:`fly` evaluates that function exactly
at the step's sample instants (every ``substep_s``) for all aircraft together, over a
window of the next W segments of each route (W grows until every aircraft's window covers
the step), so no Python loop runs over aircraft or over points.

Before an aircraft enters, and after it leaves, its samples are extrapolated along its
first / last segment at its speed there: relative motion stays linear inside every
sub-interval, and the conflict test then clips to the instants the aircraft is actually
airborne (:attr:`Trajectory.start_s`, :attr:`Trajectory.end_s`). Altitude is linear in
distance along each segment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torchrl_atc.sim.routes import Routes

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
            These four are None for a trajectory flown without its summary (:func:`fly`).
        max_speed_mps: the fastest any of them flies during the step.
    """

    routes: Routes
    t0_s: np.ndarray
    sample_seg: np.ndarray
    sample_dist_m: np.ndarray
    altitude_m: np.ndarray
    start_s: np.ndarray
    end_s: np.ndarray
    dist_m: np.ndarray | None
    seg: np.ndarray | None
    left: np.ndarray | None
    mean_speed_mps: np.ndarray | None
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
    window: int = 4,
    summary: bool = True,
) -> tuple[Trajectory, int]:
    """Fly N aircraft from their times ``t0_s`` [N] for one step; returns the trajectory
    and the window used.

    ``dist_m``/``seg`` are each aircraft's state at ``t0_s`` (distance 0 on the first
    segment for an aircraft that enters during the step, at ``entry_s``). Each scenario
    has its own clock, hence one ``t0_s`` per aircraft. ``window`` is a starting guess of
    how many segments a step can span; the returned value is a good guess for the next call.
    ``summary`` False leaves out the step's end state (``dist_m``, ``seg``, ``left``,
    ``mean_speed_mps`` are None): what a prediction, which only samples, does without.
    """
    n = len(flight)
    start = np.maximum(entry_s, t0_s)
    t_samples = t0_s[:, None] + step_s / substeps * np.arange(substeps + 1)
    elapsed = t_samples - start[:, None]  # [N, S+1], < 0 before entry
    t1 = t0_s + step_s
    last_seg = routes.last_point[flight] - 1
    remaining_first = routes.next_cum_dist_m.take(seg) - dist_m
    while True:
        idx = seg[:, None] + np.arange(window)[None, :]  # [N, W]
        valid = idx <= last_seg[:, None]
        idx_c = np.minimum(idx, last_seg[:, None])
        v = speed_mps(routes, idx_c, offset_mps[:, None])
        length = routes.seg_len_m[idx_c]
        length[:, 0] = remaining_first
        reach = np.cumsum(np.where(valid, length / v, np.inf), axis=1)  # time to each window end
        # a window covers the step when its end (short of the route's) is reached strictly
        # after the last sample and the exit test below: then no result depends on W, so
        # aircraft flown together or apart fly alike
        short = valid[:, -1] & ((reach[:, -1] <= elapsed[:, -1]) | (start + reach[:, -1] <= t1 + 1e-6))
        if n == 0 or not short.any():
            break
        window *= 2
    n_valid = np.minimum(last_seg - seg + 1, window)  # valid window segments (seg <= last_seg)
    # [N, S+1] segments completed: how many window ends each sample has reached. ``reach`` grows
    # along each row (only its first term can be negative), so the window ends any sample reaches
    # are a prefix of the columns: count over that prefix, one column at a time (a [N, W, S+1]
    # comparison summed over W costs twice as much)
    done = np.zeros(elapsed.shape, dtype=np.int64)
    for k in range(int(np.count_nonzero((reach <= elapsed[:, -1:]).any(axis=0)))):
        done += reach[:, k, None] <= elapsed
    exited = done >= n_valid[:, None]
    w = np.minimum(done, n_valid[:, None] - 1)  # window segment each sample lies on
    # time and distance at the start of that segment (its end, for samples after the exit)
    at = w + (window * np.arange(n))[:, None]  # [N, S+1] into the flattened [N, W] arrays
    reach_before = np.concatenate((np.zeros((n, 1)), reach), axis=1).ravel()  # time to each window start
    reach_prev = reach_before[at + np.arange(n)[:, None] + exited]  # its start (its end once exited)
    seg_j = idx_c.ravel()[at]
    base = np.where(exited, routes.next_cum_dist_m.take(seg_j), np.where(w > 0, routes.cum_dist_m.take(seg_j), dist_m[:, None]))
    d_j = base + v.ravel()[at] * (elapsed - reach_prev)

    along = routes.fraction(seg_j, d_j)  # what Routes.unit_at computes, kept for the positions
    frac = np.minimum(np.maximum(along, 0.0), 1.0)
    alt_j = routes.altitude_m.take(seg_j)
    alt = alt_j + frac * (routes.next_altitude_m.take(seg_j) - alt_j)
    exit_s = start + reach[np.arange(n), n_valid - 1]
    end = np.minimum(exit_s, t1)
    left = dist_end = mean_speed = seg_end = None
    if summary:
        left = exit_s <= t1 + 1e-6  # whole-second schedules end on grid instants; ignore rounding
        dist_end = np.minimum(d_j[:, -1], routes.total_dist_m[flight])
        airborne = end - start
        current = speed_mps(routes, seg, offset_mps)
        mean_speed = np.where(airborne > 0, (dist_end - dist_m) / np.where(airborne > 0, airborne, 1.0), current)
        seg_end = seg_j[:, -1]
    traj = Trajectory(
        routes=routes,
        t0_s=t0_s,
        sample_seg=seg_j,
        sample_dist_m=d_j,
        altitude_m=alt,
        start_s=start,
        end_s=end,
        dist_m=dist_end,
        seg=seg_end,
        left=left,
        mean_speed_mps=mean_speed,
        sample_frac=along,
        max_speed_mps=float(np.max(v, initial=0.0)),  # beyond the route's end, v repeats its last segment's
    )
    return traj, int(np.max(w[:, -1], initial=0)) + 2
