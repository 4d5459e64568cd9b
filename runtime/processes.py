"""The role processes: ``swarmrt robot``, ``swarm-agent``, ``system-agent``, ``router``.

Each wraps a pure role of :mod:`agents.roles` in a :class:`runtime.node.Node`: per step it
waits for the sim's clock, builds the role's inputs from what is visible to it, and publishes
the role's outputs stamped with the step. (The sim, the telemetry bridge and the launcher live
in :mod:`runtime.sim_process`, :mod:`runtime.telemetry_process` and :mod:`runtime.launcher`.)
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from agents.roles import RobotRole, SwarmAgentRole, SystemAgentRole, belief, initial_plan
from runtime import codec
from runtime.node import Check, Message, Node, SimGone, load_run_config

log = logging.getLogger("swarmrt")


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


def content_check(msg_type: str, cfg) -> Check:
    """The check of a message's ids and lengths against the run (beyond its schema): ids
    of robots the run has, its swarm's own id on a swarm key, lists that belong together
    of equal length. A message failing it would index past the receiver's arrays."""
    n = cfg.run.robots
    pool = cfg.system.swarm_agents + 1
    sectors = cfg.swarm.mobility_sectors
    ids = _robot_id_check(n)

    def robots(what: str, values, allow_none: bool = False) -> str | None:
        lo = -1 if allow_none else 0
        bad = [v for v in values if not lo <= v < n]
        return f"sender: unknown robot id {bad[0]} in {what} (the run has {n})" if bad else None

    def check(key: str, msg: Message) -> str | None:
        problem = ids(key, msg)
        if problem is None and msg_type in ("swarm_cmd", "swarm_stats"):
            problem = _swarm_check(key, msg)
        if problem is not None:
            return problem
        if msg_type == "obs":
            return robots("the UWB fix", [msg["uwb"]["target"]] if msg["uwb"] else [])
        if msg_type == "cmd":
            return robots("uwb_target", [msg["uwb_target"]], allow_none=True)
        if msg_type == "report":
            contact = [msg["contact"][0]] if msg["contact"] else []
            return robots("leader", [msg["leader"]], True) or robots("contact", contact)
        if msg_type == "swarm_cmd":
            problem = robots("leader", [msg["leader"]], True) or \
                robots("members", msg["members"]) or robots("located", msg["located"])
            if problem is None and len(msg["positions"]) != 2 * len(msg["located"]):
                problem = (f"schema: {len(msg['positions'])} coordinates for "
                           f"{len(msg['located'])} located members")
            return problem
        if msg_type == "swarm_stats":
            m = len(msg["members"])
            problem = robots("leader", [msg["leader"]], True) or robots("members", msg["members"])
            if problem is None and not len(msg["sectors"]) == len(msg["scores"]) == m:
                problem = f"schema: sectors and scores must have one entry per member ({m})"
            if problem is None and len(msg["sector_scores"]) != sectors:
                problem = f"schema: sector_scores must have {sectors} entries"
            if problem is None and any(not -1 <= x < sectors for x in msg["sectors"]):
                problem = f"range: a sector outside [-1, {sectors})"
            return problem
        if msg_type == "plan":
            sids = [e["swarm"] for e in msg["swarms"]]
            if len(set(sids)) != len(sids):
                return "schema: a swarm listed twice in the plan"
            for e in msg["swarms"]:
                problem = robots("a plan's leader", [e["leader"]], True) or \
                    robots("a plan's members", e["members"])
                if problem is None and not 0 <= e["agent"] < pool:
                    problem = f"sender: unknown pool agent {e['agent']} (the pool has {pool})"
                if problem is not None:
                    return problem
        return None

    return check


# -- robot ------------------------------------------------------------------------------------


def join(node_endpoint: str, run_id: str, cfg, want: int | None) -> int:
    """Ask the sim for a robot id (retrying until it answers or the ready timeout ends)."""
    from runtime.bus import ZenohBus
    from runtime.keys import Keys

    keys = Keys(run_id)
    nonce = uuid.uuid4().hex[:16]
    bus = ZenohBus(node_endpoint)
    granted: list[int] = []

    def on_ack(key: str, payload: bytes) -> None:
        try:
            msg = codec.decode(payload, "join_ack")
        except codec.Rejected as err:
            log.warning("join: ignoring an answer on %s: %s", key, err)
            return
        if msg["nonce"] == nonce and msg["robot"] < cfg.run.robots:
            granted.append(msg["robot"])

    bus.subscribe(keys.join_ack(nonce), on_ack)
    deadline = time.monotonic() + cfg.runtime.ready_timeout
    try:
        while not granted:
            if time.monotonic() > deadline:
                raise SimGone(f"no answer from the sim to join requests within "
                              f"{cfg.runtime.ready_timeout:.0f} s")
            bus.publish(keys.join(), codec.encode("join", step=0, nonce=nonce,
                                                  want=-1 if want is None else want))
            time.sleep(0.2)
    finally:
        bus.close()
    return granted[0]


def run_robot(body: str, radio: str, run_id: str, config: Path, want: int | None) -> int:
    """The robot process: join, then obs + radio -> cmd + report every step."""
    cfg = load_run_config(config)
    rid = join(body, run_id, cfg, want)
    name = f"robot/{rid}"
    node = Node(name, run_id, cfg, body=body, radio=radio)
    k = node.keys
    node.subscribe(k.obs(rid), "obs", content_check("obs", cfg))
    node.subscribe(k.plan(), "plan", content_check("plan", cfg))
    node.subscribe(k.all_swarm_cmds(), "swarm_cmd", content_check("swarm_cmd", cfg))
    token = node.body_bus.declare_alive(k.alive(name))
    role = RobotRole(rid, cfg)
    initial = initial_plan(cfg)
    log.info("%s joined run %s", name, run_id)

    started = False

    def step(t: int, clock: Message) -> bool:
        nonlocal started
        if rid not in clock["alive"]:
            # restarted mid-run: the sim lists a rejoined robot from the step after its
            # token appears; until then, wait. Listed once and then not: it was failed.
            return not started
        started = True
        obs = _wait_body(node, k.obs(rid), t)
        if obs is None:
            return True
        plan = node.see(name, k.plan()) or initial
        swarm = belief(plan, rid)[0]
        swarm_cmd = node.see(name, k.swarm_cmd(swarm)) if swarm >= 0 else None
        cmd, report = role.step(t, obs, plan, swarm_cmd)
        node.publish(k.report(rid), "report", report)
        node.publish(k.cmd(rid), "cmd", cmd)
        return True

    return _lockstep(node, token, step)


def _lockstep(node: Node, token, step: Callable[[int, Message], bool]) -> int:
    """Call ``step(t, clock)`` for every step from the node's first clock to the final one
    (or until it returns False); then close. Exit code 3 when the sim is gone."""
    code = 0
    try:
        t = node.first_step()
        while True:
            clock = node.clock(t)
            t = clock["step"]
            if clock["final"] or not step(t, clock):
                break
            t += 1
    except SimGone as err:
        log.error("%s", err)
        code = 3
    token.close()
    node.close(send_stats=code == 0)
    return code


def _wait_body(node: Node, key: str, t: int) -> Message | None:
    if node.mail.wait(lambda: node.mail.has(key, t) or node.sim_gone,
                      node.cfg.runtime.step_timeout):
        return node.mail.get(key, t)
    node.links.add_key(key, "lost")
    return None


# -- swarm agent ------------------------------------------------------------------------------


def run_swarm_agent(radio: str, run_id: str, config: Path, index: int) -> int:
    """A pool swarm agent: serves the swarms the plan assigns to it."""
    cfg = load_run_config(config)
    name = f"swarm-agent/{index}"
    node = Node(name, run_id, cfg, radio=radio)
    k = node.keys
    node.subscribe(k.plan(), "plan", content_check("plan", cfg))
    node.subscribe(k.all_reports(), "report", content_check("report", cfg))
    token = node.bus.declare_alive(k.alive(name))
    initial = initial_plan(cfg)
    hosted: dict[int, SwarmAgentRole] = {}

    def step(t: int, clock: Message) -> bool:
        served = _serve(node, t, index, initial, hosted)
        node.publish(k.done(name), "done", {"step": t, "role": name, "swarms": served})
        return True

    return _lockstep(node, token, step)


def _candidate_swarms(node: Node, hosted: dict, initial: Message) -> list[int]:
    sids = set(hosted) | {e["swarm"] for e in initial["swarms"]}
    with node.mail.cond:  # the bus threads add plans meanwhile
        plans = list(node.mail.store.get(node.keys.plan(), {}).values())
    for msg in plans:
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
        cmd, stats = agent.step(t, entry, reports)
        node.publish(k.swarm_cmd(sid), "swarm_cmd", cmd)
        node.publish(k.swarm_stats(sid), "swarm_stats", stats)
        served.append(sid)
    return served


# -- system agent -----------------------------------------------------------------------------


def run_system_agent(radio: str, run_id: str, config: Path) -> int:
    """The system agent process: reports + statistics -> plan, every step."""
    cfg = load_run_config(config)
    name = "system"
    node = Node(name, run_id, cfg, radio=radio)
    k = node.keys
    node.subscribe(k.all_reports(), "report", content_check("report", cfg))
    node.subscribe(k.all_swarm_stats(), "swarm_stats", content_check("swarm_stats", cfg))
    live: set[int] = set()

    def on_agent(key: str, alive: bool) -> None:
        role = key.split("/alive/", 1)[-1]
        index = role.removeprefix("swarm-agent/")
        if role.startswith("swarm-agent/") and index.isdigit():
            (live.add if alive else live.discard)(int(index))

    node.bus.watch_alive(k.all_alive(), on_agent)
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

    return _lockstep(node, token, step)


# -- router -----------------------------------------------------------------------------------


ROUTER_GRACE = 2.0
"""Seconds a router with ``--exit-with-sim`` keeps routing after the sim's token vanished."""


def run_router_command(listen: str, exit_with_sim: str | None = None) -> int:
    """``swarmrt router``: a Zenoh router until SIGINT/SIGTERM, or (``exit_with_sim``: a run
    id) until the sim of that run has come and gone, so a compose run ends by itself."""
    from runtime.bus import Router, ZenohBus, run_router
    from runtime.keys import Keys

    if exit_with_sim is None:
        return run_router(listen)
    import signal
    import threading

    stop = threading.Event()
    seen: list[bool] = []

    def on_sim(_key: str, alive: bool) -> None:
        if alive:
            seen.append(True)
        elif seen:
            log.info("the sim of run %s is gone; the router stops in %.0f s", exit_with_sim,
                     ROUTER_GRACE)
            threading.Timer(ROUTER_GRACE, stop.set).start()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    proto, _, addr = listen.partition("/")
    host, _, port = addr.rpartition(":")
    local = f"{proto}/127.0.0.1:{port}" if host in ("0.0.0.0", "[::]", "") else listen
    with Router(listen):
        log.info("zenoh router listening on %s until the sim of run %s ends", listen,
                 exit_with_sim)
        watcher = ZenohBus(local)
        try:
            watcher.watch_alive(Keys(exit_with_sim).alive("sim"), on_sim)
            while not stop.wait(0.2):
                pass
        finally:
            watcher.close()
    return 0


# -- command line -----------------------------------------------------------------------------


def _setup_logging(role: str) -> None:
    logging.basicConfig(level=os.environ.get("SWARMRT_LOG", "INFO"),
                        format=f"%(asctime)s {role} %(levelname)s %(message)s", stream=sys.stderr)


def _env(name: str) -> str | None:
    return os.environ.get(name) or None


def _connect_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", default=_env("SWARMRT_CONNECT"),
                   help="router endpoint of both links, e.g. tcp/127.0.0.1:7447 "
                        "(env SWARMRT_CONNECT)")
    p.add_argument("--body", default=_env("SWARMRT_BODY"),
                   help="router endpoint of the body link (default: --connect; env SWARMRT_BODY)")
    p.add_argument("--radio", default=_env("SWARMRT_RADIO"),
                   help="router endpoint of the radio link (default: --connect; "
                        "env SWARMRT_RADIO)")
    p.add_argument("--run-id", default=_env("SWARMRT_RUN_ID") or "swarm",
                   help="run id: the key prefix swarmrt/<run-id> (env SWARMRT_RUN_ID)")
    p.add_argument("--config", type=Path, default=_env("SWARMRT_CONFIG"),
                   help="run config: the launcher's config.json or a TOML file "
                        "(env SWARMRT_CONFIG)")


def endpoints(a: argparse.Namespace) -> tuple[str, str]:
    """(body, radio) endpoints from the options; errors name what is missing."""
    body = a.body or a.connect
    radio = a.radio or a.connect
    if not body or not radio:
        raise ValueError("no router endpoint: pass --connect (or --body and --radio), or set "
                         "SWARMRT_CONNECT")
    if a.config is None:
        raise ValueError("no run config: pass --config FILE or set SWARMRT_CONFIG")
    return body, radio


def add_commands(sub, add_run_options) -> None:
    """Register the runtime's subcommands on the ``swarmrt`` parser."""
    p = sub.add_parser("robot", help="one robot process")
    _connect_options(p)
    p.add_argument("--id", type=int, help="robot id to ask for (default: any free one)")
    p.set_defaults(func=lambda a: _role(
        "robot", lambda: run_robot(*endpoints(a), a.run_id, a.config, a.id)))

    p = sub.add_parser("swarm-agent", help="one swarm agent of the pool")
    _connect_options(p)
    p.add_argument("--index", type=int, required=True, help="pool index (0, 1, ...)")
    p.set_defaults(func=lambda a: _role(
        f"swarm-agent/{a.index}", lambda: run_swarm_agent(endpoints(a)[1], a.run_id, a.config,
                                                          a.index)))

    p = sub.add_parser("system-agent", help="the system agent")
    _connect_options(p)
    p.set_defaults(func=lambda a: _role(
        "system-agent", lambda: run_system_agent(endpoints(a)[1], a.run_id, a.config)))

    p = sub.add_parser("router", help="a Zenoh router")
    p.add_argument("--listen", default="tcp/127.0.0.1:7447")
    p.add_argument("--exit-with-sim", action="store_true",
                   help="exit once the sim of --run-id has come and gone (compose)")
    p.add_argument("--run-id", default=_env("SWARMRT_RUN_ID") or "swarm",
                   help="run id for --exit-with-sim (env SWARMRT_RUN_ID)")
    p.set_defaults(func=lambda a: _role("router", lambda: run_router_command(
        a.listen, a.run_id if a.exit_with_sim else None)))

    from runtime.launcher import add_launcher_commands
    from runtime.sim_process import add_sim_command
    from runtime.telemetry_process import add_telemetry_command

    add_sim_command(sub, _connect_options)
    add_telemetry_command(sub)
    add_launcher_commands(sub, add_run_options)


def _role(name: str, body) -> int:
    """Run a role's main and end the process right after it.

    Zenoh's native threads can keep an interpreter from finishing its shutdown even after
    the session is closed; a role has flushed and closed everything it owns by then, so it
    leaves with ``os._exit``.
    """
    _setup_logging(name)
    code = 1
    try:
        code = int(body() or 0)
    except (ValueError, OSError, TimeoutError, SimGone) as err:
        log.error("%s: %s", name, err)
    finally:
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code
