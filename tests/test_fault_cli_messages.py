"""``swarmrt fault``'s one-line answers to a person, through the console's entry point in this
process, against run directories made here (a run.json as the launcher writes it):

- a container or network fault given ``--run`` (a local run's directory) says that it acts on
  docker-compose containers and which faults a local run takes (exit 2), before docker is
  asked anything;
- a radio fault to a run that has ended is refused at once; one to a run that ends (or whose
  launcher goes) while the command waits for the answer says so once the wait is over, as
  run.json then does (exit 1), and one that is still going gets the "did not answer" line;
- a fault's bad value names the command-line flag (``--loss 1.5: ...``), not the impairment
  model's path (``fault.args.loss``), checked here or refused by the sim.
"""

from __future__ import annotations

import json
import os
import re
import threading
import time
from pathlib import Path

import pytest

from swarmrt.runtime.bus import codec
from swarmrt.runtime.bus.impairment import ImpairmentModel
from swarmrt.runtime.bus.keys import Keys
from swarmrt.runtime.bus.transport import ZenohBus, free_tcp_endpoint, start_router
from swarmrt.runtime.cli import main
from swarmrt.runtime.cli.faults import RADIO_ACTIONS
from swarmrt.runtime.ops import live, netfault

HANG = 60.0
"""Seconds a wait for something that must come gives up after (only a guard against a hang)."""
WAIT = 1.5
"""The ``--timeout`` of a command that is to get no answer."""


def write_run_json(out: Path, **extra) -> dict:
    """``out/run.json`` as the launcher of ``swarmrt up --out OUT`` writes it while the run
    runs (``extra``: e.g. the ``ended_at`` and ``exit`` it adds at the end)."""
    out.mkdir(parents=True, exist_ok=True)
    info = {"run_id": f"run-{out.name}", "endpoint": free_tcp_endpoint(),
            "launcher_pid": os.getpid(), "roles": ["robot-0", "router", "sim"], **extra}
    (out / "run.json").write_text(json.dumps(info, indent=2) + "\n")
    return info


def end_run(out: Path, code: int = 0) -> dict:
    """Mark the run in ``out`` over, as the launcher does once it stopped every role."""
    info = json.loads((out / "run.json").read_text())
    info.update(ended_at=round(time.time(), 3), exit=code)
    (out / "run.json").write_text(json.dumps(info, indent=2) + "\n")
    return info


def fault(capsys, *argv: str) -> tuple[int, str, str]:
    """``swarmrt fault ARGV``: (exit code, stdout, stderr)."""
    code = main(["fault", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str) -> str:
    """The error line, checked to be the only one and no traceback."""
    assert err.endswith("\n") and err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("swarmrt fault: error: "), err
    return err.removeprefix("swarmrt fault: error: ").rstrip("\n")


# -- 1. container faults act on docker-compose runs, not on a local run ----------------------


@pytest.fixture
def no_docker(monkeypatch) -> list[tuple[str, ...]]:
    """Every docker command the fault would run, recorded, none run."""
    calls: list[tuple[str, ...]] = []

    def docker(*args: str, **_kw) -> str:
        calls.append(args)
        raise netfault.NetFaultError("docker was asked")

    monkeypatch.setattr(netfault, "docker", docker)
    return calls


CONTAINER_FAULTS = [["kill", "--robot", "3"], ["pause", "--service", "system-agent"],
                    ["restart", "--robot", "1"], ["cut-radio", "--robot", "2"],
                    ["net-loss", "--robot", "2", "--loss", "0.3"],
                    ["bandwidth", "--container", "c1", "--rate", "100kbit"]]


@pytest.mark.parametrize("run", ["live", "ended", "no-run-json"])
@pytest.mark.parametrize("argv", CONTAINER_FAULTS, ids=[a[0] for a in CONTAINER_FAULTS])
def test_a_container_fault_given_a_local_run_says_which_faults_a_local_run_takes(
        tmp_path, capsys, no_docker, monkeypatch, argv, run):
    monkeypatch.setenv("COMPOSE_PROJECT_NAME", "walk")
    out = tmp_path / "b-dist"
    if run == "no-run-json":
        out.mkdir()
    else:
        write_run_json(out, **({"ended_at": time.time(), "exit": 0} if run == "ended" else {}))
    code, stdout, err = fault(capsys, argv[0], "--run", str(out), *argv[1:])
    line = one_line(err)
    assert code == 2 and stdout == ""
    assert line == (f"`fault {argv[0]}` acts on docker-compose containers (name the run with "
                    f"--project), and --run {out} names a local run (`swarmrt up`): for a local "
                    f"run use a radio fault: {', '.join(RADIO_ACTIONS)}")
    assert "walk" not in line and no_docker == []


def test_a_container_fault_given_run_and_project_is_refused_too(tmp_path, capsys, no_docker):
    write_run_json(tmp_path / "b-dist")
    code, _, err = fault(capsys, "kill", "--robot", "3", "--project", "walk", "--run",
                         str(tmp_path / "b-dist"))
    assert code == 2 and "acts on docker-compose containers" in one_line(err)
    assert no_docker == []


def test_a_container_fault_without_run_still_looks_for_its_compose_project(capsys, no_docker):
    code, _, err = fault(capsys, "kill", "--robot", "3", "--project", "walk")
    assert code == 1 and one_line(err).startswith("no live run in compose project 'walk': ")
    assert no_docker  # it went on to docker, as before


def test_a_radio_fault_given_the_same_run_goes_to_it(tmp_path, capsys):
    out = tmp_path / "b-dist"
    write_run_json(out, ended_at=time.time(), exit=0)
    code, _, err = fault(capsys, "loss", "--loss", "0.2", "--run", str(out))
    assert code == 1 and re.match(rf"the run in {re.escape(str(out))} \(run-b-dist\) has "
                                  r"ended: at [\d: -]+, exit 0", one_line(err)), err


# -- 2. a run that has ended, or ends while the command waits --------------------------------


def ended_line(out: Path, info: dict) -> str:
    stamp = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(info["ended_at"]))
    return f"the run in {out} ({info['run_id']}) ended at {stamp} (exit {info['exit']})"


def test_a_fault_to_a_run_that_has_ended_is_refused_at_once(tmp_path, capsys):
    out = tmp_path / "over"
    info = write_run_json(out, ended_at=round(time.time(), 3), exit=0)
    started = time.monotonic()
    code, stdout, err = fault(capsys, "partition", "--between", "robot/0", "system", "--run",
                              str(out), "--timeout", "30")
    line = one_line(err)
    assert code == 1 and stdout == "" and time.monotonic() - started < 30 / 2
    stamp = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(info["ended_at"]))
    assert line.startswith(f"the run in {out} (run-over) has ended: at {stamp}, exit 0; "), line


@pytest.fixture(scope="module")
def router():
    """A router in this process: where the run.json made here says the run is."""
    with start_router() as r:
        yield r


class SilentSim:
    """In the sim's place on ``router``: hears every command on the run's admin/fault,
    answers none, and calls ``on_command(msg)`` on the first one."""

    def __init__(self, router, run_id: str, on_command) -> None:
        self.keys = Keys(run_id)
        self.heard = threading.Event()
        self.on_command = on_command
        self.bus = ZenohBus(router.endpoint)
        self.bus.subscribe(self.keys.admin("fault"), self._on_fault)

    def _on_fault(self, _key: str, payload: bytes) -> None:
        msg = codec.decode(payload, "fault")
        if not self.heard.is_set():
            self.on_command(self, msg)
            self.heard.set()

    def close(self) -> None:
        self.bus.close()


@pytest.fixture
def silent_sim(router):
    made: list[SilentSim] = []

    def make(run_id: str, on_command=lambda sim, msg: None) -> SilentSim:
        made.append(SilentSim(router, run_id, on_command))
        return made[-1]

    yield make
    for sim in made:
        sim.close()


def test_a_run_that_ends_while_the_command_waits_is_named_as_ended(tmp_path, capsys, router,
                                                                   silent_sim):
    out = tmp_path / "ends"
    write_run_json(out, endpoint=router.endpoint)
    ended: dict = {}
    sim = silent_sim("run-ends", lambda _sim, _msg: ended.update(end_run(out, code=0)))
    code, stdout, err = fault(capsys, "partition", "--between", "robot/0", "system", "--run",
                              str(out), "--timeout", str(WAIT))
    line = one_line(err)
    assert sim.heard.is_set() and ended, "the command never reached the run"
    assert code == 1 and stdout == ""
    assert line == f"{ended_line(out, ended)} before it answered `partition`; its outputs " \
                   f"are in {out}"


def test_a_run_whose_launcher_goes_while_the_command_waits_is_named_as_stopped(
        tmp_path, capsys, router, silent_sim, monkeypatch):
    out = tmp_path / "gone"
    info = write_run_json(out, endpoint=router.endpoint)
    sim = silent_sim("run-gone")
    monkeypatch.setattr(live, "_alive", lambda pid: not sim.heard.is_set())
    code, _, err = fault(capsys, "loss", "--loss", "0.4", "--run", str(out), "--timeout",
                         str(WAIT))
    assert sim.heard.is_set() and code == 1
    assert one_line(err) == (f"the run in {out} (run-gone) stopped (its launcher, pid "
                             f"{info['launcher_pid']}, is gone) before it answered `loss`; its "
                             f"outputs are in {out}")


def test_a_run_still_going_that_does_not_answer_gets_the_did_not_answer_line(
        tmp_path, capsys, router, silent_sim):
    out = tmp_path / "going"
    write_run_json(out, endpoint=router.endpoint)
    sim = silent_sim("run-going")
    code, _, err = fault(capsys, "partition", "--between", "robot/0", "system", "--run",
                         str(out), "--timeout", str(WAIT))
    line = one_line(err)
    assert sim.heard.is_set() and code == 1
    assert line.startswith(f"the run in {out} (run-going) did not answer `partition` within "), \
        line
    assert "ended" not in line


# -- 3. a bad value names its flag -----------------------------------------------------------


BAD_VALUES = [
    (["loss", "--loss", "1.5"], "--loss 1.5: expected a probability in [0, 1]"),
    (["loss", "--loss", "-0.5"], "--loss -0.5: expected a probability in [0, 1]"),
    (["loss"], "`fault loss` needs --loss (the loss to apply)"),
    (["delay", "--delay", "-1"], "--delay -1: expected an integer in [0, 2147483647]"),
    (["delay", "--delay", "1", "--jitter", "-3"],
     "--jitter -3: expected an integer in [0, 2147483647]"),
    (["delay", "--jitter", "2"], "`fault delay` needs --delay (the delay to apply)"),
    (["burst", "--p-good-to-bad", "1.5", "--p-bad-to-good", "0.1"],
     "--p-good-to-bad 1.5: expected a probability in [0, 1]"),
    (["burst", "--p-good-to-bad", "0.1", "--p-bad-to-good", "2"],
     "--p-bad-to-good 2.0: expected a probability in [0, 1]"),
    (["burst", "--p-good-to-bad", "0.1", "--p-bad-to-good", "0.2", "--loss-in-good", "-1"],
     "--loss-in-good -1.0: expected a probability in [0, 1]"),
    (["burst", "--p-good-to-bad", "0.1", "--p-bad-to-good", "0.2", "--loss-in-bad", "7"],
     "--loss-in-bad 7.0: expected a probability in [0, 1]"),
    (["burst", "--p-bad-to-good", "0.1"],
     "`fault burst` needs --p-good-to-bad (a transition probability)"),
    (["partition", "--between", "robot/1", "nobody"], "--between nobody: 'nobody' is not an "
     "endpoint; "),
    (["partition", "--from", "system", "robot/x"], "--from robot/x: unknown endpoint 'robot/x'; "),
    (["partition", "--to", "robot/1/2"], "--to robot/1/2: unknown endpoint 'robot/1/2'; "),
    (["loss", "--loss", "0.1", "--keys", "radio/**", "foo/bar"],
     "--keys foo/bar: 'foo/bar' is not a radio key; "),
    (["loss", "--loss", "0.1", "--keys", "radio/nothing"],
     "--keys radio/nothing: 'radio/nothing' matches no radio key; "),
    (["partition", "--between", "robot/1", "system", "--from", "robot/2"],
     "--from robot/2: use either between or from/to, not both"),
]


@pytest.mark.parametrize("argv,says", BAD_VALUES, ids=[" ".join(a) for a, _ in BAD_VALUES])
def test_a_bad_fault_value_names_the_flag_not_the_models_path(tmp_path, capsys, argv, says):
    out = tmp_path / "over"  # checked before any run is looked at: this one has ended
    write_run_json(out, ended_at=time.time(), exit=0)
    code, stdout, err = fault(capsys, *argv, "--run", str(out))
    line = one_line(err)
    assert code == 2 and stdout == ""
    assert line.startswith(says), line
    assert "fault.args" not in line and "got" not in line.removeprefix(says)


class RefusingSim(SilentSim):
    """In the sim's place: refuses every command with ``reason(msg)``."""

    def __init__(self, router, run_id: str, reason) -> None:
        super().__init__(router, run_id, lambda sim, msg: None)
        self.reason = reason

    def _on_fault(self, key: str, payload: bytes) -> None:
        msg = codec.decode(payload, "fault")
        answer = codec.encode("fault_ack", step=12, id=msg["id"], action=msg["action"],
                              accepted=False, from_step=-1, reason=self.reason(msg), rules=[])
        self.bus.publish(self.keys.fault_ack(msg["id"]), answer)
        self.heard.set()


def model_refusal(msg: dict) -> str:
    """The sim's reason, from the impairment model of a run of 3 robots, as the sim words it."""
    try:
        ImpairmentModel(0).apply_fault({"step": 0, "action": msg["action"],
                                        "args": msg["args"]}, robots=3)
    except ValueError as err:
        return str(err)
    raise AssertionError(f"the model took {msg}")


REFUSALS = [
    (["partition", "--between", "robot/9", "system"], model_refusal,
     "--between robot/9: robot/9 is no robot of this run (robot/0 .. robot/2)"),
    (["loss", "--loss", "0.2", "--keys", "radio/robot/5/report"], model_refusal,
     "--keys radio/robot/5/report: key pattern 'radio/robot/5/report' selects no radio key of "
     "this run (its robots are robot/0 .. robot/2)"),
    (["loss", "--loss", "0.2"], lambda msg: "the episode is over (it ended at step 12 of 12)",
     "the episode is over (it ended at step 12 of 12)"),
]


@pytest.mark.parametrize("argv,reason,says", REFUSALS, ids=[" ".join(a) for a, _, _ in REFUSALS])
def test_a_refusal_by_the_sim_names_the_flag_too(tmp_path, capsys, router, argv, reason, says):
    out = tmp_path / "refuses"
    write_run_json(out, endpoint=router.endpoint)
    sim = RefusingSim(router, "run-refuses", reason)
    try:
        code, stdout, err = fault(capsys, *argv, "--run", str(out), "--timeout", str(HANG))
    finally:
        sim.close()
    assert sim.heard.is_set() and code == 1 and stdout == ""
    assert one_line(err) == f"the run in {out} (run-refuses) refused `{argv[0]}`: {says}"
