"""A corruption corpus for the readers: broken copies of the real days, of small synthetic
files and of 7z containers.

Every broken file must either raise a one-line DataFormatError naming the file (and the
line, where the file has lines), or load plans that meet every bound the readers document
(:func:`nonsense` finds nothing): never another exception, never a quiet load of
nonsense. Targeted breakages (each nonsense value the readers must refuse) must raise, at
the right line and field. Random ones (truncations, changed bytes, lines dropped or
repeated, tokens swapped for nonsense) may load, when what they changed is still a
plausible day.
"""

import datetime as dt
import re
import struct
import time
import tracemalloc
import zlib
from pathlib import Path

import numpy as np
import py7zr
import pytest

from synthetic import crossing_day, write_m1
from torchrl_atc.data import DataFormatError, FlightPlans, read_elsa_m1, read_so6
from torchrl_atc.data.checks import (
    LAT_LIMIT_DEG, LON_LIMIT_DEG, MAX_PLAN_DURATION_S, MAX_PLAN_SPEED_MPS, PLAN_FL_RANGE, TRACK_FL_RANGE,
)
from torchrl_atc.data.so6 import COLUMNS, MAX_SPEED_MPS, read_rows
from torchrl_atc.geodesy import FLIGHT_LEVEL_M

ELSA_FLIGHTS = 120  # flights of the real ELSA day in the excerpt the random corruptions break
SO6_LINES = 600  # lines of the real so6 day in its excerpt
NONSENSE = [b"nan", b"inf", b"-inf", b"1e308", b"-1e308", b"1e400", b"99999", b"-500", b"", b"abc", b"0x10",
            b"99999999999999999999", b"-0", b"1_0", b"\xff\xfe"]
PLAUSIBLE_BYTES = b"0123456789-+.,:eE \t\n#"


# --- what a corrupted file may do -------------------------------------------------------------


def nonsense(plans: FlightPlans, fl_range: tuple[float, float], max_speed_mps: float,
             max_duration_s: float = np.inf) -> list[str]:
    """What in ``plans`` breaks a bound the reader documents (values finite and on the
    globe, flight levels in range, time strictly forward, speeds and durations bounded,
    ids unique); [] when nothing does."""
    fl = plans.altitude_m / FLIGHT_LEVEL_M
    speeds = plans.segment_speeds_mps()
    problems = {
        "non-finite values": not all(np.all(np.isfinite(getattr(plans, n))) for n in ("lat_deg", "lon_deg", "altitude_m", "time_s")),
        "off the globe": np.any(np.abs(plans.lat_deg) > LAT_LIMIT_DEG) or np.any(np.abs(plans.lon_deg) > LON_LIMIT_DEG),
        "a flight level out of range": np.any(~((fl >= fl_range[0] - 1e-9) & (fl <= fl_range[1] + 1e-9))),
        "time standing still or going back": np.any(~(plans.segment_durations_s() > 0)),
        "a segment too fast": len(speeds) > 0 and np.max(speeds) > max_speed_mps * (1 + 1e-9),
        "a flight too long": np.any(plans.last_time_s - plans.first_time_s > max_duration_s),
        "repeated flight ids": len(set(plans.flight_id.tolist())) != plans.n_flights,
    }
    return [what for what, found in problems.items() if found]


def elsa_nonsense(plans):
    return nonsense(plans, PLAN_FL_RANGE, MAX_PLAN_SPEED_MPS, MAX_PLAN_DURATION_S)


def so6_nonsense(plans):
    return nonsense(plans, TRACK_FL_RANGE, MAX_SPEED_MPS)


def outcome(read, path: Path, find_nonsense, *, has_lines: bool) -> str:
    """``"refused"`` or ``"loaded"``; any other behaviour is the failure it describes."""
    try:
        plans = read(path)
    except DataFormatError as err:
        text = str(err)
        if err.path.name != path.name or not text.startswith(path.name) or "\n" in text:
            return f"unclear error {text!r}"
        if err.__cause__ is not None or (err.__context__ is not None and not err.__suppress_context__):
            return f"error chained to {type(err.__context__ or err.__cause__).__name__}: {text}"
        if has_lines and err.line is None:
            return f"no line in {text!r}"
        return "refused"
    except Exception as exc:  # noqa: BLE001 - the corpus is there to find these
        return f"{type(exc).__name__}: {exc}"
    found = find_nonsense(plans)
    return f"loaded nonsense: {', '.join(found)}" if found else "loaded"


def run_corpus(variants, read, find_nonsense, *, has_lines: bool) -> dict[str, int]:
    """Each (name, path) variant read; a failure lists every variant that misbehaved."""
    bad, tally = [], {"refused": 0, "loaded": 0}
    for name, path in variants:
        result = outcome(read, path, find_nonsense, has_lines=has_lines)
        if result in tally:
            tally[result] += 1
        else:
            bad.append(f"{name}: {result}")
    assert not bad, f"{len(bad)} of {len(variants)} corrupted files misbehaved:\n" + "\n".join(bad)
    return tally


# --- ways to break a file ---------------------------------------------------------------------


def _lines(data: bytes) -> list[bytes]:
    return data.split(b"\n")


def _mutations(data: bytes, rng: np.random.Generator):
    """One corruption of each kind: (kind, broken bytes)."""
    pos = int(rng.integers(len(data)))
    lines = _lines(data)
    i, j = (int(x) for x in rng.integers(len(lines), size=2))
    tokens = list(re.finditer(rb"[^\t, \n:]+", data))
    token = tokens[int(rng.integers(len(tokens)))]
    junk = NONSENSE[int(rng.integers(len(NONSENSE)))]
    plausible = PLAUSIBLE_BYTES[int(rng.integers(len(PLAUSIBLE_BYTES)))]
    yield "truncate", data[:pos]
    yield "flip_bit", data[:pos] + bytes([data[pos] ^ (1 << int(rng.integers(8)))]) + data[pos + 1:]
    yield "random_byte", data[:pos] + bytes([int(rng.integers(256))]) + data[pos + 1:]
    yield "plausible_byte", data[:pos] + bytes([plausible]) + data[pos + 1:]
    yield "delete_byte", data[:pos] + data[pos + 1:]
    yield "insert_byte", data[:pos] + bytes([plausible]) + data[pos:]
    yield "zero_run", data[:pos] + bytes(int(rng.integers(8, 64))) + data[pos + 64:]
    yield "drop_line", b"\n".join(lines[:i] + lines[i + 1:])
    yield "repeat_line", b"\n".join(lines[:j] + [lines[i]] + lines[j:])
    swapped = list(lines)
    swapped[i], swapped[j] = swapped[j], swapped[i]
    yield "swap_lines", b"\n".join(swapped)
    yield "nonsense_token", data[:token.start()] + junk + data[token.end():]


def random_variants(data: bytes, tmp_path: Path, stem: str, suffix: str, rounds: int, seed: int):
    """``rounds`` corruptions of every kind of ``data``, written to ``tmp_path``."""
    rng = np.random.default_rng(seed)
    variants = []
    for r in range(rounds):
        for kind, broken in _mutations(data, rng):
            path = tmp_path / f"{stem}-{kind}-{r}{suffix}"
            path.write_bytes(broken)
            variants.append((path.name, path))
    return variants


# --- the bases: excerpts of the real days, synthetic days -------------------------------------


@pytest.fixture(scope="module")
def elsa_text(data_dir) -> bytes:
    return (data_dir / "elsa" / "M1_example.dat").read_bytes()


@pytest.fixture(scope="module")
def elsa_excerpt(elsa_text) -> bytes:
    lines = _lines(elsa_text)
    return b"\n".join([f"{ELSA_FLIGHTS}\tNflights".encode()] + lines[1:ELSA_FLIGHTS + 1]) + b"\n"


@pytest.fixture(scope="module")
def so6_text(data_dir, tmp_path_factory) -> bytes:
    tmp = tmp_path_factory.mktemp("so6_text")
    with py7zr.SevenZipFile(data_dir / "so6" / "sample_m3.so6.7z") as archive:
        archive.extractall(path=tmp)
    (text_file,) = tmp.glob("*.so6")
    return text_file.read_bytes()


@pytest.fixture(scope="module")
def so6_excerpt(so6_text) -> bytes:
    return b"\n".join(_lines(so6_text)[:SO6_LINES]) + b"\n"


def synthetic_so6(n_flights: int = 12) -> bytes:
    """A small so6 day: straight flights east at FL350, 220 m/s, 4 segments each."""
    rows = []
    for f in range(n_flights):
        lat, t = 40.0 + 0.5 * f, 36_000 + 600 * f
        for k in range(4):
            t0, t1 = t + 300 * k, t + 300 * (k + 1)
            lon0, lon1 = 5.0 + 0.84 * k, 5.0 + 0.84 * (k + 1)
            hhmmss = [f"{x // 3600:02d}{x // 60 % 60:02d}{x % 60:02d}" for x in (t0, t1)]
            rows.append(f"LIRF_LIMC LIRF LIMC A320 {hhmmss[0]} {hhmmss[1]} 350 350 0 AZA{f:03d} 180101 180101 "
                        f"{lat * 60:.4f} {lon0 * 60:.4f} {lat * 60:.4f} {lon1 * 60:.4f} {1000 + f} {k} 0 0")
    return ("\n".join(rows) + "\n").encode()


def test_the_bases_are_sane_days(tmp_path, elsa_excerpt, so6_excerpt):
    """Unbroken, every base loads, and meets the bounds (else the corpus proves nothing)."""
    (tmp_path / "e.dat").write_bytes(elsa_excerpt)
    (tmp_path / "s.so6").write_bytes(so6_excerpt)
    (tmp_path / "y.so6").write_bytes(synthetic_so6())
    synthetic = read_elsa_m1(write_m1(crossing_day(), tmp_path / "x.dat"))
    elsa, so6, small = read_elsa_m1(tmp_path / "e.dat"), read_so6(tmp_path / "s.so6"), read_so6(tmp_path / "y.so6", region=None, floor_fl=None)
    assert elsa.n_flights == ELSA_FLIGHTS and synthetic.n_flights == 80 and so6.n_flights > 40 and small.n_flights == 12
    assert elsa_nonsense(elsa) == elsa_nonsense(synthetic) == so6_nonsense(so6) == so6_nonsense(small) == []


# --- targeted nonsense: each must be refused, at its line and field ---------------------------


def _edit_elsa(text: bytes, line: int, point: int, part: int, value: str) -> bytes:
    lines = text.decode().split("\n")
    cells = lines[line - 1].split("\t")
    parts = cells[1 + point].split(",")
    parts[part] = value
    cells[1 + point] = ",".join(parts)
    lines[line - 1] = "\t".join(cells)
    return "\n".join(lines).encode()


def _elsa_time(text: bytes, line: int, point: int) -> dt.datetime:
    stamp = text.decode().split("\n")[line - 1].split("\t")[1 + point].split(",")[3]
    return dt.datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S:%f")


def _elsa_stamp(when: dt.datetime) -> str:
    return f"{when:%Y-%m-%d} {when.hour}:{when.minute}:{when.second}:{when.microsecond}"


ELSA_LINE = 17  # a flight line of the excerpt; its point 3 is broken
ELSA_LAST = 9  # the number of points of that flight
LAT, LON, FL, TIME, SECTOR = range(5)  # the parts of an ELSA point


def _elsa_teleport(text):
    """Point 3 two seconds after point 2, some 50 km away: the review's 27 km/s kind of segment."""
    return _edit_elsa(text, ELSA_LINE, 3, TIME, _elsa_stamp(_elsa_time(text, ELSA_LINE, 2) + dt.timedelta(seconds=2)))


def _elsa_late_end(text):
    """The flight's last point two days on."""
    late = _elsa_time(text, ELSA_LINE, ELSA_LAST) + dt.timedelta(days=2)
    return _edit_elsa(text, ELSA_LINE, ELSA_LAST, TIME, _elsa_stamp(late))


def _elsa_duplicate_id(text):
    """Line 21's flight given line 6's id."""
    lines = text.decode().split("\n")
    cells = lines[20].split("\t")
    cells[0] = lines[5].split("\t")[0]
    lines[20] = "\t".join(cells)
    return "\n".join(lines).encode()


def _point3(part: int, value: str):
    """A breakage: ``part`` of point 3 of the flight on ELSA_LINE set to ``value``."""
    return lambda text: _edit_elsa(text, ELSA_LINE, 3, part, value)


ELSA_NONSENSE = {  # name -> (break(text) -> bytes, line, field, point, words)
    "fl_1e308": (_point3(FL, "1e308"), ELSA_LINE, "flight_level", 3, "FL 1e+308 is outside"),
    "fl_nan": (_point3(FL, "nan"), ELSA_LINE, "flight_level", 3, "not a finite number"),
    "fl_inf": (_point3(FL, "inf"), ELSA_LINE, "flight_level", 3, "not a finite number"),
    "fl_1e400": (_point3(FL, "1e400"), ELSA_LINE, "flight_level", 3, "not a finite number"),
    "fl_minus_500": (_point3(FL, "-500"), ELSA_LINE, "flight_level", 3, "FL -500 is outside"),
    "fl_99999": (_point3(FL, "99999"), ELSA_LINE, "flight_level", 3, "FL 99999 is outside [FL -15, FL 660]"),
    "fl_empty": (_point3(FL, ""), ELSA_LINE, "flight_level", 3, "is not a number"),
    "lat_nan": (_point3(LAT, "nan"), ELSA_LINE, "lat", 3, "not a finite number"),
    "lat_91": (_point3(LAT, "91"), ELSA_LINE, "lat", 3, "outside [-90, 90]"),
    "lon_minus_1e308": (_point3(LON, "-1e308"), ELSA_LINE, "lon", 3, "outside [-180, 180]"),
    "sector_overflow": (_point3(SECTOR, "99999999999999999999"), ELSA_LINE, "sector", 3, "too large"),
    "microsecond_overflow": (_point3(TIME, "2010-05-06 5:1:57:99999999999999999999"), ELSA_LINE, "time", 3, "too large"),
    "teleport": (_elsa_teleport, ELSA_LINE, None, 3, "m/s from point 2"),
    "two_days_long": (_elsa_late_end, ELSA_LINE, "time", ELSA_LAST, "longer than a flight plan lasts"),
    "duplicate_id": (_elsa_duplicate_id, 21, "flight_id", None, "is the id of line 6 too"),
}


@pytest.mark.parametrize("name", ELSA_NONSENSE)
def test_elsa_nonsense_is_refused_at_its_line_and_field(tmp_path, elsa_excerpt, name):
    breaks, line, field, point, words = ELSA_NONSENSE[name]
    path = tmp_path / f"{name}.dat"
    path.write_bytes(breaks(elsa_excerpt))
    with pytest.raises(DataFormatError) as caught:
        read_elsa_m1(path)
    err = caught.value
    assert (err.line, err.field, err.point) == (line, field, point)
    assert str(err).startswith(f"{name}.dat:{line}: ") and words in str(err)


def test_the_teleport_is_far_beyond_the_bound(tmp_path, elsa_excerpt):
    """The teleport above is the review's kind of segment (27 km/s), not a borderline one."""
    path = tmp_path / "teleport.dat"
    path.write_bytes(_elsa_teleport(elsa_excerpt))
    with pytest.raises(DataFormatError) as caught:
        read_elsa_m1(path)
    speed = float(re.match(r"([\d,]+) m/s", caught.value.reason).group(1).replace(",", ""))
    assert speed > 10_000


SO6_LINE = 101  # a row of the excerpt


def _so6_set(text: bytes, column: int, value: str, line: int = SO6_LINE) -> bytes:
    lines = text.decode().split("\n")
    cells = lines[line - 1].split(" ")
    cells[column] = value
    lines[line - 1] = " ".join(cells)
    return "\n".join(lines).encode()


def _so6_repeat_row(text: bytes) -> bytes:
    lines = text.decode().split("\n")
    return "\n".join(lines[:400] + [lines[SO6_LINE - 1]] + lines[400:]).encode()


def _so6_flight_twice(text: bytes) -> bytes:
    """The rows of the flight on line 101, all of them, appended again at the end."""
    lines = text.decode().split("\n")
    fid = lines[SO6_LINE - 1].split(" ")[16]
    rows = [ln for ln in lines if ln and ln.split(" ")[16] == fid]
    return "\n".join([ln for ln in lines if ln] + rows).encode() + b"\n"


def _row(column: str, value: str):
    """A breakage: ``column`` of the row on SO6_LINE set to ``value``."""
    return lambda text: _so6_set(text, COLUMNS.index(column), value)


SO6_NONSENSE = {  # name -> (break(text) -> bytes, line (None: wherever the reader finds it), field, words)
    "fl_1e308": (_row("fl_end", "1e308"), SO6_LINE, "fl_end", "FL 1e+308 is outside"),
    "fl_nan": (_row("fl_begin", "nan"), SO6_LINE, "fl_begin", "FL nan is outside"),
    "fl_inf": (_row("fl_begin", "inf"), SO6_LINE, "fl_begin", "FL inf is outside"),
    "fl_minus_500": (_row("fl_end", "-500"), SO6_LINE, "fl_end", "FL -500 is outside [FL -50, FL 1300]"),
    "fl_99999": (_row("fl_end", "99999"), SO6_LINE, "fl_end", "FL 99999 is outside"),
    "lat_nan": (_row("lat_begin", "nan"), SO6_LINE, "lat_begin", "outside [-90, 90]"),
    "lon_inf": (_row("lon_end", "inf"), SO6_LINE, "lon_end", "outside [-180, 180]"),
    "length_nan": (_row("length", "nan"), SO6_LINE, "length", "not a finite number"),
    "time_overflow": (_row("t_begin", "99999999999999999999"), SO6_LINE, "t_begin", "too large"),
    "sequence_hex": (_row("sequence", "0x10"), SO6_LINE, "sequence", "'0x10' is not a number"),
    "date_end_10_days_on": (_row("date_end", "180111"), SO6_LINE, "date_end", "nor the day after"),
    "date_end_before": (_row("date_end", "171231"), SO6_LINE, "date_end", "nor the day after"),
    "callsign_of_another": (_row("callsign", "XYZ999"), SO6_LINE, "callsign", "one id for two flights"),
    "origin_of_another": (_row("origin", "EGLL"), SO6_LINE, "origin", "one id for two flights"),
    "row_repeated": (_so6_repeat_row, 401, None, f"the segment of line {SO6_LINE} again"),
    "flight_repeated": (_so6_flight_twice, None, None, "again"),
    "id_with_hash": (_row("flight_id", "42#2"), SO6_LINE, "flight_id", "holds '#'"),
}


@pytest.mark.parametrize("name", SO6_NONSENSE)
def test_so6_nonsense_is_refused_at_its_line_and_field(tmp_path, so6_excerpt, name):
    breaks, line, field, words = SO6_NONSENSE[name]
    path = tmp_path / f"{name}.so6"
    path.write_bytes(breaks(so6_excerpt))
    with pytest.raises(DataFormatError) as caught:
        read_so6(path)
    err = caught.value
    assert err.field == field and err.line is not None and (line is None or err.line == line)
    assert str(err).startswith(f"{name}.so6:{err.line}: ") and words in str(err)


def test_so6_teleports_are_cleaned_not_loaded(tmp_path, so6_excerpt):
    """so6 days do hold teleports (the sample: 10^4 m/s): the reader drops them, counted."""
    counts = []
    for name, text in (("clean", so6_excerpt), ("teleport", _so6_set(so6_excerpt, COLUMNS.index("lat_begin"), "5000", line=SO6_LINE + 1))):
        path = tmp_path / f"{name}.so6"
        path.write_bytes(text)  # the point starting row 102 moved 3,900 km north, 13 min from its neighbours
        plans = read_so6(path, floor_fl=None, median_kernel=1)
        assert so6_nonsense(plans) == []
        counts.append(plans.dropped["position_spike_points"] + plans.dropped["implausible_speed"])
    assert counts[1] == counts[0] + 1


# --- random corruptions of text files ---------------------------------------------------------


def test_random_corruptions_of_elsa_files(tmp_path, elsa_excerpt, elsa_text):
    synthetic = Path(write_m1(crossing_day(n_flights=30), tmp_path / "synthetic.dat")).read_bytes()
    variants = (random_variants(elsa_excerpt, tmp_path, "elsa", ".dat", rounds=14, seed=1)
                + random_variants(synthetic, tmp_path, "synthetic", ".dat", rounds=5, seed=2)
                + random_variants(elsa_text, tmp_path, "elsa-full", ".dat", rounds=1, seed=3))
    tally = run_corpus(variants, read_elsa_m1, elsa_nonsense, has_lines=True)
    assert len(variants) == 11 * 20 and tally["refused"] > 100 and tally["loaded"] > 0


def test_random_corruptions_of_so6_files(tmp_path, so6_excerpt):
    variants = (random_variants(so6_excerpt, tmp_path, "so6", ".so6", rounds=12, seed=4)
                + random_variants(synthetic_so6(), tmp_path, "synthetic", ".so6", rounds=6, seed=5))
    tally = run_corpus(variants, read_so6, so6_nonsense, has_lines=True)
    assert len(variants) == 11 * 18 and tally["refused"] > 100 and tally["loaded"] > 0


def test_a_corrupted_full_so6_day(tmp_path, so6_text):
    """The whole Europe day with a nonsense token late in it: named at its line."""
    lines = _lines(so6_text)
    lines[100_000] = lines[100_000].replace(b" 0 0 0", b" 0 nan 0")
    path = tmp_path / "full.so6"
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(DataFormatError) as caught:
        read_so6(path)
    assert (caught.value.line, caught.value.field) == (100_001, "length")


# --- 7z containers ----------------------------------------------------------------------------


def write_7z(path: Path, members: dict[str, bytes], *, plain_header: bool = False, **kw) -> Path:
    with py7zr.SevenZipFile(path, "w", **kw) as archive:
        if plain_header:
            archive.set_encoded_header_mode(False)
        for name, data in members.items():
            archive.writestr(data, name)
    return path


def patch_header(archive: bytes, old: bytes, new: bytes) -> bytes:
    """A 7z archive written with a plain header, ``old`` replaced by ``new`` in its header
    and the header's CRCs made right again (a damaged archive that looks whole)."""
    offset, size = struct.unpack_from("<QQ", archive, 12)
    start = 32 + offset
    header = archive[start:start + size]
    assert old in header
    header = header.replace(old, new)
    tail = struct.pack("<QQI", offset, len(header), zlib.crc32(header))
    return archive[:8] + struct.pack("<I", zlib.crc32(tail)) + tail + archive[32:start] + header


def number_7z(n: int) -> bytes:
    """``n`` as a 7z header NUMBER: leading 1-bits of the first byte count the bytes that follow."""
    extra = next(k for k in range(9) if k == 8 or n < 1 << (7 * (k + 1)))
    if extra == 8:
        return b"\xff" + n.to_bytes(8, "little")
    return bytes([(0xFF << (8 - extra)) & 0xFF | n >> (8 * extra)]) + (n & ((1 << (8 * extra)) - 1)).to_bytes(extra, "little")


FILTERS = {
    "lzma2": None,
    "lzma": [{"id": py7zr.FILTER_LZMA}],
    "bzip2": [{"id": py7zr.FILTER_BZIP2}],
    "deflate": [{"id": py7zr.FILTER_DEFLATE}],
    "zstd": [{"id": py7zr.FILTER_ZSTD}],
    "ppmd": [{"id": py7zr.FILTER_PPMD}],
    "brotli": [{"id": py7zr.FILTER_BROTLI}],
    "copy": [{"id": py7zr.FILTER_COPY}],
    "delta_lzma2": [{"id": py7zr.FILTER_DELTA}, {"id": py7zr.FILTER_LZMA2}],
}


@pytest.fixture(scope="module")
def containers(tmp_path_factory, so6_excerpt) -> list[tuple[str, Path]]:
    return broken_containers(tmp_path_factory.mktemp("containers"), so6_excerpt)


def broken_containers(tmp_path: Path, text: bytes) -> list[tuple[str, Path]]:
    """7z archives of ``text`` broken in every way the review met, and more."""
    out = []

    def add(name: str, data: bytes):
        path = tmp_path / f"{name}.so6.7z"
        path.write_bytes(data)
        out.append((path.name, path))

    rng = np.random.default_rng(6)
    for method, filters in FILTERS.items():
        data = write_7z(tmp_path / f"{method}.7z", {"day.so6": text}, filters=filters).read_bytes()
        for k, cut in enumerate(sorted(rng.integers(1, len(data), size=4))):
            add(f"{method}-truncated-{k}", data[:int(cut)])
        for k, pos in enumerate(rng.integers(0, len(data), size=8)):
            b = bytearray(data)
            b[int(pos)] ^= 1 << int(rng.integers(8))
            add(f"{method}-flipped-{k}", bytes(b))
        head = bytearray(data)
        head[32 + int(rng.integers(0, max(1, len(data) - 64)))] ^= 0xFF
        add(f"{method}-stream-byte", bytes(head))
    lzma2 = (tmp_path / "lzma2.7z").read_bytes()
    for k, cut in enumerate((0, 1, 6, 12, 31, 32, len(lzma2) - 1)):
        add(f"truncated-at-{cut}", lzma2[:cut])
    for k, pos in enumerate((0, 5, 7, 9, 14, 21, 29)):  # signature, version, start header and its CRC
        b = bytearray(lzma2)
        b[pos] ^= 0x41
        add(f"start-header-byte-{pos}", bytes(b))
    add("not-7z-at-all", text[:5000])
    add("empty-file", b"")
    add("zeros", bytes(4096))
    add("elsa-inside", write_7z(tmp_path / "e.7z", {"day.so6": b"3\tNflights\n1\t2\t40,10,350,2010-05-06 1:2:3:0,1\n"}).read_bytes())
    add("binary-inside", write_7z(tmp_path / "b.7z", {"day.so6": rng.integers(0, 256, 20_000, dtype=np.uint8).tobytes()}).read_bytes())
    add("empty-member", write_7z(tmp_path / "m.7z", {"day.so6": b""}).read_bytes())
    add("empty-archive", write_7z(tmp_path / "n.7z", {}).read_bytes())
    add("two-members", write_7z(tmp_path / "t.7z", {"a.so6": text, "b.so6": text}).read_bytes())
    add("password", write_7z(tmp_path / "p.7z", {"day.so6": text}, password="secret").read_bytes())
    add("password-header", write_7z(tmp_path / "q.7z", {"day.so6": text}, password="secret", header_encryption=True).read_bytes())
    plain = write_7z(tmp_path / "plain.7z", {"day.so6": text}, plain_header=True).read_bytes()
    size = number_7z(len(text))
    add("unsupported-method", patch_header(plain, b"\x21\x21\x01", b"\x21\x7f\x01"))  # LZMA2's coder id 0x21 made unknown
    add("declared-smaller", patch_header(plain, size, number_7z(len(text) // 3)))
    add("declared-larger", patch_header(plain, size, number_7z(len(text) + 1000)))
    add("declared-1-tb", patch_header(plain, size, number_7z(2**40)))
    return out


def test_broken_7z_containers_are_one_clear_error(containers):
    tally = run_corpus(containers, read_so6, so6_nonsense, has_lines=False)
    assert len(containers) == 9 * 13 + 7 + 7 + 14 and tally["refused"] > 100


@pytest.mark.parametrize("name, words", [
    ("not-7z-at-all", "not a 7z archive"),
    ("truncated-at-31", "truncated archive"),
    ("password", "encrypted"),
    ("password-header", "encrypted"),
    ("unsupported-method", "a method py7zr cannot decompress"),
    ("declared-smaller", "CRC"),
    ("declared-1-tb", "would unpack to 1,099,511,627,776 bytes"),
    ("two-members", "expected one .so6 file in the archive, found 2"),
    ("empty-archive", "found 0"),
])
def test_container_errors_say_what_is_wrong(containers, name, words):
    (path,) = [p for n, p in containers if n == f"{name}.so6.7z"]
    with pytest.raises(DataFormatError) as caught:
        read_so6(path)
    assert caught.value.line is None and str(caught.value).startswith(f"{name}.so6.7z: ") and words in str(caught.value)


def test_a_decompression_bomb_fails_fast_with_little_memory(tmp_path):
    """50 MB of zeros packed into 2 KB: refused from the declared size, before decompressing."""
    bomb = write_7z(tmp_path / "bomb.so6.7z", {"day.so6": bytes(50 * 2**20)}, filters=[{"id": py7zr.FILTER_ZSTD}])
    assert bomb.stat().st_size < 10_000
    tracemalloc.start()
    start = time.perf_counter()
    with pytest.raises(DataFormatError, match="times more, where so6 text packs about 6:1") as caught:
        read_rows(bomb)
    seconds, peak = time.perf_counter() - start, tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert seconds < 1.0 and peak < 20 * 2**20  # py7zr reads its header with a 16 MiB buffer
    assert str(caught.value).startswith("bomb.so6.7z: day.so6 would unpack to 52,428,800 bytes")
    with pytest.raises(DataFormatError, match="more than the 10,000,000 an so6 file may hold"):
        read_rows(bomb, max_bytes=10_000_000, max_ratio=np.inf)


def test_size_limits_apply_to_plain_files_and_archives(tmp_path, so6_excerpt):
    plain = tmp_path / "day.so6"
    plain.write_bytes(so6_excerpt)
    archive = write_7z(tmp_path / "day.so6.7z", {"day.so6": so6_excerpt})
    for path in (plain, archive):
        assert len(read_rows(path)["line"]) == SO6_LINES
        with pytest.raises(DataFormatError, match="an so6 file may hold"):
            read_rows(path, max_bytes=len(so6_excerpt) - 1)
    with pytest.raises(DataFormatError, match="max_ratio 2"):
        read_rows(archive, max_ratio=2)
