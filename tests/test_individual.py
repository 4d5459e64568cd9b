"""Individual level (Section III-B): random walk, leader following, PDC, the motion plan.

The robots here live in a hand-made kinematic world: poses are kept in the leader's frame
(the leader idle at the origin, heading 0), a "perfect UWB" is computed from them, and the
commands of :func:`robot_step` are integrated exactly (ROTATE turns, DRIVE moves along the
heading). So the tests see what the level does, not what the simulator adds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmrt.agents.individual import (
    ALONE,
    FOLLOWER,
    LEADER,
    RobotDecision,
    RobotHeard,
    RobotSenses,
    RobotState,
    cohesion_energy,
    cohesion_radius,
    in_leader_path,
    member_ahead,
    path_clear,
    pdc_acceptance,
    pdc_density,
    robot_step,
)
from swarmrt.agents.kernel_params import robot_limits
from swarmrt.agents.params import IndividualParams
from swarmrt.sim.kernels import DRIVE, IDLE, NO_TARGET, ROTATE
from swarmrt.sim.world import RobotSpec

LIM = robot_limits(RobotSpec(), IndividualParams())
SIZE = 20
"""The swarm the hand-made robots belong to (its other members are not modelled)."""
R_C = cohesion_radius(SIZE, LIM.pdc_radius, LIM.cohesion_factor)
NONE = np.zeros((0, 2))


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Robots:
    """M robots of ids 1..M around an idle leader (id 0) at the origin of its frame."""

    def __init__(self, xy, heading=None, role=FOLLOWER, seed: int = 0, lim=LIM) -> None:
        self.xy = np.array(xy, dtype=float).reshape(-1, 2)
        m = len(self.xy)
        self.m = m
        self.th = np.zeros(m) if heading is None else np.array(heading, dtype=float)
        self.lim = lim
        self.seeds = np.full(m, seed, np.int64)
        self.rids = np.arange(1, m + 1, dtype=np.int64)
        self.role = np.full(m, role, np.int64)
        self.leader = np.full(m, -1 if role == ALONE else 0, np.int64)
        self.state = RobotState.new(m)
        self.ir = np.full(m, np.nan)
        self.collided = np.zeros(m, bool)
        self.uwb = np.ones(m, bool)  # has a UWB fix on the leader
        self.radio_age = np.ones(m, np.int64)
        self.cmd = dict(heading=np.zeros(m), leg=np.zeros(m), answers=np.full(m, -1, np.int64),
                        age=np.full(m, -1, np.int64))
        self.neighbours = True  # the swarm agent broadcasts everyone's true position
        self.size = SIZE  # members of their swarm in the plan

    def observe(self):
        """Perfect UWB of every robot on the leader (range, bearing, relative heading)."""
        x, y = self.xy[:, 0], self.xy[:, 1]
        rng = np.where(self.uwb, np.hypot(x, y), np.nan)
        bearing = np.arctan2(-y, -x) - self.th
        return np.zeros(self.m, np.int64), rng, bearing, -self.th

    def lists(self):
        if not self.neighbours:
            return np.zeros(self.m + 1, np.int64), NONE
        ptr = np.arange(self.m + 1, dtype=np.int64) * (self.m - 1)
        xy = np.concatenate([np.delete(self.xy, i, axis=0) for i in range(self.m)])
        return ptr, xy.reshape(-1, 2)

    def step(self, t: int) -> RobotDecision:
        """One robot_step, then integrate its commands; returns outputs and reports."""
        m = self.m
        target, rng, bearing, rel = self.observe()
        if self.role[0] == ALONE:
            target[:] = NO_TARGET
            rng[:] = np.nan
        ptr, xy = self.lists()
        senses = RobotSenses(self.ir, self.collided, target, rng, bearing, rel, np.ones(m, bool))
        heard = RobotHeard(np.zeros(m, np.int64), self.role, self.leader, np.full(m, self.size),
                           self.radio_age, self.cmd["heading"], self.cmd["leg"],
                           self.cmd["answers"], self.cmd["age"], ptr, xy,
                           np.zeros(m + 1, np.int64), np.zeros(0, np.int64))
        out = RobotDecision.empty(m)
        robot_step(t, self.seeds, self.rids, senses, heard, self.state, self.lim, out)
        for i in range(m):
            if out.kind[i] == ROTATE:
                self.th[i] = wrap(self.th[i] + out.value[i])
            elif out.kind[i] == DRIVE:
                self.xy[i] += out.value[i] * np.array([math.cos(self.th[i]),
                                                         math.sin(self.th[i])])
        return out


def nearest_neighbour(xy: np.ndarray) -> float:
    """Mean distance to the nearest other robot, the leader at the origin included."""
    pts = np.vstack([xy, [0.0, 0.0]])
    d = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    return float(d.min(axis=1).mean())


# -- PDC: density, energy, acceptance ---------------------------------------------------------


def test_pdc_density_counts_self_leader_and_neighbours_within_radius():
    nbr = np.array([[0.5, 0.0], [0.55, 0.1], [0.9, 0.0], [0.5, 0.3]])
    assert pdc_density(0.5, 0.05, nbr, 0, 4, 0.2) == 1 + 2
    assert pdc_density(0.5, 0.05, nbr, 2, 4, 0.2) == 1  # only the listed range counts
    assert pdc_density(0.1, 0.0, nbr, 0, 4, 0.2) == 1 + 1  # the leader at the origin counts
    assert pdc_density(0.7, -0.2, nbr, 0, 4, 0.2) == 1
    edge = np.array([[0.0, -0.25]])
    assert pdc_density(0.0, -0.5, edge, 0, 1, 0.25) == 1  # strict: exactly r away is outside


@settings(deadline=None)
@given(st.floats(-2, 2), st.floats(-2, 2), st.floats(0.1, 1.0), st.floats(0.0, 100.0))
def test_cohesion_energy_formula(x, y, radius, gain):
    expected = gain * max(math.hypot(x, y) - radius, 0.0) ** 2
    assert cohesion_energy(x, y, radius, gain) == pytest.approx(expected)


CROWD = np.array([[0.35, 0.05], [0.25, -0.05], [0.30, -0.12]])  # around (0.3, 0)


def test_pdc_accepts_moves_towards_lower_density():
    assert pdc_acceptance(0.3, 0.0, 0.3, 0.3, CROWD, 0, 3, R_C, LIM) == 1.0


def test_pdc_accepts_moves_into_a_crowd_with_the_density_ratio():
    # From an empty spot (rho = 1) to one with the three neighbours within pdc_radius and
    # none within the clearance (rho = 4).
    a = pdc_acceptance(0.3, 0.3, 0.42, -0.1, CROWD, 0, 3, R_C, LIM)
    assert pdc_density(0.3, 0.3, CROWD, 0, 3, LIM.pdc_radius) == 1
    assert pdc_density(0.42, -0.1, CROWD, 0, 3, LIM.pdc_radius) == 4
    assert a == pytest.approx(1 / 4)
    assert a < 1.0


def test_pdc_never_moves_onto_a_neighbour_or_the_leader():
    assert pdc_acceptance(0.3, 0.3, 0.34, 0.04, CROWD, 0, 3, R_C, LIM) == 0.0
    assert pdc_acceptance(0.3, 0.3, 0.31, -0.1, CROWD, 0, 3, R_C, LIM) == 0.0
    assert pdc_acceptance(0.15, 0.0, 0.05, 0.0, NONE, 0, 0, R_C, LIM) == 0.0  # onto the leader
    clear = LIM.pdc_clearance
    assert pdc_acceptance(0.3, 0.3, 0.3, 0.05 + clear + 1e-3, CROWD[:1], 0, 1, R_C, LIM) > 0.0


def test_pdc_acceptance_falls_with_distance_beyond_the_cohesion_radius():
    r = R_C
    inside = [pdc_acceptance(0.2, 0.0, x, 0.0, NONE, 0, 0, R_C, LIM) for x in (0.3, 0.4, r)]
    assert inside == [1.0, 1.0, 1.0]
    ds = np.linspace(0.02, 0.3, 15)
    out = np.array([pdc_acceptance(r, 0.0, r + d, 0.0, NONE, 0, 0, R_C, LIM) for d in ds])
    assert np.all(np.diff(out) < 0)
    assert np.allclose(out, np.exp(-LIM.pdc_cohesion_gain * ds**2))
    assert pdc_acceptance(r + 0.2, 0.0, r + 0.1, 0.0, NONE, 0, 0, R_C, LIM) == 1.0  # coming back


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1)), max_size=8),
       st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
def test_pdc_acceptance_is_the_metropolis_ratio(nbrs, qx, qy, px, py):
    nbr = np.array(nbrs, dtype=float).reshape(-1, 2)
    k = len(nbr)
    a = pdc_acceptance(qx, qy, px, py, nbr, 0, k, R_C, LIM)
    if pdc_density(px, py, nbr, 0, k, LIM.pdc_clearance) > 1:
        assert a == 0.0
        return
    rho_q = pdc_density(qx, qy, nbr, 0, k, LIM.pdc_radius)
    rho_p = pdc_density(px, py, nbr, 0, k, LIM.pdc_radius)
    u = [cohesion_energy(x, y, R_C, LIM.pdc_cohesion_gain)
         for x, y in ((qx, qy), (px, py))]
    assert a == pytest.approx(min(1.0, rho_q / rho_p * math.exp(min(u[0] - u[1], 50.0))))
    assert 0.0 < a <= 1.0


# -- followers ---------------------------------------------------------------------------------


def test_report_is_the_true_leader_frame_position():
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.5, 0.5, size=(6, 2))
    bots = Robots(xy, heading=rng.uniform(-math.pi, math.pi, 6))
    before, th = bots.xy.copy(), bots.th.copy()
    out = bots.step(0)
    assert np.allclose(out.q, before)
    assert np.allclose(out.phi, -th)
    assert out.mode.tolist() == [FOLLOWER] * 6
    assert out.target.tolist() == [0] * 6  # followers range to their leader


def test_pdc_spreads_a_crowded_cluster_and_keeps_it_around_the_leader():
    ring = [(0.09 * math.cos(a), 0.09 * math.sin(a)) for a in np.arange(6) * math.pi / 3]
    outer = [(0.16 * math.cos(a), 0.16 * math.sin(a)) for a in np.arange(4) * math.pi / 2 + 0.4]
    bots = Robots(ring + outer, heading=np.linspace(-3, 3, 10), seed=4)
    start = nearest_neighbour(bots.xy)
    farthest = 0.0
    for t in range(400):
        bots.step(t)
        farthest = max(farthest, np.hypot(*bots.xy.T).max())
    end = nearest_neighbour(bots.xy)
    assert end > 1.8 * start
    assert end > LIM.pdc_clearance
    assert farthest <= R_C + LIM.pdc_step + 1e-9
    assert np.hypot(*bots.xy.mean(axis=0)) < 0.5 * R_C  # spread around it


def test_pdc_without_neighbours_is_a_bounded_random_walk_about_the_leader():
    bots = Robots([(0.2, 0.0)], seed=9)
    bots.neighbours = False
    seen = []
    for t in range(600):
        bots.step(t)
        seen.append(bots.xy[0].copy())
    seen = np.array(seen)
    assert np.hypot(*seen.T).max() <= R_C + LIM.pdc_step + 1e-9
    assert np.ptp(seen[:, 0]) > 0.4 and np.ptp(seen[:, 1]) > 0.4  # it does move around


@pytest.mark.parametrize("seed", range(12))
def test_follower_beyond_the_cohesion_radius_heads_back(seed):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-math.pi, math.pi)
    start = (1.0 * math.cos(a), 1.0 * math.sin(a))
    bots = Robots([start], heading=[rng.uniform(-math.pi, math.pi)], seed=seed)
    turned = 0.0
    for t in range(20):
        out = bots.step(t)
        if out.kind[0] == ROTATE:
            turned += abs(out.value[0])
        if bots.state.plan_turn[0] == 0 and bots.state.plan_drive[0] == 0:
            break  # the move back is done
    move = bots.xy[0] - np.array(start)
    back = min(1.0 - 0.5 * R_C, 2 * LIM.max_drive)
    assert np.hypot(*move) == pytest.approx(back)
    off = abs(wrap(math.atan2(move[1], move[0]) - math.atan2(-start[1], -start[0])))
    assert off <= LIM.return_spread + 1e-9
    assert turned <= math.pi / 2 + 1e-9  # it drives backwards rather than turning around


def test_cohesion_radius_grows_with_the_square_root_of_the_swarm():
    r = [cohesion_radius(n, LIM.pdc_radius, LIM.cohesion_factor) for n in (5, 10, 20)]
    assert r[2] == pytest.approx(2 * r[0])
    assert r[1] == pytest.approx(math.sqrt(2) * r[0])
    assert r[2] == pytest.approx(LIM.cohesion_factor * LIM.pdc_radius * math.sqrt(20))
    assert 0.9 < r[2] < 1.1  # a swarm of 20 keeps about a metre round its leader


def test_a_small_swarm_is_held_tighter_than_a_big_one():
    """0.7 m from the leader is beyond R_c(5) = 0.49 m but inside R_c(20) = 0.98 m."""
    def inward(size: int, seed: int) -> float:
        bots = Robots([(0.7, 0.0)], seed=seed)
        bots.size = size
        bots.neighbours = False
        return 0.7 - float(np.hypot(*first_move(bots)[0]))

    small = [inward(5, seed) for seed in range(10)]
    big = [inward(20, seed) for seed in range(10)]
    assert min(small) > 0.05  # walks back (0.1 m, up to return_spread off the leader)
    assert min(big) < 0.0  # PDC moves it about, outwards too


def first_move(bots: Robots, steps: int = 12) -> np.ndarray:
    """Step from t = 0 and return where each robot is when its first motion plan is done
    (robots that plan nothing at step 0 stay where they are)."""
    done = np.full(bots.m, False)
    at = bots.xy.copy()
    for t in range(steps):
        bots.step(t)
        if t == 0:
            bots.cmd.update(leg=np.zeros(bots.m), answers=np.full(bots.m, -1))
        idle = (bots.state.plan_turn == 0) & (bots.state.plan_drive == 0)
        at[idle & ~done] = bots.xy[idle & ~done]
        done |= idle
    assert done.all()
    return at


@pytest.mark.parametrize("y", [0.04, -0.03, 0.0])
def test_a_follower_in_the_leaders_path_steps_sideways_out_of_it(y):
    bots = Robots([(0.2, y)], heading=[1.0], seed=4)
    bots.neighbours = False
    x1, y1 = first_move(bots)[0]
    assert x1 == pytest.approx(0.2, abs=1e-9)  # sideways only
    assert abs(y1) >= LIM.path_width - 1e-9
    assert np.isnan(in_leader_path(x1, y1, 0.0, LIM))
    if y:
        assert np.sign(y1) == np.sign(y)  # away from the axis, on its own side


def test_a_follower_clears_the_heading_just_commanded_before_the_leader_turns():
    bots = Robots([(0.0, 0.2)], seed=4)  # beside the leader: in no path yet
    bots.neighbours = False
    heading = math.pi / 2  # the leader is told to turn left, towards the follower
    assert np.isnan(in_leader_path(0.0, 0.2, 0.0, LIM))
    assert not np.isnan(in_leader_path(0.0, 0.2, heading, LIM))
    bots.cmd.update(heading=np.array([heading]), leg=np.array([0.2]), answers=np.array([0]),
                    age=np.array([1]))
    x1, y1 = first_move(bots)[0]
    assert np.isnan(in_leader_path(x1, y1, heading, LIM))
    assert y1 == pytest.approx(0.2, abs=1e-9)  # it moved across the new path, not along it


@pytest.mark.parametrize("heading", [0.0, 2.0, -2.5])
def test_followers_make_the_leaders_leg_with_it(heading):
    start = np.array([(-0.6, 0.3), (0.1, -0.5), (-0.2, -0.9)])
    bots = Robots(start, heading=[0.5, -1.0, 3.0], seed=8)
    bots.neighbours = False
    bots.cmd.update(heading=np.full(3, heading), leg=np.full(3, 0.2), answers=np.zeros(3, int),
                    age=np.ones(3, int))
    move = first_move(bots) - start  # the leader does not move here: only their leg shows
    assert np.allclose(move, 0.2 * np.array([math.cos(heading), math.sin(heading)]))


def _follower_path(commands: dict[int, tuple[int, int]], steps: int = 30) -> np.ndarray:
    """Positions of three followers over ``steps`` steps; ``commands`` maps a step to the
    (answers, leader) of the leg command they hear then (else a command with no leg)."""
    bots = Robots([(-0.6, 0.3), (0.1, -0.5), (-0.2, -0.9)], heading=[0.5, -1.0, 3.0], seed=8)
    bots.neighbours = False
    path = []
    for t in range(steps):
        answers, leader = commands.get(t, (-1, 0))
        leg = 0.2 if answers >= 0 else 0.0
        bots.leader[:] = leader
        bots.cmd.update(heading=np.full(3, 1.2), leg=np.full(3, leg),
                        answers=np.full(3, answers), age=np.ones(3, int))
        bots.step(t)
        path.append(bots.xy.copy())
    return np.array(path)


def test_followers_take_each_leg_once_however_often_it_is_repeated():
    # over a slow or lossy link the swarm agent repeats an answer until the leader is seen
    # taking it: the copies are one leg, not one each (the leader drives it once)
    once = _follower_path({0: (0, 0)})
    repeated = _follower_path({t: (0, 0) for t in range(0, 30, 2)})
    assert np.array_equal(once, repeated)
    another = _follower_path({0: (0, 0), 12: (11, 0)})  # a new answer is a new leg
    assert np.array_equal(another[:12], once[:12]) and not np.array_equal(another, once)


def test_a_follower_takes_a_new_leaders_leg_whatever_it_answers():
    # answers are stamps of the leader's own reports: another leader's may repeat a value
    once = _follower_path({0: (0, 0)})
    new_leader = _follower_path({0: (0, 0), 12: (0, 5)})
    assert not np.array_equal(new_leader, once)


def test_a_leader_waits_for_a_member_in_its_way_then_gives_up():
    bots = leader_bot()
    bots.step(0)
    bots.cmd.update(heading=np.array([0.0]), leg=np.array([0.2]), answers=np.array([0]),
                    age=np.array([1]))
    assert bots.step(1).kind[0] == DRIVE
    bots.cmd.update(answers=np.array([-1]))
    member = np.array([[0.12, 0.01]])  # a swarm-mate just ahead (broadcast position)
    bots.lists = lambda: (np.array([0, 1]), member)
    bots.ir[0] = 0.02  # below stop_distance
    kinds = [int(bots.step(t).kind[0]) for t in range(2, 3 + LIM.yield_wait)]
    assert kinds[:LIM.yield_wait] == [IDLE] * LIM.yield_wait
    assert bots.state.plan_drive[0] == 0.0  # after yield_wait steps the leg is given up
    assert member_ahead(member, 0, 1, LIM)


def test_a_leader_turns_away_from_a_member_ahead_without_waiting_for_it():
    """The member ahead of the leader's current heading is no reason to wait: the leader still
    has to turn to its new heading, and drives after (our first reading waited yield_wait
    steps before each 45 degrees of the turn, 12 of a 22-step decision in a crowded corner)."""
    bots = leader_bot()
    bots.lists = lambda: (np.array([0, 1]), np.array([[0.09, 0.0]]))
    bots.ir[0] = 0.01  # the member, straight ahead
    bots.step(0)
    bots.cmd.update(heading=np.array([math.pi / 2]), leg=np.array([0.2]), answers=np.array([0]),
                    age=np.array([1]))
    kinds = [int(bots.step(t).kind[0]) for t in range(1, 3)]
    assert kinds == [ROTATE, ROTATE]
    assert bots.state.waited[0] == 0 and bots.state.plan_turn[0] == 0.0


def test_a_leader_stops_at_once_at_a_wall():
    bots = leader_bot()
    bots.step(0)
    bots.cmd.update(heading=np.array([0.0]), leg=np.array([0.2]), answers=np.array([0]),
                    age=np.array([1]))
    bots.step(1)
    bots.cmd.update(answers=np.array([-1]))
    bots.ir[0] = 0.02  # nobody known there: a wall
    assert bots.step(2).kind[0] == IDLE
    assert bots.state.plan_drive[0] == 0.0
    assert not member_ahead(np.array([[0.6, 0.0], [0.1, 0.4]]), 0, 2, LIM)


def test_path_clear_stops_moves_through_a_neighbour_and_lets_others_pass():
    nbr = np.array([[0.5, 0.0]])
    assert not path_clear(0.3, 0.0, 0.7, 0.0, nbr, 0, 1, 0.08)  # straight through it
    assert path_clear(0.3, 0.0, 0.3, 0.2, nbr, 0, 1, 0.08)  # sideways, past it
    assert path_clear(0.3, 0.0, 0.7, 0.2, nbr, 0, 1, 0.08)  # passes 9 cm from it
    assert not path_clear(0.3, 0.0, -0.1, 0.0, NONE, 0, 0, 0.08)  # through the leader
    close = np.array([[0.35, 0.0]])  # already closer than the clearance: moving away is fine
    assert path_clear(0.3, 0.0, 0.2, 0.0, close, 0, 1, 0.08)
    assert not path_clear(0.3, 0.0, 0.34, 0.0, close, 0, 1, 0.08)


def test_follower_without_uwb_waits_then_explores_alone():
    bots = Robots([(0.3, 0.0)])
    bots.step(0)
    bots.uwb[:] = False
    modes, kinds = [], []
    for t in range(1, LIM.uwb_patience + 3):
        out = bots.step(t)
        modes.append(out.mode[0])
        kinds.append(out.kind[0])
        assert np.isnan(out.q[0, 0])  # no fix: no position reported
    assert modes[:LIM.uwb_patience] == [FOLLOWER] * LIM.uwb_patience
    assert modes[-1] == ALONE
    assert kinds[-1] != IDLE  # alone, it starts a random-walk leg at once


def test_robot_without_a_recent_plan_explores_alone():
    bots = Robots([(0.3, 0.0)])
    bots.radio_age[:] = LIM.radio_patience
    assert bots.step(0).mode[0] == FOLLOWER
    bots.radio_age[:] = LIM.radio_patience + 1
    assert bots.step(1).mode[0] == ALONE


# -- alone: random walk ------------------------------------------------------------------------


def legs(kinds: list[int], values: list[float]) -> list[tuple[float, float]]:
    """Split a command stream into (total turn, total drive) legs: turns, then drives."""
    out: list[list[float]] = []
    prev = IDLE
    for k, v in zip(kinds, values, strict=True):
        if (k == ROTATE and prev != ROTATE) or (k == DRIVE and prev == IDLE):
            out.append([0.0, 0.0])
        if k == ROTATE:
            out[-1][0] += v
        elif k == DRIVE:
            out[-1][1] += v
        prev = k
    return [tuple(x) for x in out]


def test_alone_robot_random_walks_in_straight_legs():
    bots = Robots([(0.0, 0.0)] * 3, heading=[0.0, 1.0, 2.0], role=ALONE, seed=11)
    kinds, values = [[] for _ in range(3)], [[] for _ in range(3)]
    for t in range(1500):
        out = bots.step(t)
        assert out.mode.tolist() == [ALONE] * 3
        for i in range(3):
            kinds[i].append(int(out.kind[i]))
            values[i].append(float(out.value[i]))
    all_legs = [leg for i in range(3) for leg in legs(kinds[i], values[i])[:-1]]
    assert len(all_legs) > 100
    turns = np.array([leg[0] for leg in all_legs])
    drives = np.array([leg[1] for leg in all_legs])
    assert np.all(np.abs(turns) <= math.pi + 1e-9)
    assert (turns > 0).mean() == pytest.approx(0.5, abs=0.15)
    assert np.abs(turns).mean() == pytest.approx(math.pi / 2, rel=0.2)  # uniform in [-pi, pi]
    assert np.all((drives >= LIM.walk_min - 1e-9) & (drives <= LIM.walk_max + 1e-9))
    assert drives.mean() == pytest.approx((LIM.walk_min + LIM.walk_max) / 2, rel=0.15)
    assert kinds[0] != kinds[1]  # each robot draws its own walk
    assert np.ptp(bots.xy[:, 0]) > 0.3  # they went different ways


def test_alone_robot_never_drives_forward_into_a_near_obstacle():
    bots = Robots([(0.0, 0.0)], role=ALONE, seed=2)
    rng = np.random.default_rng(0)
    drove_near = 0
    for t in range(800):
        bots.ir[0] = rng.choice([np.nan, 0.01, 0.03, 0.1])
        out = bots.step(t)
        if out.kind[0] == DRIVE:
            assert not bots.ir[0] < LIM.stop_distance
        drove_near += out.kind[0] == DRIVE and bots.ir[0] == 0.1
    assert drove_near > 0  # an obstacle beyond stop_distance does not stop it


def test_collision_ends_the_current_drive():
    bots = Robots([(0.0, 0.0)], role=ALONE, seed=5)
    for t in range(40):
        out = bots.step(t)
        if out.kind[0] == DRIVE and bots.state.plan_drive[0] > 0:
            break
    bots.collided[0] = True
    out = bots.step(t + 1)
    assert out.kind[0] != DRIVE  # the blocked leg is dropped, a new one starts turning


# -- leaders -----------------------------------------------------------------------------------


def leader_bot() -> Robots:
    bots = Robots([(0.0, 0.0)], role=LEADER)
    bots.leader[:] = 1  # it leads itself (robot id 1)
    return bots


def test_leader_reports_ready_and_executes_the_heading_of_its_swarm_agent():
    bots = leader_bot()
    out = bots.step(0)
    assert out.ready[0] and out.kind[0] == IDLE
    assert out.q[0].tolist() == [0.0, 0.0] and out.phi[0] == 0.0
    heading, leg = -2.0, 0.17
    bots.cmd.update(heading=np.array([heading]), leg=np.array([leg]),
                    answers=np.array([0]), age=np.array([1]))
    kinds, values, ready = [], [], []
    for t in range(1, 20):
        out = bots.step(t)
        kinds.append(int(out.kind[0]))
        values.append(float(out.value[0]))
        ready.append(bool(out.ready[0]))
        bots.cmd["answers"][:] = -1  # a later command answers nothing
    n_rot = math.ceil(abs(heading) / LIM.max_turn - 1e-9)
    n_drive = math.ceil(leg / LIM.max_drive - 1e-9)
    assert kinds[: n_rot + n_drive] == [ROTATE] * n_rot + [DRIVE] * n_drive
    assert sum(values[:n_rot]) == pytest.approx(heading)
    assert sum(values[n_rot: n_rot + n_drive]) == pytest.approx(leg)
    assert max(abs(v) for v in values[:n_rot]) <= LIM.max_turn + 1e-12
    assert max(abs(v) for v in values[n_rot:]) <= LIM.max_drive + 1e-12
    assert not any(ready[: n_rot + n_drive - 1])  # busy while executing
    assert ready[n_rot + n_drive]  # idle again: ready for the next heading
    assert bots.th[0] == pytest.approx(heading)


def test_leader_ignores_an_answer_to_an_older_ready_and_holds_on_leg_zero():
    bots = leader_bot()
    bots.step(0)
    bots.cmd.update(heading=np.array([1.0]), leg=np.array([0.0]), answers=np.array([0]),
                    age=np.array([1]))
    for t in range(1, 6):  # leg 0: hold, stay ready, do not move
        out = bots.step(t)
        assert out.kind[0] == IDLE and out.ready[0]
    bots.cmd.update(leg=np.array([0.2]), answers=np.array([-1]))
    assert bots.step(6).kind[0] == IDLE  # no decision in this command


def test_leader_without_swarm_agent_walks_on_its_own_after_patience():
    bots = leader_bot()
    kinds = [int(bots.step(t).kind[0]) for t in range(LIM.leader_patience + 3)]
    first = next(i for i, k in enumerate(kinds) if k != IDLE)
    assert first == LIM.leader_patience + 1


# -- the motion plan ---------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from([ALONE, FOLLOWER, LEADER]),
       st.lists(st.floats(-1.5, 1.5), min_size=8, max_size=8))
def test_one_motion_per_step_and_drive_only_after_the_turn(seed, role, coords):
    xy = np.array(coords).reshape(4, 2)
    rng = np.random.default_rng(seed)
    bots = Robots(xy, heading=rng.uniform(-3, 3, 4), role=role, seed=seed)
    if role == LEADER:
        bots.leader = bots.rids.copy()
    for t in range(60):
        bots.ir[:] = rng.choice([np.nan, 0.02, 0.1], size=4)
        bots.collided[:] = rng.uniform(size=4) < 0.1
        bots.uwb[:] = rng.uniform(size=4) < 0.8
        bots.cmd.update(heading=rng.uniform(-3, 3, 4), leg=rng.choice([0.0, 0.2], 4),
                        answers=np.full(4, t - 1), age=np.ones(4, np.int64))
        out = bots.step(t)
        for i in range(4):
            k, v = out.kind[i], out.value[i]
            assert k in (DRIVE, ROTATE, IDLE)
            if k == IDLE:
                assert v == 0.0
            elif k == ROTATE:
                assert 0.0 < abs(v) <= LIM.max_turn + 1e-12
            else:
                assert 0.0 < abs(v) <= LIM.max_drive + 1e-12
                assert bots.state.plan_turn[i] == 0.0  # the turn was done before driving
