"""The simulator reproduces whole scenarios recorded from main's code before it was rewritten
for speed (issue 14): observations, rewards, terms, events, conflicts, done flags, the
look-ahead, the kinematics and the planner; exact values bit for bit, the other floating-point
ones column by column to a few float32 ulps (tests/sim_reference.py says what is flown, how it
is compared and why)."""

import numpy as np
import pytest

from sim_reference import REFERENCE, RUNS, _Digests, differences, fly


@pytest.mark.parametrize("run", RUNS)
def test_scenarios_reproduce_the_recorded_reference(run):
    assert not differences(run, fly(run), np.load(REFERENCE))


def test_the_comparison_passes_ulps_and_catches_one_value_moved_a_little():
    # a day of local features as the reference flies them, in mixed units (metres beside
    # radians beside sines), and a clock: the same with a few values a float32 ulp off (another
    # CPU) passes; one value moved a little in any column, a flipped sign, a NaN for an inf, or
    # the clock a step off once does not
    rng = np.random.default_rng(0)
    scales = np.array([1e5, 0.8, 1.0, 1.0, 200.0, 1e4], dtype=np.float32)
    steps = [(rng.uniform(-1, 1, (34, 6)) * scales).astype(np.float32) for _ in range(340)]
    steps[50][3, 4] = np.inf

    def digests(perturb=lambda k, a: a, clock_off=None):
        d = _Digests()
        for k, step in enumerate(steps):
            d.add("observation.local", perturb(k, step.copy()))
            d.add("time_s", np.array([1.5e9 + 240.0 * (k + (k == clock_off))]))
            d.end_step()
        return d

    recorded = digests()
    reference = Npz({"run.steps": np.array(recorded.steps, dtype=np.uint64)}
                    | {f"run.field.{n}": np.array(h.hexdigest()) for n, h in recorded.fields.items()}
                    | {f"run.sums.{n}": v for n, v in recorded.sums.items()})

    def ulps(k, a):
        if k % 20 == 7:
            a[k % 34, :] = np.nextafter(a[k % 34, :], np.float32(np.inf))
        return a

    def changed(value):
        def perturb(k, a):
            if k == 200:
                a[10, value[0]] = value[1](a[10, value[0]])
            return a
        return perturb

    assert differences("run", digests(ulps), reference) == []
    for column, change in [(0, lambda v: v + 1.0), (1, lambda v: v + 1e-4), (2, lambda v: -v), (5, lambda v: v + 0.5)]:
        found = differences("run", digests(changed((column, change))), reference)
        assert len(found) == 1 and found[0].startswith(f"observation.local[..., {column}]: sums moved"), (column, found)
    found = differences("run", digests(lambda k, a: (a.__setitem__((3, 4), np.nan) if k == 50 else None) or a), reference)
    assert len(found) == 1 and "observation.local" in found[0] and "first at step 50" in found[0], found
    found = differences("run", digests(clock_off=120), reference)
    assert len(found) == 1 and "time_s" in found[0] and "first at step 120" in found[0], found


class Npz(dict):
    """A dict that answers ``.files`` like the ``np.load`` of a reference."""

    files = property(lambda self: list(self))
