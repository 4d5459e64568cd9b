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


STALL_RATE_SLACK = 1e-12
"""How far below ``min_gain`` a gain computed from float rates (cells / N) must be to count:
rounding puts a gain of exactly ``min_gain`` up to ~1e-16 either side of it, while a gain of
one cell less is ``1 / (200 N)`` below it (N < 10^9 cells: > 5e-12). So rates decide as the
cell counts do."""


def _ratio(value: float) -> Fraction:
    """A threshold as the decimal it is written as (0.005 -> 1/200, not its binary float)."""
    return Fraction(repr(float(value)))


def stall_step(rates, window: int = STALL_WINDOW, min_gain: float = STALL_GAIN,
               ceiling: float = STALL_CEILING, explorable: int | None = None) -> int | None:
    """The first step t at which the episode is stalled, or None if it never is.

    Not a paper metric: the paper reports none of its runs stalling, ours did (a swarm parked
    in a corner, coverage frozen), and a mean hides how often. An episode is *stalled* at t
    when R_exp grew by less than ``min_gain`` over the ``window`` steps up to t while it is
    still below ``ceiling``, in explored cells (N = ``explorable``): ``explored[t] -
    explored[t - window] < min_gain * N`` and ``explored[t] < ceiling * N``. A gain of exactly
    ``min_gain`` (64 of 12800 cells for 0.5 points) is growth, not a stall. A run shorter
    than ``window`` steps is never stalled.

    ``rates[t]`` is the rate after step t (``rates[0]`` is the deployment, step 0). With
    ``explorable``, ``rates`` are the explored cell counts instead and the rule is decided in
    integers (``min_gain`` and ``ceiling`` as the decimals they are written as: 200 * gain < N
    and 5 * explored < 4 * N for the defaults). Without it, float rates cells / N decide the
    same for N below 10^9 cells (:data:`STALL_RATE_SLACK`; the ceiling test of a correctly
    rounded cells / N is exact).
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    if explorable is not None:
        if isinstance(explorable, bool) or int(explorable) != explorable or explorable <= 0:
            raise ValueError(f"explorable must be a positive integer, got {explorable!r}")
        cells = np.asarray(rates)
        if cells.size and not np.issubdtype(cells.dtype, np.integer) and \
                not np.array_equal(cells, np.round(cells)):
            raise ValueError("with explorable, rates must be explored cell counts")
        n, gain, top = int(explorable), _ratio(min_gain), _ratio(ceiling)
        big = max(gain.numerator, gain.denominator, top.numerator, top.denominator) * \
            max(n, int(np.abs(cells).max(initial=0))) * 2
        c = np.array([int(x) for x in cells.ravel()],  # exact: Python ints if int64 could not
                     dtype=np.int64 if big < 2**62 else object)
        if len(c) <= window:
            return None
        grown = (c[window:] - c[:-window]) * gain.denominator < gain.numerator * n
        below = c[window:] * top.denominator < top.numerator * n
        hits = np.flatnonzero(grown & below)
        return int(hits[0]) + window if hits.size else None
    r = np.asarray(rates, dtype=np.float64)
    if len(r) <= window:
        return None
    grown = r[window:] - r[:-window]
    hits = np.flatnonzero((grown < min_gain - STALL_RATE_SLACK) & (r[window:] < ceiling))
    return int(hits[0]) + window if hits.size else None
