"""The fast path's radio: what every receiver of W worlds sees under impairment, batched.

Without impairment every receiver sees, in step t, the radio copies stamped t-1
(docs/design.md §4), and one array per level serves them all. Under impairment (any
``[[impairment]]`` rule) receivers differ: every (world, key, receiver) is a *view* that holds
the newest copy visible to it, by the rule of :mod:`swarmrt.runtime.bus.inbox` - in step t the
newest copy stamped in (max(current, t-1-depth), t-1] whose visible step is <= t, else the copy
it already holds. The visible step is :func:`swarmrt.runtime.bus.impairment.copy_visible_from`,
the very function the in-process runner and the role processes call, with the same
counter-based draws; so a fast run and an in-process run of one seed stay equal step for step
under impairment too (tests/test_runners.py).

What the views hold is what the roles would have heard:

- each robot: the plan (:class:`PlanBook`) and its swarm's command;
- each swarm agent (by swarm id): the plan, and every robot's report (its own copy, kept in
  arrays of W x N agent slots x N robots, as the swarm kernel takes them);
- each system agent: every report and the statistics of the swarms of its own plan.

Views are scanned with one compiled call per kind of receiver (:func:`scan_views`) over all
worlds; each copy's visibility is decided once per (world, link, stamp) and cached in a ring
over the last ``depth + 1`` stamps, and Gilbert-Elliott chains advance per link as stamps are
asked for. The published messages themselves are kept for as long as a view may hold them:
reports in a ring of that depth (a view copies the report it takes), swarm commands and
statistics by stamp while a view refers to them, plans as versions.

The geometry radio's link state of step t is computed here from the worlds at the start of
step t (positions, the plan each system agent holds), with
:func:`swarmrt.runtime.bus.impairment.geometry_link_state` as the in-process runner does.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from swarmrt.agents.individual import ALONE, FOLLOWER, LEADER, RobotHeard
from swarmrt.agents.lists import neighbour_lists
from swarmrt.runtime.bus.impairment import (
    NEVER,
    ImpairmentModel,
    LinkStats,
    burst_draw_index,
    chain_states,
    copy_visible_from,
    endpoint,
    geometry_link_state,
    link_entity,
    rule_table,
)
from swarmrt.runtime.bus.inbox import horizon
from swarmrt.runtime.bus.keys import PREFIX, radio_endpoint
from swarmrt.sim.jit import njit

ROBOT, AGENT, SYSTEM = 0, 1, 2
"""Endpoint kinds in the compiled link table."""
_KINDS = {"robot": ROBOT, "swarm-agent": AGENT, "system": SYSTEM}
MISSING = -1
"""A view holding no copy yet; a stamp no key was published with."""


class LinkArrays(NamedTuple):
    """Every registered (key, receiver) link: its key, its draws' entity, the rules that
    select it, and which end of it is an agent (for the geometry radio's table)."""

    key: np.ndarray
    entity: np.ndarray
    selected: np.ndarray
    agent_kind: np.ndarray
    agent_id: np.ndarray
    other_kind: np.ndarray
    other_id: np.ndarray


class RuleArrays(NamedTuple):
    """The rules, compiled: the decision table and the burst and geometry rules' details."""

    table: np.ndarray
    burst_rule: np.ndarray
    burst_start: np.ndarray
    burst_index: np.ndarray
    burst_p_gb: np.ndarray
    burst_p_bg: np.ndarray
    burst_pi: np.ndarray
    geo_rule: int


class ViewArrays(NamedTuple):
    """Per (world, link): the stamp the view holds, the cached visibility of recent stamps
    (``tag`` says which stamp a ring slot holds), and the burst chains' recent states."""

    cur: np.ndarray
    vis: np.ndarray
    tag: np.ndarray
    ge_last: np.ndarray
    ge_ring: np.ndarray


class GeoArrays(NamedTuple):
    """The geometry radio's link states of recent stamps, per world (ring by stamp)."""

    tag: np.ndarray
    loss: np.ndarray
    row: np.ndarray
    place: np.ndarray


# ---------------------------------------------------------------------------- compiled scans


@njit(cache=True)
def _chain_at(w, j, b, s, ring, seeds, links, rules, views):
    """State of burst rule b's chain on (world w, link j) at stamp s, advancing it."""
    last = views.ge_last[w, j, b]
    if s > last:
        start = rules.burst_start[b]
        first = max(last + 1, start)
        prev = views.ge_ring[w, j, b, (first - 1) % ring] if first > start else False
        states = np.empty(s - first + 1, np.bool_)
        chain_states(seeds[w], links.entity[j], rules.burst_index[b], start, first, prev,
                     rules.burst_p_gb[b], rules.burst_p_bg[b], rules.burst_pi[b], states)
        for k in range(states.shape[0]):
            views.ge_ring[w, j, b, (first + k) % ring] = states[k]
        views.ge_last[w, j, b] = s
    return views.ge_ring[w, j, b, s % ring]


@njit(cache=True)
def _geo_loss(w, j, s, ring, links, geo, robots):
    """The link's loss at stamp s from the link state of that stamp (1.0: none, no link)."""
    slot = s % ring
    if geo.tag[slot] != s:
        return 1.0
    if links.agent_kind[j] == SYSTEM:
        row = 0
    elif links.agent_id[j] < geo.row.shape[2]:
        row = geo.row[slot, w, links.agent_id[j]]
    else:
        row = -1
    kind, ident = links.other_kind[j], links.other_id[j]
    if kind == ROBOT:
        col = ident
    elif kind == SYSTEM:
        col = robots
    elif ident < geo.place.shape[2]:
        col = geo.place[slot, w, ident]
    else:
        col = -1
    if row < 0 or col < 0:
        return 1.0
    return geo.loss[slot, w, row, col]


@njit(cache=True)
def _decide(w, j, s, ring, seeds, links, rules, views, geo, robots, bad, geo_p):
    """The visible step of copy s on (world w, link j), decided and cached."""
    slot = s % ring
    table = rules.table
    bad[:] = False
    geo_p[:] = 0.0
    for b in range(rules.burst_rule.shape[0]):
        i = rules.burst_rule[b]
        stop = table[i, 2]
        if links.selected[j, i] and s >= table[i, 1] and (stop < 0.0 or s < stop):
            bad[i] = _chain_at(w, j, b, s, ring, seeds, links, rules, views)
    if rules.geo_rule >= 0:
        geo_p[rules.geo_rule] = _geo_loss(w, j, s, ring, links, geo, robots)
    v = copy_visible_from(seeds[w], links.entity[j], s, links.selected[j], table, bad, geo_p)
    views.vis[w, j, slot] = v
    views.tag[w, j, slot] = s
    return v


@njit(cache=True)
def scan_views(t, depth, ring, worlds, link_ids, seeds, links, rules, views, pub, geo, robots,
               out_new, out_status):
    """Bring views (worlds[q], link_ids[q]) up to step t.

    ``out_new[q]``: the stamp the view takes now, or -1 (it keeps what it holds).
    ``out_status[q]``: the copy stamped t-1 was dropped (0), delivered (1), or not published
    (-1) - the accounting of :func:`swarmrt.runtime.bus.inbox.account`.
    """
    nr = rules.table.shape[0]
    bad = np.zeros(nr, np.bool_)
    geo_p = np.zeros(nr)
    for q in range(worlds.shape[0]):
        w, j = worlds[q], link_ids[q]
        k = links.key[j]
        lo = max(views.cur[w, j], t - 1 - depth)
        chosen, status = -1, -1
        for s in range(t - 1, lo, -1):
            slot = s % ring
            if pub[w, k, slot] != s:
                continue
            if views.tag[w, j, slot] == s:
                v = views.vis[w, j, slot]
            else:
                v = _decide(w, j, s, ring, seeds, links, rules, views, geo, robots, bad, geo_p)
            if s == t - 1:
                status = 0 if v == NEVER else 1
            if v != NEVER and v <= t:
                chosen = s
                break
        if chosen >= 0:
            views.cur[w, j] = chosen
        out_new[q] = chosen
        out_status[q] = status


# ----------------------------------------------------------------------- plans and reports


class PlanVersions:
    """Every distinct plan of every world, numbered (version 0: the deployment plan), with
    what a robot reads from each, stacked as arrays (robot beliefs, padded leader lists)."""

    def __init__(self, initial: list[dict[str, Any]], n: int) -> None:
        self.n = n
        self.entries: list[list[dict[str, Any]]] = []
        self.thresholds: list[tuple[int, int] | None] = []
        """The a_u = (th_b, th_i) each version carries (Method C; None: the config's)."""
        self._rows: list[tuple[np.ndarray, ...]] = []
        self.add(initial)

    def add(self, entries: list[dict[str, Any]],
            thresholds: tuple[int, int] | None = None) -> int:
        """Number a new plan (its entries and the thresholds it carries); returns its
        version."""
        self.thresholds.append(thresholds)
        n = self.n
        swarm, leader = np.full(n, -1, np.int64), np.full(n, -1, np.int64)
        role, size = np.full(n, ALONE, np.int64), np.zeros(n, np.int64)
        for e in entries:
            idx = np.asarray(e["members"], dtype=np.int64)
            swarm[idx], leader[idx], role[idx] = e["swarm"], e["leader"], FOLLOWER
            size[idx] = len(idx)
            role[e["leader"]] = LEADER
        leaders = np.full(n, -1, np.int64)
        leaders[:len(entries)] = [e["leader"] for e in entries]
        self.entries.append(entries)
        self._rows.append((swarm, leader, role, size, leaders, np.int64(len(entries))))
        self.swarm, self.leader, self.role, self.size, self.leaders, self.count = (
            np.stack(col) for col in zip(*self._rows, strict=True))
        return len(self.entries) - 1

    def entry(self, version: int, sid: int) -> dict[str, Any] | None:
        """The entry of swarm ``sid`` in a version, if it has one."""
        return next((e for e in self.entries[version] if e["swarm"] == sid), None)


class ReportStore:
    """Copies of reports, one row per (receiver, robot) view, in the fields of the fast
    path's report arrays (``template``); a view's row changes only when it takes a copy."""

    def __init__(self, template, default) -> None:
        self.arrays = template
        self.default = default
        self.names = [f.name for f in dataclasses.fields(template)]

    def clear(self, rows: slice) -> None:
        """Rows that hold no copy (an agent bound to a new swarm)."""
        for name in self.names:
            getattr(self.arrays, name)[rows] = getattr(self.default, name)[0]

    def take(self, rows: np.ndarray, robots: np.ndarray, stamps: np.ndarray, ring: list,
             size: int) -> None:
        """Row ``rows[q]`` takes robot slot ``robots[q]``'s report stamped ``stamps[q]`` (-1:
        keeps its copy) from the ring of published reports."""
        taking = stamps >= 0
        for s in np.unique(stamps[taking]).tolist():
            q = np.flatnonzero(stamps == s)
            published = ring[s % size]
            for name in self.names:
                getattr(self.arrays, name)[rows[q]] = getattr(published, name)[robots[q]]


def copy_of(reports):
    """A copy of report arrays (a dataclass of numpy arrays)."""
    return dataclasses.replace(reports, **{f.name: getattr(reports, f.name).copy()
                                           for f in dataclasses.fields(reports)})


# ------------------------------------------------------------------------------------ the radio


class HeldStats(NamedTuple):
    """The statistics copy a system agent holds for one swarm: its stamp, and the row of
    the swarm agents' outputs of that stamp."""

    stamp: int
    outputs: Any
    row: int


KEY = 1 << 32
"""Output rows are keyed by world * KEY + swarm id (as in the fast path)."""


class FastRadio:
    """The views of every receiver of W worlds (see the module docstring).

    The runner calls, per step t: :meth:`begin_step` (the link state of t), :meth:`robots`,
    :meth:`agents` + :meth:`agent_reports` and :meth:`system` (each scans its receivers' views
    and returns what they hold), then :meth:`publish` with what every role published stamped
    t. :meth:`links_of` is the radio accounting of one world, as result.json has it.
    """

    def __init__(self, cfg, grid, seeds: Sequence[int], initial: list[dict[str, Any]]) -> None:
        self.model = ImpairmentModel.from_config(0, cfg.impairment)
        self._rule_list = self.model.rules
        self.geometry = self.model.geometry
        self.grid = grid
        self.n = n = cfg.run.robots
        self.w = w = len(seeds)
        self.seeds = np.asarray(seeds, dtype=np.int64)
        self.depth = horizon(self.model, cfg.run.steps)
        self.ring = self.depth + 1
        self.rules = self._compile(self._rule_list)
        self.plans = PlanVersions(initial, n)
        self.plan_at = np.zeros((w, self.ring), np.int64)
        self.robot_plan = np.zeros(w * n, np.int64)
        self.agent_plan: list[dict[int, int]] = [{} for _ in range(w)]
        self.reports: list[Any] = [None] * self.ring
        self.outputs: dict[int, tuple[Any, np.ndarray]] = {}
        self.counts = np.zeros((w, 3), np.int64)
        # registries: keys and (key, receiver) links, with per-swarm tables of their indices
        self.key_index: dict[str, int] = {}
        self.link_index: dict[tuple[str, str], int] = {}
        self._links: dict[str, list] = {f: [] for f in LinkArrays._fields}
        self.plan_key = self._key("radio/system/plan")
        self.report_keys = np.array([self._key(f"radio/robot/{i}/report") for i in range(n)])
        self.plan_robot = np.array([self._link("radio/system/plan", f"robot/{i}")
                                    for i in range(n)], np.int64)
        self.report_system = np.array([self._link(f"radio/robot/{i}/report", "system")
                                       for i in range(n)], np.int64)
        self.sid_cap = 0
        self.cmd_key = np.zeros(0, np.int64)
        self.stats_key = np.zeros(0, np.int64)
        self.plan_agent = np.zeros(0, np.int64)
        self.stats_system = np.zeros(0, np.int64)
        self.cmd_robot = np.zeros((0, n), np.int64)
        self.report_agent = np.zeros((0, n), np.int64)
        self.views = self._view_arrays(0)
        self.pub = np.full((w, 0, self.ring), MISSING, np.int64)
        self.geo = GeoArrays(np.full(self.ring, MISSING, np.int64),
                             np.ones((self.ring if self.geometry else 1, w, n + 1, n + 1)),
                             np.full((self.ring, w, 0), -1, np.int64),
                             np.full((self.ring, w, 0), -1, np.int64))
        self._grow(8)

    # -- registries ------------------------------------------------------------------------

    @staticmethod
    def _compile(rules) -> RuleArrays:
        bursts = [i for i, r in enumerate(rules) if r.kind == "burst"]
        geo = next((i for i, r in enumerate(rules) if r.kind == "geometry"), -1)
        chains = [rules[i].burst for i in bursts]
        return RuleArrays(
            rule_table(rules), np.array(bursts, np.int64),
            np.array([rules[i].from_step for i in bursts], np.int64),
            np.array([burst_draw_index(i) for i in bursts], np.int64),
            np.array([c.p_good_to_bad for c in chains], np.float64),
            np.array([c.p_bad_to_good for c in chains], np.float64),
            np.array([c.stationary_bad() for c in chains], np.float64), geo)

    def _key(self, rel: str) -> int:
        if rel not in self.key_index:
            self.key_index[rel] = len(self.key_index)
        return self.key_index[rel]

    def _link(self, rel: str, receiver: str) -> int:
        """The index of the (key, receiver) link (registered on first use)."""
        ident = (rel, receiver)
        if ident not in self.link_index:
            sender = radio_endpoint(f"{PREFIX}/fast/{rel}")
            agent, other = (receiver, sender) if sender.startswith("robot/") else \
                (sender, receiver)
            (agent_kind, agent_id), (other_kind, other_id) = endpoint(agent), endpoint(other)
            row = {"key": self._key(rel), "entity": link_entity(rel, receiver),
                   "selected": [r.selects(rel, sender, receiver) for r in self._rule_list],
                   "agent_kind": _KINDS[agent_kind], "agent_id": agent_id,
                   "other_kind": _KINDS[other_kind], "other_id": other_id}
            for name, value in row.items():
                self._links[name].append(value)
            self.link_index[ident] = len(self.link_index)
        return self.link_index[ident]

    def _link_arrays(self) -> LinkArrays:
        f = self._links
        selected = np.array(f["selected"], dtype=np.bool_).reshape(len(f["key"]),
                                                                   len(self._rule_list))
        return LinkArrays(np.array(f["key"], np.int64), np.array(f["entity"], np.uint64),
                          selected, np.array(f["agent_kind"], np.int64),
                          np.array(f["agent_id"], np.int64), np.array(f["other_kind"], np.int64),
                          np.array(f["other_id"], np.int64))

    def _view_arrays(self, links: int) -> ViewArrays:
        w, r, b = self.w, self.ring, len(self.rules.burst_rule)
        last = np.broadcast_to(self.rules.burst_start - 1, (w, links, b)).copy()
        return ViewArrays(np.full((w, links), MISSING, np.int64),
                          np.zeros((w, links, r), np.int64),
                          np.full((w, links, r), MISSING, np.int64), last,
                          np.zeros((w, links, b, r), np.bool_))

    def _grow(self, sids: int) -> None:
        """Register the keys and links of every swarm id below ``sids``; size the arrays."""
        if sids <= self.sid_cap:
            return
        cap, n = max(sids, 2 * self.sid_cap), self.n
        new = range(self.sid_cap, cap)

        def column(values) -> np.ndarray:
            return np.asarray(list(values), dtype=np.int64)

        self.cmd_key = np.concatenate([self.cmd_key,
                                       column(self._key(f"radio/swarm/{s}/cmd") for s in new)])
        self.stats_key = np.concatenate([self.stats_key, column(
            self._key(f"radio/swarm/{s}/stats") for s in new)])
        self.plan_agent = np.concatenate([self.plan_agent, column(
            self._link("radio/system/plan", f"swarm-agent/{s}") for s in new)])
        self.stats_system = np.concatenate([self.stats_system, column(
            self._link(f"radio/swarm/{s}/stats", "system") for s in new)])
        self.cmd_robot = np.vstack([self.cmd_robot, column(
            self._link(f"radio/swarm/{s}/cmd", f"robot/{i}") for s in new
            for i in range(n)).reshape(len(new), n)])
        self.report_agent = np.vstack([self.report_agent, column(
            self._link(f"radio/robot/{i}/report", f"swarm-agent/{s}") for s in new
            for i in range(n)).reshape(len(new), n)])
        self.links = self._link_arrays()
        old = self.views
        self.views = self._view_arrays(len(self.link_index))
        for mine, theirs in zip(self.views, old, strict=True):
            mine[:, :theirs.shape[1]] = theirs
        pub = np.full((self.w, len(self.key_index), self.ring), MISSING, np.int64)
        pub[:, :self.pub.shape[1]] = self.pub
        self.pub = pub
        pad = np.full((self.ring, self.w, cap - self.sid_cap), -1, np.int64)
        self.geo = self.geo._replace(row=np.concatenate([self.geo.row, pad], axis=2),
                                     place=np.concatenate([self.geo.place, pad], axis=2))
        self.sid_cap = cap

    def _scan(self, t: int, worlds: np.ndarray, link_ids: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
        new = np.empty(len(worlds), np.int64)
        status = np.empty(len(worlds), np.int64)
        scan_views(t, self.depth, self.ring, np.ascontiguousarray(worlds, dtype=np.int64),
                   np.ascontiguousarray(link_ids, dtype=np.int64), self.seeds, self.links,
                   self.rules, self.views, self.pub, self.geo, self.n, new, status)
        return new, status

    def _count(self, worlds: np.ndarray, status: np.ndarray) -> None:
        """Account the copies stamped t-1: delivered (status 1) or dropped (0), per world."""
        self.counts[:, 1] += np.bincount(worlds[status == 1], minlength=self.w)
        self.counts[:, 2] += np.bincount(worlds[status == 0], minlength=self.w)

    # -- per step --------------------------------------------------------------------------

    def begin_step(self, t: int, positions: np.ndarray, plans: list[list[dict]]) -> None:
        """The geometry radio's link state of step t, from the worlds at its start: the
        robots' positions and the plan each system agent holds."""
        if self.geometry is None:
            return
        self._grow(max((e["swarm"] for p in plans for e in p), default=-1) + 1)
        slot, grid = t % self.ring, self.grid
        self.geo.row[slot] = -1
        self.geo.place[slot] = -1
        for w, plan in enumerate(plans):
            state = geometry_link_state(self.geometry, grid.occupied, grid.resolution,
                                        grid.start, positions[w], plan)
            self.geo.loss[slot, w, :state.loss.shape[0]] = state.loss
            for r, (sid, place) in enumerate(zip(state.swarms, state.places, strict=True)):
                self.geo.row[slot, w, sid] = r + 1
                self.geo.place[slot, w, sid] = self.n if place < 0 else place
        self.geo.tag[slot] = t

    def robots(self, t: int, alive: np.ndarray, empty) -> RobotHeard:
        """Scan every alive robot's views of the plan and of its swarm's command; what each
        robot holds (``empty``: swarm outputs with no row, for a step nobody heard any)."""
        n = self.n
        idx = np.flatnonzero(alive)
        worlds, rids = idx // n, idx % n
        plan_links = self.plan_robot[rids]
        new, status = self._scan(t, worlds, plan_links)
        self._count(worlds, status)
        took = new >= 0
        self.robot_plan[idx[took]] = self.plan_at[worlds[took], new[took] % self.ring]
        v, rid_all = self.robot_plan, np.tile(np.arange(n), self.w)
        plans = self.plans
        swarm, role, leader, size = (plans.swarm[v, rid_all], plans.role[v, rid_all],
                                     plans.leader[v, rid_all], plans.size[v, rid_all])
        plan_stamp = np.full(len(v), MISSING, np.int64)
        plan_stamp[idx] = self.views.cur[worlds, plan_links]
        self._grow(int(swarm.max(initial=-1)) + 1)
        heard = idx[swarm[idx] >= 0]
        hw = heard // n
        cmd_links = self.cmd_robot[swarm[heard], heard % n]
        _, cmd_status = self._scan(t, hw, cmd_links)
        self._count(hw, cmd_status)
        cmd_stamp = np.full(len(v), MISSING, np.int64)
        cmd_stamp[heard] = self.views.cur[hw, cmd_links]
        count = plans.count[v]
        mask = np.arange(n)[None, :] < count[:, None]
        contact_ptr = np.zeros(len(v) + 1, np.int64)
        contact_ptr[1:] = np.cumsum(count)
        contact_ids = plans.leaders[v][mask]
        return self._robot_inputs(t, swarm, role, leader, size, plan_stamp, cmd_stamp,
                                  contact_ptr, contact_ids, empty)

    def _robot_inputs(self, t, swarm, role, leader, size, plan_stamp, cmd_stamp, contact_ptr,
                      contact_ids, empty) -> RobotHeard:
        n, m = self.n, self.w * self.n
        heading, leg = np.zeros(m), np.zeros(m)
        answers, row = np.full(m, -1, np.int64), np.full(m, -1, np.int64)
        has = cmd_stamp >= 0
        cmd_age = np.where(has, t - cmd_stamp, -1)
        radio_age = t - np.maximum(plan_stamp, cmd_stamp)
        ptrs, ids, xy, offset, base = [np.zeros(1, np.int64)], [], [], 0, 0
        for s in np.unique(cmd_stamp[has]).tolist():
            out, keys = self.outputs[s]
            who = np.flatnonzero(cmd_stamp == s)
            pos = np.searchsorted(keys, (who // n) * KEY + swarm[who])
            heading[who], leg[who], answers[who] = out.heading[pos], out.leg[pos], \
                out.answers[pos]
            row[who] = offset + pos
            offset += len(keys)
            ptrs.append(out.broadcast_ptr[1:] + base)
            base += out.broadcast_ptr[-1]
            ids.append(out.broadcast_ids)
            xy.append(out.broadcast_xy)
        if ids:
            slot_ptr, slot_ids = np.concatenate(ptrs), np.concatenate(ids)
            slot_xy = np.concatenate(xy).reshape(-1, 2)
        else:
            slot_ptr, slot_ids, slot_xy = (empty.broadcast_ptr, empty.broadcast_ids,
                                           empty.broadcast_xy)
        nbr_ptr, nbr_xy = neighbour_lists(np.tile(np.arange(n, dtype=np.int64), self.w), row,
                                          slot_ptr, slot_ids, slot_xy)
        return RobotHeard(swarm, role, leader, size, radio_age, heading, leg, answers,
                          cmd_age, nbr_ptr, nbr_xy, contact_ptr, contact_ids)

    def agents(self, t: int, plans: list[list[dict]], hosted: list[dict[int, int]]
               ) -> list[list[dict]]:
        """Scan the plan views of every candidate swarm agent (those with a slot in
        ``hosted[w]``, and the swarms of each system agent's plan ``plans[w]``); the plan
        entries of the agents that serve a swarm now, per world in swarm order."""
        worlds, sids = [], []
        for w in range(self.w):
            for sid in sorted(set(hosted[w]) | {e["swarm"] for e in plans[w]}):
                worlds.append(w)
                sids.append(sid)
        ws, ss = np.array(worlds, np.int64), np.array(sids, np.int64)
        self._grow(int(ss.max(initial=-1)) + 1)
        new, status = self._scan(t, ws, self.plan_agent[ss])
        serving: list[list[dict]] = [[] for _ in range(self.w)]
        counted = np.zeros(len(worlds), bool)
        for q, (w, sid) in enumerate(zip(worlds, sids, strict=True)):
            if new[q] >= 0:
                self.agent_plan[w][sid] = int(self.plan_at[w, new[q] % self.ring])
            entry = self.plans.entry(self.agent_plan[w].get(sid, 0), sid)
            if entry is None:
                self.agent_plan[w].pop(sid, None)
            else:
                serving[w].append(entry)
                counted[q] = True
        self._count(ws[counted], status[counted])
        return serving

    def agent_thresholds(self, w: int, sid: int) -> tuple[int, int] | None:
        """The a_u the plan held by swarm agent ``sid`` of world w carries (None: the
        config's)."""
        return self.plans.thresholds[self.agent_plan[w].get(sid, 0)]

    def agent_reports(self, t: int, worlds: np.ndarray, sids: np.ndarray, slots: np.ndarray,
                      store: ReportStore) -> None:
        """Scan the report views of every serving agent (world, swarm, slot) and copy the
        reports they take into ``store`` (rows slot * N + robot)."""
        n = self.n
        ws = np.repeat(worlds, n)
        robot = np.tile(np.arange(n), len(slots))
        new, status = self._scan(t, ws, self.report_agent[sids].ravel())
        self._count(ws, status)
        store.take(np.repeat(slots, n) * n + robot, ws * n + robot, new, self.reports,
                   self.ring)

    def system(self, t: int, plans: list[list[dict]], store: ReportStore
               ) -> list[dict[int, HeldStats]]:
        """Scan every system agent's report views (copied into ``store``, one row per robot
        slot) and its views of the statistics of the swarms of its plan ``plans[w]``; returns
        the statistics each holds, per world by swarm."""
        n, m = self.n, self.w * self.n
        ws = np.repeat(np.arange(self.w), n)
        new, status = self._scan(t, ws, np.tile(self.report_system, self.w))
        self._count(ws, status)
        store.take(np.arange(m), np.arange(m), new, self.reports, self.ring)
        worlds = np.array([w for w in range(self.w) for _ in plans[w]], np.int64)
        sids = np.array([e["swarm"] for p in plans for e in p], np.int64)
        self._grow(int(sids.max(initial=-1)) + 1)
        links = self.stats_system[sids]
        _, stats_status = self._scan(t, worlds, links)
        self._count(worlds, stats_status)
        held: list[dict[int, HeldStats]] = [{} for _ in range(self.w)]
        for w, sid, stamp in zip(worlds.tolist(), sids.tolist(),
                                 self.views.cur[worlds, links].tolist(), strict=True):
            if stamp >= 0:
                out, keys = self.outputs[stamp]
                held[w][sid] = HeldStats(stamp, out, int(np.searchsorted(keys, w * KEY + sid)))
        return held

    def publish(self, t: int, reports, alive: np.ndarray, outputs, output_keys: np.ndarray,
                plans: list[list[dict]],
                thresholds: Sequence[tuple[int, int] | None] | None = None) -> None:
        """Record what was published stamped t: the reports of the robots alive in step t,
        every serving agent's command and statistics (``outputs``, rows keyed by
        ``output_keys``), and every world's plan (with the thresholds it carries in Method
        C, ``thresholds[w]``)."""
        n, slot = self.n, t % self.ring
        self.reports[slot] = copy_of(reports)
        self.pub[:, self.plan_key, slot] = t
        w_alive, r_alive = np.nonzero(alive.reshape(self.w, n))
        self.pub[w_alive, self.report_keys[r_alive], slot] = t
        worlds, sids = output_keys // KEY, output_keys % KEY
        self._grow(int(sids.max(initial=-1)) + 1)
        self.pub[worlds, self.cmd_key[sids], slot] = t
        self.pub[worlds, self.stats_key[sids], slot] = t
        self.outputs[t] = (outputs, output_keys)
        for w, plan in enumerate(plans):
            last = int(self.plan_at[w, (t - 1) % self.ring]) if t > 0 else 0
            thr = None if thresholds is None else thresholds[w]
            if plan != self.plans.entries[last] or thr != self.plans.thresholds[last]:
                last = self.plans.add(plan, thr)
            self.plan_at[w, slot] = last
        self.counts[:, 0] += (alive.reshape(self.w, n).sum(axis=1) + 1
                              + 2 * np.bincount(worlds, minlength=self.w))
        if slot == 0:
            self._forget(t)

    def _forget(self, t: int) -> None:
        """Drop published commands and statistics that no view can take or holds."""
        links = np.concatenate([self.cmd_robot.ravel(), self.stats_system])
        held = set(np.unique(self.views.cur[:, links]).tolist())
        for s in [s for s in self.outputs if s < t - self.ring and s not in held]:
            del self.outputs[s]

    def links_of(self, w: int) -> dict[str, dict[str, int]]:
        """World w's radio accounting, shaped as :meth:`LinkStats.as_dict`."""
        stats = LinkStats()
        for event, column in (("sent", 0), ("delivered", 1), ("dropped", 2)):
            stats.add("radio", event, int(self.counts[w, column]))
        return stats.as_dict()
