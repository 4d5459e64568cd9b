"""The roles of the runtime as pure message-in / message-out objects.

Each role turns the messages visible to it in step t into the messages it publishes stamped
t (docs/design.md §4). A role process (or the in-process runner) feeds it; the role itself does no
I/O and knows nothing of buses. Inside, each role calls the same compiled kernels as the
batched fast path, on arrays of its own size, so all three modes compute the same numbers.

Messages are plain maps with the fields of :mod:`swarmrt.runtime.bus.messages`' schemas
(``step`` first); ``None`` stands for "no reading" where the arrays use NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from swarmrt.agents.features import (
    OdometryCoverage,
    progress_gain,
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
from swarmrt.agents.policy import policy_for, swarm_decision, system_choice, system_decision
from swarmrt.agents.swarm import MemberReports, SwarmBatch, SwarmDecision, SwarmMemory, swarm_step
from swarmrt.agents.system import Contacts, SwarmStats, SystemAgent
from swarmrt.sim.kernels import IDLE

if TYPE_CHECKING:
    from swarmrt.runtime.config import RunConfig

Message = dict[str, Any]


def initial_plan(cfg: RunConfig) -> Message:
    """The deployment plan every role starts from (stamped -1: known before step 0)."""
    agent = SystemAgent.start(cfg.system, cfg.run.robots, cfg.swarm.mobility_sectors,
                              cfg.formation)
    return {"step": -1, "swarms": agent.plan(), "events": [], "thresholds": None}


def _nan(x) -> float:
    return np.nan if x is None else float(x)


def _none(x: float):
    return None if np.isnan(x) else float(x)


def belief(plan: Message, robot: int) -> tuple[int, int, int]:
    """(swarm, leader, role) of ``robot`` in a plan; (-1, -1, ALONE) if in no swarm."""
    for entry in plan["swarms"]:
        if robot in entry["members"]:
            role = LEADER if entry["leader"] == robot else FOLLOWER
            return int(entry["swarm"]), int(entry["leader"]), role
    return -1, -1, ALONE


def plan_beliefs(plan: Message, n_robots: int) -> tuple[np.ndarray, np.ndarray]:
    """Each robot's swarm id (-1: none) and whether it leads, as a plan says."""
    swarm_ids = np.full(n_robots, -1)
    leaders = np.zeros(n_robots, dtype=bool)
    for entry in plan["swarms"]:
        swarm_ids[np.asarray(entry["members"], dtype=np.int64)] = entry["swarm"]
        if entry["leader"] >= 0:  # -1 (none) would index the last robot
            leaders[entry["leader"]] = True
    return swarm_ids, leaders


class RobotRole:
    """One robot's individual level: obs + plan + swarm command -> cmd + report."""

    def __init__(self, robot: int, cfg: RunConfig) -> None:
        self.robot = robot
        self.seed = np.array([cfg.run.seed], dtype=np.int64)
        self.rid = np.array([robot], dtype=np.int64)
        self.lim = robot_limits(cfg.robot, cfg.individual)
        self.state = RobotState.new(1)

    def step(self, t: int, obs: Message, plan: Message,
             swarm_cmd: Message | None) -> tuple[Message, Message]:
        """Decide step t from the body observation and the latest visible radio messages."""
        swarm, leader, role = belief(plan, self.robot)
        size = next((len(e["members"]) for e in plan["swarms"] if e["swarm"] == swarm), 0)
        uwb = obs.get("uwb")
        arr = _obs_arrays(obs, uwb)
        has_cmd = swarm_cmd is not None
        heading = np.array([swarm_cmd["heading"] if has_cmd else 0.0])
        leg = np.array([swarm_cmd["leg"] if has_cmd else 0.0])
        answers = np.array([swarm_cmd["answers"] if has_cmd else -1], dtype=np.int64)
        cmd_age = np.array([t - swarm_cmd["step"] if has_cmd else -1], dtype=np.int64)
        row = np.array([0 if has_cmd else -1], dtype=np.int64)
        bptr, bids, bxy = _broadcast(swarm_cmd)
        nbr_ptr, nbr_xy = neighbour_lists(self.rid, row, bptr, bids, bxy)
        leaders = np.array([e["leader"] for e in plan["swarms"]], dtype=np.int64)
        cptr, cids = csr([leaders])
        senses = RobotSenses(arr["ir"], arr["collided"], arr["uwb_target"], arr["uwb_range"],
                             arr["uwb_bearing"], arr["uwb_rel_heading"], arr["alive"])
        age = t - max(plan["step"], swarm_cmd["step"] if has_cmd else -1)
        heard = RobotHeard(np.array([swarm]), np.array([role]), np.array([leader]),
                           np.array([size], dtype=np.int64), np.array([age], dtype=np.int64),
                           heading, leg, answers, cmd_age, nbr_ptr, nbr_xy, cptr, cids)
        out = RobotDecision.empty(1)
        robot_step(t, self.seed, self.rid, senses, heard, self.state, self.lim, out)
        kind, value, target, mode, ready, q, phi, contact = out
        cmd = {"step": t, "robot": self.robot, "kind": int(kind[0]), "value": float(value[0]),
               "uwb_target": int(target[0])}
        report = {
            "step": t, "robot": self.robot, "swarm": swarm, "leader": leader,
            "role": int(mode[0]), "ready": bool(ready[0]),
            "pos": None if np.isnan(q[0, 0]) else [float(q[0, 0]), float(q[0, 1])],
            "rel_heading": _none(phi[0]), "ir": obs["ir"], "collided": bool(obs["collided"]),
            "odom_kind": int(obs["odom_kind"]), "odom_value": float(obs["odom_value"]),
            "contact": None if contact[0, 0] < 0 else [int(contact[0, 0]),
                                                        float(contact[0, 1])],
        }
        return cmd, report


def _obs_arrays(obs: Message, uwb: Message | None) -> dict[str, np.ndarray]:
    return {
        "ir": np.array([_nan(obs["ir"])]),
        "collided": np.array([bool(obs["collided"])]),
        "alive": np.array([bool(obs["alive"])]),
        "uwb_target": np.array([uwb["target"] if uwb else -1], dtype=np.int64),
        "uwb_range": np.array([uwb["range"] if uwb else np.nan]),
        "uwb_bearing": np.array([uwb["bearing"] if uwb else np.nan]),
        "uwb_rel_heading": np.array([uwb["rel_heading"] if uwb else np.nan]),
    }


def _broadcast(swarm_cmd: Message | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if swarm_cmd is None:
        return np.zeros(2, np.int64), np.zeros(0, np.int64), np.zeros((0, 2))
    ids = np.asarray(swarm_cmd["located"], dtype=np.int64)
    xy = np.asarray(swarm_cmd["positions"], dtype=np.float64).reshape(-1, 2)
    return np.array([0, len(ids)], dtype=np.int64), ids, xy


def report_rows(members: list[int], reports: dict[int, Message]) -> MemberReports:
    """Members' latest reports as the rows :func:`swarm_step` takes (no report: stamp -1)."""
    m = len(members)
    rows = MemberReports(np.asarray(members, dtype=np.int64), np.full(m, -1, np.int64),
                         np.full(m, -1, np.int64), np.zeros(m, bool), np.full((m, 2), np.nan),
                         np.full(m, np.nan), np.full(m, np.nan), np.zeros(m, bool),
                         np.full(m, IDLE, np.int64), np.zeros(m))
    for k, rid in enumerate(members):
        r = reports.get(rid)
        if r is None:
            continue
        rows.leader[k], rows.stamp[k], rows.ready[k] = r["leader"], r["step"], r["ready"]
        if r["pos"] is not None:
            rows.q[k] = r["pos"]
        rows.phi[k] = _nan(r["rel_heading"])
        rows.ir[k] = _nan(r["ir"])
        rows.collided[k] = r["collided"]
        rows.odom_kind[k], rows.odom_value[k] = r["odom_kind"], r["odom_value"]
    return rows


class SwarmAgentRole:
    """The swarm agent of one swarm: members' reports -> swarm command + statistics."""

    def __init__(self, swarm: int, cfg: RunConfig) -> None:
        self.swarm = swarm
        self.cfg = cfg
        self.n = cfg.run.robots
        self.lim = swarm_limits(cfg)
        self.memory = SwarmMemory.new(1, self.n, cfg.swarm.memory)
        self.leader = -1
        """The leader the memory is in the frame of (a new one: the memory starts again)."""
        self.vfh = vfh_defaults(cfg.swarm)
        self.policy = policy_for(cfg) if cfg.run.method == "C" else None

    def step(self, t: int, entry: Message, reports: dict[int, Message],
             thresholds: list[int] | None = None) -> tuple[Message, Message]:
        """Step t for the plan entry ``entry`` of this swarm, from the latest reports.

        ``thresholds``: the system's current a_u = (th_b, th_i) as the visible plan says
        (Method C; None: the config's).
        """
        members = list(entry["members"])
        leader = int(entry["leader"])
        if leader != self.leader:
            self.memory.reset(0)  # its points are in the old leader's frame
            self.leader = leader
        rows = report_rows(members, reports)
        if self.policy is not None and swarm_decision(t, self.cfg.system.decision_period):
            self.vfh = self._decide(t, rows.rid, thresholds)
        out = SwarmDecision.empty(1, len(members), self.cfg.swarm.mobility_sectors)
        toward = entry.get("toward")
        swarms = SwarmBatch(np.array([self.cfg.run.seed], dtype=np.int64),
                            np.array([self.swarm], dtype=np.int64),
                            np.array([leader], dtype=np.int64), np.zeros(1, np.int64),
                            np.array([0, len(members)], dtype=np.int64),
                            np.arange(len(members), dtype=np.int64),
                            np.array([-1 if toward is None else toward[0]], dtype=np.int64),
                            np.array([0.0 if toward is None else toward[1]]), self.vfh[0:1],
                            self.vfh[1:2], self.vfh[2:3])
        swarm_step(swarms, rows, self.memory, self.lim, out)
        heading, leg, answers, sector, score, sector_scores, mean_score, openness, back = out
        located = (rows.leader == leader) & ~np.isnan(rows.q[:, 0])
        cmd = {"step": t, "swarm": self.swarm, "leader": leader, "heading": float(heading[0]),
               "leg": float(leg[0]), "answers": int(answers[0]), "members": members,
               "located": rows.rid[located].tolist(),
               "positions": rows.q[located].ravel().tolist()}
        stats = {"step": t, "swarm": self.swarm, "leader": leader, "members": members,
                 "sectors": sector.tolist(), "scores": score.tolist(),
                 "sector_scores": [_none(x) for x in sector_scores[0]],
                 "mean_score": _none(mean_score[0]), "open": openness[0].tolist(),
                 "back": _none(back[0])}
        return cmd, stats

    def _decide(self, t: int, members: np.ndarray, thresholds: list[int] | None) -> np.ndarray:
        """pi_w's (th, k_e, k_c) for this swarm from its state and a_u (Method C)."""
        cfg = self.cfg
        a_u = (cfg.system.th_b, cfg.system.th_i) if thresholds is None else tuple(thresholds)
        obs = swarm_features(self.memory, 0, members, self.lim, self.n, cfg.swarm.memory, a_u,
                             t, cfg.run.steps)
        return self.policy.decide_swarm(obs[None, :], np.zeros(1, np.int64))[0]


@dataclass
class SystemAgentRole:
    """The system agent: reports + swarm statistics -> plan.

    In Method C it also dead-reckons the robots' odometry (the progress feature) and lets the
    system policy choose (th_b, th_i) at each decision; the plan then carries them.
    """

    cfg: RunConfig
    agent: SystemAgent = field(init=False)
    contacts: Contacts = field(init=False)
    seen: dict[int, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.cfg.run.robots
        self.agent = SystemAgent.start(self.cfg.system, n, self.cfg.swarm.mobility_sectors,
                                       self.cfg.formation)
        self.contacts = Contacts.new(n)
        self.policy = policy_for(self.cfg) if self.cfg.run.method == "C" else None
        self.coverage = OdometryCoverage(n)
        self.area_before = 0.0

    def resume(self, t: int, reports: dict[int, Message], live_agents: set[int]) -> None:
        """Started mid-run: rebuild the swarm table from what the robots report."""
        self.agent.restore(t, _resume_entries(reports, live_agents,
                                              max(self.cfg.system.swarm_agents, 1)))

    def step(self, t: int, reports: dict[int, Message], stats: dict[int, Message],
             live_agents: set[int] | None = None) -> Message:
        """Plan of step t from the latest visible reports and statistics."""
        fresh = [r for rid, r in sorted(reports.items()) if r["step"] > self.seen.get(rid, -1)]
        for r in fresh:
            self.seen[r["robot"]] = r["step"]
        if fresh:
            contact = [r["contact"] or (-1, np.nan) for r in fresh]
            rid = np.array([r["robot"] for r in fresh], dtype=np.int64)
            stamp = np.array([r["step"] for r in fresh], dtype=np.int64)
            self.contacts.record(rid, stamp, np.array([c[0] for c in contact], dtype=np.int64),
                                 np.array([c[1] for c in contact], dtype=np.float64))
            self.contacts.record_poses(
                rid, stamp, np.array([r["leader"] for r in fresh], dtype=np.int64),
                np.array([r["pos"] or (np.nan, np.nan) for r in fresh], dtype=np.float64),
                np.array([_nan(r["rel_heading"]) for r in fresh]))
            if self.policy is not None:
                self.coverage.record(rid, stamp,
                                     np.array([r["odom_kind"] for r in fresh]),
                                     np.array([r["odom_value"] for r in fresh]),
                                     np.array([r["collided"] for r in fresh]))
        swarm_stats = {sid: _stats(m) for sid, m in stats.items()}
        decided = (None, None)
        if self.policy is not None and system_decision(t, self.cfg.system.decision_period):
            decided = self._decide(t, swarm_stats)
        events = self.agent.step(t, self.contacts, swarm_stats, live_agents, *decided)
        return {"step": t, "swarms": self.agent.plan(), "events": [e.as_dict() for e in events],
                "thresholds": None if self.policy is None else list(self.agent.thresholds)}

    def _decide(self, t: int, stats: dict[int, SwarmStats]
                ) -> tuple[tuple[int, int] | None, str | None]:
        """pi_s's (thresholds, directive) for the decision at step t (Method C)."""
        cfg = self.cfg
        area = self.coverage.area(slice(None))
        gain = progress_gain(area, self.area_before, cfg.system.decision_period,
                             cfg.robot.max_drive)
        self.area_before = area
        obs = system_features(self.agent, t, cfg.run.steps, self.contacts, stats, area, gain,
                              self.agent.thresholds)
        return system_choice(self.policy.decide_system(obs[None, :])[0])


def _resume_entries(reports: dict[int, Message], live: set[int],
                    most: int) -> list[Message]:
    """A swarm table rebuilt from the robots' beliefs (for a system agent restarted mid-run).

    Robots that heard different plans may believe in more swarms than the pool serves: the
    ``most`` largest are kept (ties: the lower id), and the others' robots are left in no
    swarm, to rejoin or found one by the rule."""
    groups: dict[int, Message] = {}
    for rid, r in sorted(reports.items()):
        if r["swarm"] >= 0:
            g = groups.setdefault(r["swarm"], {"swarm": r["swarm"], "leader": r["leader"],
                                               "members": []})
            g["members"].append(rid)
    kept = sorted(groups, key=lambda sid: (-len(groups[sid]["members"]), sid))[:most]
    agents = sorted(live)
    entries = [groups[sid] for sid in sorted(kept)]
    for i, e in enumerate(entries):
        e["agent"] = agents[i] if i < len(agents) else 0
    return entries


def _stats(msg: Message) -> SwarmStats:
    return SwarmStats(stamp=msg["step"], members=np.asarray(msg["members"], dtype=np.int64),
                      sectors=np.asarray(msg["sectors"], dtype=np.int64),
                      scores=np.asarray(msg["scores"], dtype=np.float64),
                      sector_scores=np.array([_nan(x) for x in msg["sector_scores"]]),
                      mean_score=_nan(msg["mean_score"]),
                      openness=np.asarray(msg["open"], dtype=np.float64), back=_nan(msg["back"]))
