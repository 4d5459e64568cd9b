"""``swarmrt calibrate``: the episode length T of the paper's rule.

Section IV-A: "The exploration duration was set so that the baseline method A achieved a
coverage rate of approximately 50–60% in Environment A." We read it as: run Method A in
Environment A for several seeds, take the median exploration-rate curve R_med(t) over the
episodes, and choose the smallest T with R_med(T) in [low, high], aiming for the middle of the
band: T is the first step at which R_med reaches (low + high) / 2. If the middle is not
reached within ``max_steps`` but the band is, T is the first step of the curve's maximum. If no
step is in the band (not reached, or jumped over from below it to above it in one step), there
is no T and the report says which.

All episodes run in ONE batched :class:`swarmrt.runtime.episode.fast.FastRunner` (one world per
seed, seeds ``[run] seed + k``), in chunks of steps, stopping early once R_med passes ``high``.
The median curve of monotone curves is monotone, so the first crossing is the only one.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from swarmrt.runtime.config import MAX_BATCH, MAX_BATCH_CELLS, MAX_STEPS, ConfigError, RunConfig
from swarmrt.runtime.lab.experiment import config_hash
from swarmrt.runtime.lab.stats import quartiles
from swarmrt.sim.maps import resolve_env

CHUNK = 250
"""Steps between two checks of the stopping rule."""


def choose_steps(median: np.ndarray, low: float, high: float) -> int | None:
    """The T of the rule for a median curve ``median[t]`` (t = 0..), or None if no step has
    R_med in the band [low, high]: it is never reached, or jumped over in one step
    (:func:`no_steps_advice` tells which)."""
    target = (low + high) / 2.0
    hit = np.flatnonzero(median >= target)
    if hit.size and median[hit[0]] <= high:
        return int(hit[0])
    in_band = np.flatnonzero((median >= low) & (median <= high))
    if not in_band.size:
        return None
    best = median[in_band].max()
    return int(in_band[np.flatnonzero(median[in_band] == best)[0]])


def no_steps_advice(median: np.ndarray, low: float, high: float, done: int) -> str:
    """Why :func:`choose_steps` found no T, and what to do about it."""
    above = np.flatnonzero(median > high)
    if above.size:
        t = int(above[0])
        before = f"{median[t - 1]:.1%} at step {t - 1}" if t else "the deployment"
        return (f"no step has the median in [{low:.0%}, {high:.0%}]: it jumps over the band "
                f"from {before} to {median[t]:.1%} at step {t}; more --episodes (a smoother "
                "median) or a wider band")
    return f"the median reached only {median.max():.1%} in {done} steps; raise --max-steps"


def check_budget(episodes: int, low: float, high: float, max_steps: int) -> None:
    """Refuse a band outside (0, 1], fewer than 1 or more than MAX_BATCH episodes (they run as
    one batch), or fewer than 1 or more than MAX_STEPS steps (the longest [run] steps).

    Raises:
        ConfigError: naming the option and its bounds.
    """
    if not 0.0 < low <= high <= 1.0:
        raise ConfigError(f"--low {low} and --high {high}: need 0 < low <= high <= 1")
    if not 1 <= episodes <= MAX_BATCH:
        raise ConfigError(f"--episodes must be 1 to {MAX_BATCH} (they run in one batch, as "
                          f"many worlds as [experiment] batch allows), got {episodes}")
    if not 1 <= max_steps <= MAX_STEPS:
        raise ConfigError(f"--max-steps must be 1 to {MAX_STEPS} (the longest [run] steps), "
                          f"got {max_steps}")


def _check_batch(episodes: int, cells: int, env: str) -> None:
    """Refuse more world-cells (episodes x map cells) than one batch holds (MAX_BATCH_CELLS)."""
    if episodes * cells > MAX_BATCH_CELLS:
        raise ConfigError(f"--episodes {episodes} x {cells:,} cells of map {env} = "
                          f"{episodes * cells:,} world-cells, more than one batch holds "
                          f"({MAX_BATCH_CELLS:,}); use at most {MAX_BATCH_CELLS // cells} "
                          "episodes on this map")


def calibrate(cfg: RunConfig, episodes: int = 8, low: float = 0.50, high: float = 0.60,
              max_steps: int = 8000, chunk: int = CHUNK, config: str | Path | None = None
              ) -> dict[str, Any]:
    """Find T for ``cfg`` (its method and environment; the CLI sets Method A, and the
    environment of --env, else of the config, else A);
    ``config``: the run-config file ``cfg`` was read from, if any (for the command).

    Returns the chosen ``steps`` (None if no step is in the band; ``advice`` says why), the
    median curve's value there, the per-episode spread at T (values, quartiles, min, max),
    when the median enters and leaves the band, a coarse median curve, the seeds, the wall
    time and the command that reproduces the result.

    Raises:
        ConfigError: for a bad band, episode count or step budget, or more episodes than one
            batch holds on the map.
    """
    from swarmrt.runtime.episode.fast import FastRunner

    check_budget(episodes, low, high, max_steps)
    cfg = replace(cfg, run=replace(cfg.run, mode="fast"))
    grid = resolve_env(cfg.run.env)
    _check_batch(episodes, grid.occupied.size, cfg.run.env)
    seeds = [cfg.run.seed + k for k in range(episodes)]
    started = time.perf_counter()
    runner = FastRunner(cfg, grid, seeds, record=False)
    done = 0
    while done < max_steps:
        n = min(chunk, max_steps - done)
        records = runner.run(n)
        done += n
        if np.median([r.explored[-1] for r in records]) / grid.n_explorable > high:
            break
    wall = time.perf_counter() - started
    curves = np.stack([r.rates() for r in records])  # (episodes, done + 1)
    median = np.median(curves, axis=0)
    steps = choose_steps(median, low, high)
    entered = np.flatnonzero(median >= low)
    left = np.flatnonzero(median > high)
    where = "" if config is None else f" --config {Path(config).as_posix()}"
    command = (f"swarmrt calibrate{where} --env {cfg.run.env} --episodes {episodes} "
               f"--low {low} --high {high} --max-steps {max_steps}")
    report: dict[str, Any] = {
        "rule": "smallest T whose median R(T) over the episodes is in [low, high], aiming "
                "for (low + high) / 2",
        "method": cfg.run.method, "env": cfg.run.env, "robots": cfg.run.robots,
        "episodes": episodes, "seeds": seeds, "low": low, "high": high,
        "target": (low + high) / 2.0, "max_steps": max_steps, "steps_run": done,
        "steps": steps,
        "median_at_steps": None if steps is None else float(median[steps]),
        "band_entered_at": int(entered[0]) if entered.size else None,
        "band_left_at": int(left[0]) if left.size else None,
        "median_curve": {str(t): round(float(median[t]), 4)
                         for t in range(0, done + 1, max(done // 20, 1))},
        "wall_seconds": round(wall, 2),
        "config_hash": config_hash(cfg),
        "command": command,
    }
    if steps is None:
        report["advice"] = no_steps_advice(median, low, high, done)
    else:
        at = curves[:, steps]
        q1, med, q3 = quartiles(at)
        report["per_episode_at_steps"] = [round(float(v), 4) for v in at]
        report["spread_at_steps"] = {"q1": q1, "median": med, "q3": q3, "iqr": q3 - q1,
                                     "min": float(at.min()), "max": float(at.max())}
    return report
