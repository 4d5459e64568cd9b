"""``swarmrt up`` (and ``run --mode distributed``): the local swarm of processes.

Starts a Zenoh router on a free 127.0.0.1 port (and waits for the router's own word that it
listens there: a port another process took first is replaced by another), the sim, the
system agent, the swarm-agent pool (one more than the most swarms, so a standby can take
over), N robot processes and the telemetry bridge, each with its own log in ``OUT/logs/``;
waits for the episode to end; and shuts everything down: at the end, on Ctrl-C, SIGTERM or
SIGHUP (all three the same way: the sim writes its partial result, every child is reaped,
the command exits 128 + the signal), and when the sim or the router dies. When another
child dies the launcher says which role and where its log is; the run goes on
(failover), and with ``restart_crashed`` the role is started again.

``OUT/run.json`` names the run's endpoint and id, so ``swarmrt fault --run OUT`` and
``swarmrt status --run OUT`` can reach it while it runs; when the run is over the launcher adds
``ended_at`` and ``exit`` to it, so those commands can say so instead of trying to connect.

With a :class:`swarmrt.runtime.progress.Progress`, the launcher follows the sim's ``status``
messages over a session of its own (in a secure run, with the operator's certificate) and
shows the run's progress (step, steps/s, R, swarms, live faults, ETA, and a role the step is
waiting for): a live line on a terminal, a plain line every few seconds elsewhere. Its own
notes (a role that crashed, ...) are written above that line.

With ``keys`` (``swarmrt up --secure``) the router listens on TLS, admits only certificates of
the keys' CA and loads the access control of this run; each child gets its own certificate
directory (``SWARMRT_TLS``) and nothing else, and run.json names the operator's. Without, the
launcher says that any local process can join the run.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarmrt.agents.policy import policy_for
from swarmrt.runtime.bus.security import OBSERVER, TLS_ENV
from swarmrt.runtime.config import RunConfig
from swarmrt.runtime.interrupt import Interrupted, exit_code, stop_signals
from swarmrt.runtime.progress import Progress

STOP_GRACE = 5.0
"""Seconds a child has between SIGTERM and SIGKILL."""
ROUTER_START = 120.0
"""Seconds a router that is still running may take to report that it listens (a loaded machine
imports zenoh slowly); one that exits, or reports that it cannot listen, is reported at once."""
ROLE_GRACE = 3.0
"""Seconds the roles have to exit by themselves once the sim is gone (they see its final
clock or its token vanish, and say so in their logs) before they are stopped."""


class RunFailed(RuntimeError):
    """The run ended without a complete result (the sim died or wrote nothing)."""


ROLE_PYTHON_FLAGS = ("-P",)
"""Children run ``python -P -m swarmrt.runtime.cli``: -P keeps the current directory off
``sys.path``, so a folder there named like one of ours (``runtime/``, ``swarmrt/``) cannot
change what a role imports."""
JIT_ROLES = ("sim", "swarm-agent")
"""Roles whose kernels run for many robots per step and are worth compiling; the others
(one robot each, the system agent, router, telemetry) run without numba (see swarmrt.sim.jit)."""


@dataclass
class Child:
    """One role process."""

    role: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None
    restarts: int = 0
    reported: bool = False
    tls: str | None = None
    """Its certificate directory under the run's keys (secure runs)."""


@dataclass
class Launcher:
    """Starts, watches and stops the processes of one distributed run."""

    cfg: RunConfig
    out_dir: Path
    rerun: str = "save"
    url: str | None = None
    run_id: str = field(default_factory=lambda: f"run-{uuid.uuid4().hex[:8]}")
    children: dict[str, Child] = field(default_factory=dict)
    keys: Path | None = None
    """The run's certificates (``swarmrt keys`` layout): a secure run; None: plain."""
    progress: Progress | None = None

    def __post_init__(self) -> None:
        if self.keys is not None:
            self.keys = Path(self.keys).resolve()
        self.endpoint = self._free_endpoint()
        self.logs = self.out_dir / "logs"
        self.config_path = self.out_dir / "config.json"
        self.pool = self.cfg.system.swarm_agents + 1

    # -- processes ------------------------------------------------------------------------

    def _free_endpoint(self) -> str:
        """The router's endpoint: a 127.0.0.1 port the OS reports free (``tls/`` when
        secure). Free now, not for sure when the router binds it: see _start_router."""
        from swarmrt.runtime.bus.transport import free_tcp_endpoint

        endpoint = free_tcp_endpoint()
        return endpoint if self.keys is None else "tls/" + endpoint.removeprefix("tcp/")

    def _base(self, command: str) -> list[str]:
        return [sys.executable, *ROLE_PYTHON_FLAGS, "-m", "swarmrt.runtime.cli", command]

    def _connect(self) -> list[str]:
        return ["--connect", self.endpoint, "--run-id", self.run_id,
                "--config", str(self.config_path)]

    def _plan_children(self) -> None:
        add = self._add
        router = [*self._base("router"), "--listen", self.endpoint]
        if self.keys is not None:  # the access control of this run's roles
            router += ["--run-id", self.run_id, "--config", str(self.config_path)]
        add("router", router, "router")
        add("sim", self._base("sim") + self._connect() + ["--out", str(self.out_dir),
                                                          "--pool", str(self.pool)], "sim")
        add("system-agent", self._base("system-agent") + self._connect(), "system")
        for k in range(self.pool):
            add(f"swarm-agent-{k}", self._base("swarm-agent") + self._connect()
                + ["--index", str(k)], f"swarm-agent-{k}")
        for i in range(self.cfg.run.robots):
            add(f"robot-{i}", self._base("robot") + self._connect() + ["--id", str(i)],
                f"robot-{i}")
        if self.rerun != "off":
            argv = self._base("telemetry") + self._connect() + ["--out", str(self.out_dir),
                                                                 "--rerun", self.rerun]
            if self.url:
                argv += ["--url", self.url]
            add("telemetry", argv, "telemetry")

    def _add(self, role: str, argv: list[str], tls: str) -> None:
        self.children[role] = Child(role, argv, self.logs / f"{role}.log",
                                    tls=tls if self.keys is not None else None)

    def _start(self, child: Child, ready_fd: int | None = None, append: bool = False) -> None:
        """Start ``child``, its output into its log (appended to after a restart, or with
        ``append``); ``ready_fd``: the write end of the pipe the router reports on."""
        from swarmrt.runtime.roles.router import READY_FD_ENV

        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop(TLS_ENV, None)
        env.pop(READY_FD_ENV, None)
        if ready_fd is not None:
            env[READY_FD_ENV] = str(ready_fd)
        if child.tls is not None:
            env[TLS_ENV] = str(self.keys / child.tls)  # its own certificate, nobody else's
        if not child.role.startswith(JIT_ROLES):
            env["SWARMRT_JIT"] = "0"  # no numba import: ~36 MB instead of ~200 MB per process
        mode = "ab" if child.restarts or append else "wb"
        log = open(child.log_path, mode)  # noqa: SIM115 - the child owns it from here
        child.proc = subprocess.Popen(child.argv, stdout=log, stderr=subprocess.STDOUT, env=env,
                                      stdin=subprocess.DEVNULL, start_new_session=True,
                                      pass_fds=() if ready_fd is None else (ready_fd,))
        log.close()

    # -- the run --------------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        """Run the episode; returns result.json's content plus the launcher's own timings,
        ``launcher_seconds`` and ``startup_seconds``, which are not written to the file
        (they are this machine's, not the run's)."""
        from swarmrt.runtime.episode.outputs import (  # (matplotlib: not in the role processes)
            clear_outputs,
        )
        from swarmrt.runtime.files import write_atomic

        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.logs.mkdir(exist_ok=True)
        clear_outputs(self.out_dir)  # an earlier run's result.json, coverage.csv, ...
        (self.out_dir / "run.json").unlink(missing_ok=True)  # and its run.json
        write_atomic(self.config_path, json.dumps(self.cfg.to_dict(), indent=2) + "\n")
        launched_at = time.time()
        self._plan_children()
        started = time.perf_counter()
        info = {"run_id": self.run_id, "endpoint": self.endpoint, "launcher_pid": os.getpid(),
                "roles": sorted(self.children)}
        if self.keys is not None:
            info["tls"] = str(self.keys / OBSERVER)  # `swarmrt fault`'s and `status`'s
        code: int | None = None
        interrupted: KeyboardInterrupt | None = None
        with stop_signals():
            try:
                self._start_router()
                info["endpoint"] = self.endpoint  # another port, if the first was taken
                if self.keys is None:
                    print(f"swarmrt: plain mode: any local process can join this run on "
                          f"{self.endpoint} and publish on any key; `swarmrt up --secure` "
                          "gives every role a certificate and the router an access control",
                          file=sys.stderr)
                # Fill the kernel cache before any role starts: a robot's wait for the sim's
                # join answer is bounded by ready_timeout, and on a fresh machine compiling
                # the kernels alone can take longer (a first `make run` lost every robot that
                # way). With the cache warm this costs ~0.4 s.
                warm_up(self.cfg)
                for child in self.children.values():
                    if child.proc is None:
                        self._start(child)
                write_atomic(self.out_dir / "run.json", json.dumps(info, indent=2) + "\n")
                code = self._watch()
            except KeyboardInterrupt as err:  # Ctrl-C, SIGTERM, SIGHUP: the same stop
                code = exit_code(err)
                interrupted = err
            finally:
                if self.progress is not None:
                    self.progress.close()
                self._stop_all()  # also when interrupted: the sim then leaves a partial result
                if (self.out_dir / "run.json").exists():
                    write_atomic(self.out_dir / "run.json", json.dumps(
                        {**info, "ended_at": round(time.time(), 3), "exit": code},
                        indent=2) + "\n")
        result_path = self.out_dir / "result.json"
        sim_log = self.children["sim"].log_path
        if interrupted is not None:
            steps = json.loads(result_path.read_text())["steps"] if result_path.exists() \
                else None
            raise Interrupted(getattr(interrupted, "signum", signal.SIGINT), (
                f"partial result ({steps} of {self.cfg.run.steps} steps) in {self.out_dir}/"
                if steps is not None else f"no result; see {sim_log}")) from None
        if not result_path.exists():
            raise RunFailed(f"the sim exited with code {code} and wrote no result; see "
                            f"{sim_log}")
        result = json.loads(result_path.read_text())
        if code != 0:
            raise RunFailed(f"the sim exited with code {code}; partial results "
                            f"({result['steps']} steps) in {self.out_dir}; see {sim_log}")
        telemetry = self._telemetry_stats()
        if telemetry is not None:  # the sim wrote result.json before the telemetry ended
            result["telemetry"] = telemetry
            write_atomic(result_path, json.dumps(result, indent=2) + "\n")
        result["launcher_seconds"] = round(time.perf_counter() - started, 2)
        if "started_at" in result:
            result["startup_seconds"] = round(result["started_at"] - launched_at, 2)
        return result

    def _start_router(self) -> None:
        """Start the router and wait until it reports that it listens (on the pipe
        ``SWARMRT_READY_FD`` names: its session is open, so the listener at the port is its
        own; a TCP connect would be answered by any process that took the port). The port is
        the launcher's choice, so one taken by another process before the router bound it is
        replaced by another free one, PORT_ATTEMPTS ports in all. RunFailed, naming the
        router's log, when it cannot listen, exits first (with the log's last line), or
        reports nothing within ROUTER_START s."""
        from swarmrt.runtime.bus.transport import PORT_ATTEMPTS

        for attempt in range(1, PORT_ATTEMPTS + 1):
            taken = self._launch_router(append=attempt > 1)
            if taken is None:
                return
            if attempt == PORT_ATTEMPTS:
                raise RunFailed(
                    f"the router could not listen: {PORT_ATTEMPTS} ports the OS reported free "
                    f"were each taken by another process before the router bound them (the "
                    f"last: {self.endpoint}; see {self.children['router'].log_path})")
            self.endpoint = self._free_endpoint()
            self.children.clear()  # every role's --connect names the endpoint
            self._plan_children()

    def _launch_router(self, append: bool) -> str | None:
        """One start of the router: None once it listens, its error when its port was in
        use (it has exited then); RunFailed for anything else."""
        router = self.children["router"]
        read_fd, write_fd = os.pipe()
        try:
            try:
                self._start(router, ready_fd=write_fd, append=append)
            finally:
                os.close(write_fd)  # the router's copy only: its exit is then our EOF
            report = self._router_report(router, read_fd)
        finally:
            os.close(read_fd)
        if report is not None and "listening" in report:
            return None
        if report is None:  # it exited without a word (or closed the pipe)
            try:
                code = router.proc.wait(timeout=STOP_GRACE)
            except subprocess.TimeoutExpired:
                raise RunFailed(f"the router closed its report pipe without saying that it "
                                f"listens on {self.endpoint}; see {router.log_path}") from None
            raise RunFailed(f"the router exited with code {code} before it listened on "
                            f"{self.endpoint}: {last_line(router.log_path)} (see "
                            f"{router.log_path})")
        _wait(router.proc, STOP_GRACE)  # it exits right after it reported
        if router.proc.poll() is None:
            _signal(router.proc, signal.SIGKILL)
        code = router.proc.wait()
        if report.get("in_use") is True:
            return str(report.get("error"))
        raise RunFailed(f"the router exited with code {code} before it listened on "
                        f"{self.endpoint}: {report.get('error')} (see {router.log_path})")

    def _router_report(self, router: Child, fd: int) -> dict[str, Any] | None:
        """The router's one-line JSON report on ``fd``, as soon as it is written; None when
        the router exits (or closes the pipe) without one; RunFailed after ROUTER_START s."""
        deadline = time.monotonic() + ROUTER_START
        data = b""
        while b"\n" not in data:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RunFailed(f"the router did not report that it listens on "
                                f"{self.endpoint} within {ROUTER_START:.0f} s; see "
                                f"{router.log_path}")
            readable, _, _ = select.select([fd], [], [], min(left, 0.5))
            if readable:
                chunk = os.read(fd, 4096)
                if not chunk:
                    break  # EOF: it exited, or closed the pipe
                data += chunk
            elif router.proc.poll() is not None:
                break  # exited, though something else still holds the pipe
        try:
            report = json.loads(data.split(b"\n", 1)[0])
        except ValueError:
            return None
        return report if isinstance(report, dict) else None

    def _telemetry_stats(self) -> dict[str, Any] | None:
        """The telemetry process's counts (its TELEMETRY_STATS file), if it ran and left them."""
        from swarmrt.runtime.roles.telemetry_bridge import TELEMETRY_STATS

        if "telemetry" not in self.children:
            return None
        try:
            stats = json.loads((self.out_dir / TELEMETRY_STATS).read_text())
        except (OSError, ValueError):
            return {"errors": 1, "frames_logged": 0,
                    "detail": f"the telemetry process left no {TELEMETRY_STATS}: see "
                              f"{self.children['telemetry'].log_path}"}
        return stats if isinstance(stats, dict) else None

    def _watch(self) -> int:
        """Poll the children until the sim exits; report (and maybe restart) crashed roles;
        show the progress of the run."""
        from swarmrt.runtime.bus.keys import Keys
        from swarmrt.runtime.bus.transport import ZenohBus
        from swarmrt.runtime.roles.status import StatusWatch

        sim = self.children["sim"]
        router = self.children["router"]
        bus = watch = None
        if self.progress is not None:
            from swarmrt.runtime.bus.security import TlsFiles

            tls = TlsFiles.from_dir(self.keys / OBSERVER) if self.keys is not None else None
            bus = ZenohBus(self.endpoint, tls=tls)
            watch = StatusWatch(bus, Keys(self.run_id))
        shown: dict[str, Any] | None = None
        try:
            while True:
                code = sim.proc.poll()
                if code is not None:
                    return code
                if router.proc.poll() is not None:
                    self._say(f"swarmrt: the router died (exit {router.proc.returncode}); "
                              f"stopping. See {router.log_path}")
                    return 1
                for child in self.children.values():
                    self._check_child(child)
                status = watch.latest() if watch is not None else None
                if status is not None and status is not shown:
                    self._show(status, shown)
                    shown = status
                time.sleep(0.1)
        finally:
            if bus is not None:
                bus.close()

    def _show(self, status: dict[str, Any], shown: dict[str, Any] | None) -> None:
        """Show a new status of the sim's (``shown``: the one shown before)."""
        from swarmrt.runtime.roles.status import progress_figures

        if status["phase"] != "starting" and (shown is None or shown["phase"] == "starting"):
            self.progress.begin()  # rate and ETA from step 0, not from the start-up
        self.progress.update_to(status["step"], **progress_figures(status))

    def _say(self, text: str) -> None:
        """A note of the launcher's on stderr (above the progress line, if any)."""
        if self.progress is not None:
            self.progress.write(text)
        else:
            print(text, file=sys.stderr)

    def _check_child(self, child: Child) -> None:
        if child.role in ("sim", "router") or child.proc is None:
            return
        code = child.proc.poll()
        if code is None or child.reported:
            return
        if code == 0:  # it saw the final clock: its episode is over
            child.reported = True
            return
        self._say(f"swarmrt: {child.role} exited with code {code}; see {child.log_path}")
        if self.cfg.runtime.restart_crashed:
            child.restarts += 1
            self._say(f"swarmrt: restarting {child.role} (restart {child.restarts})")
            self._start(child)
        else:
            child.reported = True

    def _stop_all(self) -> None:
        """Stop everyone: a sim still running first (SIGTERM: it writes its partial result
        and the final clock), then give the roles a moment to exit by themselves (and the
        telemetry to finish its file), then TERM, then KILL. A second Ctrl-C (SIGTERM, SIGHUP)
        kills at once."""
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


def last_line(log: Path, limit: int = 300) -> str:
    """The last non-empty line of a log (cut to ``limit`` characters), or what is missing."""
    try:
        lines = [line for line in log.read_text(errors="replace").splitlines() if line.strip()]
    except OSError as err:
        return f"its log cannot be read ({err.strerror})"
    return lines[-1].strip()[:limit] if lines else "its log is empty"


def _signal(proc: subprocess.Popen, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, sig)


def _wait(proc: subprocess.Popen, timeout: float) -> None:
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=timeout)


def warm_up(cfg: RunConfig) -> None:
    """Compile (or load) every numba kernel once here, so the children find them cached."""
    from swarmrt.runtime.episode.fast import FastRunner
    from swarmrt.sim.maps import resolve_env

    FastRunner(cfg, resolve_env(cfg.run.env), [cfg.run.seed], record=False).run(2)


def run_distributed(cfg: RunConfig, out_dir: Path, rerun: str | None = None,
                    url: str | None = None, keys: Path | None = None,
                    progress: Progress | None = None) -> dict[str, Any]:
    """One distributed episode; returns result.json's content. ``rerun`` and ``url``
    (default: the config's ``[telemetry]``) tell the telemetry process where frames go,
    checked here first. ``keys``: a secure run with
    the certificates of that directory (``swarmrt keys``); ``progress``: where to show the
    run's progress (None: nowhere).

    A Method C config's policy file is read here first, so that a missing or stale policy is
    one clear error before any process starts (each agent process reads it again).
    """
    from swarmrt.runtime.telemetry.sink import check_sink

    if cfg.run.method == "C":
        policy_for(cfg)
    rerun, url = rerun or cfg.telemetry.rerun, url or cfg.telemetry.url or None
    check_sink(rerun, url, cfg.telemetry.decimation)  # the telemetry process would refuse it
    return Launcher(cfg, Path(out_dir), rerun=rerun, url=url, keys=keys,
                    progress=progress).run()
