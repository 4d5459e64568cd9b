"""What a recording holds and how it is written: entity paths, colours, the viewer layout
(:func:`telemetry_blueprint`), :class:`RerunWriter`, which turns frames, maps and events into
Rerun log calls, and :func:`read_rrd`, which reads a recording back.

Every entity path, timeline and colour is documented in ``docs/telemetry.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from swarmrt.runtime.telemetry.frame import StepFrame

ROBOT_RADIUS_M = 0.04
LEADER_STAR_RADIUS_M = 0.11
HEADING_LENGTH_M = 0.1
STAR_POINTS = 5
RATE_SCALAR = "exploration_rate"  # has its own plot
SWARM_COUNT_SCALAR = "swarm_count"  # has its own plot; every other scalar is a "counter"

# Swarm colours (tab10 without its grey, so that grey keeps meaning "alone").
SWARM_PALETTE = np.array(
    [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (188, 189, 34),
        (23, 190, 207),
    ],
    dtype=np.uint8,
)
ALONE_COLOUR = np.array((150, 150, 150), dtype=np.uint8)
DEAD_COLOUR = np.array((20, 20, 20), dtype=np.uint8)
LEADER_COLOUR = (255, 200, 0)
EVENT_LEVELS = {
    "branch": "INFO",
    "merge": "INFO",
    "failover": "WARN",
    "fault": "WARN",
    "error": "ERROR",
}

# Map image classes (world/map) and explored overlay classes (world/explored).
MAP_UNREACHABLE, MAP_OBSTACLE, MAP_FREE = 0, 1, 2
MAP_CLASSES = [
    (MAP_UNREACHABLE, "unreachable", (110, 110, 110, 255)),
    (MAP_OBSTACLE, "obstacle", (25, 25, 25, 255)),
    (MAP_FREE, "explorable", (245, 245, 240, 255)),
]
EXPLORED_CLASSES = [(0, "unexplored", (0, 0, 0, 0)), (1, "explored", (120, 200, 255, 120))]

# Draw order in the 2-D view: larger is drawn on top.
DRAW_MAP, DRAW_EXPLORED, DRAW_TRAILS, DRAW_STARS, DRAW_ROBOTS, DRAW_HEADINGS = (
    -20.0,
    -10.0,
    10.0,
    20.0,
    30.0,
    40.0,
)


def swarm_colours(swarm_ids: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """Stable RGB colour per robot: palette by swarm id, grey when alone, black when dead."""
    swarm_ids = np.asarray(swarm_ids, dtype=np.int64)
    colours = SWARM_PALETTE[np.mod(swarm_ids, len(SWARM_PALETTE))]
    colours[swarm_ids < 0] = ALONE_COLOUR
    if alive is not None:
        colours[~np.asarray(alive, dtype=bool)] = DEAD_COLOUR
    return colours


def star_outline(radius: float, points: int = STAR_POINTS) -> np.ndarray:
    """Closed star polygon (2*points+1 vertices) centred on the origin, used to mark leaders."""
    angles = np.pi / 2 + np.arange(2 * points + 1) * np.pi / points
    radii = np.where(np.arange(2 * points + 1) % 2 == 0, radius, 0.45 * radius)
    return np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1).astype(np.float32)


LEADER_STAR = star_outline(LEADER_STAR_RADIUS_M)


def map_classes(occupied: np.ndarray, explorable: np.ndarray) -> np.ndarray:
    """Class image of the static map: obstacle, explorable free cell, or unreachable free cell."""
    occupied = np.asarray(occupied, dtype=bool)
    explorable = np.asarray(explorable, dtype=bool)
    if occupied.shape != explorable.shape or occupied.ndim != 2:
        raise ValueError(
            f"log_map: occupied {occupied.shape} and explorable {explorable.shape} must be "
            "(rows, cols) masks of the same shape"
        )
    classes = np.full(occupied.shape, MAP_UNREACHABLE, dtype=np.uint8)
    classes[explorable] = MAP_FREE
    classes[occupied] = MAP_OBSTACLE
    return classes


def telemetry_blueprint() -> rrb.Blueprint:
    """Default viewer layout: the 2-D world with the event log under it on the left; on the
    right, stacked: exploration rate, swarm count, the other counters, the swarm membership.

    Each time series shows the whole run (the viewer's own default for a sequence timeline longer
    than 2000 steps is the cursor +-1000 steps, which hides the start of a 2222-step episode), and
    the swarm count has its own plot: beside the cumulative collisions (thousands) it would be a
    flat line at the bottom. The legend sits top left, where rising curves leave room. The event
    log is under the world because its lines are long and the map leaves room below it; it shows
    ``sim_time``, not ``step``: the viewer sizes a timeline column to its header and clips the
    rest, so under "step" every step from 100 on reads ``#1...``.
    """
    whole_run = rrb.TimeAxis(
        view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
        )
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="world", name="world (metres, y down)"),
                rrb.TextLogView(
                    origin="events",
                    name="events",
                    columns=rrb.TextLogColumns(
                        timeline_columns=[
                            rrb.encodings.TimelineColumn("step", visible=False),
                            rrb.encodings.TimelineColumn("sim_time"),
                        ],
                        text_log_columns=["loglevel", "body"],
                    ),
                ),
                row_shares=[4, 1],
            ),
            rrb.Vertical(
                *(rrb.TimeSeriesView(
                    origin="scalars",
                    contents=f"scalars/{scalar}",
                    name=name,
                    axis_x=whole_run,
                    plot_legend=rrb.PlotLegend(visible=False),
                ) for scalar, name in ((RATE_SCALAR, "exploration rate"),
                                      (SWARM_COUNT_SCALAR, "swarm count"))),
                rrb.TimeSeriesView(
                    origin="scalars",
                    contents=[
                        "+ scalars/**",
                        f"- scalars/{RATE_SCALAR}",
                        f"- scalars/{SWARM_COUNT_SCALAR}",
                    ],
                    name="counters",
                    axis_x=whole_run,
                    plot_legend=rrb.PlotLegend(rrb.Corner2D.LeftTop),
                ),
                rrb.TextDocumentView(origin="swarms", name="swarms"),
                row_shares=[2, 1.5, 2, 2.5],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="step", state="collapsed", play_state="following"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def _membership_markdown(frame: StepFrame) -> str:
    """Markdown of the swarm membership that holds from ``frame.step`` on (it is re-logged only
    when it changes): a heading with the counts, then leader and members per swarm, then loners.
    """
    swarms = sorted(set(frame.swarm_ids.tolist()) - {-1})
    alone = frame.robot_ids[frame.swarm_ids < 0].tolist()
    lines = [
        f"**{len(swarms)} swarm{'' if len(swarms) == 1 else 's'} since step {frame.step}**, "
        f"{len(alone)} robot{'' if len(alone) == 1 else 's'} alone",
        "",
        "| swarm | leader | members |",
        "|---|---|---|",
    ]
    for swarm in swarms:
        in_swarm = frame.swarm_ids == swarm
        leaders = frame.robot_ids[in_swarm & frame.is_leader].tolist()
        members = frame.robot_ids[in_swarm].tolist()
        lines.append(
            f"| {swarm} | {', '.join(map(str, leaders)) or '-'} | {', '.join(map(str, members))} |"
        )
    if alone:
        lines.append(f"| alone | - | {', '.join(map(str, alone))} |")
    return "\n".join(lines)


class RerunWriter:
    """Turns maps, frames and events into log calls on one ``rr.RecordingStream``.

    Runs on the sink's worker thread only. Frames arrive in batches (whatever was queued) and
    each entity gets one ``send_columns`` call per batch, which is what keeps the worker fast.
    Keeps the per-robot trail history and the last swarm membership, so that ``swarms`` is only
    re-logged when it changes.
    """

    def __init__(self, rec: rr.RecordingStream, trail_length: int) -> None:
        self.rec = rec
        self.trail_length = trail_length
        self._trail_ids = np.zeros(0, dtype=np.int64)
        self._trail_buf = np.zeros((0, trail_length, 2), dtype=np.float32)
        self._membership: tuple[bytes, bytes, bytes] | None = None
        self._write_styles()

    def _write_styles(self) -> None:
        """Log the per-entity constants (radii, draw order) once, statically, to keep .rrd small."""
        static = [
            ("world/robots", rr.Points2D.from_fields(radii=ROBOT_RADIUS_M, draw_order=DRAW_ROBOTS)),
            ("world/headings", rr.Arrows2D.from_fields(radii=0.008, draw_order=DRAW_HEADINGS)),
            (
                "world/leaders",
                rr.LineStrips2D.from_fields(
                    radii=0.012, colors=LEADER_COLOUR, show_labels=False, draw_order=DRAW_STARS
                ),
            ),
            ("world/trails", rr.LineStrips2D.from_fields(radii=0.01, draw_order=DRAW_TRAILS)),
            ("world/explored", rr.SegmentationImage.from_fields(draw_order=DRAW_EXPLORED)),
        ]
        for entity, style in static:
            self.rec.log(entity, style, static=True)

    def write_map(self, occupied: np.ndarray, explorable: np.ndarray, resolution: float) -> None:
        """Log the static map image and the cell-to-metre scale of the map and explored layers."""
        scale = rr.Transform3D(scale=[resolution, resolution, 1.0])
        self.rec.log("world/map", scale, static=True)
        self.rec.log("world/explored", scale, static=True)
        self.rec.log("world/map", rr.AnnotationContext(MAP_CLASSES), static=True)
        self.rec.log("world/explored", rr.AnnotationContext(EXPLORED_CLASSES), static=True)
        self.rec.log(
            "world/map",
            rr.SegmentationImage(map_classes(occupied, explorable), draw_order=DRAW_MAP),
            static=True,
        )

    def write_steps(self, frames: list[StepFrame]) -> None:
        """Log consecutive frames: robots, headings, leaders, trails, scalars, explored, swarms."""
        if not frames:
            return
        times = [
            rr.TimeColumn("step", sequence=[f.step for f in frames]),
            rr.TimeColumn("sim_time", duration=[f.sim_time for f in frames]),
        ]
        counts = [len(f.robot_ids) for f in frames]
        colours = np.concatenate([swarm_colours(f.swarm_ids, f.alive) for f in frames])
        positions = np.concatenate([f.positions for f in frames])
        self._send_robots(frames, times, counts, positions, colours)
        self._send_leaders(frames, times)
        self._send_trails(frames, times, counts, colours)
        self._send_scalars(frames)
        for frame in frames:
            self._write_explored(frame)
            self._write_membership(frame)

    def write_event(self, step: int, kind: str, text: str, sim_time: float | None) -> None:
        """Log one event as a ``TextLog`` under ``events/<kind>``: ``[<kind>] <text>``."""
        self._set_time(step, sim_time)
        level = EVENT_LEVELS.get(kind, "INFO")
        entity = f"events/{rr.escape_entity_path_part(kind)}"
        self.rec.log(entity, rr.TextLog(f"[{kind}] {text}", level=level))

    def _set_time(self, step: int, sim_time: float | None) -> None:
        self.rec.reset_time()
        self.rec.set_time("step", sequence=step)
        if sim_time is not None:
            self.rec.set_time("sim_time", duration=sim_time)

    def _send_robots(
        self,
        frames: list[StepFrame],
        times: list[rr.TimeColumn],
        counts: list[int],
        positions: np.ndarray,
        colours: np.ndarray,
    ) -> None:
        labels = [
            str(i) if ok else f"{i} (dead)"
            for f in frames
            for i, ok in zip(f.robot_ids.tolist(), f.alive.tolist(), strict=True)
        ]
        extras = rr.AnyValues.columns(
            robot_id=np.concatenate([f.robot_ids for f in frames]).astype(np.int32),
            swarm_id=np.concatenate([f.swarm_ids for f in frames]).astype(np.int32),
            leader=np.concatenate([f.is_leader for f in frames]),
            alive=np.concatenate([f.alive for f in frames]),
        )
        points = rr.Points2D.columns(positions=positions, colors=colours, labels=labels)
        self.rec.send_columns(
            "world/robots",
            indexes=times,
            columns=[*points.partition(counts), *extras.partition(counts)],
        )
        headings = np.concatenate([f.headings for f in frames])
        tips = HEADING_LENGTH_M * np.stack([np.cos(headings), np.sin(headings)], axis=1)
        arrows = rr.Arrows2D.columns(origins=positions, vectors=tips, colors=colours)
        self.rec.send_columns("world/headings", indexes=times, columns=arrows.partition(counts))

    def _send_leaders(self, frames: list[StepFrame], times: list[rr.TimeColumn]) -> None:
        leaders = [f.is_leader & f.alive for f in frames]
        centres = np.concatenate([f.positions[m] for f, m in zip(frames, leaders, strict=True)])
        labels = [
            f"leader of {s}"
            for f, m in zip(frames, leaders, strict=True)
            for s in f.swarm_ids[m].tolist()
        ]
        columns = rr.LineStrips2D.columns(
            strips=centres[:, None, :] + LEADER_STAR[None], labels=labels
        )
        self.rec.send_columns(
            "world/leaders",
            indexes=times,
            columns=columns.partition([int(m.sum()) for m in leaders]),
        )

    def _send_trails(
        self,
        frames: list[StepFrame],
        times: list[rr.TimeColumn],
        counts: list[int],
        colours: np.ndarray,
    ) -> None:
        strips = np.concatenate([self._advance_trails(f) for f in frames])
        columns = rr.LineStrips2D.columns(strips=strips, colors=colours)
        self.rec.send_columns("world/trails", indexes=times, columns=columns.partition(counts))

    def _advance_trails(self, frame: StepFrame) -> np.ndarray:
        """Append this frame's positions to the (N, trail_length, 2) trail buffer and return it.

        A robot seen for the first time starts with its position repeated, so every strip has
        the same length (rerun's fast path for equal-length strips).
        """
        if not np.array_equal(frame.robot_ids, self._trail_ids):
            known = dict(zip(self._trail_ids.tolist(), self._trail_buf, strict=True))
            self._trail_buf = np.stack(
                [
                    known.get(rid, np.repeat(pos[None], self.trail_length, axis=0))
                    for rid, pos in zip(frame.robot_ids.tolist(), frame.positions, strict=True)
                ]
            ).reshape(-1, self.trail_length, 2)
            self._trail_ids = frame.robot_ids.copy()
        self._trail_buf = np.concatenate(
            [self._trail_buf[:, 1:], frame.positions[:, None, :]], axis=1
        )
        return self._trail_buf

    def _send_scalars(self, frames: list[StepFrame]) -> None:
        names = dict.fromkeys(name for f in frames for name in f.scalars)
        for name in names:
            having = [f for f in frames if name in f.scalars]
            self.rec.send_columns(
                f"scalars/{rr.escape_entity_path_part(name)}",
                indexes=[
                    rr.TimeColumn("step", sequence=[f.step for f in having]),
                    rr.TimeColumn("sim_time", duration=[f.sim_time for f in having]),
                ],
                columns=rr.Scalars.columns(scalars=[float(f.scalars[name]) for f in having]),
            )

    def _write_explored(self, frame: StepFrame) -> None:
        if frame.explored is not None:
            self._set_time(frame.step, frame.sim_time)
            self.rec.log("world/explored", rr.SegmentationImage(frame.explored.astype(np.uint8)))

    def _write_membership(self, frame: StepFrame) -> None:
        key = (frame.robot_ids.tobytes(), frame.swarm_ids.tobytes(), frame.is_leader.tobytes())
        if key == self._membership:
            return
        self._membership = key
        self._set_time(frame.step, frame.sim_time)
        self.rec.log(
            "swarms", rr.TextDocument(_membership_markdown(frame), media_type=rr.MediaType.MARKDOWN)
        )


def read_rrd(path: Path, *, blueprint: bool = False) -> dict[str, pa.Table]:
    """Read an .rrd back with rerun's own reader (``rerun.chunk.RrdReader``), for tests.

    Returns entity path (``/world/robots``, ...) -> a table of all its rows in file order; static
    rows have a null ``step``. Columns are named as rerun stores them: ``step``, ``sim_time``,
    ``Points2D:positions``, ``Scalars:scalars``, ``TextLog:text``, ``swarm_id``, ...
    With ``blueprint=True`` it reads the layout sent with the recording instead (``/view/<id>``
    with ``ViewBlueprint:display_name``, ``/view/<id>/ViewContents``, ``/view/<id>/TimeAxis``, ...).
    """
    reader = RrdReader(path)
    store = None
    if blueprint:
        stores = reader.blueprints()
        if not stores:
            raise ValueError(f"{path} holds no blueprint (the sink sends one with every recording)")
        store = stores[0]
    batches: dict[str, list[pa.Table]] = {}
    for chunk in reader.stream(store=store):
        batches.setdefault(chunk.entity_path, []).append(
            pa.Table.from_batches([chunk.to_record_batch()])
        )
    return {
        entity: pa.concat_tables(tables, promote_options="default")
        for entity, tables in batches.items()
    }
