"""``swarmrt up`` (and ``run --mode distributed``): the local swarm of processes.

Starts a Zenoh router on a free 127.0.0.1 port, the sim, the system agent, the swarm-agent
pool (one more than the most swarms, so a standby can take over), N robot processes and the
telemetry bridge, each with its own log in ``OUT/logs/``; waits for the episode to end; and
shuts everything down: at the end, on Ctrl-C, and when the sim or the router dies. When
another child dies the launcher says which role and where its log is; the run goes on
(failover), and with ``restart_crashed`` the role is started again.

``OUT/run.json`` names the run's endpoint and id, so ``swarmrt fault --run OUT`` can reach
it while it runs.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from runtime.config import RunConfig, load

STOP_GRACE = 5.0
"""Seconds a child has between SIGTERM and SIGKILL."""
ROLE_GRACE = 3.0
"""Seconds the roles have to exit by themselves once the sim is gone (they see its final
clock or its token vanish, and say so in their logs) before they are stopped."""


class RunFailed(RuntimeError):
    """The run ended without a complete result (the sim died or wrote nothing)."""
JIT_ROLES = ("sim", "swarm-agent")
"""Roles whose kernels run for many robots per step and are worth compiling; the others
(one robot each, the system agent, router, telemetry) run without numba (see sim.jit)."""


@dataclass
class Child:
    """One role process."""

    role: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None
    restarts: int = 0
    reported: bool = False


@dataclass
class Launcher:
    """Starts, watches and stops the processes of one distributed run."""

    cfg: RunConfig
    out_dir: Path
    rerun: str = "save"
    url: str | None = None
    run_id: str = field(default_factory=lambda: f"run-{uuid.uuid4().hex[:8]}")
    children: dict[str, Child] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from runtime.bus import free_tcp_endpoint

        self.endpoint = free_tcp_endpoint()
        self.logs = self.out_dir / "logs"
        self.config_path = self.out_dir / "config.json"
        self.pool = self.cfg.system.swarm_agents + 1

    # -- processes ------------------------------------------------------------------------

    def _base(self, command: str) -> list[str]:
        return [sys.executable, "-m", "runtime.cli", command]

    def _connect(self) -> list[str]:
        return ["--connect", self.endpoint, "--run-id", self.run_id,
                "--config", str(self.config_path)]

    def _plan_children(self) -> None:
        add = self._add
        add("router", [*self._base("router"), "--listen", self.endpoint])
        add("sim", self._base("sim") + self._connect() + ["--out", str(self.out_dir),
                                                          "--pool", str(self.pool)])
        add("system-agent", self._base("system-agent") + self._connect())
        for k in range(self.pool):
            add(f"swarm-agent-{k}", self._base("swarm-agent") + self._connect()
                + ["--index", str(k)])
        for i in range(self.cfg.run.robots):
            add(f"robot-{i}", self._base("robot") + self._connect() + ["--id", str(i)])
        if self.rerun != "off":
            argv = self._base("telemetry") + self._connect() + ["--out", str(self.out_dir),
                                                                 "--rerun", self.rerun]
            if self.url:
                argv += ["--url", self.url]
            add("telemetry", argv)

    def _add(self, role: str, argv: list[str]) -> None:
        self.children[role] = Child(role, argv, self.logs / f"{role}.log")

    def _start(self, child: Child) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        if not child.role.startswith(JIT_ROLES):
            env["SWARMRT_JIT"] = "0"  # no numba import: ~36 MB instead of ~200 MB per process
        mode = "ab" if child.restarts else "wb"
        log = open(child.log_path, mode)  # noqa: SIM115 - the child owns it from here
        child.proc = subprocess.Popen(child.argv, stdout=log, stderr=subprocess.STDOUT, env=env,
                                      stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()

    # -- the run --------------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        """Run the episode; returns result.json's content."""
        from runtime.bus import wait_listening
        from runtime.outputs import write_atomic  # (matplotlib: not in the role processes)

        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.logs.mkdir(exist_ok=True)
        write_atomic(self.config_path, json.dumps(self.cfg.to_dict(), indent=2) + "\n")
        (self.out_dir / "result.json").unlink(missing_ok=True)
        launched_at = time.time()
        warm_up(self.cfg)
        self._plan_children()
        started = time.perf_counter()
        try:
            self._start(self.children["router"])
            wait_listening(self.endpoint, timeout=10.0)
            for child in self.children.values():
                if child.proc is None:
                    self._start(child)
            write_atomic(self.out_dir / "run.json", json.dumps({
                "run_id": self.run_id, "endpoint": self.endpoint, "launcher_pid": os.getpid(),
                "roles": sorted(self.children)}, indent=2) + "\n")
            code = self._watch()
        finally:
            self._stop_all()  # also on Ctrl-C: the sim then leaves a partial result
        result_path = self.out_dir / "result.json"
        sim_log = self.children["sim"].log_path
        if not result_path.exists():
            raise RunFailed(f"the sim exited with code {code} and wrote no result; see "
                            f"{sim_log}")
        result = json.loads(result_path.read_text())
        if code != 0:
            raise RunFailed(f"the sim exited with code {code}; partial results "
                            f"({result['steps']} steps) in {self.out_dir}; see {sim_log}")
        result["launcher_seconds"] = round(time.perf_counter() - started, 2)
        if "started_at" in result:
            result["startup_seconds"] = round(result["started_at"] - launched_at, 2)
        return result

    def _watch(self) -> int:
        """Poll the children until the sim exits; report (and maybe restart) crashed roles."""
        sim = self.children["sim"]
        router = self.children["router"]
        while True:
            code = sim.proc.poll()
            if code is not None:
                return code
            if router.proc.poll() is not None:
                print(f"swarmrt: the router died (exit {router.proc.returncode}); stopping. "
                      f"See {router.log_path}", file=sys.stderr)
                return 1
            for child in self.children.values():
                self._check_child(child)
            time.sleep(0.1)

    def _check_child(self, child: Child) -> None:
        if child.role in ("sim", "router") or child.proc is None:
            return
        code = child.proc.poll()
        if code is None or child.reported:
            return
        if code == 0:  # it saw the final clock: its episode is over
            child.reported = True
            return
        print(f"swarmrt: {child.role} exited with code {code}; see {child.log_path}",
              file=sys.stderr)
        if self.cfg.runtime.restart_crashed:
            child.restarts += 1
            print(f"swarmrt: restarting {child.role} (restart {child.restarts})",
                  file=sys.stderr)
            self._start(child)
        else:
            child.reported = True

    def _stop_all(self) -> None:
        """Stop everyone: a sim still running first (SIGTERM: it writes its partial result
        and the final clock), then give the roles a moment to exit by themselves (and the
        telemetry to finish its file), then TERM, then KILL. A second Ctrl-C kills at once."""
        order = [c for c in self.children.values() if c.role != "router"]
        if "router" in self.children:
            order.append(self.children["router"])
        running = [c for c in order if c.proc is not None and c.proc.poll() is None]
        try:
            sim = self.children.get("sim")
            if sim is not None and sim in running:
                _signal(sim.proc, signal.SIGTERM)
                _wait(sim.proc, STOP_GRACE)
            roles = [c for c in running if c.role not in ("router", "telemetry")]
            deadline = time.monotonic() + ROLE_GRACE
            for child in roles:
                _wait(child.proc, max(0.0, deadline - time.monotonic()))
            tele = self.children.get("telemetry")
            if tele is not None and tele in running:
                _wait(tele.proc, 15.0)
            for child in running:
                if child.proc.poll() is None:
                    _signal(child.proc, signal.SIGTERM)
            deadline = time.monotonic() + STOP_GRACE
            for child in running:
                _wait(child.proc, max(0.0, deadline - time.monotonic()))
        except KeyboardInterrupt:
            pass
        for child in running:
            if child.proc.poll() is None:
                _signal(child.proc, signal.SIGKILL)
                child.proc.wait()
        for child in order:
            if child.role not in ("sim", "router") and child.proc is not None \
                    and not child.reported and child.proc.returncode not in (0, None, -15):
                child.reported = True
                print(f"swarmrt: {child.role} exited with code {child.proc.returncode}; see "
                      f"{child.log_path}", file=sys.stderr)


def _signal(proc: subprocess.Popen, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, sig)


def _wait(proc: subprocess.Popen, timeout: float) -> None:
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=timeout)


def warm_up(cfg: RunConfig) -> None:
    """Compile (or load) every numba kernel once here, so the children find them cached."""
    from runtime.fast import FastRunner
    from sim.maps import resolve_env

    FastRunner(cfg, resolve_env(cfg.run.env), [cfg.run.seed], record=False).run(2)


def run_distributed(cfg: RunConfig, out_dir: Path, rerun: str = "save",
                    url: str | None = None) -> dict[str, Any]:
    """One distributed episode; returns result.json's content."""
    return Launcher(cfg, Path(out_dir), rerun=rerun or "save", url=url).run()


# -- command line -----------------------------------------------------------------------------


def cmd_up(args: argparse.Namespace) -> int:
    """``swarmrt up``: run the local swarm of processes."""
    from runtime.cli import _run_overrides, _summary

    overrides = _run_overrides(args)
    overrides.setdefault("run", {})["mode"] = "distributed"
    cfg = load(args.config, overrides)
    try:
        result = run_distributed(cfg, args.out, rerun=args.rerun or cfg.telemetry.rerun,
                                 url=args.url)
    except RunFailed as err:
        print(f"swarmrt up: error: {err}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(_summary(result, args.out))
        print(f"  {result['steps_per_second']} steps/s; logs in {args.out}/logs/")
    return 0


def cmd_fault(args: argparse.Namespace) -> int:
    """``swarmrt fault``: change the radio impairment of a running run, live, or break its
    network / containers (docker-compose runs; :mod:`runtime.netfault`)."""
    from runtime import codec, netfault
    from runtime.bus import ZenohBus
    from runtime.keys import Keys

    project = args.project or netfault.default_project()
    if args.action in netfault.NET_ACTIONS:
        done, warning = netfault.run(
            args.action, project, container=args.container, robot=args.robot,
            service=args.service, index=args.index, network_=args.network, loss=args.loss,
            rate=args.rate, burst=args.burst, latency=args.latency, connect=args.connect,
            run_id=args.run_id)
        print(f"fault {args.action} {json.dumps(done, sort_keys=True)} done in project "
              f"{project}")
        if warning:
            print(f"swarmrt fault: warning: {warning}", file=sys.stderr)
        return 0
    info_path = args.run / "run.json"
    if args.connect:
        endpoint, run_id = args.connect, args.run_id or "swarm"
    elif args.project or not info_path.exists():
        # a compose run: the named project, or the one compose would use here
        try:
            endpoint, run_id = netfault.endpoint(project)
        except netfault.NetFaultError as err:
            raise ValueError(f"no running run: {args.run}/run.json does not exist (start one "
                             f"with `swarmrt up --out DIR`), and {err}; or name a router with "
                             "--connect") from None
        run_id = args.run_id or run_id
    else:
        try:
            info = json.loads(info_path.read_text())
        except (OSError, ValueError):
            raise ValueError(f"no running run at {args.run} ({info_path} unreadable); start "
                             "one with `swarmrt up --out DIR`") from None
        endpoint, run_id = info["endpoint"], args.run_id or info["run_id"]
    fault_args: dict[str, Any] = {}
    for name in ("loss", "delay", "jitter"):
        value = getattr(args, name)
        if value is not None:
            fault_args[name] = value
    if args.between:
        fault_args["between"] = args.between
    if args.keys:
        fault_args["keys"] = args.keys
    if args.duration is not None:
        fault_args["duration"] = args.duration
    bus = ZenohBus(endpoint)
    keys = Keys(run_id)
    answers: list[dict[str, Any]] = []
    try:
        if args.action == "show":
            bus.subscribe(keys.admin("state"),
                          lambda k, p: answers.append(codec.decode(p, "fault")))
        payload = codec.encode("fault", step=0, action=args.action, args=fault_args)
        bus.publish(keys.admin("fault"), payload)
        deadline = time.monotonic() + (3.0 if args.action == "show" else 0.2)
        while time.monotonic() < deadline and not answers:
            time.sleep(0.05)
    finally:
        bus.close()
    if args.action == "show":
        if not answers:
            raise ValueError(f"run {run_id} did not answer `show` within 3 s (is it running?)")
        print(json.dumps({"step": answers[0]["step"], **answers[0]["args"]}, indent=2))
        return 0
    print(f"fault {args.action} {json.dumps(fault_args)} sent to run {run_id}")
    return 0


def add_launcher_commands(sub, add_run_options) -> None:
    """Register ``swarmrt up`` and ``swarmrt fault``."""
    p = sub.add_parser("up", help="run a local swarm of processes over Zenoh")
    add_run_options(p)
    p.set_defaults(func=cmd_up)

    from runtime.netfault import NET_ACTIONS, NETWORKS

    p = sub.add_parser("fault", help="inject or heal a fault in a running run: radio "
                       "impairment (loss, delay, partition, heal) or, in a docker-compose run, "
                       "network and container faults")
    p.add_argument("action", choices=("loss", "delay", "partition", "heal", "show",
                                       *NET_ACTIONS))
    p.add_argument("--run", type=Path, default=Path("results/latest"),
                   help="the run's output directory (holds run.json)")
    p.add_argument("--project", "-p",
                   help="docker-compose project of the run (default: COMPOSE_PROJECT_NAME or "
                        "the current directory's name, as compose does)")
    p.add_argument("--connect", help="a router of the run, e.g. tcp/127.0.0.1:7447 (instead "
                                     "of --run / --project)")
    p.add_argument("--run-id", help="the run id (default: from run.json, the compose sim's "
                                    "SWARMRT_RUN_ID, or 'swarm')")
    p.add_argument("--container", help="network faults: the target container's name or id")
    p.add_argument("--robot", type=int, help="network faults: the container of this robot id")
    p.add_argument("--service", help="network faults: the target service, e.g. swarm-agent-1")
    p.add_argument("--index", type=int, help="with --service: the replica number (1, 2, ...)")
    p.add_argument("--network", choices=NETWORKS, default="radio",
                   help="cut-radio / heal-radio / net-loss / bandwidth / net-heal: which "
                        "network (default radio)")
    p.add_argument("--rate", help="bandwidth: e.g. 100kbit")
    p.add_argument("--burst", default="32kb", help="bandwidth: tbf bucket (default 32kb)")
    p.add_argument("--latency", default="400ms",
                   help="bandwidth: longest a packet may wait in the bucket (default 400ms)")
    p.add_argument("--loss", type=float, help="drop probability (actions loss, net-loss)")
    p.add_argument("--delay", type=int, help="extra steps (action delay)")
    p.add_argument("--jitter", type=int, help="uniform extra 0..J steps (action delay)")
    p.add_argument("--between", nargs=2, metavar=("A", "B"),
                   help="two endpoint groups, e.g. swarm-agent/2 system")
    p.add_argument("--keys", nargs="+", help="key patterns, e.g. radio/robot/*/report")
    p.add_argument("--duration", type=int, help="steps until the fault heals itself")
    p.set_defaults(func=cmd_fault)
