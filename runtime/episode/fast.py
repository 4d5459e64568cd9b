"""The batched fast path: every robot and agent of W worlds stepped with array kernels.

It runs the same decision kernels as the role processes, with the message semantics of
docs/design.md §4: in step t every role sees the body messages of step t and, without
impairment, the radio messages of step t-1. Under impairment (any ``[[impairment]]`` rule)
each receiver sees its own newest visible copies instead, kept by
:class:`swarmrt.runtime.episode.radio.FastRadio` with the same counter-based decisions as the
in-process runner. So a fast run and an in-process run of the roles give the same
trajectories for the same seed, impaired or not (tested); the fast path is just one call per
level for all robots, swarms and worlds, instead of one per role.

The system agents stay Python objects (one per world): they only restructure swarms every
``decision_period`` steps, and the per-step bookkeeping is array work.

Method C's policies act here as in the roles (:mod:`swarmrt.agents.roles`), on the same
features, but batched: one call of the system policy for all W worlds at each decision, one
call of the swarm policy for every swarm of every world one step later. The deciding object
is the exported numpy policy, or one handed in (the trainer's torch policy).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from swarmrt.agents.features import (
    OdometryCoverage,
    progress_gain,
    swarm_feature_names,
    swarm_features,
    system_features,
)
from swarmrt.agents.individual import (
    ALONE,
    FOLLOWER,
    LEADER,
    RobotDecision,
    RobotHeard,
    RobotSenses,
    RobotState,
    robot_step,
)
from swarmrt.agents.kernel_params import robot_limits, swarm_limits, vfh_defaults
from swarmrt.agents.lists import csr, neighbour_lists
from swarmrt.agents.policy import (
    Decider,
    policy_for,
    swarm_decision,
    system_choice,
    system_decision,
)
from swarmrt.agents.swarm import (
    MemberReports,
    SwarmBatch,
    SwarmDecision,
    SwarmMemory,
    swarm_step,
)
from swarmrt.agents.system import Contacts, SwarmStats, SystemAgent
from swarmrt.runtime.bus.inbox import check_within_horizon
from swarmrt.runtime.config import RunConfig
from swarmrt.runtime.episode.radio import KEY, FastRadio, ReportStore
from swarmrt.runtime.episode.record import EpisodeRecord
from swarmrt.sim.kernels import IDLE
from swarmrt.sim.maps import GridMap
from swarmrt.sim.world import World


@dataclass
class Reports:
    """The latest report of every robot slot (flat over worlds), as arrays."""

    stamp: np.ndarray
    swarm: np.ndarray
    leader: np.ndarray
    mode: np.ndarray
    ready: np.ndarray
    q: np.ndarray
    phi: np.ndarray
    ir: np.ndarray
    collided: np.ndarray
    odom_kind: np.ndarray
    odom_value: np.ndarray
    contact: np.ndarray

    @staticmethod
    def new(m: int) -> Reports:
        """No report yet from any of ``m`` robots."""
        return Reports(np.full(m, -1, np.int64), np.full(m, -1, np.int64),
                       np.full(m, -1, np.int64), np.zeros(m, np.int64), np.zeros(m, bool),
                       np.full((m, 2), np.nan), np.full(m, np.nan), np.full(m, np.nan),
                       np.zeros(m, bool), np.full(m, IDLE, np.int64), np.zeros(m),
                       np.full((m, 2), np.nan))


@dataclass
class SwarmOutputs:
    """What the bound swarm agents published in one step (commands and statistics)."""

    slots: np.ndarray
    swarm_ids: np.ndarray
    leaders: np.ndarray
    heading: np.ndarray
    leg: np.ndarray
    answers: np.ndarray
    ptr: np.ndarray
    rows: np.ndarray
    sector: np.ndarray
    score: np.ndarray
    sector_scores: np.ndarray
    mean_score: np.ndarray
    openness: np.ndarray
    back: np.ndarray
    broadcast_ptr: np.ndarray
    broadcast_ids: np.ndarray
    broadcast_xy: np.ndarray

    @staticmethod
    def empty(sectors: int) -> SwarmOutputs:
        """No swarm agent has published yet."""
        z = np.zeros(0, np.int64)
        return SwarmOutputs(z, z, z, np.zeros(0), np.zeros(0), z, np.zeros(1, np.int64), z, z,
                            np.zeros(0), np.zeros((0, sectors)), np.zeros(0),
                            np.zeros((0, sectors)), np.zeros(0), np.zeros(1, np.int64), z,
                            np.zeros((0, 2)))


_KEY = KEY
"""Output rows are keyed by world * _KEY + swarm id."""


@dataclass
class Binding:
    """Which swarm agent slot serves which swarm, from the plans the agents see."""

    slots: np.ndarray
    swarm_ids: np.ndarray
    leaders: np.ndarray
    seeds: np.ndarray
    keys: np.ndarray
    ptr: np.ndarray
    rows: np.ndarray
    member_leader: np.ndarray
    toward_stamp: np.ndarray
    toward_angle: np.ndarray


class FastRunner:
    """W episodes of one config on one map, with seeds ``seeds`` (one per world).

    ``decider`` chooses Method C's actions (default: the config's exported policy); it is
    not used by the other methods.
    """

    def __init__(self, cfg: RunConfig, grid: GridMap, seeds: Sequence[int],
                 record: bool = True, on_step: Callable[[int, World, EpisodeRecord, dict],
                                                        None] | None = None,
                 decider: Decider | None = None) -> None:
        self.cfg = cfg
        self.on_step = on_step
        n = cfg.run.robots
        self.n = n
        self.world = World(grid, n, list(seeds), cfg.robot, cfg.sensors)
        w = self.world.n_worlds
        self.seeds = np.asarray(seeds, dtype=np.int64)
        self.rlim = robot_limits(cfg.robot, cfg.individual)
        self.slim = swarm_limits(cfg)
        self.state = RobotState.new(w * n)
        self.rids = np.tile(np.arange(n), w)
        self.robot_world = np.repeat(np.arange(w), n)
        self.robot_seeds = np.repeat(self.seeds, n)
        self.systems = [SystemAgent.start(cfg.system, n, cfg.swarm.mobility_sectors,
                                          cfg.formation) for _ in range(w)]
        self.contacts = Contacts(np.zeros((w, n), np.int64), np.full((w, n, n), -1, np.int64),
                                 np.full((w, n, n), np.inf), np.full((w, n), -1, np.int64),
                                 np.full((w, n), -1, np.int64), np.full((w, n, 2), np.nan),
                                 np.full((w, n), np.nan))
        c = self.contacts
        self.flat_contacts = Contacts(c.heard.reshape(-1), c.stamp.reshape(w * n, n),
                                      c.range.reshape(w * n, n), c.frame.reshape(-1),
                                      c.pose_stamp.reshape(-1), c.q.reshape(w * n, 2),
                                      c.phi.reshape(-1))
        """The same arrays, one row per robot slot of every world: Contacts.record on them
        folds in every world's reports at once (a robot slot is w * N + robot)."""
        self.world_contacts = [Contacts(c.heard[i], c.stamp[i], c.range[i], c.frame[i],
                                        c.pose_stamp[i], c.q[i], c.phi[i]) for i in range(w)]
        self.memory = SwarmMemory.new(w * n, n, cfg.swarm.memory)
        self.vfh = np.tile(vfh_defaults(cfg.swarm), (w * n, 1))
        self.decider = None
        if cfg.run.method == "C":
            self.decider = decider if decider is not None else policy_for(cfg)
            self.coverage = OdometryCoverage(w * n)
            self.area_before = np.zeros(w)
        self.slot_of: list[dict[int, int]] = [{} for _ in range(w)]
        self.slot_leader: dict[int, int] = {}
        """The leader each bound swarm-agent slot's memory is in the frame of."""
        self.reports = Reports.new(w * n)
        self._spare = Reports.new(w * n)
        self.outputs = SwarmOutputs.empty(cfg.swarm.mobility_sectors)
        self.output_keys = np.zeros(0, np.int64)
        self.plans = [s.plan() for s in self.systems]
        self.radio = FastRadio(cfg, grid, seeds, self.plans[0]) if cfg.impairment else None
        if self.radio is not None:
            self.agent_store = ReportStore(Reports.new(w * n * n), Reports.new(1))
            self.system_store = ReportStore(Reports.new(w * n), Reports.new(1))
            self.agent_rids = np.tile(np.arange(n), w * n)
            self.seen = np.full(w * n, -1, np.int64)
        self._on_new_plans()
        self.plan_stamp = -1
        self.t = 0
        self.records = [EpisodeRecord(grid.name, cfg.run.method, "fast", int(s), n,
                                      grid.n_explorable) for s in seeds]
        self.record = record
        self._snapshot()

    # -- views of the plans ---------------------------------------------------------------

    def _on_new_plans(self) -> None:
        """Beliefs of the robots and binding of the swarm agents, from the current plans
        (under impairment the robots and agents hold their own: these beliefs are the
        system agents', recorded as the run's membership)."""
        m = self.world.n_worlds * self.n
        self.belief_swarm = np.full(m, -1, np.int64)
        self.belief_leader = np.full(m, -1, np.int64)
        self.belief_role = np.full(m, ALONE, np.int64)
        self.belief_size = np.zeros(m, np.int64)
        leader_lists = []
        for w, plan in enumerate(self.plans):
            base = w * self.n
            for entry in plan:
                idx = base + np.asarray(entry["members"], dtype=np.int64)
                self.belief_swarm[idx] = entry["swarm"]
                self.belief_leader[idx] = entry["leader"]
                self.belief_size[idx] = len(entry["members"])
                self.belief_role[idx] = FOLLOWER
                self.belief_role[base + entry["leader"]] = LEADER
            leaders = np.array([e["leader"] for e in plan], dtype=np.int64)
            leader_lists.extend([leaders] * self.n)
        self.contact_ptr, self.contact_ids = csr(leader_lists)
        self.belief_key = np.where(self.belief_swarm >= 0,
                                   self.robot_world * _KEY + self.belief_swarm, -1)
        if self.radio is None:
            self.binding = self._bind_agents(self.plans)

    def _bind_agents(self, serving: list[list[dict]], agent_rows: bool = False) -> Binding:
        """Bind a swarm agent slot to every swarm of ``serving`` (per world, the plan entries
        the agents act on), release the others. Member rows index the robot slots, or with
        ``agent_rows`` each agent slot's own copies of the reports (slot * N + robot)."""
        slots, sids, leaders, rows, toward = [], [], [], [], []
        for w, plan in enumerate(serving):
            bound = self.slot_of[w]
            live = {e["swarm"] for e in plan}
            for sid in [s for s in bound if s not in live]:
                del bound[sid]
            used = set(bound.values())
            for e in plan:
                sid = e["swarm"]
                if sid not in bound:
                    free = next(k for k in range(w * self.n, (w + 1) * self.n) if k not in used)
                    bound[sid] = free
                    used.add(free)
                    self.memory.reset(free)
                    self.vfh[free] = vfh_defaults(self.cfg.swarm)
                    if agent_rows:
                        self.agent_store.clear(slice(free * self.n, (free + 1) * self.n))
                elif self.slot_leader.get(bound[sid]) != e["leader"]:
                    self.memory.reset(bound[sid])  # its points are in the old leader's frame
                self.slot_leader[bound[sid]] = e["leader"]
                slots.append(bound[sid])
                sids.append(sid)
                leaders.append(e["leader"])
                base = bound[sid] if agent_rows else w
                rows.append(base * self.n + np.asarray(e["members"], dtype=np.int64))
                toward.append((-1, 0.0) if e["toward"] is None else e["toward"])
        ptr, idx = csr(rows)
        slot_arr = np.asarray(slots, dtype=np.int64)
        sid_arr = np.asarray(sids, dtype=np.int64)
        lead_arr = np.asarray(leaders, dtype=np.int64)
        world = slot_arr // self.n
        return Binding(slot_arr, sid_arr, lead_arr, self.seeds[world], world * _KEY + sid_arr,
                       ptr, idx, np.repeat(lead_arr, np.diff(ptr)),
                       np.array([s for s, _ in toward], dtype=np.int64),
                       np.array([a for _, a in toward], dtype=np.float64))

    def _robot_rows(self) -> np.ndarray:
        """For each robot, the row of its believed swarm in the last outputs, or -1."""
        keys = self.output_keys
        if not len(keys):
            return np.full(len(self.belief_key), -1, np.int64)
        pos = np.minimum(np.searchsorted(keys, self.belief_key), len(keys) - 1)
        return np.where(keys[pos] == self.belief_key, pos, -1)

    # -- stepping -------------------------------------------------------------------------

    def step(self) -> None:
        """One lockstep step of every role of every world."""
        t = self.t
        if self.radio is not None:
            check_within_horizon(t, self.radio.model, self.cfg.run.steps)
            self.radio.begin_step(t, self.world.pos, self.plans)
        alive = self.world.last_obs.alive.ravel().copy()
        cmd, reports = self._robots(t)
        outputs = self._swarm_agents()
        plans_changed = self._system_agents(t)
        shape = (self.world.n_worlds, self.n)
        self.world.step(cmd[0].reshape(shape), cmd[1].reshape(shape), cmd[2].reshape(shape))
        self._spare, self.reports = self.reports, reports
        self.outputs, self.output_keys = outputs, self.binding.keys
        if plans_changed:
            self.plans = [s.plan() for s in self.systems]
            self._on_new_plans()
        if self.radio is not None:
            self.radio.publish(t, reports, alive, outputs, self.output_keys, self.plans,
                               None if self.decider is None
                               else [s.thresholds for s in self.systems])
        self.plan_stamp = t
        self.t = t + 1
        self._snapshot()
        if self.on_step is not None:
            links = {} if self.radio is None else self.radio.links_of(0)
            self.on_step(self.t, self.world, self.records[0], links)

    def _clean_robot_inputs(self, t: int) -> RobotHeard:
        """What every robot heard without impairment: the plan and swarm commands of t-1."""
        out = self.outputs
        row = self._robot_rows()
        has = row >= 0
        r = np.maximum(row, 0)
        m = len(row)
        if len(out.heading):
            heading = np.where(has, out.heading[r], 0.0)
            leg = np.where(has, out.leg[r], 0.0)
            answers = np.where(has, out.answers[r], -1)
        else:
            heading, leg, answers = np.zeros(m), np.zeros(m), np.full(m, -1)
        nbr_ptr, nbr_xy = neighbour_lists(self.rids, row, out.broadcast_ptr, out.broadcast_ids,
                                          out.broadcast_xy)
        return RobotHeard(self.belief_swarm, self.belief_role, self.belief_leader,
                          self.belief_size, np.full(m, t - self.plan_stamp, np.int64),
                          heading, leg, answers,
                          np.where(has, 1, -1), nbr_ptr, nbr_xy, self.contact_ptr,
                          self.contact_ids)

    def _robots(self, t: int):
        obs = self.world.last_obs
        alive = obs.alive.ravel()
        heard = self._clean_robot_inputs(t) if self.radio is None else self.radio.robots(
            t, alive, SwarmOutputs.empty(self.cfg.swarm.mobility_sectors))
        m = len(alive)
        kind, value, target = np.empty(m, np.int64), np.empty(m), np.empty(m, np.int64)
        rep = self._spare
        rep.stamp[:] = np.where(alive, t, self.reports.stamp)
        senses = RobotSenses(obs.ir.ravel(), obs.collided.ravel(), obs.uwb_target.ravel(),
                             obs.uwb_range.ravel(), obs.uwb_bearing.ravel(),
                             obs.uwb_rel_heading.ravel(), alive)
        robot_step(t, self.robot_seeds, self.rids, senses, heard, self.state, self.rlim,
                   RobotDecision(kind, value, target, rep.mode, rep.ready, rep.q, rep.phi,
                                 rep.contact))
        rep.swarm[:] = heard.swarm
        rep.leader[:] = heard.leader
        rep.ir[:] = obs.ir.ravel()
        rep.collided[:] = obs.collided.ravel()
        rep.odom_kind[:] = obs.odom_kind.ravel()
        rep.odom_value[:] = obs.odom_value.ravel()
        if not alive.all():
            dead = ~alive
            for f in ("swarm", "leader", "mode", "ready", "q", "phi", "ir", "collided",
                      "odom_kind", "odom_value", "contact"):
                getattr(rep, f)[dead] = getattr(self.reports, f)[dead]
        return (kind, value, target), rep

    def _swarm_agents(self) -> SwarmOutputs:
        rep, rids = self.reports, self.rids
        if self.radio is not None:
            serving = self.radio.agents(self.t, self.plans, self.slot_of)
            self.binding = self._bind_agents(serving, agent_rows=True)
            b = self.binding
            self.radio.agent_reports(self.t, b.slots // self.n, b.swarm_ids, b.slots,
                                     self.agent_store)
            rep, rids = self.agent_store.arrays, self.agent_rids
        b = self.binding
        ns = len(b.slots)
        out = SwarmDecision.empty(ns, len(b.rows), self.cfg.swarm.mobility_sectors)
        if self.decider is not None and ns and swarm_decision(self.t,
                                                               self.cfg.system.decision_period):
            self._decide_swarms()
        vfh = self.vfh[b.slots]
        swarms = SwarmBatch(b.seeds, b.swarm_ids, b.leaders, b.slots, b.ptr, b.rows,
                            b.toward_stamp, b.toward_angle, np.ascontiguousarray(vfh[:, 0]),
                            np.ascontiguousarray(vfh[:, 1]), np.ascontiguousarray(vfh[:, 2]))
        reports = MemberReports(rids, rep.leader, rep.stamp, rep.ready, rep.q, rep.phi, rep.ir,
                                rep.collided, rep.odom_kind, rep.odom_value)
        swarm_step(swarms, reports, self.memory, self.slim, out)
        q = rep.q[b.rows]
        valid = (rep.leader[b.rows] == b.member_leader) & ~np.isnan(q[:, 0])
        segment = np.repeat(np.arange(ns), np.diff(b.ptr))
        bptr = np.zeros(ns + 1, np.int64)
        bptr[1:] = np.cumsum(np.bincount(segment[valid], minlength=ns))
        return SwarmOutputs(b.slots, b.swarm_ids, b.leaders, out.heading, out.leg, out.answers,
                            b.ptr, b.rows, out.sector, out.score, out.sector_scores,
                            out.mean_score, out.openness, out.back, bptr, rids[b.rows][valid],
                            q[valid])

    def swarm_states(self) -> tuple[np.ndarray, np.ndarray]:
        """s_l of every bound swarm (rows in binding order) and its world, as the swarm agents
        see them in step ``self.t`` before stepping (Method C). Changes nothing."""
        b, cfg = self.binding, self.cfg
        worlds = b.slots // self.n
        if self.radio is None:  # every agent holds the plan of t-1 and its thresholds
            rids = self.rids
            held = [self.systems[w].thresholds for w in worlds.tolist()]
        else:  # each its newest visible plan's (agent_rows: rows are slot * N + robot)
            rids = self.agent_rids
            default = (cfg.system.th_b, cfg.system.th_i)
            held = [self.radio.agent_thresholds(w, sid) or default
                    for w, sid in zip(worlds.tolist(), b.swarm_ids.tolist(), strict=True)]
        obs = [swarm_features(self.memory, int(b.slots[j]), rids[b.rows[b.ptr[j]:b.ptr[j + 1]]],
                              self.slim, self.n, cfg.swarm.memory, tuple(held[j]), self.t,
                              cfg.run.steps)
               for j in range(len(b.slots))]
        width = len(swarm_feature_names(cfg.swarm.mobility_sectors))
        return (np.stack(obs) if obs else np.zeros((0, width))), worlds

    def _decide_swarms(self) -> None:
        """pi_w's (th, k_e, k_c) for every bound swarm, from its state and its world's a_u."""
        obs, worlds = self.swarm_states()
        self.vfh[self.binding.slots] = self.decider.decide_swarm(obs, worlds)

    def _system_agents(self, t: int) -> bool:
        """Fold the reports the system agents hold into their contacts (those of t-1, or
        under impairment each one's newest visible copies) and let them decide at step t."""
        if self.radio is None:
            fresh = np.flatnonzero(self.reports.stamp == t - 1)
            self._record_contacts(fresh, self.reports)
            stats_of = self._stats_of_world
        else:
            held = self.radio.system(t, self.plans, self.system_store)
            rep = self.system_store.arrays
            fresh = np.flatnonzero(rep.stamp > self.seen)
            self.seen[fresh] = rep.stamp[fresh]
            self._record_contacts(fresh, rep)

            def stats_of(w: int) -> dict[int, SwarmStats]:
                return {sid: self._swarm_stats(h.outputs, h.row, h.stamp)
                        for sid, h in held[w].items()}
        if t == 0 or t % self.cfg.system.decision_period:
            return False
        stats = [stats_of(w) for w in range(len(self.systems))]
        decided = [(None, None)] * len(self.systems)
        if self.decider is not None and system_decision(t, self.cfg.system.decision_period):
            decided = self._decide_systems(t, stats)
        changed = False
        for w, agent in enumerate(self.systems):
            events = agent.step(t, self.world_contacts[w], stats[w], None, *decided[w])
            changed |= bool(events)
            self.records[w].events.extend(e.as_dict() for e in events)
        return changed

    def system_states(self) -> np.ndarray:
        """s_u of every world, shape (W, features), for a decision in step ``self.t``, as the
        system agents see it then (Method C). It folds in the reports of step t-1, which the
        step itself would do, and changes nothing else. Not under impairment (there the
        system agents' views are the radio's, folded in by the step)."""
        if self.radio is not None:
            raise ValueError("system_states: the state of an impaired run's system agents is "
                             "only formed inside its step (training runs unimpaired)")
        t = self.t
        self._record_contacts(np.flatnonzero(self.reports.stamp == t - 1), self.reports)
        return self._system_rows(t, [self._stats_of_world(w) for w in range(len(self.systems))])

    def _system_rows(self, t: int, stats: list[dict[int, SwarmStats]]) -> np.ndarray:
        cfg, n = self.cfg, self.n
        rows = []
        for w, agent in enumerate(self.systems):
            area = self.coverage.area(slice(w * n, (w + 1) * n))
            gain = progress_gain(area, self.area_before[w], cfg.system.decision_period,
                                 cfg.robot.max_drive)
            rows.append(system_features(agent, t, cfg.run.steps, self.world_contacts[w],
                                        stats[w], area, gain, agent.thresholds))
        return np.stack(rows)

    def _decide_systems(self, t: int, stats: list[dict[int, SwarmStats]]
                        ) -> list[tuple[tuple[int, int] | None, str | None]]:
        """pi_s's (thresholds, directive) for the decision at step t of every world."""
        obs = self._system_rows(t, stats)
        n = self.n
        for w in range(len(self.systems)):
            self.area_before[w] = self.coverage.area(slice(w * n, (w + 1) * n))
        return [system_choice(a) for a in self.decider.decide_system(obs)]

    def _record_contacts(self, fresh: np.ndarray, rep: Reports) -> None:
        """Contacts.record for every world at once: the reports of robot slots ``fresh``
        (and, in Method C, the odometry coverage the system agents dead-reckon from them)."""
        if not len(fresh):
            return
        if self.decider is not None:
            self.coverage.record(fresh, rep.stamp[fresh], rep.odom_kind[fresh],
                                 rep.odom_value[fresh], rep.collided[fresh])
        stamp = rep.stamp[fresh]
        target = np.nan_to_num(rep.contact[fresh, 0], nan=-1).astype(np.int64)
        self.flat_contacts.record(fresh, stamp, target, rep.contact[fresh, 1])
        self.flat_contacts.record_poses(fresh, stamp, rep.leader[fresh], rep.q[fresh],
                                        rep.phi[fresh])

    def _swarm_stats(self, out: SwarmOutputs, j: int, stamp: int) -> SwarmStats:
        """The statistics of output row j of the swarm agents' outputs stamped ``stamp``."""
        lo, hi = out.ptr[j], out.ptr[j + 1]
        return SwarmStats(stamp=stamp, members=out.rows[lo:hi] % self.n,
                          sectors=out.sector[lo:hi], scores=out.score[lo:hi],
                          sector_scores=out.sector_scores[j], mean_score=float(out.mean_score[j]),
                          openness=out.openness[j], back=float(out.back[j]))

    def _stats_of_world(self, w: int) -> dict[int, SwarmStats]:
        """The statistics the swarm agents of world w published at t-1."""
        out = self.outputs
        return {int(out.swarm_ids[j]): self._swarm_stats(out, j, self.t - 1)
                for j in np.flatnonzero(out.slots // self.n == w).tolist()}

    # -- recording ------------------------------------------------------------------------

    def _snapshot(self) -> None:
        counts = self.world.explored_counts()
        for w, rec in enumerate(self.records):
            if self.record:
                sl = slice(w * self.n, (w + 1) * self.n)
                rec.snapshot(counts[w], self.world.pos[w], self.belief_swarm[sl],
                             self.belief_role[sl] == LEADER)
            else:
                rec.explored.append(int(counts[w]))

    def run(self, steps: int) -> list[EpisodeRecord]:
        """Run ``steps`` steps and return one record per world."""
        for _ in range(steps):
            self.step()
        return self.finish()

    def finish(self) -> list[EpisodeRecord]:
        """The records, with the run's totals (collisions; the radio's accounting when
        impaired)."""
        for w, rec in enumerate(self.records):
            rec.collisions = int(self.world.collisions[w].sum())
            if self.radio is not None:
                rec.extra["links"] = self.radio.links_of(w)
        return self.records

