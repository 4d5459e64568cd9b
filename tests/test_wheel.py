"""The wheel, installed for real (not editable), runs a swarm whatever the current directory holds.

The wheel is built from this checkout and installed with ``--no-deps`` into a fresh virtual
environment; the dependencies come from the project's own environment through a ``.pth`` path
line (a path line only extends ``sys.path``: the ``.pth`` files of that directory, among them
the editable install's finder, are not run). So ``swarmrt`` can only be found in the wheel.
The run starts in a directory whose ``runtime/``, ``agents/``, ``sim/`` and ``swarmrt/`` folders
hold code that raises on import: the launcher and every role must ignore them.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

SHADOWS = ("runtime", "agents", "sim", "swarmrt")


def _run(argv: list[str], cwd: Path, env: dict[str, str] | None = None,
         timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, check=False)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh venv with only the wheel of this checkout in it; returns its python."""
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"  # the files a clone has (tracked or not ignored), built out of tree
    listed = _run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT).stdout.split()
    for rel in listed:
        if (ROOT / rel).is_file():
            (source / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, source / rel)
    build = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                  "-w", str(tmp / "dist"), str(source)], cwd=tmp)
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-3000:]
    wheels = list((tmp / "dist").glob("swarmrt-*.whl"))
    assert len(wheels) == 1, wheels
    venv = tmp / "venv"
    made = _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp)
    assert made.returncode == 0, made.stderr
    python = venv / "bin" / "python"
    install = _run([sys.executable, "-m", "pip", "--python", str(python), "install",
                    "--no-deps", "--no-index", str(wheels[0])], cwd=tmp)
    assert install.returncode == 0, install.stdout[-2000:] + install.stderr[-3000:]
    site = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                cwd=tmp).stdout.strip()
    (Path(site) / "project-deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    return python


@pytest.fixture()
def shadowed_dir(tmp_path: Path) -> Path:
    """A directory whose folders are named like our import names and raise on import."""
    for name in SHADOWS:
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text(
            f"raise ImportError('the {name}/ folder of the current directory was imported')\n")
    return tmp_path


def test_only_the_swarmrt_namespace_is_installed(installed: Path, tmp_path: Path) -> None:
    for name in ("agents", "runtime", "sim"):
        probe = _run([str(installed), "-c", f"import {name}"], cwd=tmp_path)
        assert probe.returncode != 0 and "ModuleNotFoundError" in probe.stderr, probe.stderr
    probe = _run([str(installed), "-c", "import swarmrt.agents, swarmrt.runtime.cli, "
                  "swarmrt.sim.world; print(swarmrt.runtime.cli.__file__)"], cwd=tmp_path)
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.strip().startswith(str(installed.parents[1])), probe.stdout


def _coverage(out: Path) -> list[list[str]]:
    with (out / "coverage.csv").open() as f:
        return list(csv.reader(f))


def test_installed_swarm_runs_from_a_directory_with_shadowing_folders(
        installed: Path, shadowed_dir: Path) -> None:
    swarmrt = installed.parent / "swarmrt"
    args = ["--method", "B", "--env", "A", "--robots", "4", "--steps", "40", "--seed", "3",
            "--rerun", "off"]
    env = dict(os.environ, SWARMRT_JIT="0")  # plain Python kernels: no compile in the fresh venv
    up = _run([str(swarmrt), "up", *args, "--out", "dist"], cwd=shadowed_dir, env=env)
    assert up.returncode == 0, up.stdout[-2000:] + up.stderr[-3000:]
    logs = "".join(p.read_text() for p in (shadowed_dir / "dist" / "logs").glob("*.log"))
    assert "current directory was imported" not in logs
    inproc = _run([str(swarmrt), "run", "--mode", "inproc", *args, "--out", "inproc"],
                  cwd=shadowed_dir, env=env)
    assert inproc.returncode == 0, inproc.stderr[-3000:]
    distributed, local = _coverage(shadowed_dir / "dist"), _coverage(shadowed_dir / "inproc")
    assert len(distributed) == 42  # header + steps 0..40
    assert distributed == local


def test_the_installed_wheel_ships_the_method_c_policy(installed: Path, tmp_path: Path) -> None:
    """`swarmrt run --method C` from the wheel alone: the policy is package data."""
    swarmrt = installed.parent / "swarmrt"
    env = dict(os.environ, SWARMRT_JIT="0")
    run = _run([str(swarmrt), "run", "--method", "C", "--env", "A", "--robots", "4", "--steps",
                "20", "--rerun", "off", "--out", "c"], cwd=tmp_path, env=env)
    assert run.returncode == 0, run.stderr[-3000:]
    policy = json.loads((tmp_path / "c" / "result.json").read_text())["policy"]
    assert policy["shipped"] and policy["file"].startswith(str(installed.parents[1]))
    assert policy["file"].endswith("swarmrt/agents/policies/method_c.npz")
