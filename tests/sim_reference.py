"""Whole ELSA scenarios flown with seeded random policies, reduced to digests of every array
the simulator returns: the reference that a change of the simulator's code must reproduce
(``tests/test_sim_reference.py``).

Three runs: two test scenarios flown alone (one with the default settings, one with the
horizontal rule alone and the fuel cost centred on the mean speed), and a batch of four
flown together, with one scenario restarted halfway, the look-ahead, the kinematics and
the receding-horizon planner asked for along the way. Each field gets one SHA-256 over its
arrays at every step (dtype, shape and bytes: any changed bit changes it), and each step one
digest over all fields, to name the first step that differs.

Recorded from main's code before the simulator was rewritten for speed (issue 14):
``python tests/sim_reference.py`` writes ``tests/data/sim_reference.npz``. Rerun it only for
a change that is meant to change results, and say so in the commit.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from torchrl_atc.data import ScenarioSet, load_source
from torchrl_atc.sim import SimConfig, Simulator
from torchrl_atc.sim.planning import plan

REFERENCE = Path(__file__).parent / "data" / "sim_reference.npz"
RUNS = ("alone_default", "alone_horizontal", "batch4")

_RESULT = ("steps", "time_s", "waiting", "active", "left", "conflict_pairs", "lost_pairs", "done", "truncated")
_OBSERVATION = ("ids", "scenario", "flight", "local", "neighbours", "grids")
_TRANSITION = ("ids", "reward", "terms", "events", "mean_speed_mps", "left")
_KINEMATIC = ("unit", "altitude_m", "velocity_mps", "speed_mps", "speed_offset_mps")


class _Digests:
    """One SHA-256 per field over all steps, and one short digest per step over all fields."""

    def __init__(self):
        self.fields: dict[str, hashlib._Hash] = {}
        self.steps: list[int] = []
        self._step = hashlib.sha256()

    def add(self, name: str, array: np.ndarray) -> None:
        a = np.ascontiguousarray(array)
        blob = f"{a.dtype.str}{a.shape}".encode() + a.tobytes()
        self.fields.setdefault(name, hashlib.sha256()).update(blob)
        self._step.update(name.encode() + blob)

    def end_step(self) -> None:
        self.steps.append(int.from_bytes(self._step.digest()[:8], "little"))
        self._step = hashlib.sha256()

    def result(self, r) -> None:
        for name in _RESULT:
            self.add(name, getattr(r, name))
        for name in _OBSERVATION:
            self.add(f"observation.{name}", getattr(r.observation, name))
        if r.transition is not None:
            for name in _TRANSITION:
                self.add(f"transition.{name}", getattr(r.transition, name))


def fly(run: str) -> _Digests:
    """Fly one of :data:`RUNS` and return its digests."""
    elsa = load_source("elsa")
    test = ScenarioSet.of_split(elsa, "test")
    config = SimConfig()
    if run == "alone_default":
        shifts = test.shifts_batch([0])
    elif run == "alone_horizontal":
        shifts = test.shifts_batch([1])
        config = SimConfig(vertical_rule=False).with_reward({"fuel_centre": "mean"})
    else:
        shifts = test.shifts_batch([2, 3, 4, 5])
    sim = Simulator(elsa, config)
    rng = np.random.default_rng(14)
    out = _Digests()
    r = sim.reset(shifts)
    out.result(r)
    out.end_step()
    step = 0
    while not (r.done | r.truncated).all():
        actions = rng.integers(0, 3, len(r.observation.ids))
        if run == "batch4":
            if step % 15 == 7:
                out.add("lookahead", sim.lookahead())
            if step % 25 == 3:
                ids, kin = sim.kinematics()
                out.add("kinematics.ids", ids)
                for name in _KINEMATIC:
                    out.add(f"kinematics.{name}", getattr(kin, name))
            if step in (90, 200):
                actions = plan(sim, seed=step)
                out.add("plan", actions)
        r = sim.step(actions)
        out.result(r)
        if run == "batch4" and step == 120:  # restart the second scenario, the others go on
            r = sim.reset(ScenarioSet.of_split(elsa, "validation").shifts_batch([0]), scenarios=np.array([1]))
            out.result(r)
        out.end_step()
        step += 1
    return out


def record(path: Path = REFERENCE) -> None:
    arrays = {}
    for run in RUNS:
        d = fly(run)
        arrays[f"{run}.steps"] = np.array(d.steps, dtype=np.uint64)
        for name, h in d.fields.items():
            arrays[f"{run}.field.{name}"] = np.array(h.hexdigest())
    path.parent.mkdir(exist_ok=True)
    np.savez_compressed(path, **arrays)


if __name__ == "__main__":
    record()
    print(f"wrote {REFERENCE}")
