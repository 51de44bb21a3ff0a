"""Reader for ELSA-ABM "M1" flight-plan files (the paper's reference day, 1,668 flights).

Format, tab-separated: line 1 is ``N<TAB>Nflights``; then one flight per line,
``ID<TAB>n_points<TAB>`` followed by ``n_points`` fields ``lat,lon,FL,YYYY-MM-DD
H:M:S:usec,sector`` (degrees, flight level, UTC time, sector -1 outside controlled
airspace), often with a trailing tab. Altitude is FL × 100 ft in metres.

Lines are split in Python (one flight a line); the points of the whole file are then
split and converted at once with numpy. Repeated times within a flight are merged and
flights left with fewer than 2 points dropped (:meth:`FlightPlans.from_points`; the
reference day has neither).
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np

from torchrl_atc.data.errors import DataFormatError
from torchrl_atc.data.flightplan import FlightPlans
from torchrl_atc.geodesy import FLIGHT_LEVEL_M

POINT_FIELDS = ("lat", "lon", "flight_level", "time", "sector")
_TIME_PARTS = ("date", "hour", "minute", "second", "microsecond")


def read_elsa_m1(path: str | Path) -> FlightPlans:
    """The flights of an ELSA M1 file.

    Raises:
        DataFormatError: naming the file, line and field, for a bad header or flight
            count, a line with fewer or more points than it announces, a field that is not
            a number or a date, a latitude/longitude out of range, or times that go
            backwards within a flight.
    """
    path = Path(path)
    with open(path, encoding="utf-8", errors="replace", newline="") as fh:
        lines = fh.read().split("\n")
    n_declared = _header(path, lines[0])
    ids, n_points, points, point_line, point_index = [], [], [], [], []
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
        n_points.append(n)
        points.extend(fields[2:])
        point_line.append(np.full(n, i))
        point_index.append(np.arange(1, n + 1))
    if len(ids) != n_declared:
        raise DataFormatError(path, 1, "n_flights", f"the header says {n_declared} flights, the file has {len(ids)}")
    if not points:
        raise DataFormatError(path, 1, "n_flights", "the file holds no flights with points")
    where = (np.concatenate(point_line), np.concatenate(point_index))  # each point's line, index in it
    lat, lon, fl, time_s = _points(path, np.array(points, dtype=str), *where)
    offsets = np.concatenate(([0], np.cumsum(n_points))).astype(np.int64)
    _check_time_order(path, time_s, offsets, *where)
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
        raise DataFormatError(path, line[b], what, f"{text[b]!r} does not have the {len(names)} parts {sep.join(names)}", point=index[b])
    flat = np.array(sep.join(text.tolist()).split(sep), dtype=str).reshape(len(text), len(names)) if len(text) else np.zeros((0, len(names)), str)
    return [flat[:, j] for j in range(len(names))]


def _numbers(path: Path, text: np.ndarray, dtype, field: str, line: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``text`` converted to ``dtype``; a DataFormatError for the first entry that is not a number."""
    try:
        values = text.astype(dtype)
    except ValueError:
        convert = int if dtype is np.int64 else float
        for k, token in enumerate(text.tolist()):
            try:
                convert(token)
            except ValueError:
                raise DataFormatError(path, line[k], field, f"{token!r} is not a number", point=index[k]) from None
        raise
    if dtype is np.float64:
        bad = np.flatnonzero(~np.isfinite(values))
        if len(bad):
            raise DataFormatError(path, line[bad[0]], field, f"{text[bad[0]]!r} is not a finite number", point=index[bad[0]])
    return values


def _points(path: Path, points: np.ndarray, line: np.ndarray, index: np.ndarray):
    """[P] latitude, longitude (degrees), flight level and time (s since the epoch) of the points."""
    lat_t, lon_t, fl_t, time_t, sector_t = _split(path, points, ",", POINT_FIELDS, line, index, "point")
    lat = _numbers(path, lat_t, np.float64, "lat", line, index)
    lon = _numbers(path, lon_t, np.float64, "lon", line, index)
    fl = _numbers(path, fl_t, np.float64, "flight_level", line, index)
    _numbers(path, sector_t, np.int64, "sector", line, index)
    for name, values, limit in (("lat", lat, 90.0), ("lon", lon, 180.0)):
        bad = np.flatnonzero(np.abs(values) > limit)
        if len(bad):
            raise DataFormatError(path, line[bad[0]], name, f"{values[bad[0]]:g} is outside [-{limit:g}, {limit:g}]", point=index[bad[0]])
    date_t, *clock_t = _split(path, np.char.replace(time_t, " ", ":"), ":", _TIME_PARTS, line, index, "time")
    h, m, s, us = (_numbers(path, c, np.int64, "time", line, index) for c in clock_t)
    bad = np.flatnonzero((h < 0) | (h > 23) | (m < 0) | (m > 59) | (s < 0) | (s > 59) | (us < 0) | (us > 999_999))
    if len(bad):
        raise DataFormatError(path, line[bad[0]], "time", f"{time_t[bad[0]]!r} is not a time H:M:S:usec", point=index[bad[0]])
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
