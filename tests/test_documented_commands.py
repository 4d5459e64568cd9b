# ruff: noqa: E501  (the registry keeps each command and its test on one line)
"""Every command README.md, docs/*.md, deploy/README.md and bench/README.md show is run by a test (issue 16).

The commands are read from the Markdown: each line of a fenced block (not toml / yaml / json)
that starts with a program (``swarmrt``, ``make``, ``docker-compose``, ``docker``,
``.venv/bin/...``, ``deploy/*.sh``, after ``$ `` and ``VAR=value`` prefixes), and each inline
```swarmrt ...```, ```make ...``` and ```--rerun ...``` span. :data:`RUN_BY` names, for every one,
the test that runs it (at a test's scale: fewer steps and episodes, a temporary directory);
a command that is documented but not in it fails :func:`test_every_documented_command_is_run_by_a_test`,
so a new command cannot be added untested; an entry no document shows any more fails too, and
so does an entry whose test does not exist.

The rest of this file runs the documented commands no other test ran: ``swarmrt maps`` (and
``make maps``'s recipe), ``swarmrt calibrate`` on a tiny budget, ``--rerun web|connect|spawn``
from the command line (headless: analytics off in a private XDG_CONFIG_HOME / XDG_DATA_HOME,
viewers on 127.0.0.1), and the ``make run`` configuration (Method B, Environment B, 20 robot
processes, distributed) for a few hundred steps: lockstep exact and the fast path's episode.
"""

from __future__ import annotations

import ast
import json
import os
import re
import shlex
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import HAS_VULKAN

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "deploy" / "README.md",
        ROOT / "bench" / "README.md"]
SWARMRT = [sys.executable, "-m", "swarmrt.runtime.cli"]
_PROGRAM = re.compile(r"^(?:[A-Z_]+=\S+\s+)*(?:swarmrt|make|docker-compose|docker|\.venv/bin/\S+|"
                      r"deploy/\S+\.sh)(?:\s|$)")


def _norm(text: str) -> str:
    return " ".join(text.split())


def fenced_commands(text: str) -> list[str]:
    """The command lines of the fenced blocks (continuations joined, comments cut)."""
    found = []
    for lang, body in re.findall(r"```([a-z]*)\n(.*?)```", text, flags=re.S):
        if lang in ("toml", "yaml", "json"):
            continue
        for line in body.replace("\\\n", " ").splitlines():
            line = line.strip().removeprefix("$ ")
            line = re.sub(r"\s+#.*$", "", line)
            if _PROGRAM.match(line):
                found.append(_norm(line))
    return found


def inline_commands(text: str) -> list[str]:
    """The inline ``swarmrt ...``, ``make ...`` and ``--rerun ...`` spans (a span like
    ``swarmrt telemetry: open ...`` is a log line, not a command)."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    spans = [_norm(s) for s in re.findall(r"`((?:swarmrt|make|--rerun) [^`]*)`", text)]
    return [s for s in spans if not s.split()[1].endswith(":")]


def documented_commands() -> dict[str, list[str]]:
    """Every documented command and the documents that show it."""
    found: dict[str, list[str]] = {}
    for doc in DOCS:
        text = doc.read_text()
        for command in fenced_commands(text) + inline_commands(text):
            where = found.setdefault(command, [])
            if doc.relative_to(ROOT).as_posix() not in where:
                where.append(doc.relative_to(ROOT).as_posix())
    return found


_HERE = "tests/test_documented_commands.py"
_LIVE = "tests/test_live_faults.py"
_DOCKER = "tests/test_docker.py"
_SCREENSHOT = ("tests/test_telemetry.py::"
               "test_the_documented_screenshot_command_writes_the_png_and_says_where_the_cursor_is")
_FAULTS = "tests/test_docker_faults.py"
_CONSOLE = "tests/test_console.py"
RUN_BY: dict[str, str] = {
    # the quick start and the Makefile
    "make run": f"{_HERE}::test_make_run_configuration_is_lockstep_exact_and_the_fast_episode",
    "swarmrt up --method B --env B": f"{_HERE}::test_make_run_configuration_is_lockstep_exact_and_the_fast_episode",
    "make test": f"{_HERE}::test_make_test_is_ruff_and_the_whole_suite",
    "make images": f"{_HERE}::test_make_images_is_the_build_script_the_docker_tests_run",
    "make maps": f"{_HERE}::test_maps_writes_every_builtin_map",
    "deploy/build-images.sh": "tests/conftest.py::image",
    "docker build --build-arg BASE_IMAGE=swarmrt-base:bookworm -t swarmrt:latest -f "
    "deploy/.build/context/Dockerfile deploy/.build/context": "tests/test_images.py::test_cli_help",
    # the three ways to run an episode
    "swarmrt run --mode fast --method B --env B --out results/b-fast":
        f"{_HERE}::test_make_run_configuration_is_lockstep_exact_and_the_fast_episode",
    "swarmrt run --mode inproc --method B --env B --out results/b-inproc":
        "tests/test_cli_run.py::test_inproc_mode_gives_the_same_episode_as_fast",
    "swarmrt up --method B --env B --out results/b-dist":
        f"{_HERE}::test_make_run_configuration_is_lockstep_exact_and_the_fast_episode",
    "swarmrt up": "tests/test_distributed.py::test_same_trajectory_as_inproc",
    "swarmrt run --mode distributed": "tests/test_distributed.py::test_same_trajectory_as_inproc",
    "swarmrt run": "tests/test_cli_run.py::test_run_writes_every_output",
    "swarmrt run --method B --env B --out results/b": "tests/test_telemetry_run.py::test_the_recording_has_the_documented_entities",
    "swarmrt run --method B --env B": "tests/test_telemetry_run.py::test_the_recording_has_the_documented_entities",
    "swarmrt up --out results/latest": f"{_LIVE}::test_loss_acts_from_the_announced_step_in_every_process",
    # status and faults of a local run
    "swarmrt status": f"{_CONSOLE}::test_status_shows_a_live_run_as_a_table_and_as_json",
    "swarmrt status --connect tls/router.lab.example:7447 --run-id lab1 --tls keys/operator":
        f"{_CONSOLE}::test_a_command_nobody_answers_fails_and_says_so",
    "swarmrt fault": f"{_CONSOLE}::test_every_fault_is_acknowledged_with_its_step_and_recorded_from_it",
    "swarmrt fault ...": f"{_CONSOLE}::test_every_fault_is_acknowledged_with_its_step_and_recorded_from_it",
    "swarmrt fault loss --loss 0.4 --between swarm-agent/2 system --duration 400":
        f"{_CONSOLE}::test_every_fault_is_acknowledged_with_its_step_and_recorded_from_it",
    "swarmrt fault loss --loss 0.9 --between swarm-agent/0 system --duration 200":
        f"{_CONSOLE}::test_every_fault_is_acknowledged_with_its_step_and_recorded_from_it",
    "swarmrt fault delay --delay 2 --jitter 1 --from 'robot/*' --to system":
        f"{_CONSOLE}::test_every_fault_is_acknowledged_with_its_step_and_recorded_from_it",
    "swarmrt fault burst --p-good-to-bad 0.05 --p-bad-to-good 0.3 --keys 'radio/robot/*/report'":
        f"{_CONSOLE}::test_every_fault_is_acknowledged_with_its_step_and_recorded_from_it",
    "swarmrt fault partition --between robot/3 system":
        f"{_CONSOLE}::test_every_fault_is_acknowledged_with_its_step_and_recorded_from_it",
    "swarmrt fault show": f"{_LIVE}::test_show_lists_the_live_rules_and_heal_ends_them",
    "swarmrt fault heal": f"{_LIVE}::test_nothing_crosses_a_partition_and_everything_does_after_heal",
    # experiments, calibration, study, Method C, maps, telemetry
    "swarmrt experiment experiments/paper.toml --workers 2 --doc docs/experiments.md":
        "tests/test_experiment.py::test_smoke_writes_every_output",
    "swarmrt experiment CONFIG [--out DIR] [--workers N] [--episodes N] [--steps N]":
        "tests/test_experiment.py::test_changed_config_into_the_same_dir_is_an_error",
    "swarmrt experiment experiments/paper.toml --steps 2222 --out results/paper-2222":
        "tests/test_experiment.py::test_changed_config_into_the_same_dir_is_an_error",
    "swarmrt experiment": "tests/test_experiment.py::test_smoke_writes_every_output",
    "swarmrt experiment experiments/stopped_leg.toml --workers 2": "tests/test_experiment.py::test_the_stopped_leg_experiment_runs_the_papers_p_e",
    "swarmrt experiment experiments/stopped_back.toml --workers 2": "tests/test_experiment.py::test_the_stopped_back_experiment_changes_the_episode",
    ".venv/bin/python experiments/what_if_walls.py --env C --range 1.0 --set swarm.k_e_after_stop=1.0 --against":
        "tests/test_what_if_walls.py::test_range_zero_is_the_plain_run_and_the_row_is_printed",
    "swarmrt experiment experiments/caves.toml --workers 2":
        "tests/test_experiment.py::test_the_caves_experiment_is_papers_comparison_on_environment_cs_family",
    "swarmrt experiment experiments/open_directions.toml --workers 2":
        "tests/test_experiment.py::test_the_open_directions_experiment_changes_b_and_not_a",
    "swarmrt calibrate --episodes 256": f"{_HERE}::test_calibrate_on_a_tiny_budget_from_the_cli",
    "swarmrt calibrate": f"{_HERE}::test_calibrate_on_a_tiny_budget_from_the_cli",
    "swarmrt study experiments/comm.toml --workers 2 --report docs/study.md":
        "tests/test_study.py::test_study_with_report_runs_what_is_missing_and_writes_the_report",
    "swarmrt study experiments/comm.toml --report docs/study.md":
        "tests/test_study.py::test_study_with_report_runs_what_is_missing_and_writes_the_report",
    "swarmrt study experiments/comm.toml":
        "tests/test_study.py::test_study_with_report_runs_what_is_missing_and_writes_the_report",
    "swarmrt study experiments/comm.toml --estimate": "tests/test_study.py::test_the_cli_reports_and_estimates",
    "swarmrt report results/comm --out docs/study.md": "tests/test_study.py::test_the_cli_reports_and_estimates",
    "swarmrt study --estimate": "tests/test_study.py::test_the_cli_reports_and_estimates",
    "swarmrt study experiments/comm.toml --estimate --workers 2": "tests/test_study.py::test_the_cli_reports_and_estimates",
    "swarmrt study experiments/comm.toml --estimate --episodes 4 --steps 600 --workers 2": "tests/test_study.py::test_the_cli_reports_and_estimates",
    "swarmrt study experiments/comm.toml --episodes 4 --steps 600 --workers 2 --out /tmp/val": "tests/test_study.py::test_study_with_report_runs_what_is_missing_and_writes_the_report",
    # benchmarks (bench/README.md), each on a tiny budget
    ".venv/bin/python bench/bench_world.py [--steps 20000] [--batch-steps 1000]": "tests/test_benches.py::test_bench_runs_and_ends_with_its_json_line",
    ".venv/bin/python bench/bench_agents.py --repeat 5": "tests/test_benches.py::test_bench_runs_and_ends_with_its_json_line",
    ".venv/bin/python bench/bench_runtime.py [--steps 600] [--big-steps 120] [--skip-big]": "tests/test_benches.py::test_bench_runs_and_ends_with_its_json_line",
    ".venv/bin/python bench/bench_secure.py [--robots 20] [--steps 600] [--repeat 3] [--n 3000]": "tests/test_benches.py::test_bench_runs_and_ends_with_its_json_line",
    ".venv/bin/python bench/bench_learn.py [--worlds 8] [--steps 1000] [--repeat 3]": "tests/test_benches.py::test_bench_runs_and_ends_with_its_json_line",
    "swarmrt train --config experiments/method_c.toml":
        "tests/test_learn_method_c.py::test_train_writes_curve_checkpoint_and_policy",
    "swarmrt train": "tests/test_learn_method_c.py::test_train_writes_curve_checkpoint_and_policy",
    "swarmrt train --config experiments/method_c_eq7.toml":
        "tests/test_learn_method_c.py::test_training_an_eq7_policy_records_its_choices",
    "swarmrt compose": "tests/test_compose_render.py::test_three_robots_and_a_pool_of_two",
    "swarmrt compose --config my-12-robots.toml --out docker-compose.12.yml":
        "tests/test_docker_faults.py::test_radio_faults_by_project_and_the_run_ends_well",
    "SWARMRT_CONFIG_FILE=./my-12-robots.toml docker-compose -f docker-compose.12.yml up":
        "tests/test_docker_faults.py::test_radio_faults_by_project_and_the_run_ends_well",
    "swarmrt run --method C --env C --out results/c":
        "tests/test_method_c.py::test_method_c_runs_distributed_with_the_shipped_policy",
    "swarmrt run --method C --env C --config c.toml":
        "tests/test_learn_method_c.py::test_a_trained_policy_runs_method_c_without_torch",
    "swarmrt maps --out results/maps": f"{_HERE}::test_maps_writes_every_builtin_map",
    "swarmrt maps --out DIR": f"{_HERE}::test_maps_writes_every_builtin_map",
    "swarmrt maps --out DIR --scale 1": f"{_HERE}::test_maps_at_scale_1_load_back_as_the_builtin_maps",
    "swarmrt maps --scale": "tests/test_map_and_cli_limits.py::"
                            "test_maps_scale_is_refused_in_one_line_before_any_picture_is_written",
    ".venv/bin/python -m swarmrt.runtime.telemetry.screenshot results/b/run.rrd "
    "docs/rerun_view.png --renderer vulkan": _SCREENSHOT,
    ".venv/bin/python -m swarmrt.runtime.telemetry.screenshot runs/42/run.rrd shot.png "
    "--renderer vulkan": _SCREENSHOT,
    "swarmrt telemetry": f"{_DOCKER}::test_episode_completes_with_every_output",
    "--rerun save|spawn|connect|web|off": f"{_HERE}::test_rerun_spawn_from_the_cli",
    "--rerun spawn": f"{_HERE}::test_rerun_spawn_from_the_cli",
    "--rerun save": "tests/test_cli_run.py::test_a_saved_recording_is_listed_without_a_warning",
    "--rerun web": f"{_HERE}::test_rerun_web_from_the_cli_serves_the_viewer_while_it_runs",
    "--rerun connect --url rerun+http://127.0.0.1:9876/proxy":
        f"{_HERE}::test_rerun_connect_from_the_cli_streams_every_frame_to_the_viewer",
    ".venv/bin/rerun": f"{_HERE}::test_rerun_connect_from_the_cli_streams_every_frame_to_the_viewer",
    # secure mode: keys, router
    "swarmrt up --secure --method B --env B --out results/secure":
        "tests/test_secure_run.py::test_the_secure_run_completes_and_is_the_clean_run",
    "swarmrt up --secure": "tests/test_secure_run.py::test_the_secure_run_completes_and_is_the_clean_run",
    "swarmrt keys --out keys --robots 20 --pool 5": f"{_HERE}::test_up_with_keys_issued_beforehand",
    "swarmrt up --keys DIR": f"{_HERE}::test_up_with_keys_issued_beforehand",
    "swarmrt run --config results/latest/config.json":
        "tests/test_cli_run.py::test_a_runs_config_json_runs_it_again",
    "swarmrt run --mode fast --config results/b/replay.json":
        "tests/test_live_faults.py::test_loss_acts_from_the_announced_step_in_every_process",
    "swarmrt keys --out DIR --robots N --pool K": "tests/test_security.py::test_the_keys_command",
    "swarmrt keys": "tests/test_security.py::test_the_keys_command",
    "swarmrt keys --force": "tests/test_security.py::test_keys_are_refused_over_keys_unless_forced_and_kept_with_keep",
    "swarmrt keys --out keys --robots 12 --pool 3 --router-host router.lab.example "
    "--router-host 10.0.0.5": "tests/test_security.py::test_the_keys_command",
    "swarmrt keys --out /keys --config /etc/swarmrt/run.toml --keep":
        f"{_DOCKER}::test_the_first_run_issued_keys_and_each_container_mounts_only_its_own",
    "swarmrt keys --out deploy/keys --config deploy/compose.toml":
        f"{_DOCKER}::test_the_first_run_issued_keys_and_each_container_mounts_only_its_own",
    "swarmrt up --keys keys --method B --env B --out results/secure":
        f"{_HERE}::test_up_with_keys_issued_beforehand",
    "swarmrt router": "tests/test_security.py::test_the_router_prints_its_access_control_and_says_what_it_lacks",
    "swarmrt router --listen":
        "tests/test_router_ready.py::test_swarmrt_router_on_a_held_port_is_one_line_and_exit_1",
    "swarmrt router --listen tls/...":
        "tests/test_security.py::test_the_router_prints_its_access_control_and_says_what_it_lacks",
    "swarmrt router --print-acl":
        "tests/test_security.py::test_the_router_prints_its_access_control_and_says_what_it_lacks",
    # compose
    "docker-compose up": f"{_FAULTS}::test_bare_docker_compose_up_with_its_defaults",
    "docker-compose down -v": f"{_FAULTS}::test_bare_docker_compose_up_with_its_defaults",
    "docker-compose up && exit \"$(docker inspect -f '{{.State.ExitCode}}' \"$(docker-compose ps "
    "-a -q sim)\")\"": f"{_FAULTS}::test_bare_docker_compose_up_with_its_defaults",
    "swarmrt status -p main": f"{_DOCKER}::test_status_progress_and_no_traceback_in_the_compose_output",
    "swarmrt fault -p main loss --loss 0.4 --between swarm-agent/1 system --duration 200":
        f"{_DOCKER}::test_every_fault_and_heal_is_an_event_in_csv_and_rrd",
    "swarmrt fault -p main delay --delay 3 --jitter 2 --keys 'radio/robot/*/report'":
        f"{_FAULTS}::test_radio_faults_by_project_and_the_run_ends_well",
    "swarmrt fault -p main partition --between robot/3 system":
        f"{_FAULTS}::test_radio_faults_by_project_and_the_run_ends_well",
    "swarmrt fault -p main burst --p-good-to-bad 0.05 --p-bad-to-good 0.3 --from 'robot/*' --to "
    "system": f"{_FAULTS}::test_radio_faults_by_project_and_the_run_ends_well",
    "swarmrt fault -p main show": f"{_FAULTS}::test_radio_faults_by_project_and_the_run_ends_well",
    "swarmrt fault -p main heal": f"{_FAULTS}::test_radio_faults_by_project_and_the_run_ends_well",
    "swarmrt fault -p main cut-radio --robot 3":
        f"{_DOCKER}::test_cut_robot_is_alone_during_the_cut_and_in_a_swarm_after",
    "swarmrt fault -p main heal-radio --robot 3":
        f"{_DOCKER}::test_cut_robot_is_alone_during_the_cut_and_in_a_swarm_after",
    "swarmrt fault -p main net-loss --robot 3 --loss 0.3":
        f"{_FAULTS}::test_net_loss_drops_its_share_of_the_packets",
    "swarmrt fault -p main bandwidth --robot 3 --rate 100kbit":
        f"{_FAULTS}::test_bandwidth_is_a_throughput_ceiling_until_net_heal",
    "swarmrt fault -p main net-heal --robot 3":
        f"{_FAULTS}::test_bandwidth_is_a_throughput_ceiling_until_net_heal",
    "swarmrt fault -p main pause --service system-agent":
        f"{_FAULTS}::test_a_paused_system_agent_is_late_then_back",
    "swarmrt fault -p main unpause --service system-agent":
        f"{_FAULTS}::test_a_paused_system_agent_is_late_then_back",
    "swarmrt fault -p main kill --robot 5 && swarmrt fault -p main restart --robot 5":
        f"{_FAULTS}::test_a_killed_robot_is_failed_and_rejoins_after_restart",
    "swarmrt fault -p main kill --service swarm-agent-0":
        f"{_DOCKER}::test_standby_takes_over_the_killed_agents_swarm",
    "swarmrt fault -p main restart --service swarm-agent-0":
        f"{_DOCKER}::test_up_returns_by_itself_and_roles_exit_zero",
}
NOT_RUN: dict[str, str] = {
    "make bench": "every bench at its real budget takes most of an hour; each bench is run on a "
        "tiny budget by tests/test_benches.py (bench_study excepted, see there)",
    ".venv/bin/python bench/bench_study.py [--episodes 2] [--steps 300] [--workers 2]":
        "runs a study of every cell even at its smallest (~2 min); its code is `swarmrt study "
        "--estimate` and the study's, run by tests/test_study.py",
    "SWARMRT_RERUN=connect docker-compose up":
        "needs a viewer listening on the host's 0.0.0.0:9876, which the machine's other users "
        "share; the connect path itself is test_rerun_connect_from_the_cli_streams_every_frame_"
        "to_the_viewer",
}
"""Documented commands no test runs, and why (each one a gap the report names)."""


def _defined(node_id: str) -> bool:
    path, _, name = node_id.partition("::")
    tree = ast.parse((ROOT / path).read_text())
    return any(isinstance(n, ast.FunctionDef) and n.name == name for n in ast.walk(tree))


def test_every_documented_command_is_run_by_a_test() -> None:
    documented = documented_commands()
    assert len(documented) >= 60, sorted(documented)
    untested = {c: w for c, w in documented.items() if c not in RUN_BY and c not in NOT_RUN}
    assert not untested, ("documented commands that no test runs (add the test, and the "
                          f"command to RUN_BY): {json.dumps(untested, indent=1)}")
    stale = [c for c in (*RUN_BY, *NOT_RUN) if c not in documented]
    assert not stale, f"RUN_BY / NOT_RUN entries no document shows: {stale}"
    missing = sorted({t for t in RUN_BY.values() if not _defined(t)})
    assert not missing, f"RUN_BY names tests that do not exist: {missing}"
    unrelated = {c: t for c, t in RUN_BY.items() if not _mentions(t, c)}
    assert not unrelated, f"tests whose file never names the command's words: {unrelated}"


def _words(command: str) -> list[str]:
    """The words a test of a ``swarmrt`` command must name: its sub-command and, for
    ``fault``, its action (``swarmrt fault -p main loss ...`` -> fault, loss)."""
    argv = shlex.split(command.split(" && ")[0]) if "..." not in command else command.split()
    if argv[0] != "swarmrt" or len(argv) < 2:
        return []
    words = [argv[1]]
    rest = [a for a in argv[2:] if not a.startswith("-") and a != "main"]
    if argv[1] == "fault" and rest and rest[0] != "...":
        words.append(rest[0])
    return words


def _mentions(node_id: str, command: str) -> bool:
    text = (ROOT / node_id.partition("::")[0]).read_text()
    return all(re.search(rf"[\"'\s]{re.escape(w)}[\"'\s]", text) for w in _words(command))


def test_the_extraction_finds_fenced_and_inline_commands() -> None:
    text = ("x\n```\n$ swarmrt fault show   # c\nrun:  55%|##\nmake  run\n```\n```toml\nmake = 1\n"
            "```\nthen `swarmrt maps --out DIR` and `swarmrt telemetry: open http://x` and "
            "`--rerun web`.\n")
    assert fenced_commands(text) == ["swarmrt fault show", "make run"]
    assert inline_commands(text) == ["swarmrt maps --out DIR", "--rerun web"]
    assert _words("swarmrt fault -p main net-loss --robot 3 --loss 0.3") == ["fault", "net-loss"]
    assert not _mentions("tests/test_maps.py::x", "swarmrt calibrate --episodes 256")
    assert _mentions("tests/test_experiment.py::x", "swarmrt calibrate --episodes 256")


def _recipe(target: str) -> list[str]:
    """The recipe of a Makefile target, one command per line, variables of the venv expanded."""
    text = (ROOT / "Makefile").read_text()
    body = re.search(rf"^{re.escape(target)}:.*\n((?:\t.*\n?)+)", text, re.M)
    assert body, f"no target {target}"
    return [line.strip().replace("$(BIN)", str(Path(sys.executable).parent))
            for line in body.group(1).splitlines()]


def test_make_test_is_ruff_and_the_whole_suite() -> None:
    """``make test`` runs this very suite: the host packages it needs (installed when
    missing), then ruff, then pytest on all of it."""
    venv = Path(sys.executable).parent
    assert _recipe("test") == ["deploy/host-packages.sh", f"{venv}/ruff check .",
                               f"{venv}/python -m pytest -q"]
    script = ROOT / "deploy" / "host-packages.sh"
    assert os.access(script, os.X_OK)
    if HAS_VULKAN:  # already there: the script only looks, and says nothing
        done = subprocess.run([str(script)], capture_output=True, text=True, timeout=60)
        assert (done.returncode, done.stdout, done.stderr) == (0, "", "")



def test_make_images_is_the_build_script_the_docker_tests_run() -> None:
    from conftest import BUILD_SCRIPT

    assert _recipe("images") == ["deploy/build-images.sh"]
    assert BUILD_SCRIPT == ROOT / "deploy" / "build-images.sh"


# -- maps, calibrate --------------------------------------------------------------------------


def test_maps_writes_every_builtin_map(tmp_path: Path) -> None:
    """``swarmrt maps --out DIR``, as ``make maps`` runs it (its recipe, another directory)."""
    from PIL import Image

    [command] = _recipe("maps")
    argv = shlex.split(command.replace("results/maps", str(tmp_path / "maps")))
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=300,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    written = sorted(Path(p).name for p in proc.stdout.split())
    assert {"A.png", "B.png", "C.png"} <= set(written), written
    for name in written:
        with Image.open(tmp_path / "maps" / name) as im:
            assert im.size[0] > 100 and im.size[1] > 100 and len(im.getcolors(1 << 16)) >= 2


def test_maps_at_scale_1_load_back_as_the_builtin_maps(tmp_path: Path) -> None:
    """docs/maps.md: pictures of one pixel a cell are the maps to edit into variants."""
    from swarmrt.sim.maps import load_map, resolve_env

    proc = subprocess.run([*SWARMRT, "maps", "--out", str(tmp_path), "--scale", "1"],
                          capture_output=True, text=True, cwd=ROOT, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    for name in ("A", "B", "C"):
        builtin, picture = resolve_env(name), load_map(tmp_path / f"{name}.png")
        assert np.array_equal(picture.occupied, builtin.occupied), name


def test_calibrate_on_a_tiny_budget_from_the_cli() -> None:
    proc = subprocess.run([*SWARMRT, "calibrate", "--episodes", "2", "--low", "0.03", "--high",
                           "0.06", "--max-steps", "400"], capture_output=True, text=True,
                          cwd=ROOT, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["command"].startswith("swarmrt calibrate --env A --episodes 2"), report
    assert 0 < report["steps"] <= 400, report


# -- --rerun spawn | web | connect --------------------------------------------------------------


def _headless_env(tmp_path: Path) -> dict[str, str]:
    """A private XDG config / data home with Rerun's analytics off (``rerun analytics
    disable`` there, as the screenshot module does)."""
    from swarmrt.runtime.telemetry.viewer import rerun_command

    config, data = tmp_path / "xdg-config", tmp_path / "xdg-data"
    env = {**os.environ, "XDG_CONFIG_HOME": str(config), "XDG_DATA_HOME": str(data)}
    if not config.exists():
        config.mkdir()
        data.mkdir()
        subprocess.run([*rerun_command(), "analytics", "disable"], env=env, capture_output=True,
                       timeout=120, check=True)
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_cli(tmp_path: Path, *argv: str, steps: int = 60) -> subprocess.CompletedProcess:
    return subprocess.run([*SWARMRT, "run", "--method", "B", "--env", "B", "--steps", str(steps),
                           "--out", str(tmp_path / "out"), "--quiet", *argv],
                          capture_output=True, text=True, cwd=ROOT, timeout=600, check=False,
                          env=_headless_env(tmp_path))


# the viewer's --save writes an .rrd without rerun's footer; read_rrd streams it, which is
# what rerun's warning about such a file asks for
@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_rerun_connect_from_the_cli_streams_every_frame_to_the_viewer(tmp_path: Path) -> None:
    """A viewer that is already running (the venv's ``rerun``, on 127.0.0.1, saving what it
    gets, as deploy/README.md checked by hand) receives every step of ``--rerun connect``."""
    from swarmrt.runtime.telemetry.viewer import rerun_command
    from swarmrt.runtime.telemetry.writer import read_rrd

    port, saved = _free_port(), tmp_path / "viewer.rrd"
    viewer = subprocess.Popen([*rerun_command(), "--bind", "127.0.0.1", "--port", str(port),
                               "--save", str(saved)], env=_headless_env(tmp_path),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while socket.socket().connect_ex(("127.0.0.1", port)) != 0:
            assert viewer.poll() is None and time.monotonic() < deadline, "viewer did not start"
            time.sleep(0.1)
        proc = _run_cli(tmp_path, "--rerun", "connect", "--url",
                        f"rerun+http://127.0.0.1:{port}/proxy")
        assert proc.returncode == 0, proc.stderr
    finally:
        viewer.send_signal(2)  # Ctrl-C: it flushes the file
        try:
            viewer.wait(30)
        except subprocess.TimeoutExpired:
            viewer.kill()
    assert not (tmp_path / "out" / "run.rrd").exists()  # README: live instead of the file
    frames = read_rrd(saved)["/world/robots"].to_pylist()
    # one frame per step, 1..60, as in the run.rrd of --rerun save
    assert sorted(r["step"] for r in frames if r["step"] is not None) == list(range(1, 61))


def _fetch(url: str, proc: subprocess.Popen) -> bytes:
    """GET ``url`` once the server listens (the URL is printed as the server starts), while
    the run that serves it is still going."""
    while True:
        try:
            with urllib.request.urlopen(url, timeout=60) as page:
                assert page.status == 200
                return page.read(4096)
        except urllib.error.URLError:
            assert proc.poll() is None, "the run ended before its web viewer answered"
            time.sleep(0.1)


def test_rerun_web_from_the_cli_serves_the_viewer_while_it_runs(tmp_path: Path) -> None:
    env = _headless_env(tmp_path)
    proc = subprocess.Popen([*SWARMRT, "run", "--method", "B", "--env", "B", "--steps", "20000",
                             "--out", str(tmp_path / "out"), "--quiet", "--rerun", "web"],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                            cwd=ROOT, env=env)
    try:
        line = proc.stderr.readline()
        url = re.search(r"open (http://127\.0\.0\.1:\d+/\?url=\S+)", line)
        assert url, line
        page = _fetch(url.group(1), proc)
        assert b"<html" in page.lower(), page[:300]
        assert proc.wait(timeout=600) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    port = int(url.group(1).split(":")[2].split("/")[0])
    assert socket.socket().connect_ex(("127.0.0.1", port)) != 0, "web viewer left running"


def test_rerun_spawn_from_the_cli(tmp_path: Path) -> None:
    """``--rerun spawn`` starts the venv's rerun viewer. Without a display (this machine) the
    viewer cannot open a window: the run says so in one line, and completes with its outputs."""
    from swarmrt.runtime.telemetry.viewer import rerun_command

    try:
        viewer = Path(rerun_command()[0])
    except FileNotFoundError as err:
        pytest.skip(f"no rerun viewer binary to spawn: {err}")
    assert viewer.exists(), viewer
    proc = _run_cli(tmp_path, "--rerun", "spawn", steps=30)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out" / "result.json").exists()
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        assert "telemetry (spawn)" not in proc.stderr, proc.stderr
    else:
        assert "telemetry (spawn): the rerun viewer exited with code" in proc.stderr
        assert "(no display? use mode 'web' or 'save')" in proc.stderr, proc.stderr


# -- make run, at a test's length ----------------------------------------------------------------

MAKE_RUN_STEPS = 300


@pytest.mark.slow
def test_make_run_configuration_is_lockstep_exact_and_the_fast_episode(tmp_path: Path) -> None:
    """``make run``'s own recipe (Method B, Environment B, 20 robot processes over Zenoh),
    cut to a few hundred steps, and ``swarmrt run --mode fast`` of the same: the same episode
    step for step, every step exact."""
    [command] = _recipe("run")
    argv = shlex.split(command.replace("results/latest", str(tmp_path / "dist")))
    argv += ["--steps", str(MAKE_RUN_STEPS), "--rerun", "off", "--quiet"]
    assert argv[1:5] == ["up", "--method", "B", "--env"], argv
    dist = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=1200,
                          check=False)
    assert dist.returncode == 0, dist.stderr[-3000:]
    fast = subprocess.run([*SWARMRT, "run", "--mode", "fast", "--method", "B", "--env", "B",
                           "--steps", str(MAKE_RUN_STEPS), "--out", str(tmp_path / "fast"),
                           "--rerun", "off", "--quiet"], capture_output=True, text=True,
                          cwd=ROOT, timeout=600, check=False)
    assert fast.returncode == 0, fast.stderr
    result = json.loads((tmp_path / "dist" / "result.json").read_text())
    assert result["mode"] == "distributed" and result["robots"] == 20, result
    assert result["steps"] == MAKE_RUN_STEPS and not result["partial"]
    assert result["lockstep"] == "exact", result
    assert len(list((tmp_path / "dist" / "logs").glob("robot-*.log"))) == 20
    for name in ("coverage.csv", "events.csv"):
        assert (tmp_path / "dist" / name).read_text() == (tmp_path / "fast" / name).read_text()


@pytest.mark.slow
def test_up_with_keys_issued_beforehand(tmp_path: Path) -> None:
    """README.md's ``swarmrt keys --out keys --robots 20 --pool 5`` then ``swarmrt up --keys
    keys --method B --env B`` (fewer robots and steps): a secure run on the certificates issued
    beforehand. (The README said ``--pool 3``, which the default config's pool of 4 + 1 swarm
    agents refuses.)"""
    keys = tmp_path / "keys"
    issued = subprocess.run([*SWARMRT, "keys", "--out", str(keys), "--robots", "20", "--pool",
                             "5"], capture_output=True, text=True, cwd=ROOT, timeout=300,
                            check=False)
    assert issued.returncode == 0, issued.stderr
    up = subprocess.run([*SWARMRT, "up", "--keys", str(keys), "--method", "B", "--env", "B",
                         "--robots", "3", "--steps", "40", "--out", str(tmp_path / "secure"),
                         "--rerun", "off", "--quiet"], capture_output=True, text=True, cwd=ROOT,
                        timeout=900, check=False)
    assert up.returncode == 0, up.stderr[-3000:]
    result = json.loads((tmp_path / "secure" / "result.json").read_text())
    assert result["steps"] == 40 and result["lockstep"] == "exact", result
    info = json.loads((tmp_path / "secure" / "run.json").read_text())
    assert info["endpoint"].startswith("tls/") and info["tls"] == str(keys / "operator"), info
