"""Failover of a distributed run: SIGKILL of each role mid-run, and restart_crashed.

Each test starts a small ``swarmrt up`` (see test_distributed.py), follows the sim's clock
over its own Zenoh session, kills one role by its pid (found by the run id in its command
line) at a known step, and checks what the run did about it, with a bound in steps or
seconds:

- a robot: the sim marks it failed (an event, ``failed_robots``), the swarm goes on;
- the swarm agent serving the swarm: a standby of the pool takes it over (a ``failover``
  event) within a few steps;
- the system agent: the swarms go on without plans (robots keep their swarms, coverage keeps
  rising); restarted (``restart_crashed``), it resumes from the robots' reports and plans again;
- a robot, restarted: it claims its id back and its body moves again;
- the sim: every role exits by itself with a clear error, the launcher says so, and the
  last checkpoint is the partial result.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import threading
import time
from pathlib import Path

import pytest
from test_distributed import (
    CALM,
    RUN_TIMEOUT,
    Run,
    assert_gone,
    launcher,
    no_tracebacks,
    rows,
    small_config,
)

from swarmrt.runtime.bus import codec, fields

pytestmark = pytest.mark.slow

KILL_AT = 40
DETECT_STEPS = 10
"""A killed process's liveliness token vanishes within milliseconds on one machine (its TCP
connection to the router closes); at ~100-300 steps/s that is a few steps."""


@pytest.fixture
def start(tmp_path):
    yield from launcher(tmp_path)


def explored(run: Run) -> list[int]:
    return [int(r["explored_cells"]) for r in rows(run.out / "coverage.csv")]


def events(run: Run, kind: str) -> list[dict[str, str]]:
    return [e for e in rows(run.out / "events.csv") if e["kind"] == kind]


SETTLE = 0.3
"""Seconds without a new clock after the sim is stopped: the clocks it sent have arrived."""


def dead(pid: int) -> bool:
    """Whether ``pid`` has exited (a zombie its parent has not reaped yet has too)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rpartition(")")[2].split()[0] in ("Z", "X")


def kill(run: Run, *roles: str, at: int = KILL_AT) -> int:
    """SIGKILL ``roles`` at a step the run records exactly: once the sim has opened step
    ``at``, stop it (SIGSTOP), read the step it stopped at (its last clock, once no other
    arrives), kill them, and let it go on once they are dead. Returns that step. The sim is
    stopped for at most ~3 s, so that its Zenoh session keeps its lease."""
    pids, sim = [run.pid_of(role) for role in roles], run.pid_of("sim")
    run.wait_step(at)
    os.kill(sim, signal.SIGSTOP)
    stopped = time.monotonic()
    try:
        while time.monotonic() - run.last_step_at < SETTLE and time.monotonic() - stopped < 1.5:
            time.sleep(0.01)
        step = run.step
        for pid in pids:
            os.kill(pid, signal.SIGKILL)
        while not all(dead(pid) for pid in pids) and time.monotonic() - stopped < 3.0:
            time.sleep(0.01)
    finally:
        with contextlib.suppress(ProcessLookupError):  # the sim itself, killed and reaped
            os.kill(sim, signal.SIGCONT)
    return step


class Listener:
    """Messages of some keys of a run, decoded, as (arrival time, message)."""

    def __init__(self, run: Run, key: str, msg_type: str) -> None:
        self.got: list[dict] = []
        self.lock = threading.Lock()

        def on(_key: str, payload: bytes) -> None:
            try:
                msg = codec.decode(payload, msg_type)
            except fields.Rejected:
                return
            with self.lock:
                self.got.append(msg)

        run.bus.subscribe(key, on)

    def stamps(self) -> list[int]:
        with self.lock:
            return [m["step"] for m in self.got]


def hold_sim_until(run: Run, ready, timeout: float = 90.0) -> float:
    """Hold the sim's clock (SIGSTOP) until ``ready()``: a restarted process needs seconds
    to start, and a small run would be over by then. Never longer than 3 s at a stretch,
    so the sim's Zenoh session keeps its lease. Returns the seconds it took."""
    pid = run.pid_of("sim")
    started = time.monotonic()
    try:
        while not ready():
            assert time.monotonic() - started < timeout, "the restarted role did not come back"
            os.kill(pid, signal.SIGSTOP)
            pause = time.monotonic()
            while not ready() and time.monotonic() - pause < 3.0:
                time.sleep(0.02)
            os.kill(pid, signal.SIGCONT)
            time.sleep(0.05)
    finally:
        os.kill(pid, signal.SIGCONT)
    return time.monotonic() - started


def launcher_reports(run: Run) -> dict[str, int]:
    """Role -> exit code, as the launcher reported them on stderr."""
    return {m[0]: int(m[1]) for m in
            re.findall(r"swarmrt: (\S+) exited with code (-?\d+)", run.stderr.read_text())}


def assert_agent_failed(result: dict, what: str, role: str, at: int) -> None:
    """result.json says the run is degraded by ``role``'s death, from near step ``at``, and
    that no config reproduces it."""
    issues = [i for i in result["lockstep_issues"] if i["kind"] == "failed"]
    assert [(i["what"], i["roles"]) for i in issues] == [(what, [role])], result
    assert at <= issues[0]["step"] <= at + DETECT_STEPS and not issues[0]["expected"]
    assert result["lockstep"] == "degraded" and result["reproducible"] is False


def test_killed_robot_is_marked_failed_and_the_swarm_goes_on(start):
    run = start(small_config(steps=200, runtime=CALM))
    run.connect()
    pids = run.pids()
    at = kill(run, "robot-1")
    assert run.wait() == 0, run.stderr.read_text()
    result = run.result()
    assert result["failed_robots"] == [1]
    assert not result["partial"] and result["steps"] == 200
    failed = events(run, "failed")
    assert len(failed) == 1 and "robot 1" in failed[0]["detail"]
    assert at <= int(failed[0]["step"]) <= at + DETECT_STEPS
    cells = explored(run)
    assert cells[-1] > cells[int(failed[0]["step"])], "the others stopped exploring"
    assert launcher_reports(run) == {"robot-1": -9}
    sim_log = run.log("sim")
    assert "timed out" not in sim_log, "the sim waited for the dead robot"
    assert result["links"]["body"]["lost"] == 0
    no_tracebacks(run.logs())
    assert_gone(pids)


def test_killed_swarm_agent_is_replaced_by_a_standby_within_a_few_steps(start):
    run = start(small_config(steps=200, runtime=CALM))
    run.connect()
    run.wait_step(5)
    assert "serves swarm 0 from step 0" in run.log("swarm-agent-0")
    at = kill(run, "swarm-agent-0")
    assert run.wait() == 0, run.stderr.read_text()
    failover = events(run, "failover")
    assert len(failover) == 1, rows(run.out / "events.csv")
    assert failover[0]["swarm"] == "0"
    took = int(failover[0]["step"]) - at
    print(f"failover after {took} steps")  # the bound measured (pytest -s shows it)
    assert 0 <= took <= DETECT_STEPS
    new = int(re.search(r"agent (\d+) takes over", failover[0]["detail"]).group(1))
    assert new != 0
    served = re.search(r"serves swarm 0 from step (\d+)", run.log(f"swarm-agent-{new}"))
    assert served and int(served.group(1)) <= int(failover[0]["step"]) + 2
    result = run.result()
    assert result["steps"] == 200 and result["failed_robots"] == []
    # its successor starts without the swarm's memory: the run is not the seed's any more
    assert_agent_failed(result, "done", "swarm-agent/0", at)
    cells = explored(run)
    assert cells[-1] > cells[int(failover[0]["step"])]
    assert launcher_reports(run) == {"swarm-agent-0": -9}
    assert "timed out" not in run.log("sim")
    no_tracebacks(run.logs())


def test_killed_system_agent_swarms_go_on_without_plans(start):
    run = start(small_config(steps=200, runtime=CALM))
    run.connect()
    plans = Listener(run, run.keys.plan(), "plan")
    reports = Listener(run, run.keys.all_reports(), "report")
    at = kill(run, "system-agent")
    assert run.wait() == 0, run.stderr.read_text()
    last_plan = max(plans.stamps())
    assert at - 3 <= last_plan <= at + 3, "plans went on after the system agent died"
    late = [m for m in reports.got if m["step"] > last_plan + 5]
    assert len({m["robot"] for m in late}) == 4
    assert all(m["swarm"] == 0 for m in late), "robots lost their swarm without a plan"
    cells = explored(run)
    assert cells[-1] > cells[last_plan + 5], "exploration stopped with the plans"
    result = run.result()
    assert result["steps"] == 200 and result["final_swarms"] == 1
    assert_agent_failed(result, "plan", "system-agent", at)
    assert launcher_reports(run) == {"system-agent": -9}
    assert "timed out" not in run.log("sim")
    no_tracebacks(run.logs())


def test_restart_crashed_brings_back_a_robot_and_the_system_agent(start):
    """With restart_crashed, the launcher restarts both. The robot claims its id back and
    its body moves again; the system agent resumes from the reports, with the swarm as the
    robots report it, and plans again."""
    run = start(small_config(steps=400, runtime={**CALM, "restart_crashed": True}))
    run.connect()
    plans = Listener(run, run.keys.plan(), "plan")
    reports = Listener(run, run.keys.report(2), "report")
    joins = Listener(run, run.keys.join(), "join")
    system_key = run.keys.alive("system-agent")
    tokens: list[bool] = []  # the system agent's token: up, down, up again
    run.bus.watch_alive(system_key, lambda key, up: tokens.append(up))
    asked = len(joins.got)
    at = kill(run, "robot-2", "system-agent")
    held = hold_sim_until(run, lambda: len(joins.got) > asked and tokens[-2:] == [False, True])
    assert run.wait() == 0, run.stderr.read_text()
    print(f"the sim was held {held:.1f} s for the restarts")

    result = run.result()
    assert result["steps"] == 400 and not result["partial"]
    assert result["failed_robots"] == []
    failed, rejoin = events(run, "failed"), events(run, "rejoin")
    assert [e["detail"][:7] for e in failed] == ["robot 2"]
    assert len(rejoin) == 1 and "robot 2" in rejoin[0]["detail"]
    back = int(rejoin[0]["step"])
    assert int(failed[0]["step"]) < back < 400
    assert max(reports.stamps()) >= back + 10, "the restarted robot does not report"

    log = run.log("system-agent")
    resumed = re.search(r"resumed at step (\d+) from (\d+) reports", log)
    assert resumed, log
    step, heard = int(resumed.group(1)), int(resumed.group(2))
    assert heard >= 3  # the robots alive then, as they report their swarm
    later = sorted((m for m in plans.got if m["step"] >= step), key=lambda m: m["step"])
    assert later and later[-1]["step"] >= 390, "plans did not resume"
    before = [m for m in plans.got if m["step"] < at][-1]
    assert [e["swarm"] for e in before["swarms"]] == [0]
    # the swarm as the robots reported it: all but the dead robot 2, unless it was back
    (swarm,) = later[0]["swarms"]
    assert swarm["swarm"] == 0 and len(swarm["members"]) == heard
    assert {0, 1, 3} <= set(swarm["members"]) <= {0, 1, 2, 3}
    reports_ = launcher_reports(run)
    assert reports_ == {"robot-2": -9, "system-agent": -9}, reports_
    assert run.stderr.read_text().count("restarting") == 2
    no_tracebacks(run.logs())


def test_killed_sim_every_role_exits_with_a_clear_error_and_partial_results(start):
    cfg = small_config(steps=5000, runtime={"checkpoint_every": 20})
    run = start(cfg)
    run.connect()
    pids = run.pids()
    at = kill(run, "sim", at=50)
    killed = time.monotonic()
    code = run.wait(timeout=RUN_TIMEOUT)
    took = time.monotonic() - killed
    assert code == 1
    err = run.stderr.read_text()
    assert "the sim exited with code -9" in err and "partial results" in err
    # generous for a loaded machine, and still short of the 40 s a role waits for a clock
    # (6 x step_timeout + 10 s): the launcher noticed the death, it waited out no timeout
    assert took < 30.0, f"the launcher took {took:.1f} s to notice"
    n, pool = cfg["run"]["robots"], cfg["system"]["swarm_agents"] + 1
    roles = {f"robot-{i}" for i in range(n)} | {f"swarm-agent-{k}" for k in range(pool)} \
        | {"system-agent"}
    # every role saw the sim's token vanish and exited by itself (3), not by the launcher's
    # SIGTERM (-15, not reported)
    assert launcher_reports(run) == dict.fromkeys(roles, 3), err
    for role in roles:
        assert "the simulator is gone (its liveliness token vanished)" in run.log(role), role
    result = run.result()
    assert result["partial"] is True
    assert result["steps"] % 20 == 0 and 20 <= result["steps"] <= at + 5
    assert len(rows(run.out / "coverage.csv")) == result["steps"] + 1
    no_tracebacks(run.logs())
    assert_gone(pids)
