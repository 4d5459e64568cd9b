"""Tests of the Rerun telemetry (runtime/telemetry/: frame, writer, viewer, sink) and of rendering
a recording to a PNG (runtime/telemetry/screenshot.py).

Every test keeps Rerun's analytics off (a private XDG config with `rerun analytics disable`) and
every server a test starts listens on 127.0.0.1 only.
"""

from __future__ import annotations

import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pytest
from conftest import require_vulkan
from PIL import Image

from swarmrt.runtime.telemetry import screenshot, viewer, writer
from swarmrt.runtime.telemetry import sink as sink_module
from swarmrt.runtime.telemetry.frame import StepFrame
from swarmrt.runtime.telemetry.sink import TelemetrySink
from swarmrt.runtime.telemetry.writer import read_rrd

RERUN_CLI = Path(sys.executable).with_name("rerun")
STEPS = 50
BRANCH_STEP = 20
ROWS, COLS, RES = 40, 60, 0.05
HANG = 60.0
"""Seconds a wait for something that must happen gives up after: only a guard against a hang
(a wait returns as soon as it happens, however loaded the machine)."""
CALL_S = 0.01
"""What a ``log_step`` call may take, in the median of a run's calls: a loaded machine
preempts a few calls, and a call that waited for the writer or a viewer takes that wait."""

DOCUMENTED_PATHS = {
    "/world/map",
    "/world/explored",
    "/world/robots",
    "/world/headings",
    "/world/leaders",
    "/world/trails",
    "/swarms",
    "/events/branch",
    "/scalars/exploration_rate",
    "/scalars/swarm_count",
    "/scalars/collisions",
    "/scalars/radio_dropped",
    "/scalars/radio_lost",
}


@pytest.fixture(scope="session", autouse=True)
def _no_rerun_analytics(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Point Rerun's config/data dirs at a temp dir and disable its analytics there."""
    home = tmp_path_factory.mktemp("rerun-home")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CONFIG_HOME", str(home / "config"))
        mp.setenv("XDG_DATA_HOME", str(home / "data"))
        subprocess.run(
            [str(RERUN_CLI), "analytics", "disable"], check=True, capture_output=True, timeout=30
        )
        yield


def synthetic_map() -> tuple[np.ndarray, np.ndarray]:
    """A walled 40x60 room with one inner wall; explorable = free cells."""
    occupied = np.zeros((ROWS, COLS), dtype=bool)
    occupied[[0, -1], :] = True
    occupied[:, [0, -1]] = True
    occupied[5:30, 30] = True
    return occupied, ~occupied


def synthetic_frame(step: int, explorable: np.ndarray) -> StepFrame:
    """Three robots; one swarm until BRANCH_STEP, then robot 2 leads its own swarm 1."""
    t = step * 0.1
    positions = np.array(
        [[0.3 + 0.02 * step, 0.5], [0.3 + 0.02 * step, 0.8], [0.5, 0.5 + 0.02 * step]]
    )
    branched = step >= BRANCH_STEP
    explored = np.zeros((ROWS, COLS), dtype=bool)
    explored[:, : 2 + step] = True
    explored &= explorable
    return StepFrame(
        step=step,
        sim_time=t,
        robot_ids=np.array([0, 1, 2]),
        positions=positions,
        headings=np.array([0.0, 0.0, np.pi / 2]),
        swarm_ids=np.array([0, 0, 1 if branched else 0]),
        is_leader=np.array([True, False, branched]),
        alive=np.ones(3, dtype=bool),
        explored=explored,
        scalars={
            "exploration_rate": explored.sum() / explorable.sum(),
            "swarm_count": 2.0 if branched else 1.0,
            "collisions": 0.0,
            "radio_dropped": float(step // 10),
            "radio_lost": 0.0,
        },
    )


def run_synthetic(sink: TelemetrySink) -> dict:
    """Log the synthetic run (map, STEPS frames, one branch event) and close the sink."""
    occupied, explorable = synthetic_map()
    sink.log_map(occupied, explorable, RES)
    for step in range(STEPS):
        sink.log_step(synthetic_frame(step, explorable))
        if step == BRANCH_STEP:
            sink.log_event(step, "branch", "swarm 0 branched: robot 2 leads swarm 1", step * 0.1)
    return sink.close()


def temporal(table: pa.Table, column: str) -> pa.Table:
    """Rows of ``table`` that have a step and a non-null ``column``, sorted by step."""
    mask = table["step"].is_valid().to_numpy(zero_copy_only=False)
    mask &= table[column].is_valid().to_numpy(zero_copy_only=False)
    rows = table.filter(mask)
    return rows.take(np.argsort(rows["step"].to_numpy()))


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("save")
    stats = run_synthetic(TelemetrySink("save", out_dir=out))
    return out / "run.rrd", stats


def test_save_writes_documented_entities(saved_run: tuple[Path, dict]) -> None:
    rrd, stats = saved_run
    tables = read_rrd(rrd)
    assert set(tables) >= DOCUMENTED_PATHS, DOCUMENTED_PATHS - set(tables)
    assert stats == {
        "frames_logged": STEPS,
        "frames_dropped": 0,
        "frames_decimated": 0,
        "events_logged": 1,
        "events_dropped": 0,
        "errors": 0,
    }


def test_save_one_robot_row_per_step(saved_run: tuple[Path, dict]) -> None:
    robots = temporal(read_rrd(saved_run[0])["/world/robots"], "Points2D:positions")
    assert robots["step"].to_pylist() == list(range(STEPS))
    last = robots.slice(STEPS - 1).to_pylist()[0]
    assert np.allclose(
        last["Points2D:positions"], synthetic_frame(STEPS - 1, synthetic_map()[1]).positions
    )
    assert last["swarm_id"] == [0, 0, 1]
    assert last["leader"] == [True, False, True]


def test_save_colours_by_swarm(saved_run: tuple[Path, dict]) -> None:
    robots = temporal(read_rrd(saved_run[0])["/world/robots"], "Points2D:colors")
    before, after = robots.slice(0).to_pylist()[0], robots.slice(STEPS - 1).to_pylist()[0]
    assert len(set(before["Points2D:colors"])) == 1  # one swarm, one colour
    assert before["Points2D:colors"][0] == after["Points2D:colors"][0]  # stable palette
    assert after["Points2D:colors"][2] != after["Points2D:colors"][0]  # swarm 1 differs


def test_save_exploration_rate_rises(saved_run: tuple[Path, dict]) -> None:
    rate = temporal(read_rrd(saved_run[0])["/scalars/exploration_rate"], "Scalars:scalars")
    values = [v[0] for v in rate["Scalars:scalars"].to_pylist()]
    assert len(values) == STEPS
    assert np.all(np.diff(values) > 0)
    assert 0 < values[0] < values[-1] <= 1


def test_save_explored_mask_is_decimated(saved_run: tuple[Path, dict]) -> None:
    explored = temporal(read_rrd(saved_run[0])["/world/explored"], "SegmentationImage:buffer")
    assert explored["step"].to_pylist() == list(range(0, STEPS, 10))


def test_save_branch_event_and_membership(saved_run: tuple[Path, dict]) -> None:
    tables = read_rrd(saved_run[0])
    events = temporal(tables["/events/branch"], "TextLog:text").to_pylist()
    assert [(e["step"], e["TextLog:level"]) for e in events] == [(BRANCH_STEP, ["INFO"])]
    assert events[0]["TextLog:text"] == ["[branch] swarm 0 branched: robot 2 leads swarm 1"]
    swarms = temporal(tables["/swarms"], "TextDocument:text")
    assert swarms["step"].to_pylist() == [0, BRANCH_STEP]  # re-logged only on change
    before, after = (row["TextDocument:text"][0] for row in swarms.to_pylist())
    assert before.startswith("**1 swarm since step 0**, 0 robots alone\n\n| swarm |")
    assert after.startswith(f"**2 swarms since step {BRANCH_STEP}**, 0 robots alone")
    assert "| 0 | 0 | 0, 1 |" in after and "| 1 | 2 | 2 |" in after
    assert swarms["TextDocument:media_type"].to_pylist()[-1] == ["text/markdown"]


# What a view of each class draws, by the column it reads.
DRAWN_COLUMN = {
    "2D": "Points2D:positions",
    "TimeSeries": "Scalars:scalars",
    "TextDocument": "TextDocument:text",
    "TextLog": "TextLog:text",
}


def blueprint_panels(rrd: Path) -> dict[str, dict]:
    """Every view of the blueprint saved in ``rrd``, by name: class, origin, contents queries,
    and whether it has a time-axis view range."""
    tables = read_rrd(rrd, blueprint=True)
    panels = {}
    for path, table in tables.items():
        if "ViewBlueprint:display_name" not in table.column_names:
            continue
        row = table.select([c for c in table.column_names if c.startswith("ViewBlueprint:")])
        row = row.to_pylist()[-1]
        axis = tables.get(f"{path}/TimeAxis")
        panels[row["ViewBlueprint:display_name"][0]] = {
            "class": row["ViewBlueprint:class_identifier"][0],
            "origin": row["ViewBlueprint:space_origin"][0],
            "queries": tables[f"{path}/ViewContents"]["ViewContents:query"].to_pylist()[-1],
            "time_axis": axis is not None and axis["TimeAxis:view_range"].null_count == 0,
        }
    return panels


def shown_entities(panel: dict, entities: set[str]) -> set[str]:
    """The entities a view's contents select, for the rules our blueprint uses: ``+ path``,
    ``- path`` and ``path/**`` (a path and all below it), ``$origin`` substituted."""

    def matches(rule: str, entity: str) -> bool:
        path = "/" + rule.replace("$origin", panel["origin"]).strip("/")
        if path.endswith("/**"):
            return entity == path[:-3] or entity.startswith(path[:-2])
        return entity == path

    rules = [(q[0] != "-", q.lstrip("+- ")) for q in panel["queries"]]
    return {
        e
        for e in entities
        if any(keep and matches(r, e) for keep, r in rules)
        and not any(not keep and matches(r, e) for keep, r in rules)
    }


def panels_without_data(rrd: Path) -> dict[str, set[str]]:
    """Views of the blueprint in ``rrd`` that have nothing to draw over time: name -> the
    entities they select (none of which has a temporal row of the column the view draws)."""
    tables = read_rrd(rrd)
    empty = {}
    for name, panel in blueprint_panels(rrd).items():
        shown = shown_entities(panel, set(tables))
        column = DRAWN_COLUMN[panel["class"]]
        if not any(
            column in tables[e].column_names and len(temporal(tables[e], column)) for e in shown
        ):
            empty[name] = shown
    return empty


def test_every_panel_of_the_blueprint_has_data(saved_run: tuple[Path, dict]) -> None:
    rrd = saved_run[0]
    panels = blueprint_panels(rrd)
    assert set(panels) == {"world (metres, y down)", "events", "exploration rate",
                           "swarm count", "counters", "swarms"}
    assert panels_without_data(rrd) == {}
    entities = set(read_rrd(rrd))
    assert shown_entities(panels["exploration rate"], entities) == {"/scalars/exploration_rate"}
    assert shown_entities(panels["swarm count"], entities) == {"/scalars/swarm_count"}
    assert shown_entities(panels["counters"], entities) == {
        "/scalars/collisions", "/scalars/radio_dropped", "/scalars/radio_lost"}
    assert shown_entities(panels["swarms"], entities) == {"/swarms"}
    assert shown_entities(panels["events"], entities) == {"/events/branch"}
    # Every plot shows the whole run, not the viewer's default of cursor +-1000 steps.
    assert all(p["time_axis"] for p in panels.values() if p["class"] == "TimeSeries")


def test_a_panel_with_nothing_to_draw_is_found(tmp_path: Path) -> None:
    sink = TelemetrySink("save", out_dir=tmp_path)
    explorable = synthetic_map()[1]
    frame = synthetic_frame(0, explorable)
    frame.scalars = {"exploration_rate": 0.1}  # no swarm count, no counters
    sink.log_step(frame)
    sink.close()
    assert set(panels_without_data(tmp_path / "run.rrd")) == {"swarm count", "counters", "events"}


def test_save_rrd_verify_passes(saved_run: tuple[Path, dict]) -> None:
    result = subprocess.run(
        [str(RERUN_CLI), "rrd", "verify", str(saved_run[0])],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("k", [2, 5])
def test_decimation_logs_every_kth_step(tmp_path: Path, k: int) -> None:
    stats = run_synthetic(TelemetrySink("save", out_dir=tmp_path, decimation=k))
    robots = temporal(read_rrd(tmp_path / "run.rrd")["/world/robots"], "Points2D:positions")
    assert robots["step"].to_pylist() == list(range(0, STEPS, k))
    assert stats["frames_logged"] == STEPS // k
    assert stats["frames_decimated"] == STEPS - STEPS // k
    assert stats["events_logged"] == 1  # events are never decimated


def timed_calls(sink: TelemetrySink, frames: list[StepFrame],
                pause: float = 0.0) -> list[tuple[bool, float]]:
    """``sink.log_step`` of each frame (``pause`` s between them): what it returned, and the
    seconds it took."""
    calls = []
    for frame in frames:
        start = time.monotonic()
        queued = sink.log_step(frame)
        calls.append((queued, time.monotonic() - start))
        time.sleep(pause)
    return calls


def test_full_queue_drops_instead_of_blocking(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    written: list[int] = []
    release = threading.Event()  # the writer is held until the caller has logged everything

    def held_write(self: writer.RerunWriter, frames: list[StepFrame]) -> None:
        release.wait()
        written.extend(f.step for f in frames)

    monkeypatch.setattr(writer.RerunWriter, "write_steps", held_write)
    sink = TelemetrySink("save", out_dir=tmp_path, queue_size=2, close_timeout=HANG)
    explorable = synthetic_map()[1]
    frames = [synthetic_frame(s, explorable) for s in range(100)]
    calls: list[tuple[bool, float]] = []
    caller = threading.Thread(target=lambda: calls.extend(timed_calls(sink, frames)),
                              daemon=True)
    caller.start()
    caller.join(HANG)  # a log_step that waited for room would wait for the held writer
    release.set()
    assert not caller.is_alive(), "log_step blocked on the full queue"
    stats = sink.close()
    queued, took = zip(*calls, strict=True)
    assert statistics.median(took) < CALL_S, f"log_step waited (up to {max(took):.3f} s)"
    assert not all(queued)
    assert stats["frames_dropped"] > 50
    assert stats["frames_logged"] + stats["frames_dropped"] == 100
    assert len(written) == stats["frames_logged"]
    assert written == sorted(written), "frames were logged out of step order"
    assert written[-1] == 99, "the last frame of the run must be logged, even under overload"


def test_a_fast_run_still_ends_on_its_last_step(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    done = threading.Event()  # the run is faster than its writer: held until the run ends
    write = writer.RerunWriter.write_steps

    def slower_write(self: writer.RerunWriter, frames: list[StepFrame]) -> None:
        done.wait(HANG)
        write(self, frames)

    monkeypatch.setattr(writer.RerunWriter, "write_steps", slower_write)
    sink = TelemetrySink("save", out_dir=tmp_path, queue_size=4, close_timeout=HANG)
    explorable = synthetic_map()[1]
    frames = [synthetic_frame(s, explorable) for s in range(STEPS)]
    for frame in frames:
        sink.log_step(frame)
    done.set()
    stats = sink.close()
    robots = temporal(read_rrd(tmp_path / "run.rrd")["/world/robots"], "Points2D:positions")
    steps = robots["step"].to_pylist()
    assert stats["frames_dropped"] > 0  # 50 frames overflow 4 slots
    assert len(steps) == stats["frames_logged"] == STEPS - stats["frames_dropped"]
    assert steps[-1] == STEPS - 1
    assert np.allclose(robots.slice(len(steps) - 1).to_pylist()[0]["Points2D:positions"],
                       frames[-1].positions)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_to_dead_viewer_does_not_hang() -> None:
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    start = time.monotonic()
    sink = TelemetrySink("connect", url=url)
    stats = run_synthetic(sink)
    # close() gives up on a worker after close_timeout: this one ended by itself, before
    assert time.monotonic() - start < sink.close_timeout
    assert stats["errors"] >= 1
    assert stats["frames_logged"] == 0


def listening(port: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp*) listening on ``port``."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.rsplit(":", 1)
            if state == "0A" and int(hex_port, 16) == port:
                found.append(address)
    return found


def wait_listening(port: int, timeout: float = HANG) -> list[str]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if addresses := listening(port):
            return addresses
        time.sleep(0.05)
    return []


LOOPBACK_HEX = "0100007F"  # 127.0.0.1 in /proc/net/tcp byte order


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_web_mode_binds_loopback_only(capsys: pytest.CaptureFixture[str]) -> None:
    sink = TelemetrySink("web", bind="127.0.0.1")
    assert sink.viewer_url is not None and sink.url is not None
    assert sink.viewer_url in capsys.readouterr().err
    web_port = int(sink.viewer_url.split(":")[2].split("/")[0])
    grpc_port = viewer.url_address(sink.url)[1]
    assert wait_listening(web_port) == [LOOPBACK_HEX]
    assert wait_listening(grpc_port) == [LOOPBACK_HEX]
    stats = run_synthetic(sink)
    assert stats["errors"] == 0 and stats["frames_logged"] == STEPS
    assert listening(web_port) == [] and listening(grpc_port) == []


def test_connect_survives_viewer_exit() -> None:
    server = TelemetrySink("web", bind="127.0.0.1")  # a real rerun server to connect to
    assert wait_listening(viewer.url_address(server.url)[1])
    sink = TelemetrySink("connect", url=server.url)
    explorable = synthetic_map()[1]
    for step in range(10):
        sink.log_step(synthetic_frame(step, explorable))
    deadline = time.monotonic() + HANG
    while sink.stats["frames_logged"] < 10 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert sink.stats == {**sink.stats, "frames_logged": 10, "errors": 0}
    server.close()  # the viewer goes away mid-run
    frames = [synthetic_frame(step, explorable) for step in range(10, 400)]
    took = [seconds for _, seconds in timed_calls(sink, frames, pause=0.005)]
    start = time.monotonic()
    stats = sink.close()
    assert statistics.median(took) < CALL_S, f"log_step waited (up to {max(took):.3f} s)"
    # close() gives up on a worker after close_timeout: this one ended by itself, before
    assert time.monotonic() - start < sink.close_timeout
    assert stats["frames_logged"] >= 10
    assert stats["errors"] >= 1
    # close() left rerun's disconnect, which waits for the gone viewer, to a daemon thread;
    # it ends by itself (rerun then logs its own ERROR about the viewer, inside this test's
    # captured output rather than in the middle of a later test's)
    for thread in threading.enumerate():
        if thread.name == "telemetry-disconnect":
            thread.join(timeout=120)
            assert not thread.is_alive()


class Tripwire:
    """Stands in for the ``rerun`` module: records every use."""

    def __init__(self) -> None:
        self.used: list[str] = []

    def __getattr__(self, name: str) -> None:
        self.used.append(name)
        raise AssertionError(f"rerun.{name} used")


def test_off_mode_counts_without_rerun(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rerun = Tripwire()
    monkeypatch.setattr(sink_module, "rr", rerun)
    monkeypatch.setattr(writer, "rr", rerun)
    sink = TelemetrySink("off", out_dir=tmp_path, decimation=5)
    stats = run_synthetic(sink)
    assert rerun.used == []
    assert stats == {
        "frames_logged": STEPS // 5,
        "frames_dropped": 0,
        "frames_decimated": STEPS - STEPS // 5,
        "events_logged": 1,
        "events_dropped": 0,
        "errors": 0,
    }
    assert os.listdir(tmp_path) == []


def test_step_frame_rejects_mismatched_shapes() -> None:
    with pytest.raises(ValueError, match=r"positions has shape \(3,\), expected \(3, 2\)"):
        StepFrame(
            step=4,
            sim_time=0.4,
            robot_ids=[0, 1, 2],
            positions=[0.0, 1.0, 2.0],
            headings=[0, 0, 0],
            swarm_ids=[0, 0, 0],
            is_leader=[1, 0, 0],
            alive=[1, 1, 1],
        )
    with pytest.raises(ValueError, match="swarm_ids has shape"):
        StepFrame(
            step=4,
            sim_time=0.4,
            robot_ids=[0, 1],
            positions=np.zeros((2, 2)),
            headings=[0, 0],
            swarm_ids=[0],
            is_leader=[1, 0],
            alive=[1, 1],
        )


def test_sink_rejects_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown: use one of save, spawn"):
        TelemetrySink("file", out_dir=tmp_path)
    with pytest.raises(ValueError, match="needs out_dir"):
        TelemetrySink("save")
    with pytest.raises(ValueError, match="expected rerun\\+http://HOST:PORT/proxy"):
        TelemetrySink("connect", url="http://127.0.0.1:9876")
    with pytest.raises(ValueError, match="decimation must be >= 1"):
        TelemetrySink("off", decimation=0)


def test_swarm_colours_are_stable_and_grey_when_alone() -> None:
    colours = writer.swarm_colours(np.array([0, 3, -1, 3, 12]), np.array([1, 1, 1, 0, 1]))
    assert (colours[0] == writer.SWARM_PALETTE[0]).all()
    assert (colours[1] == writer.SWARM_PALETTE[3]).all()
    assert (colours[2] == writer.ALONE_COLOUR).all()
    assert (colours[3] == writer.DEAD_COLOUR).all()
    assert (colours[4] == writer.SWARM_PALETTE[12 % len(writer.SWARM_PALETTE)]).all()


# ---- rendering a recording to a PNG (runtime/telemetry/screenshot.py) ------------------------

@pytest.mark.slow
def test_render_rrd_draws_the_whole_run(saved_run: tuple[Path, dict], tmp_path: Path) -> None:
    require_vulkan()
    rendered = screenshot.render_rrd(
        saved_run[0], tmp_path / "shots" / "view.png", size=(960, 540), renderer="vulkan"
    )
    assert rendered.problems == []
    assert rendered.step == rendered.cursor == STEPS - 1  # the viewer's cursor, on the last step
    assert rendered.shots >= screenshot.SETTLED_FRAMES
    image = np.asarray(Image.open(rendered.png).convert("RGB"))
    assert image.shape == (540, 960, 3)
    colours = {tuple(int(v) for v in c) for c in np.unique(image.reshape(-1, 3), axis=0)}
    for _, name, rgba in writer.MAP_CLASSES:
        if name != "unreachable":  # the synthetic map has no unreachable free cell
            assert rgba[:3] in colours, f"the map's {name} colour is not in the picture"


@pytest.mark.slow
def test_the_documented_screenshot_command_writes_the_png_and_says_where_the_cursor_is(
        saved_run: tuple[Path, dict], tmp_path: Path) -> None:
    """README / docs/telemetry.md: ``python -m swarmrt.runtime.telemetry.screenshot RUN.rrd
    OUT.png --renderer vulkan``, as a user runs it."""
    require_vulkan()
    png = tmp_path / "shot.png"
    done = subprocess.run(
        [sys.executable, "-m", "swarmrt.runtime.telemetry.screenshot", str(saved_run[0]),
         str(png), "--renderer", "vulkan"], capture_output=True, text=True, timeout=600,
        env={**os.environ, "XDG_CONFIG_HOME": str(tmp_path / "xdg-config"),
             "XDG_DATA_HOME": str(tmp_path / "xdg-data")})
    assert done.returncode == 0, done.stderr[-2000:]
    last = STEPS - 1
    assert done.stdout.startswith(f"screenshot: {png}, time cursor at step {last} of {last} "
                                  "(settled after "), done.stdout
    assert Image.open(png).size == screenshot.DEFAULT_SIZE


class FakeViewer:
    """Stands in for ``rerun.experimental.ViewerClient``: scripted states and screenshots."""

    def __init__(self, timeline_ends: list[int | None], pictures: list[bytes]) -> None:
        self.timeline_ends = timeline_ends
        self.pictures = pictures
        self.shots = 0

    def get_state(self) -> SimpleNamespace:
        end = self.timeline_ends.pop(0) if len(self.timeline_ends) > 1 else self.timeline_ends[0]
        timelines = [SimpleNamespace(name="step", end=end)] if end is not None else []
        recording = SimpleNamespace(store_id="rec", timelines=timelines)
        return SimpleNamespace(loading=[], active_recording="rec", recordings=[recording])

    def take_screenshot(self) -> bytes:
        self.shots += 1
        return self.pictures.pop(0)


def test_render_waits_for_the_timeline_to_reach_the_last_step(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(screenshot.time, "sleep", lambda s: None)
    viewer = FakeViewer(timeline_ends=[None, 100, 2046, 2222], pictures=[])
    screenshot._wait_loaded(viewer, Path("run.rrd"), 2222)
    assert viewer.timeline_ends == [2222]  # it polled past the index-only states
    monkeypatch.setattr(screenshot, "LOAD_TIMEOUT_S", 0.0)
    with pytest.raises(screenshot.RenderError, match="timeline 'step' at 2046 of 2222"):
        screenshot._wait_loaded(FakeViewer([2046], []), Path("run.rrd"), 2222)


def test_render_takes_the_picture_once_it_stops_changing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(screenshot, "SETTLE_INTERVAL_S", 0.0)
    viewer = FakeViewer([1], pictures=[b"loading", b"half", b"done", b"done", b"done", b"x"])
    assert screenshot._settled_screenshot(viewer) == (b"done", 5)
    monkeypatch.setattr(screenshot, "SETTLE_TIMEOUT_S", 0.0)
    with pytest.raises(screenshot.RenderError, match="still changing"):
        screenshot._settled_screenshot(FakeViewer([1], pictures=[b"a", b"b"]))


def test_render_rejects_what_it_cannot_render(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(FileNotFoundError, match="is not a file"):
        screenshot.render_rrd(tmp_path / "missing.rrd", tmp_path / "x.png")
    garbage = tmp_path / "garbage.rrd"
    garbage.write_bytes(b"not a recording")
    with pytest.raises(screenshot.RenderError, match="not a readable Rerun recording"):
        screenshot.render_rrd(garbage, tmp_path / "x.png")
    timeless = TelemetrySink("save", out_dir=tmp_path / "timeless")
    timeless.log_map(*synthetic_map(), RES)  # static only: no step timeline
    timeless.close()
    with pytest.raises(screenshot.RenderError, match="no data on a 'step' timeline"):
        screenshot.render_rrd(tmp_path / "timeless" / "run.rrd", tmp_path / "x.png")
    with pytest.raises(ValueError, match="too small"):
        screenshot.render_rrd(tmp_path / "timeless" / "run.rrd", tmp_path / "x.png", size=(10, 10))
    assert screenshot.main([str(garbage), str(tmp_path / "x.png")]) == 2
    assert "not a readable Rerun recording" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_a_web_viewer_whose_port_is_taken_says_so() -> None:
    """It said "no display? use mode 'web'", to a run already in mode web."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        web = viewer.Viewer("web", None, "127.0.0.1", taken.getsockname()[1])
        try:
            problem = web.wait_ready(threading.Event())
        finally:
            web.stop()
    assert problem is not None and "is the web viewer's port taken?" in problem, problem
