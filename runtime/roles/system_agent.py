"""The system agent process (``swarmrt system-agent``): reports + swarm statistics -> plan,
every step, with the pure :class:`swarmrt.agents.roles.SystemAgentRole`."""

from __future__ import annotations

import logging
from pathlib import Path

from swarmrt.agents.roles import SystemAgentRole, initial_plan
from swarmrt.runtime.bus.node import Message, Node
from swarmrt.runtime.roles.base import load_run_config, lockstep
from swarmrt.runtime.roles.checks import content_check, pool_agent_token

log = logging.getLogger("swarmrt")


def run_system_agent(radio: str, run_id: str, config: Path) -> int:
    """The system agent process: reports + statistics -> plan, every step."""
    cfg = load_run_config(config)
    name = "system"
    node = Node(name, run_id, cfg, radio=radio)
    k = node.keys
    node.subscribe(k.all_reports(), "report", content_check("report", cfg))
    node.subscribe(k.all_swarm_stats(), "swarm_stats", content_check("swarm_stats", cfg))
    live: set[int] = set()
    pool = cfg.system.swarm_agents + 1

    def on_agent(key: str, alive: bool) -> None:
        index = pool_agent_token(node, key, alive, pool)
        if index is not None:
            (live.add if alive else live.discard)(index)

    node.watch_alive(node.bus, k.all_alive(), on_agent)
    token = node.bus.declare_alive(k.alive("system-agent"))
    role = SystemAgentRole(cfg)
    plan = initial_plan(cfg)

    def step(t: int, clock: Message) -> bool:
        nonlocal plan
        reports = {}
        for i in range(cfg.run.robots):
            msg = node.see(name, k.report(i))
            if msg is not None:
                reports[i] = msg
        if t > 0 and plan["step"] < 0:
            role.resume(t, reports, set(live))
            log.info("%s resumed at step %d from %d reports", name, t, len(reports))
        stats = {}
        for e in plan["swarms"]:
            msg = node.see(name, k.swarm_stats(e["swarm"]))
            if msg is not None:
                stats[e["swarm"]] = msg
        plan = role.step(t, reports, stats, set(live))
        node.publish(k.plan(), "plan", plan)
        node.publish(k.done(name), "done", {"step": t, "role": name, "swarms": []})
        return True

    return lockstep(node, token, step)


