"""Swarm level: the swarm agent's heading choice by VFH + fuzzy inference (Section III-C).

The swarm agent keeps a memory of the IR hits its members report, as points in the leader's
frame that move with the leader and fade. From it, per angular sector theta_i:

- D(i): polar obstacle density (:func:`obstacle_histogram`),
- P_d(i): traversability (:func:`traversability`),
- P_e(i): exploration improvement, a von Mises term around the previous heading that
  suppresses reversal (:func:`exploration_improvement`),
- mu(i) = sigmoid(k_c * (P_d(i) - th)): the fuzzy soft threshold (:func:`fuzzy_membership`),
- R(i) = mu(i) * P_e(i): the final histogram (:func:`final_histogram`),

and theta_selected is drawn among the sectors in R's upper quartile with probability
proportional to R (:func:`select_heading`). The previous heading is the leader's current
heading, i.e. angle 0 in its own frame, except after a branch: then the system agent names
the direction of the swarm's branch (the plan's ``toward``), and P_e is centred there for
the first leg. When the leader's last leg was blocked before half its length there was no
previous motion to continue, and P_e is flat (``k_e_after_stop`` = 0, the default): a dead
end may be left the way the swarm came, which the von Mises term would otherwise forbid. This
is the one stuck-recovery rule of the swarm, the same for Methods A and B.

What enters the memory: the paper builds D "from obstacle information". A member's IR
reading, or blocked drive, that falls on another member's reported position is that member,
not an obstacle, and is left out (:func:`on_a_member`): our first reading stored them, and
71-90% of a packed swarm's hits were its own robots, so the histogram walled the leader in.

The agent also reports what the system agent decides on (:class:`swarmrt.agents.system`):
the per-member measures of the mobility score (collisions c, motion agreement m, exploration
contribution e; see :mod:`swarmrt.agents.mobility`) by sector, how open each of those sectors
is (the mean fuzzy membership mu of its VFH sectors), and the way the swarm came (the bearing
of the leader's path ``trail_length`` behind it, :func:`_move_memory`). No motion seen is no
evidence of mobility: m and e are averages that start empty (:func:`member_measures`), and a
member scores its sector only once it has been seen moving (our first reading started m at 1,
so every sector scored well at step 0). :func:`swarm_step` runs any number of swarm agents at
once.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from swarmrt.agents.individual import cohesion_radius
from swarmrt.agents.mobility import (
    fix_noise_variance,
    mobility_score,
    motion_agreement,
    predicted_position,
)
from swarmrt.sim.jit import njit
from swarmrt.sim.kernels import DRIVE, IDLE, ROTATE, wrap
from swarmrt.sim.rng import Stream, uniform_at

_VFH = np.uint64(Stream.VFH)

_TAUT = 0.99
"""The swarm has travelled (and the way it came is known) once its trail has been this
close to its full length."""


class SwarmLimits(NamedTuple):
    """Swarm-level parameters, flattened for the kernel."""

    sectors: int
    th: float
    k_e: float
    k_e_after_stop: float
    stopped_back_weight: float
    stopped_back_cone: float
    stopped_back_lift: int
    k_c: float
    decay: float
    hit_range: float
    score_smoothing: float
    min_evidence: float
    motion_sigma: float
    uwb_noise: float
    uwb_bearing_noise: float
    mobility_sectors: int
    gather_factor: float
    gather_fraction: float
    max_hold: int
    leader_leg: float
    core_fraction: float
    member_hit_margin: float
    trail_length: float
    pdc_radius: float
    cohesion_factor: float
    alpha: float
    beta: float
    gamma: float
    radius: float
    max_drive: float
    answer_patience: int


YAW_LOG = 64
"""Leader reports whose turning the memory keeps on record (a plan's direction may be this
many steps late)."""


class SwarmMemory(NamedTuple):
    """State of S swarm-agent slots over a run of N robots (updated in place)."""

    hx: np.ndarray
    hy: np.ndarray
    hw: np.ndarray
    hit_next: np.ndarray
    leader_stamp: np.ndarray
    answered: np.ndarray
    holding: np.ndarray
    leg_driven: np.ndarray
    prev_q: np.ndarray
    prev_phi: np.ndarray
    prev_stamp: np.ndarray
    ema_c: np.ndarray
    ema_m: np.ndarray
    ema_e: np.ndarray
    ema_w: np.ndarray
    """(S, N) weight of the evidence behind ema_m and ema_e (the same average of 1s)."""
    trail: np.ndarray
    """(S, 2) a point of the leader's path up to trail_length behind it (NaN: not moved)."""
    course: np.ndarray
    """(S,) the direction the plan's ``toward`` names, in the leader's frame."""
    course_due: np.ndarray
    """(S,) the next heading decision centres P_e on ``course`` (else on 0)."""
    toward_stamp: np.ndarray
    """(S,) stamp of the last ``toward`` taken over from the plan (-1: none)."""
    travelled: np.ndarray
    """(S,) the leader has once been ``trail_length`` away along its path: the swarm has
    come from somewhere (before, it reports no way back)."""
    sent_answers: np.ndarray
    """(S,) the leader report stamp that the leg still outstanding answers (-1: none): the
    leader has not been seen taking it yet (:func:`swarm_step`)."""
    sent_heading: np.ndarray
    """(S,) that leg's heading (leader frame)."""
    stops_in_row: np.ndarray
    """(S,) how many of the last legs in a row were blocked before half their length."""
    yaw: np.ndarray
    """(S,) the leader's turning the memory has been carried through (rad, summed)."""
    yaw_log: np.ndarray
    """(S, YAW_LOG) ``yaw`` after each of the last leader reports taken in, by stamp modulo
    YAW_LOG: what turns a direction given in the frame of an older report into today's."""
    yaw_log_stamp: np.ndarray
    """(S, YAW_LOG) the stamp of each ``yaw_log`` entry (-1: none)."""

    @staticmethod
    def new(slots: int, n_robots: int, memory: int) -> SwarmMemory:
        """Empty memory for ``slots`` swarm agents."""
        z = np.zeros((slots, memory))
        m = np.zeros((slots, n_robots))
        return SwarmMemory(z.copy(), z.copy(), z.copy(), np.zeros(slots, np.int64),
                           np.full(slots, -1, np.int64), np.full(slots, -1, np.int64),
                           np.zeros(slots, np.int64), np.full(slots, np.inf),
                           np.zeros((slots, n_robots, 2)), m.copy(),
                           np.full((slots, n_robots), -1, np.int64), m.copy(), m.copy(),
                           m.copy(), m.copy(), np.full((slots, 2), np.nan), np.zeros(slots),
                           np.zeros(slots, bool), np.full(slots, -1, np.int64),
                           np.zeros(slots, bool), np.full(slots, -1, np.int64),
                           np.zeros(slots), np.zeros(slots, np.int64), np.zeros(slots),
                           np.zeros((slots, YAW_LOG)), np.full((slots, YAW_LOG), -1, np.int64))

    def reset(self, slot: int) -> None:
        """Forget everything of one slot (the agent is bound to a new swarm)."""
        for arr in (self.hx, self.hy, self.hw, self.prev_q, self.prev_phi, self.ema_c,
                    self.ema_m, self.ema_e, self.ema_w, self.course, self.yaw, self.yaw_log,
                    self.sent_heading):
            arr[slot] = 0.0
        self.yaw_log_stamp[slot] = -1
        self.hit_next[slot] = 0
        self.leader_stamp[slot] = -1
        self.answered[slot] = -1
        self.holding[slot] = 0
        self.leg_driven[slot] = np.inf
        self.prev_stamp[slot] = -1
        self.trail[slot] = np.nan
        self.course_due[slot] = False
        self.toward_stamp[slot] = -1
        self.travelled[slot] = False
        self.sent_answers[slot] = -1
        self.stops_in_row[slot] = 0


class SwarmBatch(NamedTuple):
    """The S swarms one :func:`swarm_step` advances (arrays of length S unless noted)."""

    seeds: np.ndarray
    """Each swarm's run seed (its world's)."""
    swarm_ids: np.ndarray
    leaders: np.ndarray
    slots: np.ndarray
    """The memory slot of each swarm's agent."""
    ptr: np.ndarray
    """(S + 1,) CSR into ``rows``: swarm s's members are ``rows[ptr[s]:ptr[s+1]]``."""
    rows: np.ndarray
    """The report rows of the members, in robot-id order per swarm."""
    toward_stamp: np.ndarray
    """The leader report the plan's direction for the swarm is given in (-1: none)."""
    toward_angle: np.ndarray
    """That direction, in the leader's frame of that report."""
    th: np.ndarray
    """The swarm's heading parameters th, k_e, k_c (:func:`vfh_heading`)."""
    k_e: np.ndarray
    k_c: np.ndarray


class MemberReports(NamedTuple):
    """Robots' latest reports as rows of arrays, as :func:`swarm_step` takes them."""

    rid: np.ndarray
    leader: np.ndarray
    stamp: np.ndarray
    ready: np.ndarray
    q: np.ndarray
    phi: np.ndarray
    ir: np.ndarray
    collided: np.ndarray
    odom_kind: np.ndarray
    odom_value: np.ndarray


class SwarmDecision(NamedTuple):
    """What :func:`swarm_step` writes: each swarm's command and statistics."""

    heading: np.ndarray
    """The heading for the leader, in its frame."""
    leg: np.ndarray
    """The distance to drive (0: hold until the swarm has gathered)."""
    answers: np.ndarray
    """The leader report heading and leg answer (-1: no decision)."""
    sector: np.ndarray
    """Per member row (aligned with :attr:`SwarmBatch.rows`): its mobility sector."""
    score: np.ndarray
    """Per member row: its mobility score s_m (eq. 1)."""
    sector_scores: np.ndarray
    """(S, K) each mobility sector's score from its members' mean measures (NaN: nobody
    scored there)."""
    mean_score: np.ndarray
    """The mean s_m over all the swarm's members (NaN: none)."""
    openness: np.ndarray
    """(S, K) each mobility sector's openness (:func:`sector_openness`)."""
    back: np.ndarray
    """The bearing of the way the swarm came (NaN: not travelled ``trail_length`` yet)."""

    @staticmethod
    def empty(swarms: int, members: int, sectors: int) -> SwarmDecision:
        """Zeroed outputs for ``swarms`` swarms of ``members`` member rows in all."""
        return SwarmDecision(np.zeros(swarms), np.zeros(swarms), np.full(swarms, -1, np.int64),
                             np.full(members, -1, np.int64), np.zeros(members),
                             np.zeros((swarms, sectors)), np.zeros(swarms),
                             np.zeros((swarms, sectors)), np.zeros(swarms))


@njit(cache=True)
def sector_centres(n):
    """Centres theta_i of n sectors, starting at angle 0 (straight ahead)."""
    return np.arange(n) * (2.0 * np.pi / n)


@njit(cache=True)
def sector_of(angle, n):
    """Index of the sector (centred as in :func:`sector_centres`) containing ``angle``."""
    width = 2.0 * np.pi / n
    return int(np.floor((angle % (2.0 * np.pi)) / width + 0.5)) % n


@njit(cache=True)
def obstacle_histogram(hx, hy, hw, n, hit_range):
    """Polar obstacle density D(i): remembered hits, weighted by fading and nearness."""
    d = np.zeros(n)
    for k in range(hx.shape[0]):
        if hw[k] <= 0.0:
            continue
        dist = np.hypot(hx[k], hy[k])
        if dist < hit_range:
            d[sector_of(np.arctan2(hy[k], hx[k]), n)] += hw[k] * (1.0 - dist / hit_range)
    return d


@njit(cache=True)
def traversability(d):
    """P_d(i) = 1 / (1 + D'(i)), D' = D smoothed over adjacent sectors (the robot's width)."""
    n = d.shape[0]
    p = np.empty(n)
    for i in range(n):
        smooth = d[i] + 0.5 * (d[(i - 1) % n] + d[(i + 1) % n])
        p[i] = 1.0 / (1.0 + smooth)
    return p


@njit(cache=True)
def exploration_improvement(theta, mu, k_e):
    """P_e(i): von Mises density around the previous heading ``mu``, scaled to peak 1."""
    return np.exp(k_e * (np.cos(theta - mu) - 1.0))


@njit(cache=True)
def fuzzy_membership(p_d, th, k_c):
    """Soft threshold mu(i) = 1 / (1 + exp(-k_c * (P_d(i) - th)))."""
    return 1.0 / (1.0 + np.exp(-k_c * (p_d - th)))


@njit(cache=True)
def final_histogram(p_d, p_e, th, k_c):
    """R(i) = mu(i) * P_e(i)."""
    return fuzzy_membership(p_d, th, k_c) * p_e


@njit(cache=True)
def upper_quartile(r):
    """The 75th percentile of r (linear interpolation, as numpy's default)."""
    s = np.sort(r)
    pos = 0.75 * (s.shape[0] - 1)
    lo = int(np.floor(pos))
    hi = min(lo + 1, s.shape[0] - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


@njit(cache=True)
def select_heading(r, theta, u):
    """theta_selected: among sectors with R >= the upper quartile, pick one with prob ~ R."""
    q = upper_quartile(r)
    total = 0.0
    for i in range(r.shape[0]):
        if r[i] >= q:
            total += r[i]
    if total <= 0.0:
        return theta[0]
    target = u * total
    acc = 0.0
    last = 0
    for i in range(r.shape[0]):
        if r[i] >= q:
            acc += r[i]
            last = i
            if acc > target:
                return theta[i]
    return theta[last]


@njit(cache=True)
def vfh_heading(hx, hy, hw, lim, u, th, k_e, k_c, course, back=np.nan, back_weight=1.0):
    """The whole VFH + fuzzy chain: memory -> D -> P_d, P_e -> R -> theta_selected.

    ``course`` is the previous heading P_e is centred on (leader frame; 0: its own heading).
    P_e is weighted ``back_weight`` on the sectors within ``lim.stopped_back_cone`` of
    ``back`` (NaN: nowhere).
    """
    theta = sector_centres(lim.sectors)
    d = obstacle_histogram(hx, hy, hw, lim.sectors, lim.hit_range)
    p_e = exploration_improvement(theta, course, k_e)
    if not np.isnan(back) and back_weight != 1.0:
        for i in range(lim.sectors):
            if abs(wrap(theta[i] - back)) <= lim.stopped_back_cone:
                p_e[i] *= back_weight
    r = final_histogram(traversability(d), p_e, th, k_c)
    return wrap(select_heading(r, theta, u))


@njit(cache=True)
def sector_openness(hx, hy, hw, lim, th, k_c, out):
    """Per mobility sector (``out``, length ``mobility_sectors``): the mean fuzzy membership
    mu of the VFH sectors whose centres fall in it — how traversable the swarm's own
    threshold th finds that direction (mu of P_d = 1, 0.92 by default, where nothing was
    seen). ``th``, ``k_c``: the swarm's (Method C's swarm policy may set them)."""
    theta = sector_centres(lim.sectors)
    d = obstacle_histogram(hx, hy, hw, lim.sectors, lim.hit_range)
    mu = fuzzy_membership(traversability(d), th, k_c)
    n = out.shape[0]
    count = np.zeros(n)
    out[:] = 0.0
    for i in range(lim.sectors):
        k = sector_of(theta[i], n)
        out[k] += mu[i]
        count[k] += 1.0
    for k in range(n):
        out[k] = out[k] / count[k] if count[k] > 0 else 1.0


@njit(cache=True)
def _move_memory(mem, slot, odom_kind, odom_value, lim):
    """Carry the memory into the leader's new frame after its last motion, and fade the hits.

    The trail is a point of the leader's path: where it was when it first drove, then pulled
    along behind it so that it stays at most ``trail_length`` away. Its bearing is the way
    the swarm came.
    """
    c, sn = 1.0, 0.0
    dx = 0.0
    if odom_kind == ROTATE:
        c, sn = np.cos(-odom_value), np.sin(-odom_value)
        mem.course[slot] = wrap(mem.course[slot] - odom_value)
        mem.yaw[slot] += odom_value
    elif odom_kind == DRIVE:
        dx = odom_value
    for k in range(mem.hx.shape[1]):
        if mem.hw[slot, k] <= 0.0:
            continue
        x = mem.hx[slot, k] - dx
        y = mem.hy[slot, k]
        mem.hx[slot, k] = c * x - sn * y
        mem.hy[slot, k] = sn * x + c * y
        mem.hw[slot, k] *= lim.decay
        if mem.hw[slot, k] < 0.02 or np.hypot(mem.hx[slot, k], mem.hy[slot, k]) > lim.hit_range:
            mem.hw[slot, k] = 0.0
    if np.isnan(mem.trail[slot, 0]):
        if dx == 0.0:
            return
        mem.trail[slot, 0], mem.trail[slot, 1] = 0.0, 0.0
    x = mem.trail[slot, 0] - dx
    y = mem.trail[slot, 1]
    mem.trail[slot, 0], mem.trail[slot, 1] = c * x - sn * y, sn * x + c * y
    dist = np.hypot(mem.trail[slot, 0], mem.trail[slot, 1])
    if dist > lim.trail_length:
        mem.trail[slot, 0] *= lim.trail_length / dist
        mem.trail[slot, 1] *= lim.trail_length / dist


@njit(cache=True)
def _remember_hit(mem, slot, x, y):
    k = mem.hit_next[slot]
    mem.hx[slot, k], mem.hy[slot, k], mem.hw[slot, k] = x, y, 1.0
    mem.hit_next[slot] = (k + 1) % mem.hx.shape[1]


@njit(cache=True)
def on_a_member(x, y, j, lo, hi, idx, rep_leader, leader, q, lim):
    """Whether the point (x, y) (leader frame) lies on a member other than row ``j``: within
    one body radius plus ``member_hit_margin`` of its reported position."""
    reach = lim.radius + lim.member_hit_margin
    for k in range(lo, hi):
        other = idx[k]
        if other == j or rep_leader[other] != leader or np.isnan(q[other, 0]):
            continue
        if np.hypot(q[other, 0] - x, q[other, 1] - y) < reach:
            return True
    return False


@njit(cache=True)
def _update_member(mem, slot, rid, stamp, qx, qy, phi, collided, okind, ovalue, lkind, lvalue,
                   is_leader, lim):
    """Fold one report into the member's collision / motion / exploration averages."""
    a = lim.score_smoothing
    drove = okind == DRIVE and ovalue != 0.0
    mem.ema_c[slot, rid] += a * ((1.0 if collided else 0.0) - mem.ema_c[slot, rid])
    if is_leader:
        if drove:
            agree = 0.0 if collided else 1.0
            mem.ema_m[slot, rid] += a * (agree - mem.ema_m[slot, rid])
            mem.ema_e[slot, rid] += a * (agree * abs(ovalue) / lim.max_drive - mem.ema_e[slot, rid])
            mem.ema_w[slot, rid] += a * (1.0 - mem.ema_w[slot, rid])
        return
    fresh = mem.prev_stamp[slot, rid] == stamp - 1 and not np.isnan(qx)
    if fresh and (drove or lkind != IDLE):
        px, py = predicted_position(mem.prev_q[slot, rid, 0], mem.prev_q[slot, rid, 1],
                                    mem.prev_phi[slot, rid], okind, ovalue, lkind, lvalue)
        sigma = np.sqrt(lim.motion_sigma ** 2 + fix_noise_variance(
            np.hypot(qx, qy), lim.uwb_noise, lim.uwb_bearing_noise))
        agree = motion_agreement(px - qx, py - qy, sigma)
        mem.ema_m[slot, rid] += a * (agree - mem.ema_m[slot, rid])
        outward = 0.0
        if drove:
            pq = np.hypot(mem.prev_q[slot, rid, 0], mem.prev_q[slot, rid, 1])
            if pq > 1e-6:
                hx, hy = np.cos(-mem.prev_phi[slot, rid]), np.sin(-mem.prev_phi[slot, rid])
                radial = (hx * mem.prev_q[slot, rid, 0] + hy * mem.prev_q[slot, rid, 1]) / pq
                outward = max(ovalue * radial, 0.0) / lim.max_drive
        mem.ema_e[slot, rid] += a * (agree * outward - mem.ema_e[slot, rid])
        mem.ema_w[slot, rid] += a * (1.0 - mem.ema_w[slot, rid])
    if not np.isnan(qx):
        mem.prev_q[slot, rid, 0], mem.prev_q[slot, rid, 1], mem.prev_phi[slot, rid] = qx, qy, phi
        mem.prev_stamp[slot, rid] = stamp


def swarm_step(swarms: SwarmBatch, reports: MemberReports, mem: SwarmMemory, lim: SwarmLimits,
               out: SwarmDecision) -> None:
    """Advance S swarm agents by one step from their members' latest reports.

    ``swarms`` (:class:`SwarmBatch`) names the swarms, ``reports`` (:class:`MemberReports`)
    holds the reports, ``out`` (:class:`SwarmDecision`) receives the commands and statistics.
    Swarm s keeps its memory in slot ``slots[s]``; its members' reports are the report-array
    rows ``rows[ptr[s]:ptr[s+1]]`` (in robot-id order). Rows whose robot follows another
    leader (``reports.leader``) are in another frame and are skipped, and only fresh reports
    (newer than what the slot has seen) change the memory. ``toward_stamp[s]`` /
    ``toward_angle[s]`` are the plan's direction for the swarm (-1: none): the angle in the
    leader's frame of its report of that stamp. ``out.answers[s]`` is the leader report stamp
    the heading answers, or -1 (no decision); ``out.leg[s]`` the distance to drive, 0 to hold
    until the swarm has gathered. Per-member outputs align with ``rows``; ``out.openness[s]``
    is each mobility sector's openness (:func:`sector_openness`), ``out.back[s]`` the bearing
    of the way the swarm came (NaN: it has not travelled ``trail_length`` yet).

    A ready leader is answered once per radio round trip: its ready report stamped one step
    after the one answered was sent before the leader could have seen the answer (our first
    reading answered it again, with another heading, which the leader ignored and its
    followers followed). A leg stays outstanding until a report shows the leader took it
    (not ready, or moved) and is sent again, unchanged (the same heading and ``answers``),
    to every later ready report: over a slower or lossy link the leader drives whichever copy
    reaches it first and its followers take the leg once. After ``answer_patience`` steps
    with no sign of it (every report of the leg lost) the agent decides anew.

    ``th``, ``k_e``, ``k_c`` are swarm s's heading parameters (per swarm: Method C's swarm
    policy sets them; A and B pass the config's, ``vfh_defaults(cfg.swarm)``). The kernel reads
    them only from here: ``lim.th``, ``lim.k_e`` and ``lim.k_c`` hold the same defaults for
    callers of :func:`vfh_heading`, and changing them changes no swarm.
    """
    seeds, swarm_ids, leaders, slots, ptr, rows, toward_stamp, toward_angle, th, k_e, k_c = swarms
    _swarm_kernel(seeds, swarm_ids, leaders, slots, ptr, rows, toward_stamp, toward_angle,
                  *reports, mem, lim, th, k_e, k_c, *out)


@njit(cache=True)
def _swarm_kernel(seeds, swarm_ids, leaders, slots, ptr, idx, toward_stamp, toward_angle, rid,
                  rep_leader, stamp, ready, q, phi, ir, collided, odom_kind, odom_value, mem,
                  lim, th, k_e, k_c, out_heading, out_leg, out_answers, out_sector,
                  out_score, out_sector_scores, out_mean_score, out_open, out_back):
    """:func:`swarm_step`'s body, compiled. It takes the arrays one by one, in this order:
    taking the three tuples and unpacking them here, or taking ``th, k_e, k_c`` ahead of the
    reports, the same code ran a third slower (16 worlds of Method B, 362 against 480 us a
    call, medians of 300 calls); the order is numba's and LLVM's business, the measurement
    ours."""
    for s in range(leaders.shape[0]):
        out_heading[s], out_leg[s], out_answers[s] = 0.0, 0.0, -1
        slot = slots[s]
        lo, hi = ptr[s], ptr[s + 1]
        if toward_stamp[s] > mem.toward_stamp[slot]:
            _take_course(mem, slot, toward_stamp[s], toward_angle[s], lim)
        lead = -1
        for k in range(lo, hi):
            if rid[idx[k]] == leaders[s]:
                lead = idx[k]
        lkind, lvalue = IDLE, 0.0
        if lead >= 0 and stamp[lead] > mem.leader_stamp[slot]:
            if not (odom_kind[lead] == DRIVE and collided[lead]):  # a blocked drive: no motion
                lkind, lvalue = odom_kind[lead], odom_value[lead]
            _move_memory(mem, slot, lkind, lvalue, lim)
            if lkind == DRIVE:
                mem.leg_driven[slot] += abs(lvalue)
            mem.leader_stamp[slot] = stamp[lead]
            mem.yaw_log[slot, stamp[lead] % YAW_LOG] = mem.yaw[slot]
            mem.yaw_log_stamp[slot, stamp[lead] % YAW_LOG] = stamp[lead]
            took = not ready[lead] or odom_kind[lead] != IDLE
            if stamp[lead] > mem.sent_answers[slot] and took:
                mem.sent_answers[slot] = -1  # the leader took the outstanding leg
        for k in range(lo, hi):
            j = idx[k]
            r = rid[j]
            if rep_leader[j] != leaders[s] or stamp[j] <= mem.prev_stamp[slot, r] \
                    or np.isnan(q[j, 0]):
                continue
            hx, hy = np.cos(-phi[j]), np.sin(-phi[j])
            if not np.isnan(ir[j]):
                reach = lim.radius + ir[j]
                x, y = q[j, 0] + hx * reach, q[j, 1] + hy * reach
                if not on_a_member(x, y, j, lo, hi, idx, rep_leader, leaders[s], q, lim):
                    _remember_hit(mem, slot, x, y)
            if collided[j]:
                sign = 1.0 if odom_value[j] >= 0.0 else -1.0
                reach = sign * (lim.radius + 0.01)
                x, y = q[j, 0] + hx * reach, q[j, 1] + hy * reach
                if not on_a_member(x, y, j, lo, hi, idx, rep_leader, leaders[s], q, lim):
                    _remember_hit(mem, slot, x, y)
            _update_member(mem, slot, r, stamp[j], q[j, 0], q[j, 1], phi[j], collided[j],
                           odom_kind[j], odom_value[j], lkind, lvalue, j == lead, lim)
        _sector_scores(mem, slot, s, lo, hi, idx, rid, rep_leader, leaders[s], q, lead, lim,
                       out_sector, out_score, out_sector_scores, out_mean_score)
        sector_openness(mem.hx[slot], mem.hy[slot], mem.hw[slot], lim, th[s], k_c[s], out_open[s])
        out_back[s] = np.nan
        gone = np.hypot(mem.trail[slot, 0], mem.trail[slot, 1])
        mem.travelled[slot] |= gone >= _TAUT * lim.trail_length
        if mem.travelled[slot] and gone > 0.0:
            out_back[s] = np.arctan2(mem.trail[slot, 1], mem.trail[slot, 0])
        round_trip = mem.answered[slot] < 0 or stamp[lead] > mem.answered[slot] + 1
        if lead >= 0 and ready[lead] and round_trip:
            age = stamp[lead] - mem.sent_answers[slot]
            if mem.sent_answers[slot] >= 0 and age <= lim.answer_patience:
                out_heading[s], out_leg[s] = mem.sent_heading[slot], lim.leader_leg
                out_answers[s] = mem.sent_answers[slot]
            else:
                _decide(mem, slot, s, seeds, swarm_ids, stamp[lead], lo, hi, idx, rep_leader,
                        leaders[s], q, lim, th[s], k_e[s], k_c[s], out_heading, out_leg,
                        out_answers)
            mem.answered[slot] = stamp[lead]


@njit(cache=True)
def _decide(mem, slot, s, seeds, swarm_ids, stamp, lo, hi, idx, rep_leader, leader, q, lim, th,
            k_e, k_c, out_heading, out_leg, out_answers):
    """A new answer to the leader's ready report ``stamp``: the VFH heading, and a leg once
    the swarm has gathered (or held ``max_hold`` times), else hold (leg 0)."""
    u = uniform_at(np.uint64(seeds[s]), np.uint64(swarm_ids[s]), np.uint64(stamp), _VFH,
                   np.uint64(0))
    moved = mem.leg_driven[slot] >= 0.5 * lim.leader_leg
    stops = 0 if moved else mem.stops_in_row[slot] + 1
    course = mem.course[slot] if mem.course_due[slot] else 0.0
    k_e_s = k_e if moved or mem.course_due[slot] else lim.k_e_after_stop
    back = np.nan
    if not moved and not mem.course_due[slot] and stops < lim.stopped_back_lift \
            and mem.travelled[slot] and not np.isnan(mem.trail[slot, 0]):
        back = np.arctan2(mem.trail[slot, 1], mem.trail[slot, 0])
    out_heading[s] = vfh_heading(mem.hx[slot], mem.hy[slot], mem.hw[slot], lim, u, th, k_e_s, k_c,
                                 course, back, lim.stopped_back_weight)
    out_answers[s] = stamp
    if mem.holding[slot] >= lim.max_hold or gathered(lo, hi, idx, rep_leader, leader, q, lim):
        out_leg[s] = lim.leader_leg
        mem.stops_in_row[slot] = stops
        mem.sent_answers[slot], mem.sent_heading[slot] = stamp, out_heading[s]
        mem.holding[slot] = 0
        mem.leg_driven[slot] = 0.0
        mem.course_due[slot] = False
    else:
        mem.holding[slot] += 1


@njit(cache=True)
def _take_course(mem, slot, stamp, angle, lim):
    """Take over the plan's direction for this swarm (after a branch): centre the next
    decision's P_e on it, and, for a swarm with no path of its own yet, put the way it came
    behind it.

    The plan gives the direction in the leader's frame of its report ``stamp``; when the
    memory has since taken in later reports (a delayed plan), the leader's turning since is
    taken off (:func:`_turned_since`). A direction older than the turning on record is not
    taken: nobody knows any more where it points.
    """
    mem.toward_stamp[slot] = stamp
    turned = _turned_since(mem, slot, stamp)
    if np.isnan(turned):
        return
    angle = angle - turned
    mem.course[slot] = wrap(angle)
    mem.course_due[slot] = True
    if np.isnan(mem.trail[slot, 0]):
        mem.trail[slot, 0] = -lim.trail_length * np.cos(angle)
        mem.trail[slot, 1] = -lim.trail_length * np.sin(angle)


@njit(cache=True)
def _turned_since(mem, slot, stamp):
    """How far the leader has turned since its report ``stamp``, as far as the memory has
    carried it (0 when the memory is at that report or has taken none in since it was
    bound); NaN when that report is older than every one on record."""
    if mem.leader_stamp[slot] <= stamp:
        return 0.0
    best = -1
    for k in range(YAW_LOG):
        logged = mem.yaw_log_stamp[slot, k]
        if logged <= stamp and logged > best:
            best = logged
    if best < 0 or best <= mem.leader_stamp[slot] - YAW_LOG:
        return np.nan
    return mem.yaw[slot] - mem.yaw_log[slot, best % YAW_LOG]


@njit(cache=True)
def gathered(lo, hi, idx, rep_leader, leader, q, lim):
    """Whether enough located members are near the leader for it to move on: within
    ``gather_factor`` times the cohesion radius of the swarm's size."""
    located, near = 0, 0
    radius = lim.gather_factor * cohesion_radius(hi - lo, lim.pdc_radius, lim.cohesion_factor)
    for k in range(lo, hi):
        j = idx[k]
        if rep_leader[j] != leader or np.isnan(q[j, 0]):
            continue
        located += 1
        if np.hypot(q[j, 0], q[j, 1]) <= radius:
            near += 1
    return located == 0 or near >= lim.gather_fraction * located


@njit(cache=True)
def member_measures(mem, slot, r):
    """(c, m, e, evidence) of robot r in memory slot ``slot``: the collision fraction, and
    the motion agreement and exploration contribution corrected for how much motion was seen
    (an average of w updates started at 0 is divided by w, the same average of 1s)."""
    w = mem.ema_w[slot, r]
    if w <= 0.0:
        return mem.ema_c[slot, r], 0.0, 0.0, 0.0
    return mem.ema_c[slot, r], mem.ema_m[slot, r] / w, mem.ema_e[slot, r] / w, w


@njit(cache=True)
def _sector_scores(mem, slot, s, lo, hi, idx, rid, rep_leader, leader, q, lead, lim,
                   out_sector, out_score, out_sector_scores, out_mean_score):
    """Per-member s_m and its mean per mobility sector around the leader (eq. 1).

    The paper's s_m is each robot's "for its exploration sector": a member is in the sector
    it is in (``out_sector``), but explores it only once out beyond ``core_fraction`` of the
    cohesion radius; the core round the leader scores nothing. So a sector is scored only
    where members got out to: along a wall they cannot, into a passage they can. Only
    members whose motion has been seen enough (evidence >= ``min_evidence``) score their
    sector, so a sector's score is NaN until someone out there has been seen moving (or
    failing to).
    """
    n = lim.mobility_sectors
    c_sum, m_sum, e_sum = np.zeros(n), np.zeros(n), np.zeros(n)
    count = np.zeros(n)
    total, members = 0.0, 0
    core = lim.core_fraction * cohesion_radius(hi - lo, lim.pdc_radius, lim.cohesion_factor)
    for k in range(lo, hi):
        j = idx[k]
        r = rid[j]
        c, mo, e, w = member_measures(mem, slot, r)
        score = mobility_score(c, mo, e, lim.alpha, lim.beta, lim.gamma)
        out_score[k] = score
        total += score
        members += 1
        out_sector[k] = -1
        if j == lead or rep_leader[j] != leader or np.isnan(q[j, 0]):
            continue
        sec = sector_of(np.arctan2(q[j, 1], q[j, 0]), n)
        out_sector[k] = sec
        if w < lim.min_evidence or np.hypot(q[j, 0], q[j, 1]) < core:
            continue
        c_sum[sec] += c
        m_sum[sec] += mo
        e_sum[sec] += e
        count[sec] += 1.0
    for j in range(n):
        out_sector_scores[s, j] = np.nan
        if count[j] > 0:
            out_sector_scores[s, j] = mobility_score(c_sum[j] / count[j], m_sum[j] / count[j],
                                                     e_sum[j] / count[j], lim.alpha,
                                                     lim.beta, lim.gamma)
    out_mean_score[s] = total / members if members else np.nan
