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
    the northern row, column 0 the western column).

    Where the aircraft of a precision lie in a box of cells away from the poles and the
    antimeridian, small enough to hold densely (each scenario its own box), the counts are
    one ``bincount`` over the box and nine look-ups; elsewhere (the whole globe, very fine
    precisions) they come from sorted cell keys. Both count the same cells."""
    if max(precisions) > 6:
        raise ValueError("geohash precisions above 6 (cells under 1 km) are not supported")
    n, n_levels = len(lat_deg), len(precisions)
    out = np.empty((n, n_levels, 9), dtype=np.int64)
    if n == 0:
        return out.reshape(n, n_levels, 3, 3)
    scenario = np.asarray(scenario, dtype=np.int64)
    n_sc = int(scenario.max()) + 1
    for level, precision in enumerate(precisions):
        bits = 5 * precision
        n_lat, n_lon = 2 ** (bits // 2), 2 ** (bits - bits // 2)  # cells around the globe
        row = np.floor((lat_deg + 90.0) * (n_lat / 180.0)).astype(np.int64)
        col = np.floor((lon_deg + 180.0) * (n_lon / 360.0)).astype(np.int64)
        r_lo, r_hi, c_lo, c_hi = row.min(), row.max(), col.min(), col.max()
        height, width = int(r_hi - r_lo) + 3, int(c_hi - c_lo) + 3  # a margin of one cell all round
        if r_lo >= 1 and r_hi <= n_lat - 2 and c_lo >= 1 and c_hi <= n_lon - 2 and n_sc * height * width <= max(1 << 16, 64 * n):
            cell = (scenario * height + (row - (r_lo - 1))) * width + (col - (c_lo - 1))
            counts = np.bincount(cell, minlength=n_sc * height * width)
            out[:, level] = counts[cell[:, None] + (_OFFSETS[:, 0] * width + _OFFSETS[:, 1])]
        else:
            out[:, level] = _sorted_counts(row, col, scenario, n_lat, n_lon)
    out[:, :, 4] -= 1  # the aircraft itself
    return out.reshape(n, n_levels, 3, 3)


def _sorted_counts(row: np.ndarray, col: np.ndarray, scenario: np.ndarray, n_lat: int, n_lon: int) -> np.ndarray:
    """[N, 9] aircraft of the same scenario in each aircraft's cell and its neighbours (itself
    included), from the sorted keys of everyone's cell (any cells of the globe)."""
    tag = scenario * 2**32
    centre = tag + row * 2**16 + col
    rows = row[:, None] + _OFFSETS[:, 0]  # [N, 9]
    cols = (col[:, None] + _OFFSETS[:, 1]) % n_lon
    # rows beyond a pole get a row index no aircraft has
    rows = np.where((rows >= 0) & (rows < n_lat), rows, 2**16 - 1)
    keys = tag[:, None] + rows * 2**16 + cols
    cells = np.sort(centre)
    # the count of a cell is the number of sorted centre keys equal to it
    return np.searchsorted(cells, keys, side="right") - np.searchsorted(cells, keys, side="left")
