"""Exploration metrics of the paper (Section IV-A)."""

from __future__ import annotations

from fractions import Fraction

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


STALL_WINDOW = 500
"""Steps over which coverage must grow for an episode not to count as stalled."""
STALL_GAIN = 0.005
"""Least growth of R_exp over ``STALL_WINDOW`` steps (0.5 points)."""
STALL_CEILING = 0.8
"""Above this exploration rate an episode is not stalled, only finishing (80%)."""


MAX_EXPLORABLE = 2**40
"""Bound on N: cell counts times the thresholds' denominators (<= 10^6) stay in int64."""


def _ratio(value: float, name: str) -> Fraction:
    """A threshold in [0, 1] as the decimal it is written as (0.005 -> 1/200, not its binary
    float); at most six decimals, so that its denominator keeps the integer rule in int64."""
    ratio = Fraction(repr(float(value)))
    if not 0 <= ratio <= 1 or ratio.denominator > 10**6:
        raise ValueError(f"{name} must be in [0, 1] with at most 6 decimals, got {value!r}")
    return ratio


def stall_step(explored_cells, explorable: int, window: int = STALL_WINDOW,
               min_gain: float = STALL_GAIN, ceiling: float = STALL_CEILING) -> int | None:
    """The first step t at which the episode is stalled, or None if it never is.

    Not a paper metric: the paper reports none of its runs stalling, ours did (a swarm parked
    in a corner, coverage frozen), and a mean hides how often. An episode is *stalled* at t
    when R_exp grew by less than ``min_gain`` over the ``window`` steps up to t while it is
    still below ``ceiling``. The rule is decided in explored cells (N = ``explorable``), in
    integers, with ``min_gain`` and ``ceiling`` as the decimals they are written as:
    ``200 * (explored[t] - explored[t - window]) < N`` and ``5 * explored[t] < 4 * N`` for
    the defaults. So a gain of exactly 0.5 points (64 of 12800 cells) is growth, not a
    stall, which float rates cells / N cannot promise. A run shorter than ``window`` steps is
    never stalled.

    ``explored_cells[t]`` is the count after step t (``[0]`` is the deployment, step 0).
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    if isinstance(explorable, bool) or int(explorable) != explorable or \
            not 0 < explorable < MAX_EXPLORABLE:
        raise ValueError(f"explorable must be an integer in 1..{MAX_EXPLORABLE - 1}, "
                         f"got {explorable!r}")
    cells = np.asarray(explored_cells)
    if not np.issubdtype(cells.dtype, np.integer) and \
            not np.array_equal(cells, np.round(cells)):
        raise ValueError("explored_cells must be cell counts (integers)")
    cells = cells.astype(np.int64)
    if cells.size and (cells.min() < 0 or cells.max() > explorable):
        raise ValueError(f"explored_cells must lie in 0..{explorable}")
    if len(cells) <= window:
        return None
    n, gain, top = int(explorable), _ratio(min_gain, "min_gain"), _ratio(ceiling, "ceiling")
    grown = (cells[window:] - cells[:-window]) * gain.denominator < gain.numerator * n
    below = cells[window:] * top.denominator < top.numerator * n
    hits = np.flatnonzero(grown & below)
    return int(hits[0]) + window if hits.size else None
