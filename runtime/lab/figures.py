"""The experiment figures: Fig. 6 (final rates, progress) and Fig. 7 (final maps).

Pure drawing: the data comes in as arrays (see
:func:`swarmrt.runtime.lab.experiment.write_outputs`), a PNG goes out (written to a temporary name
and renamed, like every output).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from swarmrt.runtime.episode.plots import final_map
from swarmrt.runtime.episode.record import EpisodeRecord
from swarmrt.runtime.files import atomic_path
from swarmrt.sim.maps import GridMap

if TYPE_CHECKING:
    from matplotlib.figure import Figure

METHOD_COLOURS = {"A": "#4c72b0", "B": "#dd8452", "C": "#55a868", "random": "#8c8c8c",
                  "levy": "#8172b3", "frontier": "#937860"}
"""One colour per method, the same in every figure."""


def method_colour(method: str) -> str:
    """The colour of a method (grey for one without its own)."""
    return METHOD_COLOURS.get(method, "#8c8c8c")


def save_figure(fig: Figure, path: Path) -> None:
    """Write ``fig`` to ``path`` (a temporary name, then renamed) and close it."""
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp)
    finally:
        plt.close(fig)


def _panels(n: int, height: float) -> tuple[Figure, np.ndarray]:
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n + 0.6, height), dpi=120, squeeze=False,
                             sharey=True)
    return fig, axes[0]


def final_rates_boxplot(finals: dict[str, dict[str, list[float]]], path: Path) -> None:
    """Fig. 6 top: box plots of the final exploration rate, one panel per environment, one
    box per method (median line and value, IQR box, 1.5 IQR whiskers), every episode as a
    dot."""
    envs = list(finals)
    fig, axes = _panels(len(envs), 4.2)
    rng = np.random.default_rng(0)  # jitter of the dots only
    for ax, env in zip(axes, envs, strict=True):
        methods = list(finals[env])
        data = [np.asarray(finals[env][m]) * 100.0 for m in methods]
        box = ax.boxplot(data, widths=0.55, patch_artist=True, showfliers=False,
                         medianprops={"color": "black", "linewidth": 1.6})
        ax.set_xticks(range(1, len(methods) + 1), [f"Method {m}" for m in methods])
        for patch, m in zip(box["boxes"], methods, strict=True):
            patch.set_facecolor(method_colour(m))
            patch.set_alpha(0.45)
        for i, (values, m) in enumerate(zip(data, methods, strict=True), start=1):
            x = i + rng.uniform(-0.12, 0.12, len(values))
            ax.plot(x, values, "o", markersize=3.5, color=method_colour(m),
                    markeredgecolor="black", markeredgewidth=0.4, zorder=3)
            ax.text(i + 0.31, np.median(values), f"{np.median(values):.1f}%", fontsize=8,
                    va="center", ha="left")
        ax.set_xlim(0.4, len(methods) + 0.75)
        ax.set_ylim(0, 100)
        ax.set_title(f"Environment {env}")
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("final exploration rate R(T) (%)")
    n = len(next(iter(next(iter(finals.values())).values())))
    fig.suptitle(f"Final exploration rate per environment and method ({n} episodes each)")
    fig.tight_layout()
    save_figure(fig, path)


def progress_bands(curves: dict[str, dict[str, np.ndarray]], path: Path) -> None:
    """Fig. 6 bottom: median R(t) per method (line) and its interquartile band, one panel per
    environment. ``curves[env][method]`` has shape (episodes, T + 1)."""
    envs = list(curves)
    fig, axes = _panels(len(envs), 3.8)
    for ax, env in zip(axes, envs, strict=True):
        for method, c in curves[env].items():
            rates = np.asarray(c, dtype=np.float64) * 100.0
            t = np.arange(rates.shape[1])
            q1, med, q3 = np.percentile(rates, [25.0, 50.0, 75.0], axis=0)
            colour = method_colour(method)
            ax.fill_between(t, q1, q3, color=colour, alpha=0.25, linewidth=0)
            ax.plot(t, med, color=colour, linewidth=1.8, label=f"Method {method} (median)")
        for level in (50, 80):
            ax.axhline(level, color="grey", linewidth=0.7, linestyle=":")
        ax.set_title(f"Environment {env}")
        ax.set_xlabel("step t")
        ax.set_xlim(0, rates.shape[1] - 1)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("exploration rate R(t) (%)")
    axes[0].legend(loc="upper left", fontsize=8, title="band: IQR", title_fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def final_maps(maps: Iterable[tuple[Path, GridMap, np.ndarray, EpisodeRecord]]) -> None:
    """Fig. 7: the final map of each (path, grid, explored mask, record with trajectories)."""
    for path, grid, mask, rec in maps:
        with atomic_path(path) as tmp:
            final_map(grid, mask, rec, tmp,
                      title=f"Method {rec.method}, Environment {rec.env}, seed {rec.seed}: "
                            f"R = {rec.rates()[-1]:.1%} after {rec.steps} steps")


EVENT_STYLE = {"branch": ("^", "#c44e52"), "merge": ("o", "#4c72b0")}
"""Marker and colour of each restructuring event kind in :func:`event_timeline`."""


def event_timeline(events: list[list[tuple[int, str]]], steps: int, seeds: list[int],
                   title: str, path: Path) -> None:
    """When branch and merge events happen, one row per episode (left), and how many there
    are per episode (right). ``events[k]`` is episode k's list of (step, kind)."""
    n = len(events)
    fig, (ax, bar) = plt.subplots(1, 2, figsize=(10.5, 0.28 * n + 1.6), dpi=120,
                                  sharey=True, gridspec_kw={"width_ratios": [3.2, 1]})
    rows = np.arange(n)
    for kind, (marker, colour) in EVENT_STYLE.items():
        xs = [s for ev in events for s, k in ev if k == kind]
        ys = [i for i, ev in enumerate(events) for _, k in ev if k == kind]
        ax.plot(xs, ys, marker, color=colour, markersize=6, markeredgecolor="black",
                markeredgewidth=0.4, linestyle="none", label=kind, alpha=0.85)
        counts = np.array([sum(k == kind for _, k in ev) for ev in events])
        offset = -0.2 if kind == "branch" else 0.2
        bar.barh(rows + offset, counts, height=0.38, color=colour, label=kind)
    ax.set_yticks(rows, [str(s) for s in seeds], fontsize=7)
    ax.set_ylim(n - 0.5, -0.5)
    ax.set_xlim(0, steps)
    ax.set_xlabel("step t")
    ax.set_ylabel("episode (seed)")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    bar.set_xlabel("events per episode")
    most = max([1] + [sum(1 for _ in ev) for ev in events])
    bar.set_xlim(0, most + 0.5)
    bar.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    bar.grid(axis="x", alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
