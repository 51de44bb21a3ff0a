"""Summary numbers of a day of flight plans (what ``torchrl-atc data info`` prints).

Activity convention: a flight is active (airborne in the airspace) at a grid instant ``t``
when ``first_time <= t < last_time``, on the grid of instants that are whole multiples of
``step_s`` since the Unix epoch (so midnight UTC is on the 4-minute grid). On the ELSA
reference day this gives peak 75 and 12,245 active aircraft-steps. The data README's
12,241 is this count less the 4 steps of flight 854, the one flight that ends after
midnight (2010-05-07 00:01:15): the README's measurement read only the time of day and so
lost it. The other conventions tried (either end open or closed, ends rounded to the
grid) give 12,234–12,254 with correct dates, none of them 12,241.
"""

from __future__ import annotations

import datetime as dt

import numpy as np

from torchrl_atc.data.flightplan import FlightPlans

DAY_S = 86_400.0


def active_counts(plans: FlightPlans, step_s: float = 240.0) -> tuple[np.ndarray, np.ndarray]:
    """Aircraft active at each grid instant, from the first one a flight is active at to the last.

    Returns ``(grid_s, count)``: [T] instants (seconds since the epoch, multiples of
    ``step_s``) and [T] int64 number of flights with ``first_time <= t < last_time``.
    """
    if plans.n_flights == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    k0 = np.ceil(plans.first_time_s / step_s).astype(np.int64)  # first instant >= first_time
    k1 = np.ceil(plans.last_time_s / step_s).astype(np.int64)   # first instant >= last_time
    base, n = int(k0.min()), int(k1.max() - k0.min()) + 1
    change = np.bincount(k0 - base, minlength=n) - np.bincount(k1 - base, minlength=n)
    return (base + np.arange(n)) * step_s, np.cumsum(change)


def day_info(plans: FlightPlans, step_s: float = 240.0) -> dict:
    """Summary of a day: sizes, time span, activity on the ``step_s`` grid, durations, speeds.

    Keys: ``source``, ``flights``, ``points``, ``points_per_flight_min``/``_max``,
    ``first_time``/``last_time`` (ISO-8601 UTC), ``step_s``, ``active_aircraft_steps``,
    ``peak_active``, ``mean_active`` (aircraft-steps × step_s / 24 h: the mean number
    active over one day), ``time_in_airspace_median_min``/``_p90_min`` (last minus first
    time), ``segment_speed_p5_mps``/``_median_mps``/``_p95_mps`` (great-circle length over
    scheduled duration) and ``dropped`` (the reader's counts).
    """
    _, count = active_counts(plans, step_s)
    active_steps = int(count.sum())
    duration_min = (plans.last_time_s - plans.first_time_s) / 60.0
    speeds = plans.segment_speeds_mps()
    speeds = speeds[np.isfinite(speeds)]

    def quantile(values: np.ndarray, q: float) -> float | None:
        return float(np.quantile(values, q)) if len(values) else None

    def iso(t: float) -> str:
        return dt.datetime.fromtimestamp(t, dt.timezone.utc).isoformat()

    per_flight = plans.points_per_flight
    return {
        "source": plans.source,
        "flights": plans.n_flights,
        "points": plans.n_points,
        "points_per_flight_min": int(per_flight.min()) if plans.n_flights else None,
        "points_per_flight_max": int(per_flight.max()) if plans.n_flights else None,
        "first_time": iso(plans.first_time_s.min()) if plans.n_flights else None,
        "last_time": iso(plans.last_time_s.max()) if plans.n_flights else None,
        "step_s": float(step_s),
        "active_aircraft_steps": active_steps,
        "peak_active": int(count.max()) if len(count) else 0,
        "mean_active": active_steps * step_s / DAY_S,
        "time_in_airspace_median_min": quantile(duration_min, 0.5),
        "time_in_airspace_p90_min": quantile(duration_min, 0.9),
        "segment_speed_p5_mps": quantile(speeds, 0.05),
        "segment_speed_median_mps": quantile(speeds, 0.5),
        "segment_speed_p95_mps": quantile(speeds, 0.95),
        "dropped": dict(plans.dropped),
    }
