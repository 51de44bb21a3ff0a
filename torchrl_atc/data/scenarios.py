"""The paper's scenario sets: one real day, replayed with seeded random departure shifts.

Ghosh et al. build training and test scenarios from one day of traffic "by introducing
random delay ... around the aircraft's (true) departure time". Here scenario ``seed``
shifts every flight's entry by an independent draw, uniform in ``[-max_shift_s,
+max_shift_s)`` (default ±30 min), from ``np.random.default_rng(seed)`` (PCG64, the same
numbers on every machine and numpy 2.x release). The simulator keeps the original schedule
as the on-time reference and enters flight ``f`` at ``first_time[f] + shift[f]``; this
module only provides the shifts.

Named splits are disjoint ranges of seeds (base + 0 ... base + n - 1):

=========== ====== =========
split       size   seed base
=========== ====== =========
train       1000   0
validation  100    100_000
test        30     200_000
=========== ====== =========
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torchrl_atc.data.flightplan import FlightPlans

MAX_SHIFT_S = 1800.0
SPLITS: dict[str, tuple[int, int]] = {  # split -> (seed base, number of scenarios)
    "train": (0, 1000),
    "validation": (100_000, 100),
    "test": (200_000, 30),
}


def split_seeds(split: str) -> np.ndarray:
    """[N] int64 seeds of a named split (see :data:`SPLITS`)."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}: use one of {', '.join(SPLITS)}")
    base, n = SPLITS[split]
    return np.arange(base, base + n, dtype=np.int64)


def entry_shifts(n_flights: int, seed: int, max_shift_s: float = MAX_SHIFT_S) -> np.ndarray:
    """[F] float64 entry-time shifts in seconds, uniform in ``[-max_shift_s, max_shift_s)``."""
    return np.random.default_rng(int(seed)).uniform(-max_shift_s, max_shift_s, int(n_flights))


@dataclass(frozen=True, eq=False)
class ScenarioSet:
    """The scenarios of one split over one day: scenario ``i`` uses seed ``seeds[i]``."""

    plans: FlightPlans
    split: str
    seeds: np.ndarray
    max_shift_s: float = MAX_SHIFT_S

    @classmethod
    def of_split(cls, plans: FlightPlans, split: str, max_shift_s: float = MAX_SHIFT_S) -> "ScenarioSet":
        """The named split's scenarios over ``plans``."""
        return cls(plans, split, split_seeds(split), max_shift_s)

    def __len__(self) -> int:
        return len(self.seeds)

    def shifts(self, i: int) -> np.ndarray:
        """[F] float64 entry shifts (s) of scenario ``i``."""
        return entry_shifts(self.plans.n_flights, self.seeds[i], self.max_shift_s)

    def shifts_batch(self, indices) -> np.ndarray:
        """[B, F] float64 entry shifts (s) of the scenarios ``indices``."""
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        out = np.empty((len(indices), self.plans.n_flights))
        for row, i in enumerate(indices):
            out[row] = self.shifts(int(i))
        return out
