"""``swarmrt experiment`` and ``swarmrt study`` refuse a sweep of more runs than MAX_RUNS
(episodes x methods x environments, x conditions in a study) or more world-steps than
MAX_WORLD_STEPS (runs x steps) up front, in one line naming the factors, before any
environment's map or condition is made, and before anything is written."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_lab_bad_input import _experiment

from swarmrt.runtime import cli
from swarmrt.runtime.lab import checks, experiment, study
from swarmrt.runtime.lab.checks import MAX_RUNS, MAX_WORLD_STEPS, check_sweep
from swarmrt.runtime.lab.experiment import ExperimentError, load_experiment
from swarmrt.runtime.lab.study import StudyError, load_study

ROOT = Path(__file__).resolve().parents[1]


def _one_line(err: str, command: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"swarmrt {command}: error: "), err
    return lines[0]


def _study(tmp_path: Path, grid: str, episodes: int = 1, steps: int = 20,
           references: str = "[]") -> Path:
    path = tmp_path / "s.toml"
    path.write_text(f'[study]\nmethods = ["A", "B"]\nenvs = ["A"]\nepisodes = {episodes}\n'
                    f'steps = {steps}\nreferences = {references}\nout = "{tmp_path / "out"}"\n'
                    f'[study.grid]\n{grid}')
    return path


@pytest.fixture(autouse=True)
def _nothing_runs(monkeypatch) -> None:
    """A sweep that got past its checks fails here instead of running for years."""
    def refuse(*args, **kwargs):
        raise AssertionError("the sweep was planned: its size was not checked")

    monkeypatch.setattr(experiment, "plan_tasks", refuse)
    monkeypatch.setattr(study, "plan_study", refuse)
    monkeypatch.setattr(study, "estimate_sweep", refuse)


def _no_maps(monkeypatch) -> None:
    def refuse(env):
        raise AssertionError(f"a map was made ({env}) before the sweep's size was checked")

    monkeypatch.setattr(checks, "resolve_env", refuse)


def test_the_bounds_are_exact() -> None:
    assert check_sweep("x", [(MAX_RUNS, "episodes")]) == MAX_RUNS
    with pytest.raises(ValueError, match=r"more than 1,000,000 \(MAX_RUNS\)"):
        check_sweep("x", [(MAX_RUNS, "episodes"), (1, "methods")], extra=(1, "references"))
    assert check_sweep("x", [(10, "episodes")], steps=MAX_WORLD_STEPS // 10) == 10
    with pytest.raises(ValueError, match=r"\(MAX_WORLD_STEPS"):
        check_sweep("x", [(10, "episodes")], steps=MAX_WORLD_STEPS // 10 + 1)


def test_an_experiment_of_too_many_runs_is_refused_before_any_map_is_made(
        tmp_path: Path, monkeypatch, capsys) -> None:
    envs = "[" + ", ".join(f'"cave:{k}"' for k in range(20)) + "]"
    config = _experiment(tmp_path, methods='["A", "B", "C", "random", "levy", "frontier"]',
                         envs=envs, episodes=100_000)
    _no_maps(monkeypatch)
    assert cli.main(["experiment", str(config), "--workers", "1"]) == 2
    line = _one_line(capsys.readouterr().err, "experiment")
    assert ("an experiment of 100,000 episodes x 6 methods x 20 environments = 12,000,000 runs "
            "is more than 1,000,000 (MAX_RUNS); use fewer episodes, methods or environments"
            in line)
    assert not (tmp_path / "out").exists()


def test_episodes_on_the_command_line_are_bounded_the_same_way(tmp_path: Path,
                                                               capsys) -> None:
    envs = "[" + ", ".join(f'"cave:{k}"' for k in range(11)) + "]"
    config = _experiment(tmp_path, envs=envs)
    assert load_experiment(config).episodes == 1
    assert cli.main(["experiment", str(config), "--episodes", "100000"]) == 2
    assert "= 1,100,000 runs is more than 1,000,000 (MAX_RUNS)" in _one_line(
        capsys.readouterr().err, "experiment")


def test_an_experiment_of_too_many_world_steps_is_refused(tmp_path: Path, capsys) -> None:
    config = _experiment(tmp_path, methods='["A", "B"]', episodes=1000, steps=10_000_000)
    assert cli.main(["experiment", str(config)]) == 2
    line = _one_line(capsys.readouterr().err, "experiment")
    assert ("an experiment of 2,000 runs x 10,000,000 steps = 20,000,000,000 world-steps is "
            "more than 10,000,000,000 (MAX_WORLD_STEPS" in line)
    with pytest.raises(ExperimentError, match="MAX_WORLD_STEPS"):
        load_experiment(_experiment(tmp_path, episodes=1, steps=10), steps=10_000_000,
                        episodes=1001)
    assert not (tmp_path / "out").exists()


def test_a_study_of_too_many_conditions_is_refused_before_they_are_made(
        tmp_path: Path, monkeypatch, capsys) -> None:
    losses = ", ".join(f"{k / 2000:g}" for k in range(1000))
    delays = ", ".join(str(k) for k in range(1000))
    config = _study(tmp_path, f"loss = [{losses}]\ndelay = [{delays}]\n",
                    references='["levy"]')

    def refuse(*args):
        raise AssertionError("a condition was made before the study's size was checked")

    monkeypatch.setattr(study, "grid_condition", refuse)
    _no_maps(monkeypatch)
    assert cli.main(["study", str(config), "--workers", "1"]) == 2
    line = _one_line(capsys.readouterr().err, "study")
    assert ("a study of 1 episodes x 1,000,000 conditions x 1 environments x 2 methods + 1 "
            "reference runs = 2,000,001 runs is more than 1,000,000 (MAX_RUNS); use fewer "
            "episodes, conditions, environments, methods or reference runs" in line)
    assert cli.main(["study", str(config), "--estimate"]) == 2  # nothing to time either
    capsys.readouterr()
    assert not (tmp_path / "out").exists()


def test_a_study_of_too_many_world_steps_is_refused(tmp_path: Path, capsys) -> None:
    config = _study(tmp_path, "loss = [0.0, 0.5]\nbursty = [false, true]\n", episodes=400,
                    steps=10_000_000)
    # loss 0 with and without bursts is one condition: 3 conditions x 2 methods x 400
    assert cli.main(["study", str(config)]) == 2
    assert ("a study of 2,400 runs x 10,000,000 steps = 24,000,000,000 world-steps is more "
            "than 10,000,000,000 (MAX_WORLD_STEPS" in _one_line(capsys.readouterr().err,
                                                                  "study"))
    with pytest.raises(StudyError, match="MAX_WORLD_STEPS"):
        load_study(config, steps=5_000_000)
    assert load_study(config, steps=100).episodes == 400


def test_the_count_is_the_studys_runs() -> None:
    for name in ("comm.toml", "comm_tiny.toml"):
        s = load_study(ROOT / "experiments" / name)
        grid = {"loss": s.loss, "delay": s.delay, "bursty": s.bursty}
        assert study.grid_size(grid) + len(s.scenarios) == len(s.conditions())
    assert len(load_study(ROOT / "experiments" / "comm.toml").cells()) * 20 == 7440


def test_experiment_module_uses_the_shared_check() -> None:
    assert experiment.check_sweep is checks.check_sweep is study.check_sweep
