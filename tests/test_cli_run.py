"""``swarmrt run`` on tiny budgets: its outputs, its errors, and every config file in the repo."""

from __future__ import annotations

import csv
import json
import tomllib
from dataclasses import fields
from pathlib import Path

import pytest
from PIL import Image

from swarmrt.runtime.cli import main
from swarmrt.runtime.config import RunConfig, from_dict, load

ROOT = Path(__file__).resolve().parents[1]
RESULT_KEYS = {"final_exploration_rate", "steps_to_50", "steps_to_80", "efficiency",
               "collisions", "branches", "merges", "steps", "seed", "method", "env", "robots",
               "mode"}
SECTIONS = {f.name for f in fields(RunConfig)}


def run(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(["run", "--rerun", "off", *args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def check_outputs(out: Path, result: dict, steps: int) -> list[dict[str, str]]:
    """result.json, coverage.csv, events.csv and final_map.png as documented."""
    assert json.loads((out / "result.json").read_text()) == result
    assert set(result) >= RESULT_KEYS
    assert result["steps"] == steps
    assert 0.0 < result["final_exploration_rate"] < 1.0
    assert result["efficiency"] == pytest.approx(result["final_exploration_rate"] / steps)
    assert isinstance(result["collisions"], int) and result["collisions"] >= 0
    for key in ("steps_to_50", "steps_to_80"):
        assert result[key] is None or 0 <= result[key] <= steps

    assert (out / "coverage.csv").read_text().splitlines()[0] == \
        "step,explored_cells,exploration_rate"
    cov = rows(out / "coverage.csv")
    assert [int(r["step"]) for r in cov] == list(range(steps + 1))  # step 0 = deployment
    cells = [int(r["explored_cells"]) for r in cov]
    assert cells == sorted(cells) and cells[0] > 0
    rates = [float(r["exploration_rate"]) for r in cov]
    assert rates[-1] == pytest.approx(result["final_exploration_rate"], abs=1e-6)
    assert rates[-1] == pytest.approx(cells[-1] / result["explorable_cells"], abs=1e-6)

    assert (out / "events.csv").read_text().splitlines()[0] == "step,kind,swarm,detail"
    events = rows(out / "events.csv")
    assert sum(e["kind"] == "branch" for e in events) == result["branches"]
    assert sum(e["kind"] == "merge" for e in events) == result["merges"]
    assert all(0 < int(e["step"]) <= steps for e in events)

    with Image.open(out / "final_map.png") as img:
        assert img.format == "PNG" and min(img.size) > 50
    return events


def test_run_writes_every_output(tmp_path, capsys):
    out = tmp_path / "run"
    rc, stdout, err = run(capsys, "--steps", "30", "--out", str(out), "--json")
    assert rc == 0, err
    result = json.loads(stdout)
    check_outputs(out, result, 30)
    assert (result["method"], result["env"], result["robots"], result["mode"], result["seed"]) \
        == ("A", "A", 20, "fast", 0)  # the defaults: the paper's Method A
    assert result["steps_to_50"] is None and result["steps_to_80"] is None  # 30 steps: no
    assert result["branches"] == result["merges"] == 0
    config = json.loads((out / "config.json").read_text())
    assert config["run"]["steps"] == 30 and config["system"]["branching"] is False


def test_inproc_mode_gives_the_same_episode_as_fast(tmp_path, capsys):
    args = ["--method", "B", "--robots", "20", "--steps", "100", "--seed", "22", "--json"]
    rc, stdout, err = run(capsys, *args, "--mode", "inproc", "--out", str(tmp_path / "i"))
    assert rc == 0, err
    inproc = json.loads(stdout)
    events = check_outputs(tmp_path / "i", inproc, 100)
    assert inproc["mode"] == "inproc" and inproc["method"] == "B" and inproc["seed"] == 22
    # seed 22 meets its first junction early: a branch at step 60 (of seeds 0..63, 8 branch
    # within 100 steps)
    assert inproc["branches"] >= 1 and events
    rc, stdout, err = run(capsys, *args, "--mode", "fast", "--out", str(tmp_path / "f"))
    assert rc == 0, err
    fast = json.loads(stdout)
    same = ("final_exploration_rate", "collisions", "branches", "merges", "steps_to_50")
    assert {k: fast[k] for k in same} == {k: inproc[k] for k in same}
    assert (tmp_path / "f" / "coverage.csv").read_text() == \
        (tmp_path / "i" / "coverage.csv").read_text()
    assert (tmp_path / "f" / "events.csv").read_text() == \
        (tmp_path / "i" / "events.csv").read_text()


def test_run_without_json_prints_a_summary(tmp_path, capsys):
    rc, stdout, _ = run(capsys, "--steps", "5", "--robots", "4", "--out", str(tmp_path))
    assert rc == 0
    assert "Method A on A (4 robots, 5 steps, seed 0, mode fast)" in stdout
    assert "exploration rate" in stdout and str(tmp_path) in stdout
    assert (tmp_path / "result.json").exists()


def test_config_file_and_command_line_override(tmp_path, capsys):
    cfg = tmp_path / "run.toml"
    cfg.write_text('[run]\nmethod = "B"\nrobots = 6\nsteps = 500\n[swarm]\nk_e = 4.0\n')
    rc, stdout, err = run(capsys, "--config", str(cfg), "--steps", "8", "--json",
                          "--out", str(tmp_path / "o"))
    assert rc == 0, err
    result = json.loads(stdout)
    assert (result["method"], result["robots"], result["steps"]) == ("B", 6, 8)
    config = json.loads((tmp_path / "o" / "config.json").read_text())
    assert config["swarm"]["k_e"] == 4.0 and config["system"]["branching"] is True


# -- errors: status 2 and a message naming the problem -----------------------------------------


@pytest.mark.parametrize(("setup", "args", "names"), [
    ("[run]\nrobotz = 3\n", [], ["robotz", "[run]"]),
    ("[swarmm]\nth = 0.4\n", [], ["swarmm"]),
    ("[swarm]\nth = 2.0\n", [], ["th", "out of range"]),
    ("[system]\nswarm_agents = -3\n", [], ["swarm_agents", "out of range"]),
    ("[individual]\npdc_radius = -1.0\n", [], ["pdc_radius", "out of range"]),
    ("[system]\ncooldown = -10\n", [], ["cooldown", "out of range"]),
    ("[run]\nseed = 'many'\n", [], ["seed", "integer"]),
    (None, ["--seed", str(2**63)], ["seed", "out of range"]),
    ("[run]\nmode = 'inproc'\nmethod = 'levy'\n", [], ["levy", "mode 'fast' only"]),
    ("[[impairment]]\ngeometry = {range = 3}\n", [], ["geometry.range", "unknown key"]),
    ("not = [valid", [], ["not valid TOML"]),
    (None, ["--config", "{tmp}/missing.toml"], ["missing.toml", "does not exist"]),
    (None, ["--env", "Z"], ["'Z'", "A, B, C, cave:SEED"]),
    (None, ["--env", "cave:x"], ["cave:x"]),
    (None, ["--env", "{tmp}/nowhere.yaml"], ["nowhere.yaml", "not found"]),
    (None, ["--env", "{tmp}/nowhere.png"], ["nowhere.png"]),
    (None, ["--robots", "0"], ["robots"]),
])
def test_user_errors_exit_2_with_a_message_naming_the_problem(tmp_path, capsys, setup, args,
                                                             names):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    if setup is not None:
        (tmp_path / "bad.toml").write_text(setup)
        args = ["--config", str(tmp_path / "bad.toml"), *args]
    rc, stdout, err = run(capsys, "--steps", "3", "--out", str(tmp_path / "out"), *args)
    assert rc == 2
    assert err.startswith("swarmrt run: error: ") and err.count("\n") == 1  # one line
    for name in names:
        assert name in err
    assert "Traceback" not in err and stdout == ""
    assert not (tmp_path / "out" / "result.json").exists()


def test_bad_choice_on_the_command_line_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--method", "C2"])
    assert exc.value.code == 2
    assert "--method" in capsys.readouterr().err


# -- every config file in the repo loads --------------------------------------------------------


def repo_configs() -> list[Path]:
    found = [*ROOT.glob("experiments/**/*.toml"), *ROOT.glob("configs/**/*.toml"),
             *ROOT.glob("deploy/**/*.toml"), *ROOT.glob("runtime/**/*.toml"),
             *ROOT.glob("agents/**/*.toml"), *ROOT.glob("sim/**/*.toml")]
    # not under hidden folders: .venv, and deploy/.build (a base image's root file system
    # while `deploy/build-images.sh` runs)
    return sorted(p for p in set(found)
                  if not any(part.startswith(".") for part in p.relative_to(ROOT).parts))


@pytest.mark.parametrize("path", repo_configs(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_config_file_in_the_repo_loads(path):
    data = tomllib.loads(path.read_text())
    if "train" in data:  # a training config (Method C): tests/test_learn_method_c.py runs it
        pytest.importorskip("torch")
        from swarmrt.runtime.learn.method_c import load_train_config

        assert load_train_config(path).run.run.method == "C"
        return
    if "experiment" in data:  # an experiment: its other sections are the base run config
        base = {k: v for k, v in data.items() if k != "experiment"}
        from_dict(base)
        exp = data["experiment"]
        for method in exp.get("methods", []):  # and each of its runs is a valid run config
            for env in exp.get("envs", []):
                run = {"method": method, "env": env}
                run.update({k: exp[k] for k in ("steps", "seed", "robots") if k in exp})
                from_dict({**base, "run": {**base.get("run", {}), **run}})
        return
    if "study" in data:  # a study: load_study validates it and every cell's run config
        from swarmrt.runtime.lab.study import load_study

        study = load_study(path)
        for cell in study.cells():
            study.run_config(cell, study.seed)
        return
    if not set(data) & SECTIONS and path.parts[len(ROOT.parts)] not in ("experiments",
                                                                         "configs"):
        pytest.skip(f"{path.name} is not a run config")
    load(path)


def test_the_default_config_is_the_papers_method_a():
    cfg = load()
    assert cfg.run.method == "A" and cfg.run.robots == 20 and not cfg.system.branching
    assert cfg == from_dict(cfg.to_dict())  # the config round-trips through its own data


def test_a_failed_recording_is_not_listed_and_is_warned_about(tmp_path, capsys):
    """run.rrd cannot be written (a directory of that name): the episode's result stands
    (exit 0), but the summary does not list run.rrd and says the telemetry failed."""
    out = tmp_path / "run"
    (out / "run.rrd").mkdir(parents=True)
    rc = main(["run", "--steps", "20", "--out", str(out), "-q"])
    stdout, err = capsys.readouterr()
    assert rc == 0, err
    result = json.loads((out / "result.json").read_text())
    assert result["telemetry"]["errors"] > 0 and result["telemetry"]["frames_logged"] == 0
    listed = next(line for line in stdout.splitlines() if "outputs in" in line)
    assert "run.rrd" not in listed
    warning = [line for line in stdout.splitlines() if "WARNING: telemetry failed" in line]
    assert len(warning) == 1 and f"{result['telemetry']['errors']} errors" in warning[0]
    # with --json the warning goes to stderr
    rc = main(["run", "--steps", "20", "--out", str(out), "-q", "--json"])
    stdout, err = capsys.readouterr()
    assert rc == 0 and json.loads(stdout)["telemetry"]["errors"] > 0
    assert "WARNING: telemetry failed" in err


def test_a_saved_recording_is_listed_without_a_warning(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", "--steps", "20", "--out", str(out), "-q", "--rerun", "save"])
    stdout, err = capsys.readouterr()
    assert rc == 0, err
    assert (out / "run.rrd").stat().st_size > 0
    assert "run.rrd" in next(line for line in stdout.splitlines() if "outputs in" in line)
    assert "WARNING" not in stdout


def test_every_numeric_config_key_has_a_range() -> None:
    """[system] swarm_agents = -3 used to start no swarm agent, and a negative pdc_radius ran."""
    from dataclasses import fields

    from swarmrt.runtime import config

    defaults = config.RunConfig()
    unbounded = [(section.name, key.name) for section in fields(defaults)
                 if hasattr(getattr(defaults, section.name), "__dataclass_fields__")
                 for key in fields(getattr(defaults, section.name))
                 if type(getattr(getattr(defaults, section.name), key.name)) in (int, float)
                 and (section.name, key.name) not in config._BOUNDS]
    assert unbounded == []


@pytest.mark.parametrize("url, says", [
    ("http://x:1", "expected rerun+http://HOST:PORT/proxy"),
    ("rerun+http://127.0.0.1:99999/proxy", "the port must be in 0..65535"),
])
def test_a_bad_telemetry_url_is_refused_before_an_earlier_runs_outputs_go(tmp_path, capsys, url,
                                                                           says):
    out = tmp_path / "run"
    assert main(["run", "--steps", "10", "--robots", "4", "--out", str(out), "-q"]) == 0
    before = sorted(p.name for p in out.iterdir())
    capsys.readouterr()
    assert main(["run", "--steps", "10", "--robots", "4", "--out", str(out), "-q",
                 "--rerun", "connect", "--url", url]) == 2
    assert says in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == before


def test_a_runs_config_json_runs_it_again(tmp_path, capsys):
    """README: ``swarmrt run --config results/latest/config.json`` is the same run again."""
    first, again = tmp_path / "first", tmp_path / "again"
    assert main(["run", "--method", "B", "--env", "C", "--robots", "6", "--steps", "60",
                 "--seed", "4", "--out", str(first), "--rerun", "off", "-q"]) == 0
    assert main(["run", "--config", str(first / "config.json"), "--out", str(again),
                 "--rerun", "off", "-q"]) == 0
    assert (again / "coverage.csv").read_text() == (first / "coverage.csv").read_text()
    assert (again / "events.csv").read_text() == (first / "events.csv").read_text()
    bad = tmp_path / "bad.json"
    for text, message in (("[1]", "an object of sections, got list"),
                          ("{", "is not valid JSON"),
                          ('{"run": {"robots": 0}}', "robots")):
        bad.write_text(text)
        capsys.readouterr()
        assert main(["run", "--config", str(bad), "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert message in err and str(bad) in err and "Traceback" not in err
