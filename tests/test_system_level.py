"""System level (Section III-D, Fig. 3): branch / integrate / maintain, and eq. 1.

Swarm tables, statistics and UWB contacts are made by hand, so each test states exactly the
situation the rule of :mod:`swarmrt.agents.system` is about; a property test then drives random
statistics and contacts through many decisions and checks the table stays consistent.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmrt.agents.mobility import mobility_score, motion_agreement, predicted_position
from swarmrt.agents.params import SystemParams
from swarmrt.agents.system import Contacts, SwarmStats, SystemAgent, dead_end, good_directions
from swarmrt.runtime.config import load
from swarmrt.sim.kernels import DRIVE, IDLE, ROTATE

N_ROBOTS = 20
K = 8  # mobility sectors; 0 is the leader's heading
P = replace(SystemParams(), branching=True)
T = P.decision_period


def agent(swarms: list[tuple[int, int, list[int]]], params: SystemParams = P,
          changed: int = -(10**6), n: int = N_ROBOTS) -> SystemAgent:
    """A system agent whose table is ``(sid, leader, members)``, last changed at ``changed``."""
    a = SystemAgent.start(params, n, K, formation=False)
    a.restore(changed, [{"swarm": sid, "leader": lead, "members": m, "agent": k}
                        for k, (sid, lead, m) in enumerate(swarms)])
    return a


def heard(t: int, n: int = N_ROBOTS) -> Contacts:
    """Every robot heard at step t - 1, no UWB contact."""
    c = Contacts.new(n)
    c.heard[:] = t - 1
    return c


def contact(c: Contacts, a: int, b: int, stamp: int, rng: float = 1.0) -> None:
    c.stamp[a, b], c.range[a, b] = stamp, rng


OPEN = 0.92
"""Openness of a sector nothing was seen in (mu at P_d = 1)."""
CLOSED = 0.2
BACK = math.pi
"""The way the swarm came: straight behind its leader (sector 4 of 8)."""


def stats(members, sectors=None, scores=None, sector_scores=None, mean: float = 0.8,
          stamp: int = 0, closed=(), back: float = BACK) -> SwarmStats:
    """Statistics of a swarm whose ``closed`` sectors hold obstacles, all others open."""
    m = np.asarray(members, dtype=np.int64)
    sec = np.zeros(len(m), np.int64) if sectors is None else np.asarray(sectors, np.int64)
    sc = np.full(len(m), 0.8) if scores is None else np.asarray(scores, float)
    ss = np.full(K, np.nan)
    for k, v in (sector_scores or {}).items():
        ss[k] = v
    openness = np.full(K, OPEN)
    openness[list(closed)] = CLOSED
    return SwarmStats(stamp, m, sec, sc, ss, mean, openness, back)


def table(a: SystemAgent) -> dict[int, tuple[int, list[int]]]:
    return {s.sid: (s.leader, sorted(s.members)) for s in a.swarms.values()}


def check_table(a: SystemAgent) -> None:
    """One leader per swarm, among its members; every robot in at most one swarm."""
    placed: list[int] = []
    for s in a.swarms.values():
        assert s.members, s
        assert s.leader in s.members
        assert len(set(s.members)) == len(s.members)
        placed += s.members
    assert len(placed) == len(set(placed))
    assert all(0 <= r < a.n_robots for r in placed)
    leaders = [s.leader for s in a.swarms.values()]
    assert len(leaders) == len(set(leaders))
    agents = [s.agent for s in a.swarms.values()]
    assert len(agents) == len(set(agents))
    plan = a.plan()
    assert [e["swarm"] for e in plan] == sorted(a.swarms)


# -- eq. 1 and its ingredients -----------------------------------------------------------------


@settings(deadline=None)
@given(*(st.floats(-10, 10) for _ in range(6)))
def test_mobility_score_is_the_weighted_sum(c, m, e, alpha, beta, gamma):
    assert mobility_score(c, m, e, alpha, beta, gamma) == pytest.approx(
        alpha * c + beta * m + gamma * e, abs=1e-9)


def test_default_weights_make_collisions_lower_and_motion_raise_the_score():
    p = SystemParams()
    free = mobility_score(0.0, 1.0, 0.5, p.alpha, p.beta, p.gamma)
    stuck = mobility_score(0.8, 0.1, 0.0, p.alpha, p.beta, p.gamma)
    assert free > p.good_score > stuck


def test_motion_agreement_is_one_when_motion_matches_and_falls_with_the_error():
    assert motion_agreement(0.0, 0.0, 0.04) == 1.0
    assert motion_agreement(0.04, 0.0, 0.04) == pytest.approx(math.exp(-1))
    errs = np.linspace(0, 0.2, 11)
    m = [motion_agreement(e, 0.0, 0.04) for e in errs]
    assert np.all(np.diff(m) < 0)
    assert motion_agreement(0.03, 0.04, 0.04) == pytest.approx(motion_agreement(0.05, 0.0, 0.04))


def test_predicted_position_follows_own_and_leader_odometry():
    # A robot at (0.3, 0) heading +90 deg (phi = -90 deg) drives 5 cm: it goes to (0.3, 0.05).
    x, y = predicted_position(0.3, 0.0, -math.pi / 2, DRIVE, 0.05, IDLE, 0.0)
    assert (x, y) == pytest.approx((0.3, 0.05))
    # The leader drives 5 cm: the robot, idle, is 5 cm further back in the leader's frame.
    assert predicted_position(0.3, 0.0, 0.0, IDLE, 0.0, DRIVE, 0.05) == pytest.approx((0.25, 0))
    # The leader turns left 90 deg: what was ahead is now on its right.
    x, y = predicted_position(0.3, 0.0, 0.0, IDLE, 0.0, ROTATE, math.pi / 2)
    assert (x, y) == pytest.approx((0.0, -0.3))


def test_contacts_record_keeps_the_latest_stamp_and_range():
    c = Contacts.new(4)
    c.record(np.array([1, 2, 3]), np.array([5, 6, 7]), np.array([0, -1, 9]),
             np.array([0.7, np.nan, 0.2]))
    assert c.heard.tolist() == [0, 5, 6, 7]
    assert c.stamp[1, 0] == 5 and c.range[1, 0] == 0.7
    assert (c.stamp[2] == -1).all() and (c.stamp[3] == -1).all()  # no target / unknown id
    c.record(np.array([1]), np.array([3]), np.array([-1]), np.array([np.nan]))
    assert c.heard[1] == 5  # an older report does not move 'heard' back


# -- good directions ---------------------------------------------------------------------------

ARM_L, ARM_R, AHEAD, BEHIND = 2, 6, 0, 4
"""Mobility sectors of a leader at a T-junction, facing its far wall: the left and right
arms, the wall ahead, the corridor it came along."""


def junction(good: float = 0.8, n: int = N_ROBOTS) -> SwarmStats:
    """A leader at a T-junction: members out in both arms and back down the corridor, the
    wall ahead (and its corners) closed."""
    k = min(5, (n - 1) // 2)  # members out in each arm: 1..k left, k+1..2k right
    sectors = [-1] + [ARM_L] * k + [ARM_R] * k + [BEHIND] * (n - 1 - 2 * k)
    return stats(range(n), sectors, None, {ARM_L: good, ARM_R: good, BEHIND: 0.7},
                 closed=(7, AHEAD, 1))


def test_a_t_junction_shows_two_directions_and_a_corridor_one():
    assert good_directions(junction(), P) == [[ARM_L], [ARM_R]]
    corridor = stats(range(20), [-1] + [AHEAD] * 4 + [BEHIND] * 15, None,
                     {AHEAD: 0.9, BEHIND: 0.8}, closed=(1, 2, 3, 5, 6, 7))
    assert good_directions(corridor, P) == [[AHEAD]]
    bend = stats(range(20), [-1] + [ARM_L] * 4 + [BEHIND] * 15, None,
                 {ARM_L: 0.9, BEHIND: 0.8}, closed=(7, 0, 1, 5, 6))
    assert good_directions(bend, P) == [[ARM_L]]  # a corner: one way on


def test_open_space_is_one_direction_whatever_is_scored():
    everywhere = stats(range(20), [-1] + [k % K for k in range(19)], None,
                       {k: 0.9 for k in range(K)})
    assert good_directions(everywhere, P) == [[6, 7, 0, 1, 2]]  # all round but the way back
    gaps = stats(range(20), [-1] + [1] * 9 + [7] * 10, None, {1: 0.9, 7: 0.9})
    assert len(good_directions(gaps, P)) == 1  # sectors nobody is in do not separate


def test_a_wall_or_members_held_in_the_core_separate_directions():
    walled = stats(range(20), [-1] + [1] * 9 + [7] * 10, None, {1: 0.9, 7: 0.9}, closed=(0,))
    assert good_directions(walled, P) == [[1, 2], [6, 7]]
    held = stats(range(20), [-1] + [1] * 9 + [7] * 9 + [0], None, {1: 0.9, 7: 0.9})
    assert good_directions(held, P) == [[1, 2], [6, 7]]  # robot 19 ahead, but not out there


def test_poorly_scored_or_closed_sectors_are_no_direction():
    assert good_directions(junction(good=P.good_score - 0.01), P) == []
    st_ = junction()
    st_.openness[ARM_R] = P.open_score - 0.01
    assert good_directions(st_, P) == [[ARM_L]]


def test_the_way_back_is_no_direction_and_a_swarm_that_has_not_travelled_has_none():
    st_ = junction()
    st_.sector_scores[BEHIND] = 2.0
    assert all(BEHIND not in run for run in good_directions(st_, P))
    assert good_directions(replace(junction(), back=math.nan), P) == []


def test_without_needing_a_score_every_open_run_nobody_is_stuck_in_is_a_direction():
    loose = replace(P, direction_needs_score=False)
    # a corridor, its sides unseen: members only behind and in the core (sector 0 unscored)
    unseen = stats(range(20), [-1] + [0] * 3 + [BEHIND] * 16, None, {BEHIND: 0.8})
    assert good_directions(unseen, P) == []  # nobody seen moving out ahead: no direction
    assert good_directions(unseen, loose) == [[1, 2], [6, 7]]  # the unseen sides
    # a member stuck in an arm makes it no direction; one moving freely there is not needed
    st_ = junction()
    st_.sector_scores[ARM_R] = P.good_score - 0.01
    assert good_directions(st_, loose) == [[ARM_L]]
    assert good_directions(junction(good=P.good_score - 0.01), loose) == []
    assert good_directions(replace(junction(), back=math.nan), loose) == []


# -- branch ------------------------------------------------------------------------------------


def poses(c: Contacts, leader: int, where: dict[int, tuple[float, float, float]],
          stamp: int) -> None:
    """Reported positions (x, y, phi) of robots in ``leader``'s frame at ``stamp``."""
    rid = np.array(list(where), dtype=np.int64)
    xyphi = np.array(list(where.values()), dtype=float).reshape(-1, 3)
    c.record_poses(rid, np.full(len(rid), stamp), np.full(len(rid), leader), xyphi[:, :2],
                   xyphi[:, 2])


def test_a_swarm_at_a_t_junction_branches_into_the_other_arm():
    a = agent([(0, 0, list(range(N_ROBOTS)))])
    a.next_id = 7  # ids are never reused: the new swarm gets a fresh one
    c = heard(T)
    arm_r = {m: (0.1 * m - 0.2, -0.5 - 0.05 * m, 0.3) for m in range(6, 11)}
    arm_l = {m: (0.1, 0.5 + 0.05 * m, 0.0) for m in range(1, 6)}
    poses(c, 0, {**arm_l, **arm_r}, T - 1)
    events = a.step(T, c, {0: junction()})
    check_table(a)
    assert [e.kind for e in events] == ["branch"]
    e = events[0]
    assert (e.step, e.swarm) == (T, 7)
    new, old = a.swarms[7], a.swarms[0]
    assert set(range(6, 11)) <= set(new.members)  # the right arm's members go
    assert set(range(1, 6)).isdisjoint(new.members)  # the left arm's stay
    assert len(new.members) == N_ROBOTS // 2 and old.leader == 0
    assert new.leader == 10  # the one farthest out in its arm
    assert f"toward sectors [{ARM_R}]" in e.detail and f"keeps [{ARM_L}]" in e.detail
    assert "s_m 0.80" in e.detail and "back 180 deg" in e.detail and "robot 10 leads" in e.detail
    assert len(e.detail) <= 256
    # the new swarm heads on out of its arm (away from the old leader, in its own frame) and
    # the old one towards the members it kept
    x, y, phi = arm_r[10]
    assert new.toward == (T - 1, pytest.approx(math.atan2(y, x) + phi))
    centre = np.mean([arm_l[m][:2] for m in range(1, 6)], axis=0)
    assert old.toward == (T - 1, pytest.approx(math.atan2(centre[1], centre[0])))
    entry = next(e for e in a.plan() if e["swarm"] == 7)
    assert entry["toward"] == [T - 1, pytest.approx(math.atan2(y, x) + phi)]
    assert min(len(s.members) for s in a.swarms.values()) >= P.th_i
    assert a.swarms[7].agent != a.swarms[0].agent
    assert a.next_id == 8


@pytest.mark.parametrize("case", ["one arm", "small swarm", "method A", "not a decision step",
                                  "split too small", "not travelled", "open space"])
def test_no_branch_without_every_condition(case):
    members = list(range(N_ROBOTS))
    st_ = junction()
    params, t = P, T
    if case == "one arm":
        st_.openness[ARM_R] = CLOSED
    elif case == "small swarm":
        members = list(range(P.th_b - 1))
        st_ = junction(n=P.th_b - 1)
    elif case == "method A":
        params = replace(P, branching=False)
    elif case == "not a decision step":
        t = T + 1
    elif case == "split too small":
        params = replace(P, th_i=N_ROBOTS // 2 + 1)
    elif case == "not travelled":
        st_ = replace(st_, back=math.nan)
    elif case == "open space":
        st_.openness[:] = OPEN
    a = agent([(0, 0, members)], params)
    assert a.step(t, heard(t), {0: st_}) == []
    assert table(a) == {0: (0, members)}


def test_a_branch_without_reported_positions_names_no_direction():
    a = agent([(0, 0, list(range(N_ROBOTS)))])
    a.step(T, heard(T), {0: junction()})
    assert len(a.swarms) == 2
    assert all(s.toward is None for s in a.swarms.values())
    assert [e["toward"] for e in a.plan()] == [None, None]


# -- integrate (merge) -------------------------------------------------------------------------


def small_and_big(changed: int = -(10**6), small: int = P.th_i) -> SystemAgent:
    return agent([(0, 0, list(range(10))), (1, 10, list(range(10, 10 + small)))],
                 changed=changed)


def test_small_swarm_in_uwb_contact_merges_into_the_other():
    a = small_and_big()
    c = heard(T)
    contact(c, 10, 0, T - 1, 1.2)
    events = a.step(T, c, {})
    check_table(a)
    assert table(a) == {0: (0, list(range(10 + P.th_i)))}
    assert [(e.step, e.kind, e.swarm) for e in events] == [(T, "merge", 1)]
    assert f"c_r={P.th_i} <= th_i={P.th_i}" in events[0].detail
    assert "met swarm 0" in events[0].detail and "1.20 m" in events[0].detail


def test_a_swarm_above_th_i_meeting_another_keeps_exploring():
    a = small_and_big(small=P.th_i + 1)
    c = heard(T)
    contact(c, 10, 0, T - 1, 0.5)
    assert a.step(T, c, {1: stats(range(10, 16))}) == []
    assert sorted(a.swarms) == [0, 1]


def test_contact_measured_by_the_other_leader_counts_too():
    a = small_and_big()
    c = heard(T)
    contact(c, 0, 10, T - 1, 0.9)
    a.step(T, c, {})
    assert list(a.swarms) == [0]


@pytest.mark.parametrize("how", ["none", "too far", "too old", "a follower, not the leader"])
def test_no_merge_without_contact(how):
    a = small_and_big()
    c = heard(T)
    if how == "too far":
        contact(c, 10, 0, T - 1, P.contact_range + 0.1)
    elif how == "too old":
        contact(c, 10, 0, T - P.contact_memory - 1, 0.5)
    elif how == "a follower, not the leader":
        contact(c, 10, 3, T - 1, 0.5)
    assert a.step(T, c, {}) == []
    assert sorted(a.swarms) == [0, 1]


def test_merge_goes_to_the_nearest_swarm_in_contact():
    a = agent([(0, 0, list(range(6))), (1, 6, list(range(6, 12))), (2, 12, [12, 13])])
    c = heard(T)
    contact(c, 12, 0, T - 1, 1.0)
    contact(c, 12, 6, T - 1, 0.6)
    a.step(T, c, {})
    assert table(a)[1] == (6, [6, 7, 8, 9, 10, 11, 12, 13])
    assert table(a)[0] == (0, list(range(6)))


DEAD_END = tuple(k for k in range(K) if k != BEHIND)
"""A dead end: everything closed but the way back."""


def test_a_swarm_at_a_dead_end_merges_into_a_swarm_it_meets_after_dead_end_steps():
    a = agent([(0, 0, list(range(10))), (1, 10, list(range(10, 20)))])  # both > th_i
    stuck = {1: stats(range(10, 20), closed=DEAD_END)}
    merged_at = None
    for t in range(T, 12 * T, T):
        c = heard(t)
        contact(c, 10, 0, t - 1, 1.0)
        if a.step(t, c, stuck):
            merged_at = t
            break
    assert merged_at == T + math.ceil(P.dead_end_steps / T) * T  # dead end since the first
    e = a.events[-1]
    assert e.kind == "merge" and "dead end" in e.detail and "met swarm 0" in e.detail
    assert table(a) == {0: (0, list(range(20)))}


def test_a_dead_end_is_judged_outside_the_way_back_only():
    assert dead_end(stats(range(10), closed=DEAD_END), P)
    assert not dead_end(stats(range(10), closed=DEAD_END[:-1]), P)  # one way on is open
    assert not dead_end(stats(range(10), closed=DEAD_END, back=math.nan), P)


def test_dead_end_clock_restarts_when_a_way_on_opens():
    a = agent([(0, 0, list(range(10))), (1, 10, list(range(10, 20)))])
    for t in range(T, 12 * T, T):
        closed = DEAD_END if t != 3 * T else DEAD_END[:-1]
        c = heard(t)
        contact(c, 10, 0, t - 1, 1.0)
        if a.step(t, c, {1: stats(range(10, 20), closed=closed)}):
            break
    assert a.events[-1].step == 4 * T + math.ceil(P.dead_end_steps / T) * T


def test_a_dead_end_without_a_swarm_in_contact_is_left_alone():
    a = agent([(0, 0, list(range(10))), (1, 10, list(range(10, 20)))])
    for t in range(T, 12 * T, T):
        assert a.step(t, heard(t), {1: stats(range(10, 20), closed=DEAD_END)}) == []


def test_cooldown_after_a_change_is_respected():
    a = small_and_big(changed=0)
    times = []
    for t in range(T, P.cooldown + 3 * T, T):
        c = heard(t)
        contact(c, 10, 0, t - 1, 1.0)
        if a.step(t, c, {}):
            times.append(t)
    assert times == [math.ceil(P.cooldown / T) * T]


def test_a_branched_swarm_does_not_branch_again_during_cooldown():
    a = agent([(0, 0, list(range(N_ROBOTS)))])
    a.step(T, heard(T), {0: junction()})
    assert len(a.swarms) == 2
    kept = a.swarms[0].members
    a.params = replace(P, th_b=len(kept), th_i=2)
    again = replace(junction(n=len(kept)), members=np.array(kept))
    for t in range(2 * T, P.cooldown + T, T):
        assert a.step(t, heard(t), {0: again}) == [], t
    events = a.step(T + P.cooldown, heard(T + P.cooldown), {0: again})
    assert [e.kind for e in events] == ["branch"]


# -- maintain ----------------------------------------------------------------------------------


def test_lost_robots_leave_and_a_lost_leader_is_replaced_by_the_best_scored():
    a = agent([(0, 0, list(range(10)))], params=replace(P, branching=False))
    t = 100
    c = heard(t)
    c.heard[[0, 4]] = t - P.lost_after - 1  # the leader and robot 4 went silent
    c.heard[5] = t - P.lost_after  # just within the limit: still in
    scores = [0.5] * 10
    scores[7] = 0.9
    events = a.step(t, c, {0: stats(range(10), scores=scores)})
    check_table(a)
    assert table(a) == {0: (7, [1, 2, 3, 5, 6, 7, 8, 9])}
    assert [e.kind for e in events] == ["lost", "leader"]
    assert "[0, 4]" in events[0].detail and "robot 7 leads" in events[1].detail


def test_a_swarm_whose_members_are_all_lost_dissolves():
    a = agent([(0, 0, list(range(10))), (1, 10, [10, 11, 12, 13])])
    t = 100
    c = heard(t)
    c.heard[10:14] = 0
    events = a.step(t, c, {})
    assert sorted(a.swarms) == [0]
    assert [e.kind for e in events] == ["lost", "dissolve"]


def test_lone_robot_in_contact_joins_and_a_far_one_does_not():
    a = agent([(0, 0, list(range(10)))], params=replace(P, branching=False))
    c = heard(T)
    contact(c, 12, 0, T - 1, 0.5)
    contact(c, 13, 0, T - 1, P.contact_range + 0.5)
    events = a.step(T, c, {})
    assert table(a) == {0: (0, [*range(10), 12])}
    assert [(e.kind, e.swarm) for e in events] == [("join", 0)]
    assert "robot 12" in events[0].detail


def test_a_lost_robot_does_not_rejoin():
    a = agent([(0, 0, list(range(10)))])
    t = 100
    c = heard(t)
    c.heard[12] = 0
    contact(c, 12, 0, t - 1, 0.5)
    a.step(t, c, {})
    assert 12 not in a.swarms[0].members


def test_random_method_starts_with_no_swarm_and_nobody_joins():
    a = SystemAgent.start(P, N_ROBOTS, K, formation=False)
    c = heard(T)
    contact(c, 3, 4, T - 1, 0.2)
    assert a.step(T, c, {}) == [] and a.swarms == {}


def forming(swarms: list[tuple[int, int, list[int]]], params: SystemParams = P) -> SystemAgent:
    """:func:`agent` for a run with a formation (Methods A, B, C), where swarms may form."""
    a = agent(swarms, params)
    a.reform = params.reform
    return a


def test_after_every_swarm_dissolved_one_forms_per_decision_and_robots_join_it():
    a = forming([(0, 0, list(range(N_ROBOTS)))])
    c = heard(T)
    c.heard[:] = 0  # a radio outage: nobody heard for longer than lost_after
    t = P.lost_after + 2 * T
    assert [e.kind for e in a.step(t, c, {})] == ["lost", "dissolve"] and a.swarms == {}
    back = t + T  # the radio is back: everyone is heard again, and alone
    for t in range(back, back + P.reform_wait, T):  # a contact may yet be heard: wait
        c.heard[:] = t - 1
        assert a.step(t, c, {}) == [] and a.swarms == {}
    t = back + P.reform_wait
    c.heard[:] = t - 1
    events = a.step(t, c, {})
    assert [(e.kind, e.swarm) for e in events] == [("form", 1)]  # one swarm, a fresh id
    assert table(a) == {1: (0, [0])} and "robot 0" in events[0].detail
    contact(c, 5, 0, t, 0.8)  # robot 5 ranges to the new leader; 9 is far from everyone
    t += T
    c.heard[:] = t - 1
    events = a.step(t, c, {})
    assert [(e.kind, e.swarm) for e in events] == [("join", 1), ("form", 2)]
    assert table(a) == {1: (0, [0, 5]), 2: (1, [1])}  # robot 1, the lowest in no swarm


def test_a_robot_back_from_a_burst_joins_when_its_late_contact_arrives_instead_of_founding():
    a = forming([(0, 0, list(range(N_ROBOTS)))])
    t = P.lost_after + 2 * T
    c = heard(t)
    c.heard[7] = 0  # robot 7's reports were lost in a burst
    assert [e.kind for e in a.step(t, c, {})] == ["lost"] and 7 not in a.swarms[0].members
    lost_at = t
    for t in range(lost_at + T, lost_at + P.reform_wait, T):  # heard, near no leader yet
        c.heard[:] = t - 1
        assert a.step(t, c, {}) == []
    t = lost_at + P.reform_wait
    contact(c, 7, 0, t - 15, 0.6)  # its contact with its old leader arrives, late
    c.heard[:] = t - 1
    assert [e.kind for e in a.step(t, c, {})] == ["join"] and 7 in a.swarms[0].members
    # without the wait, it founded a one-robot swarm at once (to merge again later)
    eager = forming([(0, 0, list(range(N_ROBOTS)))], params=replace(P, reform_wait=0))
    t = P.lost_after + 2 * T
    c = heard(t)
    c.heard[7] = 0
    eager.step(t, c, {})
    c.heard[:] = t + T - 1
    assert [e.kind for e in eager.step(t + T, c, {})] == ["form"]


def test_swarms_form_only_up_to_the_cap_and_not_in_method_a_beside_a_swarm():
    a = forming([(0, 0, list(range(10)))], params=replace(P, branching=False))
    b = forming([(k, 4 * k, [4 * k]) for k in range(P.swarm_agents)])
    for t in range(2 * T, 2 * T + P.reform_wait + 3 * T, T):
        a.step(t, heard(t), {})
        b.step(t, heard(t), {})
    assert sorted(a.swarms) == [0]  # Method A: one swarm at most; robots 10-19 stay alone
    assert len(b.swarms) == P.swarm_agents
    c = forming([(0, 0, list(range(10)))])
    for t in range(2 * T, 2 * T + P.reform_wait + 3 * T, T):
        c.step(t, heard(t), {})
    assert len(c.swarms) == P.swarm_agents  # Method B: swarms form up to the cap


def test_without_reform_a_dissolved_swarm_never_forms_again():
    a = forming([(0, 0, [0, 1])], params=replace(P, reform=False))
    c = heard(T)
    c.heard[:] = 0
    a.step(P.lost_after + 2 * T, c, {})
    c.heard[:] = P.lost_after + 3 * T - 1
    assert a.step(P.lost_after + 3 * T, c, {}) == [] and a.swarms == {}


# -- invariants under random inputs ------------------------------------------------------------


@st.composite
def scenarios(draw):
    n = draw(st.integers(4, 14))
    steps = draw(st.integers(5, 25))
    seed = draw(st.integers(0, 2**32 - 1))
    params = replace(P, th_b=draw(st.integers(3, 8)), th_i=draw(st.integers(0, 2)),
                     cooldown=draw(st.sampled_from([0, 10, 30])), decision_period=10,
                     dead_end_steps=draw(st.sampled_from([0, 20])),
                     lost_after=draw(st.sampled_from([10, 30])))
    return n, steps, seed, params


@settings(max_examples=60, deadline=None)
@given(scenarios())
def test_random_decisions_keep_one_leader_per_swarm_and_one_swarm_per_robot(scenario):
    n, steps, seed, params = scenario
    rng = np.random.default_rng(seed)
    a = SystemAgent.start(params, n, K)
    c = Contacts.new(n)
    seen_ids = set(a.swarms)
    for k in range(1, steps + 1):
        t = k * params.decision_period
        alive = rng.uniform(size=n) < 0.75
        c.heard[alive] = t - 1
        for _ in range(rng.integers(0, 2 * n)):
            x, y = rng.integers(0, n, 2)
            if x != y:
                contact(c, x, y, t - int(rng.integers(1, 60)), float(rng.uniform(0, 3)))
        st_ = {}
        for sid, s in a.swarms.items():
            members = list(s.members)
            if rng.uniform() < 0.3 and members:  # stale statistics: an older member list
                members = members[: max(1, len(members) - 1)]
            ss = rng.uniform(-0.5, 1.5, K)
            ss[rng.uniform(size=K) < 0.3] = np.nan
            st_[sid] = SwarmStats(t - 1, np.array(members, np.int64),
                                  rng.integers(-1, K, len(members)),
                                  rng.uniform(-1, 2, len(members)), ss,
                                  float(rng.uniform(-0.5, 1.0)), rng.uniform(0, 1, K),
                                  float(rng.choice([np.nan, rng.uniform(-3, 3)])))
        before = set(a.swarms)
        events = a.step(t, c, st_)
        check_table(a)
        for e in events:
            assert e.step == t
            assert e.kind in ("lost", "leader", "dissolve", "join", "merge", "branch",
                              "failover", "form")
            if e.kind in ("branch", "form"):
                assert e.swarm not in seen_ids  # a fresh, never used swarm id
            if e.kind == "branch":
                assert len(a.swarms[e.swarm].members) >= max(params.th_i, 2)
        assert len(a.swarms) <= (params.swarm_agents if params.branching else 1) \
            or not [e for e in events if e.kind == "form"]
        new_ids = set(a.swarms) - before
        assert not new_ids & seen_ids
        seen_ids |= new_ids


# -- eq. 7's action chosen by a policy (Method C, [actions] system = "eq7") --------------------


def corridor_stats(n: int = N_ROBOTS) -> SwarmStats:
    """A swarm in a corridor whose sides nobody has scored: members only behind and held in
    the core ahead, so no direction is good and the rule does not branch; its two open
    sides are directions once a score is not needed."""
    return stats(range(n), [-1] + [AHEAD] * 3 + [BEHIND] * (n - 4), None, {BEHIND: 0.8})


def test_maintain_keeps_a_junction_swarm_whole_that_the_rule_would_split():
    a = agent([(0, 0, list(range(N_ROBOTS)))])
    assert a.step(T, heard(T), {0: junction()}, directive="maintain") == []
    assert table(a) == {0: (0, list(range(N_ROBOTS)))}


def test_a_chosen_branch_splits_where_the_rule_would_wait_for_evidence():
    st_ = corridor_stats()
    assert len(good_directions(st_, P)) < 2
    assert agent([(0, 0, list(range(N_ROBOTS)))]).step(T, heard(T), {0: st_}) == []
    a = agent([(0, 0, list(range(N_ROBOTS)))])
    events = a.step(T, heard(T), {0: st_}, directive="branch")
    check_table(a)
    assert [e.kind for e in events] == ["branch"]
    assert events[0].detail.startswith("pi_s chose branch, open directions: swarm 0 (20 robots)")
    assert min(len(s.members) for s in a.swarms.values()) >= P.th_i


def test_a_chosen_branch_takes_the_largest_swarm_once_and_keeps_the_size_bounds():
    big, small = list(range(12)), list(range(12, 20))
    a = agent([(0, 0, big), (1, 12, small)])
    st_ = {0: junction(n=12), 1: replace(junction(n=8), members=np.arange(12, 20))}
    events = a.step(T, heard(T), st_, directive="branch")
    assert [(e.kind, e.detail.split(" (")[0]) for e in events] == \
        [("branch", "pi_s chose branch: swarm 0")]
    assert len(a.swarms) == 3
    lone = agent([(0, 0, list(range(P.th_b - 1)))])  # c_r < th_b: no branch, chosen or not
    assert lone.step(T, heard(T), {0: junction(n=P.th_b - 1)}, directive="branch") == []


def test_a_chosen_integrate_merges_the_smallest_swarm_in_contact_whatever_its_size():
    table3 = [(0, 0, list(range(8))), (1, 8, list(range(8, 14))), (2, 14, list(range(14, 20)))]
    c = heard(T)
    contact(c, 8, 0, T - 1, 1.0)
    contact(c, 14, 0, T - 1, 1.1)
    assert agent(table3).step(T, c, {}) == []  # c_r = 6 > th_i: the rule keeps them
    a = agent(table3)
    events = a.step(T, c, {}, directive="integrate")
    check_table(a)
    assert [(e.kind, e.swarm) for e in events] == [("merge", 1)]  # one merge, the lowest id
    assert events[0].detail.startswith("pi_s chose integrate: swarm 1 (6 robots) met swarm 0")
    assert sorted(a.swarms) == [0, 2]


def test_an_unknown_directive_is_refused():
    with pytest.raises(ValueError, match="directive must be one of"):
        agent([(0, 0, list(range(N_ROBOTS)))]).step(T, heard(T), {}, directive="split")


def test_an_event_detail_too_long_for_the_plan_message_is_cut_to_fit():
    from swarmrt.agents.system import DETAIL_MAX, Event
    from swarmrt.runtime.bus.codec import decode, encode

    e = Event(10, "branch", 1, "x" * 400)
    assert len(e.detail) == DETAIL_MAX and e.detail.endswith("...")
    assert Event(10, "merge", 1, "short").detail == "short"
    plan = decode(encode("plan", step=10, swarms=[], events=[e.as_dict()], thresholds=None))
    assert plan["events"][0]["detail"] == e.detail


def test_a_restarted_system_agent_keeps_no_more_swarms_than_the_pool_serves():
    """Robots that heard different plans may report more swarms than there are swarm agents;
    the rebuilt table keeps the largest (ties: the lower id) and leaves the rest in no swarm."""
    from swarmrt.agents.roles import SystemAgentRole

    cfg = load(None, {"system": {"swarm_agents": 2}})
    sizes = {0: 3, 4: 6, 7: 6, 9: 5}  # swarm id -> robots believing in it
    reports, rid = {}, 0
    for sid, size in sizes.items():
        for k in range(size):
            reports[rid] = {"swarm": sid, "leader": rid - k, "robot": rid}
            rid += 1
    role = SystemAgentRole(cfg)
    role.resume(50, reports, {0, 1, 2})
    plan = role.agent.plan()
    assert [e["swarm"] for e in plan] == [4, 7]
    assert [len(e["members"]) for e in plan] == [6, 6]
    assert [e["agent"] for e in plan] == [0, 1]
