"""Agents in one process: fast path and roles steps/s, batched robot-steps/s, where time goes.

Method B (branching/merging on) in Environment B with 20 robots per world:

- one world on the fast path (:class:`swarmrt.runtime.episode.fast.FastRunner`, as ``swarmrt
  run`` runs it) and with every role as an object over the message log
  (:class:`swarmrt.runtime.episode.inproc.InprocRunner`, ``--mode inproc``): steps/s (goal for the
  fast path: >= 5,000);
- the batched fast path with 64 and 256 worlds: robot-steps/s (goal >= 1,000,000; VMAS on this
  machine: 35 steps/s with 20 agents in 1 env, 46,500 agent-steps/s with 256 envs);
- where the time goes: the fast path's step split by level (robots / swarm agents / system
  agents / world / bookkeeping), timed around the runner's own calls, and the top entries of
  cProfile for the batched and the inproc runs.

Everything is compiled and warmed up before timing; each rate is the best of ``--repeat``
consecutive chunks of an episode (the machine may be shared). Prints human lines and one final
JSON line ``{"bench": "agents", ...}``.

Run: ``.venv/bin/python bench/bench_agents.py [--steps 3000] [--repeat 3] [--no-profile]``.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import time
from collections import defaultdict
from collections.abc import Callable

import swarmrt.runtime.episode.fast as fast_module
from swarmrt.runtime.config import RunConfig, from_dict
from swarmrt.runtime.episode.fast import FastRunner
from swarmrt.runtime.episode.inproc import InprocRunner
from swarmrt.sim.maps import GridMap, builtin_map

ROBOTS = 20
VMAS = {"steps_per_s_1x20": 35.0, "agent_steps_per_s_256x20": 46_500.0}


def config(method: str, env: str) -> RunConfig:
    return from_dict({"run": {"method": method, "env": env, "robots": ROBOTS, "seed": 0}})


def rate(run: Callable[[], None], steps: int, repeat: int) -> float:
    """Steps/s of ``run`` (``steps`` steps): the best of ``repeat`` consecutive runs."""
    best = 0.0
    for _ in range(max(repeat, 1)):
        start = time.perf_counter()
        run()
        best = max(best, steps / (time.perf_counter() - start))
    return best


class LevelTimer:
    """Accumulated seconds per level of the fast path, by wrapping the runner's calls."""

    def __init__(self) -> None:
        self.kernels = {"robot_step": "robots (kernel)",
                        "neighbour_lists": "robots (neighbour lists)",
                        "swarm_step": "swarm agents (kernel)"}
        self.seconds: dict[str, float] = defaultdict(float)
        self.saved: dict[str, Callable] = {}

    def _timed(self, name: str, fn: Callable) -> Callable:
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] += time.perf_counter() - start
        return wrapper

    def attach(self, runner: FastRunner) -> None:
        for attr, name in (("_robots", "robots"), ("_swarm_agents", "swarm agents"),
                           ("_system_agents", "system agents"), ("_snapshot", "recording"),
                           ("_on_new_plans", "plan views")):
            setattr(runner, attr, self._timed(name, getattr(runner, attr)))
        runner.world.step = self._timed("world", runner.world.step)
        for fn, name in self.kernels.items():
            self.saved[fn] = getattr(fast_module, fn)
            setattr(fast_module, fn, self._timed(name, self.saved[fn]))

    def detach(self) -> None:
        for fn, original in self.saved.items():
            setattr(fast_module, fn, original)

    def report(self, total: float) -> dict[str, float]:
        """Shares of ``total`` (kernels are parts of their level; glue = level - kernels)."""
        s = defaultdict(float, self.seconds)  # a level never called (no new plan) took 0 s
        s["robots (glue)"] = s["robots"] - s["robots (kernel)"] - s["robots (neighbour lists)"]
        s["swarm agents (glue)"] = s["swarm agents"] - s["swarm agents (kernel)"]
        levels = ("robots", "swarm agents", "system agents", "world", "recording",
                  "plan views")
        s["other"] = total - sum(s[k] for k in levels)
        return {k: round(v / total, 4) for k, v in s.items()}


def split_by_level(cfg: RunConfig, grid: GridMap, worlds: int, steps: int) -> dict[str, float]:
    runner = FastRunner(cfg, grid, list(range(worlds)), record=worlds == 1)
    timer = LevelTimer()
    timer.attach(runner)
    start = time.perf_counter()
    try:
        runner.run(steps)
    finally:
        timer.detach()
    return timer.report(time.perf_counter() - start)


def top_entries(run: Callable[[], None], n: int) -> str:
    prof = cProfile.Profile()
    prof.enable()
    run()
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(n)
    lines = out.getvalue().splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip().startswith("ncalls"))
    return "\n".join("    " + line for line in lines[start:] if line.strip())


def print_split(title: str, shares: dict[str, float]) -> None:
    print(f"  {title}:")
    order = ["robots", "robots (kernel)", "robots (neighbour lists)", "robots (glue)",
             "swarm agents", "swarm agents (kernel)", "swarm agents (glue)", "system agents",
             "world", "recording", "plan views", "other"]
    for k in order:
        indent = "      " if "(" in k else "    "
        print(f"{indent}{k:<26}{shares.get(k, 0.0):7.1%}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", default="B")
    parser.add_argument("--env", default="B")
    parser.add_argument("--steps", type=int, default=3000, help="steps of the 1-world runs")
    parser.add_argument("--inproc-steps", type=int, default=400)
    parser.add_argument("--batched-steps", type=int, default=150)
    parser.add_argument("--worlds", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--repeat", type=int, default=3,
                        help="each rate is the best of this many chunks (the machine is shared)")
    parser.add_argument("--no-profile", action="store_true")
    args = parser.parse_args()
    cfg = config(args.method, args.env)
    grid = builtin_map(args.env)

    # Warm-up: compile every kernel (numba caches to disk, but loading takes a moment too).
    FastRunner(cfg, grid, [0]).run(60)
    FastRunner(cfg, grid, [0, 1], record=False).run(30)
    InprocRunner(cfg, grid).run(30)

    print(f"Method {args.method}, Environment {args.env}, {ROBOTS} robots per world "
          "(warmed up)")
    runner = FastRunner(cfg, grid, [0])
    fast_1 = rate(lambda: runner.run(args.steps), args.steps, args.repeat)
    swarms = len(runner.systems[0].swarms)
    print(f"  fast path, 1 world:   {fast_1:9,.0f} steps/s  ({fast_1 * ROBOTS:,.0f} robot-steps/s;"
          f" goal >= 5,000 steps/s; {swarms} swarms at the end)")
    inproc_runner = InprocRunner(cfg, grid)
    inproc_1 = rate(lambda: inproc_runner.run(args.inproc_steps), args.inproc_steps,
                    args.repeat)
    print(f"  inproc roles, 1 world:{inproc_1:9,.0f} steps/s  (every role an object over the "
          "message log)")
    batched = {}
    for w in args.worlds:
        r = FastRunner(cfg, grid, list(range(w)), record=False)
        steps_s = rate(lambda r=r: r.run(args.batched_steps), args.batched_steps, args.repeat)
        batched[w] = steps_s
        print(f"  fast path, {w:>3} worlds:{steps_s * w * ROBOTS:11,.0f} robot-steps/s "
              f"({steps_s:,.1f} steps/s; goal >= 1,000,000)")
    vmas_1, vmas_256 = VMAS["steps_per_s_1x20"], VMAS["agent_steps_per_s_256x20"]
    w_max = max(args.worlds, default=0)
    best = batched.get(w_max, 0.0) * w_max * ROBOTS
    print(f"  VMAS reference here: {vmas_1:.0f} steps/s (1 x 20), {vmas_256:,.0f} agent-steps/s "
          f"(256 x 20): fast path x{fast_1 / vmas_1:,.0f} and x{best / vmas_256:,.1f}")

    splits = {}
    print("Where the time goes (share of the fast path's step):")
    for w, steps in ((1, args.steps // 2), (max(args.worlds), args.batched_steps)):
        splits[w] = split_by_level(cfg, grid, w, steps)
        print_split(f"{w} world(s) x {ROBOTS} robots", splits[w])
    if not args.no_profile:
        w = max(args.worlds)
        r = FastRunner(cfg, grid, list(range(w)), record=False)
        print(f"cProfile, fast path {w} worlds, {args.batched_steps // 2} steps (top by own "
              "time):")
        print(top_entries(lambda: r.run(args.batched_steps // 2), 12))
        ir = InprocRunner(cfg, grid)
        print(f"cProfile, inproc roles 1 world, {args.inproc_steps // 2} steps:")
        print(top_entries(lambda: ir.run(args.inproc_steps // 2), 12))

    print(json.dumps({
        "bench": "agents", "method": args.method, "env": args.env, "robots": ROBOTS,
        "fast_steps_per_s_1": round(fast_1, 1), "inproc_steps_per_s_1": round(inproc_1, 1),
        "batched_robot_steps_per_s": {str(w): round(s * w * ROBOTS) for w, s in
                                      batched.items()},
        "repeat": args.repeat, "goal_fast_steps_per_s": 5000, "goal_robot_steps_per_s": 1_000_000,
        "vmas": VMAS, "time_split": {str(w): s for w, s in splits.items()},
    }))


if __name__ == "__main__":
    main()
