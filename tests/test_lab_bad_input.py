"""Bad input to ``swarmrt experiment``, ``study`` and ``report``: cells or environments of
one name, damaged run files and trajectories on resume, one rule for a whole run file,
hand-edited study.json fields and narrow grids in the report, report paths that cannot be
written, ``--fraction`` without ``--estimate``, one map spelled twice, and what an
interruption saved. Each is a one-line error (exit 2) or a named re-run, never a traceback."""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest

from swarmrt.runtime import cli
from swarmrt.runtime.lab import checks, experiment, report, study
from swarmrt.runtime.lab.experiment import ExperimentError, load_experiment, run_experiment
from swarmrt.runtime.lab.report import check_report_path, load_results, write_report
from swarmrt.runtime.lab.study import CLEAN, StudyError, check_fraction, load_study, run_study

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "experiments" / "scenarios" / "radio_down_early.toml"


def one_line_error(err: str, command: str, message: str) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"swarmrt {command}: error: ") and message in lines[0], err


def _study(tmp_path: Path, grid: str = "", extra: str = "", envs: str = '["A"]',
           episodes: int = 1) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(f'[study]\nmethods = ["A"]\nenvs = {envs}\nepisodes = {episodes}\n'
                    f'steps = 20\nout = "{tmp_path / "out"}"\n{extra}[study.grid]\n{grid}')
    return path


def _experiment(tmp_path: Path, envs: str = '["A"]', methods: str = '["A"]',
                episodes: int = 1, steps: int = 20) -> Path:
    path = tmp_path / "e.toml"
    path.write_text(f'[experiment]\nmethods = {methods}\nenvs = {envs}\nepisodes = {episodes}\n'
                    f'steps = {steps}\nout = "{tmp_path / "out"}"\n')
    return path


def _room(path: Path) -> Path:
    """A walled room of 60 x 80 pixels."""
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.ones((60, 80))
    img[0, :] = img[-1, :] = img[:, 0] = img[:, -1] = 0
    plt.imsave(path, img, cmap="gray", vmin=0, vmax=1)
    return path


# -- 1. two cells (or environments) of one name ------------------------------------------------


@pytest.mark.parametrize(("grid", "extra", "message"), [
    ("loss = [0.1, 0.1000001]\n", "",
     "the grid's loss 0.1, delay 0, i.i.d. and the grid's loss 0.1000001, delay 0, i.i.d. "
     "give the same cell name 'loss0.1-delay0-iid'"),
    ("delay = [0, 3]\n", f'[[study.scenario]]\nname = "loss0-delay3"\nconfig = "{SCENARIO}"\n',
     "the grid's loss 0.0, delay 3 and [[study.scenario]] 'loss0-delay3' give the same cell "
     "name 'loss0-delay3'"),
])
def test_two_cells_of_one_name_are_refused_before_anything_runs(tmp_path, capsys, grid, extra,
                                                                message):
    config = _study(tmp_path, grid, extra)
    with pytest.raises(StudyError, match="overwrite each other"):
        load_study(config)
    assert cli.main(["study", str(config), "--workers", "1"]) == 2
    one_line_error(capsys.readouterr().err, "study", message)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["study", "experiment"])
def test_map_files_whose_names_flatten_alike_are_refused_by_both(tmp_path, capsys, command):
    _room(tmp_path / "maps" / "x-y.png")
    _room(tmp_path / "maps" / "x_y.png")
    envs = json.dumps([str(tmp_path / "maps" / "x-y.png"), str(tmp_path / "maps" / "x_y.png")])
    config = _study(tmp_path, envs=envs) if command == "study" else \
        _experiment(tmp_path, envs=envs)
    assert cli.main([command, str(config), "--workers", "1"]) == 2
    one_line_error(capsys.readouterr().err, command, "x_y.png' give the same file names")
    assert not (tmp_path / "out").exists()


def test_study_and_experiment_share_one_environment_check():
    assert study.check_envs is checks.check_envs is experiment.check_envs
    assert study.env_slug is checks.env_slug is experiment.env_slug


# -- 7. one map spelled twice ------------------------------------------------------------------


@pytest.mark.parametrize("load", [load_study, load_experiment])
@pytest.mark.parametrize("envs", [["cave:1", "cave:01"], ["a", "A"], ["MAP", "./MAP"]])
def test_one_map_spelled_twice_is_a_duplicate(tmp_path, monkeypatch, load, envs):
    monkeypatch.chdir(tmp_path)
    _room(tmp_path / "room.png")
    envs = [e.replace("MAP", "room.png") for e in envs]
    config = _study(tmp_path, envs=json.dumps(envs)) if load is load_study else \
        _experiment(tmp_path, envs=json.dumps(envs))
    error = StudyError if load is load_study else ExperimentError
    with pytest.raises(error, match=re.escape(f"lists a value twice: '{envs[0]}' and "
                                              f"'{envs[1]}' are the same map")):
        load(config)


def test_caves_of_different_seeds_are_two_maps(tmp_path):
    exp = load_experiment(_experiment(tmp_path, envs='["cave:1", "cave:2", "CAVE:3"]'))
    assert exp.envs == ("cave:1", "cave:2", "CAVE:3")


# -- 2. damaged run files and trajectories of an experiment ------------------------------------


# Each test runs its own (a second or two): the code fingerprint of OUT changes whenever
# the dynamics' source does, so results kept over a module would go stale under an edit.


@pytest.fixture
def finished_experiment(tmp_path):
    """1 environment x 2 methods x 2 episodes of 20 steps."""
    config = _experiment(tmp_path, methods='["A", "B"]', episodes=2)
    assert run_experiment(config, workers=1, progress_stream=io.StringIO())["executed"] == 4
    return config, tmp_path / "out"


def _without(path: Path, key: str) -> None:
    doc = json.loads(path.read_text())
    del doc[key]
    path.write_text(json.dumps(doc))


def _npz_without_meta(path: Path) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
    with path.open("wb") as f:
        np.savez(f, **arrays)


@pytest.mark.parametrize(("victim", "damage", "why"), [
    ("A-A-1000.npz", lambda p: p.write_bytes(p.read_bytes()[:200]), "BadZipFile"),
    ("A-B-1000.npz", _npz_without_meta, "meta"),
    ("A-B-1001.json", lambda p: _without(p, "result"), "no 'result'"),
    ("A-A-1001.json", lambda p: _without(p, "explored"), "no 'explored'"),
    ("A-A-1001.json", lambda p: p.write_text('{"config_hash": "x"'), "not JSON"),
])
def test_a_damaged_run_of_an_experiment_is_named_and_run_again(finished_experiment, tmp_path,
                                                               victim, damage, why):
    config, out = finished_experiment
    damage(out / "runs" / victim)
    stream = io.StringIO()
    again = run_experiment(config, out=out, workers=1, progress_stream=stream)
    assert (again["executed"], again["skipped"]) == (1, 3)
    named = [line for line in stream.getvalue().splitlines() if "unreadable" in line]
    assert len(named) == 1 and named[0].startswith(f"{out / 'runs' / victim}: unreadable (")
    assert why in named[0] and named[0].endswith("running it again")
    again = run_experiment(config, out=out, workers=1, progress_stream=io.StringIO())
    assert again["executed"] == 0  # whole again


def test_a_damaged_run_is_one_line_on_the_command_line_too(finished_experiment, tmp_path,
                                                           capsys):
    config, out = finished_experiment
    (out / "runs" / "A-A-1000.npz").write_bytes(b"PK\x03\x04 truncated")
    assert cli.main(["experiment", str(config), "--out", str(out), "--workers", "1"]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert f"{out / 'runs' / 'A-A-1000.npz'}: unreadable (BadZipFile" in err


def test_a_run_of_another_config_is_still_an_error(finished_experiment, tmp_path):
    config, out = finished_experiment
    path = out / "runs" / "A-A-1001.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "config_hash": "0" * 16}))
    with pytest.raises(ExperimentError, match="different config"):
        run_experiment(config, out=out, workers=1, progress_stream=io.StringIO())


# -- 3. a study's done-check and the report read a run by one rule -----------------------------


@pytest.fixture
def finished_study(tmp_path):
    """Method A in Environment A, unimpaired and at loss 0.5, 1 episode of 20 steps."""
    config = _study(tmp_path, "loss = [0.0, 0.5]\n")
    assert run_study(config, workers=1, progress_stream=io.StringIO())["executed"] == 2
    return config, tmp_path / "out"


@pytest.mark.parametrize(("victim", "damage", "why"), [
    (f"{CLEAN}/A-A-1000.json", lambda p: _without(p, "result"), "no 'result'"),
    (f"{CLEAN}/A-A-1000.json", lambda p: _without(p, "timeline"), "no 'timeline'"),
    ("loss0.5-delay0-iid/A-A-1000.json", lambda p: _without(p, "env"), "no 'env'"),
])
def test_a_run_the_report_cannot_read_is_run_again_by_the_study(finished_study, tmp_path,
                                                                 victim, damage, why):
    config, out = finished_study
    damage(out / "runs" / victim)
    assert load_results(out).unreadable == [f"runs/{victim}"]
    stream = io.StringIO()
    again = run_study(config, out=out, workers=1, progress_stream=stream)
    assert (again["executed"], again["skipped"]) == (1, 1)
    assert f"{out / 'runs' / victim}: unreadable ({why}); running it again" in stream.getvalue()
    assert load_results(out).unreadable == []


def test_the_study_and_the_report_use_one_rule():
    assert report.read_study_run is study.read_study_run
    assert study.read_run is experiment.read_run


# -- 4. the report: a narrow loss range, a hand-edited study.json ------------------------------


@pytest.fixture(scope="module")
def narrow_study(tmp_path_factory):
    """Two losses 1e-6 apart (one label would not fit between them in data coordinates);
    the report reads no code fingerprint, so one run serves the module."""
    base = tmp_path_factory.mktemp("narrow")
    config = _study(base, "loss = [0.1, 0.100001]\n")
    run_study(config, workers=1, progress_stream=io.StringIO())
    return base / "out"


def test_a_report_of_a_narrow_loss_range_draws_its_figures(narrow_study, tmp_path):
    page = write_report(narrow_study, tmp_path / "r.md")
    assert (tmp_path / "r" / "t50_vs_loss.png").stat().st_size > 5000
    assert "(r/t50_vs_loss.png)" in page.read_text()


@pytest.mark.parametrize(("field", "value", "message"), [
    ("steps", "x", "study steps must be an integer"),
    ("loss", "abc", "study loss must be a non-empty list of numbers"),
    ("envs", None, "study envs must be a non-empty list of strings"),
    ("conditions", [{"slug": "clean"}], "study conditions[0] kind is missing or invalid"),
    ("methods", "missing", "study methods is missing"),
])
def test_a_hand_edited_study_json_is_one_line_naming_the_field(narrow_study, tmp_path, capsys,
                                                               field, value, message):
    out = tmp_path / "out"
    shutil.copytree(narrow_study, out)
    doc = json.loads((out / "study.json").read_text())
    if value == "missing":
        del doc["study"][field]
    else:
        doc["study"][field] = value
    (out / "study.json").write_text(json.dumps(doc))
    with pytest.raises(StudyError, match=r"study\.json: study "):
        load_results(out)
    assert cli.main(["report", str(out), "--out", str(tmp_path / "r.md")]) == 2
    one_line_error(capsys.readouterr().err, "report", message)


def test_a_hand_edited_session_line_is_not_counted(narrow_study, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(narrow_study, out)
    with (out / "sessions.jsonl").open("a") as f:
        f.write('{"wall_seconds": "x", "executed": 1}\n[1]\n{"wall_seconds": 1, "workers": "a"}\n')
    text = write_report(out, tmp_path / "r.md").read_text()
    assert "in 1 session(s)" in text


# -- 5. report paths that cannot be written ----------------------------------------------------


def test_report_paths_that_cannot_be_written_are_refused(narrow_study, tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    (tmp_path / "figs").write_text("x")
    cases = [(tmp_path / "adir", f"{tmp_path / 'adir'} is a directory"),
             (tmp_path / "afile" / "x.md", f"{tmp_path / 'afile'} is not a directory"),
             (tmp_path / "noext", "has no suffix"),
             (tmp_path / "figs.md", f"{tmp_path / 'figs'} is not a directory")]
    for path, message in cases:
        with pytest.raises(StudyError, match=r"directory|suffix"):
            check_report_path(path)
        assert cli.main(["report", str(narrow_study), "--out", str(path)]) == 2
        one_line_error(capsys.readouterr().err, "report", message)
    check_report_path(tmp_path / "new" / "r.md")  # a folder to make is fine


def test_experiment_doc_that_is_a_directory_is_refused_before_running(tmp_path, capsys):
    config = _experiment(tmp_path)
    assert cli.main(["experiment", str(config), "--workers", "1", "--doc", str(tmp_path)]) == 2
    one_line_error(capsys.readouterr().err, "experiment", f"{tmp_path} is a directory")
    assert not (tmp_path / "out").exists()


# -- 6. --fraction without --estimate ----------------------------------------------------------


def test_fraction_is_only_for_estimate():
    assert check_fraction(None, estimate=False) == study.DEFAULT_FRACTION
    assert check_fraction(0.5, estimate=True) == 0.5
    with pytest.raises(StudyError, match="does nothing without --estimate"):
        check_fraction(0.5, estimate=False)
    with pytest.raises(StudyError, match=r"must be in \(0, 1\]"):
        check_fraction(0.0, estimate=True)


# -- 8. what an interruption saved -------------------------------------------------------------


def _first_task_then_ctrl_c(tasks, workers, bar, work=experiment.run_task):
    bar.finish_runs(len(work(tasks[0], bar.advance)))
    raise KeyboardInterrupt


@pytest.mark.parametrize("command", ["experiment", "study"])
def test_an_interruption_says_how_many_runs_are_saved(tmp_path, capsys, monkeypatch, command):
    monkeypatch.setattr(experiment, "_execute", _first_task_then_ctrl_c)
    config = _experiment(tmp_path, methods='["A", "B"]', episodes=2) if command == \
        "experiment" else _study(tmp_path, "loss = [0.0, 0.5]\n", episodes=2)
    out = tmp_path / "out"
    assert cli.main([command, str(config), "--workers", "1"]) == 130
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last == (f"swarmrt {command}: interrupted (SIGINT); 2 of 4 runs saved in {out} (a "
                    "batch still stepping keeps none of its runs); the same command resumes "
                    "the rest")
    monkeypatch.undo()
    resumed = run_experiment(config, workers=1, progress_stream=io.StringIO()) if command == \
        "experiment" else run_study(config, workers=1, progress_stream=io.StringIO())
    assert (resumed["executed"], resumed["skipped"]) == (2, 2)


def test_a_real_ctrl_c_says_what_was_saved(tmp_path):
    """SIGINT to the command while its one batch steps: nothing of it is saved, and the
    line says so."""
    config = _experiment(tmp_path, steps=1_000_000)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "swarmrt.runtime.cli", "experiment",
                             str(config), "--workers", "1"], stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    deadline = time.monotonic() + 300  # a bound for a loaded machine, not a speed test
    while not (out / "experiment.json").exists() and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.1)
    time.sleep(2.0)  # stepping now
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == (
        f"swarmrt experiment: interrupted (SIGINT); 0 of 1 runs saved in {out} (a batch "
        "still stepping keeps none of its runs); the same command resumes the rest")




# -- the command line's own refusals, before anything runs ---------------------------------------


@pytest.mark.parametrize("table", ['[telemetry]\nrerun = "save"\n',
                                   "[runtime]\nstep_timeout = 9.0\n"])
def test_tables_the_fast_path_never_reads_are_refused(tmp_path, capsys, table):
    experiment_config = _experiment(tmp_path)
    experiment_config.write_text(experiment_config.read_text() + table)
    assert cli.main(["experiment", str(experiment_config), "--workers", "1"]) == 2
    assert "fast path" in capsys.readouterr().err
    study_config = _study(tmp_path, "loss = [0.0]\n")
    study_config.write_text(table + study_config.read_text())
    assert cli.main(["study", str(study_config), "--workers", "1"]) == 2
    assert "fast path" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, message", [
    (["--fraction", "0.5"], "does nothing without --estimate"),
    (["--estimate", "--report", "r.md"], "--estimate runs none"),
    (["--report", "afile/x.md"], "afile"),
])
def test_study_options_that_cannot_work_are_refused_before_it_runs(tmp_path, capsys,
                                                                   monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("a file, not a folder")
    config = _study(tmp_path, "loss = [0.0]\n")
    assert cli.main(["study", str(config), "--workers", "1", *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
