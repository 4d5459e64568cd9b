"""The batched fast path: every robot and agent of W worlds stepped with array kernels.

It runs the same decision kernels as the role processes, with the message semantics of
DESIGN §4 and an unimpaired radio: in step t every role sees the body messages of step t and
the radio messages of step t-1. So a fast run and an in-process run of the roles give the
same trajectories for the same seed (tested); the fast path is just one call per level for
all robots, swarms and worlds, instead of one per role.

The system agents stay Python objects (one per world): they only restructure swarms every
``decision_period`` steps, and the per-step bookkeeping is array work.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from agents.individual import ALONE, FOLLOWER, LEADER, RobotState, robot_step
from agents.kernel_params import robot_limits, swarm_limits
from agents.lists import csr, neighbour_lists
from agents.swarm import SwarmMemory, swarm_step
from agents.system import Contacts, SwarmStats, SystemAgent
from runtime.config import RunConfig
from runtime.record import EpisodeRecord
from sim.maps import GridMap
from sim.world import NO_TARGET, World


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
                       np.zeros(m, bool), np.full(m, 2, np.int64), np.zeros(m),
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
    broadcast_ptr: np.ndarray
    broadcast_ids: np.ndarray
    broadcast_xy: np.ndarray

    @staticmethod
    def empty(sectors: int) -> SwarmOutputs:
        """No swarm agent has published yet."""
        z = np.zeros(0, np.int64)
        return SwarmOutputs(z, z, z, np.zeros(0), np.zeros(0), z, np.zeros(1, np.int64), z, z,
                            np.zeros(0),
                            np.zeros((0, sectors)), np.zeros(0), np.zeros(1, np.int64), z,
                            np.zeros((0, 2)))


class FastRunner:
    """W episodes of one config on one map, with seeds ``seeds`` (one per world)."""

    def __init__(self, cfg: RunConfig, grid: GridMap, seeds: Sequence[int],
                 record: bool = True) -> None:
        self.cfg = cfg
        n = cfg.run.robots
        self.n = n
        self.world = World(grid, n, list(seeds), cfg.robot, cfg.sensors)
        w = self.world.n_worlds
        self.seeds = np.asarray(seeds, dtype=np.int64)
        self.rlim = robot_limits(cfg.robot, cfg.individual)
        self.slim = swarm_limits(cfg.robot, cfg.swarm, cfg.system)
        self.state = RobotState.new(w * n)
        self.rids = np.tile(np.arange(n), w)
        self.robot_seeds = np.repeat(self.seeds, n)
        self.systems = [SystemAgent.start(cfg.system, n, cfg.swarm.mobility_sectors,
                                          cfg.formation) for _ in range(w)]
        self.contacts = [Contacts.new(n) for _ in range(w)]
        self.memory = SwarmMemory.new(w * n, n, cfg.swarm.memory)
        self.slot_of: list[dict[int, int]] = [{} for _ in range(w)]
        self.reports = Reports.new(w * n)
        self.outputs = SwarmOutputs.empty(cfg.swarm.mobility_sectors)
        self.plans = [s.plan() for s in self.systems]
        self.plan_stamp = -1
        self._beliefs_from_plans()
        self.t = 0
        self.records = [EpisodeRecord(grid.name, cfg.run.method, "fast", int(s), n,
                                      grid.n_explorable) for s in seeds]
        self.record = record
        self._snapshot()

    # -- views ----------------------------------------------------------------------------

    def _beliefs_from_plans(self) -> None:
        """Each robot's swarm, leader and role, and the leaders it ranges, from the plans."""
        m = self.world.n_worlds * self.n
        self.belief_swarm = np.full(m, -1, np.int64)
        self.belief_leader = np.full(m, -1, np.int64)
        self.belief_role = np.full(m, ALONE, np.int64)
        leader_lists = []
        for w, plan in enumerate(self.plans):
            base = w * self.n
            for entry in plan:
                idx = base + np.asarray(entry["members"], dtype=np.int64)
                self.belief_swarm[idx] = entry["swarm"]
                self.belief_leader[idx] = entry["leader"]
                self.belief_role[idx] = FOLLOWER
                self.belief_role[base + entry["leader"]] = LEADER
            leaders = np.array([e["leader"] for e in plan], dtype=np.int64)
            leader_lists.extend([leaders] * self.n)
        self.contact_ptr, self.contact_ids = csr(leader_lists)

    def _robot_slots(self) -> np.ndarray:
        """For each robot, the output row of its believed swarm's last command, or -1."""
        slot_row = np.full(self.world.n_worlds * self.n, -1, np.int64)
        out = self.outputs
        if len(out.slots):
            slot_row[out.slots] = np.arange(len(out.slots))
        key = np.where(self.belief_swarm >= 0, self._slot_key(), -1)
        return np.where(key >= 0, slot_row[np.maximum(key, 0)], -1)

    def _slot_key(self) -> np.ndarray:
        keys = np.full(len(self.belief_swarm), -1, np.int64)
        for w in range(self.world.n_worlds):
            base = w * self.n
            for sid, slot in self.slot_of[w].items():
                sel = self.belief_swarm[base : base + self.n] == sid
                keys[base : base + self.n][sel] = slot
        return keys

    # -- stepping -------------------------------------------------------------------------

    def step(self) -> None:
        """One lockstep step of every role of every world."""
        t = self.t
        cmd, reports = self._robots(t)
        outputs = self._swarm_agents(t)
        plans_changed = self._system_agents(t)
        self.world.step(cmd[0].reshape(-1, self.n), cmd[1].reshape(-1, self.n),
                        cmd[2].reshape(-1, self.n))
        self.reports, self.outputs = reports, outputs
        if plans_changed:
            self.plans = [s.plan() for s in self.systems]
            self._beliefs_from_plans()
        self.plan_stamp = t
        self.t = t + 1
        self._snapshot()

    def _robots(self, t: int):
        obs = self.world.last_obs
        m = self.world.n_worlds * self.n
        out = self.outputs
        row = self._robot_slots()
        has = row >= 0
        r = np.maximum(row, 0)
        heading = np.where(has, out.heading[r] if len(out.heading) else 0.0, 0.0)
        leg = np.where(has, out.leg[r] if len(out.leg) else 0.0, 0.0)
        answers = np.where(has, out.answers[r] if len(out.answers) else -1, -1)
        cmd_age = np.where(has, 1, -1)
        nbr_ptr, nbr_xy = neighbour_lists(self.rids, row, out.broadcast_ptr, out.broadcast_ids,
                                          out.broadcast_xy)
        radio_age = np.full(m, t - self.plan_stamp, np.int64)
        kind = np.empty(m, np.int64)
        value = np.empty(m)
        target = np.empty(m, np.int64)
        rep = Reports.new(m)
        rep.stamp[:] = np.where(obs.alive.ravel(), t, self.reports.stamp)
        robot_step(t, self.robot_seeds, self.rids, obs.ir.ravel(), obs.collided.ravel(),
                   obs.uwb_target.ravel(), obs.uwb_range.ravel(), obs.uwb_bearing.ravel(),
                   obs.uwb_rel_heading.ravel(), obs.alive.ravel(), self.belief_role,
                   self.belief_leader, radio_age, heading, leg, answers, cmd_age, nbr_ptr, nbr_xy,
                   self.contact_ptr, self.contact_ids, self.state, self.rlim, kind, value,
                   target, rep.mode, rep.ready, rep.q, rep.phi, rep.contact)
        rep.swarm[:] = self.belief_swarm
        rep.leader[:] = self.belief_leader
        rep.ir[:] = obs.ir.ravel()
        rep.collided[:] = obs.collided.ravel()
        rep.odom_kind[:] = obs.odom_kind.ravel()
        rep.odom_value[:] = obs.odom_value.ravel()
        dead = ~obs.alive.ravel()
        if dead.any():
            for f in ("swarm", "leader", "mode", "ready", "q", "phi", "ir", "collided",
                      "odom_kind", "odom_value", "contact"):
                getattr(rep, f)[dead] = getattr(self.reports, f)[dead]
        return (kind, value, target), rep

    def _bind_agents(self) -> tuple[list[int], list[int], list[int], list[np.ndarray]]:
        """Bind a swarm agent slot to every swarm of the plans, release the others."""
        slots, sids, leaders, rows = [], [], [], []
        for w, plan in enumerate(self.plans):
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
                slots.append(bound[sid])
                sids.append(sid)
                leaders.append(e["leader"])
                rows.append(w * self.n + np.asarray(e["members"], dtype=np.int64))
        return slots, sids, leaders, rows

    def _swarm_agents(self, t: int) -> SwarmOutputs:
        slots, sids, leaders, rows = self._bind_agents()
        ns = len(slots)
        ptr, idx = csr(rows)
        rep = self.reports
        slot_arr = np.asarray(slots, dtype=np.int64)
        mem = SwarmMemory(*(a[slot_arr] for a in self.memory))
        k = self.cfg.swarm.mobility_sectors
        heading, leg, answers = np.zeros(ns), np.zeros(ns), np.full(ns, -1, np.int64)
        sector, score = np.full(len(idx), -1, np.int64), np.zeros(len(idx))
        sector_scores, mean_score = np.zeros((ns, k)), np.zeros(ns)
        sid_arr = np.asarray(sids, dtype=np.int64)
        lead_arr = np.asarray(leaders, dtype=np.int64)
        swarm_step(self.seeds[slot_arr // self.n] if ns else np.zeros(0, np.int64), sid_arr,
                   lead_arr, ptr, self.rids[idx], rep.leader[idx], rep.stamp[idx],
                   rep.ready[idx], rep.q[idx], rep.phi[idx], rep.ir[idx], rep.collided[idx],
                   rep.odom_kind[idx], rep.odom_value[idx], mem, self.slim, heading, leg, answers,
                   sector, score, sector_scores, mean_score)
        for full, part in zip(self.memory, mem, strict=True):
            full[slot_arr] = part
        valid = (rep.leader[idx] == np.repeat(lead_arr, np.diff(ptr))) & ~np.isnan(rep.q[idx, 0])
        segment = np.repeat(np.arange(ns), np.diff(ptr))
        counts = np.bincount(segment[valid], minlength=ns)
        bptr = np.zeros(ns + 1, np.int64)
        bptr[1:] = np.cumsum(counts)
        return SwarmOutputs(slot_arr, sid_arr, lead_arr, heading, leg, answers, ptr, idx, sector,
                            score, sector_scores, mean_score, bptr, self.rids[idx][valid],
                            rep.q[idx][valid])

    def _system_agents(self, t: int) -> bool:
        """Fold the reports of t-1 into each system agent and let it decide at step t."""
        rep = self.reports
        fresh = rep.stamp == t - 1
        changed = False
        period = self.cfg.system.decision_period
        for w, (agent, contacts) in enumerate(zip(self.systems, self.contacts, strict=True)):
            sl = slice(w * self.n, (w + 1) * self.n)
            f = fresh[sl]
            if f.any():
                contacts.record(self.rids[sl][f], rep.stamp[sl][f],
                                np.nan_to_num(rep.contact[sl, 0][f], nan=-1).astype(np.int64),
                                rep.contact[sl, 1][f])
            if t == 0 or t % period:
                continue
            events = agent.step(t, contacts, self._stats_of_world(w))
            if events:
                changed = True
                for rec_event in events:
                    self.records[w].events.append(rec_event.as_dict())
        return changed

    def _stats_of_world(self, w: int) -> dict[int, SwarmStats]:
        """The statistics the swarm agents of world w published at t-1."""
        out = self.outputs
        stats = {}
        for j, slot in enumerate(out.slots.tolist()):
            if slot // self.n != w:
                continue
            lo, hi = out.ptr[j], out.ptr[j + 1]
            stats[int(out.swarm_ids[j])] = SwarmStats(
                stamp=self.t - 1, members=self.rids[out.rows[lo:hi]],
                sectors=out.sector[lo:hi], scores=out.score[lo:hi],
                sector_scores=out.sector_scores[j], mean_score=float(out.mean_score[j]))
        return stats

    # -- recording ------------------------------------------------------------------------

    def _snapshot(self) -> None:
        counts = self.world.explored_counts()
        for w, rec in enumerate(self.records):
            sl = slice(w * self.n, (w + 1) * self.n)
            if self.record:
                rec.snapshot(counts[w], self.world.pos[w], self.belief_swarm[sl],
                             self.belief_role[sl] == LEADER)
            else:
                rec.explored.append(int(counts[w]))

    def run(self, steps: int) -> list[EpisodeRecord]:
        """Run ``steps`` steps and return one record per world."""
        for _ in range(steps):
            self.step()
        for w, rec in enumerate(self.records):
            rec.collisions = int(self.world.collisions[w].sum())
        return self.records


def run_fast(cfg: RunConfig, grid: GridMap, seeds: Sequence[int] | None = None,
             record: bool = True) -> list[EpisodeRecord]:
    """Run the config's episode for each seed (default: the config's seed)."""
    seeds = [cfg.run.seed] if seeds is None else list(seeds)
    return FastRunner(cfg, grid, seeds, record).run(cfg.run.steps)


__all__ = ["NO_TARGET", "FastRunner", "run_fast"]
