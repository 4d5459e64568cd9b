"""Individual level: what one robot does with its sensors and the radio messages it has.

A robot has no map and no absolute position. It knows its role (leader, follower or alone)
and its swarm's size from the latest system plan it received, its leader's relative position
from UWB, and its swarm-mates' leader-frame positions from its swarm agent's broadcast.

- Alone: a random walk (straight legs of random length, random turns, stop at obstacles).
- Follower: probabilistic density control (:func:`pdc_acceptance`): propose a short move in
  a random direction and accept it by a Metropolis rule on local density with a cohesion
  energy around the leader; walk back towards the leader when farther than the cohesion
  radius, which grows with the swarm (:func:`cohesion_radius`); step out of the leader's path
  first (:func:`in_leader_path`).
- Leader: when idle it reports ``ready``; its swarm agent answers with a heading and a leg
  length (0: hold, let the swarm gather); the leader turns to it and drives the leg, and its
  followers make the same displacement, once per leg: the agent repeats an answer the leader
  has not taken yet (the radio may have lost it), and a follower does not take a leg whose
  ``answers`` it has already followed. Our first reading took every command with a leg as a
  new one: over a link with a delay of d steps the agent answered the leader's ready reports
  of the round trip again with other headings, the leader drove the first, its followers
  drove them all, and the swarm came apart (in the study, docs/study.md, a delay of 2 steps
  took Method A's median in Environment B from 23.5% to 14.6%; with this rule, to 21.6%).
  A drive stopped by one of its own members (:func:`member_ahead`) waits for it to step
  aside, for at most ``yield_wait`` steps, once the turn is done (a member ahead of the old
  heading is no reason to wait: our first reading waited before each part of the turn).
  Without any swarm command for ``leader_patience`` steps it walks on its own.

The paper says PDC "suppresses congestion in high-density regions" and keeps the swarm
cohesive; it gives no radii. Our first reading (a fixed 0.6 m cohesion radius, followers that
ignore the leader's way, a leader that ends its leg at any IR reading) packed 19 followers
round a leader parked in a corner: every drive stopped at a follower, coverage froze. The
three rules above are how we read "suppresses congestion" so that it holds at any swarm size.

Motion is a small plan (a turn, then a drive) executed over steps, because the robot either
rotates or drives in a step, never both. Followers may drive backwards rather than turn
around. :func:`robot_step` runs the whole level for any number of robots at once; a robot
process calls it for itself, the batched runner for all robots of all worlds — the same
compiled code, hence the same numbers.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from swarmrt.sim.jit import njit
from swarmrt.sim.kernels import DRIVE, IDLE, NO_TARGET, ROTATE, wrap
from swarmrt.sim.rng import Stream, uniform_at

ALONE, FOLLOWER, LEADER = 0, 1, 2
"""Robot roles, as in the system plan and in reports."""

_WALK = np.uint64(Stream.RANDOM_WALK)
_PDC = np.uint64(Stream.PDC)


class RobotLimits(NamedTuple):
    """Motion limits and individual-level parameters, flattened for the kernel."""

    max_drive: float
    max_turn: float
    radius: float
    stop_distance: float
    walk_min: float
    walk_max: float
    cohesion_factor: float
    pdc_step: float
    pdc_radius: float
    pdc_clearance: float
    pdc_cohesion_gain: float
    return_spread: float
    path_length: float
    path_width: float
    yield_wait: int
    member_margin: float
    leader_patience: int
    uwb_patience: int
    radio_patience: int


class RobotState(NamedTuple):
    """Per-robot memory between steps (arrays of length M, updated in place)."""

    plan_turn: np.ndarray
    """Rotation still to do (rad)."""
    plan_drive: np.ndarray
    """Distance still to drive (m); negative drives backwards."""
    last_fix: np.ndarray
    """Last step with a UWB fix on the leader (-1: never)."""
    ready_since: np.ndarray
    """Leader: step since which it waits for a heading (-1: busy)."""
    waited: np.ndarray
    """Leader: steps its current drive has waited for a member in its way."""
    followed: np.ndarray
    """Follower: the ready report its last leg answered (the command's ``answers``; -1:
    none); a command repeating it is not another leg."""
    followed_leader: np.ndarray
    """Follower: the leader whose leg that was."""

    @staticmethod
    def new(m: int) -> RobotState:
        """Fresh state for ``m`` robots."""
        return RobotState(np.zeros(m), np.zeros(m), np.full(m, -1, np.int64),
                          np.full(m, -1, np.int64), np.zeros(m, np.int64),
                          np.full(m, -1, np.int64), np.full(m, -1, np.int64))


class RobotSenses(NamedTuple):
    """One step's own sensing of each robot slot, as :func:`robot_step` takes it."""

    ir: np.ndarray
    """IR range ahead (m; NaN: nothing in range)."""
    collided: np.ndarray
    uwb_target: np.ndarray
    """Robot it ranged to (NO_TARGET: none)."""
    uwb_range: np.ndarray
    """Range to it (m; NaN: no reading)."""
    uwb_bearing: np.ndarray
    """Its bearing in the robot's frame (rad)."""
    uwb_rel_heading: np.ndarray
    """Its heading relative to the robot's (rad)."""
    alive: np.ndarray


class RobotHeard(NamedTuple):
    """What each robot slot heard over the radio, as :func:`robot_step` takes it."""

    swarm: np.ndarray
    """The swarm it believes it is in (-1: none); reported, not used by the kernel."""
    role: np.ndarray
    leader: np.ndarray
    size: np.ndarray
    """The number of members of that swarm in its plan (0: none)."""
    radio_age: np.ndarray
    """Steps since the newest plan or swarm command it holds was stamped."""
    heading: np.ndarray
    """Its swarm command: heading, leg length and the leader report it answers."""
    leg: np.ndarray
    answers: np.ndarray
    cmd_age: np.ndarray
    """Steps since that command was stamped (-1: none)."""
    nbr_ptr: np.ndarray
    """CSR per slot: its swarm-mates' leader-frame positions from the broadcast."""
    nbr_xy: np.ndarray
    contact_ptr: np.ndarray
    """CSR per slot: the leaders it ranges to for contacts."""
    contact_ids: np.ndarray


class RobotDecision(NamedTuple):
    """What :func:`robot_step` writes for each robot slot: its command and its report."""

    kind: np.ndarray
    """Command: IDLE, ROTATE or DRIVE."""
    value: np.ndarray
    """Command amount (rad or m)."""
    target: np.ndarray
    """Robot to range to next (NO_TARGET: none)."""
    mode: np.ndarray
    """Report: the role it acted in."""
    ready: np.ndarray
    """Report: a leader waiting for a heading."""
    q: np.ndarray
    """Report: leader-frame position (NaN: no fix)."""
    phi: np.ndarray
    """Report: heading relative to the leader (NaN: no fix)."""
    contact: np.ndarray
    """Report: (leader id, range) for the system agent; (NO_TARGET, NaN): none."""

    @staticmethod
    def empty(m: int) -> RobotDecision:
        """Output arrays for ``m`` robots (every one is written by :func:`robot_step`)."""
        return RobotDecision(np.empty(m, np.int64), np.empty(m), np.empty(m, np.int64),
                             np.empty(m, np.int64), np.empty(m, bool), np.empty((m, 2)),
                             np.empty(m), np.empty((m, 2)))


@njit(cache=True)
def cohesion_radius(n, pdc_radius, factor):
    """R_c(n) = factor * pdc_radius * sqrt(n): the radius of the disc a swarm of n keeps.

    PDC aims at about one robot per density disc (radius ``pdc_radius``); n robots at that
    density fill a disc of radius pdc_radius * sqrt(n). A fixed radius (our first reading,
    0.6 m) is too tight for 20 robots, which then pack round their leader and block it, and
    too loose for 5. The paper gives no radius; ``factor`` (default 1.1) is ours.
    """
    return factor * pdc_radius * math.sqrt(max(n, 1))


@njit(cache=True)
def pdc_density(x, y, nbr_xy, lo, hi, radius):
    """Local density rho at (x, y): 1 + neighbours within ``radius`` (leader at the origin)."""
    count = 1
    r2 = radius * radius
    if x * x + y * y < r2:
        count += 1
    for k in range(lo, hi):
        dx = nbr_xy[k, 0] - x
        dy = nbr_xy[k, 1] - y
        if dx * dx + dy * dy < r2:
            count += 1
    return count


@njit(cache=True)
def cohesion_energy(x, y, radius, gain):
    """Cohesion energy U(x) = gain * max(0, |x| - R)^2 around the leader."""
    excess = max(math.sqrt(x * x + y * y) - radius, 0.0)
    return gain * excess * excess


@njit(cache=True)
def pdc_acceptance(qx, qy, px, py, nbr_xy, lo, hi, cohesion, lim):
    """Metropolis acceptance of a PDC move from q to p (leader frame).

    A = min(1, rho(q) / rho(p) * exp(U(q) - U(p))): moves towards lower density are always
    taken, moves into crowds or away from the leader only sometimes, so the swarm spreads
    evenly around its leader and does not get stuck in local minima. A proposal onto a known
    neighbour (closer than ``pdc_clearance``) is never taken. ``cohesion`` is the swarm's
    cohesion radius R_c (:func:`cohesion_radius`).
    """
    if pdc_density(px, py, nbr_xy, lo, hi, lim.pdc_clearance) > 1:
        return 0.0
    rho_q = pdc_density(qx, qy, nbr_xy, lo, hi, lim.pdc_radius)
    rho_p = pdc_density(px, py, nbr_xy, lo, hi, lim.pdc_radius)
    du = (cohesion_energy(qx, qy, cohesion, lim.pdc_cohesion_gain)
          - cohesion_energy(px, py, cohesion, lim.pdc_cohesion_gain))
    return min(1.0, rho_q / rho_p * math.exp(min(du, 50.0)))


@njit(cache=True)
def path_clear(qx, qy, px, py, nbr_xy, lo, hi, clearance):
    """Whether the straight move from q to p passes no known neighbour (nor the leader at
    the origin) closer than ``clearance`` (or, for one already closer, closer than it is).
    PDC's acceptance looks at the destination only; a move through a crowd would be stopped
    by the first robot on the way (our first reading: a quarter of the followers' drives
    were)."""
    dx, dy = px - qx, py - qy
    length2 = dx * dx + dy * dy
    c2 = clearance * clearance
    for k in range(lo - 1, hi):
        ox, oy = (0.0, 0.0) if k < lo else (nbr_xy[k, 0], nbr_xy[k, 1])
        f = 0.0 if length2 == 0.0 else ((ox - qx) * dx + (oy - qy) * dy) / length2
        f = min(max(f, 0.0), 1.0)
        ex, ey = qx + f * dx - ox, qy + f * dy - oy
        if ex * ex + ey * ey < min(c2, (ox - qx) ** 2 + (oy - qy) ** 2) - 1e-12:
            return False
    return True


@njit(cache=True)
def in_leader_path(qx, qy, axis, lim):
    """Signed lateral offset of a follower at (qx, qy) inside the leader's path, else NaN.

    The path is the strip of half-width ``path_width`` along ``axis`` (leader frame) from the
    leader to ``path_length`` ahead. The paper's PDC moves followers only by density; a
    follower standing where its leader is about to drive then stops the leader at every leg
    (our first reading: in a corner the leader never moved again). So a follower in the path
    steps out of it before anything else.
    """
    c, s = math.cos(axis), math.sin(axis)
    along = c * qx + s * qy
    lateral = -s * qx + c * qy
    if 0.0 < along < lim.path_length and abs(lateral) < lim.path_width:
        return lateral
    return np.nan


@njit(cache=True)
def member_ahead(nbr_xy, lo, hi, lim):
    """Whether a known swarm-mate stands where it would stop the leader's drive.

    ``nbr_xy`` are the members' leader-frame positions from the swarm command, two steps
    old: the zone ahead (x up to two bodies, the IR stop distance and two steps of driving,
    plus ``member_margin``; |y| up to two body radii plus the margin) allows for that. An IR
    reading or a blocked drive with a member there is that member, not a wall.
    """
    reach = 2.0 * lim.radius + lim.stop_distance + 2.0 * lim.max_drive + lim.member_margin
    side = 2.0 * lim.radius + lim.member_margin
    found = False
    for k in range(lo, hi):
        found = found or (0.0 < nbr_xy[k, 0] < reach and abs(nbr_xy[k, 1]) < side)
    return found


@njit(cache=True)
def _plan_move(state, i, vx, vy, allow_reverse):
    """Plan a turn-then-drive realising the own-frame displacement (vx, vy)."""
    dist = math.sqrt(vx * vx + vy * vy)
    if dist < 1e-6:
        return
    turn = math.atan2(vy, vx)
    if allow_reverse and abs(turn) > math.pi / 2:
        turn = wrap(turn - math.pi)
        dist = -dist
    state.plan_turn[i] = turn
    state.plan_drive[i] = dist


@njit(cache=True)
def _random_leg(seed, rid, t, state, i, lim):
    ut = np.uint64(t)  # all counters uint64: an int64 step mixes to float and biases u
    u_turn = uniform_at(seed, rid, ut, _WALK, np.uint64(0))
    u_len = uniform_at(seed, rid, ut, _WALK, np.uint64(1))
    state.plan_turn[i] = (2.0 * u_turn - 1.0) * math.pi
    state.plan_drive[i] = lim.walk_min + (lim.walk_max - lim.walk_min) * u_len


@njit(cache=True)
def _execute(state, i, ir, lim, out_kind, out_value):
    """One step of the robot's motion plan: rotate first, then drive; stop at obstacles."""
    if abs(state.plan_turn[i]) > 1e-9:
        a = min(max(state.plan_turn[i], -lim.max_turn), lim.max_turn)
        state.plan_turn[i] -= a
        if abs(state.plan_turn[i]) <= 1e-9:
            state.plan_turn[i] = 0.0
        out_kind[i] = ROTATE
        out_value[i] = a
        return
    state.plan_turn[i] = 0.0
    d = state.plan_drive[i]
    if d > 0.0 and not np.isnan(ir) and ir < lim.stop_distance:
        state.plan_drive[i] = 0.0
        d = 0.0
    if d == 0.0:
        out_kind[i] = IDLE
        out_value[i] = 0.0
        return
    step = min(max(d, -lim.max_drive), lim.max_drive)
    state.plan_drive[i] = d - step
    if abs(state.plan_drive[i]) < 1e-9:
        state.plan_drive[i] = 0.0
    out_kind[i] = DRIVE
    out_value[i] = step


@njit(cache=True)
def _follower_move(seed, rid, t, i, qx, qy, phi, nbr_xy, lo, hi, n_swarm, heading, leg, state,
                   lim):
    """Choose a follower's next move (leader frame), the first rule that applies:

    1. In the leader's path (:func:`in_leader_path`, along its heading or the heading just
       commanded): step sideways out of it, away from its axis.
    2. A fresh leg (``leg`` > 0): the leader is about to turn to ``heading`` and drive
       ``leg``; the follower makes the same displacement, so the swarm moves as one body
       round its leader. The paper: "each unit follows the leader and maintains swarm
       cohesion". PDC alone is a random walk that spreads far slower than the leader moves:
       our first reading left every follower in the leader's wake, in one sector behind it,
       sensing nothing the leader had not.
    3. Beyond the cohesion radius of the swarm's size: walk back towards the leader.
    4. Else PDC: a random proposal accepted by :func:`pdc_acceptance`, if its way is clear.
    """
    c, s = math.cos(phi), math.sin(phi)
    ut = np.uint64(t)  # all counters uint64 (see _random_leg)
    axis, lateral = 0.0, in_leader_path(qx, qy, 0.0, lim)
    if np.isnan(lateral) and leg > 0.0:
        axis, lateral = heading, in_leader_path(qx, qy, heading, lim)
    cohesion = cohesion_radius(n_swarm, lim.pdc_radius, lim.cohesion_factor)
    d = math.sqrt(qx * qx + qy * qy)
    if not np.isnan(lateral):
        side = 1.0 if lateral > 0.0 else -1.0
        if lateral == 0.0 and uniform_at(seed, rid, ut, _PDC, np.uint64(3)) < 0.5:
            side = -1.0
        out = lim.path_width + 0.5 * lim.pdc_clearance - abs(lateral)
        dx, dy = -math.sin(axis) * side * out, math.cos(axis) * side * out
    elif leg > 0.0:
        dx, dy = leg * math.cos(heading), leg * math.sin(heading)
    elif d > cohesion:
        back = min(d - 0.5 * cohesion, 2.0 * lim.max_drive)
        spread = lim.return_spread * (2.0 * uniform_at(seed, rid, ut, _PDC, np.uint64(2)) - 1.0)
        angle = math.atan2(-qy, -qx) + spread
        dx, dy = back * math.cos(angle), back * math.sin(angle)
        if not path_clear(qx, qy, qx + dx, qy + dy, nbr_xy, lo, hi, 2.0 * lim.radius):
            return
    else:
        alpha = 2.0 * math.pi * uniform_at(seed, rid, ut, _PDC, np.uint64(0))
        dx, dy = lim.pdc_step * math.cos(alpha), lim.pdc_step * math.sin(alpha)
        accept = pdc_acceptance(qx, qy, qx + dx, qy + dy, nbr_xy, lo, hi, cohesion, lim)
        if not path_clear(qx, qy, qx + dx, qy + dy, nbr_xy, lo, hi, 2.0 * lim.radius):
            accept = 0.0
        if uniform_at(seed, rid, ut, _PDC, np.uint64(1)) >= accept:
            return
    _plan_move(state, i, c * dx - s * dy, s * dx + c * dy, True)


@njit(cache=True)
def _uwb_fix(i, leader, uwb_target, uwb_range, uwb_bearing, uwb_rel_heading):
    """Own position (x, y) and relative heading phi in the leader's frame, or NaNs."""
    if leader < 0 or uwb_target[i] != leader or np.isnan(uwb_range[i]):
        return np.nan, np.nan, np.nan
    px = uwb_range[i] * math.cos(uwb_bearing[i])
    py = uwb_range[i] * math.sin(uwb_bearing[i])
    phi = uwb_rel_heading[i]
    c, s = math.cos(phi), math.sin(phi)
    return -(c * px + s * py), -(-s * px + c * py), phi


@njit(cache=True)
def _cycle(ptr, ids, i, t, exclude):
    """Round-robin over robot i's contact list (skipping ``exclude``): a UWB target."""
    lo, hi = ptr[i], ptr[i + 1]
    n = hi - lo
    if n == 0:
        return NO_TARGET
    for k in range(n):
        cand = ids[lo + (t + k) % n]
        if cand != exclude:
            return cand
    return NO_TARGET


# robot_step's helpers are inlined and take scalars and plain arrays: as calls they made it
# about 15% slower, and taking the RobotHeard / RobotDecision tuples, even inlined, 2.5x.


@njit(inline="always", cache=True)
def _waits_for_member(ir, collided, plan_turn, plan_drive, waited, nbr_xy, lo, hi, lim):
    """Whether a leader's drive, stopped by an IR reading or a collision, waits this step
    for one of its members (:func:`member_ahead`) to step aside: only once the turn is done,
    and for at most ``yield_wait`` steps in a row (``waited`` so far)."""
    stopped = collided or (not np.isnan(ir) and ir < lim.stop_distance)
    driving_next = plan_drive > 0.0 and plan_turn == 0.0
    return (driving_next and stopped and waited < lim.yield_wait
            and member_ahead(nbr_xy, lo, hi, lim))


@njit(inline="always", cache=True)
def _leader_plan(t, seed, rid, i, heading, leg, answers, cmd_age, state, lim):
    """An idle leader's next leg. It is ready from this step on; its agent's answer to a ready
    report of this wait (``answers`` >= ``ready_since``) with a leg is the leg, one with a leg
    of 0 means hold; an older answer, the leg already driven, is not taken again. With no
    command heard for ``leader_patience`` steps and a wait that long, a random leg."""
    if state.ready_since[i] < 0:
        state.ready_since[i] = t
        return
    agent_heard = 0 <= cmd_age <= lim.leader_patience
    if agent_heard and answers >= state.ready_since[i]:
        if leg > 0.0:
            state.plan_turn[i] = wrap(heading)
            state.plan_drive[i] = leg
            state.ready_since[i] = -1
    elif not agent_heard and t - state.ready_since[i] > lim.leader_patience:
        _random_leg(seed, rid, t, state, i, lim)
        state.ready_since[i] = -1


@njit(inline="always", cache=True)
def _follower_plan(t, seed, rid, i, idle, qx, qy, phi, nbr_xy, lo, hi, n_swarm, leader,
                   heading, cmd_leg, answers, state, lim):
    """A follower's plan: with a fix, a leg of its leader's it has not followed yet (its
    ``answers`` or ``leader`` is not that of the last leg it took) is its next move; else,
    when idle, a move of its own (both: :func:`_follower_move`)."""
    has_fix = not np.isnan(qx)
    fresh = answers != state.followed[i] or leader != state.followed_leader[i]
    leg = cmd_leg if fresh and has_fix else 0.0
    if leg > 0.0:
        state.followed[i], state.followed_leader[i] = answers, leader
    if (idle or leg > 0.0) and has_fix:
        _follower_move(seed, rid, t, i, qx, qy, phi, nbr_xy, lo, hi, n_swarm, heading, leg,
                       state, lim)


@njit(inline="always", cache=True)
def _random_walk(t, seed, rid, i, idle, ir, state, lim):
    """A lone robot's plan: a new random leg when the last is done or an obstacle stops it."""
    if idle or (state.plan_drive[i] > 0.0 and not np.isnan(ir) and ir < lim.stop_distance):
        _random_leg(seed, rid, t, state, i, lim)


@njit(cache=True)
def robot_step(t, seeds, rids, senses, heard, state, lim, out):
    """Decide every robot's command of step t and fill its report (see module docstring).

    Arrays are indexed by robot slot i (length M): ``senses`` is each robot's own sensing
    (:class:`RobotSenses`), ``heard`` what it heard over the radio (:class:`RobotHeard`),
    ``out`` receives its command and report (:class:`RobotDecision`); ``state`` carries over.
    """
    ir, collided, uwb_target, uwb_range, uwb_bearing, uwb_rel_heading, alive = senses
    (_, role, leader, swarm_size, radio_age, cmd_heading, cmd_leg, cmd_answers, cmd_age,
     nbr_ptr, nbr_xy, contact_ptr, contact_ids) = heard
    out_kind, out_value, out_target, rep_mode, rep_ready, rep_q, rep_phi, rep_contact = out
    for i in range(rids.shape[0]):
        seed, rid = np.uint64(seeds[i]), np.uint64(rids[i])
        out_kind[i], out_value[i], out_target[i] = IDLE, 0.0, NO_TARGET
        rep_mode[i], rep_ready[i] = ALONE, False
        rep_q[i, 0], rep_q[i, 1], rep_phi[i] = np.nan, np.nan, np.nan
        rep_contact[i, 0], rep_contact[i, 1] = NO_TARGET, np.nan
        if not alive[i]:
            continue
        mode = role[i] if radio_age[i] <= lim.radio_patience else ALONE
        lo, hi = nbr_ptr[i], nbr_ptr[i + 1]
        wait = mode == LEADER and _waits_for_member(ir[i], collided[i], state.plan_turn[i],
                                                    state.plan_drive[i], state.waited[i],
                                                    nbr_xy, lo, hi, lim)
        state.waited[i] = state.waited[i] + 1 if wait else 0
        if collided[i] and not wait:
            state.plan_drive[i] = 0.0
        qx, qy, phi = _uwb_fix(i, leader[i], uwb_target, uwb_range, uwb_bearing, uwb_rel_heading)
        if mode == FOLLOWER:
            if not np.isnan(qx):
                state.last_fix[i] = t
                rep_q[i, 0], rep_q[i, 1], rep_phi[i] = qx, qy, phi
            elif state.last_fix[i] < 0 or t - state.last_fix[i] > lim.uwb_patience:
                mode = ALONE
        elif uwb_target[i] >= 0 and not np.isnan(uwb_range[i]):
            rep_contact[i, 0], rep_contact[i, 1] = uwb_target[i], uwb_range[i]
        rep_mode[i] = mode
        idle = state.plan_turn[i] == 0.0 and state.plan_drive[i] == 0.0
        if mode == LEADER:
            if idle:
                _leader_plan(t, seed, rid, i, cmd_heading[i], cmd_leg[i], cmd_answers[i],
                             cmd_age[i], state, lim)
            rep_q[i, 0], rep_q[i, 1], rep_phi[i] = 0.0, 0.0, 0.0
            rep_ready[i] = state.ready_since[i] >= 0
            out_target[i] = _cycle(contact_ptr, contact_ids, i, t, rid)
        elif mode == FOLLOWER:
            state.ready_since[i] = -1
            _follower_plan(t, seed, rid, i, idle, qx, qy, phi, nbr_xy, lo, hi, swarm_size[i],
                           leader[i], cmd_heading[i], cmd_leg[i], cmd_answers[i], state, lim)
            out_target[i] = leader[i]
        else:
            state.ready_since[i] = -1
            _random_walk(t, seed, rid, i, idle, ir[i], state, lim)
            # a follower acting alone (no radio, or no fix, for too long) still ranges to its
            # leader every other step
            out_target[i] = (leader[i] if role[i] == FOLLOWER and t % 2 == 0
                             else _cycle(contact_ptr, contact_ids, i, t, rid))
        if not wait:
            _execute(state, i, ir[i], lim, out_kind, out_value)
