"""The multiple-comparison correction the study's tables rest on (docs/study.md: "p C:B
(Holm)"), against hand values and its defining properties."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmrt.runtime.lab.stats import holm


def test_holm_matches_hand_computed_values() -> None:
    # sorted: .005 x 4 = .02, .01 x 3 = .03, .03 x 2 = .06, .04 x 1 = .04 -> monotone .06
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, 0.6]) == pytest.approx([1.0, 1.0])  # capped at 1
    assert holm([0.02]) == pytest.approx([0.02])  # one test: no correction
    assert holm([]) == []


@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=40))
def test_holm_is_at_least_the_raw_p_at_most_bonferroni_and_keeps_the_order(p) -> None:
    adjusted = holm(p)
    m = len(p)
    for raw, adj in zip(p, adjusted, strict=True):
        assert raw - 1e-15 <= adj <= min(1.0, m * raw) + 1e-15
    ranked = sorted(range(m), key=lambda i: p[i])
    assert all(adjusted[a] <= adjusted[b] + 1e-15 for a, b in itertools.pairwise(ranked))
