"""Every message type of the bus: the one place where messages are documented.

Every message is a msgpack map ``{"v": SCHEMA_VERSION, "type": <name>, "step": int, ...}``
(units: metres, radians, steps). To add or change a message type, edit the :data:`SCHEMAS`
table below (both validators and docs/protocol.md's tables follow from it); bump
:data:`~swarmrt.runtime.bus.fields.SCHEMA_VERSION` when an existing field changes meaning.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from swarmrt.runtime.bus.fields import (
    MAX_ARRAY,
    Bool,
    Field,
    Float,
    FreeMap,
    Int,
    ListOf,
    MapOf,
    Rejected,
    Str,
    TupleOf,
)
from swarmrt.runtime.bus.reference import Invalid, map_checker
from swarmrt.runtime.bus.typed import Typed


@dataclass(frozen=True)
class Schema:
    """A message type: its name, its fields (``step`` first) and what it means."""

    name: str
    fields: tuple[Field, ...]
    doc: str = ""
    _check: Callable[[Any], dict[str, Any]] = dataclasses.field(
        init=False, repr=False, compare=False)
    typed: Typed = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_check", map_checker(self.fields))
        object.__setattr__(self, "typed", Typed(self.name, self.fields))

    def field_names(self) -> tuple[str, ...]:
        """Names of the fields, in declaration order."""
        return tuple(f.name for f in self.fields)

    def validate(self, data: dict[str, Any]) -> dict[str, Any]:
        """``data`` checked and normalised: exactly these fields, each valid; else Rejected."""
        try:
            return self._check(data)
        except Invalid as err:
            where = self.name + "".join(reversed(err.segments))
            raise Rejected(err.kind, f"{where}: {err.what}") from None



MAX_STEP = 2**31 - 1
MAX_ID = 65535
MAX_MEMBERS = 1024
MAX_SWARMS = 1024
MAX_LINKS = 4096
"""Most entries of the geometry radio's link table in one clock (agents x places)."""
TAU = 2.0 * math.pi
COORD = 1.0e4  # metres; any position or range beyond this is garbage
MOTION = 1.0e3  # metres (drive) or radians (rotate) per step


def _step() -> Field:
    return Int("step", 0, MAX_STEP, "control step the message was produced in")


def _robot(name: str = "robot", doc: str = "robot id") -> Field:
    return Int(name, 0, MAX_ID, doc)


def _maybe_id(name: str, doc: str) -> Field:
    return Int(name, -1, MAX_ID, doc + " (-1: none)")


def _angle(name: str, doc: str, **kw: Any) -> Field:
    return Float(name, -TAU, TAU, doc + " [rad]", **kw)


def _members() -> Field:
    return ListOf("members", _robot("member"), MAX_MEMBERS, "robot ids of the swarm")


def _schema(name: str, doc: str, *fields: Field) -> Schema:
    return Schema(name, (_step(), *fields), doc)


MAX_RULES = 128
_RULE = FreeMap("rule", 16, "an impairment rule as a [[impairment]] table "
                "(runtime/bus/impairment.py)")

_ODOM = (
    Int("odom_kind", 0, 2, "commanded motion of the last step: 0 drive, 1 rotate, 2 idle"),
    Float("odom_value", -MOTION, MOTION, "its magnitude: metres (drive) or radians (rotate)"),
)

SCHEMAS: dict[str, Schema] = {
    s.name: s
    for s in (
        _schema(
            "obs", "sensor readings of one robot at the start of step t (sim -> robot)",
            _robot(),
            Bool("alive", "false once the robot is dead (failed or removed)"),
            Float("ir", 0.0, COORD, "forward IR range [m]; null: nothing within range",
                  nullable=True),
            Bool("collided", "the last commanded move was blocked"),
            *_ODOM,
            MapOf("uwb",
                  _robot("target", "the robot the UWB range is to (the leader)"),
                  Float("range", 0.0, COORD, "distance [m]"),
                  _angle("bearing", "direction of the target in the robot's frame"),
                  _angle("rel_heading", "target heading minus own heading"),
                  nullable=True, doc="UWB fix of the leader; null when out of range"),
        ),
        _schema(
            "cmd", "motion command of one robot for step t (robot -> sim)",
            _robot(),
            Int("kind", 0, 2, "0 drive, 1 rotate, 2 idle"),
            Float("value", -MOTION, MOTION, "metres (drive) or radians (rotate)"),
            _maybe_id("uwb_target", "robot to range with UWB next step"),
        ),
        _schema(
            "report", "a robot's radio broadcast of its state in step t (robot -> agents)",
            _robot(),
            _maybe_id("swarm", "swarm the robot believes it belongs to"),
            _maybe_id("leader", "leader the robot follows"),
            Int("role", 0, 2, "what it does this step: 0 alone, 1 follower, 2 leader"),
            Bool("ready", "a leader waiting for a heading decision"),
            TupleOf("pos", Float("x", -COORD, COORD), Float("y", -COORD, COORD),
                    nullable=True, doc="position in the leader's frame [m]; null: no UWB fix"),
            _angle("rel_heading", "leader heading minus own heading", nullable=True),
            Float("ir", 0.0, COORD, "forward IR range [m]; null: nothing in range",
                  nullable=True),
            Bool("collided", "the last move was blocked"),
            *_ODOM,
            TupleOf("contact", _robot("target", "robot ranged by UWB (not the own leader)"),
                    Float("range", 0.0, COORD, "its distance [m]"), nullable=True,
                    doc="a UWB contact with another swarm's leader; null: none"),
        ),
        _schema(
            "swarm_cmd", "a swarm agent's command to its members (swarm agent -> robots)",
            Int("swarm", 0, MAX_ID, "swarm id"),
            _maybe_id("leader", "leader robot"),
            _angle("heading", "heading decision for the leader, in the leader's frame"),
            Float("leg", 0.0, COORD, "distance the leader drives [m]; 0: hold (gather)"),
            Int("answers", -1, MAX_STEP, "stamp of the leader report it answers (a leg the "
                "leader has not been seen taking is sent again with the same value); -1: none"),
            _members(),
            ListOf("located", _robot("member"), MAX_MEMBERS, "members with a known position"),
            ListOf("positions", Float("coord", -COORD, COORD), 2 * MAX_MEMBERS,
                   "their leader-frame positions, flattened x0, y0, x1, y1, ... [m]"),
        ),
        _schema(
            "swarm_stats", "one swarm's statistics (swarm agent -> system agent)",
            Int("swarm", 0, MAX_ID, "swarm id"),
            _maybe_id("leader", "leader robot"),
            _members(),
            ListOf("sectors", Int("sector", -1, 360), MAX_MEMBERS,
                   "each member's mobility sector around the leader (-1: none)"),
            ListOf("scores", Float("score", -COORD, COORD), MAX_MEMBERS,
                   "each member's mobility score s_m (eq. 1)"),
            ListOf("sector_scores", Float("score", -COORD, COORD, nullable=True), 360,
                   "mean s_m per sector; null: no member there"),
            Float("mean_score", -COORD, COORD, "mean s_m of the members", nullable=True),
            ListOf("open", Float("openness", 0.0, 1.0), 360,
                   "per sector: mean fuzzy membership mu of its VFH sectors (1: open)"),
            _angle("back", "bearing of the way the swarm came, leader frame; null: not moved",
                   nullable=True),
        ),
        _schema(
            "plan", "swarm memberships and branch/merge events (system agent -> all)",
            ListOf("swarms", MapOf("swarm", Int("swarm", 0, MAX_ID), _maybe_id("leader", "leader"),
                                   _members(), Int("agent", 0, MAX_ID, "serving pool agent"),
                                   TupleOf("toward", _step(), _angle("angle", "direction"),
                                           nullable=True, optional=True,
                                           doc="after a branch: the swarm's direction, in its "
                                               "leader's frame of the reports of that step; "
                                               "null: none")),
                   MAX_SWARMS, "every swarm and its members"),
            ListOf("events", MapOf("event", _step(), Str("kind", 32, "branch, merge, ..."),
                                   _maybe_id("swarm", "swarm concerned"), Str("detail", 256)),
                   256, "events decided in this step"),
            TupleOf("thresholds", Int("th_b", 0, MAX_MEMBERS, "branch threshold"),
                    Int("th_i", 0, MAX_MEMBERS, "integrate threshold"), nullable=True,
                    doc="Method C: the (th_b, th_i) in force, the system policy's (with an "
                        "eq. 7 policy, the config's); null in A, B"),
        ),
        _schema(
            "clock", "step barrier: step t is open (sim -> all)",
            ListOf("alive", _robot("robot"), MAX_MEMBERS * 4, "robot ids alive in step t"),
            ListOf("reported", _robot("robot"), MAX_MEMBERS * 4,
                   "robots that published their report stamped t-1"),
            ListOf("swarms", Int("swarm", 0, MAX_ID), MAX_SWARMS,
                   "swarms whose agent published cmd and stats stamped t-1"),
            Bool("planned", "the system agent published its plan stamped t-1"),
            ListOf("faults", FreeMap("fault", 64), 64,
                   "live faults, each with the step it takes effect (runtime/bus/impairment.py)"),
            Bool("final", "the episode is over: every role exits"),
            MapOf("links",
                  ListOf("swarms", Int("swarm", 0, MAX_ID), MAX_SWARMS,
                         "swarm agents with a place, in row order after the system agent"),
                  ListOf("places", Int("place", -1, MAX_ID), MAX_SWARMS,
                         "each one's place: the robot it rides on, -1 the base station"),
                  Int("robots", 1, MAX_ID, "robots of the run (places 0..robots-1, then the base)"),
                  ListOf("loss", Float("p", 0.0, 1.0), MAX_LINKS,
                         "loss probability of a copy sent in step t, agent row by place column"),
                  nullable=True,
                  doc="the geometry radio's link state of step t (runtime/bus/impairment.py "
                      "LinkState); null without a geometry rule"),
        ),
        _schema("probe", "before step 0: the sim asks every role to answer (sim -> all)",
                Int("round", 1, MAX_STEP, "probe round; each role answers every round once")),
        _schema("ready", "a role's answer to a probe, sent on each of its sessions (role -> sim)",
                Str("role", 64, "e.g. robot/3"), Int("round", 1, MAX_STEP, "the probe's round"),
                ListOf("links", Str("link", 16, "body or radio"), 2,
                       "the links the answering session carries")),
        _schema("done", "a role finished step t (role -> sim)",
                Str("role", 64, "e.g. swarm-agent/0"),
                ListOf("swarms", Int("swarm", 0, MAX_ID), MAX_SWARMS,
                       "swarms whose cmd and stats this role published in step t")),
        _schema("frame", "what the telemetry shows of one step (sim -> telemetry)",
                Float("sim_time", 0.0, 1e9, "simulated time [s]"),
                ListOf("positions", Float("coord", -COORD, COORD), 2 * MAX_MEMBERS,
                       "robot positions, flattened x0, y0, x1, y1, ... [m] (world frame)"),
                ListOf("headings", Float("heading", -TAU, TAU), MAX_MEMBERS, "[rad]"),
                ListOf("swarm_ids", Int("swarm", -1, MAX_ID), MAX_MEMBERS, "-1: alone"),
                ListOf("leaders", Bool("leader"), MAX_MEMBERS, "leads its swarm"),
                ListOf("alive", Bool("alive"), MAX_MEMBERS, "robot works"),
                ListOf("explored", Int("cell", 0, 2**31 - 1), MAX_ARRAY,
                       "flat indices (row * cols + col) of cells explored since the last frame"),
                FreeMap("scalars", 64, "named scalars: exploration_rate, swarm_count, ...")),
        _schema("event", "a branch / merge / fault / failover event (sim -> telemetry)",
                Str("kind", 32,
                    "branch, merge, join, lost, dissolve, form, leader, failover, fault, ..."),
                _maybe_id("swarm", "swarm concerned"), Str("detail", 256)),
        _schema("role_stats", "a role's counters at exit (role -> sim)",
                Str("role", 64, "e.g. robot/3"),
                FreeMap("links", 64, "sent / delivered / dropped / lost per link class"),
                FreeMap("rejected", 64, "rejected messages: {role: {kind: count}}"),
                ListOf("late", TupleOf("copy", _step(), Str("key", 32, "key family")), 64,
                       "the first copies this role waited for in vain: step, key family",
                       optional=True, default=[])),
        _schema(
            "fault", "an operator's command: a radio fault, heal or show on admin/fault, a "
            "network fault to record on admin/net (operator -> sim; step: 0)",
            Str("id", 64, "request id, one chunk of [A-Za-z0-9_.-]: the sim answers on "
                "admin/ack/<nonce> and applies a repeated id only once"),
            Str("action", 32, "loss, delay, jitter, burst, partition, heal, show; on admin/net "
                "cut-radio, pause, ..."),
            FreeMap("args", 64, "arguments of the action (see runtime/bus/impairment.py)"),
        ),
        _schema(
            "fault_ack", "the sim's answer to one operator command (sim -> operator)",
            Str("id", 64, "the command's request id"),
            Str("action", 32, "the command's action"),
            Bool("accepted", "applied (show: answered); false: refused, nothing changed"),
            Int("from_step", -1, MAX_STEP, "first step the command acts on; -1: none"),
            Str("reason", 256, "why it was refused (empty when accepted)"),
            ListOf("rules", _RULE, MAX_RULES, "every impairment rule of the run after the "
                   "command, in order (config and live)"),
        ),
        _schema(
            "status", "a live run's state, published twice a second (sim -> operator)",
            Str("phase", 16, "starting (waiting for the roles), running, ended"),
            Int("steps", 0, MAX_STEP, "episode length"),
            Str("method", 16, "the run's [run] method: A, B, C or random"),
            Str("env", 256, "the environment"),
            Float("elapsed", 0.0, 1e9, "seconds since step 0 [s]"),
            Float("rate", 0.0, 1e9, "steps per second over the last few seconds"),
            Float("exploration_rate", 0.0, 1.0, "R(t) of eq. 9"),
            ListOf("swarms", MapOf("swarm", Int("swarm", 0, MAX_ID), _maybe_id("leader", "leader"),
                                   _members(), Int("agent", 0, MAX_ID, "serving pool agent")),
                   MAX_SWARMS, "every swarm of the plan in force"),
            ListOf("roles", MapOf("role", Str("role", 64, "robot/3, swarm-agent/1, system, "
                                              "telemetry"),
                                  Bool("alive", "its liveliness token is present"),
                                  Int("last_step", -1, MAX_STEP, "newest step whose message of "
                                      "it the sim applied (-1: none yet; telemetry: -1)")),
                   MAX_MEMBERS * 4, "every role of the run"),
            ListOf("rules", _RULE, MAX_RULES, "every impairment rule (config and live)"),
            Bool("exact", "the lockstep verdict so far: no step had a late message or a failed "
                 "robot outside an injected fault (result.json's lockstep)"),
            Int("degraded_steps", 0, MAX_STEP, "steps with such an issue so far"),
            Int("last_degraded", -1, MAX_STEP, "the newest such step (-1: none)"),
            ListOf("waiting", Str("role", 64), MAX_MEMBERS * 4,
                   "roles the open step still waits for"),
            Float("waiting_for", 0.0, 1e9, "seconds the open step has waited so far [s]"),
        ),
        _schema(
            "join", "a robot process asks the sim for an id (robot -> sim)",
            Str("nonce", 64, "unique per process; the answer comes on body/join/<nonce>"),
            _maybe_id("want", "the id asked for"),
        ),
        _schema(
            "join_ack", "the sim's answer to a join request (sim -> robot)",
            Str("nonce", 64, "the request's nonce"),
            _robot(doc="the id granted"),
        ),
    )
}
