"""Reader for ELSA-ABM "M1" flight-plan files (the paper's reference day, 1,668 flights).

Format, tab-separated: line 1 is ``N<TAB>Nflights``; then one flight per line,
``ID<TAB>n_points<TAB>`` followed by ``n_points`` fields ``lat,lon,FL,YYYY-MM-DD
H:M:S:usec,sector`` (degrees, flight level, UTC time, sector -1 outside controlled
airspace), often with a trailing tab. Altitude is FL × 100 ft in metres.

Lines are split in Python (one flight a line); the points of the whole file are then
split, converted and checked at once with numpy. Repeated times within a flight are merged
and flights left with fewer than 2 points dropped (:meth:`FlightPlans.from_points`; the
reference day has neither).

A flight plan is checked against the physical bounds of :mod:`torchrl_atc.data.checks`:
flight levels within :data:`~torchrl_atc.data.checks.PLAN_FL_RANGE`, ground speed between
successive points at most :data:`~torchrl_atc.data.checks.MAX_PLAN_SPEED_MPS`, a flight at
most :data:`~torchrl_atc.data.checks.MAX_PLAN_DURATION_S` long, and every flight id once.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np

from torchrl_atc.data.checks import (
    LAT_LIMIT_DEG, LON_LIMIT_DEG, MAX_PLAN_DURATION_S, MAX_PLAN_SPEED_MPS, PLAN_FL_RANGE, first_outside, first_repeat,
    first_unconvertible, unconvertible_reason,
)
from torchrl_atc.data.errors import DataFormatError
from torchrl_atc.data.flightplan import FlightPlans
from torchrl_atc.geodesy import FLIGHT_LEVEL_M, haversine_m

POINT_FIELDS = ("lat", "lon", "flight_level", "time", "sector")
_TIME_PARTS = ("date", "hour", "minute", "second", "microsecond")


def read_elsa_m1(path: str | Path) -> FlightPlans:
    """The flights of an ELSA M1 file.

    Raises:
        DataFormatError: naming the file, line and field, for a bad header or flight
            count, a flight id met twice, a line with fewer or more points than it
            announces, a field that is not a number or a date, a latitude, longitude or
            flight level out of range, times that go backwards within a flight, a flight
            faster or longer than any airliner flies (see the module docstring).
    """
    path = Path(path)
    with open(path, encoding="utf-8", errors="replace", newline="") as fh:
        lines = fh.read().split("\n")
    n_declared = _header(path, lines[0])
    ids, id_line, n_points, points, point_line, point_index = [], [], [], [], [], []
    for i, line in enumerate(lines[1:], start=2):
        fields = line.rstrip("\r").rstrip("\t").split("\t")
        if fields == [""]:
            continue
        if len(fields) < 2 or not fields[0].strip():
            raise DataFormatError(path, i, None, "a flight line starts 'ID<TAB>n_points<TAB>'")
        try:
            n = int(fields[1])
        except ValueError:
            raise DataFormatError(path, i, "n_points", f"{fields[1]!r} is not a whole number") from None
        if n != len(fields) - 2:
            what = "truncated" if len(fields) - 2 < n else "too long"
            raise DataFormatError(path, i, "n_points", f"line {what}: n_points says {n}, the line has {len(fields) - 2} points")
        ids.append(fields[0].strip())
        id_line.append(i)
        n_points.append(n)
        points.extend(fields[2:])
        point_line.append(np.full(n, i))
        point_index.append(np.arange(1, n + 1))
    if len(ids) != n_declared:
        raise DataFormatError(path, 1, "n_flights", f"the header says {n_declared} flights, the file has {len(ids)}")
    if not points:
        raise DataFormatError(path, 1, "n_flights", "the file holds no flights with points")
    _check_unique_ids(path, np.array(ids, dtype=str), id_line)
    where = (np.concatenate(point_line), np.concatenate(point_index))  # each point's line, index in it
    lat, lon, fl, time_s = _points(path, np.array(points, dtype=str), *where)
    offsets = np.concatenate(([0], np.cumsum(n_points))).astype(np.int64)
    _check_time_order(path, time_s, offsets, *where)
    _check_motion(path, lat, lon, time_s, offsets, *where)
    n = len(ids)
    return FlightPlans.from_points(
        flight_id=np.array(ids, dtype=str),
        callsign=np.full(n, "", dtype=str),
        aircraft_type=np.full(n, "", dtype=str),
        offsets=offsets,
        lat_deg=lat,
        lon_deg=lon,
        altitude_m=fl * FLIGHT_LEVEL_M,
        time_s=time_s,
        source=f"ELSA M1 {path.name}",
    )


def _header(path: Path, line: str) -> int:
    """The flight count announced by line 1 (``N<TAB>Nflights``)."""
    fields = line.rstrip("\r").split("\t")
    try:
        n = int(fields[0])
    except ValueError:
        raise DataFormatError(path, 1, "n_flights", f"{fields[0]!r} is not a whole number (line 1 is 'N<TAB>Nflights')") from None
    if n < 0:
        raise DataFormatError(path, 1, "n_flights", f"{n} is negative")
    return n


def _split(path: Path, text: np.ndarray, sep: str, names: tuple[str, ...], line: np.ndarray, index: np.ndarray,
           what: str) -> list[np.ndarray]:
    """Columns of ``text`` split at ``sep`` into ``len(names)`` parts (checked first)."""
    bad = np.flatnonzero(np.char.count(text, sep) != len(names) - 1)
    if len(bad):
        b = bad[0]
        raise DataFormatError(path, line[b], what, f"{str(text[b])!r} does not have the {len(names)} parts {sep.join(names)}", point=index[b])
    flat = np.array(sep.join(text.tolist()).split(sep), dtype=str).reshape(len(text), len(names)) if len(text) else np.zeros((0, len(names)), str)
    return [flat[:, j] for j in range(len(names))]


def _numbers(path: Path, text: np.ndarray, dtype, field: str, line: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``text`` converted to ``dtype``; a DataFormatError for the first entry that is not a number."""
    try:
        values = text.astype(dtype)
    except (ValueError, OverflowError):
        k = first_unconvertible(text, dtype)
        raise DataFormatError(path, line[k], field, unconvertible_reason(text[k], dtype), point=index[k]) from None
    if dtype is np.float64:
        bad = np.flatnonzero(~np.isfinite(values))
        if len(bad):
            raise DataFormatError(path, line[bad[0]], field, f"{str(text[bad[0]])!r} is not a finite number", point=index[bad[0]])
    return values


def _points(path: Path, points: np.ndarray, line: np.ndarray, index: np.ndarray):
    """[P] latitude, longitude (degrees), flight level and time (s since the epoch) of the points."""
    lat_t, lon_t, fl_t, time_t, sector_t = _split(path, points, ",", POINT_FIELDS, line, index, "point")
    lat = _numbers(path, lat_t, np.float64, "lat", line, index)
    lon = _numbers(path, lon_t, np.float64, "lon", line, index)
    fl = _numbers(path, fl_t, np.float64, "flight_level", line, index)
    _numbers(path, sector_t, np.int64, "sector", line, index)
    for name, values, limit in (("lat", lat, LAT_LIMIT_DEG), ("lon", lon, LON_LIMIT_DEG)):
        b = first_outside(values, -limit, limit)
        if b is not None:
            raise DataFormatError(path, line[b], name, f"{values[b]:g} is outside [-{limit:g}, {limit:g}]", point=index[b])
    b = first_outside(fl, *PLAN_FL_RANGE)
    if b is not None:
        raise DataFormatError(path, line[b], "flight_level", f"FL {fl[b]:g} is outside [FL {PLAN_FL_RANGE[0]:g}, FL {PLAN_FL_RANGE[1]:g}], "
                              "the levels a flight plan can hold", point=index[b])
    date_t, *clock_t = _split(path, np.char.replace(time_t, " ", ":"), ":", _TIME_PARTS, line, index, "time")
    h, m, s, us = (_numbers(path, c, np.int64, "time", line, index) for c in clock_t)
    bad = np.flatnonzero((h < 0) | (h > 23) | (m < 0) | (m > 59) | (s < 0) | (s > 59) | (us < 0) | (us > 999_999))
    if len(bad):
        raise DataFormatError(path, line[bad[0]], "time", f"{str(time_t[bad[0]])!r} is not a time H:M:S:usec", point=index[bad[0]])
    return lat, lon, fl, _midnight_s(path, date_t, line, index) + h * 3600.0 + m * 60.0 + s + us * 1e-6


def _midnight_s(path: Path, dates: np.ndarray, line: np.ndarray, index: np.ndarray) -> np.ndarray:
    """[P] seconds since the epoch of the UTC midnight starting each ``YYYY-MM-DD`` date."""
    values, inverse = np.unique(dates, return_inverse=True)
    seconds = np.empty(len(values))
    for k, value in enumerate(values.tolist()):
        try:
            day = dt.date.fromisoformat(value)
        except ValueError:
            b = np.argmax(inverse == k)
            raise DataFormatError(path, line[b], "time", f"{value!r} is not a date YYYY-MM-DD", point=index[b]) from None
        seconds[k] = dt.datetime(day.year, day.month, day.day, tzinfo=dt.timezone.utc).timestamp()
    return seconds[inverse.ravel()]


def _check_time_order(path: Path, time_s: np.ndarray, offsets: np.ndarray, line: np.ndarray, index: np.ndarray) -> None:
    """Raise for the first point scheduled before the previous point of its flight."""
    back = np.flatnonzero(np.diff(time_s) < 0) + 1
    back = back[~np.isin(back, offsets)]  # a flight's first point has no previous one
    if len(back):
        b = back[0]
        before = dt.datetime.fromtimestamp(time_s[b - 1], dt.timezone.utc).isoformat()
        after = dt.datetime.fromtimestamp(time_s[b], dt.timezone.utc).isoformat()
        raise DataFormatError(path, line[b], "time", f"{after} is before the previous point's {before} (times go backwards)", point=index[b])


def _check_unique_ids(path: Path, ids: np.ndarray, id_line: list[int]) -> None:
    """Raise for the first flight id already given to a flight on an earlier line."""
    repeat = first_repeat(ids)
    if repeat is not None:
        earlier, later = repeat
        raise DataFormatError(path, id_line[later], "flight_id", f"{str(ids[later])!r} is the id of line {id_line[earlier]} too")


def _check_motion(path: Path, lat: np.ndarray, lon: np.ndarray, time_s: np.ndarray, offsets: np.ndarray,
                  line: np.ndarray, index: np.ndarray) -> None:
    """Raise for the first point reached faster than an airliner flies, or too late after
    its flight's first point (times already checked not to go backwards).

    Speeds are those of the segments the plan flies: a point at the previous point's time
    is merged into it (:meth:`FlightPlans.from_points`), so a segment starts at the first
    point of its time."""
    flight = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    late = np.flatnonzero(time_s - time_s[offsets[flight]] > MAX_PLAN_DURATION_S)
    if len(late):
        b, first = late[0], offsets[flight[late[0]]]
        raise DataFormatError(path, line[b], "time", f"{(time_s[b] - time_s[first]) / 3600:.1f} h after the flight's first point, "
                              f"longer than a flight plan lasts ({MAX_PLAN_DURATION_S / 3600:g} h)", point=index[b])
    kept = np.ones(len(time_s), dtype=bool)
    kept[1:] = (time_s[1:] != time_s[:-1]) | (flight[1:] != flight[:-1])
    k = np.flatnonzero(kept)
    same_flight = flight[k[:-1]] == flight[k[1:]]
    a, b = k[:-1][same_flight], k[1:][same_flight]  # the segments a -> b the plan flies
    rad_lat, rad_lon = np.radians(lat), np.radians(lon)
    dist_m = haversine_m(rad_lat[a], rad_lon[a], rad_lat[b], rad_lon[b])
    fast = np.flatnonzero(dist_m > MAX_PLAN_SPEED_MPS * (time_s[b] - time_s[a]))
    if len(fast):
        i, j = a[fast[0]], b[fast[0]]
        raise DataFormatError(path, line[j], None, f"{dist_m[fast[0]] / (time_s[j] - time_s[i]):,.0f} m/s from point {index[i]} "
                              f"({dist_m[fast[0]] / 1e3:,.1f} km in {time_s[j] - time_s[i]:g} s), faster than an airliner flies "
                              f"({MAX_PLAN_SPEED_MPS:g} m/s): a position or a time is wrong", point=index[j])
