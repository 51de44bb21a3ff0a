"""Route geometry of a day, precomputed once and shared by every scenario of that day.

Scenarios of one day differ only in when each flight enters, so the routes (points as unit
vectors, cumulative distances, scheduled segment speeds) are built once. Everything is
indexed by the global point index ``p`` of :class:`~torchrl_atc.data.FlightPlans`; segment
``p`` runs from point ``p`` to point ``p + 1`` of the same flight.

Lookups that need "where on its own route is flight f at distance d / time t" are done for
all aircraft in one ``np.searchsorted`` over keys made monotone across flights
(``flight·STRIDE + value``), instead of a Python loop over flights.
"""

from __future__ import annotations

import numpy as np

from torchrl_atc.data.flightplan import FlightPlans
from torchrl_atc.geodesy import EARTH_RADIUS_M, central_angle, to_unit_vectors

_DIST_STRIDE = 1e8  # m, longer than any route
TABLE_COLUMNS = ("cum_dist_m", "next_cum_dist_m", "seg_len_m", "seg_speed_mps", "safe_len_m", "has_len",
                 "altitude_m", "next_altitude_m", "start_x", "start_y", "start_z", "end_x", "end_y", "end_z",
                 "seg_angle", "sin_angle")
"""The columns of :attr:`Routes.table`: what walking a route needs (the first eight, one cache
line), then what a position on a segment's great circle needs (its end points as unit vectors,
its angle, and the sine that :meth:`Routes.along` divides by; an angle under 1e-12 marks a
zero-length segment)."""
_TIME_STRIDE = 1e7  # s, longer than any day


class Routes:
    """Precomputed routes of a day (all arrays read-only numpy).

    Attributes (P points, F flights):
        unit: [P, 3] points as unit vectors.
        altitude_m: [P].
        cum_dist_m: [P] distance along the route from the flight's first point.
        seg_len_m, seg_angle, seg_speed_mps: [P] of the segment starting at the point
            (0 at a flight's last point).
        first_point, last_point: [F] global index of each flight's first and last point.
        total_dist_m, mean_speed_mps: [F] route length and average scheduled speed (v0).
        sched_first_s, sched_last_s: [F] scheduled entry and exit times (s since epoch).
        table: [P, 16] each segment's numbers in one row, for compiled code (:data:`TABLE_COLUMNS`).
    """

    def __init__(self, plans: FlightPlans):
        self.plans = plans
        n_f, n_p = plans.n_flights, plans.n_points
        off = plans.offsets
        self.first_point = off[:-1].astype(np.int64)
        self.last_point = (off[1:] - 1).astype(np.int64)
        self.flight_of_point = np.repeat(np.arange(n_f), np.diff(off))
        self.unit = to_unit_vectors(np.radians(plans.lat_deg), np.radians(plans.lon_deg))
        self.altitude_m = plans.altitude_m.astype(np.float64)
        self.time_s = plans.time_s.astype(np.float64)

        starts = plans.segment_mask()
        i = np.flatnonzero(starts)
        self.seg_angle = np.zeros(n_p)
        self.seg_angle[i] = central_angle(self.unit[i], self.unit[i + 1])
        self.seg_len_m = self.seg_angle * EARTH_RADIUS_M
        self._tiny = self.seg_angle < 1e-12
        self._sin_angle = np.where(self._tiny, 1.0, np.sin(self.seg_angle))
        dur = np.zeros(n_p)
        dur[i] = self.time_s[i + 1] - self.time_s[i]
        if np.any(dur[i] <= 0):
            raise ValueError("routes need strictly increasing times within each flight")
        self.seg_speed_mps = np.where(starts, self.seg_len_m / np.where(starts, dur, 1.0), 0.0)

        # direction of travel on arrival at each segment's end point (unit tangent there)
        self._arrival_dir = np.zeros((n_p, 3))
        a, b = self.unit[i], self.unit[i + 1]
        back = a - np.einsum("ij,ij->i", a, b)[:, None] * b
        norm = np.linalg.norm(back, axis=-1, keepdims=True)
        self._arrival_dir[i] = np.where(norm > 0, -back / np.where(norm > 0, norm, 1.0), 0.0)

        cum = np.cumsum(self.seg_len_m)
        # distance along the flight's own route: global cumsum minus the flight's start
        prev = np.concatenate(([0.0], cum))[self.first_point]
        self.cum_dist_m = np.concatenate(([0.0], cum[:-1])) - np.repeat(prev, np.diff(off))
        self.total_dist_m = self.cum_dist_m[self.last_point]
        self.sched_first_s = self.time_s[self.first_point]
        self.sched_last_s = self.time_s[self.last_point]
        self.mean_speed_mps = self.total_dist_m / (self.sched_last_s - self.sched_first_s)

        self._dist_keys = self.flight_of_point * _DIST_STRIDE + self.cum_dist_m
        self._t0 = float(self.sched_first_s.min()) if n_f else 0.0
        self._time_keys = self.flight_of_point * _TIME_STRIDE + (self.time_s - self._t0)
        if n_f and (self.total_dist_m.max() >= _DIST_STRIDE or (self.sched_last_s.max() - self._t0) >= _TIME_STRIDE):
            raise ValueError("a route is longer than the lookup stride allows")

        # lookup tables of the hot paths (one gather instead of an index shift and a select)
        def after(x):  # row p: point p + 1's value (the last row repeats itself)
            return np.concatenate((x[1:], x[-1:]))

        self.next_cum_dist_m = after(self.cum_dist_m)  # [P] the route distance at the end of segment p
        self.next_altitude_m = after(self.altitude_m)  # [P] the altitude at the end of segment p
        self._ends = np.concatenate((self.unit, after(self.unit)), axis=1)  # [P, 6] segment p's two end points
        self._has_len = self.seg_len_m > 0
        self._safe_len = np.where(self._has_len, self.seg_len_m, 1.0)
        self.table = np.ascontiguousarray(np.column_stack([
            self.cum_dist_m, self.next_cum_dist_m, self.seg_len_m, self.seg_speed_mps, self._safe_len,
            self._has_len.astype(np.float64), self.altitude_m, self.next_altitude_m,
            self._ends, self.seg_angle, self._sin_angle]))
        """[P, 16] every segment's numbers in one row (:data:`TABLE_COLUMNS`), for compiled code
        that walks many routes at once: two cache lines a segment instead of one per array."""

    @property
    def n_flights(self) -> int:
        return self.plans.n_flights

    def segment_at(self, flight: np.ndarray, dist_m: np.ndarray) -> np.ndarray:
        """Global index of the segment that holds distance ``dist_m`` of each flight's route.

        Distances before the start give the first segment, at or past the end the last one.
        """
        p = np.searchsorted(self._dist_keys, flight * _DIST_STRIDE + dist_m, side="right") - 1
        return np.minimum(np.maximum(p, self.first_point[flight]), self.last_point[flight] - 1)

    def position(self, seg: np.ndarray, dist_m: np.ndarray):
        """Unit vectors [N, 3] and altitudes [N] at route distance ``dist_m`` on segment ``seg``.

        Along the segment's great circle (spherical interpolation); a distance outside the
        segment extrapolates along the same great circle, which the simulator uses for the
        instants just before an aircraft enters or after it leaves. Altitude is linear in
        the distance and held constant outside the segment.
        """
        frac = self.fraction(seg, dist_m)
        f = np.minimum(np.maximum(frac, 0.0), 1.0)
        return self.along(seg, frac), (1.0 - f) * self.altitude_m[seg] + f * self.altitude_m[seg + 1]

    def unit_at(self, seg: np.ndarray, dist_m: np.ndarray) -> np.ndarray:
        """The unit vectors of :meth:`position` alone."""
        return self.along(seg, self.fraction(seg, dist_m))

    def along(self, seg: np.ndarray, frac: np.ndarray) -> np.ndarray:
        """Unit vectors [N, 3] a fraction ``frac`` along segment ``seg``'s great circle."""
        ends = self._ends.take(seg, axis=0)
        a, b = ends[:, :3], ends[:, 3:]
        omega = self.seg_angle.take(seg)
        # sin(xω)/sin(ω) tends to x for a (near) zero-length segment
        tiny, s = self._tiny.take(seg), self._sin_angle.take(seg)
        rest = 1.0 - frac
        wa, wb = np.sin(rest * omega) / s, np.sin(frac * omega) / s
        if tiny.any():
            wa, wb = np.where(tiny, rest, wa), np.where(tiny, frac, wb)
        u = wa[:, None] * a + wb[:, None] * b
        u /= np.sqrt(np.einsum("ij,ij->i", u, u))[:, None]
        return u

    def fraction(self, seg: np.ndarray, dist_m: np.ndarray) -> np.ndarray:
        """How far along segment ``seg`` distance ``dist_m`` lies (0 on a zero-length one)."""
        return np.where(self._has_len.take(seg), (dist_m - self.cum_dist_m.take(seg)) / self._safe_len.take(seg), 0.0)

    def direction(self, unit: np.ndarray, seg: np.ndarray) -> np.ndarray:
        """Unit tangent vectors [N, 3] at positions ``unit`` towards the end of segment ``seg``."""
        b = self.unit.take(seg + 1, axis=0)
        t = b - np.einsum("ij,ij->i", unit, b)[:, None] * unit
        n = np.sqrt(np.einsum("ij,ij->i", t, t))[:, None]
        # at the very end point: the direction in which the segment arrives there
        return np.where(n > 1e-12, t / np.maximum(n, 1e-300), self._arrival_dir.take(seg, axis=0))

    def scheduled_distance(self, flight: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """Distance (m) the schedule has flown at absolute time ``t_s`` (0 before, total after)."""
        key = flight * _TIME_STRIDE + (t_s - self._t0)
        p = np.searchsorted(self._time_keys, key, side="right") - 1
        p = np.minimum(np.maximum(p, self.first_point[flight]), self.last_point[flight] - 1)
        frac = np.minimum(np.maximum((t_s - self.time_s[p]) / (self.time_s[p + 1] - self.time_s[p]), 0.0), 1.0)
        return self.cum_dist_m[p] + frac * self.seg_len_m[p]

    def scheduled_time(self, seg: np.ndarray, dist_m: np.ndarray) -> np.ndarray:
        """Scheduled time (s since epoch) at route distance ``dist_m`` on segment ``seg``."""
        frac = np.minimum(np.maximum(self.fraction(seg, dist_m), 0.0), 1.0)
        return self.time_s[seg] + frac * (self.time_s[seg + 1] - self.time_s[seg])
