"""The distributed runtime as a user runs it: `swarmrt up`, with faults, kills and garbage.

Each test starts a whole local swarm of processes (router, sim, system agent, swarm-agent
pool, robots) on free 127.0.0.1 ports, so they are slow-ish; they are kept small.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarmrt.runtime.bus import codec, fields
from swarmrt.runtime.cli import main

pytestmark = pytest.mark.slow

SWARMRT = [sys.executable, "-m", "swarmrt.runtime.cli"]
SMALL = ["--env", "A", "--method", "B", "--robots", "12", "--rerun", "off"]


def _coverage(out: Path) -> list[str]:
    return [",".join(row.split(",")[:2]) for row in (out / "coverage.csv").read_text().split()]


def _events(out: Path, kinds: tuple[str, ...] = ("branch", "merge", "join", "lost")) -> list:
    rows = (out / "events.csv").read_text().splitlines()[1:]
    return [r for r in rows if r.split(",")[1] in kinds]


def _config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "run.toml"
    path.write_text(text)
    return path


def _inproc(out: Path, steps: int, config: Path | None = None) -> None:
    extra = ["--config", str(config)] if config else []
    assert main(["run", "--mode", "inproc", *SMALL, "--steps", str(steps), "--out", str(out),
                 *extra]) == 0


def _up(out: Path, steps: int, config: Path | None = None,
        args: list[str] = SMALL) -> subprocess.Popen:
    extra = ["--config", str(config)] if config else []
    return subprocess.Popen([*SWARMRT, "up", *args, "--steps", str(steps), "--out", str(out),
                             *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


PATIENCE = 240.0
"""Seconds a run may go without progress (a write to one of its logs or outputs) before a
test gives up on it: a run that is still making progress is not stuck, however loaded the
machine is."""


def _last_write(out: Path) -> float:
    return max((p.stat().st_mtime for p in out.rglob("*") if p.is_file()), default=0.0)


def _finish(proc: subprocess.Popen, out: Path) -> str:
    """Wait for ``swarmrt up`` to exit 0, for as long as its run makes progress; its stderr
    (and its stdout in ``proc.stdout_text``)."""
    quiet_since, seen = time.monotonic(), _last_write(out)
    while True:
        try:
            proc.stdout_text, err = proc.communicate(timeout=2.0)
            break
        except subprocess.TimeoutExpired:
            if _last_write(out) != seen:
                quiet_since, seen = time.monotonic(), _last_write(out)
            elif time.monotonic() - quiet_since > PATIENCE:
                proc.kill()
                proc.communicate()
                raise AssertionError(f"the run in {out} made no progress for {PATIENCE} s") \
                    from None
    assert proc.returncode == 0, err[-2000:]
    return err


def _wait_for_step(out: Path, step: int) -> dict:
    """Wait until the sim's checkpoint (every 100 steps) has reached ``step``, for as long as
    the run makes progress."""
    quiet_since, seen = time.monotonic(), _last_write(out)
    while time.monotonic() - quiet_since < PATIENCE:
        try:
            result = json.loads((out / "result.json").read_text())
            if result["steps"] >= step:
                return result
        except (OSError, ValueError, KeyError):
            pass
        if _last_write(out) != seen:
            quiet_since, seen = time.monotonic(), _last_write(out)
        time.sleep(0.2)
    raise AssertionError(f"the run in {out} did not reach step {step}: no progress for "
                         f"{PATIENCE} s")


def _pids(run_id: str, role: str, last: str) -> list[int]:
    """Processes of ``role`` in the run whose command line ends with ``last``."""
    pattern = f"swarmrt.runtime.cli {role} .*{run_id}.* {last}$"
    found = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout
    return [int(p) for p in found.split()]


def test_distributed_equals_inproc_step_for_step(tmp_path: Path) -> None:
    proc = _up(tmp_path / "dist", 220)
    _inproc(tmp_path / "inproc", 220)
    _finish(proc, tmp_path / "dist")
    assert _coverage(tmp_path / "dist") == _coverage(tmp_path / "inproc")
    assert _events(tmp_path / "dist") == _events(tmp_path / "inproc")
    result = json.loads((tmp_path / "dist" / "result.json").read_text())
    assert result["mode"] == "distributed" and result["steps"] == 220
    assert result["links"]["radio"]["lost"] == 0 and result["links"]["radio"]["sent"] > 0
    assert not result["partial"] and result["failed_robots"] == []


def test_an_earlier_runs_outputs_and_run_json_are_gone_before_the_new_run_starts(
        tmp_path: Path) -> None:
    """`swarmrt up` into a used --out: from the moment the new config.json is written, no
    observation of the folder shows the old result.json, coverage.csv or run.json (an
    operator's `swarmrt fault --run` would reach a dead endpoint), and what is not an
    output is left alone."""
    out = tmp_path / "used"
    out.mkdir()
    stale_run = {"run_id": "stale-run", "endpoint": "tcp/127.0.0.1:9", "launcher_pid": 1}
    (out / "run.json").write_text(json.dumps(stale_run))
    (out / "result.json").write_text(json.dumps({"stale": True}))
    (out / "coverage.csv").write_text("stale\n")
    (out / "config.json").write_text("{}")
    (out / "notes.txt").write_text("mine")
    proc = _up(out, 5, args=[*SMALL[:4], "--robots", "4", "--rerun", "off"])
    seen_new_config = False
    while proc.poll() is None:
        try:
            seen_new_config = seen_new_config or (out / "config.json").read_text() != "{}"
            if seen_new_config:
                assert "stale" not in _text(out / "result.json")
                assert _text(out / "coverage.csv") != "stale\n"
                assert "stale-run" not in _text(out / "run.json")
        except FileNotFoundError:
            pass
        time.sleep(0.01)
    _finish(proc, out)
    assert seen_new_config
    assert json.loads((out / "result.json").read_text())["steps"] == 5
    assert json.loads((out / "run.json").read_text())["run_id"] != "stale-run"
    assert (out / "notes.txt").read_text() == "mine"


def _text(path: Path) -> str:
    return path.read_text() if path.exists() else ""


def test_distributed_equals_inproc_under_loss_and_delay(tmp_path: Path) -> None:
    config = _config(tmp_path, "[[impairment]]\nloss = 0.3\n\n[[impairment]]\ndelay = 3\n")
    proc = _up(tmp_path / "dist", 160, config)
    _inproc(tmp_path / "inproc", 160, config)
    _finish(proc, tmp_path / "dist")
    assert _coverage(tmp_path / "dist") == _coverage(tmp_path / "inproc")
    dist = json.loads((tmp_path / "dist" / "result.json").read_text())
    inproc = json.loads((tmp_path / "inproc" / "result.json").read_text())
    assert dist["links"]["radio"]["dropped"] > 0
    assert dist["links"]["radio"]["dropped"] == inproc["links"]["radio"]["dropped"]


def test_killed_robot_and_swarm_agent_fail_over_and_the_run_completes(tmp_path: Path) -> None:
    out = tmp_path / "dist"
    proc = _up(out, 400)
    _wait_for_step(out, 100)
    run_id = json.loads((out / "run.json").read_text())["run_id"]
    victims = _pids(run_id, "swarm-agent", "--index 0") + _pids(run_id, "robot", "--id 5")
    assert len(victims) == 2
    for pid in victims:
        os.kill(pid, signal.SIGKILL)
    err = _finish(proc, out)
    assert "swarm-agent-0 exited" in err and "robot-5 exited" in err
    result = json.loads((out / "result.json").read_text())
    assert result["steps"] == 400 and result["failed_robots"] == [5]
    kinds = [row.split(",")[1] for row in (out / "events.csv").read_text().splitlines()[1:]]
    assert "failed" in kinds and "failover" in kinds
    failover = next(int(r.split(",")[0]) for r in (out / "events.csv").read_text().splitlines()[1:]
                    if r.split(",")[1] == "failover")
    assert failover < 400


def _garbage(rng: random.Random, keys, run_robots: int) -> list[tuple[str, bytes]]:
    """Payloads of every bad kind, on every key a role subscribes to."""
    good = codec.encode("report", step=1, robot=1, swarm=0, leader=0, role=1, ready=False,
                        pos=[0.1, 0.1], rel_heading=0.0, ir=None, collided=False, odom_kind=2,
                        odom_value=0.0, contact=None)
    body = codec.decode(good, "report")
    import msgpack

    def pack(**change) -> bytes:
        return msgpack.packb({**body, **change})

    payloads = [
        bytes(rng.getrandbits(8) for _ in range(64)),
        pack(v=99), pack(type="nope"), pack(robot="one"), pack(pos=[math.nan, 0.0]),
        pack(ir=math.inf), pack(extra=1), b"\x91" + b"\x00" * (fields.MAX_PAYLOAD + 10),
        pack(robot=run_robots + 50), pack(step=10**6), pack(step=0),
    ]
    targets = [keys.report(1), keys.plan(), keys.swarm_cmd(0), keys.swarm_stats(0),
               keys.obs(1), keys.cmd(1), keys.clock(), keys.done("system"), keys.join(),
               keys.admin("fault"), keys.telemetry("frame"), keys.report(3)]
    return [(k, p) for k in targets for p in payloads]


def test_garbage_on_every_key_is_rejected_and_changes_nothing(tmp_path: Path) -> None:
    from swarmrt.runtime.bus.keys import Keys
    from swarmrt.runtime.bus.transport import ZenohBus

    out = tmp_path / "dist"
    proc = _up(out, 300)
    _wait_for_step(out, 100)
    info = json.loads((out / "run.json").read_text())
    bus = ZenohBus(info["endpoint"])
    try:
        for key, payload in _garbage(random.Random(7), Keys(info["run_id"]), 12):
            bus.publish(key, payload)
    finally:
        bus.close()
    _inproc(tmp_path / "inproc", 300)
    _finish(proc, out)
    assert _coverage(out) == _coverage(tmp_path / "inproc")
    result = json.loads((out / "result.json").read_text())
    kinds = {kind for per_role in result["rejected"].values() for kind in per_role}
    assert {"malformed", "version", "type", "schema", "nonfinite", "oversized"} <= kinds
    for log in (out / "logs").glob("*.log"):
        assert "Traceback" not in log.read_text(), log.name


def test_a_hundred_robot_processes_complete_a_few_steps(tmp_path: Path) -> None:
    """`swarmrt up --robots 100`: 100 robot processes join, prove their routes and keep the
    lockstep exact for a few steps."""
    out = tmp_path / "hundred"
    proc = _up(out, 8, args=["--env", "A", "--method", "B", "--robots", "100", "--rerun", "off"])
    _finish(proc, out)
    result = json.loads((out / "result.json").read_text())
    assert result["steps"] == 8 and result["robots"] == 100
    assert result["lockstep"] == "exact", result["lockstep_issues"]
    assert len(list((out / "logs").glob("robot-*.log"))) == 100


def test_profiled_run_writes_one_profile_per_role_into_a_new_directory(tmp_path: Path) -> None:
    """`SWARMRT_PROFILE=DIR swarmrt up ...` (bench/README): DIR need not exist; every role
    process writes its cProfile there and the run still ends 0."""
    import pstats

    out, where = tmp_path / "profiled", tmp_path / "not" / "yet" / "there"
    proc = subprocess.Popen(
        [*SWARMRT, "up", "--env", "A", "--method", "B", "--robots", "3", "--rerun", "off",
         "--steps", "10", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "SWARMRT_PROFILE": str(where)})
    _finish(proc, out)
    roles = sorted(p.name.rsplit("-", 1)[0] for p in where.glob("*.prof"))  # <role>-<pid>
    assert roles.count("robot") == 3  # a robot learns its id only after it started
    assert {"sim", "system-agent", "swarm-agent-0"} <= set(roles)
    assert pstats.Stats(str(next(where.glob("robot-*.prof")))).total_calls > 0


@pytest.mark.parametrize("level, logged", [("bogus", True), ("debug", False)])
def test_a_bad_log_level_is_reported_and_the_role_runs(level: str, logged: bool) -> None:
    """`SWARMRT_LOG` with a typo once stopped the router (and `swarmrt up` said only that
    nothing listened); now a role logs at INFO and says why. Names are case-insensitive."""
    code = ("import logging; from swarmrt.runtime.roles.base import run_role; "
            "run_role('probe', lambda: logging.getLogger('swarmrt').info('ran') or 7)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, "SWARMRT_LOG": level}, timeout=120)
    assert done.returncode == 7 and "probe INFO ran" in done.stderr, done.stderr
    assert ("is not a level" in done.stderr) is logged, done.stderr


def test_an_unexpected_error_in_a_role_is_logged_with_its_traceback() -> None:
    """A role leaves with os._exit, which once swallowed the traceback of a bug (a KeyError
    in the sim): the process ended with code 1 and an empty log."""
    code = ("from swarmrt.runtime.roles.base import run_role; "
            "run_role('probe', lambda: {}['no such key'])")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 1, done.stderr
    assert "probe ERROR probe: failed on an unexpected error" in done.stderr, done.stderr
    assert "Traceback" in done.stderr and "KeyError: 'no such key'" in done.stderr


def test_the_telemetry_of_a_distributed_run_is_counted_in_its_result(tmp_path: Path,
                                                                      monkeypatch) -> None:
    """The telemetry process's counts reach result.json (they were only in its log, so a
    recording that could not be written went unnoticed), and its events carry sim_time, the
    column the event log shows."""
    from swarmrt.runtime.telemetry.writer import read_rrd

    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg-config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg-data"))
    good, bad = tmp_path / "good", tmp_path / "bad"
    (bad / "run.rrd").mkdir(parents=True)  # cannot be written
    # seed 22: the swarm of 20 branches at step 60 in Environment A (test_telemetry_run.py)
    for out, robots, steps in ((good, 20, 70), (bad, 4, 20)):
        proc = _up(out, steps, args=["--env", "A", "--method", "B", "--robots", str(robots),
                                     "--seed", "22", "--rerun", "save"])
        _finish(proc, out)
        assert ("WARNING: telemetry failed" in proc.stdout_text) == (out == bad), \
            proc.stdout_text
    ok = json.loads((good / "result.json").read_text())["telemetry"]
    assert ok["errors"] == 0 and ok["frames_logged"] > 0
    failed = json.loads((bad / "result.json").read_text())["telemetry"]
    assert failed["errors"] > 0 and failed["frames_logged"] == 0
    tables = read_rrd(good / "run.rrd")
    assert "/events/branch" in tables
    assert "sim_time" in tables["/events/branch"].column_names
