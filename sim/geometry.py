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
    """Precompute the :class:`BlockedField` of a map for robots of ``radius`` metres."""
    fine = resolution / FINE_PER_CELL
    half_diag = fine * np.sqrt(0.5)
    reach = radius + half_diag
    pad = int(np.ceil(reach / resolution)) + 1
    padded = np.pad(occupied, pad, constant_values=True)
    rows, cols = occupied.shape
    fi, fj = np.mgrid[0 : rows * FINE_PER_CELL, 0 : cols * FINE_PER_CELL]
    px = (fj + 0.5) * fine
    py = (fi + 0.5) * fine
    cell_r = fi // FINE_PER_CELL
    cell_c = fj // FINE_PER_CELL
    clearance = np.full(px.shape, np.inf)
    for dr in range(-pad, pad + 1):
        for dc in range(-pad, pad + 1):
            r = cell_r + dr
            c = cell_c + dc
            occ = padded[r + pad, c + pad]
            d = distance_to_cells(px, py, c, r, resolution)
            np.minimum(clearance, np.where(occ, d, np.inf), out=clearance)
    return BlockedField(blocked=clearance < reach, fine=fine)
