"""The robot process (``swarmrt robot``): join, then obs + radio -> cmd + report every step.

It wraps the pure :class:`swarmrt.agents.roles.RobotRole` in a
:class:`swarmrt.runtime.bus.node.Node`: per step it waits for the sim's clock, builds the role's
inputs from what is visible to it, and publishes the role's outputs stamped with the step.
"""

from __future__ import annotations

import logging
import time
import uuid
from pathlib import Path

from swarmrt.agents.roles import RobotRole, belief, initial_plan
from swarmrt.runtime.bus import codec, fields
from swarmrt.runtime.bus.node import Message, Node, SimGone
from swarmrt.runtime.roles.base import load_run_config, lockstep, wait_body
from swarmrt.runtime.roles.checks import content_check

log = logging.getLogger("swarmrt")


def join(node_endpoint: str, run_id: str, cfg, want: int | None, insist: bool = False) -> int:
    """Ask the sim for a robot id (retrying until it answers or the ready timeout ends);
    ``insist``: only ``want`` will do (its certificate is that robot's)."""
    from swarmrt.runtime.bus.keys import Keys
    from swarmrt.runtime.bus.transport import ZenohBus

    keys = Keys(run_id)
    nonce = uuid.uuid4().hex[:16]
    bus = ZenohBus(node_endpoint, connect_timeout=cfg.runtime.ready_timeout)
    granted: list[int] = []

    def on_ack(key: str, payload: bytes) -> None:
        try:
            msg = codec.decode(payload, "join_ack")
        except fields.Rejected as err:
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
    if insist and granted[0] != want:
        raise ValueError(f"the sim gave robot id {granted[0]}, but this process's certificate "
                         f"is robot/{want}'s: another process holds robot {want} (or asked "
                         "for it first)")
    return granted[0]


def certified_id(endpoint: str, want: int | None) -> int | None:
    """Secure mode: the robot id of this process's certificate (``--id``, if given, must
    agree); None on a plain endpoint."""
    from swarmrt.runtime.bus.security import endpoint_tls

    tls = endpoint_tls([endpoint], None)
    if tls is None:
        return None
    who = tls.identity()
    if who.kind != "robot" or (want is not None and want != who.number):
        raise ValueError(f"this process runs as robot {'any' if want is None else want}, but "
                         f"its certificate {tls.cert} is {who.name!r}'s")
    return who.number


def run_robot(body: str, radio: str, run_id: str, config: Path, want: int | None) -> int:
    """The robot process: join, then obs + radio -> cmd + report every step."""
    cfg = load_run_config(config)
    certified = certified_id(body, want)
    rid = join(body, run_id, cfg, want if certified is None else certified,
               insist=certified is not None)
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
        obs = wait_body(node, k.obs(rid), t)
        if obs is None:
            return True
        plan = node.see(name, k.plan()) or initial
        swarm = belief(plan, rid)[0]
        swarm_cmd = node.see(name, k.swarm_cmd(swarm)) if swarm >= 0 else None
        cmd, report = role.step(t, obs, plan, swarm_cmd)
        node.publish(k.report(rid), "report", report)
        node.publish(k.cmd(rid), "cmd", cmd)
        return True

    return lockstep(node, token, step)

