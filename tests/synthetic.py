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


def crossing_day(n_flights: int = 80, hours: float = 6.0, seed: int = 0):
    """A small day of ``n_flights`` flights, each crossing a 600 km box through its centre
    (43°N 10°E) on a straight route at 200–260 m/s, entering at uniform times over
    ``hours``, at FL340 or FL350: a few aircraft airborne at once, slots reused all day, and
    losses of separation where same-level routes meet at the centre. Returns the flights as
    lists of points (lat°, lon°, flight level, seconds after T0)."""
    rng = np.random.default_rng(seed)
    centre = np.radians([43.0, 10.0])
    flights = []
    for _ in range(n_flights):
        bearing = rng.uniform(0, 2 * np.pi)
        half_m = rng.uniform(250e3, 350e3)
        speed = rng.uniform(200.0, 260.0)
        fl = float(rng.choice([340.0, 350.0]))
        start = rng.uniform(0.0, hours * 3600.0)
        ends = [_destination(centre, bearing + np.pi, half_m), centre, _destination(centre, bearing, half_m)]
        flights.append([(float(np.degrees(lat)), float(np.degrees(lon)), fl, start + k * half_m / speed)
                        for k, (lat, lon) in enumerate(ends)])
    return flights


def _destination(origin: np.ndarray, bearing: float, dist_m: float) -> np.ndarray:
    """The point ``dist_m`` from ``origin`` (lat, lon in rad) along ``bearing`` on the sphere."""
    lat, lon = origin
    d = dist_m / EARTH_RADIUS_M
    lat2 = np.arcsin(np.sin(lat) * np.cos(d) + np.cos(lat) * np.sin(d) * np.cos(bearing))
    lon2 = lon + np.arctan2(np.sin(bearing) * np.sin(d) * np.cos(lat), np.cos(d) - np.sin(lat) * np.sin(lat2))
    return np.array([lat2, lon2])


def write_m1(flights, path) -> str:
    """Write flights (as :func:`crossing_day` returns them) as an ELSA M1 file, the format
    of the paper's day; returns the path as a source spec."""
    import datetime as dt

    lines = [f"{len(flights)}\tNflights"]
    for i, points in enumerate(flights, start=1):
        fields = []
        for lat, lon, fl, t in points:
            when = dt.datetime.fromtimestamp(T0 + t, tz=dt.timezone.utc)
            fields.append(f"{lat:.6f},{lon:.6f},{fl:g},{when:%Y-%m-%d} {when.hour}:{when.minute}:{when.second}:"
                          f"{when.microsecond},0")
        lines.append(f"{i}\t{len(points)}\t" + "\t".join(fields) + "\t")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return str(path)
