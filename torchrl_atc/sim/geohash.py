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
    n = len(lat_deg)
    keys = []
    for level, precision in enumerate(precisions):
        bits = 5 * precision
        lat_bits, lon_bits = bits // 2, bits - bits // 2
        n_lon = 2**lon_bits
        row = np.floor((lat_deg + 90.0) / 180.0 * 2**lat_bits).astype(np.int64)
        col = np.floor((lon_deg + 180.0) / 360.0 * n_lon).astype(np.int64)
        rows = row[:, None] + _OFFSETS[None, :, 0]
        cols = (col[:, None] + _OFFSETS[None, :, 1]) % n_lon
        # rows beyond a pole get a row index no aircraft has
        rows = np.where((rows >= 0) & (rows < 2**lat_bits), rows, 2**16 - 1)
        keys.append(((level * 2**24 + scenario[:, None]) * 2**16 + rows) * 2**16 + cols)
    keys = np.stack(keys, axis=1)  # [N, L, 9]
    if n == 0:
        return np.zeros((0, len(precisions), 3, 3), dtype=np.int64)
    cells, counts = np.unique(keys[:, :, 4], return_counts=True)
    pos = np.minimum(np.searchsorted(cells, keys), len(cells) - 1)
    found = np.where(cells[pos] == keys, counts[pos], 0)
    found[:, :, 4] -= 1  # the aircraft itself
    return found.reshape(n, len(precisions), 3, 3)
