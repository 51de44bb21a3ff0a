"""The so6 reader: the real Europe day (parsed once per session), synthetic flights, broken copies."""

import numpy as np
import py7zr
import pytest

from torchrl_atc.data import REGIONS, Box, DataFormatError, FlightPlans, active_counts, load_source, read_so6, region
from torchrl_atc.data.checks import TRACK_FL_RANGE
from torchrl_atc.data.so6 import MAX_SO6_BYTES, MAX_SPEED_MPS, MAX_UNPACK_RATIO
from torchrl_atc.geodesy import FLIGHT_LEVEL_M, central_angle, from_unit_vectors, to_unit_vectors

JAN1 = 1514764800.0  # 2018-01-01T00:00:00Z
COUNT_TOLERANCE = 0.02  # relative, on our own measured counts


@pytest.fixture(scope="module")
def so6_archive(data_dir):
    return data_dir / "so6" / "sample_m3.so6.7z"


@pytest.fixture(scope="module")
def europe_raw(data_dir):
    """All of Europe, every level, no altitude filter. The session's first so6 load, so in a
    full run it parses the file (the only parse: the rows are cached and every other cut of the
    day reuses them). How long that takes is a benchmark's figure (`torchrl-atc bench sim
    --source so6` prints `load_seconds`), not a test's."""
    return load_source("so6", data_dir, floor_fl=None, median_kernel=1)


@pytest.fixture(scope="module")
def so6_lines(so6_archive, tmp_path_factory):
    """The lines of the real so6 text."""
    tmp = tmp_path_factory.mktemp("so6")
    with py7zr.SevenZipFile(so6_archive) as archive:
        archive.extractall(path=tmp)
    (text_file,) = tmp.glob("*.so6")
    return text_file.read_text().split("\n")


def row(fid, t0, t1, fl0, fl1, lat0, lon0, lat1, lon1, *, date0="180101", date1="180101", seq=0, callsign="ABC123", actype="A320"):
    """One so6 segment row (positions given in degrees, written in arc-minutes)."""
    return (f"LIRF_LIMC LIRF LIMC {actype} {t0:06d} {t1:06d} {fl0} {fl1} 0 {callsign} {date0} {date1} "
            f"{lat0 * 60} {lon0 * 60} {lat1 * 60} {lon1 * 60} {fid} {seq} 0 0")


def route(fid, points, **kw):
    """Rows of a flight through ``points`` = [(HHMMSS, FL, lat, lon), ...]."""
    return [row(fid, a[0], b[0], a[1], b[1], a[2], a[3], b[2], b[3], seq=i, **kw) for i, (a, b) in enumerate(zip(points, points[1:]))]


def write(tmp_path, rows, name="day.so6"):
    path = tmp_path / name
    path.write_text("\n".join(rows) + "\n")
    return path


def point_selection(plans: FlightPlans, box: Box, floor_fl=None, min_points=1):
    """The reference measurement: each flight's points inside the box (and at or above the floor)."""
    flight = np.repeat(np.arange(plans.n_flights), plans.points_per_flight)
    keep = box.contains(plans.lat_deg, plans.lon_deg)
    if floor_fl is not None:
        keep &= plans.altitude_m >= floor_fl * FLIGHT_LEVEL_M - 1e-6
    count = np.bincount(flight[keep], minlength=plans.n_flights)
    keep &= count[flight] >= max(min_points, 2)
    idx = np.flatnonzero(keep)
    kept_flights, first = np.unique(flight[idx], return_index=True)
    sub = FlightPlans(
        flight_id=plans.flight_id[kept_flights], callsign=plans.callsign[kept_flights],
        aircraft_type=plans.aircraft_type[kept_flights], offsets=np.append(first, len(idx)),
        lat_deg=plans.lat_deg[idx], lon_deg=plans.lon_deg[idx], altitude_m=plans.altitude_m[idx], time_s=plans.time_s[idx],
    )
    return int(np.count_nonzero(count >= min_points)), int(active_counts(sub)[1].max())


# --- the real day ----------------------------------------------------------------------------


def test_europe_has_all_11043_flights_before_filtering(europe_raw):
    p = europe_raw
    d = p.dropped
    assert p.n_flights + d["time_backwards"] + d["implausible_speed"] == 11043
    assert d["time_backwards"] == 211 and d["implausible_speed"] == 100 and d["position_spike_points"] == 898
    assert d["outside_region"] == d["below_floor"] == d["zero_duration"] == d["too_few_points"] == 0
    assert len(set(p.flight_id)) == p.n_flights and not any("#" in f for f in p.flight_id)
    assert all(p.callsign) and all(p.aircraft_type)
    assert p.first_time_s.min() >= JAN1


def test_the_real_day_is_well_inside_the_bounds_and_limits(europe_raw, so6_archive):
    """Its altitude spikes (FL -33 to FL 1263) are within the track levels; its archive
    (3.2 MB unpacking to 19.3 MB, 6:1) far within the size and ratio limits."""
    fl = europe_raw.altitude_m / FLIGHT_LEVEL_M
    assert TRACK_FL_RANGE[0] < fl.min() < -30 and 1260 < fl.max() < TRACK_FL_RANGE[1]
    with py7zr.SevenZipFile(so6_archive) as archive:
        (member,) = archive.list()
    assert member.uncompressed < MAX_SO6_BYTES / 25
    assert member.uncompressed / so6_archive.stat().st_size < MAX_UNPACK_RATIO / 8


def test_no_flight_flies_impossibly_fast_or_backwards(europe_raw):
    speeds = europe_raw.segment_speeds_mps()
    assert np.nanmax(speeds) <= MAX_SPEED_MPS
    assert np.all(europe_raw.segment_durations_s() > 0)


@pytest.mark.parametrize("name, flights, peak, flights_floor, peak_floor", [
    ("italy", 2652, 108, 1686, 67),
    ("iberia", 2164, 92, 1444, 64),
])
def test_reference_point_selections_are_reproduced(europe_raw, name, flights, peak, flights_floor, peak_floor):
    """The README's box counts and the FL245 reference counts are point selections: flights
    with a point inside the box (and at or above FL245), before our cleaning drops 311 flights."""
    box = REGIONS[name]
    n, p = point_selection(europe_raw, box)
    assert n == pytest.approx(flights, rel=0.03) and p == pytest.approx(peak, abs=2)
    n, p = point_selection(europe_raw, box, floor_fl=245, min_points=2)
    assert n == pytest.approx(flights_floor, rel=0.03) and p == pytest.approx(peak_floor, abs=2)


@pytest.mark.parametrize("name, flights, distinct, peak", [("italy", 2895, 2819, 119), ("iberia", 1996, 1935, 88)])
def test_region_cut_counts(data_dir, name, flights, distinct, peak):
    """Our cut also keeps flights crossing the box between two points: more than a point selection."""
    plans = load_source(f"so6:{name}", data_dir)
    assert plans.n_flights == pytest.approx(flights, rel=COUNT_TOLERANCE)
    assert len({f.split("#")[0] for f in plans.flight_id}) == pytest.approx(distinct, rel=COUNT_TOLERANCE)
    assert int(active_counts(plans)[1].max()) == pytest.approx(peak, rel=COUNT_TOLERANCE)
    assert plans.dropped["outside_region"] > 7000


@pytest.mark.parametrize("name", ["italy", "iberia"])
def test_region_cut_stays_inside_and_above_the_floor(data_dir, name):
    plans = load_source(f"so6:{name}", data_dir)
    box, eps = REGIONS[name], 1e-9
    assert np.all((plans.lat_deg >= box.lat_min - eps) & (plans.lat_deg <= box.lat_max + eps))
    assert np.all((plans.lon_deg >= box.lon_min - eps) & (plans.lon_deg <= box.lon_max + eps))
    assert plans.altitude_m.min() >= 245 * FLIGHT_LEVEL_M - 1e-6
    assert np.all(plans.segment_durations_s() > 0)
    assert np.nanmedian(plans.segment_speeds_mps()) == pytest.approx(221, abs=5)
    parts = [f for f in plans.flight_id if "#" in f]
    assert parts and all(f.split("#")[0] in set(plans.flight_id) for f in parts)


def test_cut_points_lie_on_the_great_circles_of_the_file(data_dir):
    """Every cut point of the Italy cut lies on its source segment's great circle (to 1 m)."""
    whole = load_source("so6", data_dir, floor_fl=None)  # same cleaning, uncut
    cut = load_source("so6:italy", data_dir)
    src_flight = {f: i for i, f in enumerate(whole.flight_id)}
    for f in range(0, cut.n_flights, 97):  # a sample of ~30 flights
        i = src_flight[cut.flight_id[f].split("#")[0]]
        src = slice(whole.offsets[i], whole.offsets[i + 1])
        su = to_unit_vectors(np.radians(whole.lat_deg[src]), np.radians(whole.lon_deg[src]))
        st = whole.time_s[src]
        for p in (cut.offsets[f], cut.offsets[f + 1] - 1):
            k = np.clip(np.searchsorted(st, cut.time_s[p], side="right") - 1, 0, len(st) - 2)
            q = to_unit_vectors(np.radians(cut.lat_deg[p]), np.radians(cut.lon_deg[p]))
            detour = central_angle(su[k], q) + central_angle(q, su[k + 1]) - central_angle(su[k], su[k + 1])
            assert detour * 6.371e6 < 1.0


def test_floor_changes_the_europe_count(data_dir):
    plans = load_source("so6", data_dir)
    assert plans.n_flights == pytest.approx(10546, rel=COUNT_TOLERANCE)
    assert plans.dropped["below_floor"] == pytest.approx(820, rel=0.05)


# --- synthetic flights -----------------------------------------------------------------------


def test_segment_is_cut_at_the_box_edge(tmp_path):
    path = write(tmp_path, route("7", [(100000, 350, 42.0, 4.0), (104000, 350, 42.0, 8.0), (105000, 350, 42.0, 10.0)]))
    plans = read_so6(path, region="italy")
    assert plans.n_flights == 1 and list(plans.flight_id) == ["7"]
    np.testing.assert_allclose(plans.lon_deg, [6.0, 8.0, 10.0])
    # the cut point is on the great circle (42N 4E -> 42N 8E), which the simulator flies: at
    # its midpoint by symmetry, 1.9 km north of the parallel
    u, v = to_unit_vectors(np.radians([42.0, 42.0]), np.radians([4.0, 8.0]))
    mid_lat, _ = from_unit_vectors(u + v)
    np.testing.assert_allclose(plans.lat_deg, [np.degrees(mid_lat), 42.0, 42.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(plans.time_s - JAN1, [10 * 3600 + 20 * 60, 10 * 3600 + 40 * 60, 10 * 3600 + 50 * 60])
    np.testing.assert_allclose(plans.altitude_m, 350 * FLIGHT_LEVEL_M)
    assert plans.callsign[0] == "ABC123" and plans.aircraft_type[0] == "A320"


def test_a_flight_that_leaves_and_reenters_becomes_two(tmp_path):
    pts = [(100000, 350, 42.0, 7.0), (101000, 350, 42.0, 5.0), (102000, 350, 42.0, 7.0), (103000, 350, 42.0, 8.0)]
    plans = read_so6(write(tmp_path, route("42", pts)), region=Box(37, 47, 6, 19))
    assert list(plans.flight_id) == ["42", "42#2"]
    assert list(plans.points_per_flight) == [2, 3]
    np.testing.assert_allclose(plans.lon_deg, [7.0, 6.0, 6.0, 7.0, 8.0])
    np.testing.assert_allclose(plans.time_s - JAN1, [36000, 36300, 36900, 37200, 37800])


def test_climb_is_cut_at_the_floor(tmp_path):
    pts = [(100000, 200, 42.0, 8.0), (101000, 300, 42.0, 9.0), (102000, 300, 42.0, 10.0)]
    path = write(tmp_path, route("1", pts))
    plans = read_so6(path, median_kernel=1)
    np.testing.assert_allclose(plans.altitude_m / FLIGHT_LEVEL_M, [245, 300, 300])
    np.testing.assert_allclose(plans.lon_deg[0], 8.45)
    np.testing.assert_allclose(plans.time_s[0] - JAN1, 36000 + 0.45 * 600)
    everything = read_so6(path, floor_fl=None)
    assert everything.n_points == 3 and everything.altitude_m[0] == pytest.approx(200 * FLIGHT_LEVEL_M)


def test_median_filter_removes_altitude_spikes(tmp_path):
    pts = [(100000, 344, 42.0, 8.0), (100500, 344, 42.0, 8.5), (101000, 83, 42.0, 9.0), (101500, 344, 42.0, 9.5), (102000, 344, 42.0, 10.0)]
    path = write(tmp_path, route("1", pts))
    np.testing.assert_allclose(read_so6(path, floor_fl=None).altitude_m / FLIGHT_LEVEL_M, 344)
    raw = read_so6(path, floor_fl=None, median_kernel=1)
    assert raw.altitude_m[2] == pytest.approx(83 * FLIGHT_LEVEL_M)
    with pytest.raises(ValueError, match="odd"):
        read_so6(path, median_kernel=2)


def test_midnight_crossing_moves_to_the_next_day(tmp_path):
    pts = [(234000, 350, 42.0, 8.0), (235500, 350, 42.0, 9.0), (1000, 350, 42.0, 10.0), (2000, 350, 42.0, 10.5)]
    plans = read_so6(write(tmp_path, route("1", pts)))
    np.testing.assert_allclose(plans.time_s - JAN1, [23 * 3600 + 40 * 60, 23 * 3600 + 55 * 60, 86400 + 600, 86400 + 1200])
    # with the dates right, nothing is moved twice
    rows = route("1", pts)
    rows[1] = rows[1].replace("180101 180101", "180101 180102")
    rows[2] = rows[2].replace("180101 180101", "180102 180102")
    np.testing.assert_allclose(read_so6(write(tmp_path, rows, "dated.so6")).time_s, plans.time_s)


def test_stale_backwards_time_drops_the_flight(tmp_path):
    stale = route("1", [(100000, 350, 42.0, 8.0), (90000, 350, 42.0, 9.0), (91000, 350, 42.0, 10.0)])
    good = route("2", [(100000, 350, 43.0, 8.0), (101000, 350, 43.0, 9.0)])
    plans = read_so6(write(tmp_path, stale + good))
    assert list(plans.flight_id) == ["2"] and plans.dropped["time_backwards"] == 1


def test_single_point_position_spike_is_removed(tmp_path):
    pts = [(100000, 350, 42.0, 8.0), (101000, 350, 42.0, 9.0), (101010, 350, 48.0, 9.0), (101020, 350, 42.0, 9.1), (102000, 350, 42.0, 10.0)]
    plans = read_so6(write(tmp_path, route("1", pts)), floor_fl=None)
    np.testing.assert_allclose(plans.lat_deg, 42.0)
    assert plans.n_points == 4 and plans.dropped["position_spike_points"] == 1


def test_rows_are_ordered_by_sequence_and_flights_by_appearance(tmp_path):
    a = route("A", [(100000, 350, 42.0, 8.0), (101000, 350, 42.0, 9.0), (102000, 350, 42.0, 10.0)])
    b = route("B", [(110000, 350, 43.0, 8.0), (111000, 350, 43.0, 9.0)])
    plans = read_so6(write(tmp_path, [a[1], b[0], a[0]]))
    assert list(plans.flight_id) == ["A", "B"]
    np.testing.assert_allclose(plans.lon_deg[:3], [8.0, 9.0, 10.0])


def test_zero_duration_flight_is_dropped(tmp_path):
    plans = read_so6(write(tmp_path, route("Z", [(100000, 350, 42.0, 8.0)] * 3) + route("Y", [(100000, 350, 42.0, 8.0), (100100, 350, 42.0, 8.1)])))
    assert list(plans.flight_id) == ["Y"] and plans.dropped["zero_duration"] == 1


def test_archive_and_plain_text_read_the_same(tmp_path, so6_lines):
    text = "\n".join(so6_lines[:2000]) + "\n"
    plain = write(tmp_path, [text.rstrip("\n")], "excerpt.so6")
    archive = tmp_path / "excerpt.so6.7z"
    with py7zr.SevenZipFile(archive, "w") as z:
        z.writestr(text, "excerpt.so6")
    a, b = read_so6(plain, region="italy"), read_so6(archive, region="italy")
    assert a.n_flights == b.n_flights > 0
    np.testing.assert_array_equal(a.time_s, b.time_s)
    np.testing.assert_array_equal(a.flight_id, b.flight_id)


def test_region_specs():
    assert region("italy") == Box(37, 47, 6, 19) == region("box:37,47,6,19") == Box.parse(str(Box(37, 47, 6, 19)))
    assert region("ITALY") is REGIONS["italy"] and region("europe").is_everything
    for bad in ("box:1,2,3", "box:a,b,c,d", "mars", "box:47,37,6,19"):
        with pytest.raises(ValueError):
            region(bad)


# --- broken copies of the real file ---------------------------------------------------------


def _set(line: str, column: int, value: str) -> str:
    cells = line.split(" ")
    cells[column] = value
    return " ".join(cells)


@pytest.mark.parametrize("breakage, field, words", [
    ("drop_column", None, "19 columns, an so6 row has 20"),
    ("extra_column", None, "21 columns"),
    ("lat_abc", "lat_begin", "'abc' is not a number"),
    ("fl_abc", "fl_end", "'FL350' is not a number"),
    ("lat_range", "lat_end", "outside [-90, 90]"),
    ("lon_range", "lon_begin", "outside [-180, 180]"),
    ("bad_time", "t_end", "246000 is not a time HHMMSS"),
    ("bad_date", "date_begin", "181301 is not a date YYMMDD"),
])
def test_broken_copies_name_file_line_and_field(tmp_path, so6_lines, breakage, field, words):
    lines = so6_lines[:3000]
    i = 1233  # line 1234
    edits = {
        "drop_column": lambda s: s.rsplit(" ", 1)[0],
        "extra_column": lambda s: s + " 0",
        "lat_abc": lambda s: _set(s, 12, "abc"),
        "fl_abc": lambda s: _set(s, 7, "FL350"),
        "lat_range": lambda s: _set(s, 14, "5500.5"),
        "lon_range": lambda s: _set(s, 13, "-10860"),
        "bad_time": lambda s: _set(s, 5, "246000"),
        "bad_date": lambda s: _set(s, 10, "181301"),
    }
    lines = lines[:i] + [edits[breakage](lines[i])] + lines[i + 1:]
    path = write(tmp_path, lines, "broken.so6")
    with pytest.raises(DataFormatError) as caught:
        read_so6(path)
    err = caught.value
    assert (err.path, err.line, err.field) == (path, 1234, field)
    assert str(err).startswith("broken.so6:1234: ") and words in str(err)


def test_columns_shifted_between_two_lines_are_caught(tmp_path, so6_lines):
    """A missing token on one line and an extra one on the next add up; the row check still finds it."""
    lines = so6_lines[:3000]
    lines[99] = lines[99].rsplit(" ", 1)[0]
    lines[100] = lines[100] + " 0"
    with pytest.raises(DataFormatError) as caught:
        read_so6(write(tmp_path, lines, "shifted.so6"))
    assert caught.value.line == 100 and "19 columns" in str(caught.value)


def test_broken_full_day_names_a_late_line(tmp_path, so6_lines):
    lines = list(so6_lines)
    lines[120_000] = _set(lines[120_000], 15, "east")
    with pytest.raises(DataFormatError) as caught:
        read_so6(write(tmp_path, lines, "full.so6"))
    assert (caught.value.line, caught.value.field) == (120_001, "lon_end")


def test_empty_file_and_empty_cut(tmp_path):
    with pytest.raises(DataFormatError, match="no so6 rows"):
        read_so6(write(tmp_path, [""], "empty.so6"))
    rows = route("1", [(100000, 350, 42.0, 8.0), (101000, 350, 42.0, 9.0)])
    nothing = read_so6(write(tmp_path, rows), region="box:-10,-5,0,5")
    assert nothing.n_flights == 0 and nothing.dropped["outside_region"] == 1


def test_the_edge_the_great_circle_crosses_first_bounds_the_cut(tmp_path):
    """45.2N 8.1E -> 50.0N 2.1E: the straight lat/lon line leaves Italy's box west of 6E, the
    great circle (bulging north) leaves it through 47N first."""
    plans = read_so6(write(tmp_path, route("1", [(100000, 350, 45.225965, 8.067515), (104000, 350, 49.976074, 2.124264)])), region="italy")
    assert plans.n_points == 2
    assert plans.lat_deg[1] == pytest.approx(47.0, abs=1e-9) and plans.lon_deg[1] > 6.0
    u = to_unit_vectors(np.radians([45.225965, plans.lat_deg[1], 49.976074]), np.radians([8.067515, plans.lon_deg[1], 2.124264]))
    detour = central_angle(u[0], u[1]) + central_angle(u[1], u[2]) - central_angle(u[0], u[2])
    assert detour * 6.371e6 < 1e-3
    fraction = central_angle(u[0], u[1]) / central_angle(u[0], u[2])
    assert plans.time_s[1] - plans.time_s[0] == pytest.approx(fraction * 2400.0, abs=1e-6)
