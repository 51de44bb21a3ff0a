"""Simulator physics against values computed by hand (synthetic routes on great circles)."""

import numpy as np
import pytest

from synthetic import DEG_M, eastbound, northbound, plans
from torchrl_atc.geodesy import haversine_m
from torchrl_atc.keys import EVENTS, KEEP, LOCAL_FEATURES, NEIGHBOUR_FEATURES, REWARD_TERMS, SLOW_DOWN, SPEED_UP
from torchrl_atc.sim import RewardWeights, SimConfig, Simulator

SPEED, OFFSET, HEADING_SIN, HEADING_COS, TO_GO, LATE = (LOCAL_FEATURES.index(n) for n in (
    "speed_mps", "speed_offset_mps", "heading_sin", "heading_cos", "distance_to_go_m", "lateness_s"))
CONGESTION, DELAY, FUEL = (REWARD_TERMS.index(n) for n in ("congestion", "delay", "fuel"))

V = 230.0  # m/s


def run(sim, shifts, policy=lambda obs: np.full(len(obs.ids), KEEP)):
    """Step until every scenario ends; returns the list of results."""
    results = [sim.reset(shifts)]
    while not (results[-1].done | results[-1].truncated).all():
        results.append(sim.step(policy(results[-1].observation)))
    return results


def test_haversine_known_distances():
    # one degree of a great circle on a 6,371 km sphere
    assert haversine_m(0.0, 0.0, 0.0, np.radians(1.0)) == pytest.approx(111_194.93, abs=0.01)
    assert haversine_m(0.0, 0.0, np.pi / 2, 0.0) == pytest.approx(np.pi / 2 * 6_371_000.0)
    # Rome Fiumicino -> Milan Malpensa against the spherical law of cosines
    lat1, lon1, lat2, lon2 = np.radians([41.8003, 12.2389, 45.6306, 8.7281])
    cosines = 6_371_000.0 * np.arccos(np.sin(lat1) * np.sin(lat2) + np.cos(lat1) * np.cos(lat2) * np.cos(lon2 - lon1))
    assert haversine_m(lat1, lon1, lat2, lon2) == pytest.approx(cosines, abs=0.01)
    assert cosines == pytest.approx(510_800, abs=100)  # about 511 km


def test_flight_on_schedule_arrives_on_time_and_never_late():
    # 300 km at 230 m/s: leaves 1304.35 s after entering, i.e. during step 6 (1200..1440 s)
    sim = Simulator(plans([eastbound(0.0, 5.0, 300.0, V, 0.0)]))
    res = run(sim, np.zeros((1, 1)))
    assert len(res) == 7 and res[-1].done.all()
    assert res[-1].transition.left.all()
    for r in res[1:]:
        assert r.transition.delay_km == pytest.approx(0.0, abs=1e-9)
        assert r.transition.mean_speed_mps == pytest.approx(V, abs=1e-6)
        assert r.transition.terms[:, FUEL] == pytest.approx(0.0, abs=1e-12)  # v == v0
    # distance to go after 2 steps: 300 km - 2*240 s*230 m/s
    sim.reset(np.zeros((1, 1)))
    sim.step(np.array([KEEP]))
    r = sim.step(np.array([KEEP]))
    assert r.observation.local[0, TO_GO] == pytest.approx(300_000 - 480 * V, abs=0.5)
    assert r.observation.local[0, LATE] == pytest.approx(0.0, abs=1e-3)


def test_speed_offset_persists_and_is_bounded():
    cfg = SimConfig()
    sim = Simulator(plans([eastbound(0.0, 0.0, 2000.0, V, 0.0)]), cfg)
    r = sim.reset(np.zeros((1, 1)))
    speeds = []
    for _ in range(6):
        r = sim.step(np.array([SPEED_UP]))
        speeds.append(r.observation.local[0, SPEED])
    expected = [V + min(k * cfg.speed_step_mps, cfg.max_speed_offset_mps) for k in range(1, 7)]
    assert speeds == pytest.approx(expected, abs=1e-4)
    r = sim.step(np.array([KEEP]))  # the offset persists
    assert r.observation.local[0, SPEED] == pytest.approx(V + cfg.max_speed_offset_mps, abs=1e-4)
    for _ in range(12):
        r = sim.step(np.array([SLOW_DOWN]))
    assert r.observation.local[0, SPEED] == pytest.approx(V - cfg.max_speed_offset_mps, abs=1e-4)
    # flown distance after 1 + 6 + 1 + 12 = 20 steps: integrate the offsets by hand
    offsets = [5, 10, 15, 20, 20, 20, 20] + [15, 10, 5, 0, -5, -10, -15, -20, -20, -20, -20, -20]
    flown = sum((V + o) * 240.0 for o in offsets)
    assert r.observation.local[0, TO_GO] == pytest.approx(2_000_000 - flown, abs=1.0)


def _crossing(miss_m: float, fl_b: float = 350.0):
    """Eastbound A and northbound B cross (0°, 0°); their closest approach is ``miss_m`` at
    T0 + 375 s, between the 30 s samples at 360 s and 390 s."""
    mid = 375.0
    lag = miss_m * np.sqrt(2.0) / V  # pass times of the crossing differ by this
    ta, tb = mid - lag / 2, mid + lag / 2
    a = eastbound(0.0, -ta * V / DEG_M, 400.0, V, 0.0)
    b = northbound(0.0, -tb * V / DEG_M, 400.0, V, 0.0, fl=fl_b)
    return plans([a, b])


@pytest.mark.parametrize("miss_m, conflict", [(9_000.0, True), (10_500.0, False)])
def test_conflict_between_samples_is_detected(miss_m, conflict):
    # With a 9 km miss the pair is inside 10 km only for 26.8 s around 375 s, so the 30 s
    # samples (360 s, 390 s: 10.1 km apart) and both step instants (240 s, 480 s) miss it.
    sim = Simulator(_crossing(miss_m))
    sim.reset(np.zeros((1, 2)))
    r = sim.step(np.array([KEEP, KEEP]))  # 0..240 s: far apart
    assert not r.transition.conflict.any()
    r = sim.step(np.array([KEEP, KEEP]))  # 240..480 s
    assert r.transition.conflict.tolist() == [conflict, conflict]
    assert r.conflict_pairs.tolist() == [int(conflict)]
    if conflict:
        assert r.transition.terms[:, 0].tolist() == [-1000.0, -1000.0]
    # both aircraft are well separated at the step instants
    assert r.observation.neighbours[0, 0, 0] > 10_000.0


def test_vertical_rule():
    crossing_1000ft = _crossing(0.0, fl_b=360.0)
    sim = Simulator(crossing_1000ft)
    res = run(sim, np.zeros((1, 2)))
    assert not any(r.transition.conflict.any() for r in res[1:])
    sim = Simulator(crossing_1000ft, SimConfig(vertical_rule=False))
    res = run(sim, np.zeros((1, 2)))
    assert sum(int(r.transition.conflict.any()) for r in res[1:]) == 1
    sim = Simulator(_crossing(0.0, fl_b=359.0))  # 900 ft apart: a conflict
    res = run(sim, np.zeros((1, 2)))
    assert sum(int(r.transition.conflict.any()) for r in res[1:]) == 1


def test_late_entry_delay_and_fuel_terms():
    # shifted 10 min late: at the end of its first step it has flown 240 s - 0 of schedule...
    cfg = SimConfig().with_reward("medium")
    sim = Simulator(plans([eastbound(0.0, 0.0, 500.0, V, 0.0)]), cfg)
    sim.reset(np.array([[600.0]]))  # enters at T0 + 600 s, the clock starts at T0 + 480 s
    r = sim.step(np.array([], dtype=np.int64))  # nobody is airborne yet at 480 s
    assert r.transition.ids.size == 0 and r.active.tolist() == [1]
    # at 720 s it has flown 120 s, the schedule 720 s: 600 s * 230 m/s = 138 km behind
    r = sim.step(np.array([SPEED_UP]))
    assert r.transition.delay_km[0] == pytest.approx(600 * V / 1000 - 240 * 5.0 / 1000, abs=1e-6)
    assert r.transition.terms[0, DELAY] == pytest.approx(-1.0 * r.transition.delay_km[0])
    # mean speed 235 m/s against v0 = 230 m/s: the event is 5², the fuel term -0.01 * 5² (medium)
    assert r.transition.events[0, EVENTS.index("fuel_mps2")] == pytest.approx(25.0, abs=1e-4)
    assert r.transition.terms[0, FUEL] == pytest.approx(-0.01 * 25.0, abs=1e-6)
    assert r.transition.reward[0] == pytest.approx(r.transition.terms[0].sum())
    assert r.observation.local[0, LATE] == pytest.approx(600.0 - 240 * 5.0 / V, abs=1e-3)


def test_fuel_centre_schedule_or_route_mean():
    # 240 s at 200 m/s then 240 s at 260 m/s along the equator: v0 (route mean) = 230 m/s
    km1, km2 = 48.0, 62.4
    route = [(0.0, 0.0, 350.0, 0.0), (0.0, km1 * 1000 / DEG_M, 350.0, 240.0), (0.0, (km1 + km2) * 1000 / DEG_M, 350.0, 480.0)]
    for centre, expected in (("schedule", [0.0, 0.0]), ("mean", [-0.01 * 30.0**2] * 2)):
        cfg = SimConfig(reward=RewardWeights(fuel_centre=centre))
        res = run(Simulator(plans([route]), cfg), np.zeros((1, 1)))
        fuel = [r.transition.terms[0, FUEL] for r in res[1:]]
        assert fuel == pytest.approx(expected, abs=1e-6), centre
    with pytest.raises(ValueError, match="fuel_centre"):
        RewardWeights(fuel_centre="median")


def test_congestion_counts_others_within_radius():
    # four parallel northbound flights 110 km apart: within 300 km the inner two see 3
    # others and the outer two see 2 (the farthest is 330 km away)
    flights = [northbound(lon, 0.0, 1000.0, V, 0.0) for lon in np.arange(4) * 110_000 / DEG_M]
    cfg = SimConfig(congestion_threshold=2)
    sim = Simulator(plans(flights), cfg)
    sim.reset(np.zeros((1, 4)))
    r = sim.step(np.full(4, KEEP))
    assert r.transition.congested.tolist() == [False, True, True, False]
    assert r.transition.terms[:, CONGESTION].tolist() == [0.0, -100.0, -100.0, 0.0]


def test_neighbour_features_by_hand():
    # A northbound at lon 0, B northbound 50 km east and 1000 ft higher, same speed
    flights = [northbound(0.0, 0.0, 1000.0, V, 0.0), northbound(50_000 / DEG_M, 0.0, 1000.0, V, 0.0, fl=360.0)]
    sim = Simulator(plans(flights))
    r = sim.reset(np.zeros((1, 2)))
    nb = {name: r.observation.neighbours[..., i] for i, name in enumerate(NEIGHBOUR_FEATURES)}
    assert nb["distance_m"][:, 0].tolist() == pytest.approx([50_000.0, 50_000.0], abs=0.5)
    assert nb["range_rate_mps"][:, 0].tolist() == pytest.approx([0.0, 0.0], abs=1e-3)
    assert nb["altitude_diff_m"][:, 0].tolist() == pytest.approx([304.8, -304.8], abs=0.5)
    # the other neighbour slots are empty: at the radius, not closing, same level
    assert (nb["distance_m"][:, 1:] == 1_000_000.0).all()
    assert (nb["range_rate_mps"][:, 1:] == 0).all() and (nb["altitude_diff_m"][:, 1:] == 0).all()
    assert (nb["closest_approach_m"][:, 1:] == 1_000_000.0).all() and (nb["closest_approach_s"][:, 1:] == 0).all()
    heading = r.observation.local[0, [HEADING_SIN, HEADING_COS]]
    assert heading.tolist() == pytest.approx([0.0, 1.0], abs=1e-6)  # heading north
    # B is abeam, to A's right (A to B's left), and neither closes on the other
    assert nb["along_m"][:, 0].tolist() == pytest.approx([0.0, 0.0], abs=1.0)
    assert nb["across_m"][:, 0].tolist() == pytest.approx([50_000.0, -50_000.0], abs=1.0)
    assert nb["closest_approach_s"][:, 0].tolist() == [0.0, 0.0]
    assert nb["closest_approach_m"][:, 0].tolist() == pytest.approx([50_000.0, 50_000.0], abs=1.0)


def test_closest_approach_by_hand():
    # A northbound from the equator; B 100 km north flying south at the same speed (head-on,
    # they meet after 100 km / 2V); C 50 km east of A flying west (crossing A's track)
    south = [(lat, lon, fl, t) for (lat, lon, fl, _), t in zip(northbound(0.0, 0.0, 1000.0, V, 0.0)[::-1],
                                                                 (0.0, 1_000_000.0 / V))]
    head_on = [(lat - (900_000 / DEG_M), lon, fl, t) for lat, lon, fl, t in south]
    west = [(0.0, 50_000 / DEG_M, 340.0, 0.0), (0.0, -950_000 / DEG_M, 340.0, 1_000_000.0 / V)]
    sim = Simulator(plans([northbound(0.0, 0.0, 1000.0, V, 0.0), head_on, west]), SimConfig(n_neighbours=2))
    r = sim.reset(np.zeros((1, 3)))
    nb = {name: r.observation.neighbours[..., i] for i, name in enumerate(NEIGHBOUR_FEATURES)}
    assert nb["distance_m"][0].tolist() == pytest.approx([50_000.0, 100_000.0], rel=1e-4)  # C, then B
    # C: relative velocity (−V east, −V north) from (50 km east, 0): closest after 25 km / V, 35.4 km apart
    assert nb["along_m"][0, 0] == pytest.approx(0.0, abs=1.0) and nb["across_m"][0, 0] == pytest.approx(50_000.0, rel=1e-4)
    assert nb["closest_approach_s"][0, 0] == pytest.approx(25_000.0 / V, rel=1e-3)
    assert nb["closest_approach_m"][0, 0] == pytest.approx(25_000.0 * np.sqrt(2.0), rel=1e-3)
    # faster, A is farther up its track when C crosses it, so they pass farther apart; slower, closer
    faster, slower = (nb[f"closest_approach_{w}_m"][0, 0] for w in ("faster", "slower"))
    u, d = V + 5.0, V - 5.0  # own speed a step faster / slower; C's relative velocity is (−V, −u)
    assert faster == pytest.approx(50_000.0 * u / np.hypot(V, u), rel=1e-3)
    assert slower == pytest.approx(50_000.0 * d / np.hypot(V, d), rel=1e-3)
    # B: dead ahead, closing at 2V, would pass through A
    assert nb["along_m"][0, 1] == pytest.approx(100_000.0, rel=1e-4)
    assert nb["range_rate_mps"][0, 1] == pytest.approx(-2 * V, rel=1e-3)
    assert nb["closest_approach_s"][0, 1] == pytest.approx(100_000.0 / (2 * V), rel=1e-3)
    assert nb["closest_approach_m"][0, 1] == pytest.approx(0.0, abs=200.0)  # the sphere curves the straight lines a little


def test_speed_offset_is_observed():
    sim = Simulator(plans([eastbound(0.0, 0.0, 2000.0, V, 0.0)]))
    sim.reset(np.zeros((1, 1)))
    offsets = [sim.step(np.array([a])).observation.local[0, OFFSET] for a in (SPEED_UP, SPEED_UP, SLOW_DOWN, KEEP)]
    assert offsets == pytest.approx([5.0, 10.0, 5.0, 5.0], abs=1e-5)


def test_geohash_grids_count_neighbouring_cells():
    from torchrl_atc.sim.geohash import cell_size_deg, grid_counts

    assert cell_size_deg(3) == (1.40625, 1.40625)
    assert cell_size_deg(4) == (0.17578125, 0.3515625)
    lat = np.array([0.7, 0.7, 0.7 + 1.40625, -0.7, 0.7])
    lon = np.array([0.7, 0.8, 0.7, 0.7 + 1.40625, 0.7])
    sc = np.array([0, 0, 0, 0, 1])  # the last one is alone in its own scenario
    g = grid_counts(lat, lon, sc, (3,))[:, 0]
    assert g[0].tolist() == [[0, 1, 0], [0, 1, 0], [0, 0, 1]]
    assert g[4].sum() == 0


def test_geohash_dense_and_sorted_counts_agree():
    """The dense box of cells (aircraft away from the poles and the antimeridian) and the
    sorted keys (anywhere) count the same: regional traffic, the whole globe, the poles and
    both sides of the antimeridian, several scenarios."""
    from torchrl_atc.sim.geohash import _OFFSETS, _sorted_counts, grid_counts

    rng = np.random.default_rng(3)
    regions = [((40, 55), (-5, 15)), ((-90, 90), (-180, 180)), ((85, 90), (170, 180)), ((-1, 1), (-180, -178)),
               ((-90, -88), (-10, 10))]
    for lat_range, lon_range in regions:
        for n in (1, 2, 40, 300):
            lat, lon = rng.uniform(*lat_range, n), rng.uniform(*lon_range, n)
            lat[: n // 4] = np.round(lat[: n // 4], 1)  # some on cell edges
            sc = np.sort(rng.integers(0, 3, n))
            for precisions in ((3, 4), (1, 6)):
                got = grid_counts(lat, lon, sc, precisions)
                for level, p in enumerate(precisions):
                    n_lat, n_lon = 2 ** (5 * p // 2), 2 ** (5 * p - 5 * p // 2)
                    row = np.floor((lat + 90.0) * (n_lat / 180.0)).astype(np.int64)
                    col = np.floor((lon + 180.0) * (n_lon / 360.0)).astype(np.int64)
                    want = _sorted_counts(row, col, sc, n_lat, n_lon)
                    want[:, 4] -= 1
                    assert (got[:, level].reshape(n, 9) == want).all(), (lat_range, n, p)
    assert len(_OFFSETS) == 9 and grid_counts(np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64), (3, 4)).shape == (0, 2, 3, 3)


def test_horizon_cap_truncates_and_keeps_aircraft():
    sim = Simulator(plans([eastbound(0.0, 0.0, 3000.0, V, 0.0)]), SimConfig(max_steps=3))
    res = run(sim, np.zeros((1, 1)))
    assert len(res) == 4 and res[-1].truncated.all() and not res[-1].done.any()
    assert res[-1].active.tolist() == [1]
    with pytest.raises(RuntimeError, match="reset"):
        sim.step(np.array([KEEP]))


def test_continuous_actions_move_the_speed_by_that_many_steps():
    cfg = SimConfig(continuous_actions=True)
    sim = Simulator(plans([eastbound(0.0, 0.0, 2000.0, V, 0.0)]), cfg)
    sim.reset(np.zeros((1, 1)))
    speeds = [sim.step(np.array([u], dtype=np.float32)).observation.local[0, SPEED] for u in (0.5, 0.5, -0.25, 1.0)]
    # offsets 2.5, 5, 3.75, 8.75 m/s (δ = 5 m/s), then 4 × 0.9 = 3.6 steps stop at the band's 20 m/s
    assert speeds == pytest.approx([V + 2.5, V + 5.0, V + 3.75, V + 8.75], abs=1e-4)
    for _ in range(4):
        r = sim.step(np.array([0.9]))
    assert r.observation.local[0, SPEED] == pytest.approx(V + cfg.max_speed_offset_mps, abs=1e-4)
    assert sim.step(np.array([SLOW_DOWN])).observation.local[0, SPEED] == pytest.approx(V + 15.0, abs=1e-4)  # ints too
    for bad in (1.5, np.nan, -np.inf):
        with pytest.raises(ValueError, match="finite numbers in \\[-1, 1\\]"):
            sim.step(np.array([bad]))
    discrete = Simulator(plans([eastbound(0.0, 0.0, 300.0, V, 0.0)]))
    discrete.reset(np.zeros((1, 1)))
    with pytest.raises(ValueError, match="continuous_actions=True"):  # a float on a discrete simulator
        discrete.step(np.array([0.5]))


def test_continuous_extremes_fly_the_three_actions_bit_for_bit(synthetic_day):
    from torchrl_atc.data import ScenarioSet, load_source

    day = load_source(synthetic_day)
    shifts = ScenarioSet.of_split(day, "test").shifts_batch(np.arange(2))
    discrete, continuous = Simulator(day), Simulator(day, SimConfig(continuous_actions=True))
    a, b = discrete.reset(shifts), continuous.reset(shifts)
    rng = np.random.default_rng(0)
    while not (a.done | a.truncated).all():
        choice = rng.integers(0, 3, len(a.observation.ids))
        a, b = discrete.step(choice), continuous.step((choice - KEEP).astype(np.float32))
        assert np.array_equal(a.observation.local, b.observation.local)
        assert np.array_equal(a.transition.reward, b.transition.reward)


def test_bad_actions_are_refused():
    sim = Simulator(plans([eastbound(0.0, 0.0, 300.0, V, 0.0)]))
    sim.reset(np.zeros((1, 1)))
    with pytest.raises(ValueError, match="one per agent"):
        sim.step(np.array([KEEP, KEEP]))
    with pytest.raises(ValueError, match="0 \\(slow down\\)"):
        sim.step(np.array([3]))


def _predicted(r, row):
    return {n: r.observation.local[row, LOCAL_FEATURES.index(f"predicted_{n}")] for n in
            ("miss_m", "miss_s", "miss_faster_m", "miss_slower_m")}


def test_predicted_closest_pass_includes_inbound_flight_plans():
    # A flies north along lon 0; B, not airborne yet, enters 60 km east of A's track 4 min from
    # now and flies west along the parallel 120 km north of A: both reach the crossing together
    north = northbound(0.0, 0.0, 1000.0, V, 0.0)
    b_lat = 120_000 / DEG_M
    b_start = 120_000 / V - 60_000 / V
    west = [(b_lat, 60_000 / DEG_M, 350.0, b_start), (b_lat, -500_000 / DEG_M, 350.0, b_start + 560_000 / V)]
    sim = Simulator(plans([north, west]))
    r = sim.reset(np.zeros((1, 2)))
    assert r.observation.ids.tolist() == [0]  # B enters at b_start > 0
    miss = _predicted(r, 0)
    assert miss["miss_m"] == pytest.approx(0.0, abs=300.0)  # a predicted hit after 120 km / V
    assert miss["miss_s"] == pytest.approx(120_000 / V, abs=30.0)
    # a speed step either way puts A 5 m/s × 522 s ≈ 2.6 km off the crossing when B gets there,
    # and B, crossing at 90° with the same speed, then passes 2.6 km / √2 away
    for name in ("miss_faster_m", "miss_slower_m"):
        assert miss[name] == pytest.approx(5.0 * 120_000 / V / np.sqrt(2.0), rel=0.05)
    off = Simulator(plans([north, west]), SimConfig(prediction_steps=0)).reset(np.zeros((1, 2)))
    assert _predicted(off, 0)["miss_m"] == 50_000.0  # without the prediction: nothing within reach


def test_predicted_closest_pass_follows_turns_a_straight_line_misses():
    # C flies north 30 km west of A, abeam (a straight extrapolation keeps them 30 km apart),
    # then turns towards A's track and reaches it just when A does, 100 km north
    north = northbound(0.0, 0.0, 1000.0, V, 0.0)
    west = -30_000 / DEG_M
    turn = [(0.0, west, 350.0, 0.0), (60_000 / DEG_M, west, 350.0, 60_000 / V),
            (100_000 / DEG_M, 0.0, 350.0, 100_000 / V), (400_000 / DEG_M, 100_000 / DEG_M, 350.0, 420_000 / V)]
    sim = Simulator(plans([north, turn]), SimConfig(n_neighbours=1))
    r = sim.reset(np.zeros((1, 2)))
    cpa = r.observation.neighbours[0, 0, NEIGHBOUR_FEATURES.index("closest_approach_m")]
    assert cpa == pytest.approx(30_000.0, rel=1e-3)  # the straight line: parallel, 30 km
    miss = _predicted(r, 0)
    assert miss["miss_m"] < 1_000.0 and miss["miss_s"] == pytest.approx(100_000 / V, abs=30.0)


def test_pruned_prediction_keeps_a_pass_a_faster_segment_brings_within_the_cap():
    # A flies its first 10 km at 20 m/s, then 250 m/s: a speed step faster leaves the slow
    # stretch 100 s early and is 25 km further along 20 min later, four times what 5 m/s for
    # 20 min would give. B crosses A's track 220 km north; only A's faster trajectory passes
    # within the 50 km cap, and the bounds must keep it (they did not while they bounded the
    # drift by the speed step alone)
    from torchrl_atc.sim.prediction import predict

    a = [(0.0, 0.0, 350.0, 0.0), (10e3 / DEG_M, 0.0, 350.0, 500.0), (410e3 / DEG_M, 0.0, 350.0, 2100.0)]
    lat = 220e3 / DEG_M
    b = [(lat, -240e3 / DEG_M, 350.0, 0.0), (lat, 300e3 / DEG_M, 350.0, 540e3 / 250.0)]
    sim = Simulator(plans([a, b]))
    observed = _predicted(sim.reset(np.zeros((1, 2))), 0)
    pruned, full = predict(sim, 5, 4), predict(sim, 5, 4, exhaustive=True)
    for name in ("miss_m", "miss_s", "miss_faster_m", "miss_slower_m"):
        assert getattr(pruned, name)[0] == getattr(full, name)[0] == pytest.approx(float(observed[name]), rel=1e-6)
    assert full.miss_m[0] == 50_000.0 and 40_000.0 < full.miss_faster_m[0] < 50_000.0
