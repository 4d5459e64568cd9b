"""The swarmrt image, built offline by deploy/build-images.sh (no registry, no index in the build).

The ``image`` fixture (tests/conftest.py) builds it once per session; it skips when Docker is
unusable, unless REQUIRE_DOCKER=1 (CI), which turns that into a failure.
"""

from __future__ import annotations

import os
import subprocess
import time

import pytest

pytestmark = pytest.mark.docker

IMAGE = os.environ.get("SWARMRT_IMAGE") or "swarmrt:latest"


def _docker(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["docker", *args], capture_output=True, text=True, timeout=timeout, check=False
    )


def _run(*args: str, entrypoint: str | None = None) -> subprocess.CompletedProcess[str]:
    """`docker run --rm` the image; args go after the image name."""
    cmd = ["run", "--rm"]
    if entrypoint is not None:
        cmd += ["--entrypoint", entrypoint]
    return _docker(*cmd, IMAGE, *args)


def _py(code: str) -> subprocess.CompletedProcess[str]:
    return _run("-c", code, entrypoint="python")


def _ok(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 0, (
        f"exit {proc.returncode}\nstdout:\n{proc.stdout[-2000:]}\nstderr:\n{proc.stderr[-2000:]}"
    )
    return proc.stdout


def test_cli_help(image: dict) -> None:
    out = _ok(_run("--help"))
    assert "usage" in out.lower(), out


def test_runs_as_non_root_with_writable_results(image: dict) -> None:
    assert image["Config"]["User"] not in ("", "root", "0", "0:0")
    out = _ok(
        _run(
            "-c",
            "id -u; id -un; pwd; touch /results/.probe && rm /results/.probe && echo writable",
            entrypoint="sh",
        )
    )
    assert out.split() == ["1000", "swarm", "/home/swarm", "writable"], out
    assert "/results" in (image["Config"]["Volumes"] or {})


def test_runtime_dependencies_import(image: dict) -> None:
    out = _ok(
        _py(
            "import sys, zenoh, numpy, msgpack, rerun\n"
            "import swarmrt.runtime, swarmrt.agents, swarmrt.sim\n"
            "print(sys.version_info[:2] == (3, 11), sys.prefix)"
        )
    )
    assert out.split() == ["True", "/opt/swarmrt"], out


def test_torch_is_not_installed(image: dict) -> None:
    out = _ok(
        _py(
            "import importlib.metadata as m, importlib.util as u\n"
            "names = sorted(d.metadata['Name'].lower() for d in m.distributions())\n"
            "heavy = [n for n in names if n.startswith(('torch', 'nvidia-'))]\n"
            "print(u.find_spec('torch') is None, heavy)"
        )
    )
    assert out.strip() == "True []", out


def test_healthcheck_declared_and_passing(image: dict) -> None:
    check = image["Config"].get("Healthcheck") or {}
    test = check.get("Test") or []
    assert test and test[0] in ("CMD", "CMD-SHELL"), check
    assert check.get("Interval", 0) > 0 and check.get("Retries", 0) > 0, check
    # Run the declared probe itself in a fresh container: it must pass on a good image.
    if test[0] == "CMD":
        proc = _run(*test[2:], entrypoint=test[1])
    else:
        proc = _run("-c", test[1], entrypoint="sh")
    _ok(proc)


def test_code_layers_are_last_and_small(image: dict) -> None:
    """A code change must rebuild only the small layers after the dependency venv."""
    hist = _ok(
        _docker(
            "history", "--no-trunc", "--human=false", "--format", "{{.Size}}\t{{.CreatedBy}}", IMAGE
        )
    )
    rows = [line.split("\t", 1) for line in hist.splitlines() if line.strip()]  # newest first
    venv = next(
        (i for i, (_, by) in enumerate(rows) if "COPY" in by and "/opt/swarmrt" in by), None
    )
    assert venv is not None, hist
    above = sum(int(size) for size, _ in rows[:venv])
    assert int(rows[venv][0]) > 50_000_000, rows[venv]  # the dependencies live here
    assert above < 20_000_000, rows[:venv]  # only the project above it


def test_stop_signal_reaches_the_process(image: dict) -> None:
    """Through the real entrypoint, `docker stop` (SIGTERM) ends the role promptly.

    A stand-in `swarmrt` (sleep) is put first on PATH; as PID 1 without an init it would
    ignore SIGTERM and only die by SIGKILL after the stop timeout.
    """
    if _run("-c", "command -v tini", entrypoint="sh").returncode != 0:
        pytest.skip("the base image has no tini: use `docker run --init` / compose `init: true`")
    script = (
        "mkdir -p /tmp/fake && printf '#!/bin/sh\\nexec sleep 600\\n' > /tmp/fake/swarmrt"
        " && chmod +x /tmp/fake/swarmrt && PATH=/tmp/fake:$PATH"
        " exec /usr/local/bin/swarmrt-entrypoint"
    )
    cid = _ok(_docker("run", "-d", "--entrypoint", "sh", IMAGE, "-c", script)).strip()
    try:
        deadline = time.monotonic() + 120  # a hang guard: the container is starting
        while "sleep" not in _docker("top", cid).stdout and time.monotonic() < deadline:
            time.sleep(0.2)
        top = _ok(_docker("top", cid))
        assert "tini" in top and "sleep" in top, top
        _ok(_docker("stop", "-t", "30", cid, timeout=120))
        code = _ok(_docker("inspect", "-f", "{{.State.ExitCode}}", cid)).strip()
        # 128 + SIGTERM, forwarded by tini; a process killed at the stop timeout is 137
        assert code == "143", code
    finally:
        _docker("rm", "-f", "-v", cid)
