"""3×3 geohash grids of aircraft counts around each aircraft (the deep policies' extra view).

A geohash of precision p interleaves 5p bits: ceil(5p/2) for longitude and floor(5p/2) for
latitude, so its cells form a regular lat/lon grid of 2^lon_bits × 2^lat_bits cells. The
cells here are exactly geohash cells, computed as integer (column, row) pairs rather than
base-32 strings: the string libraries encode one point per Python call, and we need every
aircraft of every scenario each step.
"""

from __future__ import annotations

import numpy as np

_OFFSETS = np.array([(dy, dx) for dy in (1, 0, -1) for dx in (-1, 0, 1)])  # north row first


def cell_size_deg(precision: int) -> tuple[float, float]:
    """(latitude, longitude) size in degrees of a geohash cell of this precision."""
    bits = 5 * precision
    return 180.0 / 2 ** (bits // 2), 360.0 / 2 ** (bits - bits // 2)


def grid_counts(lat_deg: np.ndarray, lon_deg: np.ndarray, scenario: np.ndarray, precisions: tuple[int, ...]) -> np.ndarray:
    """Counts [N, len(precisions), 3, 3] of the other aircraft of the same scenario in the
    geohash cell of each aircraft and its eight neighbours, for each precision (row 0 is
    the northern row, column 0 the western column). One sort serves every precision."""
    if max(precisions) > 6:
        raise ValueError("geohash precisions above 6 (cells under 1 km) are not supported")
    n, n_levels = len(lat_deg), len(precisions)
    bits = 5 * np.asarray(precisions)[:, None]
    n_lat, n_lon = 2 ** (bits // 2), 2 ** (bits - bits // 2)  # [L, 1] cells around the globe
    row = np.floor((lat_deg + 90.0) * (n_lat / 180.0)).astype(np.int64)  # [L, N]
    col = np.floor((lon_deg + 180.0) * (n_lon / 360.0)).astype(np.int64)
    tag = (np.arange(n_levels)[:, None] * 2**24 + scenario) * 2**32  # level and scenario bits
    centre = tag + row * 2**16 + col
    rows = row[..., None] + _OFFSETS[:, 0]  # [L, N, 9]
    cols = (col[..., None] + _OFFSETS[:, 1]) % n_lon[..., None]
    # rows beyond a pole get a row index no aircraft has
    rows = np.where((rows >= 0) & (rows < n_lat[..., None]), rows, 2**16 - 1)
    keys = tag[..., None] + rows * 2**16 + cols
    cells = np.sort(centre.ravel())
    # the count of a cell is the number of sorted centre keys equal to it
    found = np.searchsorted(cells, keys, side="right") - np.searchsorted(cells, keys, side="left")
    found[..., 4] -= 1  # the aircraft itself
    return found.transpose(1, 0, 2).reshape(n, n_levels, 3, 3)
