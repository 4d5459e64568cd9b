"""``swarmrt telemetry``: the bridge from the bus's telemetry keys to Rerun.

The sim publishes a ``frame`` per step on ``telemetry/frame`` (robots, swarms, explored
cells since the last frame, scalars) and an ``event`` on ``telemetry/event``; this process
rebuilds :class:`swarmrt.runtime.telemetry.frame.StepFrame` from them and feeds the same sink the
in-process modes use. It exits when the sim's final clock arrives or the sim is gone.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from swarmrt.runtime.bus import codec, fields
from swarmrt.runtime.episode.record import EpisodeRecord
from swarmrt.runtime.files import write_atomic
from swarmrt.sim.world import World

log = logging.getLogger("swarmrt")


def frame_message(t: int, dt: float, world: World, rec: EpisodeRecord, links: dict,
                  new_cells: list[int]) -> bytes:
    """The telemetry frame of step t (``new_cells``: cells explored since the last frame)."""
    swarm_ids = rec.swarm_ids[-1]
    radio = links.get("radio", {})
    scalars = {"exploration_rate": rec.explored[-1] / rec.n_explorable,
               "swarm_count": float(len(set(swarm_ids.tolist()) - {-1})),
               "collisions": float(world.collisions[0].sum()),
               "radio_lost": float(radio.get("lost", 0))}
    return codec.encode("frame", step=t, sim_time=t * dt,
                        positions=world.pos[0].ravel().tolist(),
                        headings=world.heading[0].tolist(), swarm_ids=swarm_ids.tolist(),
                        leaders=rec.leaders[-1].tolist(), alive=world.alive[0].tolist(),
                        explored=new_cells[: fields.MAX_ARRAY], scalars=scalars)


def event_message(event: dict[str, Any]) -> bytes:
    """The telemetry message of one event."""
    return codec.encode("event", step=event["step"], kind=event["kind"],
                        swarm=event["swarm"], detail=event["detail"])


class Bridge:
    """Decodes telemetry messages and logs them to a sink (on the node's receive path)."""

    def __init__(self, sink, grid, rejections: codec.Rejections, dt: float) -> None:
        self.sink = sink
        self.grid = grid
        self.dt = dt  # an event's sim_time: the event log shows it, as in modes fast and inproc
        self.rejections = rejections
        self.mask = np.zeros(grid.rows * grid.cols, dtype=bool)
        sink.log_map(grid.occupied, grid.explorable, grid.resolution)

    def on_frame(self, key: str, payload: bytes) -> None:
        """Log one frame; a malformed one is a counted rejection (logged once, never raised,
        and it changes nothing: its explored cells are not kept)."""
        from swarmrt.runtime.telemetry.frame import StepFrame

        msg = self.rejections.decode("telemetry", key, payload, "frame")
        if msg is None:
            return
        scalars = {}
        for name, value in msg["scalars"].items():
            # the schema's free map carries any JSON-like value: only a number is a scalar
            if isinstance(value, bool) or not isinstance(value, int | float):
                self.rejections.record("telemetry", fields.Rejected(
                    "schema", f"frame.scalars.{name}: expected a number, got "
                              f"{type(value).__name__}"), key)
                return
            scalars[name] = float(value)
        n = len(msg["headings"])
        cells = np.asarray(msg["explored"], dtype=np.int64)
        mask, explored = self.mask, None
        if len(cells):
            mask = mask.copy()
            mask[cells[cells < mask.size]] = True
            explored = mask.reshape(self.grid.rows, self.grid.cols)
        try:
            frame = StepFrame(step=msg["step"], sim_time=msg["sim_time"],
                              robot_ids=np.arange(n),
                              positions=np.asarray(msg["positions"]).reshape(n, 2),
                              headings=msg["headings"], swarm_ids=msg["swarm_ids"],
                              is_leader=msg["leaders"], alive=msg["alive"], explored=explored,
                              scalars=scalars)
        except ValueError as err:
            self.rejections.record("telemetry", fields.Rejected("schema", str(err)), key)
            return
        self.mask = mask
        self.sink.log_step(frame)

    def on_event(self, key: str, payload: bytes) -> None:
        msg = self.rejections.decode("telemetry", key, payload, "event")
        if msg is not None:
            self.sink.log_event(msg["step"], msg["kind"], msg["detail"],
                                sim_time=msg["step"] * self.dt)


def run_telemetry(endpoint: str, run_id: str, config: Path, out_dir: Path, mode: str | None,
                  url: str | None) -> int:
    """The telemetry process's main: bridge until the final clock. ``mode`` and ``url``
    default to the run config's ``[telemetry]``; mode ``off`` still joins the run (the sim
    may wait for this role) and logs nothing."""
    from swarmrt.runtime.bus.node import Node
    from swarmrt.runtime.roles.base import load_run_config
    from swarmrt.runtime.telemetry.sink import open_sink
    from swarmrt.sim.maps import resolve_env

    cfg = load_run_config(config)
    mode, url = mode or cfg.telemetry.rerun, url or cfg.telemetry.url or None
    grid = resolve_env(cfg.run.env)
    node = Node("telemetry", run_id, cfg, body=endpoint)
    try:
        sink = open_sink(mode, out_dir, url, run_id, cfg.telemetry.decimation)
    except BaseException:
        node.bus.close()
        raise
    token = None
    try:
        bridge = Bridge(sink, grid, node.rejections, cfg.robot.dt)
        node.on(node.keys.telemetry("frame"), bridge.on_frame)
        node.on(node.keys.telemetry("event"), bridge.on_event)
        node.answer_probes()
        token = node.bus.declare_alive(node.keys.alive("telemetry"))
        while not node.wait(lambda: final_heard(node), 1.0):
            pass
    finally:
        if token is not None:
            token.close()
        node.bus.close()
        stats = sink.close()
    log.info("telemetry done: %s", stats)
    _write_stats(out_dir, stats)
    rejected = node.rejections.as_dict()
    if rejected:  # the lockstep does not wait for this role, so its counts are not in result.json
        log.warning("telemetry rejected messages: %s", rejected)
    return 0


TELEMETRY_STATS = "telemetry.json"
"""What the telemetry process leaves in the output directory at its end: the sink's counts
(frames logged and dropped, errors), which the launcher puts into result.json's telemetry."""


def _write_stats(out_dir: Path, stats: dict[str, Any]) -> None:
    try:
        write_atomic(out_dir / TELEMETRY_STATS, json.dumps(stats, indent=2) + "\n")
    except OSError as err:  # the counts are also in this role's log
        log.error("cannot write %s: %s", out_dir / TELEMETRY_STATS, err)


def final_heard(node) -> bool:
    """Whether the sim is gone or its newest clock is the final one. The bridge needs no clock
    but the newest (clocks are accepted only in order, so the final clock is the newest one
    heard, and a repeated copy is checked against the newest): older ones are dropped here, so
    the node's mailbox holds one clock however long the run is, and this check is O(1)."""
    last = node.mail.last_clock
    if last is None:
        return node.sim_gone
    node.mail.forget_before(last)
    clock = node.mail.get(node.keys.clock(), last)
    return node.sim_gone or (clock is not None and bool(clock["final"]))
