"""A router started here says for itself that it listens (runtime/bus/transport.py,
runtime/roles/router.py, runtime/roles/launcher.py).

A port the OS reported free may be taken by another process before the router binds it; a TCP
connect to the port (``wait_listening``) is then answered by that other process while our
router has exited. Zenoh's ``zenoh.open`` in router mode binds its listen endpoints before it
returns and fails at once when one cannot be bound (``listen/timeout_ms`` 0 and
``listen/exit_on_failure`` true by default), so a router's open session is the proof: the
router reports it (a multiprocessing pipe for RouterProcess, ``SWARMRT_READY_FD`` for
``swarmrt router``), or reports why it cannot listen. A port chosen for the router is then
replaced by another one; a port the user gave is one clear line naming the endpoint.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import queue
import re
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from swarmrt.runtime.bus import transport
from swarmrt.runtime.bus.transport import (
    PORT_ATTEMPTS,
    ListenFailed,
    RouterProcess,
    ZenohBus,
    spawn_router,
    start_router,
)

SWARMRT = [sys.executable, "-m", "swarmrt.runtime.cli"]
ROOT = Path(__file__).resolve().parents[1]
QUICK = 30.0
"""Seconds well above a router's start (~0.2 s) and below every timeout in play: a failure
within it was reported by the router, not found by a timeout."""


@pytest.fixture
def held() -> Iterator[str]:
    """The endpoint of a port another process holds: a plain socket listening on it."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        yield f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def chooser(monkeypatch, *first: str) -> list[str]:
    """Make the port chooser return ``first``, then free ports; returns what it handed out."""
    real = transport.free_tcp_endpoint
    given: list[str] = []
    pending = list(first)

    def choose(host: str = "127.0.0.1") -> str:
        given.append(pending.pop(0) if pending else real(host))
        return given[-1]

    monkeypatch.setattr(transport, "free_tcp_endpoint", choose)
    return given


def assert_routes(endpoint: str) -> None:
    """A client's put reaches another client's subscriber through the router at ``endpoint``."""
    a, b, got = ZenohBus(endpoint), ZenohBus(endpoint), queue.Queue()
    try:
        b.subscribe("swarmrt/ready/**", lambda key, payload: got.put(payload))
        deadline = time.monotonic() + QUICK
        while True:  # until the subscription has reached the router: no fixed sleep
            a.publish("swarmrt/ready/ping", b"x")
            with contextlib.suppress(queue.Empty):
                assert got.get(timeout=0.1) == b"x"
                return
            assert time.monotonic() < deadline, f"nothing got through {endpoint}"
    finally:
        a.close()
        b.close()


# -- (a) a held port: a clear failure, at once ------------------------------------------------


def test_a_router_process_on_a_held_port_fails_at_once_naming_the_endpoint(held) -> None:
    """It once 'started': wait_listening connected to the other listener, and the router had
    exited. Now the child says it cannot listen; the timeout is never reached."""
    with pytest.raises(ListenFailed) as info:  # a timeout would be TimeoutError
        RouterProcess(held, timeout=120.0)
    err = info.value
    port = held.rpartition(":")[2]
    assert err.in_use and err.endpoint == held
    assert str(err).startswith(f"cannot listen on {held}: port {port} is in use"), err
    assert "\n" not in str(err) and ".rs:" not in str(err), err  # no zenoh source location


def test_an_explicit_held_port_is_not_replaced(held, monkeypatch) -> None:
    """The user's port is the user's: one error, no other port tried."""
    given = chooser(monkeypatch)
    for start in (start_router, spawn_router):
        with pytest.raises(ListenFailed, match=re.escape(f"cannot listen on {held}:")):
            start(held)
    assert given == []


def test_a_router_in_this_process_on_a_held_port_says_in_use(held) -> None:
    with pytest.raises(ListenFailed) as info:
        transport.Router(held)
    assert info.value.in_use and held in str(info.value)


def test_a_router_that_cannot_listen_for_another_reason_is_not_in_use() -> None:
    """Not every failure is a port race: an address of no interface here is not retried."""
    with pytest.raises(ListenFailed) as info:
        RouterProcess("tcp/192.0.2.1:7447", timeout=120.0)  # TEST-NET-1: not this host's
    assert not info.value.in_use
    assert "cannot open zenoh session (router tcp/192.0.2.1:7447)" in str(info.value)
    assert "Cannot assign requested address" in str(info.value)


def test_wait_listening_is_satisfied_by_any_listener(held) -> None:
    """What it proves, documented: something accepts connections there, not whose it is."""
    transport.wait_listening(held, timeout=5.0)


# -- (b) a chosen port that gets taken is replaced ---------------------------------------------


@pytest.mark.parametrize("start", [start_router, spawn_router], ids=["in-process", "child"])
def test_a_chosen_port_taken_first_is_replaced_by_another(start, held, monkeypatch) -> None:
    given = chooser(monkeypatch, held)
    router = start()
    try:
        assert given[0] == held and router.endpoint == given[1] != held
        assert_routes(router.endpoint)
    finally:
        router.close()


def test_ports_taken_every_time_end_in_one_error(held, monkeypatch) -> None:
    given = chooser(monkeypatch, *[held] * PORT_ATTEMPTS)
    with pytest.raises(ListenFailed, match=f"{PORT_ATTEMPTS} ports the OS reported free were "
                                           "each taken"):
        start_router()
    assert given == [held] * PORT_ATTEMPTS


# -- (c) the normal path ------------------------------------------------------------------------


def test_a_router_process_routes_and_stops_on_sigterm() -> None:
    router = spawn_router()
    try:
        assert router.process.is_alive()
        assert_routes(router.endpoint)
    finally:
        assert router.close() == 0


def _killed(*_args) -> None:
    """A RouterProcess child killed before it could say anything."""
    os.kill(os.getpid(), 9)


def test_a_router_that_dies_before_it_reports_is_named(monkeypatch) -> None:
    """A child that exits without a word is reported at once, not after the timeout."""
    monkeypatch.setattr(transport, "_router_child", _killed)
    with pytest.raises(transport.ListenerExited, match="exited with code -9 before it "
                                                       "listened on tcp/"):
        spawn_router(timeout=120.0)


# -- swarmrt router: the report on SWARMRT_READY_FD ---------------------------------------------


def router_command(listen: str) -> tuple[subprocess.Popen, dict]:
    """``swarmrt router --listen LISTEN`` with a report pipe: (process, its report)."""
    read_fd, write_fd = os.pipe()
    try:
        proc = subprocess.Popen([*SWARMRT, "router", "--listen", listen], cwd=ROOT, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                env={**os.environ, "SWARMRT_READY_FD": str(write_fd)},
                                pass_fds=(write_fd,))
    finally:
        os.close(write_fd)
    with open(read_fd, "rb") as pipe:
        line = pipe.readline()  # the router's one line, or EOF when it exits without one
    return proc, json.loads(line)


def test_swarmrt_router_reports_that_it_listens() -> None:
    proc, report = router_command(transport.free_tcp_endpoint())
    try:
        assert proc.poll() is None and set(report) == {"listening"}
        assert_routes(report["listening"])
    finally:
        proc.terminate()
        _out, err = proc.communicate(timeout=QUICK)
    assert proc.returncode == 0, err


def test_swarmrt_router_on_a_held_port_is_one_line_and_exit_1(held) -> None:
    """The CLI path: one logged ERROR line naming the endpoint, no traceback, exit 1, and the
    same reason on the report pipe (what the launcher reads)."""
    proc, report = router_command(held)
    out, err = proc.communicate(timeout=QUICK)
    assert proc.returncode == 1
    lines = [line for line in (out + err).splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, out + err
    port = held.rpartition(":")[2]
    assert re.search(rf" router ERROR router: cannot listen on {held}: port {port} is in use",
                     lines[0]), lines[0]
    assert report == {"error": lines[0].split("ERROR router: ", 1)[1], "in_use": True}


# -- the launcher (swarmrt up) ------------------------------------------------------------------


def launcher_of(tmp_path: Path):
    from swarmrt.runtime.config import from_dict
    from swarmrt.runtime.roles import launcher

    cfg = from_dict({"run": {"env": "cave:1", "robots": 2, "steps": 10, "method": "B"},
                     "system": {"swarm_agents": 1}})
    run = launcher.Launcher(cfg, tmp_path / "out", rerun="off")
    run.logs.mkdir(parents=True)
    run._plan_children()
    return run


def test_the_launcher_replaces_a_port_taken_before_its_router_bound_it(tmp_path, held,
                                                                       monkeypatch) -> None:
    given = chooser(monkeypatch, held)
    run = launcher_of(tmp_path)
    try:
        assert run.endpoint == held
        run._start_router()
        assert run.endpoint == given[1] != held
        for child in run.children.values():  # every role is told the new endpoint
            assert held not in " ".join(child.argv), child.argv
        assert run.children["router"].argv[-1] == run.endpoint
        assert run.children["sim"].argv[run.children["sim"].argv.index("--connect") + 1] \
            == run.endpoint
        assert_routes(run.endpoint)
        log = run.children["router"].log_path.read_text()  # both attempts, appended
        assert f"cannot listen on {held}" in log and "zenoh router listening on" in log, log
    finally:
        run._stop_all()


def test_swarmrt_up_whose_ports_are_all_taken_fails_in_one_line(tmp_path, held,
                                                                monkeypatch) -> None:
    """`swarmrt up` (and `run --mode distributed`) chooses its router's port: every choice
    taken is one line naming the endpoint, exit 1, no traceback, no other role started (and
    no progress line of a run that never began)."""
    from swarmrt.runtime.cli import main

    chooser(monkeypatch, *[held] * PORT_ATTEMPTS)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["up", "--env", "cave:1", "--robots", "2", "--steps", "10", "--rerun",
                     "off", "--progress-every", "0.01", "--out", str(tmp_path / "out")])
    text = err.getvalue()
    assert code == 1, text
    assert text.count("\n") == 1 and "Traceback" not in text, text
    assert text.startswith(f"swarmrt up: error: the router could not listen: {PORT_ATTEMPTS} "
                           "ports the OS reported free were each taken by another process "
                           f"before the router bound them (the last: {held}; see "), text
    assert not (tmp_path / "out" / "run.json").exists()
    assert sorted(p.name for p in (tmp_path / "out" / "logs").iterdir()) == ["router.log"]


# -- the headless viewer (screenshot.py) ---------------------------------------------------------


def test_the_viewer_wait_tells_its_own_listener_from_another_process(held) -> None:
    """wait_listening's blind spot, closed where Linux says whose socket it is: the listener
    of a child process is that child's, the socket held here is not."""
    from swarmrt.runtime.telemetry.screenshot import listener_is

    port = int(held.rpartition(":")[2])
    child = subprocess.Popen([sys.executable, "-c", (
        "import socket, sys; s = socket.socket(); s.bind(('127.0.0.1', 0)); s.listen(); "
        "print(s.getsockname()[1], flush=True); sys.stdin.read()")],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        own = int(child.stdout.readline())
        if listener_is(child.pid, own) is None:
            pytest.skip("this system does not say whose a socket is (no Linux /proc)")
        assert listener_is(child.pid, own) is True
        assert listener_is(child.pid, port) is False
        assert listener_is(os.getpid(), port) is True
    finally:
        child.communicate("", timeout=QUICK)


def test_a_wrapper_viewers_grandchild_listener_is_the_viewers(held) -> None:
    """A RERUN_CLI_PATH wrapper that runs the viewer as its child (no exec): the listener is
    the grandchild's, in the session the wrapper leads, and so counts as the viewer's; the
    socket held here, outside that session, still does not."""
    from swarmrt.runtime.telemetry.screenshot import listener_is

    listen = ("import socket, sys; s = socket.socket(); s.bind(('127.0.0.1', 0)); s.listen(); "
              "print(s.getsockname()[1], flush=True); sys.stdin.read()")
    wrapper = subprocess.Popen(["sh", "-c", f'"{sys.executable}" -c "{listen}"; true'],
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                               start_new_session=True)
    try:
        own = int(wrapper.stdout.readline())
        if listener_is(wrapper.pid, own) is None:
            pytest.skip("this system does not say whose a socket is (no Linux /proc)")
        assert listener_is(wrapper.pid, own) is True
        assert listener_is(wrapper.pid, int(held.rpartition(":")[2])) is False
    finally:
        wrapper.communicate("", timeout=QUICK)
