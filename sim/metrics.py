"""Exploration metrics of the paper (Section IV-A)."""

from __future__ import annotations

import numpy as np


def exploration_rate(explored_cells, explorable_cells: int) -> np.ndarray:
    """Exploration rate R_exp(t) = N_explored(t) / N_total (eq. 9).

    Args:
        explored_cells: explored explorable cells at each step (any shape).
        explorable_cells: N_total, the free cells reachable from the start (obstacles and
            unreachable pockets excluded).
    """
    if explorable_cells <= 0:
        raise ValueError(f"explorable_cells must be > 0, got {explorable_cells}")
    return np.asarray(explored_cells, dtype=np.float64) / float(explorable_cells)


def exploration_efficiency(final_rate: float, steps: int) -> float:
    """Exploration efficiency E_exp = R_exp(T) / T (eq. 10), T the number of steps taken."""
    if steps <= 0:
        raise ValueError(f"steps must be > 0, got {steps}")
    return float(final_rate) / float(steps)


def steps_to_rate(rates, threshold: float) -> int | None:
    """Time-to-target: the first step at which R_exp(t) >= threshold, or None if never.

    ``rates[t]`` is the rate after step t (``rates[0]`` is the deployment, step 0).
    """
    hits = np.flatnonzero(np.asarray(rates) >= threshold)
    return int(hits[0]) if hits.size else None
