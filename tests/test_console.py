"""The operator's console: progress while a run runs, ``swarmrt status``, acknowledged fault
commands, and errors for people.

- the progress display (plain lines off a terminal, a line redrawn in place on one, lines
  into a role's log), its figures, the lockstep board;
- the sim's answers to operator commands, on a sim built against a router in this process:
  every kind of rule accepted and shown (``between`` rules too), each refusal with its
  reason, a repeated request id applied once, every command refused once the episode is over;
- a live ``swarmrt up`` whose stderr is a terminal, plain and secure (``--secure``): its live
  progress line, ``swarmrt status`` as a table and as JSON, every ``swarmrt fault`` kind
  acknowledged with the step it takes effect from and recorded as an event from that step, a
  refusal, no answer from a run id nobody serves, and, once it is over, status and faults
  saying so; in the secure run, no certificate and a robot's certificate get nothing;
- a step that waits for a held robot: the status, published from inside the sim's wait,
  names the robot and how long the step has waited;
- every command against a run that has ended and a directory that holds none, a run.json
  with a bad endpoint or run id (named as run.json's), an operator certificate cut short (exit
  2, naming the file, not "cannot reach" a live run): one line, what was wrong and what to do,
  a non-zero exit, no traceback;
- the harness that fails a test when a role logs a traceback (conftest's ``no_role_raised``).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import log_tracebacks
from test_distributed import CALM, RUN_TIMEOUT, Run, small_config

from swarmrt.runtime.bus import codec
from swarmrt.runtime.bus.keys import Keys
from swarmrt.runtime.bus.security import TlsFiles
from swarmrt.runtime.bus.transport import ZenohBus, free_tcp_endpoint, start_router
from swarmrt.runtime.cli import main
from swarmrt.runtime.config import from_dict
from swarmrt.runtime.ops import faults
from swarmrt.runtime.ops.live import RunAddress
from swarmrt.runtime.ops.status import format_status
from swarmrt.runtime.progress import Progress
from swarmrt.runtime.roles.status import LockstepBoard, progress_figures

ROOT = Path(__file__).resolve().parents[1]
SWARMRT = [sys.executable, "-m", "swarmrt.runtime.cli"]
HANG = 60.0
"""Seconds a wait for something that must come gives up after: only a guard against a hang
(a wait returns as soon as it comes, however loaded the machine)."""


class Sink(io.StringIO):
    """A stream that says whether it is a terminal."""

    def __init__(self, tty: bool) -> None:
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


def sample_status(**changes: Any) -> dict[str, Any]:
    """A status message's fields as the sim sends them while running."""
    status = {
        "step": 1200, "phase": "running", "steps": 3000, "method": "B", "env": "cave:1",
        "elapsed": 10.0, "rate": 120.0, "exploration_rate": 0.234,
        "swarms": [{"swarm": 0, "leader": 0, "members": [0, 1, 2], "agent": 1}],
        "roles": [{"role": "robot/0", "alive": True, "last_step": 1199},
                  {"role": "robot/1", "alive": False, "last_step": 700},
                  {"role": "system-agent", "alive": True, "last_step": 1199}],
        "rules": [{"from_step": 900, "keys": ["radio/**"], "to_step": 1100,
                   "between": [["swarm-agent/0"], ["system"]], "loss": 0.9},
                  {"from_step": 1000, "keys": ["radio/**"], "from": ["**"], "to": ["**"],
                   "partition": True}],
        "exact": True, "degraded_steps": 0, "last_degraded": -1, "waiting": [],
        "waiting_for": 0.0,
    }
    return {**status, **changes}


# -- progress ---------------------------------------------------------------------------------


def test_progress_off_a_terminal_is_plain_lines_and_begin_restarts_the_clock(monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    sink = Sink(tty=False)
    progress = Progress(1000, "run", "step", stream=sink, every=10.0)
    for _ in range(3):  # a start-up of 30 s, a status every 10 s: not in the rate
        clock[0] += 10.0
        progress.update_to(0, starting="3/10 roles up")
    progress.begin()
    for step in range(1, 1001):  # 11 s at 90.9 steps/s
        clock[0] += 0.011
        progress.update_to(step, starting=None, R=f"{step / 2000:.1%}", swarms=1)
    progress.write("swarmrt: robot-3 exited with code -9")
    progress.close()
    lines = sink.getvalue().splitlines()
    assert "\r" not in sink.getvalue()
    assert lines[:3] == ["run: 0/1000 steps (0%), 0.0 steps/s; starting 3/10 roles up"] * 3
    assert re.fullmatch(r"run: 9\d\d/1000 steps \(9\d%\), 90\.9 steps/s, ETA 1 s; "
                        r"R 4\d\.\d%, swarms 1", lines[3]), lines[3]
    assert lines[4:] == ["swarmrt: robot-3 exited with code -9",
                         "run: 1000/1000 steps (100%), 90.9 steps/s, took 11 s; R 50.0%, "
                         "swarms 1"]


def test_progress_on_a_terminal_is_one_line_redrawn_with_its_figures():
    sink = Sink(tty=True)
    progress = Progress(3000, "run", "step", stream=sink)
    progress.begin()
    progress.update_to(1500, **progress_figures(sample_status(step=1500)))
    progress.write("swarmrt: robot-1 exited with code -9")
    progress.close()
    out = sink.getvalue()
    assert "\r" in out and "step/s" in out and "1.50k/3.00k" in out
    assert "R 23.4%, swarms 1, faults 1" in out and "starting" not in out
    assert "swarmrt: robot-1 exited with code -9\n" in out


def test_progress_into_a_log_goes_through_emit():
    lines: list[str] = []
    progress = Progress(10, "sim", "step", stream=Sink(tty=True), every=1e-9, emit=lines.append)
    progress.update_to(5, R="1.0%")
    progress.close()
    assert progress.bar is None  # a logger never gets a bar, a terminal or not
    assert lines[0].startswith("sim: 5/10 steps (50%)") and lines[0].endswith("; R 1.0%")
    assert lines[-1].startswith("sim: 5/10 steps (50%)")


def test_progress_figures_say_where_a_run_is_and_what_holds_it():
    starting = progress_figures(sample_status(phase="starting"))
    assert {k: v for k, v in starting.items() if v is not None} == {"starting": "2/3 roles up"}
    running = progress_figures(sample_status())
    assert {k: v for k, v in running.items() if v is not None} == {
        "R": "23.4%", "swarms": 1, "faults": 1}  # the loss ended at 1100; the partition lives
    stuck = progress_figures(sample_status(waiting=["robot/3", "system-agent"],
                                           waiting_for=4.25, exact=False, degraded_steps=7,
                                           last_degraded=1150))
    assert stuck["waiting"] == "4.2 s for robot/3, system-agent"
    assert stuck["lockstep"] == "degraded (7 steps, last 1150)"


def test_lockstep_board_keeps_each_roles_last_step_and_the_recent_rate():
    board = LockstepBoard(["robot/0", "robot/1", "system-agent"])
    for t in range(10):
        board.applied(t, ["robot/0", "system-agent", *(["robot/1"] if t < 6 else [])],
                      now=100.0 + t * 0.01)
    assert board.snapshot()["last_step"] == {"robot/0": 9, "robot/1": 5, "system-agent": 9}
    assert board.rate(now=100.1) == pytest.approx(100.0)
    assert board.rate(now=200.0) == 0.0  # nothing in the last few seconds


def test_rules_and_status_read_as_text():
    address = RunAddress("tcp/127.0.0.1:1", "run-x", "the run in results/latest (run-x)",
                         "--run results/latest")
    text = format_status(address, sample_status(waiting=["robot/1"], waiting_for=2.0))
    assert text.splitlines()[0] == "the run in results/latest (run-x): running, Method B on " \
                                   "cave:1"
    assert "step      1200/3000 (40%), 120.0 steps/s, 10 s since step 0, ETA 15 s" in text
    assert "lockstep  exact" in text and "waiting   2.0 s for robot/1" in text
    assert re.search(r"robot/1 +NO +700", text)
    assert "ended    loss 0.9 on radio/** between swarm-agent/0 and system, steps 900..1099" in text
    assert "active   partition on radio/** on every link, steps 1000..(no end)" in text
    burst = {"from_step": 5, "keys": ["radio/robot/*/report"], "from": ["robot/*"],
             "to": ["system"], "burst": {"p_good_to_bad": 0.1, "p_bad_to_good": 0.3,
                                         "loss_in_good": 0.0, "loss_in_bad": 1.0}}
    assert faults.describe_rule(burst) == ("burst loss (good->bad 0.1, bad->good 0.3, loss 0.0 "
                                           "/ 1.0) on radio/robot/*/report from robot/* to "
                                           "system, steps 5..(no end)")
    delay = {"from_step": 5, "keys": ["radio/**"], "between": [["a"], ["b", "c"]], "delay": 2,
             "jitter": 1}
    assert faults.describe_rule(delay).startswith("delay 2+0..1 steps on radio/** between a "
                                                  "and b c")


# -- the sim's answers, on a sim in this process --------------------------------------------


@pytest.fixture
def sim(tmp_path):
    """A sim (not stepping) on a router in this process, with a way to send it commands."""
    from swarmrt.runtime.bus.node import Node
    from swarmrt.runtime.roles.sim import Simulator

    cfg = from_dict(small_config(robots=3))
    with start_router() as router:
        node = Node("sim", "t1", cfg, body=router.endpoint)
        simulator = Simulator(node, tmp_path, pool=3)
        try:
            yield simulator
        finally:
            node.close(send_stats=False)


def ask(sim, action: str, args: dict | None = None, request: str = "r1", topic: str = "fault"):
    """Hand the sim one command as its handler gets it; return its answer, decoded."""
    key = sim.node.keys.admin(topic)
    payload = codec.encode("fault", step=0, id=request, action=action, args=args or {})
    sim.desk.on_admin(key, payload, net=topic == "net")
    return codec.decode(sim.desk.acks[request], "fault_ack")


def test_every_kind_of_fault_is_accepted_and_show_lists_each(sim):
    sim.clock_step = 40  # the sim has opened step 40: faults act from its next clock + 2
    kinds = [("loss", {"loss": 0.9, "between": ["swarm-agent/0", "system"], "duration": 200}),
             ("delay", {"delay": 2, "jitter": 1, "from": ["robot/*"], "to": ["system"]}),
             ("burst", {"burst": {"p_good_to_bad": 0.1, "p_bad_to_good": 0.3},
                        "keys": ["radio/robot/*/report"]}),
             ("partition", {"between": [["robot/1", "robot/2"], ["swarm-agent/*"]]})]
    for i, (action, args) in enumerate(kinds):
        answer = ask(sim, action, args, request=f"r{i}")
        assert answer["accepted"] and answer["reason"] == ""
        assert answer["from_step"] == 43 and answer["step"] == 40
        assert len(answer["rules"]) == i + 1
    assert answer["rules"][0]["to_step"] == 243 and answer["rules"][0]["between"] == [
        ["swarm-agent/0"], ["system"]]
    shown = ask(sim, "show", request="s1")
    assert shown["accepted"] and shown["from_step"] == -1
    assert shown["rules"] == sim.node.model.describe()
    healed = ask(sim, "heal", {"kind": "partition"}, request="h1")
    assert healed["from_step"] == 43 and healed["rules"][3]["to_step"] == 43
    assert [f["action"] for f in sim.desk.faults] == ["loss", "delay", "burst", "partition", "heal"]
    assert sim.desk.pending_events[0][0] == \
        'loss {"between": ["swarm-agent/0", "system"], "loss": 0.9, "to_step": 243} from step 43'


def test_refused_faults_say_why_and_change_nothing(sim):
    refusals = {
        "loss 7.5": ("loss", {"loss": 7.5}, "fault.args.loss"),
        "no delay": ("delay", {}, "fault.args.delay: missing"),
        "duration": ("loss", {"loss": 0.5, "duration": [1]}, "fault duration [1]"),
        "endpoint": ("partition", {"between": ["robot/1", "nobody"]}, "'nobody' is not an "
                                                                        "endpoint"),
        "heal kind": ("heal", {"kind": "bogus"}, "fault.args.kind"),
        "too big": ("loss", {"loss": 0.1, "keys": ["radio/**"] * 200}, "at most 512"),
    }
    for request, (action, args, why) in refusals.items():
        answer = ask(sim, action, args, request=request.replace(" ", "-"))
        assert not answer["accepted"] and answer["from_step"] == -1, request
        assert why in answer["reason"], (request, answer["reason"])
    assert sim.desk.faults == [] and sim.node.model.rules == () and sim.desk.pending_events == []
    assert sim.node.rejections.count("sim", "schema") == len(refusals)


def test_a_run_takes_at_most_its_live_faults(sim):
    from swarmrt.runtime.roles.operator_desk import MAX_FAULTS

    for i in range(MAX_FAULTS):
        assert ask(sim, "heal", request=f"h{i}")["accepted"]
    answer = ask(sim, "loss", {"loss": 0.1}, request="one-more")
    assert not answer["accepted"] and "start a new run for more" in answer["reason"]
    assert len(sim.desk.faults) == MAX_FAULTS
    codec.decode(codec.encode("clock", step=1, alive=[], reported=[], swarms=[], planned=False,
                              faults=sim.desk.faults, final=False, links=None), "clock")  # they fit


def test_a_repeated_request_is_applied_once_and_answered_alike(sim):
    first = ask(sim, "loss", {"loss": 0.2}, request="same")
    sim.clock_step += 5
    again = ask(sim, "loss", {"loss": 0.2}, request="same")
    assert again == first and len(sim.desk.faults) == 1 and len(sim.desk.pending_events) == 1
    other = ask(sim, "loss", {"loss": 0.2}, request="other")
    assert other["from_step"] == first["from_step"] + 5 and len(sim.desk.faults) == 2


def test_once_the_episode_is_over_every_command_is_refused(sim):
    sim.clock_step, sim.ended = 120, True
    for action, topic in (("loss", "fault"), ("show", "fault"), ("cut-radio", "net")):
        answer = ask(sim, action, {"loss": 0.5} if action == "loss" else {},
                     request=f"late-{action}", topic=topic)
        assert not answer["accepted"]
        assert answer["reason"].startswith("the episode is over (it ended at step 120 of 120)")
    assert sim.desk.faults == [] and sim.desk.pending_events == []


def test_a_network_fault_is_recorded_at_the_next_step(sim):
    sim.clock_step = 7
    answer = ask(sim, "cut-radio", {"container": "c1", "robot": 2}, request="n1", topic="net")
    assert answer["accepted"] and answer["from_step"] == 8 and answer["rules"] == []
    assert sim.desk.pending_events == [('net cut-radio {"container": "c1", "robot": 2}',
                                   "cut-radio", {"container": "c1", "robot": 2})]


def test_a_command_with_a_bad_request_id_is_counted_not_answered(sim):
    payload = codec.encode("fault", step=0, id="a/b", action="show", args={})
    sim.desk.on_admin(sim.node.keys.admin("fault"), payload, net=False)
    assert sim.desk.acks == {} and sim.node.rejections.count("sim", "schema") == 1


def test_the_status_lockstep_is_the_verdict_result_json_gives_so_far(sim):
    assert sim.verdict() == (True, 0, -1) and sim.status()["exact"]
    sim._issue(5, "late", "cmd", ["robot/1"])
    sim._issue(5, "late", "plan", ["system-agent"])
    sim.desk.net_faults.append((8, "cut-radio"))  # injected on purpose: what goes late is expected
    sim._issue(9, "late", "cmd", ["robot/2"])
    sim.desk.net_faults.append((12, "heal-radio"))
    sim._issue(14, "failed", "robot", ["robot/0"])
    assert sim.verdict() == (False, 2, 14)
    status = sim.status()
    assert (status["exact"], status["degraded_steps"], status["last_degraded"]) == (False, 2, 14)
    result = sim.lockstep()
    assert result["lockstep"] == "degraded" and result["lockstep_unexpected"] == 3
    assert [i["expected"] for i in result["lockstep_issues"]] == [False, False, True, False]


def test_the_status_of_a_sim_that_has_not_started(sim):
    status = sim.status()
    assert status["phase"] == "starting" and status["step"] == 0
    assert [r["role"] for r in status["roles"]] == [
        "robot/0", "robot/1", "robot/2", "swarm-agent/0", "swarm-agent/1", "swarm-agent/2",
        "system-agent"]  # no telemetry bridge has shown up
    assert not any(r["alive"] for r in status["roles"])
    codec.encode("status", **status)


# -- a live run ---------------------------------------------------------------------------


RADIO_FAULTS = [
    ["loss", "--loss", "0.9", "--between", "swarm-agent/0", "system", "--duration", "200"],
    ["show"],  # right after a `between` rule: it used to time out
    ["partition", "--between", "robot/1", "swarm-agent/*"],
    ["delay", "--delay", "2", "--jitter", "1", "--from", "robot/*", "--to", "system"],
    ["burst", "--p-good-to-bad", "0.1", "--p-bad-to-good", "0.3", "--keys",
     "radio/robot/*/report"],
    ["show"],
    ["heal", "--kind", "partition"],
    ["heal"],
    ["show"],
]


def cli(*argv: str) -> tuple[int, str, str]:
    """``swarmrt ARGV`` in this process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


def console(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """``swarmrt ARGV`` as a person runs it: a process of its own."""
    return subprocess.run([*SWARMRT, *argv], capture_output=True, text=True, cwd=ROOT,
                          timeout=timeout, check=False)


def heard_on(bus: ZenohBus, expr: str) -> list[tuple[str, bytes]]:
    """A list that gets every (key, payload) ``bus`` hears on ``expr``, in order."""
    heard: list[tuple[str, bytes]] = []
    bus.subscribe(expr, lambda key, payload: heard.append((key, payload)))
    return heard


def wait_until(predicate, what: str) -> None:
    deadline = time.monotonic() + HANG
    while not predicate():
        assert time.monotonic() < deadline, f"{what} never came"
        time.sleep(0.01)


def statuses_a_robot_hears(run: Run, robot: Path) -> list[tuple[str, bytes]]:
    """The statuses a session with a robot's certificate hears on admin/status, while the
    sim sends them: it subscribes there (refused by the router), then to its robot's obs
    (allowed); once an obs comes, the router has both. A status the operator hears after
    that, and then an obs the sim sent after that status, on the robot's session: had the
    router let the status through, it would have come before that obs."""
    bus = ZenohBus(run.info["endpoint"], tls=TlsFiles.from_dir(robot))
    try:
        statuses = heard_on(bus, run.keys.status())
        obs = heard_on(bus, run.keys.obs(0))
        wait_until(lambda: obs, "an obs of robot 0")
        sent = heard_on(run.bus, run.keys.status())
        wait_until(lambda: sent, "a status")
        step = codec.decode(sent[0][1], "status")["step"]
        wait_until(lambda: codec.decode(obs[-1][1], "obs")["step"] >= step + 2,
                   f"an obs of step {step + 2}")
        return list(statuses)
    finally:
        bus.close()


@pytest.fixture(scope="module", params=["plain", "secure"])
def live(request, tmp_path_factory):
    """One long ``swarmrt up`` with a terminal for stderr, driven through the console while it
    runs, stopped with Ctrl-C, then asked again once it is over; plain, and secure (TLS and the
    router's access control: every command reaches it with the operator's certificate that
    run.json names, and with a robot's certificate gets nothing)."""
    secure = request.param == "secure"
    base = tmp_path_factory.mktemp(f"console-{request.param}")
    run = Run(small_config(steps=50000, runtime=CALM), base / "run",
              *(["--secure"] if secure else []), tty=True)
    got: dict[str, Any] = {"faults": [], "secure": secure}
    try:
        run.connect()
        run.wait_step(20)
        got["status"] = console("status", "--run", str(run.out))
        got["status_json"] = cli("status", "--run", str(run.out), "--json")
        for argv in RADIO_FAULTS:
            sent_at = run.step
            got["faults"].append((argv, sent_at, cli("fault", *argv, "--run", str(run.out),
                                                     "--json")))
        got["refused"] = cli("fault", "loss", "--loss", "0.5", "--duration", "2147483647",
                             "--run", str(run.out))
        got["console_fault"] = console("fault", "loss", "--loss", "0.1", "--keys",
                                       "radio/system/plan", "--run", str(run.out))
        tls = ["--tls", run.info["tls"]] if secure else []
        got["nobody"] = cli("fault", "show", "--connect", run.info["endpoint"], "--run-id",
                            "no-such-run", "--timeout", "1.5", *tls)
        got["nobody_status"] = cli("status", "--connect", run.info["endpoint"], "--run-id",
                                   "no-such-run", "--timeout", "1.5", *tls)
        if secure:
            robot = str(Path(run.info["tls"]).parent / "robot-0")
            got["no_certificate"] = cli("status", "--connect", run.info["endpoint"])
            admin = heard_on(run.bus, run.keys.all_admin())  # the operator's session
            wait_until(lambda: admin, "a status on admin/**")  # its subscription is in place
            got["robot_fault"] = cli("fault", "show", "--run", str(run.out), "--tls", robot,
                                     "--timeout", "1.5")
            got["robot_status"] = cli("status", "--run", str(run.out), "--tls", robot,
                                      "--timeout", "1.5")
            # the operator's command, sent after the robot's: its answer, heard on admin/**
            code, out, err = cli("fault", "show", "--run", str(run.out), "--json")
            got["operator_after"] = json.loads(out)["id"] if code == 0 else err
            wait_until(lambda: code != 0 or run.keys.fault_ack(got["operator_after"]) in
                       {key for key, _ in admin}, "the operator's answer")
            got["admin"] = list(admin)
            got["robot_statuses"] = statuses_a_robot_hears(run, Path(robot))
        got["at_stop"] = run.step
        run.proc.send_signal(signal.SIGINT)
        got["code"] = run.wait(timeout=RUN_TIMEOUT)
        got["after_status"] = console("status", "--run", str(run.out))
        got["after_fault"] = cli("fault", "show", "--run", str(run.out))
    finally:
        run.stop()
    return run, got


def test_a_run_on_a_terminal_shows_a_live_progress_line(live):
    run, got = live
    assert got["code"] == 130, run.stderr.read_text()[-2000:]
    text = run.stderr.read_bytes().decode(errors="replace")  # read_text() turns \r into \n
    assert "\r" in text, "no line redrawn in place"
    frames = [f for f in re.split(r"[\r\n]", text) if f.startswith("run:")]
    assert len(frames) >= 3, text[-2000:]
    last = frames[-1]
    assert "50.0k" in last and "step/s" in last, last  # step / steps, steps/s
    assert re.search(r"R \d+\.\d%, swarms \d+, faults \d+", last), last
    assert re.search(r"<\d\d:\d\d", frames[len(frames) // 2]), frames  # the ETA
    assert any(re.search(r"faults [1-9]", f) for f in frames), "no live fault ever shown"
    sim_log = run.log("sim")
    assert re.search(r"sim INFO sim: \d+/50000 steps \(\d+%\), [\d.]+ steps/s", sim_log), \
        "no progress line in the sim's log (a compose run's only console)"


def test_status_shows_a_live_run_as_a_table_and_as_json(live):
    run, got = live
    table = got["status"]
    assert table.returncode == 0, table.stderr
    n, pool = run.cfg["run"]["robots"], run.cfg["system"]["swarm_agents"] + 1
    assert f"({run.info['run_id']}): running, Method B on cave:1" in table.stdout
    assert "lockstep  exact" in table.stdout and f"roles     {n + pool + 1}/{n + pool + 1} alive" \
        in table.stdout
    assert re.search(r"step +\d+/50000 \(\d+%\), [\d.]+ steps/s", table.stdout)
    assert len(re.findall(r"(robot/\d|swarm-agent/\d|system-agent) +yes +\d+",
                          table.stdout)) == n + pool + 1
    code, out, err = got["status_json"]
    assert code == 0, err
    status = json.loads(out)
    assert status["run"] == run.info["run_id"] and status["phase"] == "running"
    assert status["step"] >= 20 and status["steps"] == 50000 and status["rate"] > 0
    assert status["exact"] and status["degraded_steps"] == 0 and status["rules"] == []
    assert all(r["alive"] and r["last_step"] >= 19 for r in status["roles"])
    assert [s["members"] for s in status["swarms"]] == [list(range(n))]


def test_every_fault_is_acknowledged_with_its_step_and_recorded_from_it(live):
    run, got = live
    answers = []
    for argv, sent_at, (code, out, err) in got["faults"]:
        assert code == 0, (argv, err)
        answer = json.loads(out)
        assert answer["accepted"] and answer["action"] == argv[0], answer
        answers.append((argv, sent_at, answer))
    with open(run.out / "events.csv", newline="") as f:
        events = [e for e in csv.DictReader(f) if e["kind"] == "fault"]
    applied = [(argv, sent_at, a) for argv, sent_at, a in answers if argv[0] != "show"]
    assert len(events) == len(applied) + 1  # and the console's one
    for (argv, sent_at, answer), event in zip(applied, events, strict=False):
        start = answer["from_step"]
        assert start > sent_at + 2 and start > answer["step"], (argv, sent_at, answer)
        assert event["detail"].startswith(argv[0] + " ")
        assert event["detail"].endswith(f" from step {start}")
        assert start - 2 <= int(event["step"]) < start
    rules = [a["rules"] for argv, _, a in answers if argv == ["show"]]
    assert [len(r) for r in rules] == [1, 4, 4]
    assert rules[0][0]["between"] == [["swarm-agent/0"], ["system"]]
    assert {next(iter(set(r) & {"loss", "delay", "burst", "partition"})) for r in rules[1]} == \
        {"loss", "delay", "burst", "partition"}
    healed = answers[7][2]["from_step"]
    assert all(r.get("to_step") is not None and r["to_step"] <= healed for r in rules[2])
    code, out, err = got["refused"]
    assert code == 1 and out == ""
    assert re.fullmatch(r"swarmrt fault: error: the run in \S+ \(run-\w+\) refused `loss`: "
                        r"fault duration 2147483647: expected steps, an integer in "
                        r"\[1, \d+\]\n", err), err
    console_fault = got["console_fault"]
    assert console_fault.returncode == 0, console_fault.stderr
    assert re.fullmatch(r"loss accepted by the run in \S+ \(run-\w+\) at step \d+: loss 0\.1 on "
                        r"radio/system/plan on every link, steps \d+\.\.\(no end\)\n",
                        console_fault.stdout), console_fault.stdout


def test_a_command_nobody_answers_fails_and_says_so(live):
    _, got = live
    code, out, err = got["nobody"]
    assert code == 1 and out == ""
    assert "did not answer `show` within 2 s, so it may not have been applied" in err
    code, _, err = got["nobody_status"]
    assert code == 1 and "sent no status within 2 s" in err and "no-such-run" in err


@pytest.mark.parametrize("live", ["secure"], indirect=True)  # a plain run takes any session
def test_a_secure_run_answers_only_the_operators_certificate(live):
    run, got = live
    code, out, err = got["no_certificate"]
    assert code == 2 and out == ""
    assert re.fullmatch(r"swarmrt status: error: tls/\S+: a TLS endpoint needs this process's "
                        r"certificate: set SWARMRT_TLS to its directory .*\n", err), err
    # a robot's certificate may neither put admin/fault nor hear admin/ack or admin/status
    code, _, err = got["robot_fault"]
    assert code == 1 and "did not answer `show` within 2 s" in err, err
    code, _, err = got["robot_status"]
    assert code == 1 and "sent no status within 2 s" in err, err
    # and that silence is the router's refusal, not a slow run: the operator's command, sent
    # after the robot's, reached the sim and was answered; the robot's never reached it (the
    # operator's session, on admin/**, hears every command let through and every answer)
    keys, operator = Keys(run.info["run_id"]), got["operator_after"]
    families = [(keys.parse(key), payload) for key, payload in got["admin"]]
    commands = {codec.decode(payload, "fault")["id"] for (family, topic), payload in families
                if family == "admin" and topic == "fault"}
    answers = {request for (family, request), _ in families if family == "fault_ack"}
    assert commands == answers == {operator}, (commands, answers)
    assert got["robot_statuses"] == []  # while the sim sent them, and its obs came


def test_once_the_run_is_over_status_and_faults_say_so(live):
    run, got = live
    info = json.loads((run.out / "run.json").read_text())
    assert info["exit"] == 130 and info["ended_at"] > 0
    after = got["after_status"]
    assert after.returncode == 1 and after.stdout == ""
    assert re.fullmatch(r"swarmrt status: error: the run in \S+ \(run-\w+\) has ended: at "
                        r"[\d :-]+, exit 130; its results are in \S+/result\.json \(start a new "
                        r"run with `swarmrt up --out \S+`\)\n", after.stderr), after.stderr
    code, _, err = got["after_fault"]
    assert code == 1 and "has ended" in err


def test_a_step_that_waits_for_a_held_robot_shows_it_in_the_status(tmp_path):
    """The sim publishes its status from inside its waits: while a robot is held (SIGSTOP)
    and the step waits for it (a long step timeout), the status says which robot and for how
    long, and steps on; once let go, the run goes on, exact (nothing timed out)."""
    from swarmrt.runtime.ops import live, status

    run = Run(small_config(steps=400, runtime={"step_timeout": 60.0, "ready_timeout": 120.0}),
              tmp_path / "held")
    try:
        run.connect()
        run.wait_step(20)
        address = live.locate(run.out)
        pid = run.pid_of("robot-2")
        os.kill(pid, signal.SIGSTOP)
        try:
            seen: list[dict[str, Any]] = []
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                seen.append(status.read_status(address))
                if seen[-1]["waiting"] == ["robot/2"] and seen[-1]["waiting_for"] >= 1.5:
                    break
            held = seen[-1]
            text = status.format_status(address, held)
        finally:
            os.kill(pid, signal.SIGCONT)
        assert run.wait() == 0, run.stderr.read_text()
    finally:
        run.stop()
    assert held["waiting"] == ["robot/2"] and held["waiting_for"] >= 1.5, seen[-3:]
    assert held["phase"] == "running" and held["exact"]
    assert re.search(r"waiting   \d+\.\d s for robot/2", text), text
    assert len({s["step"] for s in seen if s["waiting"] == ["robot/2"]}) == 1  # one step waited
    assert run.result()["lockstep"] == "exact", run.result()["lockstep_issues"]


def test_plain_progress_lines_when_stderr_is_not_a_terminal(tmp_path):
    proc = console("run", "--mode", "fast", "--steps", "300", "--robots", "4", "--rerun", "off",
                   "--out", str(tmp_path / "fast"), "--progress-every", "1e-9")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert "\r" not in proc.stderr and len(lines) >= 300
    assert re.fullmatch(r"run: 1/300 steps \(0%\), [\d.]+ steps/s, ETA \d+ s; R [\d.]+%, "
                        r"swarms 1, faults 0", lines[0]), lines[0]
    assert re.fullmatch(r"run: 300/300 steps \(100%\), [\d.]+ steps/s, took \d+ s; R [\d.]+%, "
                        r"swarms 1, faults 0", lines[-1]), lines[-1]
    quiet = console("run", "--mode", "fast", "--steps", "30", "--robots", "4", "--rerun", "off",
                    "--out", str(tmp_path / "quiet"), "--quiet")
    assert quiet.returncode == 0 and quiet.stderr == ""


# -- errors for people ------------------------------------------------------------------------


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


@pytest.fixture(scope="module")
def dirs(tmp_path_factory):
    """An empty directory, a run that has ended, one whose launcher died, and one whose
    router nobody answers at (its launcher, this process, still alive); an operator's
    certificate directory whose cert.pem is cut short (``damaged``)."""
    from swarmrt.runtime.ops import keys as pki

    base = tmp_path_factory.mktemp("nothing")
    pki.issue(base / "keys", robots=1, pool=1)
    damaged = base / "keys" / "operator"
    (damaged / "cert.pem").write_bytes((damaged / "cert.pem").read_bytes()[:150])
    # a role keeps trying to reach its router for ready_timeout: short here, as nobody is there
    cfg = from_dict(small_config(runtime={"ready_timeout": 5.0})).to_dict()
    made = {"empty": base / "empty", "damaged": damaged}
    made["empty"].mkdir()
    for name, extra in (("ended", {"ended_at": time.time(), "exit": 0}),
                        ("dead", {"launcher_pid": _dead_pid()}),
                        ("unreachable", {"launcher_pid": os.getpid()}),
                        ("uncertified", {"launcher_pid": os.getpid(),
                                         "tls": str(base / "no-keys" / "operator")}),
                        # run.json fields of the wrong type used to end in a traceback
                        ("bad-end", {"ended_at": "yesterday"}), ("far-end", {"ended_at": 1e300}),
                        ("big-pid", {"launcher_pid": 99999999999}), ("tls-number", {"tls": 5}),
                        ("endpoint-number", {"endpoint": 123}),
                        # a live run whose operator certificate is damaged: not "cannot reach"
                        ("damaged-tls", {"launcher_pid": os.getpid(), "tls": str(damaged)}),
                        # a bad endpoint or run id used to read as the command's own options
                        ("endpoint-garbage", {"endpoint": "garbage"}),
                        ("endpoint-empty", {"endpoint": ""}), ("run-id-slash", {"run_id": "a/b"}),
                        ("run-id-empty", {"run_id": ""})):
        out = base / name
        (out / "logs").mkdir(parents=True)
        (out / "config.json").write_text(json.dumps(cfg))
        (out / "result.json").write_text("{}")
        info = {"run_id": f"run-{name}", "endpoint": free_tcp_endpoint(),
                "launcher_pid": _dead_pid(), "roles": [], **extra}
        (out / "run.json").write_text(json.dumps(info))
        made[name] = out
    return made


# (argv with {empty}, {ended}, ... placeholders, exit code, what the one line must say)
COMMANDS = [
    ("status --run {ended}", 1, "has ended: at .*, exit 0; its results are in .*result.json"),
    ("status --run {empty}", 1, "no run in .*empty: it holds no run.json \\(start one with"),
    ("status --run {dead}", 1, "is not running: its launcher \\(pid \\d+\\) is gone"),
    ("status --run {unreachable}", 1, "cannot reach the run in .*: no router answers at tcp/"),
    ("status --connect nowhere", 2, "endpoint 'nowhere': expected <protocol>/<address>"),
    ("status --run {uncertified}", 2, "no-keys/operator: no ca.pem, cert.pem, key.pem \\(a "
     "certificate directory holds"),
    ("status --connect tls/127.0.0.1:9", 2, "a TLS endpoint needs this process's certificate: "
     "set SWARMRT_TLS"),
    ("fault show --run {unreachable} --tls {empty}", 2, "--tls \\S+empty: no ca.pem"),
    ("status --run {ended} --tls {empty}", 2, "--tls \\S+empty: no ca.pem, cert.pem, key.pem"),
    ("fault show --run {ended}", 1, "has ended"),
    ("status --run {unreachable} --tls {damaged}", 2, "--tls \\S+operator/cert.pem: not a PEM "
     "certificate \\([^/]*\\)$"),  # cryptography's reason, without its link
    ("fault show --run {unreachable} --tls {damaged}", 2, "--tls \\S+operator/cert.pem: not a "
     "PEM certificate"),
    ("status --run {damaged-tls}", 2, "\\S+operator/cert.pem: not a PEM certificate"),
    ("fault loss --loss 0.1 --run {damaged-tls}", 2, "operator/cert.pem: not a PEM certificate"),
    *((f"status --run {{{name}}}", 1,
       f"{name}/run.json is not a run's run.json \\({says}.*\\); is ")
      for name, says in (("endpoint-garbage", "endpoint 'garbage': expected <protocol>/<address>"),
                         ("endpoint-empty", "endpoint '': expected <protocol>/<address>"),
                         ("run-id-slash", "bad run id 'a/b': one chunk of letters"),
                         ("run-id-empty", "bad run id '': one chunk"))),
    *((f"status --run {{{name}}}", 1, f"run.json is not a run's run.json \\({field} is ")
      for name, field in (("bad-end", "ended_at"), ("far-end", "ended_at"),
                          ("big-pid", "launcher_pid"), ("tls-number", "tls"),
                          ("endpoint-number", "endpoint"))),
    ("fault loss --loss 0.1 --run {big-pid}", 1, "launcher_pid is 99999999999"),
    ("fault loss --loss 0.3 --run {ended}", 1, "has ended"),
    ("fault heal --run {empty}", 1, "no run in .*empty: it holds no run.json"),
    ("fault partition --between robot/1 system --run {dead}", 1, "is not running"),
    ("fault delay --delay 2 --run {unreachable}", 1, "cannot reach"),
    ("fault loss --run {ended}", 2, "`fault loss` needs --loss"),
    ("fault loss --loss 2 --run {ended}", 2, "--loss 2.0: expected a probability in \\[0, 1\\]$"),
    ("fault loss --loss 0.5 --delay 3 --run {ended}", 2, "`fault loss` takes no --delay"),
    ("fault show --between a b --run {ended}", 2, "`fault show` takes no --between"),
    ("fault loss --loss 0.5 --duration 0 --run {ended}", 2, "--duration 0: expected steps"),
    ("fault partition --between robot/1 nobody --run {ended}", 2, "'nobody' is not an endpoint"),
    ("fault kill --robot 1 --project srt-nothing-here", 1,
     "no live run in compose project 'srt-nothing-here': "),
    ("status --project srt-nothing-here", 1, "no live run in compose project 'srt-nothing-here'"),
    ("fault bandwidth --robot 1 --project srt-nothing-here", 2, "bandwidth needs --rate"),
    ("fault cut-radio --project srt-nothing-here", 2, "name the target: exactly one of"),
    ("run --config {empty}", 2, "config file .*empty cannot be read"),
    ("run --config {ended}/run.json", 2, r"run.json: unknown section \[run_id\]"),
    ("run --env {empty}", 2, "unknown map format"),
    ("run --steps 10 --out {ended}/result.json", 2, "result.json: File exists; check the path"),
    ("up --config {empty}", 2, "config file .*empty cannot be read"),
    ("up --steps 10 --out {ended}/result.json", 2, "result.json: File exists; check the path"),
    ("maps --out {ended}/result.json", 2, "result.json: File exists; check the path"),
    ("calibrate --config {ended}/run.json", 2, r"run.json: unknown section \[run_id\]"),
    ("experiment {empty}", 2, "experiment config .*empty cannot be read"),
    ("experiment {ended}/nothing.toml", 2, "experiment config .*nothing.toml does not exist"),
]


@pytest.mark.parametrize("argv,code,says", COMMANDS, ids=[c[0] for c in COMMANDS])
def test_every_command_fails_in_one_line_against_nothing_to_use(dirs, argv, code, says):
    args = [a.format(**{k: str(v) for k, v in dirs.items()}) for a in argv.split()]
    got, _, err = cli(*args)
    command = args[0]
    assert got == code, err
    assert err.endswith("\n") and err.count("\n") == 1 and "Traceback" not in err, err
    assert re.match(rf"swarmrt {command}: error: .*{says}", err), err


# The role processes, as the launcher or compose start them: each logs one ERROR line and
# exits 1. A role that cannot reach its router retries for the config's ready_timeout (5 s in
# the dirs' config), so they run side by side.
ROLE_COMMANDS = [
    ("robot --config {ended}/config.json", "no router endpoint: pass --connect"),
    ("robot --connect {endpoint} --config {ended}/config.json", "cannot open zenoh session "
     "\\(client of tcp/[\\d.:]+\\): Unable to connect .*\\(is the router up"),
    ("swarm-agent --index 0 --connect {endpoint} --config {ended}/config.json", "cannot open"),
    ("system-agent --connect {endpoint} --config {ended}/config.json", "cannot open"),
    ("sim --connect {endpoint} --config {ended}/config.json --out {empty} --pool 3",
     "cannot open"),
    ("telemetry --connect {endpoint} --config {empty} --out {empty}",
     "cannot read run config .*empty"),
    ("sim --connect {endpoint} --config {empty}/none.json --out {empty} --pool 3",
     "cannot read run config .*none.json"),
    ("router --listen {busy}", "Address already in use.*\\(is the port free"),
]


def test_every_role_process_fails_in_one_logged_line(dirs):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    values = {**{k: str(v) for k, v in dirs.items()},
              "endpoint": json.loads((dirs["ended"] / "run.json").read_text())["endpoint"],
              "busy": f"tcp/127.0.0.1:{busy.getsockname()[1]}"}
    try:
        procs = [(argv, says, subprocess.Popen(
            [*SWARMRT, *(a.format(**values) for a in argv.split())], cwd=ROOT, text=True,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE)) for argv, says in ROLE_COMMANDS]
        results = [(argv, says, *proc.communicate(timeout=120)) for argv, says, proc in procs]
    finally:
        busy.close()
    for argv, says, out, err in results:
        lines = [line for line in (out + err).splitlines() if line.strip()]
        assert len(lines) == 1 and "Traceback" not in err, (argv, out + err)
        assert re.search(rf"^[\d-]+ [\d:,]+ \S+ ERROR .*{says}", lines[0]), (argv, lines[0])
    for argv, _, proc in procs:
        assert proc.returncode == 1, argv


# -- the harness: a role that logs a traceback fails the test --------------------------------


def test_the_log_scan_finds_a_handler_that_raised_as_a_role_logs_it(tmp_path):
    """A real bus handler that raises, logged the way a role logs (the format of
    runtime/roles/base.py): the scan names the failing handler and the exception; ERROR lines
    without a traceback (a role's expected errors) are not flagged."""
    log_path = tmp_path / "logs" / "robot-1.log"
    log_path.parent.mkdir()
    handler = logging.FileHandler(log_path)
    handler.setFormatter(logging.Formatter("%(asctime)s robot/1 %(levelname)s %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    logging.getLogger("swarmrt").error("robot/1: the simulator is gone (its liveliness token "
                                       "vanished)")
    failed = threading.Event()

    def broken(_key: str, payload: bytes) -> None:
        failed.set()
        raise KeyError(payload.decode())

    try:
        with start_router() as router:
            bus = ZenohBus(router.endpoint)
            try:
                bus.subscribe(Keys("t").admin("fault"), broken)
                deadline = time.monotonic() + HANG
                while not failed.is_set() and time.monotonic() < deadline:
                    bus.publish(Keys("t").admin("fault"), b"boom")
                    failed.wait(0.1)
                time.sleep(0.2)
            finally:
                bus.close()
    finally:
        root.removeHandler(handler)
        handler.close()
    text = log_path.read_text()
    found = log_tracebacks(text)
    assert len(found) >= 1, text
    assert re.match(r"[\d-]+ [\d:,]+ robot/1 ERROR handler for swarmrt/t/admin/fault failed "
                    r"on swarmrt/t/admin/fault \.\.\. KeyError: 'boom'", found[0]), found[0]
    assert log_tracebacks("x ERROR the simulator is gone\nx INFO done\n") == []
    log_path.unlink()  # it did its job: conftest's scan must not fail this test for it
    compose = ("sim-1  | Traceback (most recent call last):\n"
               'sim-1  |   File "x.py", line 1, in f\n'
               "sim-1  |     f()\n"
               "sim-1  | ValueError: bad\n")
    assert log_tracebacks("sim-1  | 2026 sim ERROR oops\n" + compose) == [
        "sim-1  | 2026 sim ERROR oops ... sim-1  | ValueError: bad"]
