"""The simulator reproduces, bit for bit, whole scenarios recorded from main's code before it
was rewritten for speed (issue 14): observations, rewards, terms, events, conflicts, done
flags, the look-ahead, the kinematics and the planner (tests/sim_reference.py says what is
flown and how the reference was recorded)."""

import numpy as np
import pytest

from sim_reference import REFERENCE, RUNS, fly


@pytest.mark.parametrize("run", RUNS)
def test_scenarios_reproduce_the_recorded_reference(run):
    reference = np.load(REFERENCE)
    got = fly(run)
    prefix = f"{run}.field."
    expected = {k[len(prefix):]: str(reference[k]) for k in reference.files if k.startswith(prefix)}
    assert sorted(got.fields) == sorted(expected)
    changed = sorted(name for name, h in got.fields.items() if h.hexdigest() != expected[name])
    steps = reference[f"{run}.steps"]
    first = next((k for k, (a, b) in enumerate(zip(got.steps, steps.tolist())) if a != b), None)
    assert len(got.steps) == len(steps), f"{len(got.steps)} steps flown, {len(steps)} recorded"
    assert not changed, f"fields {changed} differ, first at step {first}"
