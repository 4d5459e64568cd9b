"""Content checks of incoming messages against the run, beyond their schema.

A message that passes its codec schema may still name a robot the run does not have, a swarm
other than its key's, or lists of mismatched lengths; any of these would index past the
receiver's arrays. The check returns the rejection as ``"kind: detail"`` (counted by the node),
or None. Liveliness tokens are read the same way (:func:`pool_agent_token`): their names are
parsed by :mod:`swarmrt.runtime.bus.keys`, and a bad one is counted, not converted by hand.
"""

from __future__ import annotations

from swarmrt.runtime.bus import fields
from swarmrt.runtime.bus.keys import BadKey, key_role
from swarmrt.runtime.bus.node import Check, Message, Node


def _robot_id_check(n: int):
    def check(key: str, msg: Message) -> str | None:
        rid = msg.get("robot")
        if rid is not None and not 0 <= rid < n:
            return f"sender: unknown robot id {rid} in {key}: the run has {n} robots"
        if rid is not None and key.split("/")[-2] != str(rid):
            return f"sender: robot {rid} in a message on {key}"
        return None
    return check


def _swarm_check(key: str, msg: Message) -> str | None:
    if str(msg["swarm"]) != key.split("/")[-2]:
        return f"sender: swarm {msg['swarm']} in a message on {key}"
    return None


class _RunLimits:
    """What a run has, for :func:`content_check`: its robots, pool, swarms and sectors."""

    def __init__(self, cfg) -> None:
        self.robots = cfg.run.robots
        self.pool = cfg.system.swarm_agents + 1
        # at most this many swarms exist at once (a branch or a new swarm needs fewer; the
        # first plan's one swarm of every robot exists whatever the pool): the sim's clock
        # carries a link row per swarm, sized for that many by the config check
        # (runtime/config.py)
        self.most_swarms = max(cfg.system.swarm_agents, 1)
        self.sectors = cfg.swarm.mobility_sectors

    def unknown(self, what: str, values, allow_none: bool = False) -> str | None:
        """The first id of ``values`` outside the run's robots (-1 allowed if ``allow_none``)."""
        lo = -1 if allow_none else 0
        bad = [v for v in values if not lo <= v < self.robots]
        return (f"sender: unknown robot id {bad[0]} in {what} (the run has {self.robots})"
                if bad else None)

    def obs(self, msg: Message) -> str | None:
        return self.unknown("the UWB fix", [msg["uwb"]["target"]] if msg["uwb"] else [])

    def cmd(self, msg: Message) -> str | None:
        return self.unknown("uwb_target", [msg["uwb_target"]], allow_none=True)

    def report(self, msg: Message) -> str | None:
        contact = [msg["contact"][0]] if msg["contact"] else []
        return self.unknown("leader", [msg["leader"]], True) or self.unknown("contact", contact)

    def swarm_cmd(self, msg: Message) -> str | None:
        problem = self.unknown("leader", [msg["leader"]], True) or \
            self.unknown("members", msg["members"]) or self.unknown("located", msg["located"])
        if problem is None and len(msg["positions"]) != 2 * len(msg["located"]):
            problem = (f"schema: {len(msg['positions'])} coordinates for "
                       f"{len(msg['located'])} located members")
        return problem

    def swarm_stats(self, msg: Message) -> str | None:
        m, sectors = len(msg["members"]), self.sectors
        problem = self.unknown("leader", [msg["leader"]], True) or \
            self.unknown("members", msg["members"])
        if problem is None and not len(msg["sectors"]) == len(msg["scores"]) == m:
            problem = f"schema: sectors and scores must have one entry per member ({m})"
        if problem is None and not len(msg["sector_scores"]) == len(msg["open"]) == sectors:
            problem = f"schema: sector_scores and open must have {sectors} entries"
        if problem is None and any(not -1 <= x < sectors for x in msg["sectors"]):
            problem = f"range: a sector outside [-1, {sectors})"
        return problem

    def plan(self, msg: Message) -> str | None:
        if len(msg["swarms"]) > self.most_swarms:
            return (f"range: a plan of {len(msg['swarms'])} swarms; the run has at most "
                    f"{self.most_swarms} ([system] swarm_agents)")
        sids = [e["swarm"] for e in msg["swarms"]]
        if len(set(sids)) != len(sids):
            return "schema: a swarm listed twice in the plan"
        placed: set[int] = set()
        for e in msg["swarms"]:
            problem = self.unknown("a plan's leader", [e["leader"]], True) or \
                self.unknown("a plan's members", e["members"])
            # the system agent keeps each leader among its swarm's members and each robot in
            # one swarm; a plan that breaks either would make robots follow no one, or two
            if problem is None and e["leader"] not in e["members"]:
                problem = f"schema: swarm {e['swarm']}'s leader {e['leader']} is not a member"
            if problem is None and not placed.isdisjoint(e["members"]):
                problem = (f"schema: robot {min(placed.intersection(e['members']))} in two "
                           f"swarms of the plan")
            placed.update(e["members"])
            if problem is None and not 0 <= e["agent"] < self.pool:
                problem = f"sender: unknown pool agent {e['agent']} (the pool has {self.pool})"
            if problem is not None:
                return problem
        return None


CHECKED_TYPES = ("obs", "cmd", "report", "swarm_cmd", "swarm_stats", "plan")
"""The message types :func:`content_check` knows (one method of ``_RunLimits`` each)."""


def content_check(msg_type: str, cfg) -> Check:
    """The check of a message's ids and lengths against the run (beyond its schema): ids
    of robots the run has, its swarm's own id on a swarm key, lists that belong together
    of equal length, no more swarms in a plan than ``[system] swarm_agents``. A message
    failing it would index past the receiver's arrays (or, a plan, overflow the clock)."""
    if msg_type not in CHECKED_TYPES:
        raise ValueError(f"no content check for {msg_type!r} (one of {', '.join(CHECKED_TYPES)})")
    limits = _RunLimits(cfg)
    ids = _robot_id_check(limits.robots)
    by_type = getattr(limits, msg_type)
    on_swarm_key = msg_type in ("swarm_cmd", "swarm_stats")

    def check(key: str, msg: Message) -> str | None:
        return ids(key, msg) or (_swarm_check(key, msg) if on_swarm_key else None) or \
            by_type(msg)

    return check


def role_token(node: Node, key: str, alive: bool,
               limits: dict[str, int]) -> tuple[str, int | None] | None:
    """(kind, id) of a liveliness token ``alive/<role>`` (id None for a role without one),
    or None for a token to ignore: one whose name is no role (``alive/swarm-agent/x``), or
    whose id is at or beyond its kind's entry of ``limits`` (a robot or pool agent the run
    does not have) is counted (``sender``) when it appears. A handler never meets an id it
    cannot use."""
    try:
        kind, number = key_role(node.keys, key, "alive")
    except BadKey as err:
        if alive:
            node.rejections.record(node.name, fields.Rejected("sender", str(err)), key)
        return None
    if number is not None and kind in limits and number >= limits[kind]:
        if alive:
            why = f"token of {kind}/{number}: the run has {limits[kind]} ({kind} 0..)"
            node.rejections.record(node.name, fields.Rejected("sender", why), key)
        return None
    return kind, number


def pool_agent_token(node: Node, key: str, alive: bool, pool: int) -> int | None:
    """The pool index of a liveliness token ``alive/swarm-agent/<k>`` of the run's pool, or
    None for any other token (:func:`role_token`; a bad one is counted)."""
    token = role_token(node, key, alive, {"swarm-agent": pool})
    return token[1] if token is not None and token[0] == "swarm-agent" else None
