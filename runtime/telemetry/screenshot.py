"""Render a saved ``run.rrd`` to a PNG with Rerun's own viewer, headless.

    python -m swarmrt.runtime.telemetry.screenshot results/latest/run.rrd docs/rerun_view.png

This is how ``docs/rerun_view.png`` is made. The picture is the real viewer showing the
recording with the layout the sink sends (``sink.telemetry_blueprint``), not a re-drawing of the
data. ``rerun --screenshot-to`` is not used: it takes its picture as soon as the viewer is up,
before the recording has loaded (panels not drawn yet, the swarms table an empty frame) and while
the viewer's start-up notifications still cover the top right. Here:

1. The viewer runs as ``rerun --headless`` on 127.0.0.1 with private ``XDG_CONFIG_HOME``,
   ``XDG_DATA_HOME`` (analytics disabled there) and ``XDG_RUNTIME_DIR``, and with
   ``RUST_LOG=error``. The viewer turns every INFO/WARN log line of its own crates into a toast
   ("Forcing graphics backend to Vulkan", "Software rasterizer detected", ...); rerun's log
   filter applies before that, so no toast is made, and an error would still show (and is
   reported).
2. ``rerun.experimental.ViewerClient`` (rerun-sdk 0.41, experimental) opens the file and polls
   the viewer's state until nothing is loading and the ``step`` timeline reaches the file's last
   step, puts the time cursor there, paused, and hides the top panel's content (its "Software
   rasterizer" and "Docker" badges describe the machine that renders, not the run).
3. The viewer fetches chunks on demand after the index has loaded, so the picture is taken
   again until ``SETTLED_FRAMES`` shots in a row are identical: everything that was still
   arriving has been drawn.

Needs a graphics adapter: a GPU, or Mesa's software Vulkan (``apt-get install -y
mesa-vulkan-drivers``, then ``--renderer vulkan``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow.compute as pc
from rerun.chunk import RrdReader
from rerun.experimental import ViewerClient, ViewerState

from swarmrt.runtime.telemetry.viewer import free_port, reachable, rerun_command

BIND = "127.0.0.1"
DEFAULT_SIZE = (1600, 900)
TIMELINE = "step"
START_TIMEOUT_S = 60.0  # the viewer's gRPC port opens (llvmpipe start-up on a loaded machine)
LOAD_TIMEOUT_S = 300.0  # the step timeline has reached the file's last step
SETTLE_TIMEOUT_S = 300.0  # the picture stops changing
SETTLE_INTERVAL_S = 1.0
SETTLED_FRAMES = 3
STOP_TIMEOUT_S = 5.0


class RenderError(RuntimeError):
    """The viewer could not render the recording (no adapter, a bad file, it never settled)."""


@dataclass
class Rendered:
    """What :func:`render_rrd` produced.

    Attributes:
        png: The PNG written.
        step: The last step of the recording, where the time cursor was put.
        cursor: Where the viewer says its time cursor was when the picture was taken.
        shots: Screenshots taken until ``SETTLED_FRAMES`` in a row were identical.
        problems: Error lines the viewer logged, warnings/errors its views reported, and a
            cursor that is not on the last step; empty when the picture is what was asked for.
    """

    png: Path
    step: int
    cursor: int | None
    shots: int
    problems: list[str] = field(default_factory=list)


def render_rrd(
    rrd: Path,
    png: Path,
    *,
    size: tuple[int, int] = DEFAULT_SIZE,
    renderer: str | None = None,
) -> Rendered:
    """Open ``rrd`` in a headless Rerun viewer, wait until it has fully loaded and drawn, with
    the time cursor on the last step, and write the whole viewer as a PNG to ``png``.

    Args:
        rrd: A recording written by the telemetry sink (``run.rrd``).
        png: Where to write the picture (its folder is created).
        size: Viewer size in logical points, (width, height).
        renderer: Graphics backend passed to ``rerun --renderer`` (``vulkan``, ``gl``, ...);
            None lets the viewer choose.

    Raises:
        FileNotFoundError: ``rrd`` is not a file.
        ValueError: ``size`` is below 320x240.
        RenderError: ``rrd`` is not a recording with a ``step`` timeline, ``rerun analytics
            disable`` failed (the viewer is then not started), or the viewer did not start,
            could not open it, stopped answering or never settled.
    """
    rrd = Path(rrd).resolve()
    if not rrd.is_file():
        raise FileNotFoundError(
            f"render_rrd: {rrd} is not a file; pass the run.rrd of a run "
            "(swarmrt run ... --rerun save writes it into --out)"
        )
    width, height = size
    if width < 320 or height < 240:
        raise ValueError(f"render_rrd: size {width}x{height} is too small; use at least 320x240")
    step = last_step(rrd)
    with tempfile.TemporaryDirectory(prefix="swarmrt-rerun-") as tmp:
        home = Path(tmp)
        env = _private_env(home)
        _disable_analytics(env)
        stderr = home / "viewer.log"
        viewer, port = _start_viewer(env, stderr, size, renderer)
        try:
            client = ViewerClient(f"rerun+http://{BIND}:{port}/proxy")
            return _render(client, rrd, step, Path(png))
        except RenderError:
            raise
        except RuntimeError as exc:  # ViewerClient: no answer within 15 s, or a refused request
            raise RenderError(f"the headless rerun viewer failed: {exc}; {_tail(stderr)}") from exc
        finally:
            _stop(viewer)


def _start_viewer(env: dict[str, str], stderr: Path, size: tuple[int, int],
                  renderer: str | None) -> tuple[subprocess.Popen[bytes], int]:
    """Start the headless viewer on a free port and wait until it listens there: (viewer,
    port). A port another process took before the viewer bound it (the viewer does not exit
    then: it waits, and the other process would answer for it) is replaced by another free
    one, PORT_ATTEMPTS ports in all."""
    width, height = size
    for attempt in range(1, PORT_ATTEMPTS + 1):
        port = free_port(BIND)
        args = [
            *rerun_command(),
            "--headless",
            "--bind",
            BIND,
            "--port",
            str(port),
            "--window-size",
            f"{width}x{height}",
            "--hide-welcome-screen",
            *(["--renderer", renderer] if renderer else []),
        ]
        with stderr.open("wb") as log:
            viewer = subprocess.Popen(
                args,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=log,
                start_new_session=True,
            )
        try:
            _wait_listening(viewer, port, stderr)
        except _PortTaken as err:
            _stop(viewer)
            if attempt == PORT_ATTEMPTS:
                raise RenderError(f"{err}; {PORT_ATTEMPTS} ports the OS reported free were "
                                  "each taken before the viewer bound them") from None
            continue
        except BaseException:
            _stop(viewer)
            raise
        return viewer, port
    raise AssertionError("unreachable")


PORT_ATTEMPTS = 3
"""Free ports tried for the viewer (another only when one was taken by another process)."""


class _PortTaken(RuntimeError):
    """Another process listens on the port chosen for the viewer."""


def _private_env(home: Path) -> dict[str, str]:
    """The viewer's environment: its own config/data/runtime dirs, and only error logs."""
    runtime = home / "runtime"
    runtime.mkdir(mode=0o700)
    return {
        **os.environ,
        "XDG_CONFIG_HOME": str(home / "config"),
        "XDG_DATA_HOME": str(home / "data"),
        "XDG_RUNTIME_DIR": str(runtime),
        "RUST_LOG": "error",
    }


def _disable_analytics(env: dict[str, str]) -> None:
    """``rerun analytics disable`` in the viewer's private config; a RenderError saying why
    when it fails (the viewer is not started then: it would send analytics)."""
    command = [*rerun_command(), "analytics", "disable"]
    try:
        subprocess.run(command, env=env, check=True, capture_output=True, timeout=60)
    except subprocess.CalledProcessError as exc:
        said = " | ".join((exc.stderr or exc.stdout or b"").decode(errors="replace")
                          .strip().splitlines()[-3:]) or "(it printed nothing)"
        raise RenderError(
            f"`{' '.join(command)}` exited with code {exc.returncode} ({said}); the viewer was "
            "not started, so that it sends no analytics: check the rerun-sdk install "
            "(pip install rerun-sdk==0.41.*) or set RERUN_CLI_PATH to a working rerun"
        ) from None
    except subprocess.TimeoutExpired:
        raise RenderError(f"`{' '.join(command)}` did not finish within 60 s") from None
    except OSError as exc:
        raise RenderError(f"cannot run `{' '.join(command)}`: {exc}") from None


def _wait_listening(viewer: subprocess.Popen[bytes], port: int, stderr: Path) -> None:
    """Wait until the viewer accepts connections on ``port``; say why when it exits instead.

    ``reachable`` proves only that *some* process accepts TCP connections on the port: the
    port was free when chosen, and another process may have taken it since. So where the
    system says whose listener it is (Linux ``/proc``), it must be the viewer's; another's is
    _PortTaken. Elsewhere an answer on the port is taken to be the viewer's."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while True:
        if reachable(BIND, port):
            owner = listener_is(viewer.pid, port)
            if owner is None or owner:
                return
            if viewer.poll() is None:  # it cannot bind the port now, and does not exit
                raise _PortTaken(f"port {port} on {BIND} was taken by another process before "
                                 "the headless rerun viewer listened on it")
        if viewer.poll() is not None:
            raise RenderError(
                f"the headless rerun viewer exited with code {viewer.returncode}: "
                f"{_tail(stderr)}\nwithout a GPU it needs software Vulkan: "
                "apt-get install -y mesa-vulkan-drivers, then --renderer vulkan"
            )
        if time.monotonic() > deadline:
            raise RenderError(
                f"the headless rerun viewer did not listen on {BIND}:{port} within "
                f"{START_TIMEOUT_S:.0f} s: {_tail(stderr)}"
            )
        time.sleep(0.2)


def listener_is(pid: int, port: int) -> bool | None:
    """Whether the TCP socket listening on ``port`` (any address) belongs to process ``pid``
    or to a process of the session it leads (the viewer is started in a session of its own,
    so a ``RERUN_CLI_PATH`` wrapper that runs the binary as its child counts as the viewer):
    True, False (another process's), or None when this system cannot tell (no Linux
    ``/proc``, the processes' descriptors cannot be read, or nothing listens there now)."""
    inodes: set[str] = set()
    tables = 0
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        tables += 1
        for row in rows:
            fields = row.split()  # sl local rem st tx:rx tr:when retr uid timeout inode
            if len(fields) > 9 and fields[3] == "0A" \
                    and int(fields[1].rpartition(":")[2], 16) == port:
                inodes.add(fields[9])
    if not tables or not inodes:
        return None
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return None
    if _holds(pid, fds, inodes):
        return True
    return any(_holds(member, None, inodes) for member in _session_members(pid))


def _holds(pid: int, fds: list[str] | None, inodes: set[str]) -> bool:
    """Whether process ``pid`` has one of the sockets ``inodes`` open."""
    if fds is None:
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            return False
    for fd in fds:
        with contextlib.suppress(OSError):
            if os.readlink(f"/proc/{pid}/fd/{fd}").removeprefix("socket:[").rstrip("]") \
                    in inodes:
                return True
    return False


def _session_members(leader: int) -> list[int]:
    """The other processes of the session ``leader`` leads (``/proc/<pid>/stat``'s 6th
    field, counted after the command name, which may hold spaces and parentheses)."""
    members = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == leader:
            continue
        with contextlib.suppress(OSError, IndexError, ValueError):
            fields = Path(f"/proc/{entry}/stat").read_text().rpartition(")")[2].split()
            if int(fields[3]) == leader:
                members.append(int(entry))
    return members


def _render(client: ViewerClient, rrd: Path, step: int, png: Path) -> Rendered:
    """Open, wait for the load, put the cursor on ``step``, wait until drawn, save."""
    try:
        client.open(str(rrd))
    except RuntimeError as exc:
        raise RenderError(f"the rerun viewer could not open {rrd}: {exc}") from exc
    _wait_loaded(client, rrd, step)
    client.set_time(TIMELINE, sequence=step, play_state="paused")
    client.run_command("ui.toggle_top_panel")
    picture, shots = _settled_screenshot(client)
    png.parent.mkdir(parents=True, exist_ok=True)
    png.write_bytes(picture)
    state = client.get_state()
    cursor = _cursor(state)
    problems = _problems(client, state)
    if cursor != step:
        problems.append(f"the time cursor is at {cursor}, not on the last step {step}")
    return Rendered(png=png, step=step, cursor=cursor, shots=shots, problems=problems)


def last_step(rrd: Path) -> int:
    """The last step of the recording in ``rrd`` (read with rerun's own reader)."""
    try:
        steps = [
            pc.max(chunk.to_record_batch().column(TIMELINE)).as_py()
            for chunk in RrdReader(rrd).stream()
            if TIMELINE in chunk.timeline_names
        ]
    except Exception as exc:  # rerun's reader raises plain ValueError / OSError / RuntimeError
        raise RenderError(f"{rrd} is not a readable Rerun recording: {exc}") from exc
    steps = [s for s in steps if s is not None]
    if not steps:
        raise RenderError(f"{rrd} has no data on a '{TIMELINE}' timeline: is it a swarmrt run.rrd?")
    return int(max(steps))


def _wait_loaded(client: ViewerClient, rrd: Path, step: int) -> None:
    """Poll the viewer until nothing is loading and its ``step`` timeline reaches ``step``.

    The viewer's ``loading`` list empties once the file's index is in, which can be before the
    timeline has grown to the end of the run; the file's own last step is the test.
    """
    deadline = time.monotonic() + LOAD_TIMEOUT_S
    while True:
        state = client.get_state()
        ends = [
            t.end
            for r in state.recordings
            if r.store_id == state.active_recording
            for t in r.timelines
            if t.name == TIMELINE and t.end is not None
        ]
        if not state.loading and ends and ends[0] >= step:
            return
        if time.monotonic() > deadline:
            still = ", ".join(s.status for s in state.loading)
            raise RenderError(
                f"the rerun viewer did not finish loading {rrd} within {LOAD_TIMEOUT_S:.0f} s: "
                f"timeline '{TIMELINE}' at {ends[0] if ends else 'nothing'} of {step}"
                + (f", still {still}" if still else "")
            )
        time.sleep(0.5)


def _settled_screenshot(client: ViewerClient) -> tuple[bytes, int]:
    """Screenshots until ``SETTLED_FRAMES`` in a row are identical; that picture, shots taken."""
    deadline = time.monotonic() + SETTLE_TIMEOUT_S
    last, same, shots = b"", 0, 0
    while same < SETTLED_FRAMES:
        if time.monotonic() > deadline:
            raise RenderError(
                f"the viewer's picture was still changing after {SETTLE_TIMEOUT_S:.0f} s "
                f"({shots} screenshots): data still arriving, or an animation"
            )
        time.sleep(SETTLE_INTERVAL_S)
        picture = client.take_screenshot()
        shots += 1
        same = same + 1 if picture == last else 1
        last = picture
    return last, shots


def _cursor(state: ViewerState) -> int | None:
    """The time cursor of the active recording on the ``step`` timeline, if it is there."""
    for recording in state.recordings:
        if recording.store_id == state.active_recording and recording.current_timeline == TIMELINE:
            return recording.current_time
    return None


def _problems(client: ViewerClient, state: ViewerState) -> list[str]:
    """The viewer's error log lines and every report of a view that could not draw something."""
    problems = [f"viewer: {e.message}" for e in client.get_logs() if e.level == "ERROR"]
    for view in state.views:
        problems += [f"view '{view.name}': {r.severity}: {r.summary}" for r in view.reports]
    return problems


def _stop(viewer: subprocess.Popen[bytes]) -> None:
    """Stop the viewer this module started: terminate, then kill if it does not exit."""
    if viewer.poll() is not None:
        return
    viewer.terminate()
    with contextlib.suppress(subprocess.TimeoutExpired):
        viewer.wait(timeout=STOP_TIMEOUT_S)
    if viewer.poll() is None:
        viewer.kill()
        viewer.wait(timeout=STOP_TIMEOUT_S)


def _tail(path: Path, lines: int = 5) -> str:
    """The last lines of the viewer's log, for an error message."""
    text = path.read_text(errors="replace").strip() if path.exists() else ""
    return " | ".join(text.splitlines()[-lines:]) or "(it printed nothing)"


def _size(text: str) -> tuple[int, int]:
    """Parse ``WIDTHxHEIGHT``."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"size {text!r}: expected WIDTHxHEIGHT, e.g. 1600x900"
        ) from exc
    return width, height


def main(argv: list[str] | None = None) -> int:
    """``python -m swarmrt.runtime.telemetry.screenshot RUN.rrd OUT.png``; 0 when every view
    drew without complaint, 1 when the PNG was written but the viewer reported problems, 2 when
    nothing could be rendered."""
    parser = argparse.ArgumentParser(
        prog="python -m swarmrt.runtime.telemetry.screenshot",
        description="Render a run.rrd to a PNG with Rerun's headless viewer: fully loaded, "
        "time cursor on the last step, no notifications.",
    )
    parser.add_argument("rrd", type=Path, help="the run.rrd of a run")
    parser.add_argument("png", type=Path, help="the PNG to write")
    parser.add_argument("--size", type=_size, default=DEFAULT_SIZE, help="WIDTHxHEIGHT points")
    parser.add_argument("--renderer", help="graphics backend for rerun: vulkan, gl, ...")
    args = parser.parse_args(argv)
    try:
        rendered = render_rrd(args.rrd, args.png, size=args.size, renderer=args.renderer)
    except (FileNotFoundError, ValueError, RenderError) as exc:
        print(f"screenshot: {exc}", file=sys.stderr)
        return 2
    print(
        f"screenshot: {rendered.png}, time cursor at step {rendered.cursor} of {rendered.step} "
        f"(settled after {rendered.shots} screenshots)"
    )
    for problem in rendered.problems:
        print(f"screenshot: {problem}", file=sys.stderr)
    return 1 if rendered.problems else 0


if __name__ == "__main__":
    sys.exit(main())
