"""Whole ELSA scenarios flown with seeded random policies, reduced to digests and sums of every
array the simulator returns: the reference that a change of the simulator's code must reproduce
(``tests/test_sim_reference.py``).

Three runs: two test scenarios flown alone (one with the default settings, one with the
horizontal rule alone and the fuel cost centred on the mean speed), and a batch of four
flown together, with one scenario restarted halfway, the look-ahead, the kinematics and
the receding-horizon planner asked for along the way.

What is compared, and how exactly:

- every field's dtype and shape at every step, and bit for bit the values of every integer and
  boolean field (ids, flags, counts, the planner's actions) and of the floating-point fields
  that are computed exactly (:data:`EXACT_FLOATS`: the clock, the occupancy counts), through
  one SHA-256 per field over all steps: any changed bit changes it; and one digest per step over
  all of these, to name the first step that differs; where a floating-point value is NaN, +inf
  or -inf is part of the digest too;
- every other floating-point field column by column (its last axis: one feature of the
  observation, one reward term, one vector component), through two sums over all its values at
  all steps, a plain one and one weighted by each value's position in the stream, each against
  the column's sum of magnitudes: equal to :data:`RTOL` of that. These are not compared bit for
  bit, since they are not the same bits on every CPU: numpy's ``einsum`` takes other SIMD paths
  (FMA or not, another summation order) on other processors. On an AMD EPYC (AVX2) the
  neighbour features came out a float32 ulp apart from those recorded on the machine before, at
  a few values a day, though the code was the same. A change of the simulator's logic moves a
  column's sums by far more than :data:`RTOL`, and a changed discrete outcome (who conflicts,
  who leaves when) changes an exact digest.

Recorded first from main's code (a831978) before the simulator was rewritten for speed (issue
14), as digests of every field; the rewrite reproduced them bit for bit on that machine. Re-recorded
with the columns' sums for the floating-point fields at 21cddc6, whose code reproduced every
earlier digest on the machine before; here, the 47 exact fields' digests are the old ones: ``python tests/sim_reference.py`` writes ``tests/data/sim_reference.npz``. Rerun it
only for a change that is meant to change results, and say so in the commit.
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
RTOL = 1e-9
"""How far a column's sums may move, as a share of the sum of its magnitudes. A float32 ulp is
6e-8 of one value, and of the ~12,000-50,000 values of a column a day, a few differ between
processors: ~1e-11 of the sums, ~100 such values before the limit. One latitude moved by 1e-4
rad (600 m) at one step exceeds it, and so does one neighbour's distance moved by 5 m
(tests/test_sim_reference.py checks such cases)."""
EXACT_FLOATS = frozenset({"time_s", "observation.grids"})
"""Floating-point fields computed exactly (a clock of float64 sums, counts), compared bit for bit."""


_RESULT = ("steps", "time_s", "waiting", "active", "left", "conflict_pairs", "lost_pairs", "done", "truncated")
_OBSERVATION = ("ids", "scenario", "flight", "local", "neighbours", "grids")
_TRANSITION = ("ids", "reward", "terms", "events", "mean_speed_mps", "left")
_KINEMATIC = ("unit", "altitude_m", "velocity_mps", "speed_mps", "speed_offset_mps")


class _Digests:
    """Per field: a SHA-256 over all steps of its dtype, shape and (exact fields) bytes; and, for
    another floating-point field, per column [plain sum, weighted sum, sum of magnitudes] of its
    finite values (where it is NaN, +inf or -inf is part of its digest). Per step: a short digest
    over all digests' input, to name the first step that differs."""

    def __init__(self):
        self.fields: dict[str, hashlib._Hash] = {}
        self.sums: dict[str, np.ndarray] = {}
        self.steps: list[int] = []
        self._seen: dict[str, int] = {}  # rows of each field so far: the weights' positions
        self._step = hashlib.sha256()

    def add(self, name: str, array: np.ndarray) -> None:
        a = np.ascontiguousarray(array)
        blob = f"{a.dtype.str}{a.shape}".encode()
        if np.issubdtype(a.dtype, np.floating) and name not in EXACT_FLOATS:
            kind = np.select([np.isnan(a), a == np.inf, a == -np.inf], [1, 2, 3], 0).astype(np.uint8)
            blob += kind.tobytes()
            x = np.where(kind == 0, a, 0).astype(np.float64)
            x = x.reshape(-1, x.shape[-1] if x.ndim > 1 else 1)  # a row per value of the last axis
            first = self._seen.get(name, 0)
            self._seen[name] = first + len(x)
            position = np.arange(first, first + len(x))
            weight = (1.0 + (position * 2654435761 % 1024) / 1024.0)[:, None]  # exact, the same everywhere
            sums = np.stack([x.sum(0), (weight * x).sum(0), 2.0 * np.abs(x).sum(0)])
            if name in self.sums:
                self.sums[name] += sums
            else:
                self.sums[name] = sums
        else:
            blob += a.tobytes()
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


def differences(run: str, got: _Digests, reference) -> list[str]:
    """What in ``got`` differs from the recorded ``run`` (an empty list: nothing), in words."""
    prefix, sums = f"{run}.field.", f"{run}.sums."
    expected = {k[len(prefix):]: str(reference[k]) for k in reference.files if k.startswith(prefix)}
    problems = []
    if sorted(got.fields) != sorted(expected):
        problems.append(f"fields {sorted(set(got.fields) ^ set(expected))} are not in both")
    changed = sorted(name for name, h in got.fields.items() if name in expected and h.hexdigest() != expected[name])
    if changed:
        steps = reference[f"{run}.steps"].tolist()
        first = next((k for k, (a, b) in enumerate(zip(got.steps, steps)) if a != b), None)
        problems.append(f"fields {changed} differ exactly (dtype, shape, or an exact value), first at step {first}")
    if len(got.steps) != len(reference[f"{run}.steps"]):
        problems.append(f"{len(got.steps)} steps flown, {len(reference[f'{run}.steps'])} recorded")
    recorded = {k[len(sums):]: reference[k] for k in reference.files if k.startswith(sums)}
    if sorted(got.sums) != sorted(recorded):
        problems.append(f"floating-point fields {sorted(set(got.sums) ^ set(recorded))} are not in both")
    for name in sorted(set(got.sums) & set(recorded)):
        (plain, weighted, scale), (ref_plain, ref_weighted, _) = got.sums[name], recorded[name]
        if plain.shape != ref_plain.shape:
            problems.append(f"{name}: {plain.shape[0]} columns, {ref_plain.shape[0]} recorded")
            continue
        moved = np.maximum(np.abs(plain - ref_plain), np.abs(weighted - ref_weighted))
        for column in np.flatnonzero(moved > RTOL * scale):
            problems.append(f"{name}[..., {column}]: sums moved by {moved[column]:.3g}, "
                            f"{moved[column] / max(scale[column], 1e-300):.2g} of their scale (allowed {RTOL:g})")
    return problems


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
        for name, sums in d.sums.items():
            arrays[f"{run}.sums.{name}"] = sums
    path.parent.mkdir(exist_ok=True)
    np.savez_compressed(path, **arrays)


if __name__ == "__main__":
    record()
    print(f"wrote {REFERENCE}")
