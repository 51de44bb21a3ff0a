"""Per-aircraft observation features of the paper (SI units, float32 at the output).

- local: the aircraft's own state (:data:`~torchrl_atc.keys.LOCAL_FEATURES`);
- neighbours: for the N nearest aircraft within the neighbourhood radius, the relative
  distance and relative velocity (as range rate), plus the vertical offset, which decides
  whether a close pair is a conflict under the vertical rule
  (:data:`~torchrl_atc.keys.NEIGHBOUR_FEATURES`); missing neighbours read as "at the
  radius, not closing, same level";
- grids: two 3×3 geohash grids (coarse, fine) of aircraft counts, for the deep policies.

KBSF uses local + neighbours ("the KBSF features"); the deep policies add the grids.

Each feature is computed here under its name and laid out in the order of
:mod:`torchrl_atc.keys`: adding one is its name there and its formula here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torchrl_atc.geodesy import from_unit_vectors
from torchrl_atc.keys import LOCAL_FEATURES, NEIGHBOUR_FEATURES
from torchrl_atc.sim.geohash import grid_counts
from torchrl_atc.sim.prediction import Prediction
from torchrl_atc.sim.proximity import ScenarioTree, norm


@dataclass
class Observation:
    """Observations of the A aircraft airborne at one decision instant.

    ``ids`` are global aircraft ids ``scenario·F + flight``, sorted; every other array is
    aligned with them.
    """

    ids: np.ndarray  # [A] int64
    scenario: np.ndarray  # [A] int64
    flight: np.ndarray  # [A] int64
    local: np.ndarray  # [A, len(LOCAL_FEATURES)] float32
    neighbours: np.ndarray  # [A, N, len(NEIGHBOUR_FEATURES)] float32
    grids: np.ndarray  # [A, 2, 3, 3] float32, coarse then fine

    @classmethod
    def empty(cls, ids: np.ndarray, scenario: np.ndarray, flight: np.ndarray) -> "Observation":
        """Who is airborne, without features (a simulator that does not observe)."""
        none = np.zeros((len(ids), 0), dtype=np.float32)
        return cls(ids, scenario, flight, none, none[:, None], none[:, None, None])


@dataclass
class Kinematic:
    """Where the airborne aircraft are at one instant and how they move (SI, ECEF unit frame)."""

    unit: np.ndarray  # [A, 3]
    altitude_m: np.ndarray  # [A]
    velocity_mps: np.ndarray  # [A, 3] ground velocity, tangent to the sphere
    speed_mps: np.ndarray  # [A]
    speed_offset_mps: np.ndarray  # [A] speed minus the scheduled speed of the current segment


def observe(
    ids: np.ndarray,
    scenario: np.ndarray,
    flight: np.ndarray,
    kin: Kinematic,
    distance_to_go_m: np.ndarray,
    lateness_s: np.ndarray,
    tree: ScenarioTree,
    n_neighbours: int,
    neighbourhood_radius_m: float,
    geohash_precisions: tuple[int, int],
    speed_step_mps: float,
    prediction: Prediction,
) -> Observation:
    """Assemble the observation of every airborne aircraft (all arrays aligned with ``ids``)."""
    lat, lon = from_unit_vectors(kin.unit)
    # heading from the velocity's east and north components (local frame at lat, lon)
    sin_lat, cos_lat, sin_lon, cos_lon = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    vx, vy, vz = kin.velocity_mps[:, 0], kin.velocity_mps[:, 1], kin.velocity_mps[:, 2]
    v_east = cos_lon * vy - sin_lon * vx
    v_north = cos_lat * vz - sin_lat * (cos_lon * vx + sin_lon * vy)
    speed = np.maximum(np.hypot(v_east, v_north), 1e-9)
    local = _columns(len(ids), LOCAL_FEATURES, {
        "lat_rad": lat,
        "lon_rad": lon,
        "speed_mps": kin.speed_mps,
        "speed_offset_mps": kin.speed_offset_mps,
        "heading_sin": v_east / speed,
        "heading_cos": v_north / speed,
        "distance_to_go_m": distance_to_go_m,
        "lateness_s": lateness_s,
        "predicted_miss_m": prediction.miss_m,
        "predicted_miss_s": prediction.miss_s,
        "predicted_miss_faster_m": prediction.miss_faster_m,
        "predicted_miss_slower_m": prediction.miss_slower_m,
    })

    idx, dist = tree.nearest(n_neighbours, neighbourhood_radius_m)
    found = idx >= 0
    j = np.where(found, idx, 0)
    rel_pos = tree.xyz[j] - tree.xyz[:, None, :]  # same scenario, so the offsets cancel
    rel_vel = kin.velocity_mps[j] - kin.velocity_mps[:, None, :]
    norm = np.maximum(np.sqrt(np.einsum("ikd,ikd->ik", rel_pos, rel_pos)), 1e-9)
    pos_dot_vel = np.einsum("ikd,ikd->ik", rel_pos, rel_vel)
    rate = pos_dot_vel / norm
    # the ownship's frame: its heading, and its right (heading × up)
    heading = kin.velocity_mps / speed[:, None]
    right = _cross(heading, kin.unit)
    # closest approach of the straight relative motion, from now on; and with the ownship a
    # speed step faster or slower (its velocity along its heading changes, the neighbour's not),
    # the three in one pass
    step = speed_step_mps * heading[:, None, :]
    t_cpa, d_cpa = _closest_approach(np.stack((rel_pos, rel_pos, rel_pos)), np.stack((rel_vel, rel_vel - step, rel_vel + step)))
    t_cpa, (d_cpa, d_faster, d_slower) = t_cpa[0], d_cpa
    neighbours = _columns((len(ids), n_neighbours), NEIGHBOUR_FEATURES, {
        "distance_m": np.where(found, dist, neighbourhood_radius_m),
        "range_rate_mps": np.where(found, rate, 0.0),
        "altitude_diff_m": np.where(found, kin.altitude_m[j] - kin.altitude_m[:, None], 0.0),
        "along_m": np.where(found, np.einsum("ikd,id->ik", rel_pos, heading), neighbourhood_radius_m),
        "across_m": np.where(found, np.einsum("ikd,id->ik", rel_pos, right), 0.0),
        "closest_approach_s": np.where(found, t_cpa, 0.0),
        "closest_approach_m": np.where(found, d_cpa, neighbourhood_radius_m),
        "closest_approach_faster_m": np.where(found, d_faster, neighbourhood_radius_m),
        "closest_approach_slower_m": np.where(found, d_slower, neighbourhood_radius_m),
    })

    lat_deg, lon_deg = np.degrees(lat), np.degrees(lon)
    grids = grid_counts(lat_deg, lon_deg, scenario, geohash_precisions)
    return Observation(
        ids=ids,
        scenario=scenario,
        flight=flight,
        local=local,
        neighbours=neighbours,
        grids=grids.astype(np.float32),
    )


def _closest_approach(rel_pos: np.ndarray, rel_vel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(time s ≥ 0, distance m) of the closest approach of straight relative motions [..., 3]."""
    t = np.maximum(-np.einsum("...d,...d->...", rel_pos, rel_vel) / np.maximum(np.einsum("...d,...d->...", rel_vel, rel_vel), 1e-9), 0.0)
    return t, norm(rel_pos + rel_vel * t[..., None])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[N, 3] cross products of [N, 3] vectors: ``np.cross``'s products and differences, without its overhead."""
    a0, a1, a2, b0, b1, b2 = a[:, 0], a[:, 1], a[:, 2], b[:, 0], b[:, 1], b[:, 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def _columns(shape, names: tuple[str, ...], values: dict[str, np.ndarray]) -> np.ndarray:
    """[*shape, len(names)] float32: the computed ``values`` laid out in the order of ``names``."""
    if set(values) != set(names):
        raise RuntimeError(f"features computed {sorted(values)} differ from those declared in torchrl_atc.keys "
                           f"{sorted(names)}: compute each declared feature once")
    out = np.empty((*np.atleast_1d(shape), len(names)), dtype=np.float32)
    for column, name in enumerate(names):
        out[..., column] = values[name]
    return out
