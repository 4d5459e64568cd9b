"""Every application-level live fault's effect, measured on a running ``swarmrt up`` (issue 16).

Not only that ``swarmrt fault ...`` exits 0: what the fault does to the copies the roles see.

- ``loss p`` (every radio link, from the step the sim announced to the end): the receivers'
  dropped fraction of the copies they needed in that window (``links.radio`` of result.json,
  minus the same counts of the same run cut off at the announced step) is within a 4-sigma
  binomial bound of p.
- ``delay d`` on the robots' reports to the swarm agents: a swarm agent's command answers the
  leader report it saw (``swarm_cmd.answers``, heard on the bus), stamped t-1 in step t
  without the fault, t-1-d while it is live, from the announced step on, and t-1 again after.
- ``partition`` between the robots and the swarm agents: no report crosses it (no command of
  that window answers a report stamped in it), and after ``heal`` every report does again
  (answers stamped t-1); nothing is dropped before it nor after the heal.
- ``show`` (with a ``between`` rule live) lists the rules as applied; ``heal`` ends them.
- Each takes effect from the announced step in *every* process: the live run's coverage,
  events and link counts are those of the in-process run given the rules the sim reported as
  config rules (``[[impairment]]`` from the announced steps). A process that applied a rule one
  step early or late would see other copies, and the trajectory or the counts would differ.

The faults go through the ``swarmrt fault`` console command, as README.md shows them, against
the run.json that ``swarmrt up --out DIR`` writes (``--run DIR``).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import threading
from pathlib import Path
from typing import Any

import pytest
from test_distributed import Run, rows, run_inproc, small_config

from swarmrt.runtime.bus import codec, fields
from swarmrt.runtime.cli import main
from swarmrt.runtime.config import from_dict

pytestmark = pytest.mark.slow

LOSS = 0.3
DELAY = 3
DELAY_STEPS = 80
PARTITION_STEPS = 30
"""At most radio_patience: the robots stay in their swarms, so answers resume after the heal
(the heal is sent 6 steps into the partition; it takes effect a few steps later)."""


def cli(*argv: str) -> tuple[int, str, str]:
    """``swarmrt ARGV`` in this process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


def fault(run: Run, *argv: str) -> dict[str, Any]:
    """``swarmrt fault ARGV --run OUT --json``, the console's entry point in this process (a
    new interpreter takes seconds on a loaded machine: hundreds of steps); the sim's answer."""
    code, out, err = cli("fault", *argv, "--run", str(run.out), "--json")
    assert code == 0, (argv, out, err)
    answer = json.loads(out)
    assert answer["accepted"] and answer["action"] == argv[0], answer
    return answer


def reference(run: Run, rules: list[dict[str, Any]], out: Path, steps: int | None = None) -> dict:
    """The in-process run of the live run's config with ``rules`` as config rules."""
    cfg = {**run.cfg, "impairment": rules}
    if steps is not None:
        cfg = {**cfg, "run": {**cfg["run"], "steps": steps}}
    return run_inproc(cfg, out)


def same_run(run: Run, ref_out: Path, ref: dict, rules: list[dict[str, Any]]) -> None:
    """The live run is the reference run: coverage, events (but the faults, which only the
    live run records) and the radio accounting; and the replay.json it wrote is the
    reference's config, so ``swarmrt run --mode fast --config replay.json`` reproduces it."""
    result = run.result()
    assert result["lockstep"] == "exact", result
    assert result["replay"] == "replay.json" and result["reproducible"] is True, result
    replay = json.loads((run.out / "replay.json").read_text())
    config = json.loads((run.out / "config.json").read_text())
    assert from_dict(replay).to_dict() == from_dict({**config, "impairment": rules}).to_dict()
    assert (run.out / "coverage.csv").read_text() == (ref_out / "coverage.csv").read_text()
    events = [e for e in rows(run.out / "events.csv") if e["kind"] != "fault"]
    assert events == rows(ref_out / "events.csv")
    assert result["links"]["radio"] == ref["links"]["radio"], (result["links"], ref["links"])


def copies(links: dict) -> tuple[int, int]:
    """(copies the receivers needed, copies dropped) on the radio."""
    radio = links["radio"]
    return radio["delivered"] + radio["dropped"], radio["dropped"]


# -- loss ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lossy(tmp_path_factory):
    base = tmp_path_factory.mktemp("live-loss")
    run = Run(small_config(steps=600, robots=5), base / "run")
    try:
        run.connect()
        run.wait_step(30)
        answer = fault(run, "loss", "--loss", str(LOSS))
        code = run.wait()
    finally:
        run.stop()
    assert code == 0, run.stderr.read_text()[-3000:]
    return run, answer, base


def test_loss_drops_its_fraction_of_the_copies_from_the_announced_step(lossy):
    run, answer, base = lossy
    start = answer["from_step"]
    [rule] = answer["rules"]
    assert rule["from_step"] == start and rule["loss"] == LOSS and "to_step" not in rule, rule
    assert start < run.cfg["run"]["steps"] - 300, f"the fault came late, at step {start}"
    needed, dropped = copies(run.result()["links"])
    before = reference(run, answer["rules"], base / "prefix", steps=start)
    needed_before, dropped_before = copies(before["links"])
    assert dropped_before == 0, "a copy dropped before the announced step"
    n, k = needed - needed_before, dropped - dropped_before
    bound = 4 * math.sqrt(LOSS * (1 - LOSS) / n)
    print(f"loss {LOSS} from step {start}: {k} of {n} copies dropped = {k / n:.4f} "
          f"(4-sigma bound +-{bound:.4f})")
    assert n > 1000, n
    assert abs(k / n - LOSS) <= bound, (k, n, k / n)


def test_loss_acts_from_the_announced_step_in_every_process(lossy):
    run, answer, base = lossy
    ref = reference(run, answer["rules"], base / "ref")
    same_run(run, base / "ref", ref, answer["rules"])
    # README: swarmrt run --mode fast --config results/b/replay.json
    code, _, err = cli("run", "--mode", "fast", "--config", str(run.out / "replay.json"),
                       "--out", str(base / "replayed"), "--rerun", "off", "--quiet")
    assert code == 0, err
    assert (base / "replayed" / "coverage.csv").read_text() == \
        (run.out / "coverage.csv").read_text()


# -- delay, partition, show, heal ------------------------------------------------------------------


class Answers:
    """Every answer on the bus: (the step of the swarm command that first carries it, the
    leader report stamp it answers). A leg the leader has not been seen taking is sent again
    unchanged; those copies are not new answers."""

    def __init__(self, run: Run) -> None:
        self.lock = threading.Lock()
        self.seen: list[tuple[int, int]] = []
        self._first: set[tuple[int, int]] = set()
        run.bus.subscribe(run.keys.all_swarm_cmds(), self._on_cmd)

    def _on_cmd(self, _key: str, payload: bytes) -> None:
        try:
            msg = codec.decode(payload, "swarm_cmd")
        except fields.Rejected:
            return
        answer = (msg["swarm"], msg["answers"])
        if msg["answers"] >= 0:
            with self.lock:
                if answer not in self._first:
                    self._first.add(answer)
                    self.seen.append((msg["step"], msg["answers"]))

    def lags(self, lo: int, hi: int) -> list[tuple[int, int]]:
        """(step, step - answered stamp) of the answers sent in steps lo..hi-1."""
        with self.lock:
            return sorted((t, t - a) for t, a in self.seen if lo <= t < hi)


@pytest.fixture(scope="module")
def shaped(tmp_path_factory):
    base = tmp_path_factory.mktemp("live-shaped")
    run = Run(small_config(steps=500, robots=5), base / "run")
    got: dict[str, Any] = {}
    try:
        run.connect()
        answers = Answers(run)
        run.wait_step(40)
        got["delay"] = fault(run, "delay", "--delay", str(DELAY), "--from", "robot/*", "--to",
                             "swarm-agent/*", "--duration", str(DELAY_STEPS))
        run.wait_step(got["delay"]["from_step"] + DELAY_STEPS + 30)
        got["partition"] = fault(run, "partition", "--between", "robot/*", "swarm-agent/*")
        run.wait_step(got["partition"]["from_step"] + 2)
        got["show"] = cli("fault", "show", "--run", str(run.out))
        run.wait_step(got["partition"]["from_step"] + 6)
        got["heal"] = fault(run, "heal")
        code = run.wait()
    finally:
        run.stop()
    assert code == 0, run.stderr.read_text()[-3000:]
    return run, answers, got, base


def test_delay_makes_the_reports_visible_d_steps_later_from_the_announced_step(shaped):
    _, answers, got, _ = shaped
    start = got["delay"]["from_step"]
    end = start + DELAY_STEPS
    before, during, after = (answers.lags(0, start + 1), answers.lags(start + 1 + DELAY, end + 1),
                             answers.lags(end + 1 + DELAY, got["partition"]["from_step"]))
    print(f"delay {DELAY} from step {start} to {end}: answer lags before "
          f"{sorted({lag for _, lag in before})}, during {sorted({lag for _, lag in during})}, "
          f"after {sorted({lag for _, lag in after})} ({len(before)}, {len(during)}, "
          f"{len(after)} answers)")
    assert len(before) >= 3 and len(during) >= 3 and len(after) >= 3, answers.seen
    assert {lag for _, lag in before} == {1}, before
    assert {lag for _, lag in during} == {1 + DELAY}, during
    # in between, what a swarm agent sees is the last report stamped before the rule
    for t, lag in answers.lags(start + 1, start + 1 + DELAY):
        assert t - lag < start, (t, lag)


def test_nothing_crosses_a_partition_and_everything_does_after_heal(shaped):
    run, answers, got, base = shaped
    start, healed = got["partition"]["from_step"], got["heal"]["from_step"]
    assert start < healed <= start + PARTITION_STEPS, "the heal came late (a loaded machine?)"
    rules = got["heal"]["rules"]
    assert rules[-1] == {"from_step": start, "to_step": healed, "partition": True,
                         "keys": ["radio/**"], "between": [["robot/*"], ["swarm-agent/*"]]}, rules
    # no command in the partition answers a report stamped in it
    crossed = [(t, lag) for t, lag in answers.lags(start, healed + 1) if t - lag >= start]
    assert not crossed, crossed
    after = answers.lags(healed + 1, run.cfg["run"]["steps"])
    print(f"partition from step {start}, healed at {healed}: {len(crossed)} answers crossed; "
          f"after the heal {len(after)} answers, lags {sorted({lag for _, lag in after})}")
    assert len(after) >= 3 and {lag for _, lag in after} == {1}, after
    # the radio drops nothing outside the partition (the delay drops nothing: it delays)
    needed, dropped = copies(run.result()["links"])
    to_start = reference(run, rules, base / "to-start", steps=start)
    to_heal = reference(run, rules, base / "to-heal", steps=healed + 2)
    assert copies(to_start["links"])[1] == 0
    assert copies(to_heal["links"])[1] == dropped > 0
    assert needed > copies(to_heal["links"])[0]


def test_show_lists_the_live_rules_and_heal_ends_them(shaped):
    _, _, got, _ = shaped
    code, stdout, stderr = got["show"]
    assert code == 0, stderr
    lines = stdout.splitlines()
    assert lines[0].endswith(": 2 impairment rule(s)"), stdout
    start = got["delay"]["from_step"]
    assert f"ended    delay {DELAY} steps on radio/** from robot/* to swarm-agent/*, steps " \
           f"{start}..{start + DELAY_STEPS - 1}" in lines[1], stdout
    assert "active   partition on radio/** between robot/* and swarm-agent/*" in lines[2] \
        or "pending  partition on radio/** between robot/* and swarm-agent/*" in lines[2], \
        stdout
    healed = got["heal"]["from_step"]
    assert all(r["to_step"] <= healed for r in got["heal"]["rules"]), got["heal"]


def test_delay_and_partition_act_from_the_announced_steps_in_every_process(shaped):
    run, _, got, base = shaped
    ref = reference(run, got["heal"]["rules"], base / "ref")
    same_run(run, base / "ref", ref, got["heal"]["rules"])
