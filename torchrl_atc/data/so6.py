"""Reader for Eurocontrol DDR "so6" segment files (plain ``.so6`` or 7-zipped ``.so6.7z``).

An so6 file has one row per flight segment, 20 space-separated columns (:data:`COLUMNS`):
times ``HHMMSS`` and dates ``YYMMDD`` (UTC), flight levels (hundreds of feet) and
latitudes/longitudes in arc-minutes. Rows are grouped by ``flight_id`` and ordered by
``sequence``, file order breaking ties (the sample day has ``sequence`` 0 throughout, each
flight's rows contiguous and in flying order). A flight's points are the begin point of
every segment plus the end point of its last one: a flight's segments are contiguous.

Cleaning, in this order, vectorised over the whole day:

1. Midnight: a clock time earlier than the previous point's of the same flight is a
   midnight crossing the date columns missed (the sample dates every row 180101) when the
   segment it ends then lasts at most :data:`MAX_MIDNIGHT_GAP_S`; that point and the later
   ones move a day on. Any other backwards step is a stale position from another time of
   day, and its flight is dropped (``time_backwards``).
2. Position spikes: the sample has single points displaced by hundreds of km, flown "in"
   10 s. A point whose segments in and out are both faster than :data:`MAX_SPEED_MPS`
   while its neighbours are joined at a plausible speed, or a first/last point whose only
   segment is that fast while the next one is not, is removed (``position_spike_points``, a count of points); a
   flight still holding a segment that fast is dropped (``implausible_speed``).
3. Altitude: a running median of ``median_kernel`` points along each flight's flight
   levels (edges replicated) removes one-point spikes such as FL344→83→344.
4. Region and en-route floor: every segment is cut to its part inside the box and at or
   above ``floor_fl``. Segments are great-circle arcs flown at constant speed, as the
   simulator flies them, so a cut point lies on the arc where it crosses the box edge (or
   the floor), with time and altitude interpolated linearly in distance along it. A
   flight that leaves and re-enters becomes several flights, the k-th part (k >= 2) with
   id ``FLIGHT_ID#k``. ``outside_region`` counts flights with no part in the box,
   ``below_floor`` those in it only below the floor.
5. Degenerate parts: ``zero_duration`` (first and last times equal), then repeated times
   merged and flights under 2 points dropped (:meth:`FlightPlans.from_points`).

Every reason is a key of ``FlightPlans.dropped``, present even when its count is 0.

What no real day holds is an error instead (a :class:`DataFormatError` naming the file, line
and field): a flight level outside :data:`~torchrl_atc.data.checks.TRACK_FL_RANGE`, a
latitude/longitude outside the globe, a non-finite number, a segment ending more than a day
after it starts, one flight id given to two flights (rows of one id with another callsign,
origin or destination than its first row's, or one segment listed twice), an id holding the
``#`` of cut parts. An archive is read only if it holds one file whose declared size is at
most :data:`MAX_SO6_BYTES` and :data:`MAX_UNPACK_RATIO` times the archive's (checked before
a byte is decompressed, so that a decompression bomb fails at once); a damaged one is a
single-line error naming the archive, whatever py7zr raised.
"""

from __future__ import annotations

import datetime as dt
import os
from pathlib import Path

import numpy as np

from torchrl_atc.data.checks import (
    LAT_LIMIT_DEG, LON_LIMIT_DEG, TRACK_FL_RANGE, first_outside, first_repeat, first_unconvertible, unconvertible_reason,
)
from torchrl_atc.data.errors import DataFormatError
from torchrl_atc.data.flightplan import FlightPlans
from torchrl_atc.data.regions import EVERYWHERE, Box, region as as_region
from torchrl_atc.geodesy import FLIGHT_LEVEL_M, central_angle, from_unit_vectors, haversine_m, to_unit_vectors

COLUMNS = (
    "segment_id", "origin", "destination", "aircraft_type", "t_begin", "t_end", "fl_begin", "fl_end",
    "status", "callsign", "date_begin", "date_end", "lat_begin", "lon_begin", "lat_end", "lon_end",
    "flight_id", "sequence", "length", "parity",
)
_COL = {name: i for i, name in enumerate(COLUMNS)}
# Numeric columns and their types; all are checked, so a row shifted by a missing or extra
# token is caught even where the count of tokens in the file adds up.
_NUMERIC = {
    "t_begin": np.int64, "t_end": np.int64, "fl_begin": np.float64, "fl_end": np.float64, "status": np.int64,
    "date_begin": np.int64, "date_end": np.int64, "lat_begin": np.float64, "lon_begin": np.float64,
    "lat_end": np.float64, "lon_end": np.float64, "sequence": np.int64, "length": np.float64, "parity": np.int64,
}
_TEXT = ("origin", "destination", "aircraft_type", "callsign", "flight_id")
_SAME_PER_FLIGHT = ("callsign", "origin", "destination")  # the sample's aircraft types do change within a flight
DAY_S = 86_400.0
MAX_MIDNIGHT_GAP_S = 6 * 3600.0  # longest segment a midnight crossing may leave (the sample's: <= 3 h)
MAX_SPEED_MPS = 1000.0  # ground speed no airliner reaches; teleports in the sample are 10^4 m/s
# so6 text read at most (bytes, plain or unpacked): 27 times the Europe sample's 19.3 MB (a
# light day, 11,043 flights; a record day has about 37,000). Parsing holds about 12 times
# the text in memory (245 MB for the sample), so some 6 GB at the limit.
MAX_SO6_BYTES = 512 * 2**20
# Unpacked over archive size at most: so6 text packs 6:1 (the sample; xz -9e does no
# better), a decompression bomb of zeros 7,000:1 (LZMA) to 30,000:1 (zstd).
MAX_UNPACK_RATIO = 50.0


def read_so6(path: str | Path, region: "Box | str | None" = None, floor_fl: float | None = 245,
             median_kernel: int = 3) -> FlightPlans:
    """The flights of an so6 file, cleaned and cut to a region and to the en-route airspace.

    Args:
        path: a ``.so6`` text file or a ``.so6.7z`` archive holding one.
        region: a :class:`Box`, a region name (``italy``, ``iberia``, ``europe``) or
            ``box:LAT_MIN,LAT_MAX,LON_MIN,LON_MAX``; None keeps everywhere.
        floor_fl: keep only the part at or above this flight level (hundreds of feet); None
            keeps climbs and descents.
        median_kernel: odd window (points) of the altitude median filter; 1 disables it.

    Raises:
        DataFormatError: a row has the wrong number of columns, a field is not a number, a
            time or date is invalid, a value is outside what a real day holds, two flights
            share an id, or the archive is damaged or over the size limits (see the module
            docstring).
    """
    return flights_from_rows(read_rows(path), region, floor_fl, median_kernel)


def read_rows(path: str | Path, *, max_bytes: int = MAX_SO6_BYTES, max_ratio: float = MAX_UNPACK_RATIO) -> dict:
    """The rows of an so6 file, parsed and checked but not yet made into flights.

    A dict of [N] arrays (times in seconds since the epoch, angles in degrees, text columns
    as bytes, ``line`` the 1-based line of each row) plus ``"file"``, the file's name.
    Parsing is most of the cost of :func:`read_so6`; :func:`flights_from_rows` cuts the same
    rows to any region and floor. ``max_bytes`` and ``max_ratio`` bound the so6 text (see
    :data:`MAX_SO6_BYTES`, :data:`MAX_UNPACK_RATIO`): raise them for a day larger still.
    """
    path = Path(path)
    return dict(_parse(path, _read_bytes(path, max_bytes, max_ratio)), file=path.name)


def flights_from_rows(rows: dict, region: "Box | str | None" = None, floor_fl: float | None = 245,
                      median_kernel: int = 3) -> FlightPlans:
    """The flights of parsed so6 rows (:func:`read_rows`); arguments as :func:`read_so6`."""
    if median_kernel < 1 or median_kernel % 2 == 0:
        raise ValueError(f"median_kernel must be a positive odd number of points, got {median_kernel}")
    box = EVERYWHERE if region is None else as_region(region)
    source = f"so6 {rows['file']} {'everywhere' if box.is_everything else box}"
    source += f" >= FL{floor_fl:g}" if floor_fl is not None else " all levels"
    return _build(rows, box, floor_fl, median_kernel, source)


# --- parsing -------------------------------------------------------------------------------


def _read_bytes(path: Path, max_bytes: int, max_ratio: float) -> bytes:
    """The text of a plain ``.so6`` file or of the single file inside a ``.so6.7z``, at most
    ``max_bytes`` long."""
    if path.suffix != ".7z":
        size = path.stat().st_size
        if size > max_bytes:
            raise DataFormatError(path, None, None, f"{size:,} bytes, more than the {max_bytes:,} an so6 file may hold (max_bytes)")
        return path.read_bytes()
    with open(path, "rb") as fh:  # the system's errors (no such file...) are not the archive's
        try:
            return _unpack(path, fh, max_bytes, max_ratio)
        except (DataFormatError, MemoryError):
            raise
        except Exception as exc:  # py7zr and its decompressors raise all kinds on a damaged archive
            raise DataFormatError(path, None, None, _archive_trouble(exc)) from None


def _unpack(path: Path, fh, max_bytes: int, max_ratio: float) -> bytes:
    """The single file of the archive open in ``fh``. Its declared size is checked against
    the limits before a byte is decompressed; py7zr decompresses no more than that size, and
    raises past ``max_bytes`` as it goes."""
    import py7zr
    from py7zr.io import BytesIOFactory

    archive_bytes = os.fstat(fh.fileno()).st_size
    with py7zr.SevenZipFile(fh, max_extract_size=max_bytes) as archive:
        members = [m for m in archive.list() if not m.is_directory]
        if len(members) != 1:
            raise DataFormatError(path, None, None, f"expected one .so6 file in the archive, found {len(members)}")
        name, size = members[0].filename, members[0].uncompressed
        if size > max_bytes:
            raise DataFormatError(path, None, None, f"{name} would unpack to {size:,} bytes, more than the {max_bytes:,} "
                                  "an so6 file may hold (max_bytes)")
        if size > max_ratio * archive_bytes:
            raise DataFormatError(path, None, None, f"{name} would unpack to {size:,} bytes from {archive_bytes:,}, "
                                  f"{size / archive_bytes:,.0f} times more, where so6 text packs about 6:1 "
                                  f"(max_ratio {max_ratio:g}): a decompression bomb?")
        factory = BytesIOFactory(limit=size)
        archive.extractall(factory=factory)
    buffer = factory.get(name)
    buffer.seek(0)
    text = buffer.read()
    if len(text) != size:
        raise DataFormatError(path, None, None, f"{name} unpacked to {len(text):,} bytes, the archive says {size:,}")
    return text


def _archive_trouble(exc: Exception) -> str:
    """One line on what py7zr, or a decompressor under it, found wrong with an archive."""
    from py7zr.exceptions import CrcError, PasswordRequired, UnsupportedCompressionMethodError

    if isinstance(exc, PasswordRequired):
        return "the archive is encrypted, and no password is given"
    if isinstance(exc, UnsupportedCompressionMethodError):
        return "the archive is compressed with a method py7zr cannot decompress"
    if isinstance(exc, CrcError):
        return "damaged archive: the unpacked data fail their CRC check"
    detail = str(exc).strip().split("\n")[0][:200]
    return f"not a 7z archive, or a damaged one ({type(exc).__name__}{': ' + detail if detail else ''})"


def _parse(path: Path, raw: bytes) -> dict[str, np.ndarray]:
    """[N] arrays of the rows: the used columns converted (times in seconds since the epoch,
    angles in degrees), plus ``line``, each row's 1-based line number.

    The text is split once into tokens and each column converted by numpy; only when that
    fails does a slower pass find the line and field to blame.
    """
    lines = raw.split(b"\n")
    line_no = np.flatnonzero(np.fromiter((bool(ln.strip()) for ln in lines), bool, len(lines))) + 1
    tokens = raw.split()
    if not tokens:
        raise DataFormatError(path, 1, None, "the file holds no so6 rows")
    width = len(COLUMNS)
    if len(tokens) != width * len(line_no):
        _check_column_counts(path, lines)
    cols: dict[str, np.ndarray] = {"line": line_no}
    for name, dtype in _NUMERIC.items():
        text = np.array(tokens[_COL[name]::width])
        try:
            cols[name] = text.astype(dtype)
        except (ValueError, OverflowError):
            _check_column_counts(path, lines)
            k = first_unconvertible(text, dtype)
            raise DataFormatError(path, line_no[k], name, unconvertible_reason(text[k], dtype)) from None
    for name in _TEXT:
        cols[name] = np.array(tokens[_COL[name]::width])  # bytes; decoded per flight, not per row
    _check_positions_and_levels(path, cols)
    midnight = {when: _utc_midnight_s(path, f"date_{when}", cols[f"date_{when}"], line_no) for when in ("begin", "end")}
    b = first_outside(midnight["end"] - midnight["begin"], 0.0, DAY_S)
    if b is not None:
        raise DataFormatError(path, line_no[b], "date_end", f"{cols['date_end'][b]:06d} is neither date_begin "
                              f"{cols['date_begin'][b]:06d} nor the day after (a segment crosses midnight once at most)")
    for when in ("begin", "end"):
        cols[f"t_{when}"] = midnight[when] + _seconds_of_day(path, f"t_{when}", cols[f"t_{when}"], line_no)
    _check_flight_ids(path, cols)
    return cols


def _check_positions_and_levels(path: Path, cols: dict[str, np.ndarray]) -> None:
    """Latitudes and longitudes turned into degrees and checked on the globe, flight levels
    checked within :data:`~torchrl_atc.data.checks.TRACK_FL_RANGE`, lengths finite."""
    line = cols["line"]
    for name in ("lat_begin", "lon_begin", "lat_end", "lon_end"):
        limit = LAT_LIMIT_DEG if name.startswith("lat") else LON_LIMIT_DEG
        cols[name] = cols[name] / 60.0
        b = first_outside(cols[name], -limit, limit)
        if b is not None:
            v = cols[name][b]
            raise DataFormatError(path, line[b], name, f"{v * 60:g} arc-minutes = {v:g} degrees, outside [-{limit:g}, {limit:g}]")
    lo, hi = TRACK_FL_RANGE
    for name in ("fl_begin", "fl_end"):
        b = first_outside(cols[name], lo, hi)
        if b is not None:
            raise DataFormatError(path, line[b], name, f"FL {cols[name][b]:g} is outside [FL {lo:g}, FL {hi:g}], "
                                  "the levels a recorded track can hold")
    bad = np.flatnonzero(~np.isfinite(cols["length"]))
    if len(bad):
        raise DataFormatError(path, line[bad[0]], "length", f"{cols['length'][bad[0]]:g} is not a finite number")


def _check_flight_ids(path: Path, cols: dict[str, np.ndarray]) -> None:
    """Raise where one flight id seems to name two flights: an id holding the ``#`` of cut
    parts, a row whose callsign, origin or destination is not its flight's first row's, or
    a segment (sequence number, times and positions) listed twice."""
    line = cols["line"]
    ids, first_row, flight = np.unique(cols["flight_id"], return_index=True, return_inverse=True)
    flight = flight.ravel()
    marked = first_row[np.char.find(ids, b"#") >= 0]
    if len(marked):
        r = marked.min()
        raise DataFormatError(path, line[r], "flight_id", f"{_text(cols['flight_id'][r])!r} holds '#', the mark of a cut flight's parts")
    for name in _SAME_PER_FLIGHT:
        values, first = cols[name], first_row[flight]
        bad = np.flatnonzero(values != values[first])
        if len(bad):
            b, f = bad[0], first[bad[0]]
            raise DataFormatError(path, line[b], name, f"{_text(values[b])!r}, where line {line[f]} of flight {_text(ids[flight[b]])} "
                                  f"says {_text(values[f])!r}: one id for two flights?")
    segment = np.rec.fromarrays([flight] + [cols[c] for c in ("sequence", "t_begin", "t_end", "lat_begin", "lon_begin", "lat_end", "lon_end")])
    repeat = first_repeat(segment.view(np.dtype((np.void, segment.dtype.itemsize))))
    if repeat is not None:
        earlier, later = repeat
        raise DataFormatError(path, line[later], None, f"the segment of line {line[earlier]} again (flight "
                              f"{_text(ids[flight[later]])}): one id for two flights?")


def _text(value: bytes) -> str:
    """A token of the file as text (bytes that are not UTF-8 replaced)."""
    return value.decode(errors="replace")


def _check_column_counts(path: Path, lines: list[bytes]) -> None:
    """Raise for the first non-blank line that does not have the so6 columns."""
    for i, ln in enumerate(lines):
        n = len(ln.split())
        if n and n != len(COLUMNS):
            raise DataFormatError(path, i + 1, None, f"{n} columns, an so6 row has {len(COLUMNS)}")


def _seconds_of_day(path: Path, name: str, hhmmss: np.ndarray, line_no: np.ndarray) -> np.ndarray:
    """[N] float64 seconds since midnight of ``HHMMSS`` integers, checked."""
    h, m, s = hhmmss // 10_000, hhmmss // 100 % 100, hhmmss % 100
    bad = np.flatnonzero((hhmmss < 0) | (h > 23) | (m > 59) | (s > 59))
    if len(bad):
        raise DataFormatError(path, line_no[bad[0]], name, f"{hhmmss[bad[0]]:06d} is not a time HHMMSS")
    return (h * 3600 + m * 60 + s).astype(np.float64)


def _utc_midnight_s(path: Path, name: str, yymmdd: np.ndarray, line_no: np.ndarray) -> np.ndarray:
    """[N] float64 seconds since the Unix epoch of the UTC midnight starting ``YYMMDD`` (20YY)."""
    values, inverse = np.unique(yymmdd, return_inverse=True)
    seconds = np.empty(len(values))
    for k, v in enumerate(values.tolist()):
        try:
            seconds[k] = dt.datetime(2000 + v // 10_000, v // 100 % 100, v % 100, tzinfo=dt.timezone.utc).timestamp()
        except ValueError:
            raise DataFormatError(path, line_no[np.argmax(inverse == k)], name, f"{v:06d} is not a date YYMMDD") from None
    return seconds[inverse.ravel()]


# --- flights -------------------------------------------------------------------------------


def _build(cols: dict[str, np.ndarray], box: Box, floor_fl: float | None, median_kernel: int, source: str) -> FlightPlans:
    """Flights from the parsed rows: group, order, clean, cut (see the module docstring)."""
    ids, first_row, flight_of_row = np.unique(cols["flight_id"], return_index=True, return_inverse=True)
    by_appearance = np.argsort(first_row, kind="stable")
    rank = np.empty_like(by_appearance)
    rank[by_appearance] = np.arange(len(ids))
    flight_of_row = rank[flight_of_row.ravel()]
    head = first_row[by_appearance]  # each flight's first row, flights in order of appearance
    order = np.lexsort((np.arange(len(flight_of_row)), cols["sequence"], flight_of_row))

    # Points: each segment's begin, then the last segment's end, flight after flight.
    flight = np.concatenate((flight_of_row[order], np.arange(len(ids))))
    is_end = np.concatenate((np.zeros(len(order), bool), np.ones(len(ids), bool)))
    last_row = order[np.searchsorted(flight_of_row[order], np.arange(len(ids)), side="right") - 1]
    rows = np.concatenate((order, last_row))
    by = np.lexsort((is_end, flight))  # stable: begins in order, then the end
    flight, is_end, rows = flight[by], is_end[by], rows[by]
    pts = {"flight": flight}
    for name in ("lat", "lon", "fl", "t"):
        pts[name] = np.where(is_end, cols[f"{name}_end"][rows], cols[f"{name}_begin"][rows])

    dropped: dict[str, int] = {}
    pts, dropped["time_backwards"] = _repair_midnight(pts)
    pts, dropped["position_spike_points"], dropped["implausible_speed"] = _remove_position_spikes(pts)
    if median_kernel > 1:
        pts["fl"] = _running_median(pts["fl"], pts["flight"], median_kernel)
    parts, part_flight, part_rank, counts = _cut(pts, box, floor_fl, n_flights=len(ids))
    dropped.update(counts)

    offsets = np.searchsorted(parts["part"], np.arange(len(part_flight) + 1))
    zero = parts["t"][offsets[:-1]] == parts["t"][offsets[1:] - 1]
    dropped["zero_duration"] = int(np.count_nonzero(zero))
    keep = ~zero
    keep_point = keep[parts["part"]]
    suffix = np.where(part_rank == 0, "", np.char.add("#", (part_rank + 1).astype(str)))

    def text(values: np.ndarray) -> np.ndarray:  # [parts kept] str, from per-flight bytes
        return np.char.decode(values[part_flight][keep], "utf-8", "replace").astype(str)

    return FlightPlans.from_points(
        flight_id=np.char.add(text(ids[by_appearance]), suffix[keep]),
        callsign=text(cols["callsign"][head]),
        aircraft_type=text(cols["aircraft_type"][head]),
        offsets=np.concatenate(([0], np.cumsum(np.diff(offsets)[keep]))),
        lat_deg=parts["lat"][keep_point],
        lon_deg=parts["lon"][keep_point],
        altitude_m=parts["fl"][keep_point] * FLIGHT_LEVEL_M,
        time_s=parts["t"][keep_point],
        source=source,
        dropped=dropped,
    )


def _same_as_previous(label: np.ndarray) -> np.ndarray:
    """[P] True where point p - 1 belongs to the same flight (or part) as point p."""
    same = np.zeros(len(label), dtype=bool)
    same[1:] = label[1:] == label[:-1]
    return same


def _select(pts: dict[str, np.ndarray], keep: np.ndarray) -> dict[str, np.ndarray]:
    """The points where ``keep`` is True (every per-point array alike)."""
    return {name: values[keep] for name, values in pts.items()}


def _repair_midnight(pts: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], int]:
    """Points with midnight crossings moved a day on, less flights whose clock runs backwards."""
    t, flight = pts["t"], pts["flight"]
    same = _same_as_previous(flight)
    step = np.zeros(len(t))
    step[1:] = t[1:] - t[:-1]
    back = same & (step < 0)
    crossing = back & (step + DAY_S <= MAX_MIDNIGHT_GAP_S)
    days = np.cumsum(crossing)
    days -= days[np.searchsorted(flight, flight)]  # per flight: crossings up to and including p
    bad = np.unique(flight[back & ~crossing])
    out = dict(pts, t=t + DAY_S * days)
    return _select(out, ~np.isin(flight, bad)), len(bad)


def _segment_speeds(pts: dict[str, np.ndarray], a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Ground speed (m/s) from point a to point b (inf for a jump in no time, NaN for none)."""
    lat, lon = np.radians(pts["lat"]), np.radians(pts["lon"])
    with np.errstate(divide="ignore", invalid="ignore"):
        return haversine_m(lat[a], lon[a], lat[b], lon[b]) / (pts["t"][b] - pts["t"][a])


def _remove_position_spikes(pts: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], int, int]:
    """Points less single-point position spikes, less flights still flying impossibly fast.

    Returns the points, the number of points removed and the number of flights dropped.
    """
    flight = pts["flight"]
    n = len(flight)
    same = _same_as_previous(flight)
    fast_in = np.zeros(n, dtype=bool)  # the segment ending at p is impossibly fast
    i = np.flatnonzero(same)
    fast_in[i] = _segment_speeds(pts, i - 1, i) > MAX_SPEED_MPS
    fast_out = np.append(fast_in[1:], False)
    has_prev, has_next = same, np.append(same[1:], False)
    bridge_ok = np.zeros(n, dtype=bool)
    j = np.flatnonzero(has_prev & has_next)
    bridge_ok[j] = _segment_speeds(pts, j - 1, j + 1) <= MAX_SPEED_MPS
    ok_in = same & ~fast_in  # the segment ending at p exists and is plausible
    ok_after_next = np.append(ok_in[2:], [False, False])
    ok_before_prev = np.insert(ok_in[:-1], 0, False)
    spike = ((fast_in & fast_out & bridge_ok)
             | (~has_prev & fast_out & ok_after_next)  # a first point; the flight goes on plausibly
             | (~has_next & fast_in & ok_before_prev))  # a last point
    pts = _select(pts, ~spike)
    same = _same_as_previous(pts["flight"])
    i = np.flatnonzero(same)
    bad = np.unique(pts["flight"][i[_segment_speeds(pts, i - 1, i) > MAX_SPEED_MPS]])
    return _select(pts, ~np.isin(pts["flight"], bad)), int(np.count_nonzero(spike)), len(bad)


def _running_median(values: np.ndarray, label: np.ndarray, kernel: int) -> np.ndarray:
    """Median of ``kernel`` consecutive points of the same flight (edges replicated)."""
    first = np.searchsorted(label, label, side="left")
    last = np.searchsorted(label, label, side="right") - 1
    half = kernel // 2
    window = np.arange(len(values))[:, None] + np.arange(-half, half + 1)[None, :]
    return np.median(values[np.clip(window, first[:, None], last[:, None])], axis=1)


def _clip_halfline(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameter interval [lo, hi] within [0, 1] where ``a + s * b >= 0`` (empty when lo >= hi)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        root = -a / b
    never = (b == 0) & (a < 0)
    lo = np.where(b > 0, np.maximum(root, 0.0), np.where(never, 1.0, 0.0))
    hi = np.where(b < 0, np.minimum(root, 1.0), np.where(never, 0.0, 1.0))
    return lo, hi


def _clip_box(lat0, lon0, lat1, lon1, box: Box) -> tuple[np.ndarray, np.ndarray]:
    """[4, N] parameter intervals [lo, hi] of each segment, taken linear in lat/lon, on the
    inner side of each box edge (0 south, 1 north, 2 west, 3 east)."""
    dlat, dlon = lat1 - lat0, lon1 - lon0
    bounds = [_clip_halfline(a, b) for a, b in ((lat0 - box.lat_min, dlat), (box.lat_max - lat0, -dlat),
                                                 (lon0 - box.lon_min, dlon), (box.lon_max - lon0, -dlon))]
    return np.stack([l for l, _ in bounds]), np.stack([h for _, h in bounds])


def _arcs(lat0, lon0, lat1, lon1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Great-circle arcs between points: start unit vectors u [N, 3], unit tangents w [N, 3]
    at u towards the end (0 for a zero-length arc) and arc angles [N] (rad). The arc is
    ``u cos(theta) + w sin(theta)`` for ``theta`` in [0, angle], as the simulator flies it."""
    u = to_unit_vectors(np.radians(lat0), np.radians(lon0))
    v = to_unit_vectors(np.radians(lat1), np.radians(lon1))
    tangent = v - np.einsum("ij,ij->i", u, v)[:, None] * u
    norm = np.linalg.norm(tangent, axis=1, keepdims=True)
    return u, np.divide(tangent, norm, out=np.zeros_like(tangent), where=norm > 0), central_angle(u, v)


def _arc_crossing(u, w, angle, normal, c, guess):
    """Arc fraction in [0, 1] where an arc meets the plane ``p . normal = c``, the root
    nearest ``guess`` (an arc fraction); ``guess`` where the arc never meets it."""
    a, b = u @ normal, w @ normal
    r = np.hypot(a, b)
    ok = (angle > 0) & (r > 0) & (np.abs(c) <= r)
    half = np.arccos(np.clip(c / np.where(ok, r, 1.0), -1.0, 1.0))
    target = guess * angle
    best = np.full(len(u), np.inf)
    theta = target.copy()
    for root in (np.arctan2(b, a) + half, np.arctan2(b, a) - half):
        off = (root - target + np.pi) % (2 * np.pi) - np.pi  # from the guess, wrapped to [-pi, pi)
        closer = ok & (np.abs(off) < best)
        theta, best = np.where(closer, target + off, theta), np.where(closer, np.abs(off), best)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ok, np.clip(theta / angle, 0.0, 1.0), guess)


def _clip_box_on_arcs(lat0, lon0, lat1, lon1, arcs, box: Box) -> tuple[np.ndarray, np.ndarray]:
    """Arc-fraction interval [lo, hi] of each great-circle segment inside the box.

    Each edge crossing found on the straight lat/lon line is moved to where the great
    circle crosses that edge, then the edges are combined. A great circle that bulges out
    across an edge and back between two points (at most L² tan(lat) / 8R, 5 km for a 500 km
    segment at 45°) is kept whole."""
    u, w, angle = arcs
    los, his = _clip_box(lat0, lon0, lat1, lon1, box)
    planes = [(np.array([0.0, 0.0, 1.0]), np.sin(np.radians(lat))) for lat in (box.lat_min, box.lat_max)]
    planes += [(np.array([-np.sin(np.radians(lon)), np.cos(np.radians(lon)), 0.0]), 0.0) for lon in (box.lon_min, box.lon_max)]
    for bounds in (los, his):
        for edge, (normal, c) in enumerate(planes):
            m = (bounds[edge] > 0) & (bounds[edge] < 1)
            bounds[edge, m] = _arc_crossing(u[m], w[m], angle[m], normal, c, bounds[edge, m])
    return los.max(axis=0), his.min(axis=0)


def _cut(pts: dict[str, np.ndarray], box: Box, floor_fl: float | None, n_flights: int):
    """The parts of the flights inside the box and at or above the floor.

    Returns ``parts`` (point arrays lat, lon, fl, t and ``part``, the part of each point),
    ``part_flight`` (the flight of each part), ``part_rank`` (0 for a flight's first part,
    1 for its second...) and the counts ``outside_region`` and ``below_floor``.
    """
    flight = pts["flight"]
    a = np.flatnonzero(np.append(_same_as_previous(flight)[1:], False))  # segment a -> a + 1
    b = a + 1
    arcs = _arcs(pts["lat"][a], pts["lon"][a], pts["lat"][b], pts["lon"][b])
    lo, hi = _clip_box_on_arcs(pts["lat"][a], pts["lon"][a], pts["lat"][b], pts["lon"][b], arcs, box)
    in_box = lo < hi
    if floor_fl is not None:
        lo_fl, hi_fl = _clip_halfline(pts["fl"][a] - floor_fl, pts["fl"][b] - pts["fl"][a])
        lo, hi = np.maximum(lo, lo_fl), np.minimum(hi, hi_fl)
    kept = lo < hi
    present = np.zeros(n_flights, bool)
    present[np.unique(flight)] = True
    touches_box = np.zeros(n_flights, bool)
    touches_box[flight[a[in_box]]] = True
    has_part = np.zeros(n_flights, bool)
    has_part[flight[a[kept]]] = True
    counts = {"outside_region": int(np.count_nonzero(present & ~touches_box)),
              "below_floor": int(np.count_nonzero(touches_box & ~has_part))}

    # A part is a run of kept segments joined end (s = 1) to start (s = 0).
    k = np.flatnonzero(kept)
    a, b, lo, hi = a[k], b[k], lo[k], hi[k]
    u, w, angle = (x[k] for x in arcs)
    joins = np.zeros(len(k), dtype=bool)
    joins[1:] = (b[:-1] == a[1:]) & (hi[:-1] == 1.0) & (lo[1:] == 0.0)
    part_of_seg = np.cumsum(~joins) - 1
    part_first = np.flatnonzero(~joins)
    part_last = np.append(part_first[1:], len(k))[: len(part_first)] - 1
    part_flight = flight[a[part_first]]
    part_rank = np.arange(len(part_first)) - np.searchsorted(part_flight, part_flight)

    # Each kept segment gives its (cut) start; a part's last segment also its (cut) end.
    seg = np.concatenate((np.arange(len(k)), part_last))
    at_end = np.concatenate((np.zeros(len(k), bool), np.ones(len(part_last), bool)))
    by = np.lexsort((at_end, seg))
    seg, at_end = seg[by], at_end[by]
    s = np.where(at_end, hi[seg], lo[seg])
    i, j = a[seg], b[seg]
    parts = {name: (1.0 - s) * pts[name][i] + s * pts[name][j] for name in ("fl", "t")}
    parts["t"] = np.clip(parts["t"], pts["t"][i], pts["t"][j])  # rounding must not reorder times
    theta = (s * angle[seg])[:, None]
    lat, lon = (np.degrees(x) for x in from_unit_vectors(u[seg] * np.cos(theta) + w[seg] * np.sin(theta)))
    inner = (s > 0) & (s < 1)  # cut points; the others are the file's points, kept exactly
    parts["lat"] = np.where(inner, np.clip(lat, box.lat_min, box.lat_max), np.where(s == 0, pts["lat"][i], pts["lat"][j]))
    parts["lon"] = np.where(inner, np.clip(lon, box.lon_min, box.lon_max), np.where(s == 0, pts["lon"][i], pts["lon"][j]))
    parts["part"] = part_of_seg[seg]
    return parts, part_flight, part_rank, counts
