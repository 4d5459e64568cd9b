"""``swarmrt report``: a study's report and its figures, from its results (OUT/report.md unless
told, e.g. ``--out docs/study.md``).

Reads OUT/study.json and every run file of a study (:mod:`swarmrt.runtime.lab.study`) and
writes one Markdown page with:

- what was run (conditions, environments, methods, episodes, seeds, steps);
- computed findings: where Method B's branching and merging beats or trails Method A, and
  where Method C's learned policy beats or trails Method B (when the study runs C), under
  loss and delay (Mann-Whitney U per cell, Holm-corrected over the grid of an environment),
  and what each scenario did against the unimpaired run of the same seed (Wilcoxon signed
  rank on the paired final rates);
- tables: every grid cell (n, median and IQR, mean, B - A, C - B, p), the references, the scenarios
  (final rate, its paired change, robots lost, steps to rejoin, events in the window);
- figures (in a folder beside the page): final rate vs loss and vs delay (median and IQR band
  per method), steps to 50 % vs loss, branches and merges vs loss, B - A (and C - B) over
  loss x delay,
  the scenarios' final rates, and the partitions' timelines.

A run file that cannot be read is counted and named in the page, not skipped silently.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from swarmrt.runtime.files import write_atomic
from swarmrt.runtime.lab.checks import check_int, check_names, check_numbers
from swarmrt.runtime.lab.experiment import _median_reached, _steps, percent
from swarmrt.runtime.lab.figures import method_colour, save_figure
from swarmrt.runtime.lab.stats import holm, mann_whitney_u, quartiles, wilcoxon_signed_rank
from swarmrt.runtime.lab.study import CLEAN, StudyError, keeps_timelines, read_study_run

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

ALPHA = 0.05
"""The significance level of the findings (after Holm's correction where many tests)."""
REFERENCE_STYLE = {"random": ":", "levy": "-.", "frontier": "--"}
PAIRS = (("A", "B", "branch/merge"), ("B", "C", "the learned policy"))
"""The comparisons a study reports, (first, second, what second adds), when it ran both."""


@dataclass
class Results:
    """Every readable run of a study (of its seeds and cells), with the study's description."""

    study: dict[str, Any]
    runs: list[dict[str, Any]]
    unreadable: list[str]
    sessions: list[dict[str, Any]] = field(default_factory=list)
    """The ``swarmrt study`` sessions that ran these runs (OUT/sessions.jsonl)."""
    left_out: int = 0
    """Readable run files in OUT that are not of this study (another seed range, or a cell it
    no longer has), left out of every number."""

    def conditions(self, kind: str | None = None) -> list[dict[str, Any]]:
        return [c for c in self.study["conditions"] if kind is None or c["kind"] == kind]

    def select(self, condition: str, env: str, method: str) -> list[dict[str, Any]]:
        """The runs of one cell, in seed order."""
        return sorted((r for r in self.runs if r["condition"] == condition and
                       r["env"] == env and r["method"] == method), key=lambda r: r["seed"])

    def finals(self, condition: str, env: str, method: str) -> np.ndarray:
        return np.array([r["result"]["final_exploration_rate"]
                         for r in self.select(condition, env, method)])


def study_cells(study: dict[str, Any]) -> set[tuple[str, str, str]]:
    """Every (condition, env, method) of a study as study.json describes it."""
    cells = {(c["slug"], env, m) for c in study["conditions"] for env in study["envs"]
             for m in study["methods"]}
    return cells | {(CLEAN, env, m) for env in study["envs"] for m in study["references"]}


def load_results(results: Path) -> Results:
    """A study's runs; StudyError if ``results`` holds no study."""
    manifest = results / "study.json"
    if not manifest.exists():
        raise StudyError(f"{results} holds no study (no study.json): run `swarmrt study` "
                         "first, or name the study's output directory")
    try:
        study = json.loads(manifest.read_text())["study"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise StudyError(f"{manifest} is not a study manifest: {err}") from None
    check_study_fields(study, manifest)
    timelines = {c["slug"] for c in study["conditions"] if keeps_timelines(c["kind"], c["slug"])}
    timelines.add(CLEAN)  # the references' folder, also when the grid has no clean cell
    runs, unreadable = [], []
    for path in sorted((results / "runs").glob("*/*.json")):
        doc, _ = read_study_run(path, path.parent.name in timelines)
        if doc is None:
            unreadable.append(str(path.relative_to(results)))
        else:
            runs.append(doc)
    seeds = range(study["seed"], study["seed"] + study["episodes"])
    cells = study_cells(study)
    ours = [r for r in runs if r["seed"] in seeds and
            (r["condition"], r["env"], r["method"]) in cells]
    if not ours:
        raise StudyError(f"{results} has no finished run yet: run `swarmrt study` first")
    return Results(study, ours, unreadable, read_sessions(results / "sessions.jsonl"),
                   len(runs) - len(ours))


def read_sessions(log: Path) -> list[dict[str, Any]]:
    """The sessions of OUT/sessions.jsonl (none without it); a line that is not a whole
    session (one cut off while written, or edited by hand) is not counted."""
    try:
        lines = log.read_text().splitlines()
    except FileNotFoundError:
        return []
    except (OSError, UnicodeDecodeError) as err:
        raise StudyError(f"{log} cannot be read: {err}") from None
    sessions = []
    for line in lines:
        try:
            x = json.loads(line)
        except ValueError:
            continue
        if _whole_session(x):
            sessions.append(x)
    return sessions


def _whole_session(x: Any) -> bool:
    """Whether a sessions.jsonl record has the fields :func:`sessions_text` reads."""
    if not isinstance(x, dict) or not _number(x.get("wall_seconds")):
        return False
    load = x.get("load_average")
    return _integer(x.get("executed", 0)) and _integer(x.get("workers", 0)) and (
        not load or (isinstance(load, list) and _number(load[0])))


def _text(where: str, value: Any) -> None:
    if not isinstance(value, str):
        raise StudyError(f"{where} must be a string, got {value!r}")


def _flags(where: str, value: Any) -> None:
    if not isinstance(value, list) or not value or \
            not all(isinstance(b, bool) for b in value):
        raise StudyError(f"{where} must be a non-empty list of true/false, got {value!r}")


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and \
        math.isfinite(value)


def _integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


_CONDITION_FIELDS = {
    "slug": lambda v: isinstance(v, str), "kind": lambda v: v in ("grid", "scenario"),
    "loss": _number, "delay": _integer, "bursty": lambda v: isinstance(v, bool),
    "window": lambda v: v is None or (isinstance(v, list) and len(v) == 2
                                      and all(_integer(x) for x in v)),
    "impairment": lambda v: isinstance(v, list)}
"""The fields of each of study.json's conditions, and whether a value is one."""


def _conditions(where: str, value: Any) -> None:
    if not isinstance(value, list):
        raise StudyError(f"{where} must be a list, got {value!r}")
    for i, c in enumerate(value):
        if not isinstance(c, dict):
            raise StudyError(f"{where}[{i}] must be a table, got {c!r}")
        for key, ok in _CONDITION_FIELDS.items():
            if key not in c or not ok(c[key]):
                raise StudyError(f"{where}[{i}] {key} is missing or invalid, got "
                                 f"{c.get(key)!r}")


_FIELDS = {
    "config": _text,
    "methods": lambda w, v: check_names(w, v, error=StudyError),
    "references": lambda w, v: check_names(w, v, empty=True, error=StudyError),
    "envs": lambda w, v: check_names(w, v, error=StudyError),
    "episodes": lambda w, v: check_int(w, v, 1, 10**9, StudyError),
    "seed": lambda w, v: check_int(w, v, 0, 2**62, StudyError),
    "steps": lambda w, v: check_int(w, v, 1, 10**9, StudyError),
    "loss": lambda w, v: check_numbers(w, v, 0.0, 1.0, False, StudyError),
    "delay": lambda w, v: check_numbers(w, v, 0, 10**9, True, StudyError),
    "bursty": _flags,
    "burst_length": lambda w, v: check_int(w, v, 1, 10**9, StudyError),
    "scenarios": lambda w, v: check_names(w, v, empty=True, error=StudyError),
    "conditions": _conditions,
}
"""The fields of study.json's ``study`` that the report reads, and their checks."""


def check_study_fields(study: Any, manifest: Path) -> None:
    """Refuse a study.json whose ``study`` lacks a field the report reads, or has one of the
    wrong type (a hand-edited file), naming the field."""
    if not isinstance(study, dict):
        raise StudyError(f"{manifest} is not a study manifest: 'study' is not a table")
    for name, check in _FIELDS.items():
        where = f"{manifest}: study {name}"
        if name not in study:
            raise StudyError(f"{where} is missing")
        check(where, study[name])


def partial_text(res: Results) -> list[str]:
    """A warning, and the cells short of runs, when the study has not finished."""
    s = res.study
    cells = [(c["slug"], env, m) for c in res.conditions() for env in s["envs"]
             for m in s["methods"]]
    cells += [(CLEAN, env, m) for env in s["envs"] for m in s["references"]]
    short = [(cell, len(res.select(*cell))) for cell in cells]
    short = [(cell, n) for cell, n in short if n < s["episodes"]]
    if not short:
        return []
    have = sum(min(len(res.select(*cell)), s["episodes"]) for cell in cells)
    names = ", ".join(f"{slug}/{env}-{m} ({n})" for (slug, env, m), n in short[:12])
    return [f"**Partial: {have} of {len(cells) * s['episodes']} runs; {len(short)} of "
            f"{len(cells)} cells have fewer than {s['episodes']} episodes** (runs so far): "
            f"{names}{', ...' if len(short) > 12 else ''}. Every number below is of the runs "
            "that exist; `swarmrt study` resumes the rest.", ""]


def sessions_text(res: Results) -> str:
    """How long the study took to run, from its sessions."""
    done = [x for x in res.sessions if isinstance(x, dict) and "wall_seconds" in x]
    if not done:
        return "How long it took to run is not recorded (no sessions.jsonl)."
    wall = sum(float(x["wall_seconds"]) for x in done)
    runs = sum(int(x.get("executed", 0)) for x in done)
    workers = sorted({int(x.get("workers", 0)) for x in done})
    loads = [x["load_average"][0] for x in done if x.get("load_average")]
    return (f"Running it took {wall / 60:.1f} min of wall time for {runs} runs in "
            f"{len(done)} session(s) on {'/'.join(map(str, workers))} worker(s)"
            + (f" (1-min load average at the end: {', '.join(f'{v:.1f}' for v in loads)})"
               if loads else "") + ".")


# -- numbers -----------------------------------------------------------------------------------


def summary(values: Iterable[float]) -> dict[str, float] | None:
    """n, median, quartiles and mean of a sample (None if empty)."""
    a = np.asarray(list(values), dtype=np.float64)
    if not len(a):
        return None
    q1, med, q3 = quartiles(a)
    return {"n": len(a), "median": med, "q1": q1, "q3": q3, "mean": float(a.mean())}


def t50(run: dict[str, Any], steps: int) -> float:
    """Steps to 50 % (steps + 1 when not reached, so medians count it as later than all)."""
    s = run["result"]["steps_to_50"]
    return float(steps + 1 if s is None else s)


def dropped_share(runs: list[dict[str, Any]]) -> float | None:
    """The share of radio copies the impairment dropped, over the runs that count them."""
    counts = [r["result"]["links"]["radio"] for r in runs if "links" in r["result"]]
    delivered = sum(c["delivered"] for c in counts)
    dropped = sum(c["dropped"] for c in counts)
    return dropped / (delivered + dropped) if delivered + dropped else None


@dataclass
class Comparison:
    """One method (``second``, final rates ``b``) against another (``first``, ``a``) in one
    grid cell of one environment."""

    condition: dict[str, Any]
    env: str
    a: np.ndarray
    b: np.ndarray
    p: float
    p_holm: float = 1.0
    first: str = "A"
    second: str = "B"

    @property
    def difference(self) -> float:
        """Median of ``second`` minus median of ``first``, in points."""
        return float(np.median(self.b) - np.median(self.a)) * 100.0

    @property
    def label(self) -> str:
        """'B - A'."""
        return f"{self.second} - {self.first}"


def comparisons(res: Results, first: str = "A", second: str = "B") -> dict[str, list[Comparison]]:
    """Per environment, ``second`` against ``first`` in every grid cell, Holm-corrected over
    the environment's grid."""
    out: dict[str, list[Comparison]] = {}
    if first not in res.study["methods"] or second not in res.study["methods"]:
        return out
    for env in res.study["envs"]:
        rows = []
        for c in res.conditions("grid"):
            a, b = res.finals(c["slug"], env, first), res.finals(c["slug"], env, second)
            if len(a) and len(b):
                rows.append(Comparison(c, env, a, b, mann_whitney_u(b, a).p,
                                       first=first, second=second))
        for row, p in zip(rows, holm([r.p for r in rows]), strict=True):
            row.p_holm = p
        out[env] = rows
    return out


def all_comparisons(res: Results) -> dict[tuple[str, str, str], dict[str, list[Comparison]]]:
    """Every pair of :data:`PAIRS` the study ran (both methods, in some grid cell), keyed by
    the pair."""
    pairs = {pair: comparisons(res, pair[0], pair[1]) for pair in PAIRS}
    return {pair: comps for pair, comps in pairs.items() if any(comps.values())}


def paired_change(res: Results, scenario: str, env: str, method: str
                  ) -> tuple[np.ndarray, float] | None:
    """R(T) under the scenario minus R(T) unimpaired, per seed run in both, and the Wilcoxon
    signed-rank p of the pairs (None without pairs)."""
    clean = {r["seed"]: r["result"]["final_exploration_rate"]
             for r in res.select(CLEAN, env, method)}
    pairs = [(r["result"]["final_exploration_rate"], clean[r["seed"]])
             for r in res.select(scenario, env, method) if r["seed"] in clean]
    if not pairs:
        return None
    x, y = (np.array(v) for v in zip(*pairs, strict=True))
    return x - y, wilcoxon_signed_rank(x, y).p


# -- figures -----------------------------------------------------------------------------------


def _panels(n: int, rows: int = 1, height: float = 3.6) -> tuple[Figure, np.ndarray]:
    fig, axes = plt.subplots(rows, n, figsize=(4.4 * n + 0.6, height * rows), dpi=110,
                             squeeze=False)
    return fig, axes


def _legend(ax: Axes, **style: Any) -> None:
    """The legend of ``ax``, if anything drawn on it has a label (a study without the cells
    of a figure draws none)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**style)


def _band(ax: Axes, x: Iterable[float], samples: list[np.ndarray], colour: str,
          style: str, label: str, scale: float = 100.0) -> None:
    keep = [(xi, s) for xi, s in zip(x, samples, strict=True) if len(s)]
    if not keep:
        return
    xs = [k[0] for k in keep]
    q = np.array([np.percentile(s, [25, 50, 75]) for _, s in keep]) * scale
    ax.fill_between(xs, q[:, 0], q[:, 2], color=colour, alpha=0.18, linewidth=0)
    ax.plot(xs, q[:, 1], style, color=colour, marker="o", markersize=3.5, label=label)


def _references(ax: Axes, res: Results, env: str) -> None:
    for m in res.study["references"]:
        values = res.finals(CLEAN, env, m)
        if len(values):
            ax.axhline(np.median(values) * 100, color=method_colour(m), linewidth=1.0,
                       linestyle=REFERENCE_STYLE.get(m, ":"), label=f"{m} (median)")


def _grid_cell(res: Results, loss: float, delay: int, bursty: bool) -> str | None:
    for c in res.conditions("grid"):
        if c["loss"] == loss and c["delay"] == delay and (c["bursty"] == bursty or loss == 0):
            return c["slug"]
    return None


def figure_final_vs(res: Results, axis: str, path: Path) -> None:
    """Final rate vs loss (delay 0; i.i.d. solid, bursts dashed) or vs delay (loss 0)."""
    s = res.study
    fig, axes = _panels(len(s["envs"]))
    values = s["loss"] if axis == "loss" else s["delay"]
    kinds = s["bursty"] if axis == "loss" else [False]
    for ax, env in zip(axes[0], s["envs"], strict=True):
        for m in s["methods"]:
            for bursty in kinds:
                slugs = [_grid_cell(res, v, 0, bursty) if axis == "loss" else
                         _grid_cell(res, 0.0, v, False) for v in values]
                samples = [res.finals(sl, env, m) if sl else np.zeros(0) for sl in slugs]
                label = f"Method {m}" + ((" bursts" if bursty else " i.i.d.")
                                         if len(kinds) > 1 else "")
                _band(ax, values, samples, method_colour(m), "--" if bursty else "-", label)
        _references(ax, res, env)
        ax.set_title(f"Environment {env}")
        ax.set_xlabel("loss rate (every radio link)" if axis == "loss" else
                      "delay (steps, every radio link)")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("final exploration rate R(T) (%)")
    _legend(axes[0][0], fontsize=7, title="median; band: IQR", title_fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def figure_t50_vs_loss(res: Results, path: Path) -> None:
    """Median steps to 50 % vs loss (delay 0); not reached counts as after the end."""
    s = res.study
    steps = s["steps"]
    fig, axes = _panels(len(s["envs"]))
    for ax, env in zip(axes[0], s["envs"], strict=True):
        for m in s["methods"]:
            for bursty in s["bursty"]:
                slugs = [_grid_cell(res, v, 0, bursty) for v in s["loss"]]
                samples = [np.array([t50(r, steps) for r in res.select(sl, env, m)])
                           if sl else np.zeros(0) for sl in slugs]
                _band(ax, s["loss"], samples, method_colour(m), "--" if bursty else "-",
                      f"Method {m}" + (" bursts" if bursty else " i.i.d."), scale=1.0)
        ax.axhline(steps, color="grey", linewidth=0.8, linestyle=":")
        ax.text(0.01, steps, " end of episode (above: not reached)", fontsize=7, va="bottom",
                transform=ax.get_yaxis_transform())  # x in axes, y in data coordinates
        ax.set_title(f"Environment {env}")
        ax.set_xlabel("loss rate")
        ax.set_ylim(0, steps * 1.08)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("steps to R = 50 %")
    _legend(axes[0][0], fontsize=7, title="median; band: IQR", title_fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def figure_events_vs_loss(res: Results, path: Path) -> None:
    """Mean branches and merges per episode vs loss (delay 0), per method."""
    s = res.study
    fig, axes = _panels(len(s["envs"]))
    for ax, env in zip(axes[0], s["envs"], strict=True):
        for m in s["methods"]:
            for kind, style in (("branches", "-"), ("merges", ":")):
                slugs = [_grid_cell(res, v, 0, False) for v in s["loss"]]
                means = [np.mean([r["result"][kind] for r in res.select(sl, env, m)])
                         if sl and res.select(sl, env, m) else np.nan for sl in slugs]
                ax.plot(s["loss"], means, style, marker="o", markersize=3.5,
                        color=method_colour(m), label=f"Method {m} {kind}")
        ax.set_title(f"Environment {env} (i.i.d. loss, no delay)")
        ax.set_xlabel("loss rate")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("per episode (mean)")
    _legend(axes[0][0], fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def figure_difference_map(res: Results, comps: dict[str, list[Comparison]], path: Path) -> None:
    """second - first (e.g. B - A, median, points) over loss x delay, per environment and loss
    kind; cells where the difference is significant (Holm) are marked."""
    s = res.study
    kinds = s["bursty"]
    fig, axes = _panels(len(s["envs"]), rows=len(kinds), height=3.4)
    losses, delays = s["loss"], s["delay"]
    label = next((c.label for rows in comps.values() for c in rows), "B - A")
    for j, env in zip(range(len(s["envs"])), s["envs"], strict=True):
        by = {(c.condition["loss"], c.condition["delay"], c.condition["bursty"]): c
              for c in comps.get(env, [])}
        for i, bursty in enumerate(kinds):
            ax = axes[i][j]
            grid = np.full((len(delays), len(losses)), np.nan)
            for a, loss in enumerate(losses):
                for d, delay in enumerate(delays):
                    c = by.get((loss, delay, bursty and loss > 0))
                    if c is None:
                        continue
                    grid[d, a] = c.difference
            lim = float(np.nanmax(np.abs(grid))) if np.isfinite(grid).any() else 1.0
            lim = lim if lim > 0 else 1.0
            for a, loss in enumerate(losses):
                for d, delay in enumerate(delays):
                    c = by.get((loss, delay, bursty and loss > 0))
                    if c is None:
                        continue
                    mark = "*" if c.p_holm < ALPHA else ""
                    dark = abs(c.difference) > 0.6 * lim  # white text on the deep colours
                    ax.text(a, d, f"{c.difference:+.1f}{mark}", ha="center", va="center",
                            fontsize=7, color="white" if dark else "black")
            ax.imshow(grid, origin="lower", cmap="RdBu", vmin=-lim, vmax=lim, aspect="auto")
            ax.set_xticks(range(len(losses)), [f"{x:g}" for x in losses])
            ax.set_yticks(range(len(delays)), [str(x) for x in delays])
            ax.set_xlabel("loss rate")
            ax.set_ylabel("delay (steps)")
            ax.set_title(f"Env {env}, {'bursts' if bursty else 'i.i.d.'}: {label} (points)",
                         fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


def figure_scenarios(res: Results, path: Path) -> None:
    """Final rate per scenario and the unimpaired run: median and IQR per method."""
    s = res.study
    names = [CLEAN, *s["scenarios"]]
    fig, axes = _panels(len(s["envs"]))
    width = 0.8 / max(len(s["methods"]), 1)
    for ax, env in zip(axes[0], s["envs"], strict=True):
        for k, m in enumerate(s["methods"]):
            for i, name in enumerate(names):
                v = res.finals(name, env, m) * 100
                if not len(v):
                    continue
                q1, med, q3 = np.percentile(v, [25, 50, 75])
                x = i + (k - (len(s["methods"]) - 1) / 2) * width
                ax.bar(x, med, width * 0.9, color=method_colour(m), alpha=0.7,
                       label=f"Method {m}" if i == 0 else None)
                ax.errorbar(x, med, [[med - q1], [q3 - med]], color="black", linewidth=0.8,
                            capsize=2)
        _references(ax, res, env)
        ax.set_xticks(range(len(names)), ["unimpaired", *s["scenarios"]], rotation=30,
                      ha="right", fontsize=8)
        ax.set_ylim(0, 100)
        ax.set_title(f"Environment {env}")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("final exploration rate R(T) (%): median, IQR")
    _legend(axes[0][0], fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def figure_partitions(res: Results, path: Path) -> None:
    """Each partition's timeline against the unimpaired run of the same seeds: the median
    change of R(t) (band: IQR) and the median swarm count, the window shaded."""
    s = res.study
    parts = [c for c in res.conditions("scenario") if c["window"] is not None]
    if not parts:
        return
    fig, axes = _panels(len(s["envs"]), rows=2 * len(parts), height=2.3)
    for p, cond in enumerate(parts):
        lo, hi = cond["window"]
        for j, env in enumerate(s["envs"]):
            top, bottom = axes[2 * p][j], axes[2 * p + 1][j]
            drawn = False
            for m in s["methods"]:
                clean = {r["seed"]: r for r in res.select(CLEAN, env, m)}
                runs = [r for r in res.select(cond["slug"], env, m) if r["seed"] in clean]
                if not runs:
                    continue
                drawn = True
                n = runs[0]["result"]["explorable_cells"]
                delta = np.array([(np.array(r["timeline"]["explored"]) -
                                   np.array(clean[r["seed"]]["timeline"]["explored"])) / n
                                  for r in runs]) * 100
                t = np.arange(delta.shape[1])
                q1, med, q3 = np.percentile(delta, [25, 50, 75], axis=0)
                top.fill_between(t, q1, q3, color=method_colour(m), alpha=0.2, linewidth=0)
                top.plot(t, med, color=method_colour(m), label=f"Method {m}")
                for runs_of, style in ((runs, "-"), (list(clean.values()), ":")):
                    swarms = np.median([r["timeline"]["swarms"] for r in runs_of], axis=0)
                    bottom.plot(np.arange(len(swarms)), swarms, style, color=method_colour(m),
                                label=f"{m} {'partition' if style == '-' else 'unimpaired'}")
            for ax in (top, bottom):
                ax.axvspan(lo, hi, color="grey", alpha=0.15)
                ax.grid(alpha=0.3)
                if not drawn:
                    ax.text(0.5, 0.5, "no runs of this cell yet", ha="center", va="center",
                            transform=ax.transAxes, fontsize=8)
                elif ax.get_legend_handles_labels()[0] and j == 0:
                    ax.legend(fontsize=7 if ax is top else 6)
            top.axhline(0, color="black", linewidth=0.6)
            top.set_title(f"{cond['slug']}, Environment {env}", fontsize=9)
            top.set_ylabel("R - R unimpaired (pts)", fontsize=8)
            bottom.set_ylabel("swarms (median)", fontsize=8)
            bottom.set_xlabel("step")
    fig.tight_layout()
    save_figure(fig, path)


# -- the page ----------------------------------------------------------------------------------


def _p(p: float | None) -> str:
    return "–" if p is None else (f"{p:.2g}" if p >= 1e-4 else "<1e-4")


def _cell_stats(res: Results, slug: str, env: str, method: str) -> str:
    runs = res.select(slug, env, method)
    s = summary(r["result"]["final_exploration_rate"] for r in runs)
    if s is None:
        return "–"
    median, q1, q3 = (percent(s[k], unit="") for k in ("median", "q1", "q3"))
    return f"{median} [{q1}–{q3}]"


def _where_it_breaks(line: list[Comparison], key: str, what: str,
                     subject: str = "branch/merge") -> str:
    """Along a line of grid cells (in increasing ``key``), up to where ``subject`` (the second
    method, e.g. B's branch/merge) is significantly ahead of the first, and the first level
    from which it is not."""
    ahead = [r.p_holm < ALPHA and r.difference > 0 for r in line]
    level = [r.condition[key] for r in line]
    if all(ahead):
        return f"{subject} is significantly ahead at every {what} tested (up to {level[-1]:g})."
    if not any(ahead):
        return f"{subject} is not significantly ahead at any {what} tested."
    first = ahead.index(False)
    r = line[first]
    if first == 0:
        held = [level[i] for i, a in enumerate(ahead) if a]
        return (f"{subject} is not significantly ahead at {what} {level[0]:g}, but is at "
                f"{', '.join(f'{x:g}' for x in held)}.")
    again = [level[i] for i in range(first + 1, len(line)) if ahead[i]]
    return (f"{subject} is significantly ahead up to {what} {level[first - 1]:g} and not "
            f"at {level[first]:g} ({r.label} {r.difference:+.1f} points, Holm p "
            f"{_p(r.p_holm)})" + (f"; ahead again at {', '.join(f'{x:g}' for x in again)}"
                                  if again else "") + ".")


def pair_findings(res: Results, comps: dict[str, list[Comparison]], subject: str) -> list[str]:
    """What one pair's comparisons say, per environment: how many cells are significant
    either way, and along the loss and delay axes up to where the second method is ahead."""
    out = []
    for env, rows in comps.items():
        if not rows:
            continue
        first, second, label = rows[0].first, rows[0].second, rows[0].label
        better = [r for r in rows if r.p_holm < ALPHA and r.difference > 0]
        worse = [r for r in rows if r.p_holm < ALPHA and r.difference < 0]
        out.append(f"Environment {env}: {second}'s median final rate is significantly above "
                   f"{first}'s in {len(better)} of {len(rows)} grid cells and significantly "
                   f"below in {len(worse)} (Mann-Whitney U, Holm-corrected over the "
                   f"{len(rows)} cells, alpha {ALPHA}).")
        for bursty in res.study["bursty"]:
            line = [r for r in rows if r.condition["delay"] == 0 and
                    (r.condition["bursty"] == bursty or r.condition["loss"] == 0)]
            line.sort(key=lambda r: r.condition["loss"])
            if len(line) < 2:
                continue
            kind = "bursty" if bursty else "i.i.d."
            steps = ", ".join(f"{r.condition['loss']:g}: {r.difference:+.1f}"
                              + ("*" if r.p_holm < ALPHA else "") for r in line)
            out.append(f"Environment {env}, {kind} loss without delay, {label} in points by "
                       f"loss rate (* significant): {steps}.")
            out.append(f"Environment {env}, {kind} loss without delay: "
                       + _where_it_breaks(line, "loss", "loss rate", subject))
        delays = sorted((r for r in rows if r.condition["loss"] == 0),
                        key=lambda r: r.condition["delay"])
        if len(delays) > 1:
            steps = ", ".join(f"{r.condition['delay']}: {r.difference:+.1f}"
                              + ("*" if r.p_holm < ALPHA else "") for r in delays)
            out.append(f"Environment {env}, delay without loss, {label} in points by delay "
                       f"(steps): {steps}.")
            out.append(f"Environment {env}, delay without loss: "
                       + _where_it_breaks(delays, "delay", "delay", subject))
    return out


def findings(res: Results, pairs: dict[tuple[str, str, str], dict[str, list[Comparison]]]
             ) -> list[str]:
    """The study's findings as sentences computed from the tables (no judgement added)."""
    out = []
    for (_, _, subject), comps in pairs.items():
        out += pair_findings(res, comps, subject)
    for name in res.study["scenarios"]:
        for env in res.study["envs"]:
            for m in res.study["methods"]:
                change = paired_change(res, name, env, m)
                if change is None:
                    continue
                d, p = change
                out.append(f"Scenario {name}, Environment {env}, Method {m}: median change "
                           f"of R(T) against the unimpaired run of the same seed "
                           f"{np.median(d) * 100:+.1f} points (Wilcoxon signed rank p "
                           f"{_p(p)}, n = {len(d)}).")
    return out


def _row(cells: Iterable[Any]) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _header(names: list[str]) -> list[str]:
    return [_row(names), "|" + "---|" * len(names)]


def grid_table(res: Results, pairs: dict[tuple[str, str, str], dict[str, list[Comparison]]],
               env: str) -> list[str]:
    """One row per grid cell of one environment: every method's median [IQR], then per pair
    (B - A, C - B) the difference of the medians and its p, raw and Holm-corrected."""
    methods = res.study["methods"]
    by = {pair: {c.condition["slug"]: c for c in comps.get(env, [])}
          for pair, comps in pairs.items()}
    diff_cols = [f"{col}" for (a, b, _) in pairs
                 for col in (f"{b} - {a} (pts)", f"p {b}:{a} (MWU)", f"p {b}:{a} (Holm)")]
    lines = _header(["loss", "delay", "loss kind", *(f"{m}: median [IQR]" for m in methods),
                     *diff_cols, "dropped", "branches B", "merges B"])
    for c in res.conditions("grid"):
        b_runs = res.select(c["slug"], env, "B")
        share = dropped_share([r for m in methods for r in res.select(c["slug"], env, m)])
        diffs = []
        for pair in pairs:
            comp = by[pair].get(c["slug"])
            diffs += ["–", "–", "–"] if comp is None else [
                f"{comp.difference:+.1f}", _p(comp.p), _p(comp.p_holm)]
        lines.append(_row([
            f"{c['loss']:g}", c["delay"], "bursts" if c["bursty"] else "i.i.d.",
            *(_cell_stats(res, c["slug"], env, m) for m in methods), *diffs,
            "–" if share is None else f"{share:.0%}",
            f"{np.mean([r['result']['branches'] for r in b_runs]):.1f}" if b_runs else "–",
            f"{np.mean([r['result']['merges'] for r in b_runs]):.1f}" if b_runs else "–"]))
    return lines


def _window_measures(runs: list[dict[str, Any]], name: str) -> list[str]:
    """Robots lost (median), rejoin steps (median / max), not rejoined, events in the window."""
    parts = [r["partition"][name] for r in runs if name in r.get("partition", {})]
    if not parts:
        return ["–", "–", "–", "–"]
    lost = [len(p["lost"]) for p in parts]
    rejoin = [x for p in parts for x in p["rejoin"] if x is not None]
    never = sum(x is None for p in parts for x in p["rejoin"])
    events: dict[str, int] = {}
    for p in parts:
        for kind, count in p["events"]["during"].items():
            events[kind] = events.get(kind, 0) + count
    text = ", ".join(f"{k} {v / len(parts):.1f}" for k, v in sorted(events.items()))
    return [f"{np.median(lost):.0f}",
            f"{np.median(rejoin):.0f} / {max(rejoin)}" if rejoin else "–", never,
            text or "none"]


def scenario_table(res: Results) -> list[str]:
    """One row per scenario x environment x method."""
    lines = _header(["scenario", "env", "method", "n", "R(T) median [IQR]",
                     "change vs unimpaired (pts, median)", "p (Wilcoxon)",
                     "robots lost (median)", "rejoin steps (median / max)", "not rejoined",
                     "events in the window (mean)"])
    for name in res.study["scenarios"]:
        for env in res.study["envs"]:
            for m in res.study["methods"]:
                runs = res.select(name, env, m)
                if not runs:
                    continue
                change = paired_change(res, name, env, m)
                lines.append(_row([
                    name, env, m, len(runs), _cell_stats(res, name, env, m),
                    "–" if change is None else f"{np.median(change[0]) * 100:+.1f}",
                    "–" if change is None else _p(change[1]),
                    *_window_measures(runs, name)]))
    return lines


def reference_table(res: Results) -> list[str]:
    """The unimpaired runs of every method and reference."""
    lines = _header(["env", "method", "n", "R(T) median [IQR]", "mean",
                     "steps to 50 % (median, reached/n)"])
    for env in res.study["envs"]:
        for m in [*res.study["methods"], *res.study["references"]]:
            runs = res.select(CLEAN, env, m)
            s = summary(r["result"]["final_exploration_rate"] for r in runs)
            if s is None:
                continue
            reached = _median_reached([r["result"]["steps_to_50"] for r in runs])
            lines.append(_row([env, m, s["n"], _cell_stats(res, CLEAN, env, m),
                               percent(s["mean"], unit=""), _steps(reached)]))
    return lines


def conditions_text(res: Results) -> list[str]:
    s = res.study
    lines = [f"- Grid: loss {', '.join(f'{x:g}' for x in s['loss'])} x delay "
             f"{', '.join(str(x) for x in s['delay'])} steps x "
             f"{' and '.join('bursts' if b else 'i.i.d.' for b in s['bursty'])}, on every "
             "radio link (reports, swarm commands and statistics, plans). A bursty cell is a "
             "Gilbert-Elliott chain that loses everything while Bad and nothing while Good, "
             f"with Bad bursts of {s['burst_length']} steps on average and the cell's loss as "
             "its long-run rate."]
    for c in res.conditions("scenario"):
        rules = "; ".join(json.dumps(r, sort_keys=True) for r in c["impairment"])
        window = f" (window: steps {c['window'][0]}-{c['window'][1] - 1})" if c["window"] else ""
        if c["window"] and c["window"][0] >= s["steps"]:
            window += (f" **after the end of these {s['steps']}-step episodes: this scenario "
                       "impaired nothing**")
        lines.append(f"- Scenario `{c['slug']}`{window}: `{rules}`")
    if s["references"]:
        lines.append(f"- References, unimpaired: {', '.join(s['references'])}.")
    return lines


def default_report(results: Path) -> Path:
    """Where ``swarmrt report`` writes the page unless told (``--out``): into the study's own
    directory, so that a report of a trial study never replaces the shipped docs/study.md."""
    return Path(results) / "report.md"


def draw_figures(res: Results, pairs: dict[tuple[str, str, str], dict[str, list[Comparison]]],
                 figs: Path) -> list[tuple[str, str]]:
    """Draw the report's figures into ``figs``; (file name, title) of each one drawn (a
    figure with nothing to show is not drawn)."""
    plots = [("final_vs_loss.png", "Final exploration rate vs loss (no delay)",
              lambda p: figure_final_vs(res, "loss", p)),
             ("final_vs_delay.png", "Final exploration rate vs delay (no loss)",
              lambda p: figure_final_vs(res, "delay", p)),
             ("t50_vs_loss.png", "Steps to 50 % vs loss (no delay)",
              lambda p: figure_t50_vs_loss(res, p)),
             ("events_vs_loss.png", "Branches and merges vs loss",
              lambda p: figure_events_vs_loss(res, p)),
             *[(f"{b.lower()}_minus_{a.lower()}.png",
                f"{b} - {a} over loss x delay (* significant after Holm)",
                lambda p, comps=comps: figure_difference_map(res, comps, p))
               for (a, b, _), comps in pairs.items()],
             ("scenarios.png", "Final rate per scenario", lambda p: figure_scenarios(res, p)),
             ("partitions.png", "Partition timelines against the unimpaired run",
              lambda p: figure_partitions(res, p))]
    drawn = []
    for name, title, draw in plots:
        draw(figs / name)
        if (figs / name).exists():
            drawn.append((name, title))
    return drawn


def check_report_path(out: Path) -> None:
    """Refuse a report path that cannot be written, before anything runs: a directory, a
    path under a regular file, no suffix (its figures' folder, ``out`` without its suffix,
    would be the report itself) or a figures' folder that is a file."""
    out = Path(out)
    figs = out.with_suffix("")
    if out.is_dir():
        raise StudyError(f"{out} is a directory: name the report's file, e.g. "
                         f"{out / 'report.md'}")
    above = next((p for p in out.parents if p.exists()), None)
    if above is not None and not above.is_dir():
        raise StudyError(f"{above} is not a directory, so {out} cannot be written")
    if figs == out:
        raise StudyError(f"{out} has no suffix: its figures go to the folder {out} without "
                         f"its suffix, which would be the report itself; name it e.g. {out}.md")
    if figs.exists() and not figs.is_dir():
        raise StudyError(f"{figs} is not a directory: the figures of {out} go to a folder of "
                         f"that name")


def write_report(results: Path, out: Path | None = None) -> Path:
    """Write the report of the study in ``results`` to ``out`` (default
    :func:`default_report`; figures in ``out``'s stem folder beside it;
    :func:`check_report_path` first); returns ``out``."""
    out = Path(out) if out is not None else default_report(results)
    check_report_path(out)
    res = load_results(Path(results))
    figs = out.with_suffix("")
    s = res.study
    pairs = all_comparisons(res)
    rel = figs.name
    drawn = draw_figures(res, pairs, figs)
    lines = [
        "# The communication-constraint study",
        "",
        f"Generated by `swarmrt report {results}"
        f"{'' if out == default_report(results) else f' --out {out}'}` from `swarmrt study "
        f"{s['config']}` "
        f"(both at once: `swarmrt study {s['config']} --report {out}`): "
        f"{len(res.runs)} runs, {s['episodes']} episodes per cell (seeds {s['seed']}.."
        f"{s['seed'] + s['episodes'] - 1}, the same in every cell), {s['steps']} steps each, "
        f"methods {', '.join(s['methods'])} in environments {', '.join(s['envs'])}, on the "
        "batched fast path (impaired exactly as the in-process and distributed runtimes). "
        + sessions_text(res),
        "",
        *partial_text(res),
        "## Conditions",
        "",
        *conditions_text(res),
        "",
        "## Findings (computed from the tables below)",
        "",
        *[f"- {f}" for f in findings(res, pairs)],
        "",
    ]
    if res.left_out:
        lines += [f"{res.left_out} other run files in `{results}` (seeds outside "
                  f"{s['seed']}..{s['seed'] + s['episodes'] - 1}, or cells this study does "
                  "not have) are not counted.", ""]
    if res.unreadable:
        lines += [f"{len(res.unreadable)} run files could not be read and are not counted: "
                  + ", ".join(f"`{u}`" for u in res.unreadable[:20]), ""]
    lines += ["## Figures", ""]
    for name, title in drawn:
        lines += [f"### {title}", "", f"![{title}]({rel}/{name})", ""]
    lines += ["## Unimpaired runs and references", "",
              "Steps to 50 %: the median over the episodes that reached 50 %, and how many of "
              "the n did (– when none did).", "", *reference_table(res), ""]
    for env in s["envs"]:
        lines += [f"## The grid, Environment {env}", "",
                  "R(T) in %; B - A (C - B): difference of the medians in points; p: "
                  "two-sided Mann-Whitney U of B's final rates against A's (C's against B's), "
                  "and Holm-corrected over the environment's grid; dropped: the share of "
                  "radio copies the impairment dropped; branches and merges: means per "
                  "episode of Method B.", "",
                  *grid_table(res, pairs, env), ""]
    if s["scenarios"]:
        lines += ["## Scenarios", "",
                  "Change: median over seeds of R(T) under the scenario minus R(T) of the "
                  "unimpaired run of the same seed; p: Wilcoxon signed rank of those pairs. "
                  "Robots lost: robots in a swarm when the window opens that the system "
                  "agent's table had out of every swarm at some step of it; rejoin: steps "
                  "after the window until such a robot is in a swarm again; events: mean per "
                  "episode during the window.", "", *scenario_table(res), ""]
    lines += ["## Method", "",
              "Every cell ran on the batched fast path, whose radio keeps each receiver's "
              "view of each key and decides every copy with the same counter-based function "
              "as the in-process and distributed runtimes (tests/test_runners.py checks "
              "fast == inproc step for step under loss, delay, bursts, partitions and the "
              "geometry radio). Medians and quartiles interpolate between order statistics; "
              "Mann-Whitney U is exact without ties up to 20 per sample, else "
              "tie-corrected normal; Holm controls the family-wise error over a grid.", ""]
    write_atomic(out, "\n".join(lines))
    return out
