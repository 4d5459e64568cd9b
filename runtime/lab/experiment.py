"""``swarmrt experiment``: methods x environments x episodes, in parallel, resumable.

An experiment config is a run config (every section of :mod:`swarmrt.runtime.config`, applied to
every run) plus an ``[experiment]`` table:

- ``methods``: list of methods (``A``, ``B``, ``C``, ``random``, ``levy``, ``frontier``),
  required;
- ``envs``: list of environments (``A``, ``B``, ``C``, ``cave:SEED`` or a map file), required;
- ``episodes``: episodes per method x environment, required;
- ``seed``: episode k (0-based) uses seed + k, the same seeds for every method and
  environment (a paired design); default 1000;
- ``out``: output directory, relative to the current directory; default
  ``results/<config file stem>``;
- ``steps``: episode length T (or ``[run] steps``; not both); default ``[run]``'s default;
- ``batch``: most episodes one worker task steps together in one batched
  :class:`swarmrt.runtime.episode.fast.FastRunner`; default 20.

Every run uses the fast path (the reference methods' runner for ``levy`` and ``frontier``),
with any ``[[impairment]]`` the config has; ``[run]`` must not set ``method``, ``env`` or
``seed`` (the experiment sets them per run). A ``[policy] file`` is relative to the config
file (:func:`~swarmrt.runtime.config.resolve_policy_file`). An experiment of more than
:data:`~swarmrt.runtime.lab.checks.MAX_RUNS` runs (episodes x methods x environments) or
:data:`~swarmrt.runtime.lab.checks.MAX_WORLD_STEPS` world-steps is refused before anything
runs.

Outputs in OUT:

- ``runs/<env>-<method>-<seed>.json``: one finished run (its result, its coverage curve as
  explored cells per step, the hash of its effective config), written atomically by the
  worker as soon as its batch ends; ``runs/<env>-<method>-<seed>.npz`` holds the trajectory
  of the first episode of each method x environment, for Fig. 7;
- ``experiment.json``: the effective config and its hash per environment x method, and the
  :func:`~swarmrt.runtime.lab.manifest.code_fingerprint` of the code that made the runs;
- ``runs.csv`` (one row per run), ``summary.json``, ``summary.md`` (see :func:`summarise`);
- ``fig6_final_rates.png``, ``fig6_progress.png``, ``fig7_<env>_<method>.png``.

Resuming: a run whose json is whole (:func:`read_run`) with the same config hash is not run
again, so an interrupted experiment continues where it stopped and a finished one only redraws
its summary; a run file or first-episode trajectory that cannot be read is named on stderr and
run again. An interruption (Ctrl-C, SIGTERM, SIGHUP) says how many runs are saved
(:func:`execute`). More episodes, methods or environments extend the directory; a changed run config
(say another ``steps``, a redrawn map file: :func:`hashed_config`) into the same directory is
an error, because its runs would not be comparable with the ones already there, and so is other
code (:func:`~swarmrt.runtime.lab.manifest.code_fingerprint`, as for a study).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import multiprocessing as mp
import os
import queue as queue_module
import signal
import sys
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from swarmrt.runtime.config import (
    METHODS,
    ConfigError,
    RunConfig,
    from_dict,
    read_toml,
    resolve_policy_file,
)
from swarmrt.runtime.episode.record import EpisodeRecord
from swarmrt.runtime.files import write_atomic
from swarmrt.runtime.interrupt import stop_signals
from swarmrt.runtime.lab.checks import (
    check_envs,
    check_int,
    check_names,
    check_sweep,
    env_slug,
)
from swarmrt.runtime.lab.manifest import code_fingerprint, record_entries, recorded_entries
from swarmrt.runtime.lab.stats import mann_whitney_u, quartiles
from swarmrt.runtime.progress import Progress
from swarmrt.sim.maps import MapError, names_map_file, parse_ros_yaml, resolve_env

if TYPE_CHECKING:
    from swarmrt.runtime.episode.baselines import BaselineRunner
    from swarmrt.runtime.episode.fast import FastRunner
    from swarmrt.sim.world import World

DEFAULT_SEED = 1000
DEFAULT_BATCH = 20
BASELINE = "A"
"""The method every other method is compared with (improvement, Mann–Whitney p)."""
LEARNED_OVER = {"C": "B"}
"""A method compared with the one it adds to as well (C: the learned policy on top of B)."""
LATE_STEP = 500
"""A branch after this step is one the environment caused, not the deployment (issue 10's
target: in Environment C, branch events after step 500)."""

_EXPERIMENT_KEYS = ("methods", "envs", "episodes", "seed", "out", "steps", "batch")
_PER_RUN_KEYS = ("method", "env", "seed")
_UNHASHED = ("telemetry", "runtime")
"""Sections that cannot change a fast run's result, left out of the config hash."""

RUNS_CSV_COLUMNS = ("env", "method", "episode", "seed", "final_exploration_rate",
                    "steps_to_50", "steps_to_80", "efficiency", "collisions", "branches",
                    "merges", "final_swarms", "stalled", "stall_step", "steps", "robots",
                    "explorable_cells", "lockstep")
"""``lockstep``: "exact", or "degraded" for a run whose lockstep was broken (result.json)."""


class ExperimentError(ConfigError):
    """An experiment config that is invalid, or an output dir that holds another config."""


@dataclass(frozen=True)
class Experiment:
    """A validated experiment config."""

    source: Path
    """The config file."""
    methods: tuple[str, ...]
    envs: tuple[str, ...]
    episodes: int
    seed: int
    out: Path
    steps: int
    batch: int
    sections: dict[str, Any] = field(default_factory=dict)
    """The run-config sections of the file (TOML-shaped), applied to every run."""

    def seeds(self) -> list[int]:
        """The seed of each episode: seed + k."""
        return [self.seed + k for k in range(self.episodes)]

    def run_config(self, env: str, method: str, seed: int = 0) -> RunConfig:
        """The effective config of one run."""
        data = {name: dict(values) if isinstance(values, dict) else values
                for name, values in self.sections.items()}
        data["run"] = {**data.get("run", {}), "method": method, "env": env, "seed": seed,
                       "steps": self.steps}
        return from_dict(data)


# -- loading and validation ----------------------------------------------------------------


def run_slug(env: str, method: str, seed: int) -> str:
    """The file stem of one run: ``<env>-<method>-<seed>``."""
    return f"{env_slug(env)}-{method}-{seed}"


def _int(where: str, value: Any, lo: int, hi: int) -> int:
    return check_int(where, value, lo, hi, ExperimentError)


def _names(where: str, value: Any) -> list[str]:
    return list(check_names(where, value, error=ExperimentError))


def _check_runs(episodes: int, methods: int, envs: int, steps: int | None = None) -> None:
    check_sweep("an experiment", [(episodes, "episodes"), (methods, "methods"),
                                  (envs, "environments")], steps, ExperimentError)


def experiment_from_dict(data: dict[str, Any], source: Path, episodes: int | None = None,
                         steps: int | None = None, out: Path | None = None) -> Experiment:
    """Validate TOML-shaped experiment data; keyword arguments override the file."""
    if "experiment" not in data:
        raise ExperimentError("missing [experiment] table (methods, envs, episodes, ...)")
    exp = data["experiment"]
    if not isinstance(exp, dict):
        raise ExperimentError(f"[experiment] must be a table, got {exp!r}")
    for key in exp:
        if key not in _EXPERIMENT_KEYS:
            raise ExperimentError(f"unknown key {key!r} in [experiment]; known: "
                                  f"{', '.join(_EXPERIMENT_KEYS)}")
    for key in ("methods", "envs", "episodes"):
        if key not in exp:
            raise ExperimentError(f"[experiment] {key} is required")
    methods = _names("[experiment] methods", exp["methods"])
    for m in methods:
        if m not in METHODS:
            raise ExperimentError(f"[experiment] methods: unknown method {m!r}; expected one "
                                  f"of {', '.join(METHODS)}")
    n_episodes = _int("[experiment] episodes", exp["episodes"], 1, 100_000)
    if episodes is not None:
        n_episodes = _int("--episodes", episodes, 1, 100_000)
    if isinstance(exp["envs"], list):  # before each environment's map is made
        _check_runs(n_episodes, len(methods), len(exp["envs"]))
    envs = check_envs("[experiment] envs", exp["envs"], ExperimentError)
    seed = _int("[experiment] seed", exp.get("seed", DEFAULT_SEED), 0, 2**62)
    batch = _int("[experiment] batch", exp.get("batch", DEFAULT_BATCH), 1, 4096)
    out_value = exp.get("out", f"results/{source.stem}")
    if not isinstance(out_value, str) or not out_value.strip():
        raise ExperimentError(f"[experiment] out must be a non-empty path, got {out_value!r}")

    sections = {k: v for k, v in data.items() if k != "experiment"
                and not (k == "impairment" and v == [])}
    refuse_unused_sections(sections, "an experiment")
    sections = resolve_policy_file(sections, source, "C" in methods, ExperimentError)
    run = sections.get("run", {})
    if not isinstance(run, dict):
        raise ExperimentError(f"[run] must be a table, got {run!r}")
    for key in _PER_RUN_KEYS:
        if key in run:
            raise ExperimentError(f"[run] {key} is set per run by the experiment "
                                  f"([experiment] {key}s); remove it from [run]")
    if run.get("mode", "fast") != "fast":
        raise ExperimentError(f"[run] mode = {run['mode']!r}: experiments use the batched "
                              "fast path; remove mode or set it to 'fast'")
    if "steps" in exp and "steps" in run:
        raise ExperimentError("steps is set in both [experiment] and [run]; keep one")
    base = from_dict(sections)  # validates every section, names the key on error
    n_steps = base.run.steps
    if "steps" in exp:
        n_steps = _int("[experiment] steps", exp["steps"], 1, 10_000_000)
    if steps is not None:
        n_steps = _int("--steps", steps, 1, 10_000_000)
    _check_runs(n_episodes, len(methods), len(envs), n_steps)
    return Experiment(source=source, methods=tuple(methods), envs=tuple(envs),
                      episodes=n_episodes, seed=seed,
                      out=Path(out) if out is not None else Path(out_value),
                      steps=n_steps, batch=batch, sections=sections)


def load_experiment(path: str | Path, episodes: int | None = None, steps: int | None = None,
                    out: Path | None = None) -> Experiment:
    """Read and validate an experiment TOML file (errors name the file and the key)."""
    p = Path(path)
    data = read_toml(p, "experiment config", ExperimentError)
    try:
        return experiment_from_dict(data, p, episodes=episodes, steps=steps, out=out)
    except ConfigError as err:
        raise ExperimentError(f"{p}: {err}") from None


# -- config identity -----------------------------------------------------------------------


def refuse_unused_sections(sections: dict[str, Any], what: str,
                           error: type[ValueError] = ExperimentError) -> None:
    """``[telemetry]`` and ``[runtime]`` configure a live run's processes and recording; the
    fast runs of an experiment or a study read neither, so a table of them would be silently
    ignored."""
    unused = [name for name in _UNHASHED if name in sections]
    if unused:
        tables = ", ".join(f"[{name}]" for name in unused)
        raise error(f"{tables}: {what} runs its episodes on the fast path, which "
                              "has no processes or telemetry; remove the table")


def hashed_config(cfg: RunConfig) -> dict[str, Any]:
    """The part of a run config that decides its result, seed left out (it names the run).

    For Method C that includes the policy file's content (``policy_sha256``): a retrained
    policy in the same file changes every trajectory while the config stays the same; for an
    environment read from a map file, the map's content (``map_sha256``, :func:`map_digest`).
    The policy's path is left out: Method C's runs are known by the content, the others never
    read it, and the path as resolved depends on how the config's own path was typed."""
    data = cfg.to_dict()
    for name in (*_UNHASHED, "policy"):
        data.pop(name, None)
    data["run"] = {k: v for k, v in data["run"].items() if k != "seed"}
    if cfg.run.method == "C":
        data["policy_sha256"] = _policy_digest(cfg)
    if names_map_file(cfg.run.env):
        data["map_sha256"] = map_digest(cfg.run.env)
    return data


def map_digest(env: str) -> str:
    """sha256 of a map file's content: a ROS YAML and the image it names, or a plain image.
    A redrawn map in the same file changes every run while the config stays the same."""
    path = Path(str(env).strip())
    digest = hashlib.sha256()
    try:
        digest.update(path.read_bytes())
        if path.suffix.lower() in (".yaml", ".yml"):
            image = parse_ros_yaml(path.read_text(encoding="utf-8"), path).get("image")
            if not isinstance(image, str) or not image:
                raise ExperimentError(f"map {path}: missing key 'image'")
            digest.update(b"\0image\0" + image.encode())
            digest.update((path.parent / image).read_bytes())
    except (OSError, UnicodeDecodeError, MapError) as err:
        raise ExperimentError(f"map {env}: {getattr(err, 'strerror', None) or err}") from None
    return digest.hexdigest()[:16]


def _policy_digest(cfg: RunConfig) -> str:
    from swarmrt.agents.policy import policy_path

    path = policy_path(cfg)
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    except OSError as err:
        raise ExperimentError(f"Method C's policy {path}: {err.strerror}; train one "
                              f"(`swarmrt train`) or set [policy] file") from None


def config_hash(cfg: RunConfig) -> str:
    """A short stable hash of :func:`hashed_config`."""
    text = json.dumps(hashed_config(cfg), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


_DIGESTS = {"policy_sha256": "Method C's policy file", "map_sha256": "the map file"}
"""The file contents a config hash includes (:func:`hashed_config`), as errors name them."""


def _differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    out = []
    for section in sorted(set(old) | set(new)):
        a, b = old.get(section, {}), new.get(section, {})
        if not isinstance(a, dict) or not isinstance(b, dict):
            if a != b:
                what = _DIGESTS.get(section)
                out.append(f"{what}'s content: {section} {a!r} there, {b!r} here"
                           if what else f"[{section}]: {a!r} there, {b!r} here")
            continue
        for key in sorted(set(a) | set(b)):
            if a.get(key) != b.get(key):
                out.append(f"[{section}] {key}: {a.get(key)!r} there, {b.get(key)!r} here")
    return out


def _mismatch(out: Path, pair: str, old: dict[str, Any] | None, new: dict[str, Any]) -> str:
    diff = "; ".join(_differences(old, new)[:6]) if old is not None else "config hash differs"
    return (f"{out} already holds runs of {pair} made with a different config ({diff}). "
            f"Use another --out directory, or delete {out} to start over")


def _check_manifest(out: Path, configs: dict[str, tuple[str, dict[str, Any]]]) -> None:
    """Compare with OUT/experiment.json (the same code, the same config of every pair
    already there), then record the code and the union of the pairs."""
    path = out / "experiment.json"
    code = code_fingerprint()  # hashes the source: once
    old = recorded_entries(path, "pairs", code, ExperimentError)
    for pair, (h, data) in configs.items():
        if pair in old and old[pair]["hash"] != h:
            raise ExperimentError(_mismatch(out, pair, old[pair]["config"], data))
    record_entries(path, "pairs", code, old, configs)


# -- one worker task -----------------------------------------------------------------------


@dataclass(frozen=True)
class Task:
    """Episodes of one (env, method) stepped together in one batched FastRunner."""

    ident: int
    env: str
    method: str
    config: dict[str, Any]
    config_hash: str
    seeds: tuple[int, ...]
    episodes: tuple[int, ...]
    steps: int
    trajectory_seed: int | None
    """The seed whose trajectory is saved for Fig. 7 (the first episode), if in this task."""
    runs_dir: str

    def stems(self) -> list[str]:
        """The file stems of its runs (in ``runs_dir``)."""
        return [run_slug(self.env, self.method, seed) for seed in self.seeds]


_progress_queue: Any = None


def _init_worker(queue: Any) -> None:
    """Pool initializer: progress goes to ``queue``; Ctrl-C is the parent's to handle."""
    global _progress_queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _progress_queue = queue


def report_progress(ident: int, world_steps: int) -> None:
    """In a pool worker: tell the parent that task ``ident`` has done ``world_steps``."""
    if _progress_queue is not None:
        _progress_queue.put((ident, world_steps))


def step_batch(ident: int, config: dict[str, Any], env: str, seeds: list[int], steps: int,
               progress: Callable[[int, int], None] | None = None
               ) -> tuple[FastRunner | BaselineRunner, list[EpisodeRecord], float]:
    """Step the episodes of ``seeds`` together in one batched runner for ``steps`` steps;
    returns (runner, records, wall seconds). ``progress(ident, world-steps done)`` (default:
    the pool's queue, if any) is called every 50 steps."""
    from swarmrt.runtime.episode.baselines import batched_runner

    report = progress or report_progress
    width = len(seeds)

    def on_step(t: int, world: World, rec: EpisodeRecord, links: dict) -> None:
        if t % 50 == 0 or t == steps:
            report(ident, t * width)

    started = time.perf_counter()
    # record=True for every world: EpisodeRecord.result() derives final_swarms from the
    # recorded swarm ids, so a run must not depend on whether it shared a batch with the
    # first episode (whose trajectory is kept)
    runner = batched_runner(from_dict(config), resolve_env(env), seeds, record=True,
                            on_step=on_step)
    records = runner.run(steps)
    return runner, records, time.perf_counter() - started


def run_task(task: Task, progress: Callable[[int, int], None] | None = None) -> list[str]:
    """Run one task and write each run's files; returns the run file stems.

    ``progress(task id, world-steps done)`` is called every few steps.
    """
    runner, records, wall = step_batch(task.ident, task.config, task.env, list(task.seeds),
                                       task.steps, progress)
    runs_dir = Path(task.runs_dir)
    stems = []
    for w, (rec, seed, episode) in enumerate(zip(records, task.seeds, task.episodes,
                                                 strict=True)):
        stem = run_slug(task.env, task.method, seed)
        if seed == task.trajectory_seed:
            _save_trajectory(runs_dir / f"{stem}.npz", rec, runner.world.explored_mask(w))
        result = rec.result()
        result["env"] = task.env
        doc = {"env": task.env, "method": task.method, "episode": episode, "seed": seed,
               "config_hash": task.config_hash, "result": result,
               "explored": [int(c) for c in rec.explored],
               "events": [{"step": int(e["step"]), "kind": e["kind"], "swarm": e.get("swarm")}
                          for e in rec.events],
               "batch": {"size": len(task.seeds), "wall_seconds": round(wall, 3)}}
        write_atomic(runs_dir / f"{stem}.json", json.dumps(doc) + "\n")
        stems.append(stem)
    return stems


def _save_trajectory(path: Path, rec: EpisodeRecord, explored: np.ndarray) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, positions=np.stack(rec.positions),
                        swarm_ids=np.stack(rec.swarm_ids), leaders=np.stack(rec.leaders),
                        explored_mask=explored, explored=np.asarray(rec.explored),
                        meta=np.array(json.dumps(
                            {"env": rec.env, "method": rec.method, "mode": rec.mode,
                             "seed": rec.seed, "robots": rec.robots,
                             "n_explorable": rec.n_explorable, "events": rec.events})))
    write_atomic(path, buf.getvalue())


def load_trajectory(path: Path) -> tuple[EpisodeRecord, np.ndarray]:
    """The record (with trajectories) and final explored mask saved for a first episode."""
    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        rec = EpisodeRecord(meta["env"], meta["method"], meta["mode"], meta["seed"],
                            meta["robots"], meta["n_explorable"],
                            explored=z["explored"].tolist(), events=meta["events"],
                            positions=list(z["positions"]), swarm_ids=list(z["swarm_ids"]),
                            leaders=list(z["leaders"]))
        return rec, z["explored_mask"]


# -- planning and running ------------------------------------------------------------------


RUN_KEYS = ("env", "method", "seed", "config_hash", "result", "explored")
"""The keys of an experiment's run file (:func:`run_task`) that its summary reads."""
_RUN_TYPES: dict[str, type] = {
    "env": str, "method": str, "condition": str, "config_hash": str, "seed": int,
    "result": dict, "explored": list, "timeline": dict, "partition": dict}
_RESULT_NUMBERS = ("final_exploration_rate", "efficiency", "collisions", "branches", "merges",
                   "explorable_cells")
_RESULT_STEPS = ("steps_to_50", "steps_to_80")
"""What a run file's keys hold, and the numbers and steps (or null) of its result that the
summaries and the report read."""


def run_problem(doc: Any, keys: tuple[str, ...]) -> str | None:
    """What keeps ``doc`` from being a whole run file with ``keys`` (None: nothing): a
    missing key, a value of the wrong type, a result without its numbers."""
    if not isinstance(doc, dict):
        return "not a JSON object"
    for key in keys:
        if key not in doc:
            return f"no {key!r}"
        kind = _RUN_TYPES.get(key, object)
        if isinstance(doc[key], bool) or not isinstance(doc[key], kind):
            return f"{key!r} is not of type {kind.__name__}"
    result = doc.get("result", {})
    for key in _RESULT_NUMBERS:
        value = result.get(key)
        if isinstance(value, bool) or not isinstance(value, int | float) or \
                not math.isfinite(value):
            return f"result {key!r} is not a number"
    for key in _RESULT_STEPS:
        if result.get(key) is not None and (isinstance(result[key], bool)
                                            or not isinstance(result[key], int)):
            return f"result {key!r} is neither a step nor null"
    return None


def read_run(path: Path, keys: tuple[str, ...] = RUN_KEYS) -> tuple[dict[str, Any] | None, str]:
    """A run file's document and "", or None and why it is not a whole run
    (:func:`run_problem`): the one rule by which a resumed experiment or study counts a run
    as done and a report or summary reads it."""
    try:
        doc = json.loads(path.read_text())
    except OSError as err:
        return None, err.strerror or str(err)
    except ValueError:  # not JSON, not UTF-8
        return None, "not JSON"
    problem = run_problem(doc, keys)
    return (None, problem) if problem else (doc, "")


def _finished(path: Path, expected_hash: str, out: Path, pair: str,
              keys: tuple[str, ...] = RUN_KEYS, stream: TextIO | None = None) -> bool:
    """Whether the run file ``path`` is a whole run of the config hashed ``expected_hash``
    (another config's: an error). One that cannot be read is not done: it is named on
    ``stream`` (default stderr) and run again."""
    if not path.exists():
        return False
    doc, why = read_run(path, keys)
    if doc is None:
        _rerun_note(path, why, stream)
        return False
    if doc["config_hash"] != expected_hash:
        raise ExperimentError(_mismatch(out, pair, None, {}))
    return True


def _rerun_note(path: Path, why: str, stream: TextIO | None = None) -> None:
    print(f"{path}: unreadable ({why}); running it again",
          file=stream if stream is not None else sys.stderr)


def trajectory_problem(path: Path) -> str | None:
    """Why the Fig. 7 trajectory ``path`` cannot be loaded (None: it can)."""
    try:
        load_trajectory(path)
    except FileNotFoundError:
        return "missing"
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as err:
        return f"{type(err).__name__}: {err}"
    return None


def batch_size(pending: int, workers: int, most: int) -> int:
    """Episodes per task: at most ``most``, and few enough that ``workers`` share the
    ``pending`` runs."""
    return max(1, min(most, math.ceil(pending / max(workers, 1)))) if pending else most


def split_runs(seeds: list[tuple[int, int]], batch: int) -> list[list[tuple[int, int]]]:
    """Split into the fewest chunks of at most ``batch``, of nearly equal sizes."""
    if not seeds:
        return []
    k = math.ceil(len(seeds) / batch)
    size = math.ceil(len(seeds) / k)
    return [seeds[i : i + size] for i in range(0, len(seeds), size)]


def plan_tasks(exp: Experiment, workers: int, stream: TextIO | None = None
               ) -> tuple[list[Task], int]:
    """The tasks still to run and the number of runs already finished.

    Checks OUT against the experiment's configs first (an error if they differ); a run file
    or trajectory that cannot be read is named on ``stream`` (default stderr) and run again.
    """
    runs_dir = exp.out / "runs"
    pairs = []
    for env in exp.envs:
        for method in exp.methods:
            cfg = exp.run_config(env, method)
            pairs.append((env, method, cfg, config_hash(cfg)))
    exp.out.mkdir(parents=True, exist_ok=True)
    _check_manifest(exp.out, {f"{e}-{m}": (h, hashed_config(c)) for e, m, c, h in pairs})
    todo: dict[tuple[str, str], list[tuple[int, int]]] = {}
    done = 0
    for env, method, _, h in pairs:
        todo[(env, method)] = []
        for k, seed in enumerate(exp.seeds()):
            stem = run_slug(env, method, seed)
            ok = _finished(runs_dir / f"{stem}.json", h, exp.out, f"{env}-{method}",
                           stream=stream)
            if ok and k == 0:  # its Fig. 7 trajectory, else run it again
                why = trajectory_problem(runs_dir / f"{stem}.npz")
                if why is not None:
                    ok = False
                    if why != "missing":
                        _rerun_note(runs_dir / f"{stem}.npz", why, stream)
            if ok:
                done += 1
            else:
                todo[(env, method)].append((k, seed))
    batch = batch_size(sum(len(v) for v in todo.values()), workers, exp.batch)
    tasks = []
    for env, method, cfg, h in pairs:
        cfg_dict = cfg.to_dict()
        for chunk in split_runs(todo[(env, method)], batch):
            seeds = tuple(s for _, s in chunk)
            tasks.append(Task(len(tasks), env, method, cfg_dict, h, seeds,
                              tuple(k for k, _ in chunk), exp.steps,
                              exp.seed if exp.seed in seeds else None, str(runs_dir)))
    tasks.sort(key=lambda t: -len(t.seeds))
    return tasks, done


class RunProgress:
    """World-steps done per task, and runs written, shown as one :class:`Progress`."""

    def __init__(self, total_runs: int, done_runs: int, total_work: int,
                 stream: TextIO | None = None,
                 desc: str = "experiment") -> None:
        self.total_runs = total_runs
        self.done_runs = done_runs
        self.work: dict[int, int] = {}
        self.display = Progress(total_work, desc, "step", stream=stream)
        self.display.update_to(0, runs=self._runs())

    def _runs(self) -> str:
        return f"{self.done_runs}/{self.total_runs}"

    def advance(self, task: int, work: int) -> None:
        """Task ``task`` has done ``work`` world-steps so far."""
        self.work[task] = work
        self.display.update_to(sum(self.work.values()), runs=self._runs())

    def finish_runs(self, n: int) -> None:
        """``n`` more runs are written."""
        self.done_runs += n
        self.display.update_to(self.display.done, runs=self._runs())

    def close(self) -> None:
        """End the display."""
        self.display.close()


def execute(tasks: list, workers: int, bar: RunProgress, out: Path, total: int, done: int,
            work: Callable[..., list[str]] = run_task, keys: tuple[str, ...] = RUN_KEYS
            ) -> None:
    """:func:`_execute`; when a signal stops it (Ctrl-C, SIGTERM, SIGHUP: :func:`stop_signals`),
    the interruption's ``detail`` says how many of the ``total`` runs are saved in ``out``
    (the ``done`` ones and the whole run files of ``tasks`` now on disk) and that the same
    command resumes the rest."""
    try:
        with stop_signals():
            _execute(tasks, workers, bar, work)
    except KeyboardInterrupt as err:
        saved = done + sum(read_run(Path(t.runs_dir) / f"{stem}.json", keys)[0] is not None
                           for t in tasks for stem in t.stems())
        err.detail = (f"{saved} of {total} runs saved in {out} (a batch still "
                      f"stepping keeps none of its runs); the same command resumes the rest")
        raise


def _execute(tasks: list, workers: int, bar: RunProgress,
             work: Callable[..., list[str]] = run_task) -> None:
    """Run ``work(task)`` for every task, in a pool of ``workers`` processes (or here); the
    pool's exit on an interruption terminates its workers, so none runs on without us."""
    if workers <= 1 or len(tasks) == 1:
        for task in tasks:
            bar.finish_runs(len(work(task, bar.advance)))
        return
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    with ctx.Pool(min(workers, len(tasks)), initializer=_init_worker,
                  initargs=(queue,)) as pool:
        pending = {t.ident: pool.apply_async(work, (t,)) for t in tasks}
        while pending:
            try:
                ident, steps = queue.get(timeout=0.2)
                bar.advance(ident, steps)
                while True:  # drain what else has arrived, then redraw
                    ident, steps = queue.get_nowait()
                    bar.advance(ident, steps)
            except queue_module.Empty:
                pass
            for ident in [i for i, r in pending.items() if r.ready()]:
                bar.finish_runs(len(pending.pop(ident).get()))  # re-raises a worker's error


def run_experiment(config_path: str | Path, out: Path | None = None, workers: int | None = None,
                   episodes: int | None = None, steps: int | None = None,
                   progress_stream: TextIO | None = None) -> dict[str, Any]:
    """Run (or resume) an experiment and write its summary and figures.

    Returns ``{"out", "executed", "skipped", "wall_seconds", "summary"}``: runs executed by
    this call, runs found finished, and the summary of :func:`summarise`.
    """
    exp = load_experiment(config_path, episodes=episodes, steps=steps, out=out)
    workers = workers if workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ExperimentError(f"--workers must be at least 1, got {workers}")
    started = time.perf_counter()
    stream = progress_stream if progress_stream is not None else sys.stderr
    tasks, done = plan_tasks(exp, workers, stream)
    total = len(exp.envs) * len(exp.methods) * exp.episodes
    executed = sum(len(t.seeds) for t in tasks)
    print(f"experiment {exp.source}: {total} runs ({len(exp.envs)} envs x "
          f"{len(exp.methods)} methods x {exp.episodes} episodes, {exp.steps} steps), "
          f"{done} already done, {executed} to run on {min(workers, max(len(tasks), 1))} "
          f"worker(s), outputs in {exp.out}", file=stream)
    if tasks:
        bar = RunProgress(total, done, sum(len(t.seeds) * t.steps for t in tasks), stream)
        try:
            execute(tasks, workers, bar, exp.out, total, done)
        finally:
            bar.close()
    wall = time.perf_counter() - started
    runs = collect_runs(exp)
    summary = summarise(exp, runs)
    summary["experiment"]["wall_seconds_this_call"] = round(wall, 2)
    write_outputs(exp, runs, summary)
    print(markdown_summary(summary), end="")
    return {"out": str(exp.out), "executed": executed, "skipped": done,
            "wall_seconds": round(wall, 2), "summary": summary}


# -- summary -------------------------------------------------------------------------------


def collect_runs(exp: Experiment) -> list[dict[str, Any]]:
    """Every run document of the experiment, in env, method, episode order (each one whole:
    :func:`read_run`)."""
    runs = []
    for env in exp.envs:
        for method in exp.methods:
            for seed in exp.seeds():
                path = exp.out / "runs" / f"{run_slug(env, method, seed)}.json"
                doc, why = read_run(path)
                if doc is None:
                    raise ExperimentError(f"{path}: unreadable ({why}); run the same command "
                                          f"again to run it again")
                runs.append(doc)
    return runs


def _median_reached(values: list[int | None]) -> dict[str, Any]:
    reached = [v for v in values if v is not None]
    return {"median": float(np.median(reached)) if reached else None,
            "reached": len(reached), "of": len(values)}


def summarise(exp: Experiment, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per environment x method: final exploration rate (mean, median, quartiles, IQR),
    improvement over A (difference of the means in points and in % of A's mean, and
    difference of the medians in points), steps to 50% / 80% (median over the episodes that
    reached it, and how many did), mean efficiency, the episodes that stalled
    (:func:`swarmrt.sim.metrics.stall_step`), the branch and merge counts per episode and
    how many episodes branched after :data:`LATE_STEP` (None for run files written before
    runs kept their events), and the two-sided Mann–Whitney U p-value against A's final
    rates."""
    by: dict[tuple[str, str], list[dict[str, Any]]] = {}
    by_run: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for run in runs:
        by.setdefault((run["env"], run["method"]), []).append(run["result"])
        by_run.setdefault((run["env"], run["method"]), []).append(run)
    envs: dict[str, dict[str, Any]] = {}
    for env in exp.envs:
        base = by.get((env, BASELINE))
        base_rates = [r["final_exploration_rate"] for r in base] if base else None
        base_mean = float(np.mean(base_rates)) if base_rates else None
        base_median = float(np.median(base_rates)) if base_rates else None
        envs[env] = {}
        for method in exp.methods:
            results = by[(env, method)]
            rates = [r["final_exploration_rate"] for r in results]
            q1, med, q3 = quartiles(rates)
            mean = float(np.mean(rates))
            row: dict[str, Any] = {
                "n": len(rates),
                "degraded": sum(r.get("lockstep", "exact") != "exact" for r in results),
                "final_rate": {"mean": mean, "median": med, "q1": q1, "q3": q3,
                               "iqr": q3 - q1, "min": float(min(rates)),
                               "max": float(max(rates))},
                "steps_to_50": _median_reached([r["steps_to_50"] for r in results]),
                "steps_to_80": _median_reached([r["steps_to_80"] for r in results]),
                "efficiency_mean": float(np.mean([r["efficiency"] for r in results])),
                "collisions_mean": float(np.mean([r["collisions"] for r in results])),
                "branches_mean": float(np.mean([r["branches"] for r in results])),
                "merges_mean": float(np.mean([r["merges"] for r in results])),
                "stalled": sum(bool(r.get("stalled")) for r in results),
                "branches_per_episode": [int(r["branches"]) for r in results],
                "merges_per_episode": [int(r["merges"]) for r in results],
                "episodes_with_late_branch": None if not all("events" in run for run in
                                                             by_run[(env, method)])
                else sum(any(e["kind"] == "branch" and e["step"] > LATE_STEP
                             for e in run["events"]) for run in by_run[(env, method)]),
                "improvement_points": None, "improvement_percent": None,
                "median_improvement_points": None,
                "mann_whitney_vs_A": None,
                "vs_added_to": None,
            }
            if base_rates is not None and method != BASELINE:
                row["improvement_points"] = (mean - base_mean) * 100.0
                row["improvement_percent"] = ((mean - base_mean) / base_mean * 100.0
                                              if base_mean else None)
                row["median_improvement_points"] = (med - base_median) * 100.0
                test = mann_whitney_u(rates, base_rates)
                row["mann_whitney_vs_A"] = {"u": test.u, "p": test.p, "method": test.method}
            over = LEARNED_OVER.get(method)
            if over is not None and by.get((env, over)):
                row["vs_added_to"] = versus(results, by[(env, over)], over, exp.steps)
            envs[env][method] = row
    hashes = {f"{e}-{m}": config_hash(exp.run_config(e, m)) for e in exp.envs
              for m in exp.methods}
    return {"experiment": {"config": str(exp.source), "methods": list(exp.methods),
                           "envs": list(exp.envs), "episodes": exp.episodes,
                           "seeds": [exp.seed, exp.seed + exp.episodes - 1],
                           "steps": exp.steps, "config_hashes": hashes},
            "environments": envs}


def versus(results: list[dict[str, Any]], other: list[dict[str, Any]], name: str,
           steps: int) -> dict[str, Any]:
    """One method's runs against another's (``name``): the differences of the means and of
    the medians of R(T) in points, and two-sided Mann-Whitney U p-values of R(T) and of the
    steps to 50 % (an episode that never reached 50 % counts as ``steps + 1``)."""
    rates = [r["final_exploration_rate"] for r in results]
    base = [r["final_exploration_rate"] for r in other]

    def t50(rows: list[dict[str, Any]]) -> list[int]:
        return [steps + 1 if r["steps_to_50"] is None else r["steps_to_50"] for r in rows]

    mine, theirs = t50(results), t50(other)
    t50_p = (None if set(mine) == set(theirs) == {steps + 1}
             else mann_whitney_u(mine, theirs).p)
    return {"method": name, "points": (float(np.mean(rates)) - float(np.mean(base))) * 100.0,
            "median_points": (float(np.median(rates)) - float(np.median(base))) * 100.0,
            "p": mann_whitney_u(rates, base).p, "t50_p": t50_p}


def percent(x: float | None, digits: int = 1, unit: str = "%") -> str:
    """A rate as the lab's tables print it: ``0.1234`` -> ``12.3%`` (``digits`` decimals;
    ``unit=""`` for a column whose header carries the %), None -> ``–``."""
    return "–" if x is None else f"{x * 100:.{digits}f}{unit}"


def _steps(s: dict[str, Any]) -> str:
    if s["median"] is None:
        return f"– (0/{s['of']})"
    return f"{s['median']:.0f} ({s['reached']}/{s['of']})"


def _n(row: dict[str, Any]) -> str:
    degraded = row.get("degraded", 0)
    return f"{row['n']} ({degraded} degraded)" if degraded else str(row["n"])


def markdown_summary(summary: dict[str, Any]) -> str:
    """summary.md: one table row per environment x method."""
    e = summary["experiment"]
    lines = [
        f"# Experiment {e['config']}",
        "",
        f"{e['episodes']} episodes per environment x method (seeds {e['seeds'][0]}.."
        f"{e['seeds'][1]}, the same for every method), {e['steps']} steps each.",
        "",
        "| Env | Method | n | Mean R(T) | Median | IQR (Q1–Q3) | vs A, means (points) "
        "| vs A, means (%) | vs A, medians (points) | p (MWU vs A) | Steps to 50% "
        "| Steps to 80% | Efficiency (1/step) | Stalled |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for env, methods in summary["environments"].items():
        for method, r in methods.items():
            f = r["final_rate"]
            pts = "–" if r["improvement_points"] is None else f"{r['improvement_points']:+.1f}"
            rel = ("–" if r["improvement_percent"] is None
                   else f"{r['improvement_percent']:+.1f}%")
            med_pts = ("–" if r["median_improvement_points"] is None
                       else f"{r['median_improvement_points']:+.1f}")
            mw = r["mann_whitney_vs_A"]
            p = "–" if mw is None else f"{mw['p']:.2g} ({mw['method']})"
            lines.append(
                f"| {env} | {method} | {_n(r)} | {percent(f['mean'])} | "
                f"{percent(f['median'])} | "
                f"{f['iqr'] * 100:.1f} ({percent(f['q1'])}–{percent(f['q3'])}) | {pts} | {rel} | "
                f"{med_pts} | {p} | {_steps(r['steps_to_50'])} | {_steps(r['steps_to_80'])} | "
                f"{r['efficiency_mean']:.3g} | {r['stalled']}/{r['n']} |")
    lines += [
        "",
        "n: runs; a degraded run (result.json lockstep) is not the exact result of its seed, "
        "and is counted here. "
        "R(T): final exploration rate (eq. 9). IQR in points. vs A: difference of the means, in "
        "points and in % of A's mean, and difference of the medians, in points. p: two-sided "
        "Mann–Whitney U of the final rates against A's (exact without ties and n <= 20, else "
        "tie-corrected normal approximation). Steps to 50% / 80%: median over the episodes "
        "that reached it (how many did). Efficiency: mean of R(T)/T (eq. 10). Stalled: "
        "episodes in which R grew by less than 0.5 points over some 500 steps while below 80%.",
        "",
    ]
    return "\n".join(lines)


def runs_csv(runs: list[dict[str, Any]], first_seed: int) -> str:
    """runs.csv: one row per run, columns :data:`RUNS_CSV_COLUMNS`. ``episode`` is the run's
    index in this experiment, ``seed - first_seed`` (episode k uses seed + k), not the one
    in its file: a run reused from an experiment with another first seed keeps that one."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(RUNS_CSV_COLUMNS)
    for run in runs:
        r = run["result"]
        row = {**r, "env": run["env"], "method": run["method"],
               "episode": int(run["seed"]) - first_seed, "seed": run["seed"]}
        w.writerow(["" if row.get(c) is None else row.get(c) for c in RUNS_CSV_COLUMNS])
    return buf.getvalue()


def write_outputs(exp: Experiment, runs: list[dict[str, Any]], summary: dict[str, Any]) -> None:
    """runs.csv, summary.json, summary.md and the figures."""
    from swarmrt.runtime.lab.figures import (
        event_timeline,
        final_maps,
        final_rates_boxplot,
        progress_bands,
    )

    out = exp.out
    write_atomic(out / "runs.csv", runs_csv(runs, exp.seed))
    write_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    write_atomic(out / "summary.md", markdown_summary(summary))
    finals: dict[str, dict[str, list[float]]] = {}
    curves: dict[str, dict[str, np.ndarray]] = {}
    for run in runs:
        env, method = run["env"], run["method"]
        n = run["result"]["explorable_cells"]
        finals.setdefault(env, {}).setdefault(method, []).append(
            run["result"]["final_exploration_rate"])
        curves.setdefault(env, {}).setdefault(method, []).append(np.asarray(run["explored"]) / n)
    curves = {e: {m: np.stack(c) for m, c in ms.items()} for e, ms in curves.items()}
    final_rates_boxplot(finals, out / "fig6_final_rates.png")
    progress_bands(curves, out / "fig6_progress.png")
    maps = []
    for env in exp.envs:
        grid = resolve_env(env)
        for method in exp.methods:
            stem = run_slug(env, method, exp.seed)
            rec, mask = load_trajectory(out / "runs" / f"{stem}.npz")
            if mask.shape != grid.occupied.shape:  # the config hash covers a map's content
                raise ExperimentError(
                    f"{out / 'runs' / stem}.npz was made on a {mask.shape[0]} x "
                    f"{mask.shape[1]} map, but {env} is {grid.occupied.shape[0]} x "
                    f"{grid.occupied.shape[1]} now: use another --out directory, or delete "
                    f"{out} to start over")
            maps.append((out / f"fig7_{env_slug(env)}_{method}.png", grid, mask, rec))
    final_maps(maps)
    for env in exp.envs:
        for method in exp.methods:
            pair = [r for r in runs if r["env"] == env and r["method"] == method]
            if not all("events" in r for r in pair) or not any(r["events"] for r in pair):
                continue
            event_timeline([[(e["step"], e["kind"]) for e in r["events"]] for r in pair],
                           exp.steps, [r["seed"] for r in pair],
                           f"Method {method}, Environment {env}: branch and merge events "
                           f"({len(pair)} episodes, {exp.steps} steps)",
                           out / f"events_{env_slug(env)}_{method}.png")
