"""Telemetry sink: log a swarm run to Rerun without slowing the run down.

One :class:`TelemetrySink` serves both the in-process runner and the ``swarmrt telemetry``
process. The caller hands it a static map once (:meth:`TelemetrySink.log_map`), one
:class:`StepFrame` per simulation step (:meth:`TelemetrySink.log_step`) and discrete events
(:meth:`TelemetrySink.log_event`). Nothing touches Rerun on the caller's thread: items go into a
bounded queue, and a background worker turns them into Rerun log calls on an explicit
``rr.RecordingStream``. While the queue is full the newest frame is held aside (the one it
replaces is dropped and counted) and logged as soon as the worker has caught up, so a recording
always ends with the run's last step even when a fast run outpaces the worker; a dead viewer is
detected, logged once and counted, and never blocks the caller.

What the recording holds is :mod:`swarmrt.runtime.telemetry.writer`'s (documented in
``docs/telemetry.md``); the viewer process is :mod:`swarmrt.runtime.telemetry.viewer`'s. This
package is the only part of the project that imports ``rerun``.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from swarmrt.runtime.telemetry.frame import StepFrame
from swarmrt.runtime.telemetry.viewer import Viewer, url_address
from swarmrt.runtime.telemetry.writer import (
    MAP_FREE,
    MAP_OBSTACLE,
    RerunWriter,
    map_classes,
    telemetry_blueprint,
)

log = logging.getLogger(__name__)

MODES = ("save", "spawn", "connect", "web", "off")
LIVE_MODES = ("spawn", "connect", "web")
STAT_KEYS = (
    "frames_logged",
    "frames_dropped",
    "frames_decimated",
    "events_logged",
    "events_dropped",
    "errors",
)
RRD_NAME = "run.rrd"
PROBE_INTERVAL_S = 1.0
BATCH_MAX = 64  # frames per send_columns batch in the worker
BATCH_WAIT_S = 0.05  # how long the worker lets a batch fill (live views lag by about this)
FLUSH_TIMEOUT_S = 2.0


class TelemetrySink:
    """Non-blocking Rerun sink for one run.

    Args:
        mode: ``save`` (write ``out_dir/run.rrd``), ``spawn`` (start a native viewer),
            ``connect`` (stream to a viewer at ``url``), ``web`` (serve the web viewer and a gRPC
            server on ``bind``, print the URL) or ``off`` (no Rerun at all; only counts).
        out_dir: Directory of ``run.rrd``; required for ``save``, optional extra copy otherwise.
        url: Viewer URL for ``connect``, e.g. ``rerun+http://127.0.0.1:9876/proxy``.
        application_id: Rerun application id.
        recording_id: Rerun recording id (share it to merge several processes into one run).
        decimation: Log only steps with ``step % decimation == 0``.
        queue_size: Bound of the queue between the caller and the worker.
        web_port: HTTP port of the web viewer (``web``); a free port when None.
        bind: Address the viewer / servers started by this sink listen on.
        explored_every: Log the explored mask at most every this many steps.
        trail_length: Number of past positions per robot in ``world/trails``.
        close_timeout: Seconds ``close()`` waits for the worker before giving up on it.
    """

    def __init__(
        self,
        mode: str = "save",
        *,
        out_dir: Path | None = None,
        url: str | None = None,
        application_id: str = "swarmrt",
        recording_id: str | None = None,
        decimation: int = 1,
        queue_size: int = 1024,
        web_port: int | None = None,
        bind: str = "127.0.0.1",
        explored_every: int = 10,
        trail_length: int = 30,
        close_timeout: float = 5.0,
    ) -> None:
        _check_args(mode, out_dir, url, decimation, queue_size, explored_every, trail_length)
        self.mode = mode
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.decimation = decimation
        self.explored_every = explored_every
        self.close_timeout = close_timeout
        self._application_id = application_id
        self._recording_id = recording_id
        self._trail_length = trail_length
        self._stats = dict.fromkeys(STAT_KEYS, 0)
        self._lock = threading.Lock()
        self._last_explored: int | None = None
        self._latest: StepFrame | None = None  # newest frame, held while the queue is full
        self._error_logged = False
        self._closed = mode == "off"
        self._live = False  # a gRPC sink is attached and its viewer answers
        self._live_failed = False  # a gRPC sink is attached but its viewer is gone
        self._abort = threading.Event()
        self._queue: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=queue_size)
        self._viewer = Viewer(mode, url, bind, web_port) if mode in LIVE_MODES else None
        self.url = self._viewer.url if self._viewer is not None else None
        self.viewer_url = self._viewer.web_url if self._viewer is not None else None
        if self.viewer_url is not None:
            print(f"swarmrt telemetry: open {self.viewer_url}", file=sys.stderr, flush=True)
        self._thread: threading.Thread | None = None
        if mode != "off":
            self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
            self._thread.start()

    # ---- caller side -------------------------------------------------------------------------

    def log_map(self, occupied: np.ndarray, explorable: np.ndarray, resolution: float) -> None:
        """Queue the static map: cell (r, c) covers x in [c*res, (c+1)*res), y in [r*res, ...)."""
        classes = map_classes(occupied, explorable)  # validates on the caller's thread
        if resolution <= 0:
            raise ValueError(f"log_map: resolution must be > 0 metres per cell, got {resolution}")
        if self.mode != "off" and not self._put(
            ("map", (classes == MAP_OBSTACLE, classes == MAP_FREE, float(resolution)))
        ):
            self._error("the map was dropped: the telemetry queue is full")

    def log_step(self, frame: StepFrame) -> bool:
        """Queue one step without blocking; False when it was not queued.

        A frame that finds the queue full (or a frame already held) is held as the newest one,
        replacing the frame held before, which is dropped and counted; the worker logs the held
        frame when it has emptied the queue, so the last frame of a run is always logged. After
        ``close()`` frames are dropped. Steps with ``step % decimation != 0`` are skipped
        (counted as decimated, returns True).
        """
        if frame.step % self.decimation != 0:
            self._count("frames_decimated")
            return True
        if self.mode == "off":
            self._count("frames_logged")
            return True
        keep = frame.explored is not None and (
            self._last_explored is None or frame.step - self._last_explored >= self.explored_every
        )
        snapshot = frame.snapshot(keep_explored=keep)
        with self._lock:
            if self._closed:
                self._stats["frames_dropped"] += 1
                return False
            if self._latest is None and self._put(("step", snapshot)):
                if keep:
                    self._last_explored = frame.step
                return True
            if self._latest is not None:
                self._stats["frames_dropped"] += 1
            self._latest = snapshot
        return False

    def log_event(self, step: int, kind: str, text: str, sim_time: float | None = None) -> None:
        """Queue an event (branch, merge, fault, failover, ...); never decimated, never blocks."""
        if self.mode == "off":
            self._count("events_logged")
        elif not self._put(("event", (int(step), str(kind), str(text), sim_time))):
            self._count("events_dropped")

    def close(self) -> dict:
        """Flush, stop the worker and return the counters; returns within ``close_timeout`` s.

        Keys: ``frames_logged``, ``frames_dropped``, ``frames_decimated``, ``events_logged``,
        ``events_dropped`` and ``errors`` (see ``docs/telemetry.md``).
        """
        if self._thread is not None and not self._closed:
            self._closed = True
            deadline = time.monotonic() + self.close_timeout
            with contextlib.suppress(queue.Full):
                self._queue.put(("stop", None), timeout=self.close_timeout / 2)
            self._thread.join(timeout=max(0.0, deadline - time.monotonic()))
            if self._thread.is_alive():
                self._abort.set()
                self._error(
                    f"the telemetry worker did not finish within {self.close_timeout} s; "
                    "pending items were discarded"
                )
        self._closed = True
        return self.stats

    @property
    def stats(self) -> dict:
        """A copy of the counters so far."""
        with self._lock:
            return dict(self._stats)

    def __enter__(self) -> TelemetrySink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _put(self, item: tuple[str, Any]) -> bool:
        if self._closed:
            return False
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            return False
        return True

    def _count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._stats[key] += n

    def _error(self, message: str) -> None:
        """Count an error; log the first one (and only the first) as a warning."""
        self._count("errors")
        if not self._error_logged:
            self._error_logged = True
            log.warning("telemetry (%s): %s; further errors are only counted", self.mode, message)

    # ---- worker side -------------------------------------------------------------------------

    def _run(self) -> None:
        """Worker thread: open the recording, drain the queue in batches, then flush."""
        rec = self._open()
        writer = RerunWriter(rec, self._trail_length) if rec is not None else None
        next_probe = time.monotonic() + PROBE_INTERVAL_S
        stop = False
        while not stop and not self._abort.is_set():
            items = self._next_items()
            stop = bool(items) and items[-1][0] == "stop"
            if self._live and time.monotonic() >= next_probe:
                next_probe = time.monotonic() + PROBE_INTERVAL_S
                if not self._probe() and self.out_dir is None:
                    writer = None
            self._handle(writer, items[:-1] if stop else items)
        self._handle(writer, self._take_latest())  # held by a log_step racing close()
        self._finish(rec)

    def _take_latest(self) -> list[tuple[str, Any]]:
        """The held newest frame as a queue item (none when nothing is held); releases it."""
        with self._lock:
            latest, self._latest = self._latest, None
        return [("step", latest)] if latest is not None else []

    def _next_items(self) -> list[tuple[str, Any]]:
        """Wait up to 0.2 s for an item, then take what else is queued (at most BATCH_MAX), and
        the held newest frame once the queue is empty (frames stay in step order: while a frame
        is held, ``log_step`` queues none).

        After the first item the worker naps BATCH_WAIT_S so that a fast caller fills a batch:
        fewer, larger batches hold the GIL less often (the caller's ``log_step`` gets cheaper).
        """
        try:
            items = [self._queue.get(timeout=0.2)]
        except queue.Empty:
            return self._take_latest()
        if items[0][0] != "stop" and self._queue.qsize() < BATCH_MAX:
            time.sleep(BATCH_WAIT_S)
        while len(items) < BATCH_MAX and items[-1][0] != "stop":
            try:
                items.append(self._queue.get_nowait())
            except queue.Empty:
                return [*items, *self._take_latest()]  # caught up: the held frame is next
        if items[-1][0] == "stop":
            return [*items[:-1], *self._take_latest(), items[-1]]
        return items

    def _open(self) -> rr.RecordingStream | None:
        """Create the recording and its sinks; None if there is nowhere to log."""
        sinks: list[Any] = []
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.out_dir / RRD_NAME)))
        if self._viewer is not None:
            problem = self._viewer.wait_ready(self._abort)
            if problem is None:
                sinks.append(rr.GrpcSink(self._viewer.url))
                self._live = True
            else:
                self._error(problem)
        if not sinks:
            return None
        rec = rr.RecordingStream(self._application_id, recording_id=self._recording_id)
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        try:
            rec.set_sinks(*sinks, default_blueprint=telemetry_blueprint())
        except Exception as exc:  # rerun raises plain RuntimeError / ValueError / OSError here
            self._error(f"cannot open the Rerun sinks {sinks}: {exc}")
            return None
        return rec

    def _probe(self) -> bool:
        """Check that the live viewer still answers; on its death count and log it once."""
        assert self._viewer is not None
        if self._viewer.alive():
            return True
        self._live, self._live_failed = False, True
        self._error(
            f"the Rerun viewer at {self._viewer.url} stopped answering; live logging stopped"
        )
        return False

    def _handle(self, writer: RerunWriter | None, items: list[tuple[str, Any]]) -> None:
        """Write maps, then the frames as one batch, then events; count logged items or errors."""
        if writer is None:
            self._count("errors", len(items))
            return
        frames = [payload for kind, payload in items if kind == "step"]
        for kind, payload in items:
            if kind == "map":
                self._attempt("the map", writer.write_map, *payload)
        if frames and self._attempt(f"{len(frames)} frames", writer.write_steps, frames):
            self._count("frames_logged", len(frames))
        for kind, payload in items:
            if kind == "event" and self._attempt("an event", writer.write_event, *payload):
                self._count("events_logged")

    def _attempt(self, what: str, write: Any, *args: Any) -> bool:
        """Call ``write(*args)``; a failure is counted and logged once, never raised."""
        try:
            write(*args)
        except Exception as exc:  # a bad item or a broken sink must not kill the worker
            self._error(f"could not log {what}: {exc}")
            return False
        return True

    def _finish(self, rec: rr.RecordingStream | None) -> None:
        """Flush and disconnect the recording; stop the web server this sink started.

        A gRPC sink whose viewer is gone makes rerun's disconnect wait ~5 s for a last connection
        attempt; that wait is left to a daemon thread so that ``close()`` stays prompt.
        """
        if rec is not None:
            if not self._live_failed and not self._abort.is_set():
                try:
                    rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
                except RuntimeError as exc:
                    self._live_failed = True
                    self._error(f"flush failed: {exc}")
            if self._live_failed:
                threading.Thread(
                    target=rec.disconnect, name="telemetry-disconnect", daemon=True
                ).start()
            else:
                rec.disconnect()
        if self._viewer is not None:
            self._viewer.stop()


def _check_args(
    mode: str,
    out_dir: Path | None,
    url: str | None,
    decimation: int,
    queue_size: int,
    explored_every: int,
    trail_length: int,
) -> None:
    """Validate TelemetrySink arguments, saying what to pass instead."""
    if mode not in MODES:
        raise ValueError(f"telemetry mode {mode!r} is unknown: use one of {', '.join(MODES)}")
    if mode == "save" and out_dir is None:
        raise ValueError("telemetry mode 'save' needs out_dir (where run.rrd is written)")
    if mode == "connect":
        if url is None:
            raise ValueError(
                "telemetry mode 'connect' needs url, e.g. rerun+http://127.0.0.1:9876/proxy"
            )
        url_address(url)
    for name, value in (
        ("decimation", decimation),
        ("queue_size", queue_size),
        ("explored_every", explored_every),
        ("trail_length", trail_length),
    ):
        if value < 1:
            raise ValueError(f"telemetry {name} must be >= 1, got {value}")


def check_sink(mode: str, url: str | None, decimation: int) -> None:
    """Raise ValueError, as :func:`open_sink` would, for arguments it refuses (before a run
    touches its outputs)."""
    _check_args(mode, Path("."), url or None, decimation, queue_size=1, explored_every=1,
                trail_length=1)


def open_sink(mode: str, out_dir: Path, url: str | None, recording_id: str,
              decimation: int) -> TelemetrySink:
    """A telemetry sink for ``mode`` (save / spawn / connect / web / off)."""
    return TelemetrySink(mode, out_dir=out_dir if mode == "save" else None, url=url or None,
                         recording_id=recording_id, decimation=decimation)
