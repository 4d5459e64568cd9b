"""System level: the system agent decides branch / integrate (merge) / maintain (Fig. 3).

It owns the authoritative swarm table (stable unique swarm ids, one leader each) and
publishes it every step as the plan. Its inputs are the swarm agents' statistics (per
mobility sector around the leader: the members' mean mobility score s_m, eq. 1, and how open
the sector is; the way the swarm came) and the robots' reports (who is still heard, where
each is in its leader's frame, and UWB contacts between robots and other swarms' leaders).

The paper gives the flow and the thresholds' names — c_r is compared with th_b to branch and
with th_i to integrate, from "individual robot data and aggregated swarm information" — not
the rule. Ours, evaluated every ``decision_period`` steps:

1. Maintain: a robot not heard for ``lost_after`` steps leaves its swarm; a swarm that lost
   its leader gets the best-scored member as leader. A robot in no swarm that has a UWB
   contact with a leader within ``contact_range`` joins that leader's swarm. A robot in no
   swarm that is heard but has been near no leader at every decision for ``reform_wait``
   steps founds a swarm of its own (``reform``; the lowest such robot id, one swarm per
   decision, while an agent is free and the swarm cap allows):
   after a radio outage has dissolved every swarm, swarms form again around whoever is heard
   first, and robots near them join.
2. Integrate (Method B): a swarm that meets another — their leaders in UWB contact within
   ``contact_range`` — merges into it when it is small (c_r <= th_i) or at a dead end: for
   ``dead_end_steps`` it saw no open sector outside the way it came (:func:`dead_end`).
3. Branch (Method B): a swarm with c_r >= th_b whose statistics show two or more separated
   good directions (:func:`good_directions`: runs of sectors that are open, hold members
   and score s_m >= ``good_score``, the way it came left out) splits: the members towards one
   of them (not the one nearest the leader's heading) form a new swarm, led by the one
   farthest out; each part keeps at least th_i robots. Both swarms get the direction of
   their branch (the plan's ``toward``) for their next leg.

Our first rule read "good" from s_m alone, whose motion term started at 1: every swarm split
at step 10 in open space, into swarms too small to split again at a junction. Now nothing is
good before members have been seen moving freely there, open space is one direction, and a
corridor is one direction ahead (the way back does not count): a swarm branches where the
cave branches. Swarms involved in a branch or merge do not restructure again for
``cooldown`` steps. th_b and th_i are the config's, or, in Method C, the system policy's
action at this decision (``thresholds`` of :meth:`SystemAgent.step`). Every change is an
:class:`Event` with its step and reason (the sectors and their scores).

Method C may instead choose eq. 7's action itself (``directive`` of :meth:`SystemAgent.step`,
one of :data:`DIRECTIVES`): the policy then decides *whether* to restructure and the rule
*how*. ``maintain``: no branch or merge at this decision. ``branch``: the largest swarm that
may (c_r >= th_b, out of its cooldown, a free agent) splits toward its good directions, or,
if fewer than two are scored, its open ones (``direction_needs_score`` off): the policy
takes on the evidence the rule would wait for. ``integrate``: the smallest swarm whose
leader is in contact with another leader merges into that swarm, whatever its size. One
change per decision; the config's th_b and th_i still bound the sizes.

Each swarm is served by one agent of a pool of ``swarm_agents`` + 1 swarm-agent processes
(one standby); the plan names it. A branch needs a free live agent and fewer than
``swarm_agents`` swarms. When a swarm's agent is gone (its process died), the lowest free live
agent, the standby included, takes the swarm over at once (a ``failover`` event).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from swarmrt.agents.params import SystemParams
from swarmrt.agents.swarm import sector_centres
from swarmrt.sim.kernels import wrap_angle

DIRECTIVES = ("maintain", "branch", "integrate")
"""Eq. 7's system action a_u, in the order of the discrete policy's outputs."""


@dataclass
class Swarm:
    """One swarm as the system agent sees it."""

    sid: int
    leader: int
    members: list[int]
    agent: int = 0
    changed: int = -(10**9)
    dead_since: int | None = None
    toward: tuple[int, float] | None = None
    """After a branch: (stamp, angle), the direction of the swarm's branch in its leader's
    frame of the reports of that stamp."""


DETAIL_MAX = 256
"""Longest event detail: the plan message's limit (docs/protocol.md)."""


@dataclass(frozen=True)
class Event:
    """A change of the swarm structure, as recorded in events.csv. A detail longer than
    :data:`DETAIL_MAX` (a swarm of many sectors, say) is cut to fit, ending in ``...``."""

    step: int
    kind: str
    swarm: int
    detail: str

    def __post_init__(self) -> None:
        if len(self.detail) > DETAIL_MAX:
            object.__setattr__(self, "detail", self.detail[: DETAIL_MAX - 3] + "...")

    def as_dict(self) -> dict:
        """The event as a plain map (for messages and CSV rows)."""
        return {"step": self.step, "kind": self.kind, "swarm": self.swarm, "detail": self.detail}


@dataclass
class SwarmStats:
    """The latest statistics a swarm agent sent about its swarm."""

    stamp: int
    members: np.ndarray
    sectors: np.ndarray
    scores: np.ndarray
    sector_scores: np.ndarray
    mean_score: float
    openness: np.ndarray
    """Per mobility sector: the mean fuzzy membership mu of its VFH sectors (1 = open)."""
    back: float
    """Bearing of the way the swarm came, leader frame; NaN until the leader has travelled
    its trail taut (``_TAUT`` x ``trail_length`` from where the trail starts, as
    ``SwarmDecision.back``), so no swarm branches before it has gone that far."""


@dataclass
class Contacts:
    """What the reports tell: when each robot was last heard, its UWB contacts, and where it
    is in its leader's frame.

    ``stamp[a, b]`` is the last step robot a measured robot b by UWB (-1: never) and
    ``range[a, b]`` that distance. ``frame[a]`` is the leader robot a last reported its
    position to (-1: none), at step ``pose_stamp[a]``: ``q[a]`` in that leader's frame, and
    ``phi[a]`` the leader's heading minus its own.
    """

    heard: np.ndarray
    stamp: np.ndarray
    range: np.ndarray
    frame: np.ndarray
    pose_stamp: np.ndarray
    q: np.ndarray
    phi: np.ndarray

    @staticmethod
    def new(n_robots: int) -> Contacts:
        """Nothing heard yet; every robot counts as heard at step 0."""
        return Contacts(np.zeros(n_robots, np.int64), np.full((n_robots, n_robots), -1, np.int64),
                        np.full((n_robots, n_robots), np.inf), np.full(n_robots, -1, np.int64),
                        np.full(n_robots, -1, np.int64), np.full((n_robots, 2), np.nan),
                        np.full(n_robots, np.nan))

    def record(self, rid: np.ndarray, stamp: np.ndarray, target: np.ndarray,
               rng: np.ndarray) -> None:
        """Fold in reports: robot ids, their stamps, contact targets (-1 none) and ranges."""
        np.maximum.at(self.heard, rid, stamp)
        ok = (target >= 0) & (target < len(self.heard)) & np.isfinite(rng)
        self.stamp[rid[ok], target[ok]] = stamp[ok]
        self.range[rid[ok], target[ok]] = rng[ok]

    def record_poses(self, rid: np.ndarray, stamp: np.ndarray, frame: np.ndarray,
                     q: np.ndarray, phi: np.ndarray) -> None:
        """Fold in reported positions: robot ids, stamps, the leader each position is
        relative to, positions (NaN: none) and relative headings. Older ones are ignored."""
        ok = (stamp > self.pose_stamp[rid]) & np.isfinite(q[:, 0]) & np.isfinite(phi)
        r = rid[ok]
        self.frame[r], self.pose_stamp[r] = frame[ok], stamp[ok]
        self.q[r], self.phi[r] = q[ok], phi[ok]

    def pose(self, rid: int, leader: int, since: int) -> tuple[int, np.ndarray, float] | None:
        """(stamp, q, phi) of robot ``rid`` in ``leader``'s frame if reported at ``since`` or
        later, else None."""
        if self.frame[rid] != leader or self.pose_stamp[rid] < since:
            return None
        return int(self.pose_stamp[rid]), self.q[rid], float(self.phi[rid])


def _behind(n: int, back: float, cone: float) -> np.ndarray:
    """Sectors whose centres lie within ``cone`` of the bearing ``back`` (none if NaN)."""
    if not np.isfinite(back):
        return np.zeros(n, bool)
    off = np.abs(wrap_angle(sector_centres(n) - back))
    return off <= cone


def good_directions(st: SwarmStats, p: SystemParams) -> list[list[int]]:
    """The separated good directions of a swarm: circular runs of sectors, none of them bad,
    each holding at least one good sector.

    A sector is *good* when it is open (``openness`` >= ``open_score``) and scored (members
    there whose motion has been seen) with mean s_m >= ``good_score``: members move freely
    there and nothing blocks it. It is *bad* when it is closed, or holds members not scored
    (held in the swarm's core, or not seen moving yet), or lies within ``back_cone`` of the
    way the swarm came. An open sector with no members (the leader's own path, which
    followers keep clear, or a place nobody has moved in yet), or one scored below
    ``good_score``, is neither: it joins its neighbours. So open space is one direction, a
    corridor one (ahead), a T-junction or a room with two exits two. Runs are returned in
    sector order of their first sector.

    With ``direction_needs_score`` off, a sector scored below ``good_score`` is bad and every
    other open one good: a run need not hold members who were seen moving there. In a tube
    the followers trail behind the leader and are seldom out in both arms of a junction, so
    this branches more; but a sector is open when no IR hit is remembered there, known or
    not, and such swarms split in corridors, at their unseen sides (docs/what_we_tried.md,
    "Branching on open sectors alone").
    """
    if not np.isfinite(st.back):
        return []
    n = len(st.sector_scores)
    scored = np.isfinite(st.sector_scores)
    scores = np.where(scored, st.sector_scores, 0.0)
    present = np.bincount(st.sectors[st.sectors >= 0], minlength=n)[:n] > 0
    is_open = st.openness >= p.open_score
    good = is_open & scored & (scores >= p.good_score)
    bad = ~is_open | (present & ~scored) | _behind(n, st.back, p.back_cone)
    if not p.direction_needs_score:
        bad |= scored & (scores < p.good_score)
        good = ~bad
    if not bad.any():
        return [list(range(n))] if good.any() else []
    start = int(np.flatnonzero(bad)[0])  # walk the circle from a bad sector
    runs: list[list[int]] = []
    current: list[int] = []
    for k in [(start + i) % n for i in range(n + 1)]:
        if not bad[k]:
            current.append(k)
        elif current:
            runs.append(current)
            current = []
    return sorted(run for run in runs if good[run].any())


def dead_end(st: SwarmStats, p: SystemParams) -> bool:
    """Whether no sector outside the way the swarm came is open (``open_score``). A swarm
    that has not come from anywhere yet is at no dead end."""
    if not np.isfinite(st.back):
        return False
    n = len(st.openness)
    ahead = ~_behind(n, st.back, p.back_cone)
    return not bool((st.openness[ahead] >= p.open_score).any())


@dataclass
class SystemAgent:
    """The system agent of one world (see the module docstring for the rule)."""

    params: SystemParams
    n_robots: int
    mobility_sectors: int = 8
    swarms: dict[int, Swarm] = field(default_factory=dict)
    next_id: int = 0
    live: set[int] = field(default_factory=set)
    events: list[Event] = field(default_factory=list)
    thresholds: tuple[int, int] = (0, 0)
    """(th_b, th_i) of the current decision."""
    reform: bool = True
    """Whether robots in no swarm found swarms (``params.reform``; never without a formation)."""
    alone_since: dict[int, int] = field(default_factory=dict)
    """Robots heard, in no swarm and near no leader at every decision since this step."""

    def __post_init__(self) -> None:
        self.thresholds = (self.params.th_b, self.params.th_i)
        self.reform = self.reform and self.params.reform

    @classmethod
    def start(cls, params: SystemParams, n_robots: int, mobility_sectors: int = 8,
              formation: bool = True) -> SystemAgent:
        """The initial deployment: one swarm of every robot led by robot 0, or none."""
        agent = cls(params, n_robots, mobility_sectors, reform=formation)
        if formation:
            agent.swarms[0] = Swarm(0, 0, list(range(n_robots)))
            agent.next_id = 1
        return agent

    def step(self, t: int, contacts: Contacts, stats: dict[int, SwarmStats],
             live_agents: set[int] | None = None,
             thresholds: tuple[int, int] | None = None,
             directive: str | None = None) -> list[Event]:
        """Decide at step t; returns this step's events (also appended to ``events``).

        ``live_agents``: the pool agents alive now (default: agents 0 .. ``swarm_agents`` - 1,
        i.e. the pool without its standby, index ``swarm_agents``);
        ``thresholds``: (th_b, th_i) for this decision (default: the config's);
        ``directive``: eq. 7's action chosen by a policy (one of :data:`DIRECTIVES`), which
        replaces the rule's when and keeps its how (module docstring); None: the rule.
        """
        if directive is not None and directive not in DIRECTIVES:
            raise ValueError(f"directive must be one of {DIRECTIVES}, got {directive!r}")
        live = set(range(self.params.swarm_agents)) if live_agents is None else live_agents
        new: list[Event] = []
        self._failover(t, live, new)
        if t == 0 or t % self.params.decision_period:
            self.events.extend(new)
            return new
        self.live = live
        self.thresholds = (self.params.th_b, self.params.th_i) if thresholds is None \
            else thresholds
        self._maintain(t, contacts, stats, new)
        if self.params.branching:
            if directive in (None, "integrate"):
                self._integrate(t, contacts, stats, new, chosen=directive is not None)
            if directive in (None, "branch"):
                self._branch(t, contacts, stats, new, chosen=directive is not None)
        self.events.extend(new)
        return new

    def plan(self) -> list[dict]:
        """The swarm table as plan entries, by swarm id (``toward``: [stamp, angle] or None)."""
        return [{"swarm": s.sid, "leader": s.leader, "members": list(s.members),
                 "agent": s.agent, "toward": None if s.toward is None else list(s.toward)}
                for s in sorted(self.swarms.values(), key=lambda s: s.sid)]

    def _free_agent(self, live: set[int]) -> int | None:
        """The lowest live pool agent serving no swarm. The pool is ``swarm_agents`` agents
        plus a standby (index ``swarm_agents``), so a failover finds one even while all of
        ``swarm_agents`` swarms exist; branching is capped by the swarm count instead."""
        busy = {s.agent for s in self.swarms.values()}
        free = sorted(a for a in live if a not in busy and a <= self.params.swarm_agents)
        return free[0] if free else None

    def _failover(self, t: int, live: set[int], new: list[Event]) -> None:
        for s in sorted(self.swarms.values(), key=lambda s: s.sid):
            if s.agent in live:
                continue
            agent = self._free_agent(live)
            if agent is None:
                continue
            new.append(Event(t, "failover", s.sid, f"swarm agent {s.agent} of swarm {s.sid} "
                             f"is gone; agent {agent} takes over"))
            s.agent = agent

    def restore(self, t: int, entries: list[dict]) -> None:
        """Resume from a swarm table heard in reports or an earlier plan (failover)."""
        self.swarms = {int(e["swarm"]): Swarm(int(e["swarm"]), int(e["leader"]),
                                              sorted(int(m) for m in e["members"]),
                                              int(e.get("agent", 0)), t,
                                              toward=_toward(e.get("toward")))
                       for e in entries}
        self.next_id = max(self.swarms, default=-1) + 1

    # -- maintain -------------------------------------------------------------------------

    def _maintain(self, t: int, contacts: Contacts, stats: dict[int, SwarmStats],
                  new: list[Event]) -> None:
        lost = set(np.flatnonzero(t - contacts.heard > self.params.lost_after).tolist())
        for s in list(self.swarms.values()):
            gone = [m for m in s.members if m in lost]
            if gone:
                s.members = [m for m in s.members if m not in lost]
                new.append(Event(t, "lost", s.sid, f"robots {gone} not heard for "
                                 f"{self.params.lost_after} steps left swarm {s.sid}"))
            if not s.members:
                del self.swarms[s.sid]
                new.append(Event(t, "dissolve", s.sid, f"swarm {s.sid} has no member left"))
            elif s.leader not in s.members:
                old = s.leader
                s.leader = self._best_member(s.members, stats.get(s.sid))
                new.append(Event(t, "leader", s.sid, f"leader {old} lost; robot {s.leader} "
                                 f"leads swarm {s.sid}"))
        self._rejoin(t, contacts, lost, new)

    def _rejoin(self, t: int, contacts: Contacts, lost: set[int], new: list[Event]) -> None:
        placed = {m for s in self.swarms.values() for m in s.members}
        alone = [rid for rid in range(self.n_robots) if rid not in placed and rid not in lost]
        for rid in list(alone):
            best = self._nearest_leader(t, contacts, rid, exclude=None) if self.swarms \
                else None
            if best is not None:
                s = self.swarms[best[0]]
                s.members = sorted([*s.members, rid])
                alone.remove(rid)
                new.append(Event(t, "join", s.sid, f"robot {rid} in UWB contact with leader "
                                 f"{s.leader} joined swarm {s.sid}"))
        self.alone_since = {rid: self.alone_since.get(rid, t) for rid in alone}
        waited = [rid for rid in alone if t - self.alone_since[rid] >= self.params.reform_wait]
        if waited:  # joining first; then the lowest robot alone long enough may found a swarm
            self._found(t, waited[0], new)

    def _found(self, t: int, rid: int, new: list[Event]) -> None:
        """Robot ``rid``, heard and in no swarm, near no leader, founds a swarm (``reform``)."""
        cap = self.params.swarm_agents if self.params.branching else 1
        agent = self._free_agent(self.live) if self.reform and len(self.swarms) < cap else None
        if agent is None:
            return
        sid = self.next_id
        self.next_id += 1
        self.swarms[sid] = Swarm(sid, rid, [rid], agent)
        new.append(Event(t, "form", sid, f"robot {rid}, heard but in no swarm and near no "
                         f"leader, founds swarm {sid} (swarm agent {agent})"))

    def _nearest_leader(self, t: int, contacts: Contacts, rid: int,
                        exclude: int | None) -> tuple[int, float] | None:
        """(swarm, range) of the swarm whose leader robot ``rid`` ranged (or which ranged
        ``rid``) nearest, within ``contact_range`` and ``contact_memory``; None if none."""
        p = self.params
        best, best_range = None, np.inf
        for s in sorted(self.swarms.values(), key=lambda s: s.sid):
            if s.sid == exclude or s.leader == rid:
                continue
            for a, b in ((rid, s.leader), (s.leader, rid)):
                age = t - contacts.stamp[a, b]
                r = contacts.range[a, b]
                if contacts.stamp[a, b] >= 0 and age <= p.contact_memory and r < best_range \
                        and r <= p.contact_range:
                    best, best_range = s.sid, r
        return None if best is None else (best, float(best_range))

    @staticmethod
    def _best_member(members: list[int], stats: SwarmStats | None) -> int:
        if stats is None:
            return min(members)
        score = dict(zip(stats.members.tolist(), stats.scores.tolist(), strict=True))
        return min(members, key=lambda m: (-score.get(m, -np.inf), m))

    # -- integrate ------------------------------------------------------------------------

    def _integrate(self, t: int, contacts: Contacts, stats: dict[int, SwarmStats],
                   new: list[Event], chosen: bool = False) -> None:
        """The rule's merges; ``chosen`` (the policy chose integrate): the smallest swarm
        in contact with another merges, whatever its size, and no other."""
        p = self.params
        order = sorted(self.swarms, key=lambda sid: (len(self.swarms[sid].members), sid)) \
            if chosen else sorted(self.swarms)
        for sid in order:
            s = self.swarms.get(sid)
            if s is None or t - s.changed < p.cooldown:
                continue
            reason = None  # the policy's choice needs none
            if not chosen:
                reason = self._merge_reason(t, s, stats.get(sid))
                if reason is None:
                    continue
            met = self._nearest_leader(t, contacts, s.leader, exclude=sid)
            if met is None:
                continue
            target, gap = met
            into = self.swarms[target]
            into.members = sorted(into.members + s.members)
            into.changed = t
            into.toward = None
            del self.swarms[sid]
            why = f"{len(s.members)} robots" + ("" if chosen else f", {reason}")
            detail = (f"swarm {sid} ({why}) met swarm {target} (leader {into.leader} at "
                      f"{gap:.2f} m) and merged into it")
            new.append(Event(t, "merge", sid, f"pi_s chose integrate: {detail}" if chosen
                             else detail))
            if chosen:
                return

    def _merge_reason(self, t: int, s: Swarm, stats: SwarmStats | None) -> str | None:
        """Why swarm ``s`` integrates into a swarm it meets, or None: small, or at a dead end
        for ``dead_end_steps``."""
        p = self.params
        at_dead_end = stats is not None and dead_end(stats, p)
        if not at_dead_end:
            s.dead_since = None
        elif s.dead_since is None:
            s.dead_since = t
        th_i = self.thresholds[1]
        if len(s.members) <= th_i:
            return f"c_r={len(s.members)} <= th_i={th_i}"
        if at_dead_end and t - s.dead_since >= p.dead_end_steps:
            return (f"dead end: no sector open outside the way back for {t - s.dead_since} "
                    f"steps, openness {_fmt(stats.openness)}")
        return None

    # -- branch ---------------------------------------------------------------------------

    def _branch(self, t: int, contacts: Contacts, stats: dict[int, SwarmStats],
                new: list[Event], chosen: bool = False) -> None:
        """The rule's branches; ``chosen`` (the policy chose branch): the largest swarm that
        can split does, into its open directions if fewer than two are good, and no other."""
        p = self.params
        order = sorted(self.swarms, key=lambda sid: (-len(self.swarms[sid].members), sid)) \
            if chosen else sorted(self.swarms)
        for sid in order:
            s = self.swarms[sid]
            st = stats.get(sid)
            if st is None or len(s.members) < self.thresholds[0] \
                    or t - s.changed < p.cooldown:
                continue
            agent = self._free_agent(self.live)
            if agent is None or len(self.swarms) >= p.swarm_agents:
                return
            directions = good_directions(st, p)
            why = ""
            if chosen and len(directions) < 2:
                directions = good_directions(st, replace(p, direction_needs_score=False))
                why = "pi_s chose branch, open directions: "
            elif chosen:
                why = "pi_s chose branch: "
            if len(directions) < 2:
                continue
            keep, go = self._assign_directions(st, directions)
            group = self._split_group(s, st, go)
            if group is None:
                continue
            leader = self._front_member(group, s.leader, st, go, contacts, t)
            s.members = [m for m in s.members if m not in group]
            s.changed = t
            s.toward = self._course_of_kept(s, st, keep, contacts, t)
            nid = self.next_id
            self.next_id += 1
            self.swarms[nid] = Swarm(nid, leader, sorted(group), agent, t,
                                     toward=self._course_of_branch(leader, s.leader,
                                                                   contacts, t))
            new.append(Event(t, "branch", nid, f"{why}swarm {sid} "
                             f"({len(s.members) + len(group)} robots) split {len(group)} "
                             f"toward sectors {go} ({_describe(st, go)}), keeps {keep} "
                             f"({_describe(st, keep)}), back {_back(st)}; robot {leader} "
                             f"leads swarm {nid}"))
            if chosen:
                return

    def _assign_directions(self, st: SwarmStats, directions: list[list[int]]
                           ) -> tuple[list[int], list[int]]:
        """(kept, branched): the swarm keeps the direction nearest its leader's heading
        (sector 0), the new swarm takes the best-scored of the others (a run nobody has
        scored yet ranks below a scored one)."""
        n = len(st.sector_scores)

        def off_heading(run: list[int]) -> int:
            return min(min(k, n - k) for k in run)

        def score(run: list[int]) -> float:
            mean = _run_score(st, run)
            return -np.inf if np.isnan(mean) else mean

        keep = min(directions, key=lambda r: (off_heading(r), -score(r), r))
        others = [r for r in directions if r is not keep]
        go = max(others, key=lambda r: (score(r), -off_heading(r), [-k for k in r]))
        return keep, go

    def _split_group(self, s: Swarm, st: SwarmStats, go: list[int]) -> list[int] | None:
        """Up to half the swarm (``len(members) // 2``, leader and unlocated members counted in
        the size) from its located followers nearest the sectors ``go`` (those in it first),
        if both parts keep at least th_i robots (and two: a leader and a follower)."""
        n = len(st.sector_scores)
        where = _sector_of_member(st)
        followers = [m for m in s.members if m != s.leader and where.get(m, -1) >= 0]

        def distance(m: int) -> tuple[int, int]:
            d = min(min(abs(where[m] - k), n - abs(where[m] - k)) for k in go)
            return (d, m)

        group = sorted(followers, key=distance)[: len(s.members) // 2]
        least = max(self.thresholds[1], 2)
        if len(group) < least or len(s.members) - len(group) < least:
            return None
        return sorted(group)

    @staticmethod
    def _front_member(group: list[int], leader: int, st: SwarmStats, go: list[int],
                      contacts: Contacts, t: int) -> int:
        """The new swarm's leader: of its members out in the sectors ``go``, the one farthest
        from the old leader (the furthest into its branch) by the latest reported positions;
        else the best-scored."""
        where = _sector_of_member(st)
        placed = [(float(np.hypot(*pose[1])), m) for m in group if where.get(m) in go
                  and (pose := contacts.pose(m, leader, t - 2)) is not None]
        if placed:
            return max(placed, key=lambda x: (x[0], -x[1]))[1]
        return SystemAgent._best_member(group, st)

    @staticmethod
    def _course_of_branch(leader: int, old_leader: int, contacts: Contacts,
                          t: int) -> tuple[int, float] | None:
        """The new swarm's direction: away from the old leader, in the new leader's frame
        (its position q in the old leader's frame, turned by its relative heading phi)."""
        pose = contacts.pose(leader, old_leader, t - 2)
        if pose is None:
            return None
        stamp, q, phi = pose
        return stamp, wrap_angle(float(np.arctan2(q[1], q[0]) + phi))

    def _course_of_kept(self, s: Swarm, st: SwarmStats, keep: list[int], contacts: Contacts,
                        t: int) -> tuple[int, float] | None:
        """The old swarm's direction: towards its remaining members in the sectors ``keep``
        (their mean reported position, leader frame), else None."""
        where = _sector_of_member(st)
        poses = [pose for m in s.members if m != s.leader and where.get(m, -1) in keep
                 and (pose := contacts.pose(m, s.leader, t - 2)) is not None]
        if not poses:
            return None
        stamp = max(p[0] for p in poses)
        xy = np.mean([p[1] for p in poses if p[0] == stamp], axis=0)
        return stamp, float(np.arctan2(xy[1], xy[0]))


def _toward(value) -> tuple[int, float] | None:
    return None if value is None else (int(value[0]), float(value[1]))


def _fmt(values: np.ndarray) -> str:
    return "[" + " ".join("-" if not np.isfinite(v) else f"{v:.1f}" for v in values) + "]"


def _run_score(st: SwarmStats, run: list[int]) -> float:
    """The mean s_m of a run's scored sectors; NaN when none of them is scored."""
    scores = st.sector_scores[run]
    return float(np.nanmean(scores)) if np.isfinite(scores).any() else np.nan


def _describe(st: SwarmStats, run: list[int]) -> str:
    mean = _run_score(st, run)
    scored = "none" if np.isnan(mean) else f"{mean:.2f}"
    return f"s_m {scored}, open {np.mean(st.openness[run]):.2f}"


def _back(st: SwarmStats) -> str:
    if not np.isfinite(st.back):
        return "none"
    return f"{np.degrees(st.back) % 360:.0f} deg"


def _sector_of_member(st: SwarmStats) -> dict[int, int]:
    """Each located member's mobility sector (-1: not in any), by robot id."""
    return {int(m): int(sec) for m, sec in zip(st.members, st.sectors, strict=True)}
