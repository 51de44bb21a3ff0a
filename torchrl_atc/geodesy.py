"""Spherical-Earth geodesy shared by the data readers and the simulator (numpy only).

Units: angles in radians unless a name says ``_deg``; distances in metres.
The Earth is a sphere of radius :data:`EARTH_RADIUS_M` (6,371 km), as in the paper's
haversine kinematics.
"""

from __future__ import annotations

import numpy as np

EARTH_RADIUS_M = 6_371_000.0
FEET_M = 0.3048
FLIGHT_LEVEL_M = 100.0 * FEET_M  # one flight level is 100 ft


def haversine_m(lat1, lon1, lat2, lon2):
    """Great-circle distance in metres between points given in radians (broadcasts)."""
    sdlat = np.sin(0.5 * (lat2 - lat1))
    sdlon = np.sin(0.5 * (lon2 - lon1))
    a = sdlat * sdlat + np.cos(lat1) * np.cos(lat2) * sdlon * sdlon
    return 2.0 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


def to_unit_vectors(lat, lon):
    """Unit vectors (..., 3) on the sphere of points given in radians."""
    clat = np.cos(lat)
    return np.stack((clat * np.cos(lon), clat * np.sin(lon), np.sin(lat)), axis=-1)


def from_unit_vectors(u):
    """(lat, lon) in radians of vectors (..., 3); they need not be normalised."""
    x, y, z = u[..., 0], u[..., 1], u[..., 2]
    return np.arctan2(z, np.hypot(x, y)), np.arctan2(y, x)


def central_angle(u, v):
    """Angle in radians between unit vectors (..., 3), stable for tiny and large angles."""
    cross = np.linalg.norm(np.cross(u, v), axis=-1)
    return np.arctan2(cross, np.einsum("...i,...i->...", u, v))


def east_north(u):
    """Local east and north unit vectors (..., 3) at unit vectors ``u`` (not at the poles)."""
    east = np.stack((-u[..., 1], u[..., 0], np.zeros_like(u[..., 0])), axis=-1)
    east /= np.linalg.norm(east, axis=-1, keepdims=True)
    north = np.cross(u, east)
    return east, north
