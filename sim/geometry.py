"""Grid geometry shared by kinematics, sensors and coverage.

Everything here is precomputed once per (map, robot radius) and then used through single
gathers in the hot loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FINE_PER_CELL = 4
"""Collision checks sample a grid FINE_PER_CELL times finer than the map (1.25 cm at 5 cm cells)."""


def distance_to_cells(px: np.ndarray, py: np.ndarray, col: np.ndarray, row: np.ndarray,
                      resolution: float) -> np.ndarray:
    """Euclidean distance from points to the squares of grid cells (0 inside the square)."""
    x0 = col * resolution
    y0 = row * resolution
    dx = np.maximum(np.maximum(x0 - px, px - (x0 + resolution)), 0.0)
    dy = np.maximum(np.maximum(y0 - py, py - (y0 + resolution)), 0.0)
    return np.hypot(dx, dy)


@dataclass(frozen=True)
class BlockedField:
    """Which fine-grid sample points a robot centre may not occupy.

    ``blocked[i, j]`` is True when a disc of radius ``radius`` centred anywhere within the fine
    cell (i, j) could overlap an obstacle cell or leave the map. The test is conservative by
    the fine cell's half diagonal (distance to obstacles is 1-Lipschitz), so an accepted
    position never overlaps an obstacle; it costs at most ~0.9 cm of clearance.
    """

    blocked: np.ndarray
    fine: float

    def at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Blocked flag for centre positions (any shape); outside the map is blocked."""
        rows, cols = self.blocked.shape
        i = np.floor(y / self.fine).astype(np.int64)
        j = np.floor(x / self.fine).astype(np.int64)
        inside = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
        np.clip(i, 0, rows - 1, out=i)
        np.clip(j, 0, cols - 1, out=j)
        return self.blocked[i, j] | ~inside


def blocked_field(occupied: np.ndarray, resolution: float, radius: float) -> BlockedField:
    """Precompute the :class:`BlockedField` of a map for robots of ``radius`` metres.

    One pass per fine sample position within a cell (FINE_PER_CELL ** 2 of them), each over
    arrays of the map's shape: the same values as one pass over the whole fine grid, at
    about 50 bytes per map cell instead of 2 kB (a 3000 x 3000 map needed 16 GB)."""
    fine = resolution / FINE_PER_CELL
    reach = radius + fine * np.sqrt(0.5)
    pad = int(np.ceil(reach / resolution)) + 1
    padded = np.pad(occupied, pad, constant_values=True)
    rows, cols = occupied.shape
    blocked = np.empty((rows * FINE_PER_CELL, cols * FINE_PER_CELL), dtype=bool)
    cell_r, cell_c = np.ogrid[0:rows, 0:cols]
    for a in range(FINE_PER_CELL):
        py = (cell_r * FINE_PER_CELL + a + 0.5) * fine
        for b in range(FINE_PER_CELL):
            px = (cell_c * FINE_PER_CELL + b + 0.5) * fine
            clearance = _clearance(padded, pad, px, py, resolution)
            blocked[a::FINE_PER_CELL, b::FINE_PER_CELL] = clearance < reach
    return BlockedField(blocked=blocked, fine=fine)


def _clearance(padded: np.ndarray, pad: int, px: np.ndarray, py: np.ndarray,
               resolution: float) -> np.ndarray:
    """Distance from one sample point per cell, (px[c], py[r]), to the nearest obstacle
    cell within ``pad`` cells of it (inf if none); ``padded`` is the map padded by ``pad``."""
    rows, cols = padded.shape[0] - 2 * pad, padded.shape[1] - 2 * pad
    cell_r, cell_c = np.ogrid[0:rows, 0:cols]
    clearance = np.full((rows, cols), np.inf)
    for dr in range(-pad, pad + 1):
        for dc in range(-pad, pad + 1):
            occ = padded[pad + dr : pad + dr + rows, pad + dc : pad + dc + cols]
            d = distance_to_cells(px, py, cell_c + dc, cell_r + dr, resolution)
            np.minimum(clearance, np.where(occ, d, np.inf), out=clearance)
    return clearance
