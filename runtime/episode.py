"""Run one episode in any mode, with telemetry, and write its outputs."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from runtime.config import ConfigError, RunConfig
from runtime.outputs import write_run
from runtime.record import EpisodeRecord
from sim.maps import GridMap, resolve_env
from sim.world import World


class TelemetryObserver:
    """Feeds a :class:`runtime.telemetry.TelemetrySink` from a runner, step by step."""

    def __init__(self, sink, grid: GridMap, dt: float) -> None:
        self.sink = sink
        self.grid = grid
        self.dt = dt
        self.logged_events = 0
        sink.log_map(grid.occupied, grid.explorable, grid.resolution)

    def __call__(self, t: int, world: World, rec: EpisodeRecord, links: dict) -> None:
        from runtime.telemetry import StepFrame

        self._events(rec)
        if t % self.sink.decimation:
            return
        swarm_ids = rec.swarm_ids[-1] if rec.swarm_ids else np.full(world.n_robots, -1)
        leaders = rec.leaders[-1] if rec.leaders else np.zeros(world.n_robots, bool)
        radio = links.get("radio", {})
        scalars = {
            "exploration_rate": rec.explored[-1] / rec.n_explorable,
            "swarm_count": float(len(set(swarm_ids.tolist()) - {-1})),
            "collisions": float(world.collisions[0].sum()),
            "radio_dropped": float(radio.get("dropped", 0)),
            "radio_lost": float(radio.get("lost", 0)),
        }
        self.sink.log_step(StepFrame(
            step=t, sim_time=t * self.dt, robot_ids=np.arange(world.n_robots),
            positions=world.pos[0], headings=world.heading[0], swarm_ids=swarm_ids,
            is_leader=leaders, alive=world.alive[0],
            explored=world.explored_mask(0) if t % self.sink.explored_every == 0 else None,
            scalars=scalars))

    def _events(self, rec: EpisodeRecord) -> None:
        for e in rec.events[self.logged_events:]:
            self.sink.log_event(e["step"], e["kind"], e["detail"], e["step"] * self.dt)
        self.logged_events = len(rec.events)


def open_sink(mode: str, out_dir: Path, url: str | None, recording_id: str, decimation: int):
    """A telemetry sink for ``mode`` (save / spawn / connect / web / off)."""
    from runtime.telemetry import TelemetrySink

    return TelemetrySink(mode, out_dir=out_dir if mode == "save" else None, url=url or None,
                         recording_id=recording_id, decimation=decimation)


def run_episode(cfg: RunConfig, out_dir: Path, rerun: str | None = None,
                url: str | None = None) -> dict[str, Any]:
    """Run ``cfg`` in its mode, stream telemetry, write the outputs; returns result.json."""
    grid = resolve_env(cfg.run.env)
    mode = cfg.run.mode
    rerun = rerun or cfg.telemetry.rerun
    if mode == "fast" and cfg.impairment:
        raise ConfigError("[run] mode = 'fast' has no radio impairment; use mode 'inproc' "
                          "(same model, roles in one process) or 'distributed'")
    out_dir.mkdir(parents=True, exist_ok=True)
    if mode == "distributed":
        from runtime.launcher import run_distributed

        return run_distributed(cfg, out_dir, rerun=rerun, url=url)
    sink = open_sink(rerun, out_dir, url or cfg.telemetry.url,
                     f"{cfg.run.method}-{cfg.run.env}-{cfg.run.seed}", cfg.telemetry.decimation)
    observer = TelemetryObserver(sink, grid, cfg.robot.dt)
    started = time.perf_counter()
    try:
        if mode == "fast":
            from runtime.fast import FastRunner

            runner = FastRunner(cfg, grid, [cfg.run.seed], on_step=observer)
            rec = runner.run(cfg.run.steps)[0]
        else:
            from runtime.inproc import InprocRunner

            runner = InprocRunner(cfg, grid, on_step=observer)
            rec = runner.run(cfg.run.steps)
    finally:
        telemetry = sink.close()
    rec.extra["wall_seconds"] = round(time.perf_counter() - started, 3)
    rec.extra["telemetry"] = telemetry
    return write_run(out_dir, grid, runner.world.explored_mask(0), rec, cfg.to_dict())
