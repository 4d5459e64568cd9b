"""A real Method B run leaves a run.rrd that shows the swarm: read it back and verify it."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_telemetry import blueprint_panels, panels_without_data, shown_entities

from swarmrt.runtime.cli import main
from swarmrt.runtime.telemetry.writer import read_rrd

RERUN_CLI = Path(sys.executable).with_name("rerun")
STEPS = 120
SEED = 22
"""A seed whose swarm meets a junction early (a branch at step 60 in Environment A): Method B
branches where the environment branches, so most seeds do not within 120 steps (of seeds
0..63, 11 do; this one and seed 39 first)."""


@pytest.fixture(scope="module", autouse=True)
def _no_rerun_analytics(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    home = tmp_path_factory.mktemp("rerun-home")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CONFIG_HOME", str(home / "config"))
        mp.setenv("XDG_DATA_HOME", str(home / "data"))
        subprocess.run([str(RERUN_CLI), "analytics", "disable"], check=True,
                       capture_output=True, timeout=30)
        yield


@pytest.fixture(scope="module")
def method_b_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("b-run")
    assert main(["run", "--method", "B", "--env", "A", "--steps", str(STEPS), "--seed",
                 str(SEED), "--out", str(out), "--rerun", "save", "--mode", "inproc"]) == 0
    return out


def test_the_recording_has_the_documented_entities(method_b_run: Path) -> None:
    tables = read_rrd(method_b_run / "run.rrd")
    for path in ("/world/map", "/world/robots", "/world/leaders", "/world/trails",
                 "/scalars/exploration_rate", "/scalars/swarm_count", "/events/branch"):
        assert path in tables, path


def test_one_robot_row_per_step_and_a_rising_exploration_rate(method_b_run: Path) -> None:
    tables = read_rrd(method_b_run / "run.rrd")
    steps = [s for s in tables["/world/robots"].column("step").to_pylist() if s is not None]
    assert sorted(steps) == list(range(1, STEPS + 1))
    rate = tables["/scalars/exploration_rate"]
    rows = sorted((s, v[0]) for s, v in zip(rate.column("step").to_pylist(),
                                           rate.column("Scalars:scalars").to_pylist(),
                                           strict=True) if s is not None and v)
    values = np.array([v for _, v in rows])
    assert np.all(np.diff(values) >= 0) and values[-1] > values[0]
    result = json.loads((method_b_run / "result.json").read_text())
    assert values[-1] == pytest.approx(result["final_exploration_rate"])


def test_the_branch_events_of_events_csv_are_in_the_recording(method_b_run: Path) -> None:
    rows = (method_b_run / "events.csv").read_text().splitlines()[1:]
    branches = [r for r in rows if r.split(",")[1] == "branch"]
    assert branches, f"Method B should branch within {STEPS} steps of seed {SEED} on Environment A"
    texts = read_rrd(method_b_run / "run.rrd")["/events/branch"].column("TextLog:text")
    logged = " ".join(str(t) for t in texts.to_pylist())
    for row in branches:
        assert row.split(",", 3)[3].strip('"') in logged


def test_rerun_verifies_the_file(method_b_run: Path) -> None:
    done = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(method_b_run / "run.rrd")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("b-fast")
    assert main(["run", "--method", "B", "--env", "A", "--steps", str(STEPS), "--seed",
                 str(SEED), "--out", str(out), "--rerun", "save", "--mode", "fast"]) == 0
    return out


@pytest.mark.parametrize("run", ["method_b_run", "fast_run"])
def test_every_panel_of_the_layout_has_data(run: str, request: pytest.FixtureRequest) -> None:
    assert panels_without_data(request.getfixturevalue(run) / "run.rrd") == {}


def test_counters_carry_only_what_the_mode_counts(method_b_run: Path, fast_run: Path) -> None:
    def counters(out: Path) -> set[str]:
        rrd = out / "run.rrd"
        return shown_entities(blueprint_panels(rrd)["counters"], set(read_rrd(rrd)))

    # inproc counts radio messages; an unimpaired fast run counts none, so it logs no radio
    # counters (not zeros).
    assert counters(method_b_run) == {"/scalars/collisions", "/scalars/radio_dropped",
                                      "/scalars/radio_lost"}
    assert counters(fast_run) == {"/scalars/collisions"}
