"""Summary statistics of an experiment: quartiles, the Mann–Whitney U test, the Wilcoxon
signed-rank test of paired runs and the Holm correction of many tests.

The test is ``scipy.stats.mannwhitneyu`` (two-sided); this module only fixes which variant the
summaries report, so that every table says the same thing:

- without ties and with both samples of at most :data:`EXACT_MAX` values, the exact null
  distribution of U (every split of the pooled ranks equally likely);
- otherwise the normal approximation with the tie-corrected variance and a continuity
  correction.

U is U1, the statistic of the first sample: the number of pairs (x_i, y_j) with x_i > y_j,
ties counting one half.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

EXACT_MAX = 20
"""Largest sample size for which the exact distribution is used (when there are no ties)."""
WILCOXON_EXACT_MAX = 50
"""Most pairs (with a non-zero difference) for which :func:`wilcoxon_signed_rank` uses the
exact distribution (when there are no ties)."""


@dataclass(frozen=True)
class MannWhitney:
    """The result of :func:`mann_whitney_u`."""

    u: float
    """U1, the statistic of the first sample: pairs with x > y, ties counting 1/2."""
    p: float
    """Two-sided p-value."""
    method: str
    """``exact`` or ``normal`` (tie-corrected, continuity-corrected approximation)."""


def mann_whitney_u(x: Sequence[float], y: Sequence[float]) -> MannWhitney:
    """Two-sided Mann–Whitney U test of x against y (the variant: see the module docstring).

    Raises:
        ValueError: if a sample is empty or holds a NaN.
    """
    xa = np.asarray(x, dtype=np.float64).ravel()
    ya = np.asarray(y, dtype=np.float64).ravel()
    if len(xa) == 0 or len(ya) == 0:
        raise ValueError(f"Mann-Whitney U needs two non-empty samples, got sizes {len(xa)} "
                         f"and {len(ya)}")
    pooled = np.concatenate([xa, ya])
    if np.isnan(pooled).any():
        raise ValueError("Mann-Whitney U: the samples hold NaN values")
    if np.all(pooled == pooled[0]):  # every value the same: no evidence of any difference
        return MannWhitney(len(xa) * len(ya) / 2.0, 1.0, "normal")
    ties = len(np.unique(pooled)) < len(pooled)
    exact = not ties and max(len(xa), len(ya)) <= EXACT_MAX
    result = stats.mannwhitneyu(xa, ya, alternative="two-sided",
                                method="exact" if exact else "asymptotic", use_continuity=True)
    return MannWhitney(float(result.statistic), min(1.0, float(result.pvalue)),
                       "exact" if exact else "normal")


def quartiles(values: Sequence[float]) -> tuple[float, float, float]:
    """(Q1, median, Q3) by linear interpolation between order statistics (numpy's default)."""
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        raise ValueError("quartiles of an empty sample")
    q1, med, q3 = np.percentile(a, [25.0, 50.0, 75.0])
    return float(q1), float(med), float(q3)


@dataclass(frozen=True)
class Wilcoxon:
    """The result of :func:`wilcoxon_signed_rank`."""

    statistic: float
    """W, the smaller of the positive and negative rank sums (scipy's two-sided statistic)."""
    p: float
    """Two-sided p-value (1.0 when every difference is zero)."""
    n: int
    """Pairs with a non-zero difference."""


def wilcoxon_signed_rank(x: Sequence[float], y: Sequence[float]) -> Wilcoxon:
    """Two-sided Wilcoxon signed-rank test of paired samples x and y (the same seeds under
    two conditions): ``scipy.stats.wilcoxon`` on x - y, zero differences dropped ("wilcox"),
    exact without ties (among the non-zero |x - y|) for up to :data:`WILCOXON_EXACT_MAX`
    pairs, else the normal approximation (tie-corrected variance, no continuity correction).
    The method is passed to scipy explicitly: its ``"auto"`` has changed between versions
    (recent versions run a permutation test for small samples with ties).

    Raises:
        ValueError: if the samples differ in length, are empty or hold a NaN.
    """
    xa = np.asarray(x, dtype=np.float64).ravel()
    ya = np.asarray(y, dtype=np.float64).ravel()
    if len(xa) != len(ya) or len(xa) == 0:
        raise ValueError(f"Wilcoxon signed-rank needs two samples of one non-zero length, got "
                         f"{len(xa)} and {len(ya)}")
    d = xa - ya
    if np.isnan(d).any():
        raise ValueError("Wilcoxon signed-rank: the samples hold NaN values")
    nonzero = d[d != 0.0]
    if len(nonzero) == 0:
        return Wilcoxon(0.0, 1.0, 0)
    ties = len(np.unique(np.abs(nonzero))) < len(nonzero)
    exact = not ties and len(nonzero) <= WILCOXON_EXACT_MAX
    result = stats.wilcoxon(nonzero, zero_method="wilcox", alternative="two-sided",
                            method="exact" if exact else "asymptotic", correction=False)
    return Wilcoxon(float(result.statistic), min(1.0, float(result.pvalue)), len(nonzero))


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (family-wise error over the given tests), in the
    order given: the k-th smallest p times (m - k + 1), made monotone, capped at 1."""
    p = np.asarray(pvalues, dtype=np.float64)
    m = len(p)
    order = np.argsort(p, kind="stable")
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adjusted[i] = running
    return adjusted.tolist()
