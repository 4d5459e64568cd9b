"""Tests of swarmrt.sim.metrics: exploration rate (eq. 9), efficiency (eq. 10), time-to-target."""

from __future__ import annotations

import numpy as np
import pytest

from swarmrt.sim.metrics import (
    STALL_CEILING,
    STALL_GAIN,
    STALL_WINDOW,
    exploration_efficiency,
    exploration_rate,
    stall_step,
    steps_to_rate,
)


def test_exploration_rate_hand_values():
    assert exploration_rate(0, 40) == 0.0
    assert exploration_rate(10, 40) == 0.25
    assert exploration_rate(40, 40) == 1.0
    rates = exploration_rate([0, 4, 20, 40], 40)
    np.testing.assert_array_equal(rates, [0.0, 0.1, 0.5, 1.0])
    assert rates.dtype == np.float64


def test_exploration_rate_keeps_shape():
    counts = np.array([[1, 2, 3], [4, 5, 6]])
    rates = exploration_rate(counts, 6)
    assert rates.shape == (2, 3)
    assert rates[1, 2] == 1.0
    assert rates[0, 0] == pytest.approx(1 / 6)


def test_exploration_rate_integer_division_is_not_floored():
    assert exploration_rate(np.int64(1), 3) == pytest.approx(1 / 3)


@pytest.mark.parametrize("total", [0, -5])
def test_exploration_rate_rejects_empty_map(total):
    with pytest.raises(ValueError, match="explorable_cells must be > 0"):
        exploration_rate([1, 2], total)


def test_exploration_efficiency_hand_values():
    assert exploration_efficiency(0.6, 3000) == pytest.approx(0.0002)
    assert exploration_efficiency(1.0, 1) == 1.0
    assert exploration_efficiency(0.0, 10) == 0.0
    assert isinstance(exploration_efficiency(np.float64(0.5), np.int64(2)), float)


@pytest.mark.parametrize("steps", [0, -1])
def test_exploration_efficiency_rejects_no_steps(steps):
    with pytest.raises(ValueError, match="steps must be > 0"):
        exploration_efficiency(0.5, steps)


def test_steps_to_rate_hand_values():
    rates = [0.0, 0.1, 0.3, 0.5, 0.49, 0.8, 0.9]
    assert steps_to_rate(rates, 0.0) == 0
    assert steps_to_rate(rates, 0.25) == 2
    assert steps_to_rate(rates, 0.5) == 3  # reaching the threshold exactly counts
    assert steps_to_rate(rates, 0.8) == 5
    assert steps_to_rate(rates, 0.95) is None
    assert steps_to_rate([], 0.5) is None
    assert isinstance(steps_to_rate(np.array(rates), 0.25), int)


def test_metrics_compose_on_a_run():
    counts = np.array([2, 5, 5, 9, 10])
    rates = exploration_rate(counts, 10)
    assert steps_to_rate(rates, 0.5) == 1
    assert steps_to_rate(rates, 0.8) == 3
    assert exploration_efficiency(rates[-1], len(rates) - 1) == pytest.approx(0.25)


# -- the stall detector ------------------------------------------------------------------------


N = 12800
"""Environment A's explorable cells: 0.5 points = 64 cells, 80 % = 10240."""


def plateau(at: int, level: int, steps: int = 2000) -> np.ndarray:
    """Explored cells growing linearly from 0 to ``level`` at step ``at``, flat after."""
    t = np.arange(steps + 1)
    return np.where(t < at, level * t // at, level)


def test_defaults_are_the_issue_rule():
    assert (STALL_WINDOW, STALL_GAIN, STALL_CEILING) == (500, 0.005, 0.8)


def test_a_frozen_episode_stalls_once_the_window_holds_less_than_half_a_point():
    cells = plateau(at=1000, level=3000)  # 3 cells a step up to step 1000
    # at 1000 + k the window holds the last 500 - k steps of growth: 3 (500 - k) < 64 from
    # k = 479 on
    assert stall_step(cells, N) == 1000 + 479


def test_growth_just_above_the_minimum_is_not_a_stall_and_just_below_is():
    t = np.arange(3001)
    assert stall_step(t * 65 // STALL_WINDOW, N) is None
    assert stall_step(t * 63 // STALL_WINDOW, N) == STALL_WINDOW


def test_a_plateau_at_80_percent_is_finishing_not_stalled():
    assert stall_step(plateau(at=800, level=10240), N) is None
    assert stall_step(plateau(at=800, level=10239), N) is not None


def test_a_pause_shorter_than_the_window_is_no_stall():
    cells = np.concatenate([np.linspace(0, 3000, 600), np.full(450, 3000),
                            np.linspace(3000, 9000, 900)]).astype(int)
    assert stall_step(cells, N) is None


def test_runs_shorter_than_the_window_never_stall():
    assert stall_step(np.zeros(STALL_WINDOW, int), N) is None
    assert stall_step(np.zeros(STALL_WINDOW + 1, int), N) == STALL_WINDOW


def _window(start: int, gain: int, steps: int = STALL_WINDOW) -> np.ndarray:
    """Explored cells: ``start`` for ``steps`` steps, then ``start + gain``."""
    return np.r_[np.full(steps, start), start + gain]


def test_a_gain_of_exactly_half_a_point_is_growth_not_a_stall():
    # Float rates cells / N subtracted gave a gain a hair under 0.005 for many start levels,
    # flagging growth of exactly 0.5 points; the rule is decided in cells.
    for start in range(0, 10_000, 7):
        assert stall_step(_window(start, 64), N) is None, start
        assert stall_step(_window(start, 63), N) == STALL_WINDOW, start


@pytest.mark.parametrize("n", [200, 1000, 1400, 11106, 16526, 10**6, 10**9 - 1, 2**40 - 1])
def test_the_gain_edge_is_exact_at_every_map_size(n):
    rng = np.random.default_rng(n % 2**32)
    edge = -(-n // 200)  # the least gain that is not a stall: 200 * gain >= n
    for start in rng.integers(0, int(0.8 * n) - edge, 50):
        for gain in (edge - 1, edge, edge + 1):
            expected = STALL_WINDOW if 200 * gain < n else None
            assert stall_step(_window(int(start), gain), n) == expected


def test_thresholds_are_read_as_their_decimals():
    # 0.3 is 0.29999999999999998890 in binary: 3 of 10 cells is at the ceiling, not below it
    assert stall_step(np.full(STALL_WINDOW + 1, 3), 10, ceiling=0.3) is None
    assert stall_step(np.full(STALL_WINDOW + 1, 2), 10, ceiling=0.3) == STALL_WINDOW
    assert stall_step(np.full(11, 0), 10, window=10, min_gain=0.0) is None


def test_the_80_percent_ceiling_is_exact_in_cells():
    assert stall_step(np.full(STALL_WINDOW + 1, 10240), N) is None
    assert stall_step(np.full(STALL_WINDOW + 1, 10239), N) == STALL_WINDOW
    assert stall_step(np.full(STALL_WINDOW + 1, 10240.0), N) is None  # floats holding counts


@pytest.mark.parametrize("kwargs, message", [
    ({"explorable": 0}, "explorable must be an integer"),
    ({"explorable": True}, "explorable must be an integer"),
    ({"explorable": 2.5}, "explorable must be an integer"),
    ({"explorable": 2**40}, "explorable must be an integer"),
    ({"explorable": 10, "window": 0}, "window must be >= 1"),
    ({"explorable": 10, "min_gain": 1.5}, "min_gain must be in"),
    ({"explorable": 10, "min_gain": 1e-9}, "min_gain must be in"),
    ({"explorable": 10, "ceiling": -0.1}, "ceiling must be in"),
])
def test_bad_arguments_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        stall_step(np.zeros(STALL_WINDOW + 1, int), **kwargs)


@pytest.mark.parametrize("cells, message", [
    ([0.5, 0.6], "must be cell counts"),
    ([0, -1], "must lie in 0..10"),
    ([0, 11], "must lie in 0..10"),
])
def test_cell_counts_must_be_counts_of_the_map(cells, message):
    with pytest.raises(ValueError, match=message):
        stall_step(cells, 10)
