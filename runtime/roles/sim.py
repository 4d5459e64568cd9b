"""``swarmrt sim``: the simulator process, owner of the physical world and of the clock.

Per step t it publishes every alive robot's observation and clock(t), then waits for each
alive robot's command and for the plan and the swarm agents' ``done`` of step t, applies the
commands, and records the step. Robots join by asking for an id; a robot whose process dies
(its liveliness token vanishes) is marked failed and stays where it is; a restarted robot
process may claim a failed id back (:mod:`.robot_ids`). The outputs are written at the end,
and a checkpoint of them every ``checkpoint_every`` steps, so a killed run leaves partial
results.

The operator's commands (``swarmrt fault``) go to its desk (:mod:`.operator_desk`). Twice a
second the sim publishes the run's ``status`` on ``admin/status`` (step, rate, R, swarms,
roles and their last steps, rules, the lockstep's verdict so far, what the open step waits
for), and every ``progress_every`` seconds it logs a progress line, so a compose run's log
shows where it is.

Everything runs on the sim's own thread, as every role's handlers do (Node.pump): the status
is built and published there too, between steps and inside every wait (the sim's waits are
cut into slices of at most ``STATUS_EVERY``), so a step that waits for a stuck role still
shows, with the roles it waits for and for how long, and no state is shared with a thread.
"""

from __future__ import annotations

import json
import logging
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from swarmrt.agents.roles import initial_plan, plan_beliefs
from swarmrt.runtime.bus import codec, fields
from swarmrt.runtime.bus.impairment import EVENTS, LinkStats, geometry_link_state
from swarmrt.runtime.bus.keys import LINK_CLASSES, BadKey, key_role
from swarmrt.runtime.bus.node import Message, Node, stamp_problem
from swarmrt.runtime.episode.inproc import obs_message
from swarmrt.runtime.episode.record import EpisodeRecord
from swarmrt.runtime.files import write_atomic
from swarmrt.runtime.progress import Progress
from swarmrt.runtime.roles.checks import content_check, role_token
from swarmrt.runtime.roles.operator_desk import OperatorDesk
from swarmrt.runtime.roles.robot_ids import RobotIds
from swarmrt.runtime.roles.status import STATUS_EVERY, LockstepBoard, progress_figures
from swarmrt.sim.maps import resolve_env
from swarmrt.sim.world import IDLE, World

log = logging.getLogger("swarmrt")

PROGRESS_EVERY = 10.0
"""Seconds between two progress lines in the sim's log (0: none)."""
PROBE_ROUNDS = (1, 2)
"""Start-up probe rounds (see Simulator.wait_ready: two prove every route both ways)."""
PROBE_EVERY = 0.25
"""Seconds between probes of one round, until every role has answered it."""
MAX_ISSUES = 256
"""Lockstep issues listed in result.json (the counts in ``links`` cover all of them)."""
STATS_GRACE = 3.0
"""Seconds the sim waits, after the final clock, for the next role's counters."""
MAX_COUNT = 2**63 - 1
"""A counter of a role's ``role_stats`` is an integer in [0, MAX_COUNT]."""


class Simulator:
    """The sim role: world, joins, lockstep barrier, recording and outputs."""

    def __init__(self, node: Node, out_dir: Path, pool: int,
                 wait_telemetry: bool = False, progress_every: float = PROGRESS_EVERY) -> None:
        self.node = node
        self.wait_telemetry = wait_telemetry
        self.telemetry_alive = False
        self.telemetry_seen = False
        self.cfg = node.cfg
        self.out_dir = out_dir
        self.pool = pool
        self.n = self.cfg.run.robots
        self.grid = resolve_env(self.cfg.run.env)
        self.world = World(self.grid, self.n, [self.cfg.run.seed], self.cfg.robot,
                           self.cfg.sensors)
        self.record = EpisodeRecord(self.grid.name, self.cfg.run.method, "distributed",
                                    self.cfg.run.seed, self.n, self.grid.n_explorable)
        self.robot_alive: set[int] = set()
        self.agents_alive: set[str] = set()
        self.system_alive = False
        self.ended = False
        self.started: float | None = None
        self.collecting: tuple[int, list[int], float] | None = None
        """(step, its alive robots, since when) while the sim waits for a step's messages."""
        self.next_status = 0.0
        self.progress = Progress(self.cfg.run.steps, "sim", "step", every=progress_every,
                                 quiet=progress_every <= 0, emit=log.info)
        self.status_warned = False
        self.progress_begun = False
        self.role_stats: dict[str, Message] = {}
        self.ids = RobotIds(self.n, secure=node.bus.tls is not None,
                            claim_timeout=self.cfg.runtime.ready_timeout)
        self.stopping = False
        self.clock_step = -1
        self.roles = ({f"robot/{i}" for i in range(self.n)} | {"system"}
                      | {f"swarm-agent/{k}" for k in range(pool)})
        self.board = LockstepBoard([*(f"robot/{i}" for i in range(self.n)),
                                    *(f"swarm-agent/{k}" for k in range(pool)),
                                    "system-agent", "telemetry"])
        self.plan = initial_plan(self.cfg)
        self.answers: dict[int, dict[str, set[str]]] = {}
        self.issues: list[dict[str, Any]] = []
        self.sim_events: list[dict[str, Any]] = []
        self.wait_lost = LinkStats()
        self.telemetry_sent = np.zeros(self.grid.rows * self.grid.cols, dtype=bool)
        self.desk = OperatorDesk(node, self.cfg.run.steps, lambda: self.clock_step,
                                 lambda: self.ended or self.stopping)
        self._subscribe()

    def _subscribe(self) -> None:
        node, k = self.node, self.node.keys
        node.on(k.join(), self._on_join, node.body_bus)
        node.subscribe(k.all_cmds(), "cmd", content_check("cmd", self.cfg))
        node.subscribe(k.plan(), "plan", content_check("plan", self.cfg))
        node.subscribe_all(k.all_done(), node.mail.handler("done", self._done_check))
        node.subscribe_all(k.all_role_stats(), self._on_stats)
        node.subscribe_all(k.all_ready(), self._on_ready)
        node.subscribe_all(k.admin("fault"), self.desk.on_fault)
        node.subscribe_all(k.admin("net"), self.desk.on_net)
        node.watch_alive(node.body_bus, k.all_alive(),
                         lambda key, up: self._on_alive(key, up, "body"))
        node.watch_alive(node.radio_bus, k.all_alive(),
                         lambda key, up: self._on_alive(key, up, "radio"))

    # -- handlers (run by Node.pump, on the sim's own thread) -----------------------------

    def _on_join(self, key: str, payload: bytes) -> None:
        msg = self.node.rejections.decode("sim", key, payload, "join")
        if msg is None:
            return
        try:
            answer = self.node.keys.join_ack(msg["nonce"])
        except BadKey as err:
            self.node.rejections.record("sim", fields.Rejected("schema", str(err)), key)
            return
        rid = self.ids.join(msg["nonce"], msg["want"])
        if rid is None:
            refused = f"join {msg['nonce']} refused: all {self.n} robot ids are taken"
            self.node.rejections.record("sim", fields.Rejected("sender", refused), key)
            return
        self.node.body_bus.publish(answer, codec.encode("join_ack", step=0, nonce=msg["nonce"],
                                                        robot=rid))

    def _on_alive(self, key: str, alive: bool, link: str) -> None:
        """Robots count as alive by their body link; agents by their radio link. A token
        whose name is no role, or a robot or pool agent the run does not have, is ignored
        and counted (``sender``) when it appears."""
        token = role_token(self.node, key, alive, {"robot": self.n, "swarm-agent": self.pool})
        if token is None:
            return
        kind, number = token
        role = kind if number is None else f"{kind}/{number}"
        if role == "telemetry" and link == "body":
            self.telemetry_alive = alive
            self.telemetry_seen |= alive
        elif kind == "robot":
            if link != "body":
                return
            rid = number
            if alive:
                self.robot_alive.add(rid)
            else:
                self.robot_alive.discard(rid)
        elif link != "radio":
            return
        elif kind == "swarm-agent":
            (self.agents_alive.add if alive else self.agents_alive.discard)(role)
        elif role == "system-agent":
            self.system_alive = alive
        if not alive and kind in ("swarm-agent", "system-agent"):
            self._agent_gone(role, number)
        k = self.node.keys
        owned = {"system-agent": k.plan()}.get(role) or (
            k.done(role) if kind == "swarm-agent" else
            k.cmd(number) if kind == "robot" and link == "body" else None)
        if not alive and owned is not None:
            # forget what it sent: a process restarted in its place is waited for once
            # it has kept a step (see _collect)
            self.node.mail.store.pop(owned, None)

    def _agent_gone(self, role: str, number: int | None) -> None:
        """An agent's process went mid-episode: the system agent (no plans until one is back),
        or a swarm agent serving a swarm (its successor starts without the swarm's memory).
        Either way the trajectory is no longer the seed's: a ``failed`` issue. A standby
        agent, or one gone before step 0 or after the end, changes nothing."""
        if self.clock_step < 0 or self.ended or self.stopping:
            return
        serving = {int(e.get("agent", 0)) for e in self.plan["swarms"]}
        if role == "system-agent" or number in serving:
            self._issue(self.clock_step, "failed", "plan" if number is None else "done",
                        [role])

    def _role_problem(self, key: str, msg: Message, family: str,
                      roles: set[str]) -> str | None:
        """Whether ``msg`` on ``key`` (of ``family``) names its key's role, one of ``roles``:
        None, or the rejection as ``"kind: detail"``."""
        try:
            key_role(self.node.keys, key, family)
        except BadKey as err:
            return f"sender: {err}"
        role = self.node.keys.parse(key)[1]
        if role != msg["role"]:
            return f"sender: role {msg['role']!r} in a message on {key}"
        if role not in roles:
            return f"sender: unknown role {role!r} (not a robot, pool agent or the system)"
        return None

    def _done_check(self, key: str, msg: Message) -> str | None:
        """A ``done`` comes from a pool agent or the system agent: a robot sends none (its
        ``cmd`` is what the sim waits for), so one on ``ctl/done/robot/<id>`` is refused."""
        agents = self.roles - {f"robot/{i}" for i in range(self.n)}
        problem = self._role_problem(key, msg, "done", self.roles)
        if problem is None and msg["role"] not in agents:
            problem = f"sender: {msg['role']} sends no done (a robot's cmd is its done)"
        return problem

    def _stamp_problem(self, msg: Message, step: int | None = None) -> str | None:
        """The mailbox's stamp rule (docs/protocol.md, *Validation*; Mailbox in
        runtime/bus/node.py) for the control messages the sim takes outside its mailbox:
        ``future`` when stamped after ``newest + 2`` (newest: the sim's own newest step; the
        sim owns the clock, so it judges this before its first clock too, where a role keeps
        what comes early until its first clock), ``stale`` when stamped before ``step - depth
        - 2`` (``step``: the sim's current step, unless given)."""
        mail = self.node.mail
        newest = max(mail.step, self.clock_step,
                     -1 if mail.last_clock is None else mail.last_clock)
        return stamp_problem(msg["step"], newest, mail.step if step is None else step,
                             mail.depth)

    def _on_stats(self, key: str, payload: bytes) -> None:
        """A role's counters at exit; stored once its key, role, stamp and counters check out
        (a malformed counter would break result.json's sums: counted, never raised)."""
        msg = self.node.rejections.decode("sim", key, payload, "role_stats")
        if msg is None:
            return
        problem = (self._role_problem(key, msg, "role_stats", self.roles)
                   or self._stamp_problem(msg) or counters_problem(msg))
        if problem:
            kind, _, detail = problem.partition(":")
            self.node.rejections.record("sim", fields.Rejected(kind, detail.strip()), key)
            return
        self.role_stats[msg["role"]] = msg

    # -- status (on the sim's own thread, between and within its waits) -------------------

    def _wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """:meth:`Node.wait`, cut into slices so that the status goes out on time meanwhile."""
        deadline = time.monotonic() + timeout
        while True:
            self._tick()
            now = time.monotonic()
            if self.node.wait(predicate, max(0.0, min(deadline, self.next_status) - now)):
                return True
            if time.monotonic() >= deadline:
                return False

    def _tick(self) -> None:
        """Publish the status (and log a progress line) if it is due."""
        now = time.monotonic()
        if now >= self.next_status:
            self.next_status = now + STATUS_EVERY
            self._publish_status()

    def _publish_status(self) -> None:
        status = self.status()
        try:
            payload = codec.encode("status", **status)
        except fields.Rejected as err:  # e.g. a run too large for one message
            if not self.status_warned:
                log.warning("sim: no status published: %s", err)
            self.status_warned = True
        else:
            for bus in self.node.buses:
                bus.publish(self.node.keys.status(), payload)
        if status["phase"] != "starting" and not self.progress_begun:
            self.progress_begun = True
            self.progress.begin()  # rate and ETA from step 0, not from the start-up
        self.progress.update_to(status["step"], **progress_figures(status))

    def verdict(self) -> tuple[bool, int, int]:
        """The lockstep so far, as result.json will judge it (:meth:`lockstep`, without the
        copies roles report lost at exit): (exact, steps with an unexpected issue, the
        last of them or -1)."""
        steps = {i["step"] for i in self.issues if not self.desk.expected(i["step"])}
        return not steps, len(steps), max(steps, default=-1)

    def status(self) -> dict[str, Any]:
        """The run's state now: the fields of a ``status`` message."""
        now = time.monotonic()
        board = self.board.snapshot()
        alive = ({f"robot/{i}" for i in self.robot_alive} | set(self.agents_alive)
                 | ({"system-agent"} if self.system_alive else set())
                 | ({"telemetry"} if self.telemetry_alive else set()))
        roles = [r for r in board["last_step"] if r != "telemetry" or self.telemetry_seen]
        waiting, waited = [], 0.0
        if self.collecting is not None and not self.ended:
            t, robots, since = self.collecting
            waiting = self._awaited(t, robots)
            waited = now - since
        rec, started = self.record, self.started
        exact, degraded, last = self.verdict()
        return {
            "step": rec.steps, "phase": "ended" if self.ended else
            "starting" if started is None else "running",
            "steps": self.cfg.run.steps, "method": self.cfg.run.method,
            "env": str(self.cfg.run.env)[:256],
            "elapsed": 0.0 if started is None else time.perf_counter() - started,
            "rate": self.board.rate(now),
            "exploration_rate": rec.explored[-1] / rec.n_explorable if rec.explored else 0.0,
            "swarms": [{k: e[k] for k in ("swarm", "leader", "members", "agent")}
                       for e in self.plan["swarms"]],  # the plan's entries carry more
            "roles": [{"role": r, "alive": r in alive, "last_step": board["last_step"][r]}
                      for r in roles],
            "rules": self.desk.rules(), "exact": exact, "degraded_steps": degraded,
            "last_degraded": last, "waiting": waiting, "waiting_for": waited,
        }

    # -- the episode ----------------------------------------------------------------------

    def wait_ready(self) -> None:
        """Start-up: wait until every robot, the system agent and the pool (and the
        telemetry bridge, if asked: it records from step 0 then) hold their tokens and have
        answered two rounds of probes on each of their links.

        A role answers only once its subscriptions are declared and its kernels loaded, and
        Zenoh keeps the order of what one session sends. Round 1's answers prove that every
        role hears the sim and is heard by it, with every subscription of every role known
        to the router; round 2 is sent after that, so its answers also prove that every
        session has heard of every other's subscriptions (the router forwarded them before
        round 2's probe). Only then does step 0 begin, so no step's timeout is spent on
        start-up. There is no fixed deadline: start-up fails when no role has made progress
        (a token, an answer) for ``[runtime] ready_timeout`` seconds.
        """
        patience = self.cfg.runtime.ready_timeout
        for rnd in PROBE_ROUNDS:
            def ready(r: int = rnd) -> bool:
                return self.stopping or not self._missing(r)

            heard, quiet_since = self._progress(), time.monotonic()
            probe = codec.encode("probe", step=0, round=rnd)  # start-up: not a lockstep message
            while not ready():
                for bus in self.node.buses:
                    bus.publish(self.node.keys.probe(), probe)
                self._wait(ready, PROBE_EVERY)
                if self._progress() != heard:
                    heard, quiet_since = self._progress(), time.monotonic()
                elif time.monotonic() - quiet_since > patience:
                    raise TimeoutError(f"not ready: no role joined or answered for "
                                       f"{patience:.0f} s; missing "
                                       f"{[_process(r) for r in self._missing(rnd)]}")
            if self.stopping:
                return
        log.info("every role answered %d probe rounds; step 0 begins", len(PROBE_ROUNDS))

    def _expected_links(self) -> dict[str, set[str]]:
        """The roles step 0 waits for, with the links each must answer on."""
        want = {f"robot/{i}": {"body", "radio"} for i in range(self.n)}
        want.update({f"swarm-agent/{k}": {"radio"} for k in range(self.pool)})
        want["system"] = {"radio"}
        if self.wait_telemetry:
            want["telemetry"] = {"body"}
        return want

    def _missing(self, rnd: int) -> list[str]:
        """Roles without a token, or without an answer of round ``rnd`` on every link."""
        tokens = ({f"robot/{i}" for i in self.robot_alive} | self.agents_alive
                  | ({"system"} if self.system_alive else set())
                  | ({"telemetry"} if self.telemetry_alive else set()))
        answered = self.answers.get(rnd, {})
        return sorted(role for role, links in self._expected_links().items()
                      if role not in tokens or not links <= answered.get(role, set()))

    def _progress(self) -> int:
        return (len(self.robot_alive) + len(self.agents_alive) + self.system_alive
                + self.telemetry_alive + sum(len(a) for a in self.answers.values()))

    def _on_ready(self, key: str, payload: bytes) -> None:
        """A role's answer to a probe. Probes are stamped 0 (before step 0), so an answer is
        judged stale against step 0: a late answer to the last probe is not stale."""
        msg = self.node.rejections.decode("sim", key, payload, "ready")
        if msg is None:
            return
        problem = (self._role_problem(key, msg, "ready", self.roles | {"telemetry"})
                   or self._stamp_problem(msg, step=0))
        if problem:
            kind, _, detail = problem.partition(":")
            self.node.rejections.record("sim", fields.Rejected(kind, detail.strip()), key)
            return
        self.answers.setdefault(msg["round"], {}).setdefault(msg["role"], set()).update(
            msg["links"])

    def warm_up(self) -> None:
        """Load (or compile) the world's kernels on a throwaway world before start-up ends."""
        world = World(self.grid, self.n, [self.cfg.run.seed], self.cfg.robot, self.cfg.sensors)
        idle = np.full((1, self.n), IDLE)
        world.step(idle, np.zeros((1, self.n)), np.full((1, self.n), -1))
        world.explored_counts()

    def run(self) -> dict[str, Any]:
        """The whole episode; returns the result summary. The status says "ended" once it is
        over (one last one after the outputs are written)."""
        try:
            return self._episode()
        finally:
            self.ended = True
            try:
                self._publish_status()
            except Exception as err:  # e.g. its session is gone: the episode's error is the one
                log.warning("sim: no final status: %s", err)
            self.progress.close()

    def _episode(self) -> dict[str, Any]:
        self._tick()  # "starting", while the kernels load
        self.warm_up()
        self.wait_ready()
        self.started = time.perf_counter()
        self.started_at = time.time()
        self._snapshot()
        reported: list[int] = []
        swarms: list[int] = []
        planned = False
        every = self.cfg.runtime.checkpoint_every
        for t in range(self.cfg.run.steps):
            if self.stopping:
                break
            self._mark_failed(t)
            alive = [i for i in range(self.n) if self.world.alive[0, i]]
            self._publish_step(t, alive, reported, swarms, planned)
            reported, swarms, planned = self._collect(t, alive)
            if self.stopping:  # SIGTERM mid-step: step t is not applied
                break
            self._apply(t, alive)
            self._snapshot()
            self._tick()
            if (t + 1) % every == 0:
                self._write(partial=True)
        self._finish(self.clock_step + 1, reported, swarms, planned)
        if not self.stopping:
            return self._write(partial=False)
        result = self._write(partial=True)  # the result first: the figure takes a second
        from swarmrt.runtime.episode.outputs import write_final_map

        write_final_map(self.out_dir, self.grid, self.world.explored_mask(0), self.record)
        return result

    def stop(self) -> None:
        """End the episode at the next step boundary (SIGTERM: the launcher's Ctrl-C, docker
        stop); the outputs so far are written as a partial result."""
        self.stopping = True
        self.node.wake()

    def _mark_failed(self, t: int) -> None:
        for rid in self.ids.back(self.robot_alive):
            self.world.alive[0, rid] = True
            self._event("rejoin", -1, f"robot {rid} restarted and rejoined its body at "
                        f"step {t}")
        gone = [i for i in range(self.n)
                if self.world.alive[0, i] and i not in self.robot_alive]
        if gone:
            self._issue(t, "failed", "robot", [f"robot/{rid}" for rid in gone])
        for rid in gone:
            self.world.fail(0, rid)
            self.ids.fail(rid)
            self._event("failed", -1, f"robot {rid}'s process is gone at step {t}; "
                        "it stays where it is")

    def _publish_step(self, t: int, alive: list[int], reported: list[int], swarms: list[int],
                      planned: bool) -> None:
        obs = self.world.last_obs
        for rid in alive:
            self.node.publish(self.node.keys.obs(rid), "obs", obs_message(obs, 0, rid, t))
        for detail in self.desk.take_events(t):
            self._event("fault", -1, detail[:256])
        # a fault accepted from here on is in a later clock (OperatorDesk._apply_fault):
        # commands are handled only inside the sim's waits, never between these lines
        self.clock_step = t
        self.node.publish_all(self.node.keys.clock(), "clock", {
            "step": t, "alive": alive, "reported": reported, "swarms": swarms,
            "planned": planned, "faults": list(self.desk.faults), "final": False,
            "links": self._link_state(t)})

    def _link_state(self, t: int) -> dict[str, Any] | None:
        """The geometry radio's links for copies stamped t (the clock carries them: the
        receivers cannot see the map): the robots' positions now, at the start of step t,
        and the plan the sim holds (docs/protocol.md)."""
        geometry = self.node.model.geometry
        if geometry is None:
            return None
        g = self.grid
        state = geometry_link_state(geometry, g.occupied, g.resolution, g.start,
                                    self.world.pos[0], self.plan["swarms"])
        self.node.model.set_link_state(t, state)
        return state.to_message()

    def _collect(self, t: int, alive: list[int]) -> tuple[list[int], list[int], bool]:
        """Wait for this step's commands, plan and done messages (or their timeout)."""
        k, mail = self.node.keys, self.node.mail
        mail.step = t
        mail.forget_before(t - 1)

        def agents_done() -> list[str]:
            return [a for a in sorted(self.agents_alive) if self._awaits(k.done(a), t)]

        waiting = [(r, k.cmd(r)) for r in alive]  # robots whose cmd(t) may still come

        def complete() -> bool:
            nonlocal waiting
            if self.stopping:
                return True
            waiting = [(r, key) for r, key in waiting
                       if r in self.robot_alive and self._awaits(key, t)]
            plan = not (self.system_alive and self._awaits(k.plan(), t))
            return not waiting and plan and not agents_done()

        self.collecting = (t, alive, time.monotonic())
        if not self._wait(complete, self.cfg.runtime.step_timeout):
            self._count_timeouts(t, alive, agents_done())
        self.collecting = None
        if self.stopping:
            return [], [], False
        reported = [r for r in alive if mail.has(k.cmd(r), t)]
        done = self._done_roles(t)
        swarms = sorted({s for a in done for s in mail.get(k.done(a), t)["swarms"]})
        plan = mail.get(k.plan(), t)
        self.board.applied(t, [*(f"robot/{r}" for r in reported),
                               *(["system-agent"] if plan is not None else []),
                               *(a for a in done if a.startswith("swarm-agent/"))])
        if plan is not None:
            self.plan = plan
            from swarmrt.runtime.roles.telemetry_bridge import event_message

            for event in plan["events"]:  # branch, merge, lost, join, failover, ...
                self.record.events.append(event)
                self.node.body_bus.publish(self.node.keys.telemetry("event"),
                                           event_message(event))
        return reported, swarms, plan is not None

    def _awaited(self, t: int, alive: list[int]) -> list[str]:
        """The roles step t still waits for: each alive robot's cmd, the system agent's plan,
        every live pool agent's done, of those that kept step t-1 (a role that was late, or
        joined mid-run, is waited for again once it keeps a step)."""
        k, awaits = self.node.keys, self._awaits
        return ([f"robot/{r}" for r in alive if r in self.robot_alive and awaits(k.cmd(r), t)]
                + (["system-agent"] if self.system_alive and awaits(k.plan(), t) else [])
                + [a for a in sorted(self.agents_alive) if awaits(k.done(a), t)])

    def _awaits(self, key: str, t: int) -> bool:
        """Whether step t still waits for ``key``: its copy stamped t has not arrived and its
        publisher kept step t-1 (a role that was late, or joined mid-run, is waited for again
        once it keeps a step). The one rule of :meth:`_collect` and :meth:`_awaited`."""
        mail = self.node.mail
        return not mail.has(key, t) and (t == 0 or mail.has(key, t - 1))

    def _done_roles(self, t: int) -> set[str]:
        prefix = self.node.keys.done("x")[: -len("x")]
        return {key[len(prefix):] for key, by in self.node.mail.store.items()
                if key.startswith(prefix) and t in by}

    def _count_timeouts(self, t: int, alive: list[int], late_agents: list[str]) -> None:
        k, mail = self.node.keys, self.node.mail
        late = [r for r in alive if not mail.has(k.cmd(r), t)]
        for _ in late:
            self.wait_lost.add("body", "lost")
        for _ in late_agents:
            self.wait_lost.add("control", "lost")
        if late:
            self._issue(t, "late", "cmd", [f"robot/{r}" for r in late])
        if late_agents:
            self._issue(t, "late", "done", late_agents)
        if not mail.has(k.plan(), t) and self.system_alive:
            self.wait_lost.add("radio", "lost")
            self._issue(t, "late", "plan", ["system-agent"])  # its process, as in "failed"
        log.warning("step %d: timed out after %.1f s waiting for robots %s, agents %s%s", t,
                    self.cfg.runtime.step_timeout, late, late_agents,
                    "" if mail.has(k.plan(), t) else ", the plan")

    def _apply(self, t: int, alive: list[int]) -> None:
        kind = np.full(self.n, IDLE)
        value = np.zeros(self.n)
        target = np.full(self.n, -1)
        for rid in alive:
            cmd = self.node.mail.get(self.node.keys.cmd(rid), t)
            if cmd is not None:
                kind[rid], value[rid], target[rid] = cmd["kind"], cmd["value"], cmd["uwb_target"]
        self.world.step(kind[None], value[None], target[None])

    def _snapshot(self) -> None:
        swarm_ids, leaders = plan_beliefs(self.plan, self.n)
        self.record.snapshot(self.world.explored_counts()[0], self.world.pos[0], swarm_ids,
                             leaders)
        self._telemetry()

    def _telemetry(self) -> None:
        from swarmrt.runtime.roles.telemetry_bridge import frame_message

        rec = self.record
        t = rec.steps
        cells: list[int] = []
        if t % 10 == 0:
            mask = self.world.explored[0]
            cells = np.flatnonzero(mask & ~self.telemetry_sent).tolist()
            self.telemetry_sent = mask.copy()
        payload = frame_message(t, self.cfg.robot.dt, self.world, rec,
                                self.wait_lost.as_dict(), cells)
        self.node.body_bus.publish(self.node.keys.telemetry("frame"), payload)

    def _event(self, kind: str, swarm: int, detail: str) -> None:
        step = self.record.steps
        event = {"step": step, "kind": kind, "swarm": swarm, "detail": detail}
        self.sim_events.append(event)
        self.record.events.append(event)
        from swarmrt.runtime.roles.telemetry_bridge import event_message

        self.node.body_bus.publish(self.node.keys.telemetry("event"), event_message(event))

    def _finish(self, t: int, reported, swarms, planned) -> None:
        """Tell every role the episode is over and collect the counters of those alive."""
        self.ended = True  # operator commands are refused from here
        expected = ({f"robot/{i}" for i in self.robot_alive} | set(self.agents_alive)
                    | ({"system"} if self.system_alive else set())) & self.roles
        self.node.publish_all(self.node.keys.clock(), "clock", {
            "step": t, "alive": [], "reported": reported, "swarms": swarms,
            "planned": planned, "faults": list(self.desk.faults), "final": True, "links": None})
        # roles that are still sending their counters are not gone: wait while they come
        heard = -1
        while heard < len(self.role_stats) and not expected <= set(self.role_stats):
            heard = len(self.role_stats)
            self._wait(lambda n=heard: expected <= set(self.role_stats)
                       or len(self.role_stats) > n, STATS_GRACE)

    def _issue(self, step: int, kind: str, what: str, roles: list[str]) -> None:
        """Record what kept step ``step`` from being exact: ``late`` (the sim stopped waiting),
        ``lost`` (a role waited for a copy in vain) or ``failed`` (a robot's process died, or
        an agent's that the run needed: :meth:`_agent_gone`)."""
        if len(self.issues) < MAX_ISSUES:
            self.issues.append({"step": step, "kind": kind, "what": what, "roles": roles})

    def lockstep(self) -> dict[str, Any]:
        """result.json's verdict: "exact" when every step waited for everything it needed
        (so the trajectory is the seed's, as in-process), else "degraded", with each issue's
        step, kind, key and roles; issues while an injected fault was in force are marked
        ``expected`` and do not degrade the run."""
        issues = list(self.issues)
        for role, stats in sorted(self.role_stats.items()):
            for step, family in stats.get("late", []):
                issues.append({"step": step, "kind": "lost", "what": family, "roles": [role]})
        issues.sort(key=lambda i: (i["step"], i["kind"], i["what"]))
        for issue in issues:
            issue["expected"] = self.desk.expected(issue["step"])
        degraded = [i for i in issues if not i["expected"]]
        return {"lockstep": "degraded" if degraded else "exact",
                "lockstep_issues": issues[:MAX_ISSUES],
                "lockstep_unexpected": len(degraded)}

    def _replay(self, verdict: dict[str, Any]) -> dict[str, Any]:
        """How to reproduce this run (result.json's ``replay`` and ``reproducible``).

        ``replay`` is the run config whose in-process run is this one, step for step:
        config.json, or, when live faults were sent (``swarmrt fault``), replay.json, written
        here: config.json with every rule the run had (its own and the live ones, from the
        steps they took effect, healed ones cut) as its ``[[impairment]]``. ``reproducible``
        is false when no config can give this trajectory: a lockstep issue, even an
        expected one (a message late or lost, a process gone), made the run depend on
        timing."""
        replay = "config.json"
        if self.desk.faults:
            replay = REPLAY
            config = {**self.cfg.to_dict(), "impairment": self.node.model.describe()}
            write_atomic(self.out_dir / REPLAY, json.dumps(config, indent=2) + "\n")
        return {"replay": replay, "reproducible": not verdict["lockstep_issues"]}

    def _write(self, partial: bool) -> dict[str, Any]:
        rec = self.record
        rec.collisions = int(self.world.collisions[0].sum())
        links = LinkStats()
        links.merge(self.node.links)
        links.merge(self.wait_lost)
        rejected: dict[str, Any] = {"sim": self.node.rejections.as_dict().get("sim", {})}
        for role, stats in sorted(self.role_stats.items()):
            links.merge(stats["links"])
            rejected[role] = stats["rejected"].get(role, {})
        verdict = self.lockstep()
        rec.extra.update({
            "links": links.as_dict(), "rejected": rejected, "partial": partial,
            "failed_robots": sorted(self.ids.failed), **verdict, **self._replay(verdict),
            "wall_seconds": round(time.perf_counter() - self.started, 3),
            "started_at": round(self.started_at, 3),
            "steps_per_second": round(rec.steps / max(time.perf_counter() - self.started,
                                                      1e-9), 1),
        })
        from swarmrt.runtime.episode.outputs import (
            write_run,  # matplotlib: not in every role's process
        )

        return write_run(self.out_dir, self.grid, self.world.explored_mask(0), rec,
                         self.cfg.to_dict(), figure=not partial)


REPLAY = "replay.json"
"""The run config that reproduces a distributed run with live faults (:meth:`Simulator._replay`)."""


def counters_problem(msg: Message) -> str | None:
    """Whether a ``role_stats`` message's counters have the shape result.json sums: ``links``
    ``{link class: {event: count}}`` and ``rejected`` ``{role: {kind: count}}``, every count
    an integer in [0, MAX_COUNT]; None, or the rejection as ``"schema: detail"``."""
    def count_problem(where: str, value: Any) -> str | None:
        if isinstance(value, bool) or not isinstance(value, int) or \
                not 0 <= value <= MAX_COUNT:
            return f"schema: {where} = {value!r}: expected a count, an integer >= 0"
        return None

    links = msg["links"]
    for link, events in links.items():
        if link not in LINK_CLASSES:
            return f"schema: links.{link}: not a link class ({', '.join(LINK_CLASSES)})"
        if not isinstance(events, dict):
            return f"schema: links.{link}: expected a map of event to count"
        for event, n in events.items():
            if event not in EVENTS:
                return f"schema: links.{link}.{event}: not an event ({', '.join(EVENTS)})"
            problem = count_problem(f"links.{link}.{event}", n)
            if problem:
                return problem
    for role, kinds in msg["rejected"].items():
        if not isinstance(kinds, dict):
            return f"schema: rejected.{role}: expected a map of kind to count"
        for kind, n in kinds.items():
            if kind not in fields.KINDS:
                return f"schema: rejected.{role}.{kind}: not a rejection kind"
            problem = count_problem(f"rejected.{role}.{kind}", n)
            if problem:
                return problem
    return None


def run_sim(body: str, radio: str, run_id: str, config: Path, out_dir: Path,
            pool: int, wait_telemetry: bool = False,
            progress_every: float = PROGRESS_EVERY) -> int:
    """The sim process's main."""
    from swarmrt.runtime.roles.base import load_run_config

    cfg = load_run_config(config)
    node = Node("sim", run_id, cfg, body=body, radio=radio)
    tokens = []
    try:
        tokens = [bus.declare_alive(node.keys.alive("sim")) for bus in node.buses]
        sim = Simulator(node, out_dir, pool, wait_telemetry, progress_every)
        signal.signal(signal.SIGTERM, lambda *_: sim.stop())
        result = sim.run()
    finally:
        for token in tokens:
            token.close()
        for bus in node.buses:
            bus.close()
    if sim.stopping:
        log.error("stopped (SIGTERM) after %d of %d steps; partial results in %s",
                  result["steps"], cfg.run.steps, out_dir)
        return 143
    log.info("episode done: R = %.3f after %d steps", result["final_exploration_rate"],
             result["steps"])
    return 0


def _process(role: str) -> str:
    """The process of a role name: the system agent's node, ``system`` (its ``ctl`` keys and
    radio endpoint), runs as ``system-agent`` (its token, log and status line); every other
    role's process has the role's name."""
    return "system-agent" if role == "system" else role
