"""Shared fixtures: the swarmrt image, built once per session for the docker tests.

Docker tests skip when Docker is unusable, unless REQUIRE_DOCKER=1 (CI), which turns that
into a failure. The build starts in the background as soon as the collected tests show that
one of them needs the image, and those tests run last, so that it runs beside all the others
(a cold build is a few minutes of downloads and unpacking, mostly not CPU); the ``image``
fixture waits for it.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BUILD_SCRIPT = ROOT / "deploy" / "build-images.sh"
IMAGE = os.environ.get("SWARMRT_IMAGE") or "swarmrt:latest"
"""The image the docker tests build and run (SWARMRT_IMAGE: e.g. one tag per checkout)."""
BUILD_TIMEOUT_S = 1800  # a cold build (debootstrap + wheel download) takes a few minutes
HAS_VULKAN = any(Path("/usr/share/vulkan/icd.d").glob("*.json"))
"""A Vulkan driver for the headless Rerun viewer (``make test`` installs one as root)."""


def require_vulkan() -> None:
    """Skip a headless-render test without a Vulkan driver, or fail it when REQUIRE_VULKAN=1
    (CI: ``make test`` installs the driver as root, so a skip there would hide that the
    README's screenshot command went untested)."""
    if HAS_VULKAN:
        return
    reason = "no Vulkan driver for the headless viewer: apt-get install -y mesa-vulkan-drivers"
    if os.environ.get("REQUIRE_VULKAN") == "1":
        pytest.fail(f"REQUIRE_VULKAN=1 but {reason}", pytrace=False)
    pytest.skip(f"{reason} (set REQUIRE_VULKAN=1 to fail instead)")


def docker_unusable_reason() -> str | None:
    """Why Docker cannot be used here, or None when it can."""
    if shutil.which("docker") is None:
        return "the docker CLI is not installed"
    try:
        info = subprocess.run(
            ["docker", "info"], capture_output=True, text=True, timeout=60, check=False
        )
    except subprocess.TimeoutExpired:
        return "`docker info` timed out"
    if info.returncode != 0:
        return f"`docker info` failed: {(info.stderr or info.stdout).strip()[-300:]}"
    return None


def skip_or_fail(reason: str) -> None:
    """Skip a docker test for ``reason``, or fail it when REQUIRE_DOCKER=1."""
    if os.environ.get("REQUIRE_DOCKER") == "1":
        pytest.fail(f"REQUIRE_DOCKER=1 but {reason}", pytrace=False)
    pytest.skip(f"{reason} (set REQUIRE_DOCKER=1 to fail instead)")


class ImageBuild:
    """deploy/build-images.sh (or ``command``) running in the background, its output in an
    unnamed file."""

    def __init__(self, command: list[str] | None = None) -> None:
        self.output = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 (closed in stop())
        # niced: the tests running beside it come first; it takes what they leave
        command = command or ["nice", "-n", "10", str(BUILD_SCRIPT), "--tag", IMAGE]
        self.proc = subprocess.Popen(command, cwd=ROOT,
                                     stdout=self.output, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)

    def wait(self, timeout: float) -> tuple[int, str]:
        """The build's exit code and output; raises TimeoutExpired."""
        code = self.proc.wait(timeout=timeout)
        self.output.seek(0)
        return code, self.output.read()

    def stop(self) -> None:
        """End the build and its children if it is still running (the session ended before
        any test needed the image)."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
        self.output.close()

    def stop_on_sigterm(self) -> None:
        """Stop the build when this process gets SIGTERM, then die of it as before.

        The build runs in a session of its own (so that stop() can end its whole process
        group), so a SIGTERM to pytest, which skips pytest_sessionfinish, would leave it
        running for minutes. Main thread only (where pytest's hooks run); nothing changes
        when SIGTERM is ignored."""
        previous = signal.getsignal(signal.SIGTERM)
        if previous == signal.SIG_IGN:
            return

        def stop_then_die(signum: int, frame: object) -> None:
            self.stop()
            if callable(previous):
                previous(signum, frame)
                return
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)

        signal.signal(signal.SIGTERM, stop_then_die)


_build: ImageBuild | None = None


def _start_build() -> ImageBuild:
    """The session's build, started once, stopped on SIGTERM too."""
    global _build
    if _build is None:
        _build = ImageBuild()
        _build.stop_on_sigterm()
    return _build


def _needs_image(item: pytest.Item) -> bool:
    return "image" in getattr(item, "fixturenames", ())


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The tests that need the image run last (in their order), so that its build, started
    when collection finishes, runs beside all the others instead of being waited for."""
    items[:] = [i for i in items if not _needs_image(i)] + [i for i in items if _needs_image(i)]


def pytest_collection_finish(session: pytest.Session) -> None:
    """Start the image build when a collected test needs the ``image`` fixture."""
    if session.config.option.collectonly:
        return
    needs_image = any(_needs_image(item) for item in session.items)
    if needs_image and _build is None and docker_unusable_reason() is None:
        _start_build()


def pytest_sessionfinish(session: pytest.Session) -> None:
    """Stop a build no test waited for."""
    if _build is not None:
        _build.stop()


@pytest.fixture(scope="session")
def image() -> dict:
    """The images, built once per session; returns `docker image inspect` of IMAGE."""
    reason = docker_unusable_reason()
    if reason is not None:
        skip_or_fail(f"Docker is unusable: {reason}")
    try:
        code, output = _start_build().wait(BUILD_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{BUILD_SCRIPT} did not finish within {BUILD_TIMEOUT_S}s", pytrace=False)
    if code != 0:
        pytest.fail(f"{BUILD_SCRIPT} failed (exit {code}):\n{output[-8000:]}", pytrace=False)
    inspect = subprocess.run(["docker", "image", "inspect", IMAGE], capture_output=True,
                             text=True, timeout=120, check=False)
    assert inspect.returncode == 0, inspect.stderr
    return json.loads(inspect.stdout)[0]


# -- a role that raised is a bug: every role log of a test is scanned after it ------------------

TRACEBACK = "Traceback (most recent call last):"


def log_tracebacks(text: str) -> list[str]:
    """Each traceback in a log, as one line: the line before it (the ERROR that logged it,
    e.g. ``handler for ... failed``) and its last line (the exception)."""
    lines = text.splitlines()
    found = []
    for i, line in enumerate(lines):
        if TRACEBACK not in line:
            continue
        before = lines[i - 1].strip() if i > 0 else "(start of the log)"
        prefix = line.split(TRACEBACK, 1)[0]  # e.g. docker-compose's "sim_1  | "
        end = i + 1
        while end < len(lines) and lines[end].startswith(prefix + " "):
            end += 1
        last = lines[end].strip() if end < len(lines) else lines[-1].strip()
        found.append(f"{before} ... {last}")
    return found


_scanned: dict[Path, int] = {}


@pytest.fixture(autouse=True)
def no_role_raised(tmp_path_factory):
    """After every test, every role log of the runs it (or a fixture of its) started must be
    free of tracebacks: a handler that raised, an exception that ended a role, an exception
    ignored at exit. Each log is scanned once (again if it grew since)."""
    yield
    base = tmp_path_factory.getbasetemp()
    problems = []
    for log in sorted(base.glob("**/logs/*.log")):
        size = log.stat().st_size
        if _scanned.get(log) == size:
            continue
        _scanned[log] = size
        for tb in log_tracebacks(log.read_text(errors="replace")):
            problems.append(f"{log.relative_to(base)}: {tb}")
    if problems:
        pytest.fail("a role logged a traceback (a handler that raises is a bug):\n  "
                    + "\n  ".join(problems), pytrace=False)
