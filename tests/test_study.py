"""``swarmrt study`` and ``swarmrt report``: a tiny study end to end, resuming, the measures,
the conditions, and clear errors for bad study configs."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from swarmrt.runtime import cli
from swarmrt.runtime.bus.impairment import ImpairmentModel
from swarmrt.runtime.bus.keys import Keys
from swarmrt.runtime.config import from_dict
from swarmrt.runtime.episode.inproc import InprocRunner
from swarmrt.runtime.episode.record import EpisodeRecord
from swarmrt.runtime.lab.report import load_results, write_report
from swarmrt.runtime.lab.study import (
    CLEAN,
    StudyError,
    burst_rule,
    grid_condition,
    load_study,
    partition_measures,
    run_study,
)
from swarmrt.sim.maps import builtin_map

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "experiments" / "comm_tiny.toml"
SCENARIOS = sorted((ROOT / "experiments" / "scenarios").glob("*.toml"))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "tiny"
    summary = run_study(TINY, out=out, workers=2)
    return out, summary


def test_a_tiny_study_runs_every_cell_and_the_report_shows_them(tiny, tmp_path):
    out, summary = tiny
    study = load_study(TINY, out=out)
    assert summary["executed"] == len(study.cells()) * study.episodes == 30
    res = load_results(out)
    assert not res.unreadable and len(res.runs) == 30
    clean = res.select(CLEAN, "A", "B")
    assert [r["seed"] for r in clean] == [1000, 1001]
    assert len(clean[0]["timeline"]["explored"]) == study.steps + 1
    assert set(clean[0]["partition"]) == {"radio-down"}  # the clean run measures its window
    lossy = res.select("loss0.5-delay0-iid", "A", "A")[0]["result"]["links"]["radio"]
    assert 0.4 < lossy["dropped"] / (lossy["delivered"] + lossy["dropped"]) < 0.6
    page = write_report(out, tmp_path / "docs" / "study.md")
    text = page.read_text()
    for name in ("final_vs_loss", "final_vs_delay", "t50_vs_loss", "events_vs_loss",
                 "b_minus_a", "scenarios", "partitions"):
        assert (tmp_path / "docs" / "study" / f"{name}.png").stat().st_size > 5000
        assert f"(study/{name}.png)" in text
    assert "## Findings" in text and "Scenario radio-down, Environment A, Method B" in text
    assert "Running it took" in text and "for 30 runs in 1 session(s) on 2 worker(s)" in text
    assert "| 0.5 | 3 | bursts |" in text and "| A | levy | 2 |" in text


def test_a_finished_study_resumes_with_nothing_to_run_and_refuses_another_config(tiny,
                                                                                 tmp_path):
    out, _ = tiny
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    victim = next((copy / "runs" / "radio-down").glob("A-B-*.json"))
    victim.unlink()
    again = run_study(TINY, out=copy, workers=1)
    assert (again["executed"], again["skipped"]) == (1, 29)
    assert victim.exists()
    with pytest.raises(StudyError, match="different config"):
        run_study(TINY, out=copy, workers=1, steps=60)
    manifest = json.loads((copy / "study.json").read_text())
    manifest["code"] = "0" * 16  # as if the swarm dynamics had changed since
    (copy / "study.json").write_text(json.dumps(manifest))
    with pytest.raises(StudyError, match="made by other code"):
        run_study(TINY, out=copy, workers=1)


def test_an_unreadable_run_is_named_in_the_report(tiny, tmp_path):
    out, _ = tiny
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    (copy / "runs" / CLEAN / "A-A-1000.json").write_text("{broken")
    text = write_report(copy, tmp_path / "r.md").read_text()
    assert "1 run files could not be read" in text and "clean/A-A-1000.json" in text
    assert "**Partial: 29 of 30 runs; 1 of 15 cells have fewer than 2 episodes**" in text
    assert "clean/A-A (1)" in text
    assert "Partial" not in write_report(out, tmp_path / "whole.md").read_text()
    manifest = json.loads((copy / "study.json").read_text())
    manifest["study"]["steps"] = 20  # the radio-down window (20-49) after the episode
    (copy / "study.json").write_text(json.dumps(manifest))
    assert "this scenario impaired nothing" in write_report(copy, tmp_path / "s.md").read_text()


def test_the_cli_reports_and_estimates(tiny, tmp_path, capsys):
    out, _ = tiny
    assert cli.main(["report", str(out), "--out", str(tmp_path / "x.md")]) == 0
    assert "impaired nothing" not in (tmp_path / "x.md").read_text()
    assert cli.main(["study", str(TINY), "--out", str(tmp_path / "e"), "--estimate",
                     "--steps", "20", "--episodes", "2", "--workers", "2"]) == 0
    estimate = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    assert estimate["runs"] == 30 and estimate["estimated_seconds"] > 0
    # every cost class timed: 2 methods x (clean, delay, i.i.d., bursts, each with delay,
    # the scenario) + the reference
    assert len(estimate["episode_seconds"]) == estimate["classes"] == 2 * 7 + 1
    assert not (tmp_path / "e").exists()  # an estimate writes no results
    assert cli.main(["study", str(TINY), "--estimate", "--fraction", "0"]) == 2
    assert cli.main(["report", str(tmp_path / "nothing")]) == 2


def test_study_with_report_runs_what_is_missing_and_writes_the_report(tiny, tmp_path):
    out, _ = tiny
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    victim = next((copy / "runs" / CLEAN).glob("A-B-*.json"))
    victim.unlink()
    page = tmp_path / "docs" / "study.md"
    assert cli.main(["study", str(TINY), "--out", str(copy), "--workers", "1",
                     "--report", str(page)]) == 0
    assert victim.exists()
    text = page.read_text()
    assert f"--report {page}" in text  # the report names the one command that makes it
    assert "for 31 runs in 2 session(s)" in text  # 30 then the 1 missing
    assert (tmp_path / "docs" / "study" / "final_vs_loss.png").exists()


# -- conditions and measures ---------------------------------------------------------------------


@pytest.mark.parametrize("loss", [0.1, 0.5, 0.9])
def test_a_bursty_cell_loses_its_rate_in_bursts_of_its_length(loss):
    model = ImpairmentModel.from_config(4, [burst_rule(loss, 10)])
    key = Keys("s").report(0)
    lost = np.array([model.visible_from(key, "system", s) is None for s in range(30000)])
    assert lost.mean() == pytest.approx(loss, abs=0.03)
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], lost, [0]]).astype(int))))[::2]
    assert runs.mean() == pytest.approx(10, rel=0.15)


def test_grid_conditions_are_named_by_their_loss_delay_and_kind():
    assert grid_condition(0.0, 0, True, 10).slug == CLEAN
    assert grid_condition(0.0, 5, False, 10).slug == "loss0-delay5"
    assert grid_condition(0.3, 2, True, 10).slug == "loss0.3-delay2-burst"
    assert grid_condition(0.3, 0, False, 10).sections == {"impairment": [{"loss": 0.3}]}
    with pytest.raises(StudyError, match="burst_length of at least 9"):
        burst_rule(0.9, 5)


def test_partition_measures_count_lost_robots_and_their_return():
    rec = EpisodeRecord("A", "B", "fast", 0, 3, 100)
    for t in range(12):
        ids = np.array([0, 0, 1])
        if 4 <= t < 9:
            ids[1] = -1  # robot 1 leaves at 4 and is back at 9
        if t >= 5:
            ids[2] = -1  # robot 2 never comes back
        rec.snapshot(10 + t, np.zeros((3, 2)), ids, np.array([True, False, True]))
    rec.events = [{"step": 2, "kind": "branch"}, {"step": 6, "kind": "lost"},
                  {"step": 9, "kind": "join"}]
    m = partition_measures(rec, (3, 8))
    assert m["lost"] == [1, 2] and m["rejoin"] == [1, None]
    assert m["events"] == {"before": {"branch": 1}, "during": {"lost": 1},
                           "after": {"join": 1}}
    assert m["swarms"] == [2, 1, 1]
    assert m["coverage"][0] == pytest.approx(0.13)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_every_scenario_config_runs_in_process(path):
    """Each scenario is a plain run config: `swarmrt run --config` takes it."""
    from swarmrt.runtime.config import load

    # 20 robots: swarm_split names robots 10-19 (a run without them refuses the rule)
    cfg = load(path, {"run": {"method": "B", "robots": 20, "mode": "inproc"}})
    rec = InprocRunner(cfg, builtin_map("A")).run(30)
    assert rec.steps == 30


def test_the_full_study_config_is_the_issues_grid():
    study = load_study(ROOT / "experiments" / "comm.toml")
    assert study.loss == (0.0, 0.1, 0.3, 0.5, 0.7, 0.9) and study.delay == (0, 2, 5, 10, 20)
    assert study.bursty == (False, True) and study.envs == ("B", "C")
    assert study.methods == ("A", "B", "C") and study.episodes >= 20 and study.steps == 956
    slugs = [c.slug for c in study.conditions()]
    assert len(slugs) == len(set(slugs)) == 6 * 5 * 2 - 5 + len(study.scenarios)
    assert set(study.windows()) == {"agent-cut", "robot-cut", "radio-down", "swarm-split"}
    for cell in study.cells()[:: 37]:
        study.run_config(cell, 1)  # every cell's config is valid


@pytest.mark.parametrize("text, message", [
    ("[study]\nenvs = ['A']\nepisodes = 1\n", r"\[study\] methods is required"),
    ("[study]\nmethods = ['A', 'levy']\nenvs = ['A']\nepisodes = 1\n", "unknown 'levy'"),
    ("[study]\nmethods = ['A']\nreferences = ['B']\nenvs = ['A']\nepisodes = 1\n",
     "unknown 'B'"),
    ("[study]\nmethods = ['A']\nenvs = ['Q']\nepisodes = 1\n", r"\[study\] envs"),
    ("[study]\nmethods = ['A']\nenvs = ['A']\nepisodes = 1\ncolour = 1\n", "unknown key"),
    ("[study]\nmethods = ['A']\nenvs = ['A']\nepisodes = 1\n[study.grid]\nloss = [1.5]\n",
     r"\[study.grid\] loss"),
    ("[study]\nmethods = ['A']\nenvs = ['A']\nepisodes = 1\n[study.grid]\nloss = [0.9]\n"
     "bursty = [true]\nburst_length = 2\n", "burst_length of at least"),
    ("[study]\nmethods = ['A']\nenvs = ['A']\nepisodes = 1\n[study.grid]\ndelay = [-1]\n",
     r"\[study.grid\] delay"),
    ("[study]\nmethods = ['A']\nenvs = ['A']\nepisodes = 1\n[[study.scenario]]\nname = 'x'\n"
     "config = 'missing.toml'\n", "missing.toml does not exist"),
    ("[study]\nmethods = ['A']\nenvs = ['A']\nepisodes = 1\n[[study.scenario]]\nname = 'a b'\n"
     "config = 'x.toml'\n", "must be letters"),
    ("[study]\nmethods = ['A']\nenvs = ['A']\nepisodes = 1\n[run]\nmethod = 'B'\n",
     r"\[run\] method is set per run"),
    ("[run]\nsteps = 3\n", r"missing \[study\] table"),
])
def test_bad_study_configs_name_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(StudyError, match=message) as info:
        load_study(path)
    assert str(path) in str(info.value)


def test_a_bad_scenario_config_names_its_file(tmp_path):
    (tmp_path / "s.toml").write_text("[[impairment]]\nloss = 2\n")
    (tmp_path / "study.toml").write_text(
        "[study]\nmethods = ['A']\nenvs = ['A']\nepisodes = 1\n"
        "[[study.scenario]]\nname = 's'\nconfig = 's.toml'\n")
    with pytest.raises(StudyError, match=r"s\.toml.*loss"):
        load_study(tmp_path / "study.toml")


def test_a_config_without_impairment_is_unchanged_by_the_study():
    study = load_study(TINY)
    cfg = study.run_config(study.cells()[0], 1000)
    assert cfg == from_dict({"run": {"method": "A", "env": "A", "seed": 1000, "steps": 80}})


def test_a_base_impairment_applies_to_the_methods_and_not_to_the_references(tmp_path):
    """A study's own [[impairment]] applies to every method's run; the references send no
    radio messages and run without it (a reference refuses impairment rules)."""
    study_file = tmp_path / "s.toml"
    shutil.copytree(ROOT / "experiments" / "scenarios", tmp_path / "scenarios")
    study_file.write_text(TINY.read_text() + '\n[[impairment]]\nkeys = ["radio/**"]\n'
                          'loss = 0.1\n')
    study = load_study(study_file)
    configs = {(c.condition.kind, c.method): study.run_config(c, 1000) for c in study.cells()}
    assert configs[("reference", "levy")].impairment == ()
    assert configs[("grid", "B")].impairment[0]["loss"] == 0.1


def test_a_terminated_study_leaves_no_worker_behind(tmp_path):
    """SIGTERM to `swarmrt study` ends its pool's workers too (what finished stays on disk
    for the next call to resume)."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "swarmrt.runtime.cli", "study", str(TINY),
                             "--out", str(out), "--workers", "2", "--steps", "100000"],
                            stderr=subprocess.DEVNULL)
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
    workers: set[int] = set()
    deadline = time.monotonic() + 600  # a bound for a loaded machine, not a speed test
    while len(workers) < 3 and time.monotonic() < deadline:  # 2 workers + resource tracker
        assert proc.poll() is None, "the study ended before it started its workers"
        if children.exists():
            workers |= {int(p) for p in children.read_text().split()}
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=120) == 143
    left, gone_by = set(workers), time.monotonic() + 60
    while left and time.monotonic() < gone_by:
        left = {p for p in left if Path(f"/proc/{p}").exists()
                and Path(f"/proc/{p}/stat").read_text().split()[2] != "Z"}
        time.sleep(0.1)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"workers {sorted(left)} outlived the study"


def test_method_c_runs_in_a_study_and_its_policy_is_part_of_the_results(tmp_path):
    """A study takes Method C with the [policy] it names; a retrained policy in the same file
    makes the old runs incomparable, so resuming refuses."""
    from test_method_c import random_policy

    policy = random_policy(tmp_path / "policy.npz")
    study = tmp_path / "c.toml"
    study.write_text("[study]\nmethods = ['B', 'C']\nenvs = ['A']\nepisodes = 2\nsteps = 40\n"
                     "[study.grid]\nloss = [0.0, 0.5]\n"
                     f"[policy]\nfile = '{policy}'\n")
    out = tmp_path / "out"
    assert run_study(study, out=out, workers=1)["executed"] == 8
    res = load_results(out)
    assert {r["method"] for r in res.runs} == {"B", "C"}
    b, c = res.select(CLEAN, "A", "B"), res.select(CLEAN, "A", "C")
    assert [r["timeline"]["explored"] for r in b] != [r["timeline"]["explored"] for r in c]
    report = write_report(out, tmp_path / "c.md").read_text()
    assert "| C: median [IQR] |" in report
    # C is compared with B (the method it adds to), cell by cell, in the findings and table.
    assert "| C - B (pts) | p C:B (MWU) | p C:B (Holm) |" in report
    assert "Environment A: C's median final rate is significantly above B's in" in report
    assert "the learned policy is " in report and "B - A" not in report.split("## Figures")[0]
    assert (tmp_path / "c" / "c_minus_b.png").exists()
    random_policy(policy, seed=1)  # retrained in place
    with pytest.raises(StudyError, match="another Method C policy"):
        run_study(study, out=out, workers=1)


def test_a_study_runs_some_methods_now_and_the_rest_later(tmp_path, capsys):
    """`--methods A` runs only A's cells; the run without it resumes and runs the rest,
    and the results are those of one run with every method."""
    from swarmrt.runtime.cli import main

    study = tmp_path / "s.toml"
    study.write_text("[study]\nmethods = ['A', 'B']\nenvs = ['A']\nepisodes = 2\nsteps = 30\n"
                     "[study.grid]\nloss = [0.0, 0.5]\n")
    part, whole = tmp_path / "part", tmp_path / "whole"
    assert run_study(study, out=part, workers=1, only_methods=["A"])["executed"] == 4
    assert {r["method"] for r in load_results(part).runs} == {"A"}
    assert run_study(study, out=part, workers=1)["executed"] == 4
    assert run_study(study, out=whole, workers=1)["executed"] == 8
    runs = {(r["condition"], r["method"], r["seed"]): r["result"]
            for r in load_results(whole).runs}
    assert {(r["condition"], r["method"], r["seed"]): r["result"]
            for r in load_results(part).runs} == runs
    assert main(["study", str(study), "--out", str(part), "--methods", "A,C"]) == 2
    assert "--methods A,C: each must be one of the study's methods (A, B)" in \
        capsys.readouterr().err


def test_the_findings_say_up_to_where_branch_merge_is_ahead():
    from swarmrt.runtime.lab.report import Comparison, _where_it_breaks

    def cell(loss, diff, p):
        a = np.full(5, 0.3)
        return Comparison({"loss": loss}, "B", a, a + diff / 100, p, p)

    line = [cell(0.0, 10, 0.001), cell(0.3, 6, 0.01), cell(0.5, 1, 0.4), cell(0.9, -2, 0.3)]
    assert _where_it_breaks(line, "loss", "loss rate") == (
        "branch/merge is significantly ahead up to loss rate 0.3 and not at 0.5 "
        "(B - A +1.0 points, Holm p 0.4).")
    assert "at every loss rate tested (up to 0.3)" in _where_it_breaks(line[:2], "loss",
                                                                       "loss rate")
    assert "not significantly ahead at any" in _where_it_breaks(line[2:], "loss", "loss rate")
    assert "not significantly ahead at loss rate 0.5, but is at 0" in _where_it_breaks(
        [line[2], cell(0.7, 5, 0.01)], "loss", "loss rate")

