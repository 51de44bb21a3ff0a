"""Hand-made flight plans for physics tests whose answers can be computed by hand."""

from __future__ import annotations

import numpy as np

from torchrl_atc.data.flightplan import FlightPlans
from torchrl_atc.geodesy import EARTH_RADIUS_M, FLIGHT_LEVEL_M

T0 = 1_273_104_000.0  # 2010-05-06 00:00 UTC, a multiple of the 240 s grid
DEG_M = np.pi * EARTH_RADIUS_M / 180.0  # metres per degree of great circle


def plans(flights: list[list[tuple[float, float, float, float]]]) -> FlightPlans:
    """Flight plans from lists of points (lat°, lon°, flight level, seconds after T0)."""
    pts = np.array([p for f in flights for p in f], dtype=np.float64)
    n = len(flights)
    offsets = np.concatenate(([0], np.cumsum([len(f) for f in flights]))).astype(np.int64)
    names = np.array([f"F{i}" for i in range(n)])
    return FlightPlans(
        flight_id=names,
        callsign=names,
        aircraft_type=np.array(["A320"] * n),
        offsets=offsets,
        lat_deg=pts[:, 0],
        lon_deg=pts[:, 1],
        altitude_m=pts[:, 2] * FLIGHT_LEVEL_M,
        time_s=T0 + pts[:, 3],
    )


def eastbound(lat: float, lon0: float, km: float, speed_mps: float, t_start: float, fl: float = 350.0):
    """A two-point route along the equator (a great circle), ``km`` long; ``lat`` must be 0."""
    assert lat == 0.0
    dlon = km * 1000.0 / DEG_M
    return [(0.0, lon0, fl, t_start), (0.0, lon0 + dlon, fl, t_start + km * 1000.0 / speed_mps)]


def northbound(lon: float, lat0: float, km: float, speed_mps: float, t_start: float, fl: float = 350.0):
    """A two-point route along the meridian ``lon`` (a great circle), ``km`` long."""
    dlat = km * 1000.0 / DEG_M
    return [(lat0, lon, fl, t_start), (lat0 + dlat, lon, fl, t_start + km * 1000.0 / speed_mps)]
