"""Branching and integration on scripted maps, from what the swarm senses.

A scripted swarm walks a scripted map: the robots' motions are given (a waypoint script),
everything else is the real thing — the simulator's bodies, IR and odometry, the robots'
reports (positions in their leader's frame, as UWB gives them), the swarm agents' kernels
(hit memory, trail, sector scores, openness) and the system agent's rule, in the lockstep of
the runtime (a radio message of step t is seen from step t + 1). So each test states a
situation exactly — a swarm in a corridor, at a T-junction, two swarms at a dead end — and
checks what the system agent decides from the statistics the swarm agents make of it.

The full dynamics (VFH leader, PDC followers) on the same T map are in
:func:`test_free_swarms_branch_at_the_junction_more_often_than_before_it`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from swarmrt.agents.individual import ALONE, LEADER
from swarmrt.agents.roles import SwarmAgentRole, SystemAgentRole, belief
from swarmrt.runtime.config import from_dict
from swarmrt.runtime.episode.fast import FastRunner
from swarmrt.sim.kernels import DRIVE, IDLE, NO_TARGET, ROTATE
from swarmrt.sim.maps import GridMap
from swarmrt.sim.world import World, wrap_angle

RES = 0.05
N = 20
WIDTH = 0.6
"""Corridor width (m): narrower than a swarm's core, like Environment C's tunnels."""


def carve(width: float, height: float, *boxes: tuple[float, float, float, float]) -> np.ndarray:
    """An occupancy grid, all rock but the free boxes (x0, y0, x1, y1)."""
    occ = np.ones((round(height / RES), round(width / RES)), bool)
    for x0, y0, x1, y1 in boxes:
        occ[round(y0 / RES):round(y1 / RES), round(x0 / RES):round(x1 / RES)] = False
    return occ


# a corridor from x = 0.2 to the T-junction's crossbar at x = 4.2..5.1, arms 2.4 m each way
T_CY, T_JX, T_BAR = 3.0, 4.65, 0.9
T_MAP = GridMap("T", carve(5.3, 6.0, (0.2, T_CY - WIDTH / 2, T_JX, T_CY + WIDTH / 2),
                           (T_JX - T_BAR / 2, 0.2, T_JX + T_BAR / 2, 5.8)),
                RES, (0.75, T_CY))
# a corridor from x = 0.2 that ends at x = 4.4
D_CY, D_END = 1.0, 4.4
D_MAP = GridMap("dead end", carve(4.6, 2.0, (0.2, D_CY - WIDTH / 2, D_END, D_CY + WIDTH / 2)),
                RES, (0.75, D_CY))


@dataclass
class Script:
    """Waypoints per robot; each robot turns to its next waypoint, then drives to it."""

    waypoints: list[list[tuple[float, float]]]
    face: dict[int, list[float]] = field(default_factory=dict)
    """Robots that, their waypoints done, turn to these headings in turn (rad) and stay at
    the last."""

    def commands(self, pos: np.ndarray, heading: np.ndarray, max_drive: float,
                 max_turn: float) -> tuple[np.ndarray, np.ndarray]:
        kind, value = np.full(len(pos), IDLE), np.zeros(len(pos))
        for i, todo in enumerate(self.waypoints):
            while todo and np.hypot(*(np.array(todo[0]) - pos[i])) < 1e-6:
                todo.pop(0)
            if todo:
                dx, dy = np.array(todo[0]) - pos[i]
                err, dist = float(wrap_angle(np.arctan2(dy, dx) - heading[i])), np.hypot(dx, dy)
            elif i in self.face:
                turns = self.face[i]
                while len(turns) > 1 and abs(wrap_angle(turns[0] - heading[i])) < 1e-9:
                    turns.pop(0)
                err, dist = float(wrap_angle(turns[0] - heading[i])), 0.0
            else:
                continue
            if abs(err) > 1e-9:
                kind[i], value[i] = ROTATE, np.clip(err, -max_turn, max_turn)
            elif dist > 0.0:
                kind[i], value[i] = DRIVE, min(dist, max_drive)
        return kind, value


class Scene:
    """A scripted swarm on a map, seen by real swarm agents and a real system agent."""

    def __init__(self, grid: GridMap, start: np.ndarray, heading: np.ndarray,
                 swarms: list[tuple[int, list[int]]], reform: bool = True) -> None:
        """``reform``: whether robots left out of ``swarms`` found swarms of their own."""
        self.cfg = from_dict({"run": {"method": "B", "robots": N, "seed": 7},
                              "system": {"reform": reform}})
        self.world = World(grid, N, [7], self.cfg.robot, self.cfg.sensors)
        self.world.pos[0] = start
        self.world.heading[0] = heading
        idle = np.full((1, N), IDLE)
        self.world.step(idle, np.zeros((1, N)), np.full((1, N), NO_TARGET))  # sense them there
        self.system = SystemAgentRole(self.cfg)
        self.system.agent.restore(-10**6, [{"swarm": k, "leader": lead, "members": m,
                                            "agent": k} for k, (lead, m) in enumerate(swarms)])
        self.system.agent.next_id = len(swarms)
        self.plan = {"step": -1, "swarms": self.system.agent.plan(), "events": []}
        self.agents: dict[int, SwarmAgentRole] = {}
        self.reports: dict[int, dict] = {}
        self.stats: dict[int, dict] = {}
        self.events: list[dict] = []
        self.t = 0

    def leader_pos(self, sid: int) -> np.ndarray:
        entry = next(e for e in self.plan["swarms"] if e["swarm"] == sid)
        return self.world.pos[0, entry["leader"]].copy()

    def _reports(self, obs) -> dict[int, dict]:
        """Every robot's report of this step, as a robot that believes ``self.plan`` makes
        it: its position in its leader's frame (exact), its IR, odometry and contacts."""
        pos, heading = self.world.pos[0], self.world.heading[0]
        leaders = [e["leader"] for e in self.plan["swarms"]]
        out = {}
        for i in range(N):
            swarm, leader, role = belief(self.plan, i)
            c, s = math.cos(heading[leader]), math.sin(heading[leader])
            dx, dy = pos[i] - pos[leader]
            contact = None
            if role == LEADER:
                others = [(float(np.hypot(*(pos[j] - pos[i]))), j) for j in leaders if j != i]
                near = min(others, default=None)
                contact = None if near is None or near[0] > 3.0 else [near[1], near[0]]
            ir = obs.ir[0, i]
            out[i] = {"step": self.t, "robot": i, "swarm": swarm, "leader": leader,
                      "role": role, "ready": False,
                      "pos": None if role == ALONE else [c * dx + s * dy, -s * dx + c * dy],
                      "rel_heading": float(wrap_angle(heading[leader] - heading[i])),
                      "ir": None if np.isnan(ir) else float(ir),
                      "collided": bool(obs.collided[0, i]),
                      "odom_kind": int(obs.odom_kind[0, i]),
                      "odom_value": float(obs.odom_value[0, i]), "contact": contact}
        return out

    def step(self, script: Script) -> list[dict]:
        """One lockstep step t: the agents decide on what they see (the reports and
        statistics stamped t - 1), the robots report what they sense at the start of step t
        (as the plan stamped t - 1 makes them believe), then move by the script; returns the
        events of step t."""
        stats = {}
        for entry in self.plan["swarms"]:
            agent = self.agents.setdefault(entry["swarm"], SwarmAgentRole(entry["swarm"],
                                                                          self.cfg))
            stats[entry["swarm"]] = agent.step(self.t, entry, self.reports)[1]
        plan = self.system.step(self.t, self.reports, self.stats)
        reports = self._reports(self.world.last_obs)
        kind, value = script.commands(self.world.pos[0], self.world.heading[0],
                                      self.cfg.robot.max_drive, self.cfg.robot.max_turn)
        self.world.step(kind[None], value[None], np.full((1, N), NO_TARGET))
        self.plan, self.stats, self.reports = plan, stats, reports
        self.t += 1
        self.events += plan["events"]
        return plan["events"]

    def run(self, script: Script, steps: int) -> list[dict]:
        """Step ``steps`` times (or until the script is done); the events on the way."""
        events = []
        for _ in range(steps):
            events += self.step(script)
        return events


# -- the T-junction --------------------------------------------------------------------------------

# robots 1-4 walk ahead of the leader (robot 0), 5-19 behind it, two abreast, 0.2 m apart;
# odd robots in the left lane, even ones in the right
AHEAD = [1, 2, 3, 4]
BEHIND = list(range(5, N))
NORTH, SOUTH = [1, 3, 5, 7, 9], [2, 4, 6, 8, 10]
"""Who goes up which arm when the swarm reaches the junction: the first five of each lane."""
LANE = 0.12
X0 = 2.4
"""The leader's start (it walks 1.6 m of corridor, more than the trail of the way back)."""


def lane(r: int) -> float:
    return T_CY + (LANE if r % 2 else -LANE)


def t_start() -> tuple[np.ndarray, np.ndarray]:
    start = np.zeros((N, 2))
    start[0] = (X0, T_CY)
    for k, r in enumerate(AHEAD):
        start[r] = (X0 + 0.55 + 0.25 * (k // 2), lane(r))
    for k, r in enumerate(BEHIND):
        start[r] = (X0 - 0.2 - 0.2 * (k // 2), lane(r))
    return start, np.zeros(N)


def t_corridor_script(start: np.ndarray, x_leader: float) -> Script:
    """Everyone walks east, keeping their places, until the leader is at ``x_leader``."""
    shift = x_leader - start[0, 0]
    return Script([[(x + shift, y)] for x, y in start])


def t_junction_script(now: np.ndarray) -> Script:
    """The leader walks on to just short of the far wall (its IR sees it); the first five of
    each lane walk on in their lane to a column of the crossbar each (the front one to the
    east-most) and up or down their arm, out of the swarm's core; the rest close up behind
    the leader in the corridor."""
    wp: list[list[tuple[float, float]]] = [[] for _ in range(N)]
    wp[0] = [(T_JX + T_BAR / 2 - 0.15, T_CY)]
    columns = [4.95, 4.8, 4.65, 4.5, 4.35]
    for arm, sign in ((NORTH, 1.0), (SOUTH, -1.0)):
        for k, r in enumerate(sorted(arm, key=lambda r: -now[r, 0])):
            wp[r] = [(columns[k], lane(r)), (columns[k], T_CY + sign * (0.75 + 0.12 * k))]
    rest = [r for r in BEHIND if r not in NORTH + SOUTH]
    for k, r in enumerate(rest):
        wp[r] = [(T_JX - T_BAR / 2 - 0.15 - 0.2 * (k // 2), lane(r))]
    return Script(wp, face={0: [0.0]})


def test_a_swarm_of_20_splits_at_the_t_junction_and_not_before():
    start, heading = t_start()
    scene = Scene(T_MAP, start, heading, [(0, list(range(N)))])
    corridor = scene.run(t_corridor_script(start, T_JX - T_BAR / 2 - 0.2), 400)
    assert scene.leader_pos(0)[0] == pytest.approx(T_JX - T_BAR / 2 - 0.2)
    assert scene.system.agent.swarms[0].members == list(range(N))
    assert corridor == []  # 1.6 m of corridor: one way on, no branch
    # ... where the corridor showed the swarm one good direction: ahead
    st_ = scene.stats[0]
    scored = [k for k, v in enumerate(st_["sector_scores"]) if v is not None]
    assert 0 in scored and abs(math.degrees(st_["back"])) == pytest.approx(180, abs=10)

    script = t_junction_script(scene.world.pos[0].copy())
    for _ in range(300):  # until the swarm branches, then look at where everyone is
        branches = [e for e in scene.step(script) if e["kind"] == "branch"]
        if branches:
            break
    assert len(branches) == 1, scene.events
    e = branches[0]
    assert np.hypot(*(scene.leader_pos(0) - (T_JX, T_CY))) < T_BAR  # at the junction
    new = scene.system.agent.swarms[e["swarm"]]
    old = scene.system.agent.swarms[0]
    assert old.leader == 0 and new.leader != 0
    # one arm's robots branch off, the other arm's stay: the split follows the cave
    went = set(new.members)
    assert went >= set(NORTH) or went >= set(SOUTH), (went, e["detail"])
    arm = NORTH if went >= set(NORTH) else SOUTH
    other = SOUTH if arm is NORTH else NORTH
    assert went.isdisjoint(other)
    assert new.leader in arm  # led by the robot farthest up its arm
    lead_y = scene.world.pos[0, new.leader, 1] - T_CY
    assert abs(lead_y) == max(abs(scene.world.pos[0, r, 1] - T_CY) for r in arm)
    assert "toward sectors" in e["detail"] and "keeps" in e["detail"]
    # both swarms are told the way of their branch: the new one on up its arm
    stamp, angle = new.toward
    assert stamp == e["step"] - 1  # in the frame of the reports it was decided on
    h = scene.world.heading[0, new.leader]
    up = math.copysign(math.pi / 2, lead_y)
    assert abs(wrap_angle(np.array(h + angle - up))) < math.radians(20)
    _, angle = old.toward
    side = math.copysign(math.pi / 2, np.mean([scene.world.pos[0, r, 1] - T_CY for r in other]))
    assert abs(wrap_angle(np.array(scene.world.heading[0, 0] + angle - side))) < math.radians(30)


# -- the dead end ----------------------------------------------------------------------------------

FIRST, SECOND = list(range(10)), list(range(10, N))
"""Two swarms of ten, led by robots 0 and 10: more than th_i, so meeting is no reason."""


def d_start() -> tuple[np.ndarray, np.ndarray]:
    """Each swarm's leader in front on the corridor's axis, its nine followers behind it two
    abreast; the first swarm ahead, the second right behind it (leaders 0.95 m apart)."""
    start = np.zeros((N, 2))
    for swarm, x_leader in ((FIRST, 2.1), (SECOND, 1.15)):
        start[swarm[0]] = (x_leader, D_CY)
        for k, r in enumerate(swarm[1:]):
            start[r] = (x_leader - 0.2 - 0.15 * (k // 2), D_CY + (LANE if k % 2 else -LANE))
    return start, np.zeros(N)


def d_script(start: np.ndarray, shift: float) -> Script:
    """Everyone walks ``shift`` east, keeping their places."""
    return Script([[(x + shift, y)] for x, y in start])


def d_arrival(now: np.ndarray) -> Script:
    """The first swarm reaches the end: its leader walks up to the end wall and looks round
    it (its IR on the end wall, then on its corners, to and fro), robots 1 and 2 come up
    beside it and look at the side walls and the corners; everyone else closes up behind,
    looking ahead."""
    x = D_END - 0.12
    wp: list[list[tuple[float, float]]] = [[] for _ in range(N)]
    face = {r: [0.0] for r in range(N)}
    wp[0], face[0] = [(x, D_CY)], [0.0, *[math.pi / 4, -math.pi / 4] * 100, 0.0]
    for r, sign in ((1, -1.0), (2, 1.0)):
        wp[r] = [(x - 0.11, D_CY + sign * LANE), (x, D_CY + sign * LANE)]
        face[r] = [*[sign * math.pi / 2, sign * math.pi / 4] * 100, sign * math.pi / 2]
    for k, r in enumerate(FIRST[3:]):
        wp[r] = [(x - 0.2 - 0.15 * (k // 2), D_CY + (LANE if k % 2 else -LANE))]
    return Script(wp, face=face)


def test_two_swarms_meeting_in_a_corridor_integrate_at_its_dead_end():
    start, heading = d_start()
    scene = Scene(D_MAP, start, heading, [(0, FIRST), (10, SECOND)])
    corridor = scene.run(d_script(start, D_END - 0.6 - start[0, 0]), 200)
    assert scene.leader_pos(0)[0] == pytest.approx(D_END - 0.6)
    assert corridor == []  # in contact all along, but neither small nor at a dead end
    assert sorted(scene.system.agent.swarms) == [0, 1]
    gap = np.hypot(*(scene.leader_pos(0) - scene.leader_pos(1)))
    assert gap < scene.cfg.system.contact_range
    dead = scene.run(d_arrival(scene.world.pos[0].copy()), 200)
    merges = [e for e in dead if e["kind"] == "merge"]
    assert len(merges) == 1, scene.events
    e = merges[0]
    assert e["swarm"] == 0 and "dead end" in e["detail"] and "met swarm 1" in e["detail"]
    assert list(scene.system.agent.swarms) == [1]
    assert sorted(scene.system.agent.swarms[1].members) == list(range(N))
    assert scene.system.agent.swarms[1].leader == SECOND[0]


def test_two_small_swarms_integrate_as_soon_as_they_meet():
    start, heading = d_start()
    first, second = FIRST[: 5], SECOND[: 5]  # c_r = 5 = th_i
    keep = first + second
    for r in set(range(N)) - set(keep):  # the others out of the way, at the west end
        start[r] = (0.3 + 0.1 * (r % 5), D_CY - 0.2 + 0.1 * (r % 3))
    # the robots out of the way are in no swarm and stay so (they would found swarms)
    scene = Scene(D_MAP, start, heading, [(0, first), (10, second)], reform=False)
    events = scene.run(d_script(start, 0.6), 40)
    merges = [e for e in events if e["kind"] == "merge"]
    assert len(merges) == 1
    assert f"c_r=5 <= th_i={scene.cfg.system.th_i}" in merges[0]["detail"]


# -- the free swarm on the T map -------------------------------------------------------------------


@pytest.mark.slow
def test_free_swarms_branch_at_the_junction_more_often_than_before_it():
    """Method B with its own dynamics (VFH leader, PDC followers) on the T map, 32 seeds of
    2000 steps: where is the leader when its swarm first branches?

    Measured: 17 of 32 within 1.2 m of the junction's centre, 6 later, further up an arm,
    6 never (the swarm went up an arm without its members seeing the other one), and 3 in
    the corridor, more than 1 m before the junction (a member out in a gap of the wall
    memory); with the earlier core fraction 0.7: 14, 3, 12 and 3. The test holds that: a
    swarm branches where the cave branches far more often than anywhere before it.
    """
    cfg = from_dict({"run": {"method": "B", "robots": N}})
    seeds = list(range(1, 33))
    runner = FastRunner(cfg, T_MAP, seeds)
    first: list[np.ndarray | None] = [None] * len(seeds)
    for _ in range(2000):
        runner.step()
        for w, rec in enumerate(runner.records):
            if first[w] is None and any(e["kind"] == "branch" for e in rec.events):
                first[w] = runner.world.pos[w, 0].copy()  # the leader of the first swarm
    at = [p for p in first if p is not None and np.hypot(*(p - (T_JX, T_CY))) < 1.2]
    before = [p for p in first if p is not None and p[0] < T_JX - T_BAR / 2 - 1.0]
    assert len(at) >= 10
    assert len(before) <= 3
