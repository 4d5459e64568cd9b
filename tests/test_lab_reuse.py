"""What a resumed experiment or study may reuse, and what its tables count: runs of other
code, of a redrawn map, of another seed range; the episode index of a reused run; steps to
50 % in the study's reference table; the calibration's advice when the band is jumped over."""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest

from swarmrt.runtime import cli
from swarmrt.runtime.config import from_dict
from swarmrt.runtime.lab.calibrate import choose_steps, no_steps_advice
from swarmrt.runtime.lab.experiment import (
    ExperimentError,
    config_hash,
    hashed_config,
    run_experiment,
    runs_csv,
)
from swarmrt.runtime.lab.manifest import code_fingerprint
from swarmrt.runtime.lab.report import Results, load_results, reference_table, write_report
from swarmrt.runtime.lab.study import StudyError, run_study


def _experiment(tmp_path: Path, env: str = "A", seed: int = 1000, episodes: int = 1,
                steps: int = 20, name: str = "e.toml") -> Path:
    path = tmp_path / name
    path.write_text(f'[experiment]\nmethods = ["A"]\nenvs = ["{env}"]\nepisodes = {episodes}\n'
                    f'seed = {seed}\nsteps = {steps}\nout = "{tmp_path / "out"}"\n')
    return path


def _room(path: Path, width: int) -> Path:
    """A walled room, 60 x ``width`` pixels."""
    img = np.ones((60, width))
    img[0, :] = img[-1, :] = img[:, 0] = img[:, -1] = 0
    plt.imsave(path, img, cmap="gray", vmin=0, vmax=1)
    return path


# -- 1: runs made by other code ------------------------------------------------------------


def test_an_experiment_refuses_runs_made_by_other_code(tmp_path: Path, capsys) -> None:
    config = _experiment(tmp_path)
    run_experiment(config, workers=1)
    manifest = tmp_path / "out" / "experiment.json"
    doc = json.loads(manifest.read_text())
    assert doc["code"] == code_fingerprint()
    assert run_experiment(config, workers=1)["executed"] == 0  # the same code resumes
    doc["code"] = "0" * 16  # as if the swarm dynamics had changed since
    manifest.write_text(json.dumps(doc))
    with pytest.raises(ExperimentError, match=r"made by other code.*Use another --out"):
        run_experiment(config, workers=1)
    capsys.readouterr()
    assert cli.main(["experiment", str(config), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "made by other code" in err and "Traceback" not in err
    del doc["code"]  # a manifest written before the code was recorded
    manifest.write_text(json.dumps(doc))
    with pytest.raises(ExperimentError, match="dynamics unrecorded"):
        run_experiment(config, workers=1)
    # a fresh directory works as documented
    assert run_experiment(config, out=tmp_path / "fresh", workers=1)["executed"] == 1


# -- 3: a map file is hashed by content ----------------------------------------------------


def test_a_redrawn_map_file_does_not_reuse_the_old_runs(tmp_path: Path) -> None:
    room = _room(tmp_path / "room.png", 80)
    config = _experiment(tmp_path, env=str(room))
    run_experiment(config, workers=1)
    _room(room, 100)  # same path, another map
    with pytest.raises(ExperimentError, match="the map file's content"):
        run_experiment(config, workers=1)
    with pytest.raises(StudyError, match="another map"):
        study = tmp_path / "s.toml"
        study.write_text(f'[study]\nmethods = ["A"]\nenvs = ["{room}"]\nepisodes = 1\n'
                         f'steps = 10\nout = "{tmp_path / "s"}"\n')
        run_study(study, workers=1)
        _room(room, 80)
        run_study(study, workers=1)


def test_a_ros_map_hash_covers_its_yaml_and_its_image(tmp_path: Path) -> None:
    _room(tmp_path / "room.png", 80)
    yaml = tmp_path / "room.yaml"
    yaml.write_text("image: room.png\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n")

    def digest() -> str:
        cfg = from_dict({"run": {"method": "A", "env": str(yaml), "mode": "fast"}})
        return hashed_config(cfg)["map_sha256"]

    first = digest()
    _room(tmp_path / "room.png", 100)
    second = digest()
    yaml.write_text("image: room.png\nresolution: 0.04\norigin: [0.0, 0.0, 0.0]\n")
    assert len({first, second, digest()}) == 3
    builtin = from_dict({"run": {"method": "A", "env": "cave:3"}})
    assert "map_sha256" not in hashed_config(builtin)
    assert config_hash(builtin) == config_hash(from_dict({"run": {"method": "A",
                                                                   "env": "cave:3"}}))


def test_a_trajectory_of_another_map_is_a_clear_error_not_an_index_error(tmp_path: Path
                                                                         ) -> None:
    small, big = tmp_path / "a", tmp_path / "b"
    small.mkdir()
    big.mkdir()
    for folder, width in ((small, 80), (big, 100)):
        _room(folder / "room.png", width)
        run_experiment(_experiment(folder, env=str(folder / "room.png")), workers=1)
    # a run file whose hash matches next to a trajectory of the bigger map
    (npz,) = (small / "out" / "runs").glob("*.npz")
    shutil.copy(next((big / "out" / "runs").glob("*.npz")), npz)
    with pytest.raises(ExperimentError, match=r"was made on a 60 x 100 map.*60 x 80 now"):
        run_experiment(_experiment(small, env=str(small / "room.png")), workers=1)


# -- 2: a study's tables count the study's seeds only --------------------------------------


def test_a_report_counts_only_the_seeds_of_the_study(tmp_path: Path) -> None:
    def study(seed: int) -> Path:
        path = tmp_path / f"s{seed}.toml"
        path.write_text(f'[study]\nmethods = ["A"]\nenvs = ["A"]\nepisodes = 2\nseed = {seed}\n'
                        f'steps = 20\nout = "{tmp_path / "out"}"\n')
        return path

    run_study(study(1000), workers=1)
    run_study(study(1002), workers=1)  # the same OUT: the earlier seeds' files stay there
    res = load_results(tmp_path / "out")
    assert [r["seed"] for r in res.runs] == [1002, 1003] and res.left_out == 2
    assert [r["seed"] for r in res.select("clean", "A", "A")] == [1002, 1003]
    text = write_report(tmp_path / "out", tmp_path / "r.md").read_text()
    assert "2 runs, 2 episodes per cell (seeds 1002..1003" in text
    assert "2 other run files" in text and "are not counted" in text
    assert "| A | A | 2 |" in text


# -- 5: steps to 50 % in the reference table ------------------------------------------------


def test_the_reference_table_takes_the_median_over_the_episodes_that_reached_50() -> None:
    runs = [{"condition": "clean", "env": "A", "method": "A", "seed": 1000 + k,
             "result": {"final_exploration_rate": r, "steps_to_50": s}}
            for k, (r, s) in enumerate([(0.55, 700), (0.52, 800), (0.45, None), (0.40, None)])]
    study = {"envs": ["A"], "methods": ["A"], "references": [], "steps": 956,
             "conditions": [], "seed": 1000, "episodes": 4}
    row = reference_table(Results(study, runs, []))[-1]
    assert row.endswith("| 750 (2/4) |")  # not 878, the median with 957 for the other two
    none = [{**r, "result": {**r["result"], "steps_to_50": None}} for r in runs]
    assert reference_table(Results(study, none, []))[-1].endswith("| – (0/4) |")


# -- 6: the episode index of a reused run ----------------------------------------------------


def test_runs_csv_numbers_episodes_from_this_experiments_first_seed(tmp_path: Path) -> None:
    result = {"final_exploration_rate": 0.5, "steps_to_50": 10, "explorable_cells": 100}
    # seed 1002 was episode 2 of an experiment from seed 1000, reused by one from 1001
    runs = [{"env": "A", "method": "A", "episode": e, "seed": s, "result": result}
            for e, s in ((0, 1001), (1, 1002), (2, 1003))]
    runs[0]["episode"], runs[1]["episode"] = 1, 2
    rows = list(csv.DictReader(io.StringIO(runs_csv(runs, 1001))))
    assert [(r["episode"], r["seed"]) for r in rows] == [("0", "1001"), ("1", "1002"),
                                                         ("2", "1003")]
    # end to end: a seed change into the same directory
    run_experiment(_experiment(tmp_path, seed=1000, episodes=2, steps=10), workers=1)
    run_experiment(_experiment(tmp_path, seed=1001, episodes=2, steps=10), workers=1)
    with open(tmp_path / "out" / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["episode"], r["seed"]) for r in rows] == [("0", "1001"), ("1", "1002")]


# -- 7: calibration, a band jumped over ------------------------------------------------------


def test_a_band_jumped_over_is_said_so_not_raise_max_steps() -> None:
    curve = np.linspace(0.0, 1.0, 101)
    jump = np.where(curve < 0.5, curve / 2, 0.9)  # 24.5 % at step 49, 90 % at step 50
    assert choose_steps(jump, 0.5, 0.6) is None  # no step has R_med in the band
    advice = no_steps_advice(jump, 0.5, 0.6, 100)
    assert "jumps over the band from 24.5% at step 49 to 90.0% at step 50" in advice
    assert "--max-steps" not in advice
    short = no_steps_advice(np.minimum(curve, 0.4), 0.5, 0.6, 100)
    assert short == "the median reached only 40.0% in 100 steps; raise --max-steps"


def test_run_files_without_a_manifest_are_not_reused(tmp_path: Path) -> None:
    # runs/ kept, experiment.json lost: nobody knows which code made those runs
    config = _experiment(tmp_path)
    run_experiment(config, workers=1)
    (tmp_path / "out" / "experiment.json").unlink()
    with pytest.raises(ExperimentError, match="dynamics unrecorded"):
        run_experiment(config, workers=1)


@pytest.mark.parametrize("doc", ['{"pairs": {"A-A": "x"}}', '{"pairs": []}', "[1]",
                                 '{"code": "0", "pairs": {"A-A": {"hash": 1, "config": {}}}}'])
def test_a_damaged_manifest_is_refused_by_name(tmp_path: Path, doc: str) -> None:
    config = _experiment(tmp_path)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "experiment.json").write_text(doc)
    with pytest.raises(ExperimentError, match="is not an experiment manifest"):
        run_experiment(config, workers=1)
