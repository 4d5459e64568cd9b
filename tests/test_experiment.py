"""Experiments (swarmrt experiment), their statistics and the episode-length calibration."""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmrt.runtime import cli
from swarmrt.runtime.config import load
from swarmrt.runtime.lab.calibrate import calibrate, choose_steps
from swarmrt.runtime.lab.experiment import (
    RUNS_CSV_COLUMNS,
    ExperimentError,
    RunProgress,
    load_experiment,
    run_experiment,
)
from swarmrt.runtime.lab.stats import mann_whitney_u, quartiles

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "experiments" / "smoke.toml"
PAPER = ROOT / "experiments" / "paper.toml"

# -- the smoke experiment, end to end ------------------------------------------------------


@pytest.fixture(scope="module")
def smoke(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("smoke") / "out"
    assert cli.main(["experiment", str(SMOKE), "--out", str(out), "--workers", "2"]) == 0
    return out


def _run_files(out: Path) -> dict[str, float]:
    return {p.name: p.stat().st_mtime_ns for p in sorted((out / "runs").iterdir())}


def test_smoke_writes_every_output(smoke: Path) -> None:
    exp = load_experiment(SMOKE)
    n_runs = len(exp.envs) * len(exp.methods) * exp.episodes
    runs = sorted((smoke / "runs").glob("*.json"))
    assert len(runs) == n_runs == 8
    assert {p.name for p in (smoke / "runs").glob("*.npz")} == {
        f"{e}-{m}-{exp.seed}.npz" for e in exp.envs for m in exp.methods}

    with open(smoke / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == RUNS_CSV_COLUMNS
    assert len(rows) == n_runs
    assert {(r["env"], r["method"], r["seed"]) for r in rows} == {
        (e, m, str(s)) for e in exp.envs for m in exp.methods for s in exp.seeds()}
    assert all(r["steps"] == str(exp.steps) for r in rows)
    assert all(0.0 < float(r["final_exploration_rate"]) < 1.0 for r in rows)

    doc = json.loads(runs[0].read_text())
    assert len(doc["explored"]) == exp.steps + 1
    assert doc["result"]["final_exploration_rate"] == pytest.approx(
        doc["explored"][-1] / doc["result"]["explorable_cells"])

    summary = json.loads((smoke / "summary.json").read_text())
    assert summary["experiment"]["steps"] == exp.steps
    assert list(summary["environments"]) == ["A", "C"]
    for env in exp.envs:
        a, b = summary["environments"][env]["A"], summary["environments"][env]["B"]
        for row in (a, b):
            assert set(row["final_rate"]) == {"mean", "median", "q1", "q3", "iqr", "min", "max"}
            assert row["final_rate"]["iqr"] == pytest.approx(
                row["final_rate"]["q3"] - row["final_rate"]["q1"])
            assert set(row["steps_to_50"]) == {"median", "reached", "of"}
            assert row["n"] == exp.episodes
        assert a["improvement_points"] is None and a["mann_whitney_vs_A"] is None
        assert b["improvement_points"] == pytest.approx(
            (b["final_rate"]["mean"] - a["final_rate"]["mean"]) * 100)
        assert b["improvement_percent"] == pytest.approx(
            b["improvement_points"] / a["final_rate"]["mean"])
        assert 0.0 < b["mann_whitney_vs_A"]["p"] <= 1.0

    md = (smoke / "summary.md").read_text()
    assert "| Env | Method | n | Mean R(T)" in md
    assert len(re.findall(r"^\| [AC] \| [AB] \| 2 \|", md, flags=re.M)) == 4

    for name in ["fig6_final_rates.png", "fig6_progress.png",
                 *(f"fig7_{e}_{m}.png" for e in exp.envs for m in exp.methods)]:
        assert (smoke / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert not list(smoke.rglob(".*.tmp*"))


def test_resume_runs_nothing_when_done_and_only_what_is_missing(smoke: Path,
                                                                tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(smoke, out)
    before = _run_files(out)
    report = run_experiment(SMOKE, out, workers=2)
    assert (report["executed"], report["skipped"]) == (0, 8)
    assert _run_files(out) == before

    victim = out / "runs" / "C-B-1001.json"
    original = json.loads(victim.read_text())
    victim.unlink()
    report = run_experiment(SMOKE, out, workers=2)
    assert (report["executed"], report["skipped"]) == (1, 7)
    after = _run_files(out)
    assert {k for k in before if after[k] != before[k]} == {"C-B-1001.json"}
    rerun = json.loads(victim.read_text())
    # batch-size independent (counter-based RNG): alone it gives the same episode
    assert rerun["explored"] == original["explored"]
    assert rerun["result"] == original["result"]


def test_missing_trajectory_reruns_the_first_episode(smoke: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(smoke, out)
    (out / "runs" / "A-B-1000.npz").unlink()
    report = run_experiment(SMOKE, out, workers=1)
    assert report["executed"] == 1
    assert (out / "runs" / "A-B-1000.npz").exists()


def test_more_episodes_extend_the_directory(smoke: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(smoke, out)
    report = run_experiment(SMOKE, out, workers=1, episodes=3)
    assert (report["executed"], report["skipped"]) == (4, 8)
    assert report["summary"]["environments"]["A"]["B"]["n"] == 3


def test_changed_config_into_the_same_dir_is_an_error(smoke: Path, tmp_path: Path,
                                                      capsys) -> None:
    before = _run_files(smoke)
    code = cli.main(["experiment", str(SMOKE), "--out", str(smoke), "--steps", "61"])
    err = capsys.readouterr().err
    assert code == 2
    assert "different config" in err and "[run] steps: 60 there, 61 here" in err
    assert "another --out" in err
    assert _run_files(smoke) == before

    changed = tmp_path / "changed.toml"
    changed.write_text(SMOKE.read_text() + "\n[swarm]\nth = 0.6\n")
    with pytest.raises(ExperimentError, match=r"\[swarm\] th: 0.5 there, 0.6 here"):
        run_experiment(changed, smoke, workers=1)


def test_a_retrained_method_c_policy_makes_the_old_runs_incomparable(tmp_path: Path) -> None:
    """Method C's runs depend on the policy file's content, not only on the config."""
    from test_method_c import random_policy

    policy = random_policy(tmp_path / "policy.npz")
    config = tmp_path / "c.toml"
    config.write_text("[experiment]\nmethods = ['B', 'C']\nenvs = ['A']\nepisodes = 3\n"
                      f"steps = 40\n[policy]\nfile = '{policy}'\n")
    out = tmp_path / "out"
    report = run_experiment(config, out, workers=1)
    assert report["executed"] == 6
    # C is also compared with B, the method it adds the policy to.
    row = report["summary"]["environments"]["A"]["C"]
    assert row["vs_added_to"]["method"] == "B" and 0 < row["vs_added_to"]["p"] <= 1
    assert row["vs_added_to"]["t50_p"] is None  # no episode reaches 50 % in 40 steps
    assert report["summary"]["environments"]["A"]["B"]["vs_added_to"] is None
    assert run_experiment(config, out, workers=1)["executed"] == 0
    random_policy(policy, seed=1)  # retrained in place
    with pytest.raises(ExperimentError, match="policy_sha256"):
        run_experiment(config, out, workers=1)
    policy.unlink()
    with pytest.raises(ExperimentError, match=r"policy\.npz: No such file"):
        run_experiment(config, tmp_path / "other", workers=1)


def test_a_run_file_of_another_config_is_an_error(smoke: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(smoke, out)  # the manifest agrees: the run file itself says otherwise
    path = out / "runs" / "A-A-1001.json"
    doc = json.loads(path.read_text())
    doc["config_hash"] = "0" * 16
    path.write_text(json.dumps(doc))
    with pytest.raises(ExperimentError, match="different config"):
        run_experiment(SMOKE, out, workers=1)


# -- experiment configs --------------------------------------------------------------------


@pytest.mark.parametrize("path", sorted(p for p in (ROOT / "experiments").glob("*.toml")
                                        if "[experiment]" in p.read_text()),
                         ids=lambda p: p.name)
def test_every_shipped_experiment_config_loads(path: Path) -> None:
    exp = load_experiment(path)
    for env in exp.envs:
        for method in exp.methods:
            cfg = exp.run_config(env, method, seed=exp.seed)
            assert (cfg.run.env, cfg.run.method, cfg.run.steps) == (env, method, exp.steps)
            assert cfg.system.branching == (method in ("B", "C"))


def test_paper_config_is_the_papers_design() -> None:
    exp = load_experiment(PAPER)
    assert exp.methods == ("A", "B", "C", "random") and exp.envs == ("A", "B", "C")
    assert exp.episodes == 20
    assert exp.out == Path("results/paper")
    note = (ROOT / "docs" / "experiments.md").read_text()
    # the calibrated length, documented in docs/experiments.md, whose results block is the
    # one this config writes
    assert f"steps = {exp.steps}" in note
    assert ("<!-- BEGIN generated by: swarmrt experiment experiments/paper.toml "
            "--doc docs/experiments.md -->") in note
    assert f"T = {exp.steps} steps" in note


_GOOD = '[experiment]\nmethods = ["A", "B"]\nenvs = ["A"]\nepisodes = 2\nsteps = 10\n'


@pytest.mark.parametrize(("text", "message"), [
    (_GOOD + "episode = 3\n", r"unknown key 'episode' in \[experiment\]"),
    (_GOOD.replace('"B"', '"D"'), r"\[experiment\] methods: unknown method 'D'"),
    (_GOOD.replace('["A"]', '["A", "a"]'), r"\[experiment\] envs lists a value twice"),
    (_GOOD.replace('["A"]', '["nowhere.yaml"]'), r"\[experiment\] envs: .*nowhere"),
    (_GOOD.replace('["A"]', '"A"'), r"\[experiment\] envs must be a non-empty list"),
    (_GOOD.replace("episodes = 2\n", ""), r"\[experiment\] episodes is required"),
    (_GOOD.replace("episodes = 2", "episodes = 0"), r"\[experiment\] episodes = 0 is out"),
    (_GOOD.replace("episodes = 2", 'episodes = "2"'), r"\[experiment\] episodes must be an"),
    (_GOOD + "[run]\nsteps = 20\n", r"steps is set in both \[experiment\] and \[run\]"),
    (_GOOD + "[run]\nmethod = 'B'\n", r"\[run\] method is set per run"),
    (_GOOD + "[run]\nseed = 4\n", r"\[run\] seed is set per run"),
    (_GOOD + "[run]\nmode = 'inproc'\n", r"\[run\] mode = 'inproc'"),
    (_GOOD + "[swarm]\nthreshold = 0.4\n", r"unknown key 'threshold' in \[swarm\]"),
    (_GOOD + "[swarm]\nth = 4.0\n", r"\[swarm\] th = 4.0 is out of range"),
    (_GOOD + "[swarms]\nth = 0.4\n", r"unknown section \[swarms\]"),
    (_GOOD + "[[impairment]]\nlos = 0.1\n", r"impairment\[0\]\.los: unknown key"),
    ("[run]\nsteps = 10\n", r"missing \[experiment\] table"),
    ("[experiment\n", r"not valid TOML"),
])
def test_bad_experiment_configs_name_the_key(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ExperimentError, match=message) as info:
        load_experiment(path)
    assert str(path) in str(info.value)


def test_bad_config_on_the_command_line_is_one_line_and_status_2(tmp_path: Path,
                                                                 capsys) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(_GOOD + "colour = 'red'\n")
    assert cli.main(["experiment", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown key 'colour' in [experiment]" in err
    assert not (tmp_path / "o").exists()


def test_command_line_overrides_are_validated(tmp_path: Path) -> None:
    path = tmp_path / "ok.toml"
    path.write_text(_GOOD)
    exp = load_experiment(path, episodes=5, steps=7, out=tmp_path / "x")
    assert (exp.episodes, exp.steps, exp.out) == (5, 7, tmp_path / "x")
    assert exp.seeds() == [1000, 1001, 1002, 1003, 1004]
    with pytest.raises(ExperimentError, match="--episodes = 0"):
        load_experiment(path, episodes=0)
    with pytest.raises(ExperimentError, match="--workers must be at least 1"):
        run_experiment(path, tmp_path / "y", workers=0)


class Sink(io.StringIO):
    def __init__(self, tty: bool) -> None:
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


def test_progress_off_a_terminal_is_a_few_plain_lines(monkeypatch) -> None:
    clock = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    sink = Sink(tty=False)
    bar = RunProgress(total_runs=120, done_runs=30, total_work=1000, stream=sink)
    for step in range(1, 1001):  # a report every 0.1 s for 100 s
        clock[0] += 0.1
        bar.advance(0, step)
    bar.finish_runs(90)
    bar.close()
    lines = sink.getvalue().splitlines()
    assert "\r" not in sink.getvalue()
    assert 3 <= len(lines) <= 5  # one every 30 s and one at the end
    assert re.fullmatch(r"experiment: \d+/1000 steps \(\d+%\), [\d.]+ steps/s, ETA \d+ s; "
                        r"runs 30/120", lines[0])
    assert lines[-1].startswith("experiment: 1000/1000 steps (100%)")
    assert lines[-1].endswith("took 100 s; runs 120/120")


def test_progress_on_a_terminal_is_a_bar_redrawn_in_place() -> None:
    sink = Sink(tty=True)
    bar = RunProgress(total_runs=4, done_runs=0, total_work=200, stream=sink)
    bar.advance(0, 100)
    bar.advance(1, 100)  # a task reports its total so far, not an increment
    bar.finish_runs(4)
    bar.close()
    out = sink.getvalue()
    assert "\r" in out and "200/200" in out and "runs 4/4" in out


# -- Mann–Whitney U ------------------------------------------------------------------------


def test_exact_small_sample_p_values() -> None:
    # Complete separation, n1 = n2 = 3: U = 0, only 1 of C(6, 3) = 20 splits is as extreme
    # on each side: p = 2/20.
    r = mann_whitney_u([1, 2, 3], [4, 5, 6])
    assert (r.u, r.method) == (0.0, "exact") and r.p == pytest.approx(0.1)
    # n1 = n2 = 4 separated: p = 2 / C(8, 4) = 2/70 = 0.0286, the classic "smallest p with 4+4".
    assert mann_whitney_u([5, 6, 7, 8], [1, 2, 3, 4]).p == pytest.approx(2 / 70)
    # One inversion: U = 1, P(U <= 1) = 2/20: p = 0.2.
    assert mann_whitney_u([1, 2, 4], [3, 5, 6]).p == pytest.approx(0.2)
    # The scipy-documentation example (Conover): males vs females, U1 = 17, n = 5 and 4.
    # P(U <= 3) = (1 + 1 + 2 + 3) / C(9, 4) = 7/126, p = 14/126 = 0.1111.
    r = mann_whitney_u([19, 22, 16, 29, 24], [20, 11, 17, 12])
    assert r.u == 17.0 and r.p == pytest.approx(14 / 126)


def test_ties_use_the_tie_corrected_normal_approximation() -> None:
    # x = 1 2 2, y = 2 3 4. Pooled ranks: 1 -> 1, the three 2s -> 3 each, 3 -> 5, 4 -> 6.
    # R1 = 1 + 3 + 3 = 7, U1 = 7 - 6 = 1, U2 = 8. One tie group of size 3: sum(t^3 - t) = 24.
    # var = 9/12 * (7 - 24/30) = 4.65; z = (8 - 4.5 - 0.5) / sqrt(4.65) = 1.3912;
    # p = 2 * (1 - Phi(z)) = 0.1642.
    r = mann_whitney_u([1, 2, 2], [2, 3, 4])
    assert (r.u, r.method) == (1.0, "normal")
    z = 3 / math.sqrt(4.65)
    assert r.p == pytest.approx(math.erfc(z / math.sqrt(2)))
    assert r.p == pytest.approx(0.16416, abs=1e-5)
    assert mann_whitney_u([3, 3, 3], [3, 3]).p == 1.0


def test_large_samples_use_the_normal_approximation() -> None:
    # n1 = n2 = 25, separated: U = 0, mean 312.5, var = 625 * 51 / 12 = 2656.25.
    r = mann_whitney_u(range(25), range(100, 125))
    assert (r.u, r.method) == (0.0, "normal")
    z = (625 - 312.5 - 0.5) / math.sqrt(2656.25)
    assert r.p == pytest.approx(math.erfc(z / math.sqrt(2)))


def _brute_force_p(x: list[float], y: list[float]) -> float:
    """Exact two-sided p by enumerating every split of the pooled values."""
    pooled = x + y
    n1 = len(x)

    def u(idx: tuple[int, ...]) -> float:
        a = [pooled[i] for i in idx]
        b = [pooled[i] for i in range(len(pooled)) if i not in idx]
        return sum((ai > bj) + 0.5 * (ai == bj) for ai in a for bj in b)

    observed = u(tuple(range(n1)))
    lo = min(observed, n1 * len(y) - observed)
    us = [u(c) for c in itertools.combinations(range(len(pooled)), n1)]
    return min(1.0, 2 * sum(v <= lo for v in us) / len(us))


samples = st.lists(st.integers(-50, 50), min_size=1, max_size=6)


@settings(max_examples=60, deadline=None)
@given(samples, samples)
def test_exact_p_matches_enumeration_and_is_symmetric(x: list[int], y: list[int]) -> None:
    r = mann_whitney_u(x, y)
    swapped = mann_whitney_u(y, x)
    assert r.p == pytest.approx(swapped.p)
    assert r.u + swapped.u == pytest.approx(len(x) * len(y))
    assert 0.0 < r.p <= 1.0
    if r.method == "exact":
        assert len(set(x + y)) == len(x + y)
        assert r.p == pytest.approx(_brute_force_p([float(v) for v in x],
                                                   [float(v) for v in y]))


def test_quartiles_and_bad_samples() -> None:
    assert quartiles([1, 2, 3, 4, 5]) == (2.0, 3.0, 4.0)
    with pytest.raises(ValueError, match="non-empty"):
        mann_whitney_u([], [1.0])
    with pytest.raises(ValueError, match="NaN"):
        mann_whitney_u([float("nan")], [1.0])


# -- calibration ---------------------------------------------------------------------------


def test_choose_steps_aims_for_the_middle_of_the_band() -> None:
    curve = np.linspace(0.0, 1.0, 101)  # R(t) = t / 100
    assert choose_steps(curve, 0.5, 0.6) == 55
    assert choose_steps(np.minimum(curve, 0.52), 0.5, 0.6) == 52  # middle never reached
    assert choose_steps(np.minimum(curve, 0.4), 0.5, 0.6) is None
    jump = np.where(curve < 0.5, curve / 2, 0.9)  # leaps over the band
    assert choose_steps(jump, 0.5, 0.6) is None


def test_calibrate_on_a_tiny_budget() -> None:
    cfg = load(None, {"run": {"method": "A", "env": "A"}})
    report = calibrate(cfg, episodes=3, low=0.03, high=0.06, max_steps=400)
    assert report["episodes"] == 3 and report["seeds"] == [0, 1, 2]
    t = report["steps"]
    assert isinstance(t, int) and 0 < t <= report["steps_run"] <= 400
    assert 0.03 <= report["median_at_steps"] <= 0.06
    assert report["median_at_steps"] == pytest.approx(report["spread_at_steps"]["median"])
    assert len(report["per_episode_at_steps"]) == 3
    spread = report["spread_at_steps"]
    assert spread["min"] <= spread["q1"] <= spread["median"] <= spread["q3"] <= spread["max"]
    assert report["band_entered_at"] <= t
    assert report["command"].startswith("swarmrt calibrate --env A --episodes 3")
    json.dumps(report)  # printable as JSON


def test_calibrate_reports_an_unreachable_band() -> None:
    cfg = load(None, {"run": {"method": "A", "env": "A"}})
    report = calibrate(cfg, episodes=2, low=0.9, high=0.95, max_steps=50)
    assert report["steps"] is None and "raise --max-steps" in report["advice"]
    assert report["steps_run"] == 50
    with pytest.raises(ValueError, match=r"--low 0\.7 and --high 0\.6"):
        calibrate(cfg, episodes=2, low=0.7, high=0.6, max_steps=50)


def test_degraded_runs_are_marked_in_runs_csv_and_counted_in_summary_md() -> None:
    from swarmrt.runtime.lab.experiment import markdown_summary, runs_csv

    result = {"final_exploration_rate": 0.5, "steps_to_50": 10, "steps_to_80": None,
              "efficiency": 0.01, "collisions": 0, "branches": 0, "merges": 0,
              "final_swarms": 1, "stalled": False, "stall_step": None, "steps": 50, "robots": 4,
              "explorable_cells": 100}
    runs = [{"env": "A", "method": "B", "episode": i, "seed": i,
             "result": {**result, "lockstep": lockstep}}
            for i, lockstep in enumerate(["exact", "degraded"])]
    rows = list(csv.DictReader(io.StringIO(runs_csv(runs, 0))))
    assert [r["lockstep"] for r in rows] == ["exact", "degraded"]
    rate = {"mean": 0.5, "median": 0.5, "q1": 0.5, "q3": 0.5, "iqr": 0.0}
    reached = {"median": 10.0, "reached": 2, "of": 2}
    row = {"n": 2, "degraded": 1, "final_rate": rate, "improvement_points": None,
           "improvement_percent": None, "mann_whitney_vs_A": None, "steps_to_50": reached,
           "steps_to_80": reached, "efficiency_mean": 0.01, "median_improvement_points": None,
           "stalled": 0}
    summary = {"experiment": {"config": "x.toml", "episodes": 2, "seeds": [0, 1], "steps": 50},
               "environments": {"A": {"B": row}}}
    assert "| A | B | 2 (1 degraded) |" in markdown_summary(summary)


# -- events and the generated block of a note ---------------------------------------------


def test_runs_keep_their_events_and_the_summary_counts_them(smoke: Path) -> None:
    exp = load_experiment(SMOKE)
    for p in sorted((smoke / "runs").glob("*.json")):
        doc = json.loads(p.read_text())
        assert [e["kind"] for e in doc["events"]].count("branch") == doc["result"]["branches"]
        assert [e["kind"] for e in doc["events"]].count("merge") == doc["result"]["merges"]
    summary = json.loads((smoke / "summary.json").read_text())
    for env in exp.envs:
        for method in exp.methods:
            row = summary["environments"][env][method]
            assert len(row["branches_per_episode"]) == exp.episodes
            assert row["branches_mean"] == pytest.approx(np.mean(row["branches_per_episode"]))
            assert 0 <= row["episodes_with_late_branch"] <= exp.episodes


def test_event_timeline_draws_every_episode(tmp_path: Path) -> None:
    from swarmrt.runtime.lab.figures import event_timeline

    path = tmp_path / "events.png"
    event_timeline([[(120, "branch"), (700, "merge")], [], [(510, "branch")]], 999,
                   [1000, 1001, 1002], "three episodes", path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_doc_block_is_rewritten_in_place(smoke: Path, tmp_path: Path) -> None:
    from swarmrt.runtime.lab.note import write_doc

    exp = load_experiment(SMOKE, out=smoke)
    summary = json.loads((smoke / "summary.json").read_text())
    note = tmp_path / "note.md"
    before, after = "# Note\n\nhand-written prose\n\n", "\n\nmore prose\n"
    note.write_text(before + "<!-- BEGIN generated by: old -->\nstale\n<!-- END generated -->"
                    + after)
    write_doc(note, "swarmrt experiment experiments/smoke.toml --doc note.md", exp, summary)
    text = note.read_text()
    assert text.startswith(before) and text.endswith(after) and "stale" not in text
    assert "<!-- BEGIN generated by: swarmrt experiment experiments/smoke.toml --doc note.md" \
           " -->" in text
    assert f"T = {exp.steps} steps" in text
    rows = re.findall(r"^\| ([AC]) \| ([AB]) \| 2 \|", text, flags=re.M)
    assert len(rows) == 4
    assert "| A | B | 2 |" in text and "mean 96.8%, IQR 1.8 |" in text  # the paper's column
    for name in re.findall(r"\]\((note_[^)]+\.png)\)", text):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "note_fig6_final_rates.png").exists()
    write_doc(note, "swarmrt experiment experiments/smoke.toml --doc note.md", exp, summary)
    assert note.read_text() == text  # idempotent


def test_doc_rewrite_removes_the_figures_its_block_no_longer_links(smoke: Path,
                                                                  tmp_path: Path) -> None:
    """A smaller run (no events in a cell) links fewer figures: the copies the old block
    linked and the new one does not are removed, and nothing else beside the note is."""
    from swarmrt.runtime.lab.note import write_doc

    exp = load_experiment(SMOKE, out=smoke)
    summary = json.loads((smoke / "summary.json").read_text())
    note = tmp_path / "note.md"
    stale, foreign = tmp_path / "note_events_Z_B.png", tmp_path / "note_hand_drawn.png"
    stale.write_bytes(b"old")
    foreign.write_bytes(b"mine")
    note.write_text("<!-- BEGIN generated by: old -->\n![old events](note_events_Z_B.png)\n"
                    "![elsewhere](../note_events_Z_B.png)\n<!-- END generated -->\n"
                    "![by hand](note_hand_drawn.png)\n")
    write_doc(note, "swarmrt experiment experiments/smoke.toml --doc note.md", exp, summary)
    assert not stale.exists()
    assert foreign.read_bytes() == b"mine"  # linked outside the block: not the block's
    assert (tmp_path / "note_fig6_final_rates.png").exists()  # linked by the new block


def test_doc_without_a_block_is_a_clear_error(smoke: Path, tmp_path: Path) -> None:
    from swarmrt.runtime.lab.note import write_doc

    exp = load_experiment(SMOKE, out=smoke)
    summary = json.loads((smoke / "summary.json").read_text())
    note = tmp_path / "note.md"
    note.write_text("# no block here\n")
    with pytest.raises(ExperimentError, match="BEGIN generated by"):
        write_doc(note, "cmd", exp, summary)
    assert note.read_text() == "# no block here\n"


def test_the_stopped_leg_experiment_runs_the_papers_p_e(tmp_path: Path) -> None:
    """experiments/stopped_leg.toml (docs/what_we_tried.md) at a test's scale:
    its runs carry k_e_after_stop = k_e, and the knob changes the episode (the same seed
    without it is paper.toml's run)."""
    config = ROOT / "experiments" / "stopped_leg.toml"
    out = tmp_path / "stopped"
    assert cli.main(["experiment", str(config), "--out", str(out), "--workers", "1",
                     "--episodes", "1", "--steps", "150"]) == 0
    effective = json.loads((out / "experiment.json").read_text())
    assert json.dumps(effective).count('"k_e_after_stop": 10.0') >= 1
    plain = tmp_path / "plain.toml"
    plain.write_text(config.read_text().replace("k_e_after_stop = 10.0", ""))
    assert cli.main(["experiment", str(plain), "--out", str(tmp_path / "plain"),
                     "--workers", "1", "--episodes", "1", "--steps", "150"]) == 0
    def finals(where: Path) -> dict[str, str]:
        text = (where / "runs.csv").read_text()
        return {r["env"] + r["method"]: r["final_exploration_rate"]
                for r in csv.DictReader(io.StringIO(text))}

    paper, stopped = finals(tmp_path / "plain"), finals(out)
    assert paper.keys() == stopped.keys() and paper != stopped


def test_the_stopped_back_experiment_changes_the_episode(tmp_path: Path) -> None:
    """experiments/stopped_back.toml (docs/what_we_tried.md, "Not turning back after a stopped
    leg") at a test's scale: its runs carry the back weight, which changes the episodes."""
    config = ROOT / "experiments" / "stopped_back.toml"
    out = tmp_path / "back"
    args = ["--workers", "1", "--episodes", "1", "--steps", "300"]
    assert cli.main(["experiment", str(config), "--out", str(out), *args]) == 0
    assert '"stopped_back_weight": 0.3' in (out / "experiment.json").read_text()
    plain = tmp_path / "plain.toml"
    plain.write_text(config.read_text().replace("stopped_back_weight = 0.3", ""))
    assert cli.main(["experiment", str(plain), "--out", str(tmp_path / "plain"), *args]) == 0

    def finals(where: Path) -> dict[str, str]:
        text = (where / "runs.csv").read_text()
        return {r["env"] + r["method"]: r["final_exploration_rate"]
                for r in csv.DictReader(io.StringIO(text))}

    assert finals(tmp_path / "plain") != finals(out)


def test_the_caves_experiment_is_papers_comparison_on_environment_cs_family(tmp_path: Path
                                                                             ) -> None:
    """experiments/caves.toml (docs/what_we_tried.md, "Environment C among its family of caves")
    at a test's scale: paper.toml's design (methods, seeds, length) on Environment C and ten
    other generated caves; Environment C's runs are paper.toml's, each cave is its own map."""
    caves = load_experiment(ROOT / "experiments" / "caves.toml")
    paper = load_experiment(PAPER)
    assert (caves.seed, caves.steps, caves.episodes) == (paper.seed, paper.steps, paper.episodes)
    assert set(caves.methods) == {"A", "B", "random"} <= set(paper.methods)
    assert caves.envs == ("C", *(f"cave:{seed}" for seed in range(100, 110)))
    out = tmp_path / "caves"
    assert cli.main(["experiment", str(ROOT / "experiments" / "caves.toml"), "--out", str(out),
                     "--workers", "1", "--episodes", "1", "--steps", "120"]) == 0
    rows = list(csv.DictReader(io.StringIO((out / "runs.csv").read_text())))
    assert {(r["env"], r["method"]) for r in rows} == set(itertools.product(caves.envs,
                                                                             caves.methods))
    assert len({r["explorable_cells"] for r in rows if r["env"] != "C"}) > 1  # ten maps
    for method in caves.methods:  # the same config, so the same run, step for step
        assert caves.run_config("C", method, caves.seed) == paper.run_config("C", method,
                                                                             paper.seed)


def test_the_open_directions_experiment_changes_b_and_not_a(tmp_path: Path) -> None:
    """experiments/open_directions.toml (docs/what_we_tried.md) at a test's
    scale: its runs carry direction_needs_score = false, which changes Method B's episodes
    (it branches on open sectors alone) and leaves Method A's, which never branches, alone."""
    config = ROOT / "experiments" / "open_directions.toml"
    plain = tmp_path / "plain.toml"
    plain.write_text(config.read_text().replace("direction_needs_score = false", ""))
    runs = {}
    for name, path in (("open", config), ("plain", plain)):
        out = tmp_path / name
        assert cli.main(["experiment", str(path), "--out", str(out), "--workers", "1",
                         "--episodes", "2", "--steps", "400"]) == 0
        text = (out / "runs.csv").read_text()
        runs[name] = {(r["env"], r["method"], r["seed"]): (r["final_exploration_rate"],
                                                           r["branches"])
                      for r in csv.DictReader(io.StringIO(text))}
    effective = json.loads((tmp_path / "open" / "experiment.json").read_text())
    assert '"direction_needs_score": false' in json.dumps(effective)
    assert runs["open"].keys() == runs["plain"].keys()
    a_runs = [k for k in runs["open"] if k[1] == "A"]
    b_runs = [k for k in runs["open"] if k[1] == "B"]
    assert all(runs["open"][k] == runs["plain"][k] for k in a_runs)
    assert any(runs["open"][k] != runs["plain"][k] for k in b_runs)
    assert sum(int(runs["open"][k][1]) for k in b_runs) > sum(int(runs["plain"][k][1])
                                                               for k in b_runs)
