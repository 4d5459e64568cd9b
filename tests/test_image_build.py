"""The background image build of tests/conftest.py ends with the pytest that started it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

TESTS = Path(__file__).resolve().parent

# a stand-in build: a shell with a child of its own, as build-images.sh has docker and curl
CHILD = textwrap.dedent(f"""
    import sys, time
    sys.path.insert(0, {str(TESTS)!r})
    from conftest import ImageBuild
    build = ImageBuild(["sh", "-c", "sleep 600 & wait"])
    build.stop_on_sigterm()
    print(build.proc.pid, flush=True)
    time.sleep(600)
""")


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _group_gone(pgid: int, within: float = 60.0) -> bool:
    """Whether the group is gone within ``within`` s (a killed grandchild lingers as a zombie
    until init reaps it); the stand-in build would live for 600 s."""
    deadline = time.monotonic() + within
    while _group_alive(pgid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_sigterm_to_the_session_stops_the_build_and_still_ends_the_session() -> None:
    parent = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True)
    try:
        build_pid = int(parent.stdout.readline())  # the build has started
        assert _group_alive(build_pid)
        parent.send_signal(signal.SIGTERM)
        assert parent.wait(timeout=120) == -signal.SIGTERM  # it dies of the signal, as before
        assert _group_gone(build_pid)  # and the build's whole group with it
    finally:
        if parent.poll() is None:
            parent.kill()
        parent.stdout.close()
