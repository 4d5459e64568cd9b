"""Edges a user walking through the README reported:

- a map file is labelled by the path given (``--env out/maps/C.png``), never by its stem,
  which made it look like the built-in Environment C in result.json and the progress line;
- a ``[policy] file`` that is no .npz archive says so (a text file, an .npy array), without
  numpy's words about pickles; a damaged archive keeps its "cannot be read as .npz";
- ``env = "Q"`` in a config's ``[run]`` is an error naming the config file, as other bad
  values are;
- the start-up's "N/M roles up" and ``swarmrt status``'s "roles N/M alive" count the same
  roles, also when the telemetry bridge shows up after the first status.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

from swarmrt.agents.features import swarm_feature_names, system_feature_names
from swarmrt.agents.policy import PolicyError, load_policy
from swarmrt.runtime.cli import main
from swarmrt.runtime.config import ConfigError, from_dict, load
from swarmrt.runtime.lab.checks import env_label
from swarmrt.sim.maps import builtin_map, resolve_env, save_png

K = 8  # the default [swarm] mobility_sectors


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(["run", "--rerun", "off", "--quiet", *args])
    out = capsys.readouterr()
    return rc, out.out, out.err


# -- 1. a map file's label -----------------------------------------------------------------


@pytest.fixture
def c_picture(tmp_path: Path, monkeypatch) -> str:
    """``out/maps/C.png`` as ``swarmrt maps`` writes it for viewing (scale > 1: another map
    than Environment C), named relative to the current directory as a user types it."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "out" / "maps").mkdir(parents=True)
    save_png(builtin_map("C"), tmp_path / "out" / "maps" / "C.png", scale=2)
    return "out/maps/C.png"


def test_a_map_file_is_named_by_the_path_given_not_as_a_builtin(c_picture):
    grid = resolve_env(c_picture)
    assert grid.name == c_picture
    assert grid.n_explorable != builtin_map("C").n_explorable  # another map indeed
    assert resolve_env("C").name == "C" and resolve_env("cave:2").name == "cave:2"
    assert env_label(c_picture) == grid.name  # what an experiment's tables call it


def test_a_run_on_a_map_file_reports_the_path(capsys, c_picture):
    rc, out, err = run_cli(capsys, "--env", c_picture, "--robots", "3", "--steps", "2",
                           "--out", "run")
    assert rc == 0, err
    assert out.startswith(f"Method A on {c_picture} (3 robots, 2 steps"), out
    assert json.loads(Path("run/result.json").read_text())["env"] == c_picture


# -- 2. a [policy] file that is no .npz ----------------------------------------------------


def read_policy(path: Path) -> str:
    with pytest.raises(PolicyError) as info:
        load_policy(path, system_feature_names(K), swarm_feature_names(K))
    return str(info.value)


def test_a_text_policy_file_is_said_to_be_no_npz_archive(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('[run]\nmethod = "C"\n')
    message = read_policy(toml)
    assert f"policy file {toml} cannot be read: it is not an archive (.npz, a zip file) but " \
           "a text file" in message
    assert "pickle" not in message and "\n" not in message
    npy = tmp_path / "one.npy"
    np.save(npy, np.zeros(3))
    assert "not an archive (.npz, a zip file) but one .npy array" in read_policy(npy)
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    assert "but an empty file" in read_policy(empty)


def test_a_damaged_archive_keeps_its_message(tmp_path):
    whole = tmp_path / "whole.npz"
    np.savez(whole, x=np.arange(1000))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(whole.read_bytes()[:100])
    message = read_policy(cut)
    assert f"policy file {cut} cannot be read as .npz" in message
    assert "not an archive" not in message
    assert "is not a swarmrt-method-c/1 file" in read_policy(whole)  # lacks the arrays


def test_a_run_pointed_at_a_toml_policy_fails_in_one_plain_line(capsys, tmp_path):
    config = tmp_path / "c.toml"
    config.write_text(f'[run]\nmethod = "C"\nsteps = 2\n[policy]\nfile = "{config}"\n')
    rc, out, err = run_cli(capsys, "--config", str(config), "--out", str(tmp_path / "o"))
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and "not an archive" in err and "text file" in err, err
    assert "pickle" not in err and "Traceback" not in err


# -- 3. an unknown [run] env names the config file -----------------------------------------


def test_an_unknown_env_in_a_config_names_the_file(tmp_path, capsys):
    config = tmp_path / "q.toml"
    config.write_text('[run]\nenv = "Q"\n')
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(config))}: \[run\] env: unknown "
                                          r"environment 'Q': use one of A, B, C, cave:SEED"):
        load(config)
    rc, _, err = run_cli(capsys, "--config", str(config), "--out", str(tmp_path / "o"))
    assert rc == 2 and err.count("\n") == 1 and f"{config}: [run] env" in err, err
    cave = tmp_path / "cave.toml"
    cave.write_text('[run]\nenv = "cave:x"\n')
    with pytest.raises(ConfigError, match=rf"{re.escape(str(cave))}: .*cave:SEED"):
        load(cave)
    assert from_dict({"run": {"env": "b"}}).run.env == "b"  # valid values load as before


# -- 4. one count of the roles -------------------------------------------------------------


def _role_count(text: str) -> tuple[int, int]:
    found = re.search(r"(\d+)/(\d+) (?:roles up|alive)", text)
    assert found, text
    return int(found[1]), int(found[2])


def test_the_progress_line_and_status_count_the_same_roles(tmp_path):
    from swarmrt.runtime.bus.node import Node
    from swarmrt.runtime.bus.transport import start_router
    from swarmrt.runtime.ops.live import RunAddress
    from swarmrt.runtime.ops.status import format_status
    from swarmrt.runtime.roles.sim import Simulator
    from swarmrt.runtime.roles.status import progress_figures

    cfg = from_dict({"run": {"env": "cave:1", "robots": 3, "steps": 10, "method": "B"},
                     "system": {"swarm_agents": 2}})
    with start_router() as router:
        node = Node("sim", "edges", cfg, body=router.endpoint)
        try:
            sim = Simulator(node, tmp_path, pool=3)
            starting = progress_figures(sim.status())["starting"]  # no token seen yet
            keys = node.keys
            for role in ("robot/0", "robot/1", "robot/2", "telemetry"):
                sim._on_alive(keys.alive(role), True, "body")
            for role in ("swarm-agent/0", "swarm-agent/1", "swarm-agent/2", "system-agent"):
                sim._on_alive(keys.alive(role), True, "radio")
            sim.started = time.perf_counter()  # step 0 has begun
            status = sim.status()
        finally:
            node.close(send_stats=False)
    assert any(r["role"] == "telemetry" for r in status["roles"])  # listed once seen
    address = RunAddress(router.endpoint, "edges", "the run", "--run x")
    line = next(x for x in format_status(address, status).splitlines() if "roles  " in x)
    assert _role_count(starting) == (0, 7)  # 3 robots, 3 pool agents, the system agent
    assert _role_count(line) == (7, 7), line
    assert line.endswith(", telemetry bridge alive"), line
