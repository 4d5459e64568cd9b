"""An interrupted ``swarmrt run --mode fast|inproc`` keeps what it did.

Ctrl-C, SIGTERM or SIGHUP stop the run at a step boundary: result.json (``"partial": true``,
the steps done), coverage.csv, events.csv, final_map.png and config.json are written from the
record so far, the command exits 128 + the signal with one line saying so, and nothing of the
run is left running. An earlier run's outputs in the same --out are removed at the start, and
nothing else there.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarmrt.runtime.episode.outputs import OUTPUT_FILES, clear_outputs

ROOT = Path(__file__).resolve().parents[1]
PATIENCE = 300.0
"""Seconds a run may show no new progress line before the test gives up on it (a loaded
machine is slow, not stuck)."""
STEPS = 1_000_000
"""Far more steps than any test waits for: the run is always stopped mid-episode."""
PROGRESS = re.compile(r"run: (\d+)/\d+ steps")


def processes_of(out: Path) -> dict[int, str]:
    """The processes whose command line names ``out`` (the run's, and nobody else's)."""
    text = subprocess.run(["ps", "-ww", "-eo", "pid=,args="], capture_output=True, text=True,
                          check=True).stdout
    procs = {}
    for line in text.splitlines():
        pid, _, args = line.strip().partition(" ")
        if str(out) in args and int(pid) != os.getpid():
            procs[int(pid)] = args
    return procs


class LocalRun:
    """``swarmrt run`` in a subprocess of its own session, its progress lines in a file."""

    def __init__(self, out: Path, mode: str, *args: str) -> None:
        self.out = out
        self.stderr = out.parent / f"{out.name}.stderr"
        with open(self.stderr, "wb") as se:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "swarmrt.runtime.cli", "run", "--mode", mode,
                 "--method", "B", "--env", "B", "--robots", "6", "--steps", str(STEPS),
                 "--out", str(out), "--rerun", "off", "--progress-every", "0.2", *args],
                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=se, stdin=subprocess.DEVNULL,
                start_new_session=True)

    def err(self) -> str:
        return self.stderr.read_text(errors="replace")

    def step(self) -> int:
        """The last step its progress lines showed (-1: none yet)."""
        steps = PROGRESS.findall(self.err())
        return int(steps[-1]) if steps else -1

    def wait_step(self, step: int) -> int:
        """Wait for a progress line at ``step`` or beyond; fails when no new progress line
        comes for PATIENCE seconds or the run ends first."""
        last, since = -1, time.monotonic()
        while (now := self.step()) < step:
            if self.proc.poll() is not None:
                pytest.fail(f"the run exited with {self.proc.returncode} before step {step}: "
                            f"{self.err()[-2000:]}")
            if now != last:
                last, since = now, time.monotonic()
            elif time.monotonic() - since > PATIENCE:
                pytest.fail(f"no progress for {PATIENCE} s (at step {now})")
            time.sleep(0.05)
        return now

    def wait(self) -> int:
        try:
            return self.proc.wait(timeout=PATIENCE)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the run did not exit within {PATIENCE} s of the signal")

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()


@pytest.fixture
def local_run(tmp_path):
    runs: list[LocalRun] = []

    def start(mode: str, *args: str, out: Path | None = None) -> LocalRun:
        run = LocalRun(out or tmp_path / "out", mode, *args)
        runs.append(run)
        return run

    yield start
    for run in runs:
        run.kill()


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize(("mode", "sig"), [("fast", signal.SIGTERM), ("inproc", signal.SIGINT),
                                           ("fast", signal.SIGHUP)])
def test_a_stopped_run_writes_its_partial_result_and_exits_128_plus_the_signal(local_run,
                                                                               mode, sig):
    run = local_run(mode)
    seen = run.wait_step(20)
    assert json.loads((run.out / "config.json").read_text())["run"]["steps"] == STEPS
    run.proc.send_signal(sig)
    code = run.wait()
    err = run.err()
    assert code == 128 + sig, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"swarmrt run: interrupted ({signal.Signals(sig).name}); partial "
                           "result ("), last
    assert "Traceback" not in err
    result = json.loads((run.out / "result.json").read_text())
    assert result["partial"] is True
    assert result["mode"] == mode
    assert seen <= result["steps"] < STEPS
    assert f"({result['steps']} of {STEPS} steps)" in last
    cov = rows(run.out / "coverage.csv")
    assert [int(r["step"]) for r in cov] == list(range(result["steps"] + 1))
    assert float(cov[-1]["exploration_rate"]) == pytest.approx(
        result["final_exploration_rate"], abs=1e-6)
    assert (run.out / "events.csv").read_text().startswith("step,kind,swarm,detail")
    assert (run.out / "final_map.png").stat().st_size > 0
    assert "telemetry" in result and "wall_seconds" in result
    assert processes_of(run.out) == {}


def test_an_earlier_runs_outputs_are_removed_at_the_start_and_nothing_else(local_run,
                                                                           tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    stale = {name: f"an earlier run's {name}\n" for name in OUTPUT_FILES}
    for name, text in stale.items():
        (out / name).write_text(text)
    (out / "notes.txt").write_text("mine\n")
    (out / "logs").mkdir()
    (out / "logs" / "sim.log").write_text("kept\n")
    run = local_run("fast", out=out)
    run.wait_step(5)
    # mid-run: nothing of the earlier run is left to be taken for this one's
    for name in ("result.json", "coverage.csv", "events.csv", "final_map.png", "run.rrd"):
        assert not (out / name).exists(), name
    assert json.loads((out / "config.json").read_text())["run"]["steps"] == STEPS
    assert (out / "notes.txt").read_text() == "mine\n"
    assert (out / "logs" / "sim.log").read_text() == "kept\n"
    run.proc.send_signal(signal.SIGTERM)
    assert run.wait() == 143, run.err()[-2000:]
    assert json.loads((out / "result.json").read_text())["partial"] is True


def test_clear_outputs_removes_only_files_of_the_known_names(tmp_path):
    (tmp_path / "result.json").write_text("{}")
    (tmp_path / "run.rrd").mkdir()  # not a file: left alone
    (tmp_path / "other.csv").write_text("x")
    assert clear_outputs(tmp_path) == ["result.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.csv", "run.rrd"]


def test_a_signal_before_the_first_step_stops_at_once_and_one_while_stepping_waits():
    from swarmrt.runtime.episode.local import StopAtStepBoundary
    from swarmrt.runtime.interrupt import Interrupted

    stop = StopAtStepBoundary()
    assert stop.defer(signal.SIGINT) is False  # set-up (numba may compile): stop at once
    stop.step_done()  # nothing held: the run goes on
    assert stop.defer(signal.SIGTERM) is True
    assert stop.defer(signal.SIGINT) is False  # a second one: at once
    with pytest.raises(Interrupted) as caught:
        stop.step_done()
    assert caught.value.signum == signal.SIGTERM  # the first signal names the exit code


def test_one_signal_while_the_outputs_are_written_waits_for_them_and_a_second_does_not():
    from swarmrt.runtime.episode.local import StopAtStepBoundary

    stop = StopAtStepBoundary()
    stop.step_done()
    stop.writing = True
    assert stop.defer(signal.SIGHUP) is True
    assert stop.signal == signal.SIGHUP
    assert stop.defer(signal.SIGHUP) is False
