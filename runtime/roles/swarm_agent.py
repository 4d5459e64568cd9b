"""A pool swarm agent process (``swarmrt swarm-agent``): serves the swarms the plan assigns
to it, each with a pure :class:`swarmrt.agents.roles.SwarmAgentRole`."""

from __future__ import annotations

import logging
from pathlib import Path

from swarmrt.agents.roles import SwarmAgentRole, initial_plan
from swarmrt.runtime.bus.node import Message, Node
from swarmrt.runtime.roles.base import load_run_config, lockstep
from swarmrt.runtime.roles.checks import content_check, pool_agent_token

log = logging.getLogger("swarmrt")

SUBSCRIBE_LEAD = 2
"""A report subscription declared in step t is counted on for copies stamped t + 2 on: the
copies of step t are in flight already, and the declaration reaches the router before this
agent's done(t), so before anyone hears clock(t + 1)."""


def run_swarm_agent(radio: str, run_id: str, config: Path, index: int) -> int:
    """A pool swarm agent: serves the swarms the plan assigns to it."""
    cfg = load_run_config(config)
    name = f"swarm-agent/{index}"
    node = Node(name, run_id, cfg, radio=radio)
    k = node.keys
    node.subscribe(k.plan(), "plan", content_check("plan", cfg))
    initial = initial_plan(cfg)
    reports = ReportSubscription(node, index, initial)
    node.watch_alive(node.bus, k.all_alive(), reports.on_alive)
    token = node.bus.declare_alive(k.alive(name))
    hosted: dict[int, SwarmAgentRole] = {}
    warm_up(cfg, initial)
    reports.update(0, bool(_serves(initial, index)))

    def step(t: int, clock: Message) -> bool:
        served = _serve(node, t, index, initial, hosted)
        reports.update(t, bool(served) or _assigned_soon(node, index))
        node.publish(k.done(name), "done", {"step": t, "role": name, "swarms": served})
        return True

    return lockstep(node, token, step)


class ReportSubscription:
    """Whether this agent hears the robots' reports, and from which stamp on.

    An agent that serves a swarm hears every report: a merge can bring any robot into its
    swarm, and its view of each robot must be the in-process one (the newest visible copy,
    which under loss can be old), so it refreshes every robot's view every step. An agent
    that serves none needs reports only when the plan may hand it a swarm: a branch, decided
    in the plan of a decision step d, whose new swarm it serves from d + 1 with the reports of
    d - depth .. d (a new swarm's view starts empty, in-process too); and a failover, when a
    serving agent's process is gone. So it hears them from SUBSCRIBE_LEAD steps before each
    such window until the plan of d is in (and after a failover until no swarm of the plan
    is left to a dead agent), and nothing otherwise: a standby costs the reports nothing
    between decisions. A copy that may have gone by before the subscription was in place is
    not waited for (:meth:`Node.heard_from`): it counts as lost, and the run says so."""

    def __init__(self, node: Node, index: int, initial: Message) -> None:
        self.node = node
        self.index = index
        self.initial = initial
        self.period = node.cfg.system.decision_period
        self.subscription = None
        self.dead: set[int] = set()
        """Pool agents whose token vanished while they served a swarm of the newest plan."""

    def wanted(self, t: int, serving: bool) -> bool:
        """Whether to hear reports after step t: serving, a failover pending, or a decision
        whose window of reports (d - depth .. d) starts within SUBSCRIBE_LEAD steps."""
        if serving or self.dead:
            return True
        depth = self.node.mail.depth
        d = (t + SUBSCRIBE_LEAD + depth) // self.period * self.period
        return d > 0 and d - depth - SUBSCRIBE_LEAD <= t < d + 1

    def update(self, t: int, serving: bool) -> None:
        """Subscribe or unsubscribe after step t."""
        self._settle_failover()
        self.set(self.wanted(t, serving))

    def set(self, on: bool) -> None:
        """Hear every report (from two steps on) or none."""
        if on == (self.subscription is not None):
            return
        node, k = self.node, self.node.keys
        if on:
            self.subscription = node.subscribe(k.all_reports(), "report",
                                               content_check("report", node.cfg))
            # before the first clock every copy is still to come (the process starts at
            # a step after a clock it hears once its subscriptions are in place)
            last = node.mail.last_clock
            since = 0 if last is None else max(node.t, last) + SUBSCRIBE_LEAD
            for i in range(node.cfg.run.robots):
                node.heard_from(k.report(i), since)
        else:
            self.subscription.close()
            self.subscription = None

    def on_alive(self, key: str, alive: bool) -> None:
        """A pool agent's token: when one that serves a swarm vanishes, hear the reports
        at once (a standby may be handed its swarm in the next plan)."""
        index = pool_agent_token(self.node, key, alive, self.node.cfg.system.swarm_agents + 1)
        if alive or index is None:
            return
        if index in {e.get("agent", 0) for e in self._newest_plan()["swarms"]}:
            self.dead.add(index)
            self.set(True)

    def _newest_plan(self) -> Message:
        plans = self.node.mail.store.get(self.node.keys.plan(), {})
        return plans[max(plans)] if plans else self.initial

    def _settle_failover(self) -> None:
        """A failover is over once the newest plan leaves no swarm to a dead agent."""
        if self.dead:
            agents = {e.get("agent", 0) for e in self._newest_plan()["swarms"]}
            self.dead &= agents


def warm_up(cfg, initial: Message) -> None:
    """Load (or compile) the swarm kernels now, on a throwaway agent, so that no step's
    timeout is spent on it."""
    for entry in initial["swarms"][:1]:
        SwarmAgentRole(entry["swarm"], cfg).step(0, entry, {})


def _serves(plan: Message, index: int) -> list[int]:
    return [e["swarm"] for e in plan["swarms"] if e.get("agent", 0) == index]


def _assigned_soon(node: Node, index: int) -> bool:
    """Whether a plan already received (not yet visible) hands this agent a swarm."""
    plans = node.mail.store.get(node.keys.plan(), {})
    return any(_serves(plan, index) for s, plan in plans.items() if s >= node.t - 1)


def _candidate_swarms(node: Node, hosted: dict, initial: Message) -> list[int]:
    sids = set(hosted) | {e["swarm"] for e in initial["swarms"]}
    for msg in node.mail.store.get(node.keys.plan(), {}).values():
        sids.update(e["swarm"] for e in msg["swarms"])
    return sorted(sids)


def _serve(node: Node, t: int, index: int, initial: Message,
           hosted: dict[int, SwarmAgentRole]) -> list[int]:
    """Step every swarm the plan (as seen by that swarm's agent) assigns to this agent."""
    k = node.keys
    served = []
    for sid in _candidate_swarms(node, hosted, initial):
        me = f"swarm-agent/{sid}"
        plan = node.see(me, k.plan(), count=False) or initial
        entry = next((e for e in plan["swarms"] if e["swarm"] == sid), None)
        if entry is None or entry.get("agent", 0) != index:
            hosted.pop(sid, None)
            continue
        node.count(me, k.plan())  # counted by the agent that serves the swarm, as in-process
        if sid not in hosted:
            log.info("%s serves swarm %d from step %d", node.name, sid, t)
        agent = hosted.setdefault(sid, SwarmAgentRole(sid, node.cfg))
        reports = {}
        for i in range(node.cfg.run.robots):
            msg = node.see(me, k.report(i))
            if msg is not None:
                reports[i] = msg
        cmd, stats = agent.step(t, entry, reports, plan.get("thresholds"))
        node.publish(k.swarm_cmd(sid), "swarm_cmd", cmd)
        node.publish(k.swarm_stats(sid), "swarm_stats", stats)
        served.append(sid)
    return served
