"""The simulator on the paper's real day: conservation, reproducibility, look-ahead, totals."""

import copy

import numpy as np
import pytest

from torchrl_atc.data import ScenarioSet, load_source
from torchrl_atc.keys import KEEP, SPEED_UP
from torchrl_atc.sim import SimConfig, Simulator
from torchrl_atc.sim.rollout import rollout


@pytest.fixture(scope="module")
def elsa():
    return load_source("elsa")


def test_reference_day_on_schedule_matches_measured_conflicts(elsa):
    # Measured with 30 s checks on the ELSA day flown on schedule: 210 aircraft-steps in
    # conflict with the vertical rule, 3,231 without. Our test is exact between samples,
    # so it finds a few more horizontal-only ones; the active count is 12,241.
    vertical = rollout(Simulator(elsa), np.zeros((1, elsa.n_flights)))
    horizontal = rollout(Simulator(elsa, SimConfig(vertical_rule=False)), np.zeros((1, elsa.n_flights)))
    assert vertical.left == elsa.n_flights == 1668 and vertical.truncated == 0
    assert abs(vertical.aircraft_steps - 12_241) <= 10
    assert 180 <= vertical.conflict_aircraft_steps <= 240
    assert 3_100 <= horizontal.conflict_aircraft_steps <= 3_600
    assert horizontal.aircraft_steps == vertical.aircraft_steps
    assert vertical.reward_terms["delay"] == pytest.approx(0.0, abs=1e-6)  # on schedule, unshifted


def test_aircraft_are_conserved_and_rollouts_reproduce(elsa):
    shifts = ScenarioSet.of_split(elsa, "train").shifts_batch(np.arange(3))
    runs = []
    for _ in range(2):
        sim = Simulator(elsa)
        rng = np.random.default_rng(7)
        r = sim.reset(shifts)
        trace = []
        while not (r.done | r.truncated).all():
            assert ((r.waiting + r.active + r.left) == elsa.n_flights).all()
            assert len(r.observation.ids) == r.active.sum()
            r = sim.step(rng.integers(0, 3, len(r.observation.ids)))
            trace.append((r.observation.ids, r.observation.local, r.observation.neighbours, r.transition.terms))
        assert r.done.all() and (r.left == elsa.n_flights).all()
        runs.append(trace)
    assert len(runs[0]) == len(runs[1])
    for a, b in zip(*runs):
        for x, y in zip(a, b):
            assert np.array_equal(x, y)  # bit for bit


@pytest.mark.parametrize("vertical_rule", [True, False])
def test_lookahead_agrees_with_stepping(elsa, vertical_rule):
    sim = Simulator(elsa, SimConfig(vertical_rule=vertical_rule, congestion_threshold=20))
    shifts = ScenarioSet.of_split(elsa, "validation").shifts_batch(np.arange(2))
    rng = np.random.default_rng(3)
    r = sim.reset(shifts)
    for _ in range(150):  # the busy afternoon
        r = sim.step(rng.integers(0, 3, len(r.observation.ids)))
    ahead = sim.lookahead()
    obs = r.observation
    n = len(obs.ids)
    changed = 0
    for x in range(n):
        for a in (0, 2):
            trial = copy.deepcopy(sim)
            actions = np.full(n, KEEP)
            actions[x] = a
            tr = trial.step(actions).transition
            total = tr.reward[obs.scenario == obs.scenario[x]].sum()
            assert ahead[x, a] == pytest.approx(total, abs=1e-6), (x, a)
            changed += abs(ahead[x, a] - ahead[x, KEEP]) > 50  # a conflict or congestion flag flipped
    keep = copy.deepcopy(sim).step(np.full(n, KEEP)).transition
    per_scenario = np.bincount(obs.scenario, keep.reward, 2)
    assert ahead[:, KEEP] == pytest.approx(per_scenario[obs.scenario])
    assert changed > 0  # the test saw deviations that change other aircraft's terms


def _trace(sim, result, steps, scenario):
    """(local obs, reward) of one scenario's agents over ``steps`` keep-steps."""
    out = []
    for _ in range(steps):
        result = sim.step(np.full(len(result.observation.ids), KEEP))
        obs, tr = result.observation, result.transition
        tr_sc = sim.scenario_of[tr.ids] == scenario
        out.append((obs.local[obs.scenario == scenario], tr.reward[tr_sc]))
    return out, result


def test_partial_reset_restarts_one_scenario_and_leaves_the_others(elsa):
    shifts = ScenarioSet.of_split(elsa, "test").shifts_batch(np.arange(3))
    sim = Simulator(elsa)
    r = sim.reset(shifts[:2])
    before, r = _trace(sim, r, 100, 0)
    r = sim.reset(shifts[2:3], scenarios=[1])
    assert r.steps.tolist() == [100, 0] and r.left[1] == 0 and r.transition is None
    assert r.waiting[1] + r.active[1] == elsa.n_flights
    after0, _ = _trace(sim, r, 50, 0)
    # restart scenario 1 once more (a boolean mask this time) and follow it
    after1, _ = _trace(sim, sim.reset(shifts[2:3], scenarios=np.array([False, True])), 50, 1)

    alone = Simulator(elsa)
    ref0, _ = _trace(alone, alone.reset(shifts[:1]), 150, 0)
    ref2, _ = _trace(alone, alone.reset(shifts[2:3]), 50, 0)
    for got, ref in zip(before + after0, ref0):
        np.testing.assert_allclose(got[0], ref[0], rtol=1e-6)
        np.testing.assert_allclose(got[1], ref[1], rtol=1e-9)
    for got, ref in zip(after1, ref2):
        np.testing.assert_allclose(got[0], ref[0], rtol=1e-6)
        np.testing.assert_allclose(got[1], ref[1], rtol=1e-9)


def test_a_fork_flies_on_exactly_as_the_original_and_leaves_it_alone(elsa):
    sim = Simulator(elsa)
    shifts = ScenarioSet.of_split(elsa, "test").shifts_batch(np.arange(3))
    r = sim.reset(shifts)
    for _ in range(100):
        r = sim.step(np.full(len(r.observation.ids), SPEED_UP))
    copy = sim.fork(np.array([2, 0, 2]))
    copy.observing = True
    state = sim.offset_mps.copy(), sim.dist_m.copy(), sim.time_s.copy()
    forked = [copy.step(np.full(len(copy.active_ids), KEEP)) for _ in range(20)]
    assert np.array_equal(sim.offset_mps, state[0]) and np.array_equal(sim.dist_m, state[1])
    for k in range(20):
        r = sim.step(np.full(len(r.observation.ids), KEEP))
        f = forked[k]
        assert np.array_equal(f.time_s, r.time_s[[2, 0, 2]])
        for row, original in ((0, 2), (1, 0), (2, 2)):
            mine = r.transition.ids // elsa.n_flights == original
            theirs = f.transition.ids // elsa.n_flights == row
            assert np.array_equal(f.transition.reward[theirs], r.transition.reward[mine])
            assert np.array_equal(f.observation.local[f.observation.scenario == row],
                                  r.observation.local[r.observation.scenario == original])



def test_an_aircraft_flies_the_same_whatever_else_is_flown_with_it(elsa):
    # fly() walks each route on its own: an aircraft's trajectory (a step's, or the prediction's
    # 20 min) is the same to the bit alone as among everyone airborne. On schedule, route
    # points fall on sample instants: only an aircraft at its route's end may leave (a walk
    # that ended exactly there, or within the exit test's microsecond, once declared aircraft
    # gone mid-route)
    from torchrl_atc.sim.kinematics import _PER_AIRCRAFT, fly

    sim = Simulator(elsa)
    r = sim.reset(np.zeros((1, elsa.n_flights)))
    rng = np.random.default_rng(5)
    while not (r.done | r.truncated).all():
        ids = sim.active_ids
        args = (sim.routes, sim.flight_of[ids], sim.dist_m[ids], sim.seg[ids], sim.offset_mps[ids], sim.entry_s[ids],
                sim._t0(ids))
        for horizon_s, substeps in ((60.0, 2), (240.0, 8), (1200.0, 20)):
            together = fly(*args, horizon_s, substeps)
            gone = together.left
            ends = sim.routes.total_dist_m[sim.flight_of[ids][gone]]
            assert np.abs(together.dist_m[gone] - ends).max(initial=0.0) < 1e-3  # at its end, within a microsecond's flight
            if sim.steps[0] % 20 == 0 and len(ids):
                k = rng.integers(len(ids))
                alone = fly(*(a[k:k + 1] if isinstance(a, np.ndarray) else a for a in args), horizon_s, substeps)
                for name in _PER_AIRCRAFT:
                    assert np.array_equal(getattr(alone, name), getattr(together, name)[k:k + 1]), (sim.steps, name)
        r = sim.step(np.full(len(ids), KEEP))


@pytest.mark.parametrize("vertical_rule", [True, False])
def test_pruned_prediction_equals_the_exhaustive_measurement(elsa, vertical_rule):
    # 16 scenarios at once up to the morning peak, random speed changes (agents at the edges of
    # their band among them): whatever pairs and chunks the bounds skip (what that saves is
    # bench sim's figure, not this test's), every predicted feature comes out the same to the
    # bit as measuring every pair of a scenario in every interval; the observation reports it
    from torchrl_atc.keys import LOCAL_FEATURES
    from torchrl_atc.sim.prediction import predict

    shifts = ScenarioSet.of_split(elsa, "test").shifts_batch(np.arange(16))
    sim, rng = Simulator(elsa, SimConfig(vertical_rule=vertical_rule)), np.random.default_rng(3)
    r = sim.reset(shifts)
    columns = [LOCAL_FEATURES.index(f"predicted_{name}") for name in ("miss_m", "miss_s", "miss_faster_m", "miss_slower_m")]
    close = at_edge = 0
    for step in range(70):
        if step % 10 == 9:
            pruned, full = predict(sim, 5, 4), predict(sim, 5, 4, exhaustive=True)
            for name, column in zip(("miss_m", "miss_s", "miss_faster_m", "miss_slower_m"), columns):
                assert np.array_equal(getattr(pruned, name), getattr(full, name)), (step, name)
                assert np.array_equal(getattr(pruned, name).astype(np.float32), r.observation.local[:, column])
            close += int((full.miss_m < 50_000.0).sum())
            at_edge += int((np.abs(sim.offset_mps[sim.active_ids]) == sim.config.max_speed_offset_mps).sum())
        r = sim.step(rng.integers(0, 3, len(r.observation.ids)))
    assert close > 50 and at_edge > 0  # passes within the cap to get right, and agents whose faster or slower is its keep
