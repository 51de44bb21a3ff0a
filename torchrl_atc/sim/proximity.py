"""Who is near whom: pair searches and the exact loss-of-separation test.

Pair searches use scipy's cKDTree on Earth-centred coordinates, so they cost
O(N log N) even with the 1,249 aircraft airborne at once over Europe. Scenarios of a batch
share one tree: each scenario is moved 4 Earth radii along x, further apart than any query
radius, so no pair ever crosses scenarios.

The separation test is exact for the linear relative motion inside each sub-interval
(aircraft move ~7 km in 30 s, so chords and great circles agree to centimetres): the
squared horizontal distance is a quadratic in time, the vertical one linear, and a pair is
in conflict if the instants where both are below their minimum intersect the instants where
both aircraft are airborne.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from torchrl_atc.geodesy import EARTH_RADIUS_M

_SCENARIO_GAP_M = 4.0 * EARTH_RADIUS_M
VERTICAL_EPS_M = 1e-6
"""Flight levels exactly 1000 ft apart count as separated despite floating-point rounding."""


def levels_apart(alt_a: np.ndarray, alt_b: np.ndarray, vertical_separation_m: float) -> np.ndarray:
    """[M] whether pairs with altitudes ``alt_a``, ``alt_b`` [M, S+1] (m, linear between
    samples) are at least the vertical minimum apart, on the same side, at every sample: then
    they are separated throughout, whatever the horizontal."""
    dh = alt_b - alt_a
    lim = vertical_separation_m - VERTICAL_EPS_M
    return (dh >= lim).all(axis=1) | (dh <= -lim).all(axis=1)


def chord_m(arc_m: float) -> float:
    """Straight-line distance between two points an arc of ``arc_m`` metres apart."""
    return 2.0 * EARTH_RADIUS_M * np.sin(min(arc_m, np.pi * EARTH_RADIUS_M) / (2.0 * EARTH_RADIUS_M))


def arc_m(chord: np.ndarray) -> np.ndarray:
    """Great-circle distance of points a chord of ``chord`` metres apart."""
    return 2.0 * EARTH_RADIUS_M * np.arcsin(np.minimum(chord / (2.0 * EARTH_RADIUS_M), 1.0))


def norm(x: np.ndarray) -> np.ndarray:
    """The length of 3-vectors [..., 3], as ``np.linalg.norm(x, axis=-1)`` computes it (the
    same squares summed in the same order, left to right), six times faster: numpy's
    reduction over a last axis of three costs more than the arithmetic."""
    sq = x * x
    return np.sqrt(sq[..., 0] + sq[..., 1] + sq[..., 2])


def _coords(unit: np.ndarray, scenario: np.ndarray) -> np.ndarray:
    xyz = unit * EARTH_RADIUS_M
    xyz[:, 0] += scenario * _SCENARIO_GAP_M
    return xyz


class ScenarioTree:
    """A KD-tree over aircraft positions of a batch of scenarios (great-circle radii)."""

    def __init__(self, unit: np.ndarray, scenario: np.ndarray):
        self.xyz = _coords(unit, scenario)
        self.tree = cKDTree(self.xyz)

    def pairs(self, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
        """All pairs (i < j) of the same scenario closer than ``radius_m`` along the surface."""
        if len(self.xyz) < 2:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty
        p = self.tree.query_pairs(chord_m(radius_m), output_type="ndarray")
        return p[:, 0].astype(np.int64), p[:, 1].astype(np.int64)

    def nearest(self, k: int, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest others of every point within ``radius_m``: indices [N, k]
        (-1 where fewer exist) and great-circle distances [N, k] (inf there)."""
        n = len(self.xyz)
        if n == 0 or k == 0:
            return np.full((n, k), -1, dtype=np.int64), np.full((n, k), np.inf)
        dist, idx = self.tree.query(self.xyz, k=k + 1, distance_upper_bound=chord_m(radius_m))
        dist, idx = dist[:, 1:], idx[:, 1:]  # the first hit is the point itself
        missing = idx >= n
        return np.where(missing, -1, idx).astype(np.int64), np.where(missing, np.inf, arc_m(dist))


def separation_lost(
    unit_a: np.ndarray,
    alt_a: np.ndarray,
    window_a: tuple[np.ndarray, np.ndarray],
    unit_b: np.ndarray,
    alt_b: np.ndarray,
    window_b: tuple[np.ndarray, np.ndarray],
    t0_s: np.ndarray,
    substep_s: float,
    separation_m: float,
    vertical_separation_m: float | None,
) -> np.ndarray:
    """Whether each of M pairs (a, b) loses separation at any instant of the step.

    ``unit_*``: [M, S+1, 3] sampled positions, ``alt_*``: [M, S+1] altitudes (m),
    ``window_*``: ([M], [M]) airborne start/end times (s), ``t0_s``: [M] the step's start
    for each pair (its scenario's clock). ``vertical_separation_m`` None means the
    horizontal test alone. Returns bool [M].
    """
    if len(unit_a) == 0:
        return np.zeros(0, dtype=bool)
    r = (unit_b - unit_a) * EARTH_RADIUS_M  # [M, S+1, 3]
    r0 = r[:, :-1]
    dr = r[:, 1:] - r0
    qa = np.einsum("msk,msk->ms", dr, dr)
    qb = 2.0 * np.einsum("msk,msk->ms", r0, dr)
    qc = np.einsum("msk,msk->ms", r0, r0) - separation_m**2
    disc = qb * qb - 4.0 * qa * qc
    moving = qa > 1e-9
    root = np.sqrt(np.maximum(disc, 0.0))
    denom = np.where(moving, 2.0 * qa, 1.0)
    lo = np.where(moving, (-qb - root) / denom, np.where(qc < 0, -np.inf, np.inf))
    hi = np.where(moving, (-qb + root) / denom, np.where(qc < 0, np.inf, -np.inf))
    lo = np.where(moving & (disc < 0), np.inf, lo)

    if vertical_separation_m is not None:
        h0 = alt_b[:, :-1] - alt_a[:, :-1]
        dh = alt_b[:, 1:] - alt_a[:, 1:] - h0
        lim = vertical_separation_m - VERTICAL_EPS_M
        climbing = np.abs(dh) > 1e-9
        dh_safe = np.where(climbing, dh, 1.0)
        u1, u2 = (-lim - h0) / dh_safe, (lim - h0) / dh_safe
        inside = np.abs(h0) < lim
        lo = np.maximum(lo, np.where(climbing, np.minimum(u1, u2), np.where(inside, -np.inf, np.inf)))
        hi = np.minimum(hi, np.where(climbing, np.maximum(u1, u2), np.where(inside, np.inf, -np.inf)))

    n_sub = r0.shape[1]
    t_sub = t0_s[:, None] + substep_s * np.arange(n_sub)
    start = np.maximum(window_a[0], window_b[0])[:, None]
    end = np.minimum(window_a[1], window_b[1])[:, None]
    lo = np.maximum(lo, np.maximum((start - t_sub) / substep_s, 0.0))
    hi = np.minimum(hi, np.minimum((end - t_sub) / substep_s, 1.0))
    return np.any(lo < hi, axis=1)
