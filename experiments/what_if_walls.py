"""What if the swarm agent knew the walls? A diagnostic, not a method.

Environment C's stalls (docs/experiments.md; what this measured: docs/what_we_tried.md) could be
the leader's perception (a 15 cm forward IR, and a memory of the hits its members happen to
make) or its decision rule (VFH + fuzzy + P_e). This separates the two: every step, before
the swarm agents decide, each one's hit memory is replaced by the true walls around its
leader: one hit per ray, ``--rays`` rays all round, at the first occupied point within
``--range`` metres (weight 1, then faded and weighted by nearness as any hit; the hits the
members report that step are added as usual). Nothing
else changes; with ``--range 0`` it is the plain run.

    python experiments/what_if_walls.py --env C --seeds 4000:4060 --range 1.0 \\
        --set swarm.k_e_after_stop=1.0

prints one row (n, mean, median, IQR, stalled episodes; with ``--against`` the paired change
and Wilcoxon p against the plain run with the same ``--set``) and a JSON line. Fast runner
only, no impairment. The walls are placed at the leader's pose when the agent reads its
members' reports; at a decision the leader stands still (it reports ready), so that pose is
the frame the decision is taken in.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from swarmrt.agents.params import SwarmParams
from swarmrt.runtime import config
from swarmrt.runtime.episode.fast import FastRunner
from swarmrt.runtime.lab.stats import quartiles, wilcoxon_signed_rank
from swarmrt.sim.maps import GridMap, builtin_map


class WallOracleRunner(FastRunner):
    """FastRunner whose swarm agents see the true walls within ``wall_range`` every step."""

    def __init__(self, *args, wall_range: float, rays: int, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.angles = np.linspace(-np.pi, np.pi, rays, endpoint=False)
        self.radii = np.arange(0.05, wall_range, 0.025)

    def _swarm_agents(self):
        binding = getattr(self, "binding", None)
        if binding is not None and len(self.radii):
            for slot, leader in zip(binding.slots.tolist(), binding.leaders.tolist(),
                                    strict=True):
                self._true_walls(slot, int(leader))
        return super()._swarm_agents()

    def _true_walls(self, slot: int, leader: int) -> None:
        world = slot // self.n
        x, y = self.world.pos[world, leader]
        bearing = self.world.heading[world, leader] + self.angles[:, None]
        grid: GridMap = self.world.grid
        wx, wy = x + self.radii * np.cos(bearing), y + self.radii * np.sin(bearing)
        occupied = grid.occupied_at(wx.ravel(), wy.ravel()).reshape(wx.shape)
        dist = self.radii[occupied.argmax(axis=1)]
        mem = self.memory
        k = len(self.angles)
        mem.hx[slot, :k] = dist * np.cos(self.angles)
        mem.hy[slot, :k] = dist * np.sin(self.angles)
        mem.hw[slot, :k] = np.where(occupied.any(axis=1), 1.0, 0.0)
        mem.hw[slot, k:] = 0.0


def _overrides(pairs: list[str]) -> dict:
    out: dict = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        section, _, name = key.partition(".")
        if not name or not value:
            raise SystemExit(f"--set wants section.key=value, got {pair!r}")
        out.setdefault(section, {})[name] = json.loads(value)
    return out


def run(env: str, method: str, seeds: list[int], steps: int, wall_range: float, rays: int,
        sets: list[str]) -> list[dict]:
    """One result dict per seed (result.json's fields)."""
    data = _overrides(sets)
    data.setdefault("run", {})["method"] = method
    data.setdefault("swarm", {})
    data["swarm"]["memory"] = max(int(data["swarm"].get("memory", SwarmParams().memory)), rays)
    cfg = config.from_dict(data)
    runner = WallOracleRunner(cfg, builtin_map(env), seeds, wall_range=wall_range, rays=rays)
    runner.run(steps)
    return [rec.result() for rec in runner.records]


def rates_and_stalls(results: list[dict]) -> tuple[list[float], int]:
    """R(T) of each episode in %, and how many stalled."""
    return ([100 * r["final_exploration_rate"] for r in results],
            sum(bool(r["stalled"]) for r in results))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="C")
    ap.add_argument("--method", default="A")
    ap.add_argument("--seeds", default="4000:4060", help="first:stop (stop excluded)")
    ap.add_argument("--steps", type=int, default=956)
    ap.add_argument("--range", dest="wall_range", type=float, default=1.0,
                    help="walls seen within this distance (m); 0: the plain run")
    ap.add_argument("--rays", type=int, default=72)
    ap.add_argument("--set", dest="sets", action="append", default=[],
                    help="config override section.key=value (JSON value), repeatable")
    ap.add_argument("--against", action="store_true",
                    help="also run the plain run (--range 0) and test the paired change")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.rays < 1 or args.wall_range < 0:
        ap.error("--steps and --rays must be positive and --range not negative")
    first, _, stop = args.seeds.partition(":")
    try:
        seeds = list(range(int(first), int(stop)))
        if not seeds:
            raise ValueError
    except ValueError:
        ap.error(f"--seeds wants first:stop with first < stop, got {args.seeds!r}")
    try:
        results = run(args.env, args.method, seeds, args.steps, args.wall_range, args.rays,
                      args.sets)
    except ValueError as err:  # a bad map name or config value (MapError, ConfigError)
        ap.error(str(err))
    rates, stalled = rates_and_stalls(results)
    q1, med, q3 = quartiles(rates)
    row = {"env": args.env, "method": args.method, "range": args.wall_range, "set": args.sets,
           "n": len(rates), "mean": float(np.mean(rates)), "median": med, "q1": q1, "q3": q3,
           "stalled": stalled}
    if args.against:
        base, base_stalled = rates_and_stalls(
            run(args.env, args.method, seeds, args.steps, 0.0, args.rays, args.sets))
        row.update(plain_mean=float(np.mean(base)), plain_stalled=base_stalled,
                   paired_median=float(np.median(np.subtract(rates, base))),
                   wilcoxon_p=wilcoxon_signed_rank(rates, base).p)
    print(f"env {args.env} method {args.method} range {args.wall_range} {' '.join(args.sets)}: "
          f"n {row['n']} mean {row['mean']:.1f} median {med:.1f} IQR {q1:.1f}-{q3:.1f} "
          f"stalled {row['stalled']}", end="")
    if args.against:
        print(f" | plain mean {row['plain_mean']:.1f} stalled {row['plain_stalled']}, "
              f"paired change {row['paired_median']:+.1f}, Wilcoxon p {row['wilcoxon_p']:.2g}",
              end="")
    print()
    print(json.dumps(row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
