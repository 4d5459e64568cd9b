"""`swarmrt compose`: a docker-compose file for N robots, each its own service and certificate.

The shipped docker-compose.yml is the generator's output for 8 robots and a pool of 3 (so the
docker test runs exactly what the generator makes); for 3 robots and a pool of 2 the file has
robot-0..2 and swarm-agent-0..1, each mounting only its own certificate directory, and the
sim's --pool is 2; docker-compose accepts it when it is installed.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from swarmrt.runtime.cli import main
from swarmrt.runtime.ops.compose import render

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = (ROOT / "docker-compose.yml").read_text()


def test_the_shipped_compose_file_is_the_generators_for_8_robots():
    assert render(SHIPPED, 8, 3) == SHIPPED


def test_three_robots_and_a_pool_of_two(tmp_path):
    out = tmp_path / "docker-compose.yml"
    assert main(["compose", "--robots", "3", "--pool", "2", "--template",
                 str(ROOT / "docker-compose.yml"), "--out", str(out)]) == 0
    services = yaml.safe_load(out.read_text())["services"]
    robots = sorted(s for s in services if s.startswith("robot-"))
    agents = sorted(s for s in services if s.startswith("swarm-agent-"))
    assert robots == ["robot-0", "robot-1", "robot-2"]
    assert agents == ["swarm-agent-0", "swarm-agent-1"]
    for name in robots + agents:
        mounts = [v for v in services[name]["volumes"] if v.endswith(":/etc/swarmrt/tls:ro")]
        assert mounts == [f"${{SWARMRT_KEYS:-./deploy/keys}}/{name}:/etc/swarmrt/tls:ro"]
    for k, name in enumerate(agents):
        assert services[name]["command"] == ["swarm-agent", "--index", str(k)]
    assert services["robot-2"]["command"] == ["robot"]
    assert set(services["robot-2"]["networks"]) == {"body", "radio"}
    sim = services["sim"]["command"]
    assert sim[sim.index("--pool") + 1] == "2"
    # everything else as shipped
    shipped = yaml.safe_load(SHIPPED)["services"]
    others = {s for s in shipped if not s.startswith(("robot-", "swarm-agent-"))}
    assert others == {s for s in services if not s.startswith(("robot-", "swarm-agent-"))}
    assert all(services[s] == shipped[s] for s in others - {"sim"})
    compose = shutil.which("docker-compose")
    if compose is not None:  # the Compose file format itself, as docker-compose reads it
        keys = tmp_path / "keys"
        done = subprocess.run([compose, "-f", str(out), "--project-directory", str(ROOT),
                               "config", "-q"], capture_output=True, text=True,
                              env={"PATH": "/usr/bin:/bin:/usr/local/bin",
                                   "SWARMRT_KEYS": str(keys)})
        assert done.returncode == 0, done.stderr


def test_a_template_that_is_not_ours_is_refused(tmp_path, capsys):
    other = tmp_path / "other.yml"
    other.write_text("services:\n  web:\n    image: nginx\n")
    assert main(["compose", "--robots", "3", "--pool", "2", "--template", str(other)]) == 2
    assert "no single block" in capsys.readouterr().err


@pytest.mark.parametrize("robots", [1, 20])
def test_the_roster_can_come_from_a_run_config(tmp_path, robots, capsys):
    cfg = tmp_path / "run.toml"
    cfg.write_text(f"[run]\nrobots = {robots}\n[system]\nswarm_agents = 4\n")
    assert main(["compose", "--config", str(cfg), "--template",
                 str(ROOT / "docker-compose.yml")]) == 0
    services = yaml.safe_load(capsys.readouterr().out)["services"]
    assert sum(s.startswith("robot-") for s in services) == robots
    assert sum(s.startswith("swarm-agent-") for s in services) == 5


@pytest.mark.parametrize("argv, says", [
    (["compose", "--robots", "5000", "--pool", "1"], "5000 robots: a run has 1 to 500"),
    (["keys", "--robots", "3", "--pool", "400"], "a pool of 400: a run's pool has 1 to 257"),
])
def test_a_roster_no_run_config_can_have_is_refused(tmp_path, capsys, argv, says):
    """`swarmrt compose --robots 5000` wrote 5000 services that no run config could match."""
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    assert says in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
