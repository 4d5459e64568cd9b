"""Swarm level (Section III-C): VFH + fuzzy heading selection and the swarm agent's kernel.

Hand-made obstacle memories in the leader frame (x ahead, y left) are fed through the VFH
chain; distributions over the uniform draw u are measured on a fine grid of u, so the
frequencies are exact up to 1/len(grid) and the tests are deterministic.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from swarmrt.agents.individual import cohesion_radius
from swarmrt.agents.kernel_params import swarm_limits
from swarmrt.agents.params import SwarmParams, SystemParams
from swarmrt.agents.swarm import (
    MemberReports,
    SwarmBatch,
    SwarmDecision,
    SwarmMemory,
    exploration_improvement,
    final_histogram,
    fuzzy_membership,
    obstacle_histogram,
    sector_centres,
    sector_of,
    select_heading,
    swarm_step,
    traversability,
    upper_quartile,
    vfh_heading,
)
from swarmrt.runtime.config import load
from swarmrt.sim.kernels import DRIVE, IDLE, ROTATE
from swarmrt.sim.world import RobotSpec, wrap_angle

LIM = swarm_limits(load())
N = LIM.sectors
WIDTH = 2 * math.pi / N
U_GRID = (np.arange(4000) + 0.5) / 4000
EMPTY = (np.zeros(0), np.zeros(0), np.zeros(0))


def wall(half_width_deg: float, dist: float = 0.3, per_degree: float = 2.0):
    """Remembered hits on an arc ``dist`` ahead covering +-half_width_deg (weight 1 each)."""
    n = int(2 * half_width_deg * per_degree) + 1
    ang = np.deg2rad(np.linspace(-half_width_deg, half_width_deg, n))
    return dist * np.cos(ang), dist * np.sin(ang), np.ones(n)


def headings(memory, k_e: float) -> np.ndarray:
    """vfh_heading over the whole u grid."""
    hx, hy, hw = memory
    return np.array([vfh_heading(hx, hy, hw, LIM, u, LIM.th, k_e, LIM.k_c, 0.0)
                     for u in U_GRID])


def within(h: np.ndarray, half_deg: float) -> np.ndarray:
    return np.abs(np.rad2deg(h)) <= half_deg + 1e-6


# -- defaults ---------------------------------------------------------------------------------


def test_paper_defaults_th_k_e_k_c():
    p = SwarmParams()
    assert (p.th, p.k_e, p.k_c) == (0.5, 10.0, 5.0)
    assert (LIM.th, LIM.k_e, LIM.k_c) == (0.5, 10.0, 5.0)
    cfg = load()
    assert (cfg.swarm.th, cfg.swarm.k_e, cfg.swarm.k_c) == (0.5, 10.0, 5.0)


# -- the histogram chain ----------------------------------------------------------------------


def test_sector_centres_start_ahead_and_sector_of_rounds_to_nearest_centre():
    theta = sector_centres(N)
    assert theta[0] == 0.0
    assert np.allclose(np.diff(theta), WIDTH)
    for i, c in enumerate(theta):
        assert sector_of(c, N) == i
        assert sector_of(c + 0.49 * WIDTH, N) == i
        assert sector_of(c - 0.49 * WIDTH, N) == i
        assert sector_of(c - 2 * math.pi, N) == i
    assert sector_of(-0.51 * WIDTH, N) == N - 1


def test_obstacle_histogram_weights_hits_by_fading_and_nearness():
    hx = np.array([0.5, 0.0, 0.25, 2.0, 0.1])
    hy = np.array([0.0, 0.5, 0.0, 0.0, 0.0])
    hw = np.array([1.0, 0.5, 0.2, 1.0, 0.0])  # the last one is forgotten (weight 0)
    d = obstacle_histogram(hx, hy, hw, N, 1.0)
    expected = np.zeros(N)
    expected[0] = 1.0 * 0.5 + 0.2 * 0.75  # the hit 2 m ahead is beyond hit_range
    expected[N // 4] = 0.5 * 0.5
    assert np.allclose(d, expected)


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(np.float64, N, elements=st.floats(0.0, 50.0)), st.integers(0, N - 1),
       st.floats(0.01, 10.0))
def test_traversability_formula_and_monotone(d, i, extra):
    p = traversability(d)
    smooth = d + 0.5 * (np.roll(d, 1) + np.roll(d, -1))
    assert np.allclose(p, 1.0 / (1.0 + smooth))
    assert np.all((p > 0.0) & (p <= 1.0))
    more = d.copy()
    more[i] += extra
    q = traversability(more)
    touched = [(i - 1) % N, i, (i + 1) % N]
    assert np.all(q[touched] < p[touched])
    others = np.setdiff1d(np.arange(N), touched)
    assert np.array_equal(q[others], p[others])


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.1, 50.0))
def test_fuzzy_membership_formula_and_monotone(a, b, th, k_c):
    lo, hi = min(a, b), max(a, b)
    mu = fuzzy_membership(np.array([lo, hi]), th, k_c)
    assert np.allclose(mu, 1.0 / (1.0 + np.exp(-k_c * (np.array([lo, hi]) - th))))
    assert mu[0] <= mu[1]
    assert fuzzy_membership(np.array([th]), th, k_c)[0] == pytest.approx(0.5)


def test_fuzzy_membership_steeper_with_k_c():
    p = np.array([0.2, 0.8])
    soft, sharp = fuzzy_membership(p, 0.5, 1.0), fuzzy_membership(p, 0.5, 20.0)
    assert sharp[0] < soft[0] < 0.5 < soft[1] < sharp[1]


def test_exploration_improvement_is_von_mises_scaled_to_peak_one():
    theta = np.linspace(-math.pi, math.pi, 181)
    for mu, k in ((0.0, 10.0), (1.0, 3.0), (-2.5, 0.5)):
        pe = exploration_improvement(theta, mu, k)
        pdf = np.exp(k * np.cos(theta - mu)) / (2 * math.pi * np.i0(k))
        assert np.allclose(pe * np.exp(k) / (2 * math.pi * np.i0(k)), pdf)
        assert exploration_improvement(np.array([mu]), mu, k)[0] == pytest.approx(1.0)
        off = np.abs(np.angle(np.exp(1j * (theta - mu))))
        order = np.argsort(off)
        assert np.all(np.diff(pe[order]) <= 1e-12)  # falls with the angle from mu
    assert np.all(exploration_improvement(theta, 0.3, 0.0) == 1.0)


def test_final_histogram_is_membership_times_p_e():
    rng = np.random.default_rng(0)
    p_d, p_e = rng.uniform(size=N), rng.uniform(size=N)
    assert np.allclose(final_histogram(p_d, p_e, 0.5, 5.0), fuzzy_membership(p_d, 0.5, 5.0) * p_e)


@settings(max_examples=100, deadline=None)
@given(hnp.arrays(np.float64, st.integers(1, 72), elements=st.floats(0.0, 10.0)))
def test_upper_quartile_is_numpy_percentile_75(r):
    assert upper_quartile(r) == pytest.approx(np.percentile(r, 75), abs=1e-12)


# -- selection --------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.float64, N, elements=st.floats(0.001, 1.0)))
def test_select_heading_only_upper_quartile_proportionally_to_r(r):
    theta = sector_centres(N)
    picks = np.array([select_heading(r, theta, u) for u in U_GRID])
    idx = np.rint(picks / WIDTH).astype(int) % N
    q = np.percentile(r, 75)
    assert np.all(r[idx] >= q)
    eligible = r >= q
    expected = np.where(eligible, r, 0.0) / r[eligible].sum()
    freq = np.bincount(idx, minlength=N) / len(U_GRID)
    assert np.abs(freq - expected).max() <= 2.0 / len(U_GRID)


def test_select_heading_with_random_draws_matches_r_statistically():
    theta = sector_centres(8)
    r = np.array([0.1, 0.9, 0.2, 0.6, 0.05, 0.3, 0.8, 0.4])  # upper quartile: 0.65
    u = np.random.default_rng(1).uniform(size=20000)
    picks = np.rint(np.array([select_heading(r, theta, x) for x in u]) / (2 * np.pi / 8))
    counts = np.bincount(picks.astype(int) % 8, minlength=8)
    assert set(np.flatnonzero(counts)) == {1, 6}
    p = 0.9 / 1.7
    sigma = math.sqrt(len(u) * p * (1 - p))
    assert abs(counts[1] - len(u) * p) < 5 * sigma


# -- the whole chain: reversal and walls -------------------------------------------------------


def test_free_field_heading_stays_ahead_with_k_e_and_anywhere_without():
    ahead = headings(EMPTY, LIM.k_e)
    assert np.all(within(ahead, 40.0))
    values, counts = np.unique(np.round(np.rad2deg(ahead)), return_counts=True)
    assert values[np.argmax(counts)] == 0.0  # most likely: straight on
    anywhere = headings(EMPTY, 0.0)
    assert len(np.unique(np.round(anywhere, 6))) == N  # every sector is reachable
    assert (~within(anywhere, 90.0)).mean() == pytest.approx(0.5, abs=0.05)  # half go back


def test_wall_ahead_is_avoided_when_p_e_is_flat():
    # The swarm agent uses k_e = 0 after a blocked leg (the leader could not go on): then no
    # draw of u sends the swarm into the remembered wall, whatever its width.
    for half in (10, 30, 60, 100):
        h = headings(wall(half), 0.0)
        assert not within(h, half + 15.0).any(), half


def test_wall_ahead_lowers_the_chance_of_heading_into_it_under_defaults():
    # With k_e = 10 the fuzzy threshold can only scale R by mu in [sigmoid(-2.5), sigmoid(2.5)]
    # (a factor ~12), so a post straight ahead is avoided in probability, not surely.
    free = headings(EMPTY, LIM.k_e)
    post = headings(wall(10), LIM.k_e)
    into_free, into_post = within(free, 20.0).mean(), within(post, 20.0).mean()
    assert into_post < 0.5 * into_free
    values, counts = np.unique(np.round(np.rad2deg(post)), return_counts=True)
    assert abs(values[np.argmax(counts)]) == 30.0  # the most likely heading passes the post


def test_wall_on_one_side_pushes_heading_to_the_other():
    hx, hy, hw = wall(25)
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    left = (c * hx - s * hy, s * hx + c * hy, hw)  # the wall covers 5..55 deg on the left
    h = np.rad2deg(headings(left, LIM.k_e))
    assert (h < 0).mean() > 0.75
    assert (h > 0).mean() < 0.15
    assert np.all(np.abs(h) <= 50.0 + 1e-6)  # the quartile stays near ahead (P_e)


# -- swarm_step: memory in the leader frame, holding, mobility measures ------------------------


class OneSwarm:
    """Swarm agent slot 0 serving swarm 7 of robots 0..n-1, led by robot 0."""

    def __init__(self, n: int = 4, **changes) -> None:
        self.n = n
        self.lim = LIM._replace(**changes)
        self.mem = SwarmMemory.new(1, n, SwarmParams().memory)
        self.q = np.zeros((n, 2))
        self.phi = np.zeros(n)
        self.ir = np.full(n, np.nan)
        self.collided = np.zeros(n, bool)
        self.kind = np.full(n, IDLE, np.int64)
        self.value = np.zeros(n)
        self.ready = np.zeros(n, bool)
        self.leader_of = np.zeros(n, np.int64)
        self.toward = (-1, 0.0)  # the plan's direction for the swarm: none

    def step(self, stamp: int) -> SwarmDecision:
        n, lim = self.n, self.lim
        out = SwarmDecision.empty(1, n, lim.mobility_sectors)
        swarms = SwarmBatch(np.array([5]), np.array([7]), np.array([0]), np.array([0]),
                            np.array([0, n]), np.arange(n), np.array([self.toward[0]]),
                            np.array([self.toward[1]]), np.array([lim.th]), np.array([lim.k_e]),
                            np.array([lim.k_c]))
        reports = MemberReports(np.arange(n), self.leader_of, np.full(n, stamp), self.ready,
                                self.q, self.phi, self.ir, self.collided, self.kind, self.value)
        swarm_step(swarms, reports, self.mem, lim, out)
        return out

    def hits(self) -> np.ndarray:
        live = self.mem.hw[0] > 0
        return np.stack([self.mem.hx[0][live], self.mem.hy[0][live], self.mem.hw[0][live]], 1)


def test_ir_hits_are_remembered_in_the_leader_frame_and_move_with_the_leader():
    sw = OneSwarm()
    sw.q[1] = (0.3, 0.0)  # ahead of the leader, facing ahead
    sw.q[2] = (0.0, 0.3)  # left of the leader, facing away from it (heading +90 deg)
    sw.phi[2] = -math.pi / 2  # rel_heading = leader heading - own heading
    sw.ir[1], sw.ir[2] = 0.05, 0.10
    sw.step(0)
    reach = RobotSpec().radius
    hits = sw.hits()
    assert np.allclose(hits[0], (0.3 + reach + 0.05, 0.0, 1.0))
    assert np.allclose(hits[1], (0.0, 0.3 + reach + 0.10, 1.0))
    sw.step(0)  # the same (stale) reports add nothing
    assert len(sw.hits()) == 2
    sw.ir[:] = np.nan
    sw.kind[0], sw.value[0] = DRIVE, 0.05  # the leader drove 5 cm: hits come 5 cm closer
    sw.step(1)
    assert np.allclose(sw.hits()[0], (0.3 + reach, 0.0, LIM.decay))
    sw.kind[0], sw.value[0] = ROTATE, math.pi / 2  # turned left: what was ahead is now right
    sw.step(2)
    assert np.allclose(sw.hits()[0], (0.0, -(0.3 + reach), LIM.decay**2), atol=1e-12)


def test_leader_holds_until_gathered_then_gets_a_leg():
    sw = OneSwarm(n=4, max_hold=3)
    sw.q[1:] = [(1.5, 0.0), (0.0, 1.5), (-1.5, 0.0)]  # nobody near the leader
    sw.ready[0] = True
    legs, answers = [], []
    for stamp in range(0, 10, 2):  # one answer per radio round trip (see the next test)
        out = sw.step(stamp)
        answers.append(int(out.answers[0]))
        legs.append(out.leg[0])
    assert legs == [0.0, 0.0, 0.0, LIM.leader_leg, LIM.leader_leg]  # max_hold holds, then a leg
    assert answers == [0, 2, 4, 6, 6]  # ... sent again while the leader is still ready
    sw.ready[0] = False  # the leader took it
    assert sw.step(10).answers[0] == -1  # a busy leader gets no decision
    sw.ready[0] = True
    sw.q[1:] = [(0.3, 0.0), (0.0, 0.3), (1.5, 0.0)]  # 2 of 3 located members gathered
    out = sw.step(12)
    assert out.leg[0] == LIM.leader_leg and out.answers[0] == 12
    out = sw.step(12)
    assert out.answers[0] == -1  # a stale (already answered) leader report: no decision


def test_a_ready_leader_is_answered_once_per_round_trip():
    sw = OneSwarm(n=2)
    sw.q[1] = (0.3, 0.0)
    sw.ready[0] = True
    outs = [sw.step(stamp) for stamp in range(6)]
    # the answer to report 0 goes out at step 1; the leader's report 1 was sent before it
    # could see it: answering that one too would send a second heading it never drives.
    # Report 2 still says ready: the answer is late or lost, and goes again unchanged
    assert [int(o.answers[0]) for o in outs] == [0, -1, 0, -1, 0, -1]
    assert {float(o.heading[0]) for o in outs[::2]} == {float(outs[0].heading[0])}


def test_an_outstanding_leg_ends_when_the_leader_is_seen_taking_it():
    def answers_at_2_and_4(ready_at_2: bool, odometry_at_2: int) -> tuple[int, int]:
        sw = OneSwarm(n=2)
        sw.q[1] = (0.3, 0.0)
        sw.ready[0] = True
        assert sw.step(0).leg[0] == LIM.leader_leg  # a leg answering report 0
        sw.ready[0], sw.kind[0] = ready_at_2, odometry_at_2
        sw.value[0] = 0.05 if odometry_at_2 == DRIVE else 0.0
        at_2 = int(sw.step(2).answers[0])
        sw.ready[0], sw.kind[0], sw.value[0] = True, IDLE, 0.0
        return at_2, int(sw.step(4).answers[0])

    assert answers_at_2_and_4(False, ROTATE) == (-1, 4)  # busy turning, then a new leg
    assert answers_at_2_and_4(True, DRIVE) == (2, 2)  # it drove (its busy reports lost): new
    assert answers_at_2_and_4(True, IDLE) == (0, 0)  # no sign of it: the same leg again


def test_a_leg_never_seen_taken_is_decided_anew_after_the_leaders_patience():
    sw = OneSwarm(n=2)
    sw.q[1] = (0.3, 0.0)
    sw.ready[0] = True
    answered = [int(sw.step(stamp).answers[0]) for stamp in range(0, 40, 2)]
    patience = LIM.answer_patience
    assert answered[0] == 0 and set(answered[1:]) <= {0} | set(range(patience + 1, 40))
    fresh = [a for a in answered if a > 0]
    assert fresh and fresh[0] == next(s for s in range(0, 40, 2) if s > patience)


def _spread_after_leg(blocked: bool, **changes) -> float:
    """Largest |heading| the swarm agent picks over 199 draws after a free or blocked leg."""
    out = []
    for stamp in range(1, 200):
        sw = OneSwarm(n=2, **changes)
        sw.q[1] = (0.3, 0.0)
        sw.ready[0] = True
        sw.mem.leg_driven[0] = 0.0 if blocked else LIM.leader_leg
        out.append(sw.step(stamp).heading[0])
    return np.abs(np.array(out)).max()


def test_heading_ignores_p_e_after_a_blocked_leg():
    assert LIM.k_e_after_stop == 0.0  # the default: P_e flat after a blocked leg
    assert _spread_after_leg(False) <= math.radians(40) + 1e-9
    assert _spread_after_leg(True) > math.radians(120)


def test_k_e_after_stop_keeps_p_e_after_a_blocked_leg():
    """The paper's reading (P_e after every leg): k_e_after_stop = k_e makes a blocked leg's
    next heading as narrow as a free leg's; a small value widens it without making it flat."""
    assert _spread_after_leg(True, k_e_after_stop=LIM.k_e) <= math.radians(40) + 1e-9
    loose = _spread_after_leg(True, k_e_after_stop=1.0)
    assert math.radians(40) < loose < _spread_after_leg(True) + 1e-9


def _headings_after_blocked_legs(stops_before: int, **changes) -> np.ndarray:
    """Headings drawn after a blocked leg that follows ``stops_before`` blocked legs in a
    row, by a swarm that came from behind (its trail 1 m straight back)."""
    out = []
    for stamp in range(1, 200):
        sw = OneSwarm(n=2, **changes)
        sw.q[1] = (0.3, 0.0)
        sw.ready[0] = True
        sw.mem.leg_driven[0] = 0.0
        sw.mem.stops_in_row[0] = stops_before
        sw.mem.trail[0] = (-LIM.trail_length, 0.0)
        sw.mem.travelled[0] = True
        out.append(sw.step(stamp).heading[0])
    return np.abs(np.array(out))


def test_the_back_weight_keeps_a_once_blocked_leader_from_the_way_it_came():
    """``stopped_back_weight`` (not the default) weighs P_e's back cone after a blocked leg,
    until ``stopped_back_lift`` blocked legs in a row; the default leaves P_e flat."""
    cone = LIM.stopped_back_cone
    back = np.pi - _headings_after_blocked_legs(0, stopped_back_weight=0.0)
    assert back.min() > cone - np.pi / LIM.sectors  # no heading in the back cone
    assert (np.pi - _headings_after_blocked_legs(1, stopped_back_weight=0.0)).min() < cone
    assert (np.pi - _headings_after_blocked_legs(0)).min() < cone  # the default: flat
    sw = OneSwarm(n=2, stopped_back_weight=0.0)
    sw.q[1] = (0.3, 0.0)
    sw.ready[0] = True
    sw.mem.leg_driven[0] = 0.0
    sw.step(1)
    assert sw.mem.stops_in_row[0] == 1  # a blocked leg counted when the next one is sent
    sw.mem.leg_driven[0] = LIM.leader_leg
    sw.ready[0] = False
    sw.step(3)
    sw.ready[0] = True
    sw.step(5)
    assert sw.mem.stops_in_row[0] == 0  # a free leg ends the run of blocked ones


def test_stuck_member_scores_below_a_moving_one():
    sw = OneSwarm(n=3)
    sw.q[1], sw.q[2] = (0.3, 0.0), (-0.3, 0.0)
    sw.phi[2] = math.pi  # robot 2 faces away from the leader too (heading pi)
    sw.step(0)
    for stamp in range(1, 40):
        sw.kind[1:] = DRIVE
        sw.value[1], sw.value[2] = 0.02, 0.05
        sw.q[1, 0] += 0.02  # robot 1 really moved outward; robot 2 is blocked, did not move
        sw.collided[2] = True
        out = sw.step(stamp)
    s = out.score
    assert s[1] > SystemParams().good_score > s[2]
    assert out.sector.tolist() == [-1, 0, LIM.mobility_sectors // 2]
    sector_scores = out.sector_scores[0]
    assert sector_scores[0] == pytest.approx(s[1])
    assert sector_scores[LIM.mobility_sectors // 2] == pytest.approx(s[2])
    assert np.isnan(sector_scores[[1, 2, 3, 5, 6, 7]]).all()
    assert out.mean_score[0] == pytest.approx(s.mean())


def test_no_motion_seen_scores_no_sector():
    sw = OneSwarm(n=3)
    sw.q[1], sw.q[2] = (0.5, 0.0), (0.0, 0.5)
    out = sw.step(0)
    assert np.isnan(out.sector_scores[0]).all()  # nobody seen moving yet
    assert out.sector.tolist() == [-1, 0, 2]  # but everyone is somewhere


def test_the_core_round_the_leader_explores_no_sector():
    sw = OneSwarm(n=3)
    core = LIM.core_fraction * cohesion_radius(3, LIM.pdc_radius, LIM.cohesion_factor)
    sw.q[1], sw.q[2] = (0.9 * core, 0.0), (0.0, 1.2 * core)
    for stamp in range(30):
        sw.kind[:] = IDLE
        sw.kind[0], sw.value[0] = (DRIVE, 0.0) if stamp == 0 else (ROTATE, 0.0)
        out = sw.step(stamp)
        sw.kind[0], sw.value[0] = DRIVE, 0.0
    # the leader's (zero) motion updates everyone's evidence; robot 1 stays in the core
    scores = out.sector_scores[0]
    assert out.sector.tolist() == [-1, 0, 2]
    assert np.isnan(scores[0]) and np.isfinite(scores[2])


def test_ir_hits_on_members_stay_out_of_the_obstacle_memory():
    sw = OneSwarm(n=3)
    sw.q[1], sw.q[2] = (0.3, 0.0), (0.42, 0.0)  # robot 2 stands right in front of robot 1
    sw.ir[1] = 0.04  # robot 1's IR sees robot 2 ...
    sw.q[0] = (0.0, 0.0)
    sw.ir[2] = 0.10  # ... and robot 2's IR sees a wall 0.56 m ahead of the leader
    sw.step(0)
    reach = RobotSpec().radius
    assert np.allclose(sw.hits(), [(0.42 + reach + 0.10, 0.0, 1.0)])


def test_a_blocked_leader_drive_moves_nothing():
    sw = OneSwarm(n=2)
    sw.q[1] = (0.3, 0.0)
    sw.ir[1] = 0.1
    sw.step(0)
    before = sw.hits()[:, :2].copy()
    sw.ir[:] = np.nan
    sw.kind[0], sw.value[0], sw.collided[0] = DRIVE, 0.05, True
    sw.step(1)
    hits = sw.hits()[:, :2]
    assert np.allclose(hits[0], before[0])  # the frame did not move
    assert np.allclose(hits[1], (RobotSpec().radius + 0.01, 0.0))  # what stopped it did


def test_the_way_the_swarm_came_is_known_once_it_has_travelled():
    sw = OneSwarm(n=2)
    sw.q[1] = (-0.3, 0.0)
    backs = []
    for stamp in range(40):
        sw.kind[0], sw.value[0] = DRIVE, 0.05
        backs.append(sw.step(stamp).back[0])
    need = math.ceil(0.99 * LIM.trail_length / 0.05)
    assert np.isnan(backs[:need - 1]).all()  # not before it has gone trail_length
    assert abs(wrap_angle(np.array(backs[need:]) - math.pi)).max() < 1e-9  # straight behind
    sw.kind[0], sw.value[0] = ROTATE, math.pi / 2  # it turns left: the way back is on its left
    assert sw.step(40).back[0] == pytest.approx(math.pi / 2)
    for stamp in range(41, 50):  # it drives on: the trail follows, pulled behind it
        sw.kind[0], sw.value[0] = DRIVE, 0.05
        out = sw.step(stamp)
    assert math.pi / 2 < out.back[0] < math.pi


def test_openness_falls_where_hits_are():
    sw = OneSwarm(n=2)
    hx, hy, hw = wall(20.0, dist=0.3)
    k = len(hx)
    sw.mem.hx[0, :k], sw.mem.hy[0, :k], sw.mem.hw[0, :k] = hx, hy, hw
    out = sw.step(0)
    openness = out.openness[0]
    assert openness[0] < 0.5  # the wall ahead
    mu_free = 1.0 / (1.0 + math.exp(-LIM.k_c * (1.0 - LIM.th)))
    assert openness[2:7] == pytest.approx(mu_free)  # nothing seen there


def test_the_plans_direction_centres_the_next_decision_and_puts_the_way_back_behind():
    for angle in (2.0, -1.2):
        heads = []
        for stamp in range(1, 61):
            sw = OneSwarm(n=2)
            sw.q[1] = (0.3, 0.0)
            sw.ready[0] = True
            sw.toward = (stamp - 1, angle)
            out = sw.step(stamp)
            heads.append(out.heading[0])
            assert out.back[0] == pytest.approx(wrap_angle(np.array(angle + math.pi)))
        assert np.abs(wrap_angle(np.array(heads) - angle)).max() <= math.radians(40)


def test_a_late_plan_direction_is_turned_into_the_leaders_frame_of_today():
    """The plan names its direction in the leader's frame of an older report; the turns the
    leader made since are taken off, and a direction older than the turning on record is not
    taken at all."""
    sw = OneSwarm(n=2)
    sw.q[1] = (0.3, 0.0)
    for stamp in range(11):
        sw.step(stamp)
    sw.kind[0], sw.value[0] = ROTATE, math.pi / 4
    for stamp in (11, 12):  # the leader turns left by 45 degrees twice after report 10
        sw.step(stamp)
    sw.kind[0], sw.value[0] = IDLE, 0.0
    sw.toward = (10, 0.5)  # 0.5 rad in the frame of report 10 ...
    sw.step(13)
    assert sw.mem.course[0] == pytest.approx(0.5 - math.pi / 2)  # ... is 0.5 - 90 deg today
    assert sw.mem.course_due[0]
    for stamp in range(14, 100):
        sw.step(stamp)
    sw.mem.course_due[0] = False
    sw.toward = (20, 0.5)  # 79 reports ago: more than the memory keeps on record
    sw.step(100)
    assert not sw.mem.course_due[0]


@pytest.mark.parametrize("runner", ["fast", "inproc"])
def test_a_new_leader_gets_a_memory_of_its_own(runner):
    """Hits and the way back are points in the leader's frame: when the system names a new
    leader for the swarm (its old one was lost), the swarm agent starts again, in both the
    batched runner and the per-swarm role."""
    from swarmrt.agents.roles import SwarmAgentRole
    from swarmrt.runtime.episode.fast import FastRunner
    from swarmrt.sim.maps import builtin_map

    cfg = load()
    if runner == "inproc":
        agent = SwarmAgentRole(0, cfg)
        entry = {"swarm": 0, "leader": 0, "members": [0, 1], "agent": 0, "toward": None}
        report = {"swarm": 0, "leader": 0, "role": 2, "ready": False, "pos": [0.0, 0.0],
                  "rel_heading": 0.0, "collided": False, "odom_kind": DRIVE,
                  "odom_value": 0.05, "contact": None}
        for t in range(24):
            agent.step(t, entry, {0: dict(report, step=t, robot=0, ir=0.1),
                                  1: dict(report, step=t, robot=1, role=1, pos=[0.0, 0.5],
                                          odom_value=0.0, ir=None)})
        memory = agent.memory
        assert (memory.hw[0] > 0).any() and np.isfinite(memory.trail[0, 0])
        agent.step(24, dict(entry, leader=1, members=[1]), {})
    else:
        fast = FastRunner(cfg, builtin_map("A"), [3], record=False)
        for _ in range(60):
            fast.step()
        memory, slot = fast.memory, fast.slot_of[0][0]
        assert (memory.hw[slot] > 0).any() and np.isfinite(memory.trail[slot, 0])
        fast.plans[0][0]["leader"] = 1
        fast._on_new_plans()
    slot = 0 if runner == "inproc" else slot
    assert not (memory.hw[slot] > 0).any()
    assert np.isnan(memory.trail[slot, 0]) and memory.leader_stamp[slot] == -1
