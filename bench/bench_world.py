"""Benchmark the world alone: batched kinematics, collisions, sensing and coverage.

Random motion commands (drive / rotate / idle with random amounts, every robot ranging to
robot 0 and robot 0 to robot 1, as when following a leader) are drawn from the counter RNG
before timing, so the loop measures :meth:`swarmrt.sim.world.World.step` and nothing else. Two cases
on Environment B: 1 world x 20 robots (target >= 15,000 steps/s on one core) and 64 worlds x
20 robots. Then a split of one World.step into the compiled ``kernels.step_worlds`` call and
the Python around it (allocating the Observation, reshaping, validating the commands).

The process pins itself to one CPU when the OS allows it (``os.sched_setaffinity``) and says
so; numba kernels are warmed up (compiled or loaded from cache) before anything is timed.

Run: ``.venv/bin/python bench/bench_world.py [--steps 20000] [--batch-steps 1000]``; the last
line is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from swarmrt.sim import kernels, rng
from swarmrt.sim.maps import builtin_map
from swarmrt.sim.world import DRIVE, IDLE, ROTATE, World

ROBOTS = 20
BATCH = 64
TARGET = 15_000  # steps/s for 1 world x 20 robots on one core
REPEATS = 3
COMMAND_SEED = 2024


def pin_one_cpu() -> int | None:
    """Pin this process to one CPU it may use; return it, or None when the OS has no affinity."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def commands(world: World, n_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random commands (T, W, N): 60 % drive, 30 % rotate, 10 % idle, amounts up to the limits."""
    shape = (n_steps, world.n_worlds, world.n_robots)
    t = np.arange(n_steps)[:, None, None]
    w = np.arange(world.n_worlds)[None, :, None]
    i = np.arange(world.n_robots)[None, None, :]
    entity = w * world.n_robots + i
    u = rng.uniform(COMMAND_SEED, entity, t, rng.Stream.RANDOM_WALK, 0)
    amount = 2.0 * rng.uniform(COMMAND_SEED, entity, t, rng.Stream.RANDOM_WALK, 1) - 1.0
    kind = np.select([u < 0.6, u < 0.9], [DRIVE, ROTATE], IDLE).astype(np.int64)
    value = np.where(kind == DRIVE, amount * world.robot.max_drive, amount * world.robot.max_turn)
    target = np.zeros(shape, dtype=np.int64)
    target[..., 0] = 1
    return kind, value, target


def rate(n_worlds: int, n_steps: int, seconds: float) -> dict[str, float]:
    return {"worlds": n_worlds, "robots": ROBOTS, "steps": n_steps,
            "steps_per_s": n_steps / seconds, "robot_steps_per_s": n_steps * n_worlds * ROBOTS
            / seconds}


def time_steps(n_worlds: int, n_steps: int) -> dict[str, float]:
    """Best of REPEATS runs of ``n_steps`` World.step calls from the same start."""
    grid = builtin_map("B")
    best = np.inf
    for _ in range(REPEATS):
        world = World(grid, ROBOTS, np.arange(n_worlds))
        kind, value, target = commands(world, n_steps)
        start = time.perf_counter()
        for t in range(n_steps):
            world.step(kind[t], value[t], target[t])
        best = min(best, time.perf_counter() - start)
    return rate(n_worlds, n_steps, best)


def split(n_steps: int) -> dict[str, float]:
    """Microseconds per step of World.step vs its kernel call alone (1 world x 20 robots)."""
    grid = builtin_map("B")
    a = World(grid, ROBOTS, [0])
    b = World(grid, ROBOTS, [0])
    kind, value, target = commands(a, n_steps)
    start = time.perf_counter()
    for t in range(n_steps):
        a.step(kind[t], value[t], target[t])
    whole = time.perf_counter() - start
    obs = b.last_obs  # preallocated outputs, reused: no Python work but the call itself
    kinds = kind.copy()
    start = time.perf_counter()
    for t in range(n_steps):
        kernels.step_worlds(b.seeds, t, b.pos, b.heading, b.alive, kinds[t], value[t], target[t],
                            b.collisions, b.explored, b._explored_count, b._blocked, b._occupied,
                            b._explorable, b._params, obs.collided, obs.odom_value, obs.ir,
                            obs.uwb_range, obs.uwb_bearing, obs.uwb_rel_heading)
    kernel = time.perf_counter() - start
    if not np.array_equal(a.pos, b.pos):
        raise AssertionError("the kernel-only loop diverged from World.step")
    # The same call on zero worlds: what numba's dispatcher costs to unbox the arguments.
    no = slice(0, 0)
    start = time.perf_counter()
    for t in range(n_steps):
        kernels.step_worlds(b.seeds[no], t, b.pos[no], b.heading[no], b.alive[no], kinds[t][no],
                            value[t][no], target[t][no], b.collisions[no], b.explored[no],
                            b._explored_count[no], b._blocked, b._occupied, b._explorable,
                            b._params, obs.collided[no], obs.odom_value[no], obs.ir[no],
                            obs.uwb_range[no], obs.uwb_bearing[no], obs.uwb_rel_heading[no])
    dispatch = time.perf_counter() - start
    step_us, kernel_us, dispatch_us = (x / n_steps * 1e6 for x in (whole, kernel, dispatch))
    return {"step_us": step_us, "kernel_us": kernel_us, "dispatch_us": dispatch_us,
            "compute_us": kernel_us - dispatch_us, "python_us": step_us - kernel_us,
            "kernel_share": kernel_us / step_us}


def main() -> None:
    """Run the benchmark and print the figures, then one JSON line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="steps of the 1-world case")
    parser.add_argument("--batch-steps", type=int, default=1_000,
                        help=f"steps of the {BATCH}-world case")
    args = parser.parse_args()

    cpu = pin_one_cpu()
    print(f"pinned to CPU {cpu}" if cpu is not None else "not pinned (no sched_setaffinity)")
    warm = World(builtin_map("B"), ROBOTS, [0, 1])
    for t, cmd in enumerate(zip(*commands(warm, 50), strict=True)):
        warm.step(*cmd)
        if t == 0:
            print("numba kernels ready")

    single = time_steps(1, args.steps)
    batch = time_steps(BATCH, args.batch_steps)
    parts = split(args.steps)
    meets = single["steps_per_s"] >= TARGET
    for name, r in (("single", single), ("batch", batch)):
        print(f"{name}: {r['worlds']} world(s) x {ROBOTS} robots on Environment B: "
              f"{r['steps_per_s']:,.0f} steps/s, {r['robot_steps_per_s']:,.0f} robot-steps/s "
              f"(best of {REPEATS} x {r['steps']} steps)")
    print(f"target {TARGET:,} steps/s for 1 x {ROBOTS}: {'met' if meets else 'NOT met'}")
    print(f"one World.step (1 x {ROBOTS}): {parts['step_us']:.1f} us = kernels.step_worlds "
          f"{parts['kernel_us']:.1f} us ({parts['kernel_share']:.0%}: compiled work "
          f"{parts['compute_us']:.1f} + numba dispatch {parts['dispatch_us']:.1f}) + Python in "
          f"World.step {parts['python_us']:.1f} us")
    print(json.dumps({"bench": "world", "env": "B", "cpu": cpu, "single": single,
                      "batch": batch, "split": parts, "target_steps_per_s": TARGET,
                      "meets_target": meets}))


if __name__ == "__main__":
    main()
