"""The ELSA M1 reader on the real reference day, and on broken copies of it."""

import pickle

import numpy as np
import pytest

from torchrl_atc.data import DataFormatError, FlightPlans, active_counts, day_info, read_elsa_m1
from torchrl_atc.data.checks import MAX_PLAN_DURATION_S, MAX_PLAN_SPEED_MPS, PLAN_FL_RANGE
from torchrl_atc.geodesy import FLIGHT_LEVEL_M


@pytest.fixture(scope="module")
def m1_path(data_dir):
    return data_dir / "elsa" / "M1_example.dat"


@pytest.fixture(scope="module")
def day(m1_path):
    return read_elsa_m1(m1_path)


@pytest.fixture(scope="module")
def m1_lines(m1_path):
    return m1_path.read_text().split("\n")


def write_copy(tmp_path, lines, name="M1_broken.dat"):
    path = tmp_path / name
    path.write_text("\n".join(lines))
    return path


def edit_point(line: str, point: int, field: int, value: str) -> str:
    """``line`` with field ``field`` (0 lat ... 4 sector) of its ``point``-th point (1-based) set."""
    cells = line.split("\t")
    parts = cells[1 + point].split(",")
    parts[field] = value
    cells[1 + point] = ",".join(parts)
    return "\t".join(cells)


def test_reference_day_shape(day):
    assert day.n_flights == 1668
    assert day.n_points == 14376
    assert day.points_per_flight.min() == 4 and day.points_per_flight.max() == 25
    assert day.dropped == {"repeated_time_points": 0, "too_few_points": 0}
    assert list(day.flight_id[:3]) == ["1", "2", "3"]
    assert set(day.callsign) == {""} and set(day.aircraft_type) == {""}
    # the paper's airspace: LIRR area, FL240-430, 2010-05-06
    assert 35.6 < day.lat_deg.min() and day.lat_deg.max() < 48.6
    assert 6.4 < day.lon_deg.min() and day.lon_deg.max() < 20.2
    assert day.altitude_m.min() == pytest.approx(240 * FLIGHT_LEVEL_M) and day.altitude_m.max() == pytest.approx(430 * FLIGHT_LEVEL_M)
    assert np.all(np.diff(day.time_s)[day.segment_mask()[:-1]] > 0)


def test_first_flight_is_parsed_exactly(day):
    # line 2: "1<TAB>7<TAB>46.8075,7.88083333333,380,2010-05-06 4:39:23:0,-1<TAB>..."
    assert day.lat_deg[0] == 46.8075 and day.lon_deg[0] == 7.88083333333
    assert day.altitude_m[0] == pytest.approx(380 * 100 * 0.3048)
    assert day.time_s[0] == 1273120763.0  # 2010-05-06T04:39:23Z
    assert day.time_s[6] - day.time_s[0] == 45 * 60 + 53  # last point 5:25:16


def test_reference_numbers_of_the_data_readme(day):
    info = day_info(day)
    assert info["flights"] == 1668
    assert info["peak_active"] == 75
    assert info["active_aircraft_steps"] == 12245
    assert round(info["mean_active"]) == 34
    assert info["first_time"] == "2010-05-06T01:31:13+00:00"
    assert info["last_time"] == "2010-05-07T00:01:15+00:00"
    assert info["segment_speed_median_mps"] == pytest.approx(228, abs=2)
    assert info["segment_speed_p5_mps"] == pytest.approx(207, abs=2)
    assert info["segment_speed_p95_mps"] == pytest.approx(261, abs=2)
    assert info["time_in_airspace_median_min"] == pytest.approx(26, abs=2)
    assert info["time_in_airspace_p90_min"] == pytest.approx(54, abs=2)


def test_reference_day_is_well_inside_the_plan_bounds(day):
    """The bounds refuse nonsense, not the real day: FL 240-430, 191-295 m/s, flights under 2 h."""
    fl = day.altitude_m / FLIGHT_LEVEL_M
    assert PLAN_FL_RANGE[0] + 200 < fl.min() and fl.max() < PLAN_FL_RANGE[1] - 200
    assert np.nanmax(day.segment_speeds_mps()) < MAX_PLAN_SPEED_MPS / 1.4
    assert np.max(day.last_time_s - day.first_time_s) < MAX_PLAN_DURATION_S / 12


def test_readme_12241_is_the_day_without_its_midnight_flight(day):
    """The README's 12,241 steps: flight 854 ends 00:01:15 next day, a time-of-day reading loses it."""
    late = np.flatnonzero(day.last_time_s >= 1273190400.0)  # 2010-05-07T00:00Z
    assert list(day.flight_id[late]) == ["854"]
    rest = day.select(day.flight_id != "854")
    assert int(active_counts(rest)[1].sum()) == 12241
    assert int(active_counts(rest)[1].max()) == 75


def test_activity_convention_first_inclusive_last_exclusive():
    plans = FlightPlans(
        flight_id=np.array(["a", "b"]), callsign=np.array(["", ""]), aircraft_type=np.array(["", ""]),
        offsets=np.array([0, 2, 4]), lat_deg=np.zeros(4), lon_deg=np.zeros(4), altitude_m=np.zeros(4),
        time_s=np.array([240.0, 720.0, 300.0, 1000.0]),
    )
    grid, count = active_counts(plans, step_s=240.0)
    # a: active at 240, 480 (not 720); b: at 480, 720, 960
    assert list(grid) == [240.0, 480.0, 720.0, 960.0, 1200.0]
    assert list(count) == [1, 2, 1, 1, 0]


def test_repeated_times_are_merged_and_short_flights_dropped(tmp_path, m1_lines):
    lines = list(m1_lines[:4])
    lines[0] = "3\tNflights"
    # flight on line 2: second point gets the first point's time (kept: the first)
    first_time = lines[1].split("\t")[2].split(",")[3]
    lines[1] = edit_point(lines[1], 2, 3, first_time)
    # flight on line 4: a 2-point flight whose points share a time -> 1 point -> dropped
    cells = lines[3].split("\t")
    twin = ",".join(["40.0", "10.0", "380", cells[2].split(",")[3], "0"])
    lines[3] = f"{cells[0]}\t2\t{cells[2]}\t{twin}\t"
    plans = read_elsa_m1(write_copy(tmp_path, lines))
    assert plans.n_flights == 2
    assert plans.dropped == {"repeated_time_points": 2, "too_few_points": 1}
    assert plans.points_per_flight[0] == 6  # 7 points, one merged
    ref = read_elsa_m1(write_copy(tmp_path, ["1\tNflights", m1_lines[1]], "ref.dat"))
    assert plans.lat_deg[1] == ref.lat_deg[2]  # the merged point is gone, the first kept


# breakage -> (point, part of the point, new text) for edit_point
POINT_EDITS = {
    "lat_abc": (3, 0, "abc"),
    "lon_empty": (2, 1, ""),
    "fl_abc": (1, 2, "FL380"),
    "bad_date": (3, 3, "2010-13-06 5:1:57:0"),
    "bad_clock": (3, 3, "2010-05-06 25:1:57:0"),
    "backwards": (3, 3, "2010-05-06 0:0:1:0"),
    "lat_range": (3, 0, "91.5"),
    "lon_range": (3, 1, "-180.5"),
    "commas": (2, 4, "1,2"),
}


@pytest.mark.parametrize(
    "breakage, line, field, point, words",
    [
        ("truncated", 17, "n_points", None, "truncated"),
        ("lat_abc", 17, "lat", 3, "'abc' is not a number"),
        ("lon_empty", 17, "lon", 2, "is not a number"),
        ("fl_abc", 17, "flight_level", 1, "not a number"),
        ("bad_date", 17, "time", 3, "not a date"),
        ("bad_clock", 17, "time", 3, "not a time"),
        ("backwards", 17, "time", 3, "backwards"),
        ("lat_range", 17, "lat", 3, "outside [-90, 90]"),
        ("lon_range", 17, "lon", 3, "outside [-180, 180]"),
        ("commas", 17, "point", 2, "does not have the 5 parts"),
        ("header", 1, "n_flights", None, "1669 flights, the file has 1668"),
        ("n_points", 17, "n_points", None, "not a whole number"),
    ],
)
def test_broken_copies_name_file_line_and_field(tmp_path, m1_lines, breakage, line, field, point, words):
    lines = list(m1_lines)
    i = line - 1
    if breakage in POINT_EDITS:
        lines[i] = edit_point(lines[i], *POINT_EDITS[breakage])
    elif breakage == "truncated":
        lines[i] = "\t".join(lines[i].rstrip("\t").split("\t")[:-2])
    elif breakage == "header":
        lines[0] = "1669\tNflights"
    elif breakage == "n_points":
        cells = lines[i].split("\t")
        cells[1] = "seven"
        lines[i] = "\t".join(cells)
    path = write_copy(tmp_path, lines)
    with pytest.raises(DataFormatError) as caught:
        read_elsa_m1(path)
    err = caught.value
    assert (err.path, err.line, err.field, err.point) == (path, line, field, point)
    text = str(err)
    assert text.startswith(f"M1_broken.dat:{line}: field {field!r}")
    assert words in text
    if point is not None:
        assert f"of point {point}:" in text


def test_error_reads_like_the_spec_and_pickles(tmp_path):
    err = DataFormatError(tmp_path / "M1_example.dat", 17, "lat", "'abc' is not a number", point=3)
    assert str(err) == "M1_example.dat:17: field 'lat' of point 3: 'abc' is not a number"
    assert isinstance(err, ValueError)
    again = pickle.loads(pickle.dumps(err))
    assert str(again) == str(err) and again.point == 3
    assert str(DataFormatError("x.so6", 4, None, "19 columns")) == "x.so6:4: 19 columns"
    container = DataFormatError(tmp_path / "x.so6.7z", None, None, "damaged archive")
    assert str(container) == "x.so6.7z: damaged archive" and container.line is None
    assert str(pickle.loads(pickle.dumps(container))) == str(container)


def test_windows_line_ends_and_an_empty_day(tmp_path, m1_lines):
    crlf = tmp_path / "crlf.dat"
    crlf.write_bytes(("1\tNflights\r\n" + m1_lines[1] + "\r\n").encode())
    assert read_elsa_m1(crlf).points_per_flight.tolist() == [7]
    with pytest.raises(DataFormatError, match="no flights with points"):
        read_elsa_m1(write_copy(tmp_path, ["0\tNflights", ""]))
