"""The run config's ``[telemetry]`` reaches the telemetry process of a distributed run (and of
compose), and the telemetry role takes every mode the other commands take, ``off`` too."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from swarmrt.runtime.config import from_dict
from swarmrt.runtime.roles import launcher

URL = "rerun+http://127.0.0.1:9/proxy"


def _launched(monkeypatch, cfg, **kwargs) -> launcher.Launcher:
    """The Launcher run_distributed would run (its run() replaced by a note of itself)."""
    seen: list[launcher.Launcher] = []
    monkeypatch.setattr(launcher.Launcher, "run", lambda self: seen.append(self) or {})
    launcher.run_distributed(cfg, Path("unused"), **kwargs)
    return seen[0]


def test_the_configs_telemetry_mode_and_url_reach_the_telemetry_process(monkeypatch,
                                                                        tmp_path) -> None:
    cfg = from_dict({"run": {"robots": 2, "steps": 5},
                     "telemetry": {"rerun": "connect", "url": URL}})
    run = _launched(monkeypatch, cfg)
    assert (run.rerun, run.url) == ("connect", URL)
    run.out_dir, run.logs = tmp_path, tmp_path / "logs"
    run._plan_children()
    argv = run.children["telemetry"].argv
    assert argv[argv.index("--rerun") + 1] == "connect" and argv[argv.index("--url") + 1] == URL


def test_the_command_line_wins_over_the_config(monkeypatch) -> None:
    cfg = from_dict({"run": {"robots": 2, "steps": 5},
                     "telemetry": {"rerun": "connect", "url": URL}})
    run = _launched(monkeypatch, cfg, rerun="off")
    assert run.rerun == "off"


def test_a_telemetry_config_the_sink_refuses_fails_before_any_process(monkeypatch) -> None:
    cfg = from_dict({"run": {"robots": 2, "steps": 5},
                     "telemetry": {"rerun": "connect", "url": "not a url"}})
    with pytest.raises(ValueError, match="telemetry url 'not a url'"):
        _launched(monkeypatch, cfg)


@pytest.mark.parametrize("mode", ["save", "spawn", "connect", "web", "off"])
def test_the_telemetry_role_takes_every_mode(mode) -> None:
    """compose passes SWARMRT_RERUN as --rerun; `off` was refused there, and the sim (which
    waits for the telemetry role) then waited out its ready timeout."""
    from swarmrt.runtime.cli import build_parser

    args = build_parser().parse_args(["telemetry", "--out", "x", "--rerun", mode])
    assert args.rerun == mode


def test_the_telemetry_roles_mode_defaults_to_the_config() -> None:
    from swarmrt.runtime.cli import build_parser

    args = build_parser().parse_args(["telemetry", "--out", "x"])
    assert args.rerun is None and args.url is None
    help_text = subprocess.run([sys.executable, "-m", "swarmrt.runtime.cli", "telemetry",
                                "--help"], capture_output=True, text=True, check=True).stdout
    words = " ".join(help_text.split())
    assert "the config's [telemetry] rerun" in words and "off: the bridge joins" in words


def test_a_telemetry_role_in_mode_off_joins_the_run_and_logs_nothing(tmp_path) -> None:
    """The role compose runs with SWARMRT_RERUN=off (here the launcher's own run, its
    telemetry process told `--rerun off`): it joins, the run ends normally, no run.rrd."""

    class OffTelemetry(launcher.Launcher):
        def _plan_children(self) -> None:
            super()._plan_children()
            argv = self.children["telemetry"].argv
            argv[argv.index("--rerun") + 1] = "off"

    cfg = from_dict({"run": {"env": "cave:1", "robots": 2, "steps": 20, "method": "B"},
                     "system": {"swarm_agents": 1}, "runtime": {"step_timeout": 60.0}})
    result = OffTelemetry(cfg, tmp_path / "out", rerun="save").run()
    assert result["steps"] == 20 and not result["partial"]
    assert not (tmp_path / "out" / "run.rrd").exists()
    log = (tmp_path / "out" / "logs" / "telemetry.log").read_text()
    assert "telemetry done" in log and "Traceback" not in log, log
