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


def plateau(at: int, level: float, steps: int = 2000) -> np.ndarray:
    """R(t) growing linearly from 0 to ``level`` at step ``at``, flat after."""
    t = np.arange(steps + 1)
    return np.where(t < at, level * t / at, level)


def test_defaults_are_the_issue_rule():
    assert (STALL_WINDOW, STALL_GAIN, STALL_CEILING) == (500, 0.005, 0.8)


def test_a_frozen_episode_stalls_once_the_window_holds_less_than_half_a_point():
    rates = plateau(at=1000, level=0.3)  # 0.03 points per step up to step 1000
    # at 1000 + k the window holds the last 500 - k steps of growth: 0.0003 (500 - k) < 0.005
    # from k = 484 on
    assert stall_step(rates) == 1000 + 484


def test_growth_just_above_the_minimum_is_not_a_stall_and_just_below_is():
    t = np.arange(3001)
    assert stall_step(t * (STALL_GAIN * 1.01 / STALL_WINDOW)) is None
    assert stall_step(t * (STALL_GAIN * 0.99 / STALL_WINDOW)) == STALL_WINDOW


def test_a_plateau_above_80_percent_is_finishing_not_stalled():
    assert stall_step(plateau(at=800, level=STALL_CEILING)) is None
    assert stall_step(plateau(at=800, level=STALL_CEILING - 0.001)) is not None


def test_a_pause_shorter_than_the_window_is_no_stall():
    rates = np.concatenate([np.linspace(0, 0.3, 600), np.full(450, 0.3),
                            np.linspace(0.3, 0.7, 900)])
    assert stall_step(rates) is None


def test_runs_shorter_than_the_window_never_stall():
    assert stall_step(np.zeros(STALL_WINDOW)) is None
    assert stall_step(np.zeros(STALL_WINDOW + 1)) == STALL_WINDOW


def test_stall_step_window_must_be_positive():
    with pytest.raises(ValueError, match="window must be >= 1"):
        stall_step([0.0, 0.1], window=0)


def _window(start: int, gain: int, steps: int = STALL_WINDOW) -> np.ndarray:
    """Explored cells: ``start`` for ``steps`` steps, then ``start + gain``."""
    return np.r_[np.full(steps, start), start + gain]


def test_a_gain_of_exactly_half_a_point_is_growth_not_a_stall():
    # Environment A: 12800 cells, 0.5 points = 64 cells. Float rates subtracted gave a gain
    # a hair under 0.005 for many start levels, flagging growth of exactly 0.5 points.
    n = 12800
    for start in range(0, 10_000, 7):
        cells = _window(start, 64)
        assert stall_step(cells, explorable=n) is None, start
        assert stall_step(exploration_rate(cells, n)) is None, start
        assert stall_step(_window(start, 63), explorable=n) == STALL_WINDOW, start
        assert stall_step(exploration_rate(_window(start, 63), n)) == STALL_WINDOW, start


@pytest.mark.parametrize("n", [200, 1000, 1400, 11106, 12800, 16526, 10**6, 10**9 - 1])
def test_float_rates_decide_as_the_cell_counts_do(n):
    rng = np.random.default_rng(n)
    edge = -(-n // 200)  # the least gain that is not a stall: 200 * gain >= n
    for start in rng.integers(0, int(0.8 * n) - edge, 200):
        for gain in (edge - 1, edge, edge + 1):
            cells = _window(int(start), gain)
            exact = stall_step(cells, explorable=n)
            assert exact == (STALL_WINDOW if 200 * gain < n else None)
            assert stall_step(exploration_rate(cells, n)) == exact


def test_the_80_percent_ceiling_is_exact_in_cells():
    n = 12800  # 80 % = 10240 cells: at 10240 finishing, at 10239 still stalled
    assert stall_step(np.full(STALL_WINDOW + 1, 10240), explorable=n) is None
    assert stall_step(np.full(STALL_WINDOW + 1, 10239), explorable=n) == STALL_WINDOW
    assert stall_step(exploration_rate(np.full(STALL_WINDOW + 1, 10240), n)) is None


def test_cell_counts_must_be_counts():
    with pytest.raises(ValueError, match="explorable must be a positive integer"):
        stall_step([0, 1], explorable=0)
    with pytest.raises(ValueError, match="explored cell counts"):
        stall_step([0.5, 0.6], explorable=10)
