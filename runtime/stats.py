"""Summary statistics of an experiment: quartiles and the Mann–Whitney U test.

No scipy: the test is small enough to write down, and writing it down says exactly which
variant the summary reports.

Mann–Whitney U (two-sided), for samples x (size n1) and y (size n2):

- pool the samples and rank them, tied values getting the average of their ranks;
- ``U1 = R1 - n1 (n1 + 1) / 2`` (R1 = rank sum of x): the number of pairs (x_i, y_j) with
  x_i > y_j, ties counting one half; ``U2 = n1 n2 - U1``;
- without ties and with both samples of at most :data:`EXACT_MAX` values, the p-value comes
  from the exact null distribution of U (every split of the pooled ranks equally likely):
  ``p = min(1, 2 P(U <= min(U1, U2)))``;
- otherwise, the normal approximation with the tie-corrected variance
  ``s^2 = n1 n2 / 12 * ((n + 1) - sum(t^3 - t) / (n (n - 1)))`` (t = size of each group of
  tied values) and a continuity correction: ``z = (max(U1, U2) - n1 n2 / 2 - 1/2) / s``,
  ``p = min(1, 2 (1 - Phi(z)))``.

These are the conventions of most textbooks and of ``scipy.stats.mannwhitneyu`` with
``method="exact"`` and ``method="asymptotic"`` respectively.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

EXACT_MAX = 20
"""Largest sample size for which the exact distribution is used (when there are no ties)."""


@dataclass(frozen=True)
class MannWhitney:
    """The result of :func:`mann_whitney_u`."""

    u: float
    """U1, the statistic of the first sample: pairs with x > y, ties counting 1/2."""
    p: float
    """Two-sided p-value."""
    method: str
    """``exact`` or ``normal`` (tie-corrected, continuity-corrected approximation)."""


def average_ranks(values: Sequence[float]) -> np.ndarray:
    """Ranks 1..n of ``values``, tied values sharing the average of the ranks they span."""
    a = np.asarray(values, dtype=np.float64)
    order = np.argsort(a, kind="mergesort")
    ranks = np.empty(len(a), dtype=np.float64)
    sorted_a = a[order]
    i = 0
    while i < len(a):
        j = i
        while j + 1 < len(a) and sorted_a[j + 1] == sorted_a[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    return ranks


def tie_sizes(values: Sequence[float]) -> list[int]:
    """Sizes of the groups of equal values that have more than one member."""
    _, counts = np.unique(np.asarray(values, dtype=np.float64), return_counts=True)
    return [int(c) for c in counts if c > 1]


@lru_cache(maxsize=256)
def u_null_counts(n1: int, n2: int) -> tuple[int, ...]:
    """Exact null distribution of U for sizes n1, n2 without ties.

    Element u is the number of the C(n1 + n2, n1) equally likely splits of the ranks
    1..n1+n2 that give U = u (u = 0..n1 n2). Built from the recurrence
    ``f(n1, n2, u) = f(n1 - 1, n2, u - n2) + f(n1, n2 - 1, u)``: the largest pooled value
    belongs to x (it beats all n2 values of y) or to y (it beats none of x).
    """
    if n1 == 0 or n2 == 0:
        return (1,)
    with_x = u_null_counts(n1 - 1, n2)
    with_y = u_null_counts(n1, n2 - 1)
    counts = [0] * (n1 * n2 + 1)
    for u, c in enumerate(with_y):
        counts[u] += c
    for u, c in enumerate(with_x):
        counts[u + n2] += c
    return tuple(counts)


def _normal_sf(z: float) -> float:
    """1 - Phi(z) of the standard normal."""
    return 0.5 * math.erfc(z / math.sqrt(2.0))


def mann_whitney_u(x: Sequence[float], y: Sequence[float]) -> MannWhitney:
    """Two-sided Mann–Whitney U test of x against y (see the module docstring).

    Raises:
        ValueError: if a sample is empty or holds a NaN.
    """
    xa = np.asarray(x, dtype=np.float64).ravel()
    ya = np.asarray(y, dtype=np.float64).ravel()
    n1, n2 = len(xa), len(ya)
    if n1 == 0 or n2 == 0:
        raise ValueError(f"Mann-Whitney U needs two non-empty samples, got sizes {n1} and {n2}")
    pooled = np.concatenate([xa, ya])
    if np.isnan(pooled).any():
        raise ValueError("Mann-Whitney U: the samples hold NaN values")
    ranks = average_ranks(pooled)
    u1 = float(ranks[:n1].sum() - n1 * (n1 + 1) / 2.0)
    u2 = n1 * n2 - u1
    ties = tie_sizes(pooled)
    if not ties and max(n1, n2) <= EXACT_MAX:
        counts = u_null_counts(n1, n2)
        u_min = round(min(u1, u2))
        tail = sum(counts[: u_min + 1]) / math.comb(n1 + n2, n1)
        return MannWhitney(u1, min(1.0, 2.0 * tail), "exact")
    n = n1 + n2
    tie_term = sum(t**3 - t for t in ties) / (n * (n - 1))
    variance = n1 * n2 / 12.0 * ((n + 1) - tie_term)
    if variance <= 0.0:  # every value is the same: no evidence of any difference
        return MannWhitney(u1, 1.0, "normal")
    z = (max(u1, u2) - n1 * n2 / 2.0 - 0.5) / math.sqrt(variance)
    return MannWhitney(u1, min(1.0, 2.0 * _normal_sf(z)), "normal")


def quartiles(values: Sequence[float]) -> tuple[float, float, float]:
    """(Q1, median, Q3) by linear interpolation between order statistics (numpy's default)."""
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        raise ValueError("quartiles of an empty sample")
    q1, med, q3 = np.percentile(a, [25.0, 50.0, 75.0])
    return float(q1), float(med), float(q3)
