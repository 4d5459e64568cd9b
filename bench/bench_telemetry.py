"""Benchmark the telemetry sink: cost of ``log_step`` for a 20-robot frame, save vs off.

Each step carries the full explored mask of a 160x160 map (the sink keeps it only every
``explored_every`` steps). Frames are built before timing. Two loops per mode:

* bare: nothing but ``log_step`` calls, i.e. the caller-side cost of ``log_step`` alone, plus the
  end-to-end rate of the save mode including the worker draining its queue at ``close()``;
* loaded: each step first spins ``--work-us`` microseconds of pure-Python work (holding the GIL,
  the worst case for a worker thread), as a stand-in for a simulation step; the overhead there is
  what telemetry costs a real run, GIL contention with the worker included.

Run: ``.venv/bin/python bench/bench_telemetry.py [--steps 2000] [--work-us 1000]``; the last
line is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from swarmrt.runtime.telemetry.frame import StepFrame
from swarmrt.runtime.telemetry.sink import TelemetrySink

ROBOTS = 20
MAP_CELLS = 160
RESOLUTION = 0.05


def make_frames(steps: int, seed: int = 0) -> list[StepFrame]:
    """Random-walk frames for ROBOTS robots in two swarms plus loners, explored mask growing."""
    rng = np.random.default_rng(seed)
    size = MAP_CELLS * RESOLUTION
    positions = rng.uniform(0.5, size - 0.5, (ROBOTS, 2))
    explored = np.zeros((MAP_CELLS, MAP_CELLS), dtype=bool)
    swarm_ids = np.array([0] * 8 + [1] * 8 + [-1] * (ROBOTS - 16))
    leaders = np.zeros(ROBOTS, dtype=bool)
    leaders[[0, 8]] = True
    frames = []
    for step in range(steps):
        positions = np.clip(positions + rng.normal(0, 0.02, positions.shape), 0.05, size - 0.05)
        cells = (positions / RESOLUTION).astype(int)
        explored[cells[:, 1], cells[:, 0]] = True
        frames.append(
            StepFrame(
                step=step,
                sim_time=step * 0.1,
                robot_ids=np.arange(ROBOTS),
                positions=positions,
                headings=rng.uniform(-np.pi, np.pi, ROBOTS),
                swarm_ids=swarm_ids,
                is_leader=leaders,
                alive=np.ones(ROBOTS, dtype=bool),
                explored=explored.copy(),
                scalars={
                    "exploration_rate": explored.mean(),
                    "swarm_count": 2.0,
                    "collisions": 0.0,
                    "radio_dropped": 0.0,
                    "radio_lost": 0.0,
                },
            )
        )
    return frames


def spin(seconds: float) -> None:
    """Busy-wait in pure Python (holds the GIL, like a simulation step written in Python)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def time_mode(mode: str, frames: list[StepFrame], out_dir: Path, work_s: float = 0.0) -> dict:
    """Time a loop of (work, log_step) over all frames, then close(); rates and counters."""
    sink = TelemetrySink(mode, out_dir=out_dir, queue_size=len(frames) + 16)
    occupied = np.zeros((MAP_CELLS, MAP_CELLS), dtype=bool)
    sink.log_map(occupied, ~occupied, RESOLUTION)
    start = time.perf_counter()
    for frame in frames:
        if work_s:
            spin(work_s)
        sink.log_step(frame)
    logged = time.perf_counter() - start
    stats = sink.close()
    total = time.perf_counter() - start
    rrd = out_dir / "run.rrd"
    return {
        "log_step_per_s": len(frames) / logged,
        "end_to_end_per_s": len(frames) / total,
        "rrd_bytes": rrd.stat().st_size if rrd.exists() else 0,
        **stats,
    }


def main() -> None:
    """Run the benchmark and print the figures, then one JSON line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument(
        "--work-us",
        type=float,
        default=1000.0,
        help="simulated work per step in the loaded loop (microseconds)",
    )
    args = parser.parse_args()
    frames = make_frames(args.steps)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for loop, work_s in (("bare", 0.0), ("loaded", args.work_us * 1e-6)):
            for mode in ("off", "save"):
                results[f"{loop}_{mode}"] = time_mode(mode, frames, Path(tmp) / loop / mode, work_s)
    print(
        f"{ROBOTS} robots, {MAP_CELLS}x{MAP_CELLS} explored mask, {args.steps} steps, "
        f"{os.cpu_count()} CPUs, loaded loop = {args.work_us:.0f} us of work per step"
    )
    for name, r in results.items():
        print(
            f"  {name:11s}: {r['log_step_per_s']:12,.0f} steps/s   "
            f"end-to-end {r['end_to_end_per_s']:10,.0f} steps/s   "
            f"logged {r['frames_logged']}  dropped {r['frames_dropped']}  "
            f".rrd {r['rrd_bytes'] / 1e6:.2f} MB"
        )
    summary = {}
    for loop in ("bare", "loaded"):
        off = results[f"{loop}_off"]["log_step_per_s"]
        save = results[f"{loop}_save"]["log_step_per_s"]
        summary[f"{loop}_overhead_pct"] = round(100.0 * (off / save - 1.0), 1)
        summary[f"{loop}_overhead_us_per_step"] = round(1e6 * (1 / save - 1 / off), 2)
        print(
            f"  {loop} save vs off: overhead {summary[f'{loop}_overhead_pct']:.1f} % "
            f"({summary[f'{loop}_overhead_us_per_step']:.1f} us per step)"
        )
    print(
        json.dumps(
            {
                "bench": "telemetry",
                "robots": ROBOTS,
                "map_cells": MAP_CELLS,
                "steps": args.steps,
                "work_us": args.work_us,
                **summary,
                **{
                    f"{name}_{k}": (round(v, 1) if isinstance(v, float) else v)
                    for name, r in results.items()
                    for k, v in r.items()
                },
            }
        )
    )


if __name__ == "__main__":
    main()
