"""Every key expression of the bus, declared in one place (docs/design.md §3).

All keys of a run live under ``swarmrt/<run_id>/``. Below that prefix:

=========================================  ===========  =====================================
key (relative to ``swarmrt/<run_id>/``)    link class   direction
=========================================  ===========  =====================================
``body/<robot>/obs``                       body         sim -> robot (sensors, stamped t)
``body/<robot>/cmd``                       body         robot -> sim (actuators, stamped t)
``body/join``                              body         robot process -> sim: "give me an id"
``body/join/<nonce>``                      body         sim -> that robot process: the id
``sim/clock``                              control      sim -> all: step barrier, "step t open"
``sim/probe``                              control      sim -> all, before step 0: "are you there?"
``ctl/ready/<role>``                       control      each role -> sim: the answer to a probe
``ctl/done/<role>``                        control      each role -> sim: "finished step t"
``ctl/stats/<role>``                       control      each role -> sim: counters at exit
``alive/<role>``                           control      liveliness token of each process
``radio/robot/<robot>/report``             radio        robot -> swarm agent, system agent
``radio/swarm/<swarm>/cmd``                radio        swarm agent -> its members
``radio/swarm/<swarm>/stats``              radio        swarm agent -> system agent
``radio/system/plan``                      radio        system agent -> all
``telemetry/<topic>``                      telemetry    any role -> telemetry bridge
``admin/<topic>``                          admin        operator (``swarmrt fault``) -> sim
``admin/ack/<nonce>``                      admin        sim -> operator: the answer to one command
``admin/status``                           admin        sim -> operator, launcher: the run's state
=========================================  ===========  =====================================

Joining is plain pub/sub (so it works on every :class:`swarmrt.runtime.bus.transport.Bus`): a robot
process subscribes to ``body/join/<nonce>`` with a nonce of its own, then publishes a ``join``
message on ``body/join`` (repeating it until answered, since the sim may not be subscribed yet); the
sim answers once per nonce with a ``join_ack`` carrying the robot id. Operator commands work the
same way: ``swarmrt fault`` subscribes to ``admin/ack/<nonce>`` (its request id), then publishes
its ``fault`` (carrying ``id``) on ``admin/fault`` until the sim answers there with a
``fault_ack``; the sim applies each id once and answers every repeat with the same
``fault_ack``.

``<robot>`` and ``<swarm>`` are non-negative integers; ``<nonce>`` is one chunk of
``[A-Za-z0-9_.-]``; ``<role>`` and ``<topic>`` are one or more such chunks separated by ``/``
(e.g. ``robot/3``, ``swarm-agent/1``, ``sim``). The ``<topic>`` of ``admin`` is one of
:data:`ADMIN_COMMANDS` (``fault``, ``net``): a closed set, so that the operator's right to
publish commands does not extend to ``admin/ack/...`` and ``admin/status``, the sim's.

:data:`ROUTES` declares, for every key family, who publishes it, who subscribes to it, which
message type it carries, its link class and, for ``telemetry`` and ``admin``, the topics in use;
docs (every key name docs/protocol.md quotes: :mod:`swarmrt.runtime.bus.protocol_doc`), the
launcher and docker-compose are checked against it. Wildcards follow Zenoh: ``*`` is exactly
one chunk, ``**`` is any number of chunks (:func:`key_matches`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

PREFIX = "swarmrt"
LINK_CLASSES = ("body", "radio", "control", "telemetry", "admin")
ROLES = ("sim", "robot", "swarm-agent", "system-agent", "telemetry", "operator")

_CHUNK = r"[A-Za-z0-9_.-]+"
_RUN_RE = re.compile(rf"^{_CHUNK}$")
_NAME_RE = re.compile(rf"^{_CHUNK}(?:/{_CHUNK})*$")
_INT_RE = re.compile(r"^(?:0|[1-9][0-9]{0,8})$")
ADMIN_COMMANDS = ("fault", "net")
"""The operator's command keys ``admin/<topic>``: radio faults and show; network faults to
record as events."""


@dataclass(frozen=True)
class Route:
    """One key family: its shape, its publishers and subscribers, its payload and link class."""

    family: str
    pattern: str
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    message: str | None
    link: str
    doc: str
    topics: tuple[str, ...] = ()
    """The names ``<topic>`` takes in this family: the only ones a role publishes or reads (a
    key with any other topic is well formed, and nobody subscribes to it)."""


_AGENTS = ("robot", "swarm-agent", "system-agent")
_PROCESSES = ROLES[:-1]
"""Every role that runs as a process of the run (all but the operator's tools)."""

ROUTES: dict[str, Route] = {
    r.family: r
    for r in (
        Route("obs", "body/<robot>/obs", ("sim",), ("robot",), "obs", "body",
              "sensor readings of one robot for step t"),
        Route("cmd", "body/<robot>/cmd", ("robot",), ("sim",), "cmd", "body",
              "motion command of one robot for step t"),
        Route("join", "body/join", ("robot",), ("sim",), "join", "body",
              "a robot process asks for an id"),
        Route("join_ack", "body/join/<nonce>", ("sim",), ("robot",), "join_ack", "body",
              "the sim's answer to one join request"),
        Route("clock", "sim/clock", ("sim",), (*_AGENTS, "telemetry"), "clock", "control",
              "step barrier: step t is open"),
        Route("probe", "sim/probe", ("sim",), (*_AGENTS, "telemetry"), "probe", "control",
              "before step 0: proves the routes of every role both ways (two rounds)"),
        Route("ready", "ctl/ready/<role>", (*_AGENTS, "telemetry"), ("sim",), "ready",
              "control", "a role's answer to a probe, on each of its sessions"),
        Route("done", "ctl/done/<role>", ("swarm-agent", "system-agent"), ("sim",), "done",
              "control", "an agent has published everything for step t (robots send none: "
              "their cmd is their done)"),
        Route("role_stats", "ctl/stats/<role>", _AGENTS, ("sim",), "role_stats", "control",
              "a role's link and rejection counters, sent once at exit"),
        Route("alive", "alive/<role>", _PROCESSES, _PROCESSES, None, "control",
              "liveliness token (no payload); vanishes when the process dies; every process "
              "watches alive/sim, the sim and the system agent every token"),
        Route("report", "radio/robot/<robot>/report", ("robot",),
              ("swarm-agent", "system-agent"), "report", "radio",
              "a robot's state as broadcast over its radio"),
        Route("swarm_cmd", "radio/swarm/<swarm>/cmd", ("swarm-agent",), ("robot",),
              "swarm_cmd", "radio", "leader heading and member positions of one swarm"),
        Route("swarm_stats", "radio/swarm/<swarm>/stats", ("swarm-agent",), ("system-agent",),
              "swarm_stats", "radio", "one swarm's statistics for the system agent"),
        Route("plan", "radio/system/plan", ("system-agent",), ("robot", "swarm-agent", "sim"),
              "plan", "radio", "swarm memberships and branch/merge events"),
        Route("telemetry", "telemetry/<topic>", ("sim",), ("telemetry",), "frame", "telemetry",
              "telemetry/frame (a 'frame' per step) and telemetry/event (an 'event' each)",
              topics=("frame", "event")),
        Route("admin", "admin/<topic>", ("operator",), ("sim",), "fault", "admin",
              "admin/fault: radio fault commands and show; admin/net: network faults to record",
              topics=ADMIN_COMMANDS),
        Route("fault_ack", "admin/ack/<nonce>", ("sim",), ("operator",), "fault_ack", "admin",
              "the sim's answer to the operator command whose id is <nonce>"),
        Route("status", "admin/status", ("sim",), ("operator",), "status", "admin",
              "the run's state, twice a second (swarmrt status, the launcher's progress line)"),
    )
}


class BadKey(ValueError):
    """A key that is not part of the swarmrt schema (unknown family or malformed id)."""


def _check_name(what: str, value: str) -> str:
    if not isinstance(value, str) or not _NAME_RE.match(value):
        raise BadKey(
            f"bad {what} {value!r}: use chunks of letters, digits, '_', '.', '-' joined by '/'"
        )
    return value


def _check_id(what: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 10**9:
        raise BadKey(f"bad {what} id {value!r}: must be an integer in [0, 1e9)")
    return value


class Keys:
    """Key expressions of one run, all under ``swarmrt/<run_id>/``."""

    def __init__(self, run_id: str) -> None:
        if not isinstance(run_id, str) or not _RUN_RE.match(run_id):
            raise BadKey(f"bad run id {run_id!r}: one chunk of letters, digits, '_', '.', '-'")
        self.run_id = run_id
        self.prefix = f"{PREFIX}/{run_id}"

    def _k(self, rel: str) -> str:
        return f"{self.prefix}/{rel}"

    def obs(self, robot: int) -> str:
        """Sensor readings of ``robot`` (sim -> robot)."""
        return self._k(f"body/{_check_id('robot', robot)}/obs")

    def cmd(self, robot: int) -> str:
        """Motion command of ``robot`` (robot -> sim)."""
        return self._k(f"body/{_check_id('robot', robot)}/cmd")

    def join(self) -> str:
        """Join requests of robot processes (robot -> sim)."""
        return self._k("body/join")

    def join_ack(self, nonce: str) -> str:
        """The sim's answer to the join request carrying ``nonce``."""
        if not isinstance(nonce, str) or not _RUN_RE.match(nonce):
            raise BadKey(f"bad nonce {nonce!r}: one chunk of letters, digits, '_', '.', '-'")
        return self._k(f"body/join/{nonce}")

    def clock(self) -> str:
        """The step barrier message (sim -> all)."""
        return self._k("sim/clock")

    def probe(self) -> str:
        """The sim's start-up probe (sim -> all)."""
        return self._k("sim/probe")

    def ready(self, role: str) -> str:
        """``role``'s answer to a probe (role -> sim)."""
        return self._k(f"ctl/ready/{_check_name('role', role)}")

    def all_ready(self) -> str:
        """Wildcard over every role's answer to a probe."""
        return self._k("ctl/ready/**")

    def done(self, role: str) -> str:
        """``role`` has finished step t (role -> sim)."""
        return self._k(f"ctl/done/{_check_name('role', role)}")

    def role_stats(self, role: str) -> str:
        """``role``'s counters at exit (role -> sim)."""
        return self._k(f"ctl/stats/{_check_name('role', role)}")

    def all_role_stats(self) -> str:
        """Every role's exit counters."""
        return self._k("ctl/stats/**")

    def alive(self, role: str) -> str:
        """Liveliness token of ``role``."""
        return self._k(f"alive/{_check_name('role', role)}")

    def report(self, robot: int) -> str:
        """Radio report of ``robot`` (robot -> agents)."""
        return self._k(f"radio/robot/{_check_id('robot', robot)}/report")

    def swarm_cmd(self, swarm: int) -> str:
        """Command of the agent of ``swarm`` to its members."""
        return self._k(f"radio/swarm/{_check_id('swarm', swarm)}/cmd")

    def swarm_stats(self, swarm: int) -> str:
        """Statistics of ``swarm`` (swarm agent -> system agent)."""
        return self._k(f"radio/swarm/{_check_id('swarm', swarm)}/stats")

    def plan(self) -> str:
        """The system agent's plan (system agent -> all)."""
        return self._k("radio/system/plan")

    def telemetry(self, topic: str) -> str:
        """Telemetry topic ``topic``."""
        return self._k(f"telemetry/{_check_name('topic', topic)}")

    def admin(self, command: str) -> str:
        """The operator's command key ``admin/<topic>`` (``fault``: radio faults and show;
        ``net``: network faults to record)."""
        if command not in ADMIN_COMMANDS:
            raise BadKey(f"bad admin command {command!r}: one of {', '.join(ADMIN_COMMANDS)}")
        return self._k(f"admin/{command}")

    def fault_ack(self, request: str) -> str:
        """The sim's answer to the operator command with id ``request``."""
        if not isinstance(request, str) or not _RUN_RE.match(request):
            raise BadKey(f"bad request id {request!r}: one chunk of letters, digits, '_', '.', "
                         "'-'")
        return self._k(f"admin/ack/{request}")

    def status(self) -> str:
        """The run's state, published by the sim (swarmrt status, progress)."""
        return self._k("admin/status")

    def all_obs(self) -> str:
        """Wildcard over every robot's obs."""
        return self._k("body/*/obs")

    def all_cmds(self) -> str:
        """Wildcard over every robot's cmd."""
        return self._k("body/*/cmd")

    def all_join_acks(self) -> str:
        """Wildcard over every join answer."""
        return self._k("body/join/*")

    def all_reports(self) -> str:
        """Wildcard over every robot's radio report."""
        return self._k("radio/robot/*/report")

    def all_swarm_cmds(self) -> str:
        """Wildcard over every swarm's command."""
        return self._k("radio/swarm/*/cmd")

    def all_swarm_stats(self) -> str:
        """Wildcard over every swarm's statistics."""
        return self._k("radio/swarm/*/stats")

    def all_radio(self) -> str:
        """Wildcard over every radio key."""
        return self._k("radio/**")

    def all_done(self) -> str:
        """Wildcard over every role's done message."""
        return self._k("ctl/done/**")

    def all_alive(self) -> str:
        """Wildcard over every liveliness token."""
        return self._k("alive/**")

    def all_telemetry(self) -> str:
        """Wildcard over every telemetry topic."""
        return self._k("telemetry/**")

    def all_admin(self) -> str:
        """Wildcard over every admin key (commands, their answers, the status)."""
        return self._k("admin/**")

    def everything(self) -> str:
        """Wildcard over every key of the run."""
        return self._k("**")

    def parse(self, key: str) -> tuple[str, int | str | None]:
        """Like :func:`parse`, and also checks that ``key`` belongs to this run."""
        if split_run(key)[0] != self.run_id:
            raise BadKey(f"key {key!r} belongs to another run (this run is {self.run_id!r})")
        return parse(key)


def split_run(key: str) -> tuple[str, str]:
    """Split ``swarmrt/<run>/<rest>`` into ``(run, rest)``; reject anything else."""
    parts = key.split("/", 2) if isinstance(key, str) else []
    if len(parts) < 3 or parts[0] != PREFIX or not _RUN_RE.match(parts[1]) or not parts[2]:
        raise BadKey(f"key {key!r} is not a swarmrt key: expected '{PREFIX}/<run>/...'")
    return parts[1], parts[2]


def relative(key: str) -> str:
    """The part of ``key`` below ``swarmrt/<run>/`` (the run-independent name of a key)."""
    return split_run(key)[1]


def _int(key: str, text: str, what: str) -> int:
    if not _INT_RE.match(text):
        raise BadKey(f"malformed {what} id {text!r} in {key!r}: expected a non-negative integer")
    return int(text)


def _rest(key: str, chunks: list[str], what: str) -> str:
    name = "/".join(chunks)
    if not chunks or not _NAME_RE.match(name):
        raise BadKey(f"malformed {what} {name!r} in {key!r}")
    return name


@lru_cache(maxsize=65536)
def parse(key: str) -> tuple[str, int | str | None]:
    """Return ``(family, id)`` of a concrete key, e.g. ``("report", 3)`` or ``("plan", None)``.

    ``family`` is a key of :data:`ROUTES`; ``id`` is the robot/swarm number, the role, nonce
    or topic string, or None. Raises :class:`BadKey` naming the problem for anything else.
    """
    c = relative(key).split("/")
    n, head = len(c), c[0]
    if head == "body":
        if c == ["body", "join"]:
            return "join", None
        if n == 3 and c[1] == "join":
            return "join_ack", _rest(key, c[2:], "nonce")
        if n == 3 and c[2] in ("obs", "cmd"):
            return c[2], _int(key, c[1], "robot")
    elif head == "sim" and c == ["sim", "clock"]:
        return "clock", None
    elif head == "sim" and c == ["sim", "probe"]:
        return "probe", None
    elif head == "ctl" and n >= 3 and c[1] == "ready":
        return "ready", _rest(key, c[2:], "role")
    elif head == "ctl" and n >= 3 and c[1] == "done":
        return "done", _rest(key, c[2:], "role")
    elif head == "ctl" and n >= 3 and c[1] == "stats":
        return "role_stats", _rest(key, c[2:], "role")
    elif head == "alive" and n >= 2:
        return "alive", _rest(key, c[1:], "role")
    elif head == "radio":
        if n == 4 and c[1] == "robot" and c[3] == "report":
            return "report", _int(key, c[2], "robot")
        if n == 4 and c[1] == "swarm" and c[3] in ("cmd", "stats"):
            return ("swarm_cmd" if c[3] == "cmd" else "swarm_stats"), _int(key, c[2], "swarm")
        if c == ["radio", "system", "plan"]:
            return "plan", None
    elif head == "admin" and c == ["admin", "status"]:
        return "status", None
    elif head == "admin" and n == 3 and c[1] == "ack":
        return "fault_ack", _rest(key, c[2:], "request id")
    elif head == "admin" and n == 2 and c[1] in ADMIN_COMMANDS:
        return "admin", c[1]
    elif head == "telemetry" and n >= 2:
        return head, _rest(key, c[1:], "topic")
    known = ", ".join(r.pattern for r in ROUTES.values())
    raise BadKey(f"unknown key {key!r}: known keys (below swarmrt/<run>/) are {known}")


_ROLE_RE = re.compile(r"^(robot|swarm-agent)/(0|[1-9][0-9]{0,8})$")
SINGLE_ROLES = ("sim", "system", "system-agent", "telemetry", "operator")
"""Role and token names without an id: ``system`` is the system agent's role name,
``system-agent`` its token's."""


def parse_role(name: str) -> tuple[str, int | None]:
    """Split a role or token name, as in ``ctl/<...>/<role>`` and ``alive/<role>``:
    ``robot/3`` -> ``("robot", 3)``, ``swarm-agent/1`` -> ``("swarm-agent", 1)``, a name
    without an id (:data:`SINGLE_ROLES`) -> ``(name, None)``. Raises :class:`BadKey` for
    anything else (``robot/x``, ``robot/²``, ``robot/007``, ``nobody``), so a handler never
    meets an id it cannot convert."""
    if isinstance(name, str) and name in SINGLE_ROLES:
        return name, None
    m = _ROLE_RE.match(name) if isinstance(name, str) else None
    if m is None:
        raise BadKey(f"bad role {name!r}: one of {', '.join(SINGLE_ROLES)}, robot/<id> or "
                     "swarm-agent/<k>")
    return m.group(1), int(m.group(2))


def key_role(keys: Keys, key: str, family: str) -> tuple[str, int | None]:
    """The role named by a concrete key of ``family`` (``alive``, ``ready``, ``done``,
    ``role_stats``) of this run, split by :func:`parse_role`; :class:`BadKey` when the key
    is of another family or run, or its role is malformed."""
    got, name = keys.parse(key)
    if got != family:
        raise BadKey(f"key {key!r} is a {got!r} key, not {family!r}")
    return parse_role(name)


def link_class(key: str) -> str:
    """The link class of a concrete key: "body", "radio", "control", "telemetry" or "admin"."""
    return ROUTES[parse(key)[0]].link


def radio_endpoint(key: str) -> str:
    """The radio endpoint that publishes a radio key: ``robot/<id>``, ``swarm-agent/<id>`` or
    ``system`` (the names used by :mod:`swarmrt.runtime.bus.impairment`)."""
    family, ident = parse(key)
    if family == "report":
        return f"robot/{ident}"
    if family in ("swarm_cmd", "swarm_stats"):
        return f"swarm-agent/{ident}"
    if family == "plan":
        return "system"
    raise BadKey(f"key {key!r} is not a radio key (family {family!r})")


def check_expr(expr: str) -> list[str]:
    """Split a key expression into chunks; ``*`` and ``**`` are the only wildcards allowed."""
    chunks = expr.split("/") if isinstance(expr, str) else [""]
    for chunk in chunks:
        if not chunk or (("*" in chunk or "$" in chunk) and chunk not in ("*", "**")):
            raise BadKey(f"bad key expression {expr!r}: empty chunk or partial wildcard")
    return chunks


def is_id(text: str) -> bool:
    """Whether ``text`` is an id as keys and endpoint names spell it (digits, no leading zero)."""
    return _INT_RE.match(text) is not None


def matches_a_radio_key(expr: str, robots: int | None = None) -> bool:
    """Whether key expression ``expr`` (below ``swarmrt/<run>/``) matches at least one radio key
    (with ``robots``, of a run of that many robots: robot ids 0 .. robots - 1).

    A wildcard matches an id whatever its value, so trying id 0 and every id ``expr`` spells
    out tries every way it can match."""
    ids = {"0", *(chunk for chunk in check_expr(expr) if is_id(chunk))}
    return any(key_matches(expr, re.sub(r"<[a-z]+>", ident, route.pattern))
               for route in ROUTES.values() if route.link == "radio" for ident in ids
               if robots is None or "<robot>" not in route.pattern or int(ident) < robots)


@lru_cache(maxsize=65536)
def key_matches(expr: str, key: str) -> bool:
    """Whether concrete ``key`` matches key expression ``expr`` (Zenoh semantics).

    ``*`` matches exactly one chunk, ``**`` matches zero or more chunks.
    """
    pat, ks = check_expr(expr), key.split("/")
    # reach[j]: the first i pattern chunks can match the first j key chunks.
    reach = [True] + [False] * len(ks)
    for p in pat:
        if p == "**":
            for j in range(1, len(ks) + 1):
                reach[j] = reach[j] or reach[j - 1]
        else:
            for j in range(len(ks), 0, -1):
                reach[j] = reach[j - 1] and (p == "*" or p == ks[j - 1])
            reach[0] = False
    return reach[-1]
