"""``swarmrt study``: the communication-constraint study - methods under radio impairment.

The paper leaves "performance under communication-constrained conditions" to future work; a
study config (``experiments/comm.toml``) says which conditions to run:

- ``[study]``: ``methods`` (the methods with agents: ``A``, ``B``, ``C``), ``envs``, ``episodes``
  per cell, ``seed`` (episode k uses seed + k, the same for every cell: a paired design),
  ``steps``, ``out`` (default ``results/<stem>``), ``batch`` (most episodes one task steps
  together), ``references`` (methods run once per environment without impairment, as
  reference lines: ``random``, ``levy``, ``frontier``; default none; a base
  ``[[impairment]]`` applies to the methods' runs only);
- ``[study.grid]``: ``loss`` (rates), ``delay`` (steps), ``bursty`` (false: i.i.d. loss;
  true: Gilbert-Elliott bursts with the same long-run rate) and ``burst_length`` (mean steps
  of a bad burst, default 10): every combination is a *grid* condition on every radio link
  (``loss 0, bursty`` is the same as ``loss 0`` and is run once);
- ``[[study.scenario]]``: ``name`` and ``config``, a run-config file (relative to the study
  config) whose ``[[impairment]]`` rules (and any other sections) make one *scenario*: the
  geometry radio, or a partition. A scenario's *window* is from the earliest ``from_step`` to
  the latest ``to_step`` of its partition rules;
- any other run-config section applies to every run; a ``[policy] file`` (here or in a
  scenario's config) is relative to the file that names it
  (:func:`~swarmrt.runtime.config.resolve_policy_file`).

A study of more than :data:`~swarmrt.runtime.lab.checks.MAX_RUNS` runs (episodes x
conditions x environments x methods, plus the references') or
:data:`~swarmrt.runtime.lab.checks.MAX_WORLD_STEPS` world-steps is refused before its
conditions are made.

A *cell* is (condition, environment, method); every run is the fast path
(:func:`swarmrt.runtime.episode.baselines.batched_runner`), impaired where the condition says.
Outputs in OUT: ``study.json`` (the study and every cell's config hash) and
``runs/<condition>/<env>-<method>-<seed>.json``, one per finished run, written atomically:
the result (final rate, steps to 50 %/80 %, branches, merges, collisions, message accounting)
and, for the unimpaired cells and the scenarios, the timelines (explored cells and swarm
count per step, the events) and the partition measures of every scenario window
(:func:`partition_measures`). ``swarmrt report`` turns them into a report (OUT/report.md, or
e.g. docs/study.md; :mod:`swarmrt.runtime.lab.report`).

Resuming: a run whose file is whole (:func:`read_study_run`, the rule the report reads by)
with the same config hash is not run again; one that is not is named on stderr and run again.
A changed cell config into the same OUT is an error (its runs would not compare with those
there), and so is changed code (:func:`~swarmrt.runtime.lab.manifest.code_fingerprint` of the
sim, agents, runners and radio, in study.json). A study with two cells of one name (grid losses
that print alike, a scenario named as a grid cell: :func:`check_condition_names`) or two
environments of one file name is refused before anything runs: their runs would overwrite
each other's.
``--estimate`` times one batch of each cost class (the unimpaired cells and references to the
end, the others for a prefix of the steps scaled by their unimpaired cell's profile) and
extrapolates the sweep's time (:func:`estimate_sweep`).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from swarmrt.runtime.bus.impairment import ConfigError as RuleError
from swarmrt.runtime.bus.impairment import parse_rules
from swarmrt.runtime.config import (
    BASELINES,
    METHODS,
    ConfigError,
    RunConfig,
    from_dict,
    read_toml,
    resolve_policy_file,
)
from swarmrt.runtime.episode.record import EpisodeRecord
from swarmrt.runtime.files import write_atomic
from swarmrt.runtime.lab.checks import (
    check_envs,
    check_int,
    check_names,
    check_numbers,
    check_sweep,
)
from swarmrt.runtime.lab.experiment import (
    RunProgress,
    _finished,
    batch_size,
    config_hash,
    env_slug,
    execute,
    hashed_config,
    read_run,
    refuse_unused_sections,
    run_slug,
    split_runs,
    step_batch,
)
from swarmrt.runtime.lab.manifest import code_fingerprint, record_entries, recorded_entries
from swarmrt.sim.maps import resolve_env

REFERENCES = ("random", *BASELINES)
"""Methods a study may run as unimpaired reference lines."""
DEFAULT_BURST_LENGTH = 10
DEFAULT_FRACTION = 0.1
"""The share of an episode's steps ``--estimate`` times for the impaired classes."""
_STUDY_KEYS = ("methods", "envs", "episodes", "seed", "out", "steps", "batch", "references",
               "grid", "scenario")
_GRID_KEYS = ("loss", "delay", "bursty", "burst_length")
_SCENARIO_KEYS = ("name", "config")
CLEAN = "clean"
"""The condition without impairment (the grid's loss 0, delay 0 cell)."""


class StudyError(ConfigError):
    """A study config that is invalid, or an output dir that holds another study."""


# -- the study and its conditions ----------------------------------------------------------


@dataclass(frozen=True)
class Condition:
    """One radio condition: the run-config sections it adds to every run of its cells."""

    slug: str
    """Its name in file paths and tables, e.g. ``loss0.3-delay5-burst`` or a scenario name."""
    kind: str
    """``grid``, ``scenario`` or ``reference`` (``clean`` is the grid's unimpaired cell)."""
    sections: dict[str, Any]
    loss: float = 0.0
    delay: int = 0
    bursty: bool = False
    window: tuple[int, int] | None = None
    """A scenario's impairment window [from, to) of its partition rules."""

    @property
    def timelines(self) -> bool:
        """Whether its runs keep timelines (:func:`keeps_timelines`)."""
        return keeps_timelines(self.kind, self.slug)


def keeps_timelines(kind: str, slug: str) -> bool:
    """Whether the runs of a condition keep timelines: the unimpaired cells (the grid's
    clean one and the references) and the scenarios."""
    return kind != "grid" or slug == CLEAN


@dataclass(frozen=True)
class Cell:
    """One condition x environment x method."""

    condition: Condition
    env: str
    method: str

    @property
    def label(self) -> str:
        return f"{self.condition.slug}/{env_slug(self.env)}-{self.method}"


@dataclass(frozen=True)
class Study:
    """A validated study config."""

    source: Path
    methods: tuple[str, ...]
    references: tuple[str, ...]
    envs: tuple[str, ...]
    episodes: int
    seed: int
    steps: int
    batch: int
    out: Path
    loss: tuple[float, ...]
    delay: tuple[int, ...]
    bursty: tuple[bool, ...]
    burst_length: int
    scenarios: tuple[tuple[str, dict[str, Any]], ...]
    sections: dict[str, Any] = field(default_factory=dict)
    only: tuple[str, ...] | None = None
    """The methods whose cells run now (``--methods``; None: every method). The study is
    still all of ``methods``: study.json and the report describe every one of them."""

    def seeds(self) -> list[int]:
        """The seed of each episode: seed + k."""
        return [self.seed + k for k in range(self.episodes)]

    def conditions(self) -> list[Condition]:
        """The grid's conditions (clean first), then the scenarios."""
        out = []
        for loss in self.loss:
            for delay in self.delay:
                for bursty in self.bursty:
                    if loss == 0.0 and bursty and False in self.bursty:
                        continue  # no loss: bursts or not is the same condition
                    out.append(grid_condition(loss, delay, bursty, self.burst_length))
        out.sort(key=lambda c: c.slug != CLEAN)
        for name, sections in self.scenarios:
            out.append(Condition(name, "scenario", sections, window=rule_window(sections)))
        return out

    def windows(self) -> dict[str, tuple[int, int]]:
        """Every scenario's window, by scenario name."""
        return {c.slug: c.window for c in self.conditions()
                if c.kind == "scenario" and c.window is not None}

    def cells(self) -> list[Cell]:
        """Every cell: each condition x environment x method, and the references."""
        cells = [Cell(c, env, m) for c in self.conditions() for env in self.envs
                 for m in self.methods]
        ref = Condition(CLEAN, "reference", {})
        cells += [Cell(ref, env, m) for env in self.envs for m in self.references]
        return cells

    def selected(self) -> tuple[str, ...]:
        """The methods whose cells run now (:attr:`only`, else every method)."""
        return self.methods if self.only is None else self.only

    def run_cells(self) -> list[Cell]:
        """The cells to run now: those of the :meth:`selected` methods, and the references."""
        chosen = self.selected()
        return [c for c in self.cells() if c.condition.kind == "reference" or
                c.method in chosen]

    def run_config(self, cell: Cell, seed: int = 0) -> RunConfig:
        """The effective config of one run of a cell. A reference runs without the base
        ``[[impairment]]`` too: it sends no radio messages for the rules to impair."""
        data = {name: dict(v) if isinstance(v, dict) else list(v)
                for name, v in self.sections.items()
                if not (name == "impairment" and cell.condition.kind == "reference")}
        for name, values in cell.condition.sections.items():
            if name == "impairment":
                data["impairment"] = [*data.get("impairment", []), *values]
            else:
                data[name] = {**data.get(name, {}), **values}
        data["run"] = {**data.get("run", {}), "method": cell.method, "env": cell.env,
                       "seed": seed, "steps": self.steps, "mode": "fast"}
        return from_dict(data)


def burst_rule(loss: float, burst_length: int) -> dict[str, Any]:
    """A Gilbert-Elliott chain losing everything in its Bad state, nothing in Good, whose
    long-run loss is ``loss`` and whose Bad bursts last ``burst_length`` steps on average:
    p_bad_to_good = 1 / length, p_good_to_bad = loss / (1 - loss) * p_bad_to_good."""
    p_bg = 1.0 / burst_length
    p_gb = loss / (1.0 - loss) * p_bg
    if p_gb > 1.0 + 1e-9:  # 0.9 / 0.1 is 9.000000000000002 in floating point
        raise StudyError(f"[study.grid] loss {loss} with burst_length {burst_length}: bursts "
                         f"that long cannot lose that much (p_good_to_bad = {p_gb:.2f} > 1); "
                         f"use a burst_length of at least {math.ceil(loss / (1 - loss) - 1e-9)}")
    return {"burst": {"p_good_to_bad": min(p_gb, 1.0), "p_bad_to_good": p_bg, "loss_in_good": 0.0,
                      "loss_in_bad": 1.0}}


def grid_condition(loss: float, delay: int, bursty: bool, burst_length: int) -> Condition:
    """The grid condition of (loss, delay, bursty) on every radio link."""
    rules: list[dict[str, Any]] = []
    if loss > 0.0:
        rules.append(burst_rule(loss, burst_length) if bursty else {"loss": loss})
    if delay > 0:
        rules.append({"delay": delay})
    if not rules:
        slug = CLEAN
    elif loss == 0.0:
        slug = f"loss0-delay{delay}"
    else:
        slug = f"loss{loss:g}-delay{delay}-{'burst' if bursty else 'iid'}"
    return Condition(slug, "grid", {"impairment": rules} if rules else {}, loss, delay,
                     bursty and loss > 0.0)


def rule_window(sections: dict[str, Any]) -> tuple[int, int] | None:
    """[earliest from_step, latest to_step) of a scenario's partition rules, if it has any
    that end."""
    rules = [r for r in parse_rules(sections.get("impairment", [])) if r.kind == "partition"]
    if not rules or any(r.to_step is None for r in rules):
        return None
    return min(r.from_step for r in rules), max(r.to_step for r in rules)


def _int(where: str, value: Any, lo: int, hi: int) -> int:
    return check_int(where, value, lo, hi, StudyError)


def _names(where: str, value: Any, allowed: tuple[str, ...] | None = None,
           empty: bool = False) -> tuple[str, ...]:
    return check_names(where, value, allowed, empty, StudyError)


def _numbers(where: str, value: Any, lo: float, hi: float, integer: bool) -> tuple:
    return check_numbers(where, value, lo, hi, integer, StudyError)


def _grid(data: Any) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise StudyError(f"[study.grid] must be a table, got {data!r}")
    unknown = sorted(set(data) - set(_GRID_KEYS))
    if unknown:
        raise StudyError(f"unknown key {unknown[0]!r} in [study.grid]; known: "
                         f"{', '.join(_GRID_KEYS)}")
    bursty = data.get("bursty", [False])
    if not isinstance(bursty, list) or not bursty or \
            any(not isinstance(b, bool) for b in bursty) or len(set(bursty)) != len(bursty):
        raise StudyError(f"[study.grid] bursty must be [false], [true] or [false, true], got "
                         f"{bursty!r}")
    grid = {"loss": _numbers("[study.grid] loss", data.get("loss", [0.0]), 0.0, 0.99, False),
            "delay": _numbers("[study.grid] delay", data.get("delay", [0]), 0, 10_000, True),
            "bursty": tuple(bursty),
            "burst_length": _int("[study.grid] burst_length",
                                 data.get("burst_length", DEFAULT_BURST_LENGTH), 1, 100_000)}
    if True in grid["bursty"]:
        for loss in grid["loss"]:
            if loss > 0:
                burst_rule(loss, grid["burst_length"])
    return grid


def _scenarios(data: Any, base: Path, needs_policy: bool = False
               ) -> tuple[tuple[str, dict[str, Any]], ...]:
    if not isinstance(data, list):
        raise StudyError(f"[[study.scenario]] must be a list of tables, got {data!r}")
    out = []
    for i, item in enumerate(data):
        where = f"[[study.scenario]] {i}"
        if not isinstance(item, dict) or set(item) - set(_SCENARIO_KEYS) or \
                not isinstance(item.get("name"), str) or not isinstance(item.get("config"), str):
            raise StudyError(f"{where}: expected name = \"...\" and config = \"file.toml\", got "
                             f"{item!r}")
        name = item["name"]
        if not name or any(not (ch.isalnum() or ch in "-_.") for ch in name) or name == CLEAN:
            raise StudyError(f"{where}: name {name!r} must be letters, digits, '-', '_', '.' "
                             f"and not {CLEAN!r}")
        path = base / item["config"]
        sections = read_toml(path, f"scenario {name!r} config", StudyError)
        run = sections.get("run", {})
        clash = [k for k in ("method", "env", "seed", "steps", "mode") if k in run]
        if clash:
            raise StudyError(f"{path}: [run] {clash[0]} is set by the study; remove it")
        try:
            sections = resolve_policy_file(sections, path, needs_policy)
            from_dict(sections)
            rule_window(sections)
        except (ConfigError, RuleError) as err:
            raise StudyError(f"{path}: {err}") from None
        out.append((name, sections))
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise StudyError(f"[[study.scenario]] names a scenario twice: {names}")
    return tuple(out)


def grid_size(grid: dict[str, Any]) -> int:
    """The grid's conditions (:meth:`Study.conditions` without the scenarios), counted."""
    loss, delay, bursty = grid["loss"], grid["delay"], grid["bursty"]
    both = True in bursty and False in bursty
    return len(loss) * len(delay) * len(bursty) - (len(delay) if both and 0.0 in loss else 0)


def _check_runs(episodes: int, grid: dict[str, Any], scenarios: int, envs: int,
                methods: tuple[str, ...], references: tuple[str, ...],
                steps: int | None = None) -> None:
    """Refuse a study of more runs than :data:`~swarmrt.runtime.lab.checks.MAX_RUNS` (or
    world-steps than ``MAX_WORLD_STEPS``) before its conditions are made."""
    check_sweep("a study", [(episodes, "episodes"),
                            (grid_size(grid) + scenarios, "conditions"),
                            (envs, "environments"), (len(methods), "methods")],
                steps, StudyError,
                extra=(episodes * envs * len(references), "reference runs")
                if references else None)


def study_from_dict(data: dict[str, Any], source: Path, episodes: int | None = None,
                    steps: int | None = None, out: Path | None = None,
                    only_methods: list[str] | None = None) -> Study:
    """Validate TOML-shaped study data; keyword arguments override the file (``only_methods``:
    run only these of the file's methods now; a later run with all of them resumes)."""
    study = data.get("study")
    if not isinstance(study, dict):
        raise StudyError("missing [study] table (methods, envs, episodes, grid, ...)")
    unknown = sorted(set(study) - set(_STUDY_KEYS))
    if unknown:
        raise StudyError(f"unknown key {unknown[0]!r} in [study]; known: "
                         f"{', '.join(_STUDY_KEYS)}")
    for key in ("methods", "envs", "episodes"):
        if key not in study:
            raise StudyError(f"[study] {key} is required")
    agents = tuple(m for m in METHODS if m not in REFERENCES)
    methods = _names("[study] methods", study["methods"], agents)
    if only_methods is not None:
        extra = [m for m in only_methods if m not in methods]
        if extra or not only_methods:
            raise StudyError(f"--methods {','.join(only_methods)}: each must be one of the "
                             f"study's methods ({', '.join(methods)})")
        only = tuple(m for m in methods if m in only_methods)
    else:
        only = None
    references = _names("[study] references", study.get("references", []), REFERENCES,
                        empty=True)
    n_episodes = _int("[study] episodes", study["episodes"] if episodes is None else episodes,
                      1, 100_000)
    grid = _grid(study.get("grid", {}))
    scenarios = study.get("scenario", [])
    n_scenarios = len(scenarios) if isinstance(scenarios, list) else 0
    if isinstance(study["envs"], list):  # before each environment's map is made
        _check_runs(n_episodes, grid, n_scenarios, len(study["envs"]), methods, references)
    envs = check_envs("[study] envs", study["envs"], StudyError)
    sections = {k: v for k, v in data.items() if k != "study"}
    refuse_unused_sections(sections, "a study", StudyError)
    sections = resolve_policy_file(sections, source, "C" in methods, StudyError)
    run = sections.get("run", {})
    if not isinstance(run, dict):
        raise StudyError(f"[run] must be a table, got {run!r}")
    clash = [k for k in ("method", "env", "seed", "mode") if k in run]
    if clash:
        raise StudyError(f"[run] {clash[0]} is set per run by the study; remove it")
    if "steps" in study and "steps" in run:
        raise StudyError("steps is set in both [study] and [run]; keep one")
    base = from_dict(sections)
    n_steps = _int("[study] steps", study.get("steps", base.run.steps) if steps is None
                   else steps, 1, 10_000_000)
    _check_runs(n_episodes, grid, n_scenarios, len(envs), methods, references, n_steps)
    out_value = study.get("out", f"results/{source.stem}")
    if not isinstance(out_value, str) or not out_value.strip():
        raise StudyError(f"[study] out must be a non-empty path, got {out_value!r}")
    result = Study(source=source, methods=methods, references=references, envs=envs,
                   episodes=n_episodes,
                   seed=_int("[study] seed", study.get("seed", 1000), 0, 2**62),
                   steps=n_steps, batch=_int("[study] batch", study.get("batch", 20), 1, 4096),
                   out=Path(out) if out is not None else Path(out_value),
                   loss=grid["loss"], delay=grid["delay"], bursty=grid["bursty"],
                   burst_length=grid["burst_length"],
                   scenarios=_scenarios(scenarios, source.parent, "C" in methods),
                   sections=sections, only=only)
    check_condition_names(result.conditions())
    return result


def _what(c: Condition) -> str:
    """A condition as its config gives it."""
    if c.kind == "scenario":
        return f"[[study.scenario]] {c.slug!r}"
    kind = ", bursts" if c.bursty else ", i.i.d." if c.loss > 0 else ""
    return f"the grid's loss {c.loss!r}, delay {c.delay}{kind}"


def check_condition_names(conditions: list[Condition]) -> None:
    """Refuse two conditions of one name: their runs would overwrite each other's files
    (grid losses that print alike, ``0.1`` and ``0.1000001``; a scenario named as a grid
    cell)."""
    seen: dict[str, Condition] = {}
    for c in conditions:
        if c.slug in seen:
            raise StudyError(f"{_what(seen[c.slug])} and {_what(c)} give the same cell name "
                             f"{c.slug!r}, so their runs would overwrite each other's; "
                             f"change one of them")
        seen[c.slug] = c


def load_study(path: str | Path, episodes: int | None = None, steps: int | None = None,
               out: Path | None = None, only_methods: list[str] | None = None) -> Study:
    """Read and validate a study config (errors name the file and the key)."""
    p = Path(path)
    data = read_toml(p, "study config", StudyError)
    try:
        return study_from_dict(data, p, episodes=episodes, steps=steps, out=out,
                               only_methods=only_methods)
    except (ConfigError, RuleError) as err:
        raise StudyError(f"{p}: {err}") from None


# -- measures of one run -----------------------------------------------------------------------


def swarm_counts(rec: EpisodeRecord) -> list[int]:
    """Swarms in the system agent's table at every step."""
    return [len(np.unique(ids[ids >= 0])) for ids in rec.swarm_ids]


def partition_measures(rec: EpisodeRecord, window: tuple[int, int]) -> dict[str, Any]:
    """What a partition over [start, end) did to one run, from the system agent's table.

    - ``events``: counts per kind before, during and after the window;
    - ``lost``: robots in a swarm at ``start`` that were out of every swarm at some step of
      the window (the system agent stopped hearing them, or they left);
    - ``rejoin``: for each lost robot, steps from ``end`` until it is in a swarm again (None:
      not by the end of the run; 0: already back when the window ends);
    - ``coverage``: R at the start, the end and the end of the run; ``swarms``: the swarm
      count at the same three steps.
    """
    start, end = window
    last = len(rec.swarm_ids) - 1
    start, end = min(start, last), min(end, last)
    ids = np.stack(rec.swarm_ids)
    inside = ids[start] >= 0
    out_during = (ids[start:end + 1] < 0).any(axis=0) if end >= start else np.zeros_like(inside)
    lost = np.flatnonzero(inside & out_during).tolist()
    rejoin: list[int | None] = []
    for r in lost:
        back = np.flatnonzero(ids[end:, r] >= 0)
        rejoin.append(int(back[0]) if len(back) else None)
    phases = {"before": (0, start), "during": (start, end), "after": (end, last + 1)}
    events = {name: _kinds([e for e in rec.events if lo <= e["step"] < hi])
              for name, (lo, hi) in phases.items()}
    rates = rec.rates()
    counts = swarm_counts(rec)
    return {"window": [start, end], "events": events, "lost": lost, "rejoin": rejoin,
            "coverage": [float(rates[start]), float(rates[end]), float(rates[last])],
            "swarms": [counts[start], counts[end], counts[last]]}


def _kinds(events: list[dict[str, Any]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for e in events:
        out[e["kind"]] = out.get(e["kind"], 0) + 1
    return out


def run_document(cell: Cell, rec: EpisodeRecord, episode: int, chash: str,
                 windows: dict[str, tuple[int, int]]) -> dict[str, Any]:
    """One run's file: its result, and its timelines and partition measures if it keeps
    them (the measures of its own window, or for an unimpaired run every scenario's)."""
    result = rec.result()
    result["env"] = cell.env
    doc: dict[str, Any] = {"condition": cell.condition.slug, "env": cell.env,
                           "method": cell.method, "episode": episode, "seed": rec.seed,
                           "config_hash": chash, "result": result}
    if cell.condition.timelines:
        doc["timeline"] = {"explored": [int(c) for c in rec.explored],
                           "swarms": swarm_counts(rec), "events": rec.events}
        own = cell.condition.window
        wanted = {cell.condition.slug: own} if own is not None else \
            (windows if cell.condition.slug == CLEAN else {})
        doc["partition"] = {name: partition_measures(rec, w) for name, w in wanted.items()}
    return doc


# -- planning and running ----------------------------------------------------------------------


@dataclass(frozen=True)
class StudyTask:
    """Episodes of one cell stepped together in one batched runner."""

    ident: int
    label: str
    cell: Cell
    config: dict[str, Any]
    config_hash: str
    seeds: tuple[int, ...]
    episodes: tuple[int, ...]
    steps: int
    windows: dict[str, tuple[int, int]]
    runs_dir: str

    def stems(self) -> list[str]:
        """The file stems of its runs (in ``runs_dir``)."""
        return [run_slug(self.cell.env, self.cell.method, seed) for seed in self.seeds]


RUN_KEYS = ("condition", "env", "method", "seed", "config_hash", "result")
"""The keys of every study run file (:func:`run_document`) that the report reads."""
TIMELINE_KEYS = ("timeline", "partition")
"""And of a run that keeps its timelines (:attr:`Condition.timelines`)."""


def run_keys(timelines: bool) -> tuple[str, ...]:
    """The keys a whole study run file has."""
    return RUN_KEYS + (TIMELINE_KEYS if timelines else ())


def read_study_run(path: Path, timelines: bool) -> tuple[dict[str, Any] | None, str]:
    """A study's run file and "", or None and why it is not a whole run: the one rule by
    which ``swarmrt study`` counts a run as done and ``swarmrt report`` reads it."""
    return read_run(path, run_keys(timelines))


def run_study_task(task: StudyTask, progress: Callable[[int, int], None] | None = None
                   ) -> list[str]:
    """Run one task; write each run's file; returns the run file stems."""
    _, records, _ = step_batch(task.ident, task.config, task.cell.env, list(task.seeds),
                               task.steps, progress)
    stems = []
    for rec, episode in zip(records, task.episodes, strict=True):
        stem = run_slug(task.cell.env, task.cell.method, rec.seed)
        doc = run_document(task.cell, rec, episode, task.config_hash, task.windows)
        write_atomic(Path(task.runs_dir) / f"{stem}.json", json.dumps(doc) + "\n")
        stems.append(stem)
    return stems


def _manifest(study: Study, hashes: dict[str, tuple[str, dict[str, Any]]]) -> None:
    """Compare with OUT/study.json (the same code, the same config of every cell already
    there), then record the study and the union of the cells."""
    path = study.out / "study.json"
    code = code_fingerprint()  # hashes the source: once
    old = recorded_entries(path, "cells", code, StudyError)
    for label, (h, config) in hashes.items():
        if label in old and old[label]["hash"] != h:
            what = ("another Method C policy (its file's content differs)"
                    if old[label]["config"].get("policy_sha256") != config.get("policy_sha256")
                    else "another map (the map file's content differs)"
                    if old[label]["config"].get("map_sha256") != config.get("map_sha256")
                    else "a different config")
            raise StudyError(f"{study.out} already holds runs of {label} made with {what}. "
                             f"Use another --out directory, or delete {study.out} to start "
                             f"over")
    record_entries(path, "cells", code, old, hashes, study=describe(study))


def describe(study: Study) -> dict[str, Any]:
    """The study as plain data (for study.json and the report)."""
    return {"config": str(study.source), "methods": list(study.methods),
            "references": list(study.references), "envs": list(study.envs),
            "episodes": study.episodes, "seed": study.seed, "steps": study.steps,
            "loss": list(study.loss), "delay": list(study.delay),
            "bursty": list(study.bursty), "burst_length": study.burst_length,
            "conditions": [{"slug": c.slug, "kind": c.kind, "loss": c.loss, "delay": c.delay,
                            "bursty": c.bursty, "window": c.window,
                            "impairment": c.sections.get("impairment", [])}
                           for c in study.conditions()],
            "scenarios": [name for name, _ in study.scenarios]}


def plan_study(study: Study, workers: int, stream: TextIO | None = None
               ) -> tuple[list[StudyTask], int]:
    """The tasks still to run and the number of runs already finished (checks OUT first); a
    run file that is not whole (:func:`read_study_run`) is named on ``stream`` (default
    stderr) and run again."""
    configs = [(cell, study.run_config(cell)) for cell in study.run_cells()]
    hashes = {cell.label: (config_hash(cfg), hashed_config(cfg)) for cell, cfg in configs}
    study.out.mkdir(parents=True, exist_ok=True)
    _manifest(study, hashes)
    todo: list[tuple[Cell, RunConfig, str, list[tuple[int, int]]]] = []
    done = 0
    for cell, cfg in configs:
        runs_dir = study.out / "runs" / cell.condition.slug
        h = hashes[cell.label][0]
        pending = []
        for k, seed in enumerate(study.seeds()):
            path = runs_dir / f"{run_slug(cell.env, cell.method, seed)}.json"
            if _finished(path, h, study.out, cell.label, run_keys(cell.condition.timelines),
                         stream):
                done += 1
            else:
                pending.append((k, seed))
        if pending:
            todo.append((cell, cfg, h, pending))
    batch = batch_size(sum(len(p) for *_, p in todo), workers, study.batch)
    windows = study.windows()
    tasks = []
    for cell, cfg, h, pending in todo:
        runs_dir = str(study.out / "runs" / cell.condition.slug)
        for chunk in split_runs(pending, batch):
            tasks.append(StudyTask(len(tasks), cell.label, cell, cfg.to_dict(), h,
                                   tuple(s for _, s in chunk), tuple(k for k, _ in chunk),
                                   study.steps, windows, runs_dir))
    tasks.sort(key=lambda t: -len(t.seeds))
    return tasks, done


def run_study(config_path: str | Path, out: Path | None = None, workers: int | None = None,
              episodes: int | None = None, steps: int | None = None,
              progress_stream: TextIO | None = None, only_methods: list[str] | None = None
              ) -> dict[str, Any]:
    """Run (or resume) a study; returns ``{"out", "executed", "skipped", "wall_seconds"}``.
    ``only_methods``: run the cells of these methods only (the rest on a later run)."""
    study = load_study(config_path, episodes=episodes, steps=steps, out=out,
                       only_methods=only_methods)
    workers = workers if workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise StudyError(f"--workers must be at least 1, got {workers}")
    started = time.perf_counter()
    stream = progress_stream if progress_stream is not None else sys.stderr
    tasks, done = plan_study(study, workers, stream)
    total = len(study.run_cells()) * study.episodes
    executed = sum(len(t.seeds) for t in tasks)
    now = "" if study.only is None else \
        f" (--methods {','.join(study.only)} of {', '.join(study.methods)})"
    print(f"study {study.source}: {total} runs{now} ({len(study.conditions())} conditions x "
          f"{len(study.envs)} envs x {len(study.selected())} methods + "
          f"{len(study.references)} references, {study.episodes} episodes of {study.steps} "
          f"steps), {done} already done, {executed} to run on "
          f"{min(workers, max(len(tasks), 1))} worker(s), outputs in {study.out}", file=stream)
    if tasks:
        bar = RunProgress(total, done, sum(len(t.seeds) * t.steps for t in tasks), stream,
                          desc="study")
        try:
            execute(tasks, workers, bar, study.out, total, done, run_study_task, RUN_KEYS)
        finally:
            bar.close()
    wall = time.perf_counter() - started
    if tasks:  # how long this session took, for the report (OUT/sessions.jsonl)
        load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
        with (study.out / "sessions.jsonl").open("a") as f:
            f.write(json.dumps({"executed": executed, "skipped": done,
                                "workers": min(workers, len(tasks)),
                                "wall_seconds": round(wall, 1),
                                "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                                "load_average": [round(x, 2) for x in load]}) + "\n")
    print(f"study done in {wall:.0f} s; `swarmrt report {study.out}` writes the report "
          f"({study.out / 'report.md'})", file=stream)
    return {"out": str(study.out), "executed": executed, "skipped": done,
            "wall_seconds": round(wall, 2)}


# -- how long the whole sweep takes ------------------------------------------------------------


def _cost_class(cell: Cell) -> str:
    """Cells whose world-steps cost about the same: references, the clean cells, i.i.d. loss,
    bursts, delays, and the scenarios (each its own)."""
    c = cell.condition
    if c.kind == "reference":
        kind = "reference"
    elif c.kind == "scenario":
        kind = f"scenario:{c.slug}"
    elif c.slug == CLEAN:
        kind = "clean"
    else:
        kind = ("burst" if c.bursty else "iid" if c.loss > 0 else "lossless") + \
            ("+delay" if c.delay > 0 else "")
    return f"{kind}/{cell.env}/{cell.method}"


def _timed(cfg: RunConfig, env: str, seeds: list[int], steps: int, mark: int
           ) -> tuple[float, float]:
    """Seconds to step a batched runner of ``seeds`` to step ``mark`` and to ``steps``."""
    from swarmrt.runtime.episode.baselines import batched_runner

    runner = batched_runner(cfg, resolve_env(env), seeds, record=True)
    started = time.perf_counter()
    at_mark = 0.0
    for s in range(1, steps + 1):
        runner.step()
        if s == mark:
            at_mark = time.perf_counter() - started
    runner.finish()
    return at_mark, time.perf_counter() - started


def check_fraction(fraction: float | None, estimate: bool) -> float:
    """``--fraction`` (None: :data:`DEFAULT_FRACTION`), which only ``--estimate`` reads."""
    if fraction is None:
        return DEFAULT_FRACTION
    if not estimate:
        raise StudyError(f"--fraction {fraction} is the share of the steps --estimate times; "
                         "it does nothing without --estimate")
    if not 0.0 < fraction <= 1.0:
        raise StudyError(f"--estimate fraction must be in (0, 1], got {fraction}")
    return fraction


def estimate_sweep(study: Study, workers: int = 2, fraction: float = DEFAULT_FRACTION,
                   stream: TextIO | None = None) -> dict[str, Any]:
    """How long every run of the study takes on ``workers`` cores, timed on this machine.

    The cells fall into cost classes (:func:`_cost_class`); each class is timed with one
    batch of the width the study steps together (``batch`` episodes, or fewer). A step's cost
    changes during an episode (swarms branch and merge), so only the unimpaired cell of each
    (environment, method) is timed to the end; the other classes of that pair are timed for
    the first ``fraction`` of the steps and scaled by that pair's measured ratio of whole to
    prefix time. The references (no swarms) are timed to the end. The total assumes each
    worker gets a core; what the machine's other load takes is in the rates measured here.
    """
    fraction = check_fraction(fraction, estimate=True)
    if workers < 1:
        raise StudyError(f"--workers must be at least 1, got {workers}")
    stream = stream if stream is not None else sys.stderr
    classes: dict[str, list[Cell]] = {}
    for cell in study.run_cells():
        classes.setdefault(_cost_class(cell), []).append(cell)
    width = min(study.batch, study.episodes)
    seeds = study.seeds()[:width]
    mark = max(1, math.ceil(fraction * study.steps))
    whole: dict[tuple[str, str], float] = {}  # (env, method) -> whole / prefix time
    seconds: dict[str, float] = {}
    started = time.perf_counter()
    order = sorted(classes, key=lambda name: not name.startswith(("clean/", "reference/")))
    for name in order:
        cell = classes[name][len(classes[name]) // 2]
        cfg = study.run_config(cell)
        pair = (cell.env, cell.method)
        if cell.condition.kind == "reference" or cell.condition.slug == CLEAN:
            prefix, total = _timed(cfg, cell.env, seeds, study.steps, mark)
            whole[pair] = total / prefix if prefix > 0 else study.steps / mark
            how = "whole episodes"
        else:
            prefix, _ = _timed(cfg, cell.env, seeds, mark, mark)
            total = prefix * whole.get(pair, study.steps / mark)
            how = f"first {mark} steps x {whole.get(pair, study.steps / mark):.2f}"
        seconds[name] = total / width  # one episode of the class
        print(f"  {name:<40} {width * study.steps / total:>7.0f} world-steps/s  ({how}; "
              f"cell {cell.label})", file=stream)
    episodes = {name: len(cells) * study.episodes for name, cells in classes.items()}
    estimated = sum(episodes[n] * seconds[n] for n in classes) / workers
    return {"classes": len(classes), "runs": len(study.run_cells()) * study.episodes,
            "world_steps": len(study.run_cells()) * study.episodes * study.steps,
            "workers": workers, "fraction": fraction, "batch": width,
            # three significant digits: a tiny study's estimate is well under 0.1 s
            "estimated_seconds": float(f"{estimated:.3g}"),
            "timing_seconds": round(time.perf_counter() - started, 1),
            "episode_seconds": {n: round(v, 3) for n, v in seconds.items()}}
