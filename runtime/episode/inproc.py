"""The roles in one process, with the message semantics of the distributed runtime.

Every robot, swarm agent and the system agent is a role object (:mod:`swarmrt.agents.roles`) fed
exactly what it would see as a process: body messages of step t, and for each radio key the
newest copy visible to it under the impairment model (:mod:`swarmrt.runtime.bus.inbox`). Messages go
through a log instead of a network; what the log holds is what a distributed run publishes,
so both modes give the same trajectory for the same config and seed (tested).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from swarmrt.agents.roles import (
    RobotRole,
    SwarmAgentRole,
    SystemAgentRole,
    belief,
    initial_plan,
    plan_beliefs,
)
from swarmrt.runtime.bus.impairment import ImpairmentModel, LinkStats, geometry_link_state
from swarmrt.runtime.bus.inbox import Published, View, account, check_within_horizon, horizon
from swarmrt.runtime.bus.keys import Keys
from swarmrt.runtime.config import RunConfig
from swarmrt.runtime.episode.record import EpisodeRecord
from swarmrt.sim.maps import GridMap
from swarmrt.sim.world import Observation, World

Message = dict[str, Any]


def obs_message(obs: Observation, world: int, robot: int, step: int) -> Message:
    """The body message of one robot's observation (NaN readings become null)."""
    def val(a):
        x = float(a[world, robot])
        return None if np.isnan(x) else x

    uwb = None
    if not np.isnan(obs.uwb_range[world, robot]):
        uwb = {"target": int(obs.uwb_target[world, robot]), "range": val(obs.uwb_range),
               "bearing": val(obs.uwb_bearing), "rel_heading": val(obs.uwb_rel_heading)}
    return {"step": step, "robot": robot, "alive": bool(obs.alive[world, robot]),
            "ir": val(obs.ir), "collided": bool(obs.collided[world, robot]),
            "odom_kind": int(obs.odom_kind[world, robot]),
            "odom_value": float(obs.odom_value[world, robot]), "uwb": uwb}


class MessageLog:
    """Published radio messages by key and stamp, kept for as long as they may be visible."""

    def __init__(self, depth: int) -> None:
        self.depth = depth
        self.published = Published()
        self.messages: dict[str, dict[int, Message]] = {}

    def publish(self, key: str, msg: Message) -> None:
        """Store one message (stamped ``msg['step']``)."""
        self.messages.setdefault(key, {})[msg["step"]] = msg
        self.published.add(key, msg["step"])

    def fetch(self, key: str, stamp: int) -> Message | None:
        """The stored copy of ``key`` stamped ``stamp``."""
        return self.messages.get(key, {}).get(stamp)

    def forget_before(self, stamp: int) -> None:
        """Drop what can no longer become visible."""
        for by_stamp in self.messages.values():
            for s in [s for s in by_stamp if s < stamp]:
                del by_stamp[s]
        self.published.forget_before(stamp)


class InprocRunner:
    """One episode with every role as an object over an in-memory message log."""

    def __init__(self, cfg: RunConfig, grid: GridMap, run_id: str = "inproc",
                 on_step: Callable[[int, World, EpisodeRecord, dict], None] | None = None
                 ) -> None:
        self.cfg = cfg
        self.on_step = on_step
        self.n = cfg.run.robots
        self.keys = Keys(run_id)
        self.model = ImpairmentModel.from_config(cfg.run.seed, cfg.impairment)
        self.grid = grid
        self.world = World(grid, self.n, [cfg.run.seed], cfg.robot, cfg.sensors)
        self.robots = [RobotRole(i, cfg) for i in range(self.n)]
        self.system = SystemAgentRole(cfg)
        self.agents: dict[int, SwarmAgentRole] = {}
        self.log = MessageLog(horizon(self.model, cfg.run.steps))
        self.views: dict[str, View] = {}
        self.initial = initial_plan(cfg)
        self.plan = self.initial
        self.links = LinkStats()
        self.t = 0
        self.record = EpisodeRecord(grid.name, cfg.run.method, "inproc", cfg.run.seed, self.n,
                                    grid.n_explorable)
        self._snapshot()

    def _view(self, receiver: str) -> View:
        if receiver not in self.views:
            self.views[receiver] = View(receiver, self.model, self.cfg.run.steps)
        return self.views[receiver]

    def _see(self, receiver: str, key: str, count: bool = True) -> Message | None:
        if count:
            account(self.links, self.model, self.log.published, key, receiver, self.t)
        return self._view(receiver).refresh(key, self.t, self.log.published, self.log.fetch)

    def step(self) -> None:
        """One lockstep step of every role."""
        t = self.t
        check_within_horizon(t, self.model, self.cfg.run.steps)
        self._link_state(t)
        obs = self.world.last_obs
        out: list[tuple[str, Message]] = []
        cmds = self._robots(t, obs, out)
        self._swarm_agents(t, out)
        plan = self.system.step(t, self._reports("system"), self._stats("system"))
        out.append((self.keys.plan(), plan))
        self.record.events.extend(plan["events"])
        self.plan = plan
        for key, msg in out:
            self.log.publish(key, msg)
        self._count(out)
        shape = (1, self.n)
        self.world.step(cmds[0].reshape(shape), cmds[1].reshape(shape), cmds[2].reshape(shape))
        self.log.forget_before(t - self.log.depth - 1)
        self.t = t + 1
        self._snapshot()
        if self.on_step is not None:
            self.on_step(self.t, self.world, self.record, self.links.as_dict())

    def _link_state(self, t: int) -> None:
        """The geometry radio's links for copies stamped t: from the robots' positions at
        the start of step t and the plan held then (the sim does the same, docs/protocol.md)."""
        geometry = self.model.geometry
        if geometry is not None:
            g = self.grid
            self.model.set_link_state(t, geometry_link_state(
                geometry, g.occupied, g.resolution, g.start, self.world.pos[0],
                self.plan["swarms"]))

    def _robots(self, t: int, obs: Observation, out: list) -> tuple[np.ndarray, ...]:
        kind, value, target = np.full(self.n, 2), np.zeros(self.n), np.full(self.n, -1)
        for i, role in enumerate(self.robots):
            if not obs.alive[0, i]:
                continue
            me = f"robot/{i}"
            plan = self._see(me, self.keys.plan()) or self.initial
            swarm = belief(plan, i)[0]
            swarm_cmd = self._see(me, self.keys.swarm_cmd(swarm)) if swarm >= 0 else None
            cmd, report = role.step(t, obs_message(obs, 0, i, t), plan, swarm_cmd)
            kind[i], value[i], target[i] = cmd["kind"], cmd["value"], cmd["uwb_target"]
            out.append((self.keys.report(i), report))
        return kind, value, target

    def _swarm_agents(self, t: int, out: list) -> None:
        candidates = set(self.agents) | {e["swarm"] for e in self.plan["swarms"]}
        for sid in sorted(candidates):
            me = f"swarm-agent/{sid}"
            plan = self._see(me, self.keys.plan(), count=False) or self.initial
            entry = next((e for e in plan["swarms"] if e["swarm"] == sid), None)
            if entry is None:
                self.agents.pop(sid, None)
                continue
            account(self.links, self.model, self.log.published, self.keys.plan(), me, t)
            agent = self.agents.setdefault(sid, SwarmAgentRole(sid, self.cfg))
            cmd, stats = agent.step(t, entry, self._reports(me), plan.get("thresholds"))
            out.append((self.keys.swarm_cmd(sid), cmd))
            out.append((self.keys.swarm_stats(sid), stats))

    def _reports(self, receiver: str) -> dict[int, Message]:
        seen = {}
        for i in range(self.n):
            msg = self._see(receiver, self.keys.report(i))
            if msg is not None:
                seen[i] = msg
        return seen

    def _stats(self, receiver: str) -> dict[int, Message]:
        seen = {}
        for e in self.plan["swarms"]:
            msg = self._see(receiver, self.keys.swarm_stats(e["swarm"]))
            if msg is not None:
                seen[e["swarm"]] = msg
        return seen

    def _count(self, out: list[tuple[str, Message]]) -> None:
        for key, _ in out:
            self.links.add_key(key, "sent")

    def _snapshot(self) -> None:
        swarm_ids, leaders = plan_beliefs(self.plan, self.n)
        self.record.snapshot(self.world.explored_counts()[0], self.world.pos[0], swarm_ids,
                             leaders)

    def run(self, steps: int) -> EpisodeRecord:
        """Run ``steps`` steps and return the episode record."""
        for _ in range(steps):
            self.step()
        self.record.collisions = int(self.world.collisions[0].sum())
        self.record.extra["links"] = self.links.as_dict()
        return self.record
