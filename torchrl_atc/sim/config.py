"""Every number of the simulator and the reward in one place, with the paper's values.

Values the paper gives (Ghosh et al. 2020, "Experimental Settings"): 360 steps of 4 min,
R_s = 10 km, R_c = 300 km, neighbourhood radius 1000 km, α = −1000 per conflict,
β = −100 for congestion, γ = −1 per km behind schedule, a quadratic fuel cost centred on the
aircraft's average scheduled speed in three presets. Values it does not give are choices,
marked ``Choice:`` below with the reason.
"""

from __future__ import annotations

import math
import numbers
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace

import numpy as np

from torchrl_atc.geodesy import FEET_M


def is_whole(value) -> bool:
    """Whether ``value`` is a whole number (numpy's included), and not a boolean."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def check_fields(obj, ranges: Mapping[str, tuple[float, float]]) -> None:
    """Check every scalar field of the dataclass ``obj`` against its annotation and ``ranges``.

    ``float`` fields take finite real numbers, ``int`` fields whole numbers, ``bool`` fields
    only booleans (JSON's ``"no"`` or ``1`` is not a boolean), ``str`` fields strings; a field
    named in ``ranges`` must lie in its closed interval. Other fields (nested dataclasses,
    containers) are left to their own checks. This is the one gate between a client's
    numbers and the simulator: a NaN separation would silently count no conflicts at all.

    Raises:
        ValueError: naming the class, the field, what it must be and what it got.
    """
    hints = typing.get_type_hints(type(obj))
    for f in fields(obj):
        value, kind = getattr(obj, f.name), hints[f.name]
        is_bool = isinstance(value, (bool, np.bool_))
        if kind is bool:
            ok, what = is_bool, "true or false"
        elif kind is int:
            ok, what = is_whole(value), "a whole number"
        elif kind is float:
            ok = isinstance(value, numbers.Real) and not is_bool and math.isfinite(value)
            what = "a finite number"
        elif kind is str:
            ok, what = isinstance(value, str), "a string"
        else:
            continue
        name = f"{type(obj).__name__}.{f.name}"
        if not ok:
            raise ValueError(f"{name} must be {what}, got {value!r}")
        if f.name in ranges:
            lo, hi = ranges[f.name]
            if not lo <= value <= hi:
                raise ValueError(f"{name} must be between {lo:g} and {hi:g}, got {value!r}")

@dataclass(frozen=True)
class RewardWeights:
    """Weights of the four reward terms (α, β, γ, δ in the paper).

    The reward of an aircraft for one decision step is
    ``conflict·I[loss of separation during the step] + congestion·I[more than N_c others
    within R_c] + delay_per_km·max(0, scheduled − flown distance)/1 km
    + fuel_per_mps2·(v − v0)²`` with ``v`` the mean ground speed flown during the step and
    ``v0`` the fuel-optimal speed (m/s), see :attr:`fuel_centre`; it is computed in
    :mod:`torchrl_atc.sim.reward`.
    """

    conflict: float = -1000.0
    congestion: float = -100.0
    delay_per_km: float = -1.0
    # Choice: the paper shows F only as a figure. The weights of the presets are calibrated
    # on the one method that learns nothing, the myopic local search, which gains 5.5 / 8.5 /
    # 12.1 % over the baseline with high / medium / low (the 30 test scenarios of the ELSA
    # day), against the paper's 5.5 / 8.9 / 10.1 %; and on the paper's remark that in "high"
    # the baseline is close to optimal for learned policies. A first "high" of −0.02 gave
    # local search 5.8 %, but there flying "speed up" every step gained 7.1 %, so every
    # far-sighted method learned to hurry (the ablations recipe, question "fuel"); at −0.04
    # "speed up" gains only 1.0 %. In "medium" a sustained +10 m/s costs 1 per step and gains
    # 2.4 km of lateness per step, cumulatively.
    fuel_per_mps2: float = -0.01
    fuel_centre: str = "schedule"
    """Where F is centred. "schedule": the scheduled speed of the stretch flown (flying the
    schedule costs no fuel, so the baseline is near optimal when fuel is dear, as the paper
    reports for "high"). "mean": the aircraft's average scheduled speed over its whole route,
    the literal reading of "centred at the average expected speed for each aircraft"; it
    charges the schedule itself for its per-segment speed changes (wind, routing): on the
    ELSA day 31.6 per aircraft for the baseline in "high", 5 % of its reward, which moves no
    method's gain by more than a point (docs/results/fuel_centre/)."""

    def __post_init__(self):
        check_fields(self, {})
        if self.fuel_centre not in ("schedule", "mean"):
            raise ValueError(f"fuel_centre must be 'schedule' or 'mean', not {self.fuel_centre!r}")


REWARD_PRESETS: dict[str, RewardWeights] = {
    "high": RewardWeights(fuel_per_mps2=-0.04),
    "medium": RewardWeights(fuel_per_mps2=-0.01),
    "low": RewardWeights(fuel_per_mps2=-0.002),
    # Brittain & Wei (2019) reward only losses of separation (−1 each); their
    # distance-shaped near-conflict term has no counterpart in our sparse setting.
    "conflict_only": RewardWeights(conflict=-1.0, congestion=0.0, delay_per_km=0.0, fuel_per_mps2=0.0),
}


@dataclass(frozen=True)
class SimConfig:
    """Simulator settings. SI units: seconds, metres, m/s."""

    step_s: float = 240.0
    """Decision step: 4 min, as in the paper."""
    max_steps: int = 360
    """Horizon cap: 24 h. An episode normally ends earlier, when every flight has left."""
    substep_s: float = 30.0
    """Conflict checks run on sub-intervals of this length, each with an exact test of the
    linear relative motion inside it (so nothing is missed between samples)."""

    speed_step_mps: float = 5.0
    """Choice: δ of the action space, about 10 kt, the granularity of ATC speed instructions."""
    continuous_actions: bool = False
    """False: the paper's three actions, 0 slow down, 1 keep, 2 speed up (integers), each moving
    the speed offset by −δ, 0 or +δ. True: also a continuous one, a float in [−1, 1] per agent
    that moves it by that many δ (so −1, 0, +1 fly exactly as the three), for policies with a
    bounded continuous output (TorchRL's TanhNormal actors). Integers keep their meaning."""
    max_speed_offset_mps: float = 20.0
    """Choice: v_min/v_max are the scheduled speed ∓ 20 m/s (about ±9 % of a 228 m/s
    cruise, Mach ±0.07 at FL350): a per-aircraft band, because the fleet mixes types whose
    scheduled speeds span 190–295 m/s on the reference day. The schedule itself is always
    inside the band, so "keep" every step flies the schedule exactly."""

    separation_m: float = 10_000.0
    """R_s, horizontal separation minimum of the paper."""
    vertical_separation_m: float = 1000.0 * FEET_M
    """Two aircraft this close vertically (or closer) may conflict; 1000 ft, the RVSM minimum."""
    vertical_rule: bool = True
    """True: a conflict needs both horizontal and vertical loss of separation (as ELSA-ABM
    counts it). False: horizontal only, the paper's literal reading."""

    congestion_radius_m: float = 300_000.0
    """R_c of the paper."""
    congestion_threshold: int = 34
    """Choice: N_c. On the reference day flown on schedule the number of other aircraft
    within 300 km at step instants has median 21, p90 34, p99 43; "more than 34" marks the
    busiest ~10 % of aircraft-steps, the tail where a controller's workload actually binds,
    while leaving the penalty rare enough not to drown the other terms."""

    neighbourhood_radius_m: float = 1_000_000.0
    """Neighbours farther than this are not observed (paper: 1000 km)."""
    n_neighbours: int = 4
    """Choice: N nearest aircraft observed. Four covers the aircraft that can reach the
    ownship within a few steps on the reference day and keeps KBSF's state small."""

    prediction_steps: int = 5
    """Choice: conflicts are predicted 5 steps (20 min) ahead from the flight plans, as medium-term
    conflict detection does (the ``predicted_miss_*`` observation features); 0 switches the
    prediction off (the features then say "nothing within reach")."""
    prediction_samples_per_step: int = 4
    """Samples per step of a predicted trajectory (1 min apart); closest approaches between
    samples are exact for the linear relative motion in between."""

    geohash_coarse: int = 3
    """Choice: geohash precision of the coarse 3×3 grid: 1.41°×1.41° cells (~110×156 km),
    so the grid spans ~400 km, about the congestion radius."""
    geohash_fine: int = 4
    """Choice: precision of the fine 3×3 grid: 0.35°×0.18° cells (~28×20 km), two to three
    separation radii per cell."""

    reward: RewardWeights = field(default_factory=RewardWeights)

    def __post_init__(self):
        check_fields(self, SIM_RANGES)
        if not isinstance(self.reward, RewardWeights):
            raise ValueError(f"SimConfig.reward must be RewardWeights, got {type(self.reward).__name__}")
        if self.substeps > MAX_SUBSTEPS:
            raise ValueError(f"step_s / substep_s = {self.substeps} sub-steps per step, more than {MAX_SUBSTEPS}")

    @property
    def substeps(self) -> int:
        n = round(self.step_s / self.substep_s)
        if n < 1 or abs(n * self.substep_s - self.step_s) > 1e-9:
            raise ValueError(f"step_s={self.step_s} is not a whole number of substep_s={self.substep_s}")
        return n

    def with_reward(self, reward: str | Mapping[str, float | str]) -> SimConfig:
        """This config with a reward: the name of one of :data:`REWARD_PRESETS`, or
        :class:`RewardWeights` fields (the others at their defaults), e.g.
        ``{"fuel_per_mps2": -0.04}`` for a dearer fuel than "high"."""
        if isinstance(reward, Mapping):
            unknown = set(reward) - {f.name for f in fields(RewardWeights)}
            if unknown:
                known = sorted(f.name for f in fields(RewardWeights))
                raise ValueError(f"unknown reward weights {sorted(unknown)}; known: {known}")
            return replace(self, reward=RewardWeights(**reward))
        try:
            return replace(self, reward=REWARD_PRESETS[reward])
        except (KeyError, TypeError):
            raise ValueError(f"unknown reward preset {reward!r}; choose from {sorted(REWARD_PRESETS)}") from None


MAX_SUBSTEPS = 240
"""Conflict-check sub-steps per decision step: 1 s sub-steps of a 4-min step. Every sub-step
holds [aircraft, sub-steps] trajectory arrays, so this bounds the simulator's memory."""

SIM_RANGES: dict[str, tuple[float, float]] = {
    # Bounds that every meaningful setting lies well inside; they keep a client's request from
    # making the simulator divide by zero, allocate without bound or silently test nothing.
    "step_s": (1.0, 3600.0),
    "max_steps": (1, 100_000),
    "substep_s": (1.0, 3600.0),
    "speed_step_mps": (0.0, 100.0),
    "max_speed_offset_mps": (0.0, 200.0),
    "separation_m": (1.0, 1_000_000.0),
    "vertical_separation_m": (1.0, 100_000.0),
    "congestion_radius_m": (1.0, 20_000_000.0),
    "congestion_threshold": (0, 1_000_000),
    "neighbourhood_radius_m": (1.0, 20_000_000.0),
    "n_neighbours": (1, 64),
    "prediction_steps": (0, 30),
    "prediction_samples_per_step": (1, 60),
    "geohash_coarse": (1, 8),
    "geohash_fine": (1, 8),
}
