"""Scenario sets: seeded departure shifts of ±30 min, split by disjoint seed ranges."""

import numpy as np
import pytest
from scipy import stats

from torchrl_atc.data import SPLITS, ScenarioSet, entry_shifts, load_source, split_seeds


@pytest.fixture(scope="module")
def day(data_dir):
    return load_source("elsa", data_dir)


def test_split_sizes_and_seed_bases():
    assert {s: len(split_seeds(s)) for s in SPLITS} == {"train": 1000, "validation": 100, "test": 30}
    assert split_seeds("train")[0] == 0 and split_seeds("validation")[0] == 100_000 and split_seeds("test")[0] == 200_000
    assert split_seeds("test").dtype == np.int64
    with pytest.raises(ValueError, match="unknown split"):
        split_seeds("dev")


def test_splits_are_disjoint():
    seeds = [set(split_seeds(s).tolist()) for s in SPLITS]
    assert sum(map(len, seeds)) == len(set().union(*seeds))


def test_same_seed_gives_bit_identical_shifts():
    a, b = entry_shifts(1668, 7), entry_shifts(1668, np.int64(7))
    assert a.dtype == np.float64 and a.shape == (1668,)
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, entry_shifts(1668, 8))


def test_shifts_are_pinned_across_machines():
    """PCG64 + uniform are specified bit for bit; these are the numbers every machine must draw."""
    np.testing.assert_allclose(entry_shifts(3, 0), [493.06207436, -828.76783045, -1652.49531383], rtol=0, atol=1e-7)
    np.testing.assert_allclose(entry_shifts(2, 200_000), [1612.33245235, -1239.35618444], rtol=0, atol=1e-7)


def test_bounds_and_uniformity(day):
    shifts = np.concatenate([entry_shifts(day.n_flights, s) for s in split_seeds("test")])
    assert shifts.min() >= -1800.0 and shifts.max() < 1800.0
    assert shifts.min() < -1790 and shifts.max() > 1790
    assert stats.kstest(shifts, stats.uniform(loc=-1800, scale=3600).cdf).pvalue > 1e-3
    assert abs(shifts.mean()) < 4 * 3600 / np.sqrt(12 * len(shifts))
    narrow = entry_shifts(1000, 3, max_shift_s=60.0)
    assert np.abs(narrow).max() <= 60.0


def test_scenario_set(day):
    test = ScenarioSet.of_split(day, "test")
    assert len(test) == 30 and test.split == "test"
    np.testing.assert_array_equal(test.shifts(4), entry_shifts(day.n_flights, 200_004))
    batch = test.shifts_batch([0, 4, 29])
    assert batch.shape == (3, day.n_flights) and batch.dtype == np.float64
    np.testing.assert_array_equal(batch[1], test.shifts(4))
    assert ScenarioSet(day, "custom", np.array([5, 6])).shifts_batch(np.arange(2)).shape == (2, day.n_flights)
