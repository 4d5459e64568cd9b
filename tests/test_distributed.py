"""The distributed runtime as separate processes (``swarmrt up``), against the in-process run.

Same config and seed: the distributed run (router, sim, system agent, swarm-agent pool,
robots, each its own OS process over Zenoh) produces the in-process run's coverage.csv and
events.csv step for step, healthy and under an emulated radio impairment; result.json counts
every message per link class the way lockstep says it must; a run leaves no process behind;
Ctrl-C stops it at once with a partial result; two runs at once do not collide.

The helpers here (:class:`Run`, :func:`small_config`, ...) are shared by test_failover.py and
test_fuzz.py.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from swarmrt.runtime.bus import codec, fields
from swarmrt.runtime.bus.keys import Keys
from swarmrt.runtime.bus.security import TlsFiles
from swarmrt.runtime.bus.transport import ZenohBus
from swarmrt.runtime.config import from_dict

ROOT = Path(__file__).resolve().parents[1]
RUN_TIMEOUT = 300.0
"""Seconds a run may go without any sign of progress (a new step, a line in a log) before a
test gives up on it: a run that is still making progress is not stuck, however loaded the
machine is."""

CALM = {"step_timeout": 60.0}
"""For a run in which no step may time out (the in-process trajectory, exact counts, a
death that must not make the sim wait) just because a loaded machine took seconds for it
(the default is 5 s)."""

pytestmark = pytest.mark.slow


# -- helpers (shared with test_failover.py and test_fuzz.py) ----------------------------------


def small_config(steps: int = 120, robots: int = 4, **sections: dict[str, Any]) -> dict:
    """A small distributed run: a cave map, Method B, a pool of 3 swarm agents."""
    cfg: dict[str, Any] = {
        "run": {"env": "cave:1", "robots": robots, "steps": steps, "method": "B", "seed": 3},
        "system": {"swarm_agents": 2},
        "runtime": {"ready_timeout": 120.0},
    }
    for name, values in sections.items():
        if name == "impairment":
            cfg["impairment"] = values
        else:
            cfg.setdefault(name, {}).update(values)
    return cfg


def toml_value(value: Any) -> str:
    """A TOML value: JSON for scalars and lists, an inline table for a dict."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    return json.dumps(value)


def to_toml(cfg: dict) -> str:
    """The config as TOML (scalars, lists, inline tables and [[impairment]] tables are all it
    needs)."""
    lines: list[str] = []
    for section, values in cfg.items():
        tables = values if section == "impairment" else [values]
        for table in tables:
            lines.append(f"[[{section}]]" if section == "impairment" else f"[{section}]")
            lines += [f"{key} = {toml_value(value)}" for key, value in table.items()]
    return "\n".join(lines) + "\n"


def run_inproc(cfg: dict, out: Path) -> dict:
    """The same config in one process (the reference); returns result.json."""
    from swarmrt.runtime.run import run_episode

    conf = from_dict({**cfg, "run": {**cfg["run"], "mode": "inproc"}})
    return run_episode(conf, out, rerun="off")


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def processes() -> dict[int, str]:
    """Every process's pid and command line."""
    out = subprocess.run(["ps", "-ww", "-eo", "pid=,args="], capture_output=True, text=True,
                         check=True).stdout
    procs = {}
    for line in out.splitlines():
        pid, _, args = line.strip().partition(" ")
        procs[int(pid)] = args
    return procs


def _ignore_sigint() -> None:
    """Start with SIGINT ignored, as a shell starts a background job (``cmd &``)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _mtime(path: Path) -> float:
    """A file's modification time, 0 for none: a directory, or a file gone since it was
    listed (the launcher writes its files as a temporary file renamed into place)."""
    try:
        return path.stat().st_mtime if path.is_file() else 0.0
    except FileNotFoundError:
        return 0.0


class Run:
    """One ``swarmrt up`` in a subprocess, watched over its own Zenoh session. ``tty``: its
    stderr is a terminal (a pseudo-terminal copied into the stderr file), as a person's."""

    def __init__(self, cfg: dict, out: Path, *args: str, env: dict | None = None,
                 command: tuple[str, ...] = ("up",), tty: bool = False,
                 sigint_ignored: bool = False) -> None:
        self.cfg = cfg
        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        (out / "run.json").unlink(missing_ok=True)
        config = out.parent / f"{out.name}.toml"
        config.write_text(to_toml(cfg))
        self.stdout = out.parent / f"{out.name}.stdout"
        self.stderr = out.parent / f"{out.name}.stderr"
        terminal = _Terminal(self.stderr) if tty else None
        with open(self.stdout, "wb") as so, open(self.stderr, "wb") as se:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "swarmrt.runtime.cli", *command, "--config", str(config),
                 "--out", str(out), "--rerun", "off", *args],
                cwd=ROOT, stdout=so, stderr=se if terminal is None else terminal.child,
                stdin=subprocess.DEVNULL, env={**os.environ, **(env or {})},
                preexec_fn=_ignore_sigint if sigint_ignored else None)
        if terminal is not None:
            terminal.follow()
        self.started = time.monotonic()
        self.last_step_at = self.started
        self.bus: ZenohBus | None = None
        self.step = -1
        self.step_times: dict[int, float] = {}
        self.lock = threading.Lock()
        self.info: dict[str, Any] = {}

    # -- while it runs

    def last_progress(self) -> float:
        """When (time.monotonic) the run last showed progress: a new step of the sim's clock,
        or a write to one of its logs or outputs (start-up and shutdown write logs)."""
        newest = max((_mtime(p) for p in (*self.out.rglob("*"), self.stderr)), default=0.0)
        return max(self.started, self.last_step_at, time.monotonic() - (time.time() - newest))

    def stalled(self, patience: float) -> bool:
        """Whether the run has shown no progress for ``patience`` seconds."""
        return time.monotonic() - self.last_progress() > patience

    def connect(self, timeout: float = RUN_TIMEOUT) -> dict[str, Any]:
        """Wait for run.json (every child started), then follow the sim's clock."""
        path = self.out / "run.json"
        while not path.exists():
            if self.proc.poll() is not None:
                pytest.fail(f"swarmrt up exited with {self.proc.returncode} before starting: "
                            f"{self.stderr.read_text()}")
            if self.stalled(timeout):
                pytest.fail(f"run.json did not appear, and nothing happened for {timeout} s")
            time.sleep(0.05)
        self.info = json.loads(path.read_text())
        self.keys = Keys(self.info["run_id"])
        tls = TlsFiles.from_dir(self.info["tls"]) if "tls" in self.info else None  # --secure
        self.bus = ZenohBus(self.info["endpoint"], tls=tls)
        self.bus.subscribe(self.keys.clock(), self._on_clock)
        return self.info

    def _on_clock(self, _key: str, payload: bytes) -> None:
        try:
            step = codec.decode(payload, "clock")["step"]
        except fields.Rejected:
            return
        with self.lock:
            if self.step < 0 or step == self.step + 1:  # the sim's, in order (not a fuzzer's)
                self.step_times[step] = self.last_step_at = time.monotonic()
                self.step = step

    def wait_step(self, step: int, timeout: float = RUN_TIMEOUT) -> int:
        """Wait until the sim has opened ``step``; returns the step it is at. Fails when the
        run shows no progress for ``timeout`` seconds."""
        checked = time.monotonic()
        while self.step < step:
            if self.proc.poll() is not None:
                pytest.fail(f"the run ended (exit {self.proc.returncode}) before step {step}: "
                            f"{self.stderr.read_text()[-2000:]}")
            if time.monotonic() - checked > 1.0:  # scanning the outputs is not free
                checked = time.monotonic()
                if self.stalled(timeout):
                    pytest.fail(f"step {step} not reached: no progress for {timeout} s "
                                f"(at step {self.step})")
            time.sleep(0.005)
        return self.step

    def pids(self) -> dict[int, str]:
        """The run's processes now: their command lines name its run id or its endpoint."""
        marks = (self.info["run_id"], self.info["endpoint"])
        return {pid: args for pid, args in processes().items()
                if any(m in args for m in marks) and pid != os.getpid()}

    def pid_of(self, role: str) -> int:
        """The pid of one role: robot-3, swarm-agent-0, system-agent, sim, router."""
        kind, _, index = role.rpartition("-") if role[-1].isdigit() else (role, "", "")
        flag = {"robot": "--id", "swarm-agent": "--index"}.get(kind)
        for pid, args in self.pids().items():
            argv = args.split()
            if "swarmrt.runtime.cli" not in argv or kind not in argv:
                continue
            if flag is None or (flag in argv and argv[argv.index(flag) + 1] == index):
                return pid
        raise AssertionError(f"no process of {role} in {self.pids()}")

    # -- after

    def wait(self, timeout: float = RUN_TIMEOUT) -> int:
        """Wait for ``swarmrt up`` to exit; returns its exit code. Fails when the run shows
        no progress for ``timeout`` seconds."""
        while True:
            try:
                code = self.proc.wait(timeout=1.0)
                break
            except subprocess.TimeoutExpired:
                if self.stalled(timeout):
                    self.proc.send_signal(signal.SIGINT)
                    self.proc.wait(30)
                    pytest.fail(f"the run made no progress for {timeout} s (at step "
                                f"{self.step})")
        self.close()
        return code

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
            self.bus = None

    def stop(self) -> None:
        """Make sure nothing of this run outlives the test (a failed one included): Ctrl-C
        to the launcher, then SIGKILL to whatever is left of it."""
        self.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for pid in (self.pids() if self.info else {}):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGKILL)

    def result(self) -> dict[str, Any]:
        return json.loads((self.out / "result.json").read_text())

    def log(self, role: str) -> str:
        return (self.out / "logs" / f"{role}.log").read_text()

    def logs(self) -> dict[str, str]:
        return {p.stem: p.read_text() for p in sorted((self.out / "logs").glob("*.log"))}


class _Terminal:
    """A pseudo-terminal of 120 columns whose output is copied into ``path``."""

    def __init__(self, path: Path) -> None:
        import fcntl
        import pty
        import struct
        import termios

        self.path = path
        self.master, self.child = pty.openpty()
        fcntl.ioctl(self.child, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
        attrs = termios.tcgetattr(self.child)
        attrs[1] &= ~termios.OPOST  # the bytes as written: no \r or \n translated
        termios.tcsetattr(self.child, termios.TCSANOW, attrs)

    def follow(self) -> None:
        """Copy what the child writes until it closes its end (in a thread)."""
        os.close(self.child)  # the child holds its own copy

        def copy() -> None:
            with open(self.path, "ab") as out:
                while True:
                    try:
                        data = os.read(self.master, 4096)
                    except OSError:  # EIO: every writer has closed
                        break
                    if not data:
                        break
                    out.write(data)
                    out.flush()
            os.close(self.master)

        threading.Thread(target=copy, daemon=True).start()


def launcher(tmp_path: Path):
    """The body of the ``start`` fixture (test_failover.py has one too)."""
    runs: list[Run] = []

    def make(cfg: dict, *args: str, name: str = "run") -> Run:
        runs.append(Run(cfg, tmp_path / name, *args))
        return runs[-1]

    yield make
    for run in runs:
        run.stop()


@pytest.fixture
def start(tmp_path):
    """``start(cfg, *args)``: a :class:`Run` in tmp_path, stopped at the end of the test."""
    yield from launcher(tmp_path)


def assert_gone(pids: dict[int, str], timeout: float = 10.0) -> None:
    """Every one of ``pids`` has exited (and was reaped)."""
    deadline = time.monotonic() + timeout
    while True:
        alive = {pid: args for pid, args in pids.items() if pid in processes()}
        if not alive or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert not alive, f"processes left behind: {alive}"


def no_tracebacks(logs: dict[str, str]) -> None:
    """No role log holds a traceback (conftest's ``no_role_raised`` checks every test's runs
    too; this says which, in the test that looks)."""
    bad = {role: text for role, text in logs.items() if "Traceback" in text}
    assert not bad, f"tracebacks in {sorted(bad)}: {next(iter(bad.values()), '')[-3000:]}"


# -- equivalence, accounting, shutdown --------------------------------------------------------

STOP_STEPS = 200
"""Steps a run may still take between a stop signal and its stop (the launcher passes it on
as SIGTERM to the sim, which stops at the next step boundary): ~1 s at full speed, against
the thousands a run that did not stop would go on for."""

IMPAIRED = [{"loss": 0.3}, {"delay": 3}]


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """A healthy and an impaired distributed run, started at the same time (so this is also
    the two-runs-at-once test), one by ``swarmrt up``, one by ``swarmrt run --mode
    distributed``, and the in-process run of each config."""
    base = tmp_path_factory.mktemp("distributed")
    cfgs = {"healthy": small_config(runtime=CALM),
            "impaired": small_config(runtime=CALM, impairment=IMPAIRED)}
    commands = {"healthy": ("up",), "impaired": ("run", "--mode", "distributed")}
    runs = {name: Run(cfg, base / name, command=commands[name]) for name, cfg in cfgs.items()}
    seen: dict[str, dict[int, str]] = {}
    try:
        for name, run in runs.items():
            run.connect()  # run.json is written once every child is started
            seen[name] = run.pids()
        codes = {name: run.wait() for name, run in runs.items()}
    finally:
        for run in runs.values():
            run.stop()
    ref = {name: run_inproc(cfg, base / f"{name}-inproc") for name, cfg in cfgs.items()}
    return runs, codes, seen, ref, base


@pytest.mark.parametrize("name", ["healthy", "impaired"])
def test_same_trajectory_as_inproc(pair, name):
    runs, codes, _, ref, base = pair
    run = runs[name]
    assert codes[name] == 0, run.stderr.read_text()
    result = run.result()
    assert result["mode"] == "distributed" and not result["partial"]
    assert result["steps"] == run.cfg["run"]["steps"] == ref[name]["steps"]
    # no live fault: config.json is what reproduces it (no replay.json), in every mode
    assert (result["replay"], result["reproducible"]) == ("config.json", True)
    assert (ref[name]["replay"], ref[name]["reproducible"]) == ("config.json", True)
    assert not (run.out / "replay.json").exists()
    assert (run.out / "coverage.csv").read_text() == \
        (base / f"{name}-inproc" / "coverage.csv").read_text()
    assert (run.out / "events.csv").read_text() == \
        (base / f"{name}-inproc" / "events.csv").read_text()
    cells = [int(r["explored_cells"]) for r in rows(run.out / "coverage.csv")]
    assert cells[-1] > cells[0], "nothing explored: the comparison would be vacuous"
    assert result["final_exploration_rate"] == ref[name]["final_exploration_rate"]
    assert result["collisions"] == ref[name]["collisions"]
    assert result["failed_robots"] == []
    no_tracebacks(run.logs())


@pytest.mark.parametrize("name", ["healthy", "impaired"])
def test_lockstep_accounting(pair, name):
    """Each publisher publishes exactly one message per step per key it owns; the receivers
    account each copy they needed as delivered or dropped (by the impairment), nothing is
    lost in a run without faults, and the counts are the in-process run's where both count
    the same thing."""
    runs, _, _, ref, _ = pair
    run = runs[name]
    cfg, result = run.cfg, run.result()
    n, steps, pool = cfg["run"]["robots"], cfg["run"]["steps"], cfg["system"]["swarm_agents"] + 1
    links, inproc = result["links"], ref[name]["links"]
    events = rows(run.out / "events.csv")
    assert not [e for e in events if e["kind"] in ("branch", "merge")], \
        "one swarm throughout is what the exact counts below assume"
    for link in ("body", "radio", "control"):
        assert set(links[link]) == {"sent", "delivered", "dropped", "lost"}
        assert links[link]["lost"] == 0, f"{link} messages lost in a run without faults"
    assert links["body"]["sent"] == 2 * n * steps  # obs and cmd, one per robot per step
    assert links["control"]["sent"] == (steps + 1) + (pool + 1) * steps  # clocks, done
    # reports, plans, one swarm's cmd and stats; the same messages in both modes
    assert links["radio"]["sent"] == n * steps + steps + 2 * steps == inproc["radio"]["sent"]
    # every copy a receiver needed, accounted by the receiver as in-process
    assert links["radio"]["delivered"] == inproc["radio"]["delivered"] > 0
    assert links["radio"]["dropped"] == inproc["radio"]["dropped"]
    if name == "healthy":
        assert links["radio"]["dropped"] == 0
    else:
        total = links["radio"]["delivered"] + links["radio"]["dropped"]
        assert links["radio"]["dropped"] > 0
        assert 0.2 < links["radio"]["dropped"] / total < 0.4  # 30% i.i.d. loss
    assert all(not kinds for kinds in result["rejected"].values())


def test_two_runs_at_once_and_nothing_left_behind(pair):
    """No fixed ports: both runs of the fixture ran at the same time on their own routers,
    each exited 0, and every process of either is gone."""
    runs, codes, seen, _, _ = pair
    assert codes == {"healthy": 0, "impaired": 0}
    assert runs["healthy"].info["endpoint"] != runs["impaired"].info["endpoint"]
    assert runs["healthy"].info["run_id"] != runs["impaired"].info["run_id"]
    for name, run in runs.items():
        n, pool = run.cfg["run"]["robots"], run.cfg["system"]["swarm_agents"] + 1
        roles = sum("swarmrt.runtime.cli" in args for args in seen[name].values())
        assert roles == n + pool + 3, seen[name]  # + router, sim, system agent
        assert_gone(seen[name])
        assert run.pids() == {}


def test_ctrl_c_stops_a_launcher_started_with_sigint_ignored(tmp_path):
    """``swarmrt up &`` from a script starts with SIGINT ignored (and Python then leaves it
    so); ``kill -INT`` still stops the run, with its partial result."""
    run = Run(small_config(steps=5000), tmp_path / "run", sigint_ignored=True)
    try:
        run.connect()
        run.wait_step(20)
        run.proc.send_signal(signal.SIGINT)
        assert run.wait(timeout=RUN_TIMEOUT) == 130, run.stderr.read_text()[-2000:]
        assert run.result()["partial"] is True
    finally:
        run.stop()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_stop_signal_stops_everything_with_a_partial_result(start, sig):
    """Ctrl-C (SIGINT), ``kill`` (SIGTERM) or a closed terminal (SIGHUP) to the launcher: the
    sim stops at the step boundary and writes what it has, every child is reaped within
    seconds (none left re-parented to init), run.json gets its exit and end, every role heard
    the final clock and exited by itself, and the command exits 128 + the signal."""
    cfg = small_config(steps=5000, runtime={"checkpoint_every": 5000})
    run = start(cfg)
    run.connect()
    run.wait_step(40)
    pids = run.pids()
    assert len(pids) == cfg["run"]["robots"] + 3 + 3
    sent, at = time.monotonic(), run.step
    run.proc.send_signal(sig)
    code = run.wait(timeout=RUN_TIMEOUT)
    took = time.monotonic() - sent
    err = run.stderr.read_text()
    assert code == 128 + sig, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"swarmrt up: interrupted ({signal.Signals(sig).name}); partial "
                           "result ("), last
    # at once is in steps (result.json's, below: a loaded machine steps slower); the time is
    # a hang guard, and that no child had to be killed is in what the launcher reports
    assert took < 60.0, f"the stop took {took:.1f} s"
    assert "exited with code" not in err, err
    assert_gone(pids, timeout=2.0)
    assert run.pids() == {}
    result = run.result()
    print(f"stopped {result['steps'] - at} steps after the signal")  # pytest -s shows it
    assert result["partial"] is True and 40 <= result["steps"] <= at + STOP_STEPS
    assert f"({result['steps']} of 5000 steps)" in last
    assert len(rows(run.out / "coverage.csv")) == result["steps"] + 1
    assert (run.out / "final_map.png").stat().st_size > 0  # of the steps done
    info = json.loads((run.out / "run.json").read_text())
    assert info["exit"] == 128 + sig and info["ended_at"] > 0
    assert "stopped (SIGTERM)" in run.log("sim")
    logs = run.logs()
    no_tracebacks(logs)
    assert not [role for role, text in logs.items() if "simulator is gone" in text]


# -- exact or degraded ------------------------------------------------------------------------


def test_a_role_delayed_at_start_costs_no_step(start):
    """A robot held (SIGSTOP) while the run starts: step 0 waits for its probe answers, so
    no step times out and the run is labelled exact. (The hold is longer than a step timeout,
    and at most 3 s, so that the robot's Zenoh session keeps its lease; the timeout is no
    shorter than that allows, as any step of a loaded machine's run may take a second.)"""
    run = start(small_config(steps=60, runtime={"step_timeout": 2.0, "ready_timeout": 120.0}))
    run.connect()
    pid = run.pid_of("robot-2")
    os.kill(pid, signal.SIGSTOP)
    try:
        if run.step >= 0:
            pytest.skip("the run had begun before the robot could be held")
        time.sleep(3.0)  # one and a half step timeouts
        assert run.step < 0, "step 0 began without the held robot"
    finally:
        os.kill(pid, signal.SIGCONT)
    assert run.wait() == 0, run.stderr.read_text()
    result = run.result()
    assert result["lockstep"] == "exact", result["lockstep_issues"]
    assert result["lockstep_issues"] == []
    assert sum(link["lost"] for link in result["links"].values()) == 0
    assert "WARNING: lockstep degraded" not in run.stdout.read_text()


def test_a_role_stalled_mid_run_makes_the_run_degraded_and_says_which(start):
    """A robot held for a few step timeouts mid-run: the sim stops waiting for it, and
    result.json, the CLI summary and the issues name the step, the key and the robot."""
    run = start(small_config(steps=80, runtime={"step_timeout": 1.0}))
    run.connect()
    run.wait_step(20)
    pid = run.pid_of("robot-2")
    os.kill(pid, signal.SIGSTOP)
    held_at = run.step
    time.sleep(3.0)  # three step timeouts, and short of the robot's Zenoh lease
    os.kill(pid, signal.SIGCONT)
    assert run.wait() == 0, run.stderr.read_text()
    result = run.result()
    assert result["lockstep"] == "degraded"
    # (a loaded machine may make another step late too: the held robot's is the one sought)
    late = [i for i in result["lockstep_issues"] if i["kind"] == "late" and i["what"] == "cmd"
            and "robot/2" in i["roles"] and i["step"] >= held_at]
    assert late, result["lockstep_issues"]
    assert not late[0]["expected"] and result["lockstep_unexpected"] >= 1
    warning = [line for line in run.stdout.read_text().splitlines() if "WARNING" in line]
    assert warning and "lockstep degraded" in warning[0]
    # it names the first issue: the held robot's, unless load made an earlier step late too
    first = next(i for i in result["lockstep_issues"] if not i["expected"])
    assert (f"first at step {first['step']} ({first['kind']} {first['what']} of "
            f"{first['roles'][0]}") in warning[0], warning[0]


# -- the geometry radio ---------------------------------------------------------------------

# a weak radio (the base station hears only within ~1 m) so that the small run's robots walk
# out of range and back: the link state the sim publishes decides real drops
WEAK_RADIO = [{"geometry": {"swarm_agents": "base", "tx_power_dbm": -50.0, "max_range": 1.2}}]


def test_the_geometry_radio_gives_the_in_process_trajectory(tmp_path):
    """The receivers cannot see the map: the sim's clock carries each step's link state, and
    every process decides each copy from it as the in-process run does from its world."""
    cfg = small_config(steps=150, runtime=CALM, impairment=WEAK_RADIO)
    run = Run(cfg, tmp_path / "geometry", command=("run", "--mode", "distributed"))
    try:
        code = run.wait()
    finally:
        run.stop()
    assert code == 0, run.stderr.read_text()
    ref = run_inproc(cfg, tmp_path / "inproc")
    for name in ("coverage.csv", "events.csv"):
        assert (run.out / name).read_text() == (tmp_path / "inproc" / name).read_text()
    links = run.result()["links"]["radio"]
    assert links["dropped"] == ref["links"]["radio"]["dropped"] > 0
    assert links["delivered"] == ref["links"]["radio"]["delivered"]
    no_tracebacks(run.logs())


def test_a_router_that_exits_at_start_is_named_with_its_logs_last_line(tmp_path: Path,
                                                                        monkeypatch) -> None:
    """A router that cannot start (a damaged certificate, a taken port) exits within
    milliseconds: the launcher says so at once, with the reason from its log, and starts no
    other role, instead of 'nothing listens' after a timeout."""
    from swarmrt.runtime.roles import launcher

    plan = launcher.Launcher._plan_children

    def failing_router(self) -> None:
        plan(self)
        self.children["router"].argv = [sys.executable, "-c", (
            "import sys; print('INFO starting'); "
            "print('ERROR section end \"CERTIFICATE\" missing'); sys.exit(3)")]

    monkeypatch.setattr(launcher.Launcher, "_plan_children", failing_router)
    run = launcher.Launcher(from_dict(small_config()), tmp_path / "out", rerun="off")
    started = time.monotonic()
    with pytest.raises(launcher.RunFailed) as info:
        run.run()
    message = str(info.value)
    assert message.startswith("the router exited with code 3 before it listened on tcp/")
    assert 'ERROR section end "CERTIFICATE" missing' in message and "router.log" in message
    assert time.monotonic() - started < launcher.ROUTER_START
    assert [c.role for c in run.children.values() if c.proc is not None] == ["router"]
    assert not (tmp_path / "out" / "run.json").exists()
