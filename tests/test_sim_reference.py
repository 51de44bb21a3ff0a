"""The simulator reproduces whole scenarios recorded from main's code before it was rewritten
for speed (issue 14): observations, rewards, terms, events, conflicts, done flags, the
look-ahead, the kinematics and the planner; exact values bit for bit, floating-point ones to
a float32 ulp (tests/sim_reference.py says what is flown, how it is compared and why)."""

import numpy as np
import pytest

from sim_reference import REFERENCE, RUNS, _Digests, differences, fly


@pytest.mark.parametrize("run", RUNS)
def test_scenarios_reproduce_the_recorded_reference(run):
    assert not differences(run, fly(run), np.load(REFERENCE))


def test_the_comparison_passes_ulps_and_catches_one_value_moved_by_metres():
    # a day of neighbour features as the reference flies them, then the same with a few values
    # a float32 ulp off (another CPU), and with one value 5 m off (a change of the code)
    rng = np.random.default_rng(0)
    steps = [rng.uniform(-4e4, 4e4, (34, 5, 9)).astype(np.float32) for _ in range(340)]

    def digests(perturb=None):
        d = _Digests()
        for k, step in enumerate(steps):
            d.add("observation.neighbours", perturb(k, step.copy()) if perturb else step)
            d.add("observation.ids", np.arange(34))
            d.end_step()
        return d

    reference = {"run.steps": np.array(digests().steps, dtype=np.uint64)}
    recorded = digests()
    reference |= {f"run.field.{n}": np.array(h.hexdigest()) for n, h in recorded.fields.items()}
    reference |= {f"run.sums.{n}": v for n, v in recorded.sums.items()}

    class Npz(dict):
        files = property(lambda self: list(self))

    def ulps(k, a):
        if k % 40 == 7:
            a[3, 2, :4] = np.nextafter(a[3, 2, :4], np.float32(np.inf))
        return a

    def moved(k, a):
        if k == 200:
            a[10, 1, 3] += 5.0
        return a

    assert differences("run", digests(ulps), Npz(reference)) == []
    found = differences("run", digests(moved), Npz(reference))
    assert len(found) == 1 and found[0].startswith("observation.neighbours: sums moved"), found
