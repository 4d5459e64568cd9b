"""Run one episode in this process (mode fast or inproc), with telemetry and progress, and
write its outputs."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from swarmrt.runtime.config import ConfigError, RunConfig
from swarmrt.runtime.episode.outputs import write_run
from swarmrt.runtime.episode.record import EpisodeRecord
from swarmrt.runtime.interrupt import Interrupted, stop_signals
from swarmrt.runtime.progress import Progress
from swarmrt.sim.maps import GridMap, resolve_env
from swarmrt.sim.world import World


class TelemetryObserver:
    """Feeds a :class:`swarmrt.runtime.telemetry.sink.TelemetrySink` from a runner, step by step."""

    def __init__(self, sink, grid: GridMap, dt: float) -> None:
        self.sink = sink
        self.grid = grid
        self.dt = dt
        self.logged_events = 0
        sink.log_map(grid.occupied, grid.explorable, grid.resolution)

    def __call__(self, t: int, world: World, rec: EpisodeRecord, links: dict) -> None:
        from swarmrt.runtime.telemetry.frame import StepFrame

        self._events(rec)
        if t % self.sink.decimation:
            return
        swarm_ids = rec.swarm_ids[-1] if rec.swarm_ids else np.full(world.n_robots, -1)
        leaders = rec.leaders[-1] if rec.leaders else np.zeros(world.n_robots, bool)
        scalars = {
            "exploration_rate": rec.explored[-1] / rec.n_explorable,
            "swarm_count": float(len(set(swarm_ids.tolist()) - {-1})),
            "collisions": float(world.collisions[0].sum()),
        }
        if "radio" in links:  # an unimpaired fast run counts no messages: no counters of none
            scalars["radio_dropped"] = float(links["radio"]["dropped"])
            scalars["radio_lost"] = float(links["radio"]["lost"])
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


def progress_observer(progress: Progress, cfg: RunConfig):
    """An ``on_step`` observer that shows the run's progress: step, R, swarms, and the
    config's impairment rules still to act (the live faults of a run in one process). Its
    clock starts at the first step, after the runner's set-up (numba may compile then)."""
    rules = [r.get("to_step") for r in cfg.impairment]

    def observe(t: int, world: World, rec: EpisodeRecord, links: dict) -> None:
        if t == 1:
            progress.begin()
        swarms = set(rec.swarm_ids[-1].tolist()) - {-1} if rec.swarm_ids else set()
        progress.update_to(t, R=f"{rec.explored[-1] / rec.n_explorable:.1%}",
                           swarms=len(swarms),
                           faults=sum(end is None or end > t for end in rules))

    return observe


class StopAtStepBoundary:
    """What a stop signal does to a run in one process: stop at the next step boundary (the
    record is whole there). Before the first step, or at a second signal, it stops at once;
    while the outputs are being written, one signal waits for them, a second stops at once.
    :meth:`defer` is the handler given to :func:`~swarmrt.runtime.interrupt.stop_signals`."""

    def __init__(self) -> None:
        self.stepping = False
        self.writing = False
        self.signal: int | None = None
        self.held = 0

    def defer(self, signum: int) -> bool:
        """Whether to hold ``signum`` (True) or let it stop the process at once (False)."""
        if self.writing:
            self.held += 1
        elif not self.stepping or self.signal is not None:
            return False
        if self.held > 1:
            return False
        self.signal = self.signal or signum
        return True

    def step_done(self) -> None:
        """A step boundary: raise a held signal as :class:`Interrupted` here."""
        self.stepping = True
        if self.signal is not None:
            raise Interrupted(self.signal)


def run_local(cfg: RunConfig, out_dir: Path, rerun: str | None = None,
              url: str | None = None, progress: Progress | None = None) -> dict[str, Any]:
    """Run ``cfg`` in mode fast or inproc in this process, stream telemetry, show the
    progress (if given a ``progress``), write the outputs; returns result.json.

    An earlier run's outputs in ``out_dir`` are removed first and config.json is written
    before the first step. Ctrl-C, SIGTERM or SIGHUP stop the run at the next step boundary
    (:class:`StopAtStepBoundary`): the outputs of the steps done are written (result.json with
    ``"partial": true``, coverage.csv, events.csv, final_map.png), the telemetry is closed,
    and :class:`~swarmrt.runtime.interrupt.Interrupted` is raised (the command exits 128 +
    the signal)."""
    from swarmrt.runtime.telemetry.sink import open_sink

    grid = resolve_env(cfg.run.env)
    rerun, url = rerun or cfg.telemetry.rerun, url or cfg.telemetry.url
    _prepare(cfg, out_dir, rerun, url)
    stop = StopAtStepBoundary()
    runner = None
    started = time.perf_counter()
    interrupted: KeyboardInterrupt | None = None
    with stop_signals(stop.defer):
        sink = open_sink(rerun, out_dir, url, f"{cfg.run.method}-{cfg.run.env}-{cfg.run.seed}",
                         cfg.telemetry.decimation)
        try:
            observers = [TelemetryObserver(sink, grid, cfg.robot.dt)]
            if progress is not None:
                observers.append(progress_observer(progress, cfg))
            runner = _runner(cfg, grid, observers, stop)
            rec = _whole_record(runner.run(cfg.run.steps), cfg.run.mode)
        except KeyboardInterrupt as err:
            interrupted = err
        finally:
            stop.writing = True  # a signal from here on waits for the outputs
            telemetry = sink.close()
            if progress is not None:
                progress.close()
        if interrupted is not None:
            signum = getattr(interrupted, "signum", None) or stop.signal or 2
            if runner is None:
                raise Interrupted(signum, "before the first step: no result (config.json "
                                          f"in {out_dir}/)") from None
            rec = _partial_record(runner, cfg.run.mode)
        rec.extra.update(wall_seconds=round(time.perf_counter() - started, 3),
                         telemetry=telemetry, partial=interrupted is not None,
                         replay="config.json", reproducible=True)  # one process: no timing
        result = write_run(out_dir, grid, runner.world.explored_mask(0), rec, cfg.to_dict())
    if interrupted is not None:
        raise Interrupted(signum, f"partial result ({result['steps']} of {cfg.run.steps} "
                                  f"steps) in {out_dir}/") from None
    if stop.signal is not None:  # it came as the complete result was being written
        raise Interrupted(stop.signal, f"after the last step: complete result in {out_dir}/")
    return result


def _prepare(cfg: RunConfig, out_dir: Path, rerun: str, url: str | None) -> None:
    """Refuse a bad mode or telemetry sink before any output goes; then remove an earlier
    run's outputs (never to be taken for this one's) and write config.json."""
    from swarmrt.runtime.episode.outputs import clear_outputs
    from swarmrt.runtime.files import write_atomic
    from swarmrt.runtime.telemetry.sink import check_sink

    if cfg.run.mode not in ("fast", "inproc"):
        raise ConfigError(f"run_local runs mode fast or inproc, not {cfg.run.mode!r}")
    check_sink(rerun, url, cfg.telemetry.decimation)
    out_dir.mkdir(parents=True, exist_ok=True)
    clear_outputs(out_dir)
    write_atomic(out_dir / "config.json", json.dumps(cfg.to_dict(), indent=2) + "\n")


def _runner(cfg: RunConfig, grid: GridMap, observers: list, stop: StopAtStepBoundary):
    """The runner of ``cfg``'s mode, calling every observer and then ``stop`` each step."""
    def observer(t: int, world: World, rec: EpisodeRecord, links: dict) -> None:
        for observe in observers:
            observe(t, world, rec, links)
        stop.step_done()

    if cfg.run.mode == "fast":
        from swarmrt.runtime.episode.baselines import batched_runner

        return batched_runner(cfg, grid, [cfg.run.seed], on_step=observer)
    from swarmrt.runtime.episode.inproc import InprocRunner

    return InprocRunner(cfg, grid, on_step=observer)


def _whole_record(result, mode: str) -> EpisodeRecord:
    """The record a finished runner returns (the fast runner's batch holds one episode)."""
    return result[0] if mode == "fast" else result


def _partial_record(runner, mode: str) -> EpisodeRecord:
    """The record of an interrupted runner: its steps so far (cut to the last whole step,
    should the stop have come mid-step), with the totals its ``run`` would have added."""
    if mode == "fast":
        rec = runner.finish()[0]
    else:
        rec = runner.record
        rec.collisions = int(runner.world.collisions[0].sum())
        rec.extra["links"] = runner.links.as_dict()
    lists = [rec.explored, rec.positions, rec.swarm_ids, rec.leaders]
    whole = min(len(x) for x in lists if x) if any(lists) else 0
    for x in lists:
        del x[whole:]
    return rec
