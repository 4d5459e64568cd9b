"""The run config: one TOML schema, validated, whose defaults reproduce Method A.

Sections and their fields are the dataclasses of the levels (documented there):

- ``[run]``: :class:`RunSection` (environment, robots, steps, seed, method, mode),
- ``[robot]``: :class:`swarmrt.sim.world.RobotSpec`,
  ``[sensors]``: :class:`swarmrt.sim.world.SensorSpec`,
- ``[individual]``, ``[swarm]``, ``[system]``: :mod:`swarmrt.agents.params`,
- ``[levy]``, ``[frontier]``: the reference methods' parameters
  (:class:`swarmrt.agents.levy.LevyParams`, :class:`swarmrt.agents.frontier.FrontierParams`),
- ``[[impairment]]``: rules of :mod:`swarmrt.runtime.bus.impairment` (a list of tables),
- ``[policy]``: :class:`PolicySection` (Method C's learned policy; a relative ``file`` is
  relative to the config file that names it, :func:`resolve_policy_file`),
- ``[telemetry]``: :class:`TelemetrySection`,
- ``[runtime]``: :class:`RuntimeSection` (distributed-mode timeouts).

A method (``A``, ``B``, ``C``, ``random``, or a reference method ``levy`` / ``frontier``) is
a preset applied before the file's own values, so a config can say ``method = "B"`` and still
override any threshold. The reference methods have no agents and no radio: they run in mode
fast only. They and ``random`` (robots that walk alone) send no radio messages, so their
configs take no ``[[impairment]]``. Unknown sections or keys, wrong types and out-of-range
values are errors that name the key.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from swarmrt.agents.frontier import FrontierParams
from swarmrt.agents.levy import LevyParams
from swarmrt.agents.params import IndividualParams, SwarmParams, SystemParams
from swarmrt.sim.maps import MapError, check_env
from swarmrt.sim.world import RobotSpec, SensorSpec

BASELINES = ("levy", "frontier")
"""Reference methods without agents or radio (runtime/episode/baselines.py; mode fast)."""
METHODS = ("A", "B", "C", "random", *BASELINES)
MODES = ("fast", "inproc", "distributed")


class ConfigError(ValueError):
    """A config value is missing, unknown, of the wrong type or out of range."""


@dataclass(frozen=True)
class RunSection:
    """What to run."""

    env: str = "A"
    """Environment: A, B, C, cave:SEED, or a map file (.yaml ROS map_server, .png)."""
    robots: int = 20
    """Number of robots (the paper: 20)."""
    steps: int = 956
    """Episode length T in steps when a config names none: the paper's rule (Method A's median
    R(T) in the middle of 50-60% in Environment A), `swarmrt calibrate --episodes 256` on the
    current dynamics, as experiments/paper.toml (docs/experiments.md). The first milestone's
    dynamics, whose leader jammed in corners, needed 2222."""
    seed: int = 0
    """Seed of every random draw of the run."""
    method: str = "A"
    """A (one swarm), B (+ branch/merge), C (B + the learned hierarchical policy), random
    (every robot walks alone), or a reference method: levy (Lévy walkers), frontier
    (coordinated frontier exploration)."""
    mode: str = "fast"
    """fast (batched arrays), inproc (roles over an in-memory bus) or distributed."""


@dataclass(frozen=True)
class PolicySection:
    """Method C's learned policy (:mod:`swarmrt.agents.policy`)."""

    file: str = ""
    """The exported policy (.npz); empty: the one shipped with swarmrt
    (swarmrt/agents/policies/method_c.npz). A relative path is relative to the config file
    that names it, else (older configs) to the current directory
    (:func:`resolve_policy_file`)."""


@dataclass(frozen=True)
class TelemetrySection:
    """Where telemetry goes."""

    rerun: str = "save"
    """save (run.rrd in the out dir), spawn, connect, web or off."""
    url: str = ""
    """Viewer URL for rerun = connect."""
    decimation: int = 1
    """Log every k-th step."""


@dataclass(frozen=True)
class RuntimeSection:
    """Distributed-mode timing (wall-clock timeouts exist only for real faults)."""

    step_timeout: float = 5.0
    """Seconds to wait for an expected message before counting it lost."""
    ready_timeout: float = 60.0
    """Seconds to wait for every process to be ready."""
    restart_crashed: bool = False
    """Restart a role process that died."""
    checkpoint_every: int = 100
    """The sim writes partial outputs every this many steps (a killed run leaves them)."""


@dataclass(frozen=True)
class RunConfig:
    """A whole run config."""

    run: RunSection = RunSection()
    robot: RobotSpec = RobotSpec()
    sensors: SensorSpec = SensorSpec()
    individual: IndividualParams = IndividualParams()
    swarm: SwarmParams = SwarmParams()
    system: SystemParams = SystemParams()
    levy: LevyParams = LevyParams()
    frontier: FrontierParams = FrontierParams()
    policy: PolicySection = PolicySection()
    telemetry: TelemetrySection = TelemetrySection()
    runtime: RuntimeSection = RuntimeSection()
    impairment: tuple[dict, ...] = field(default_factory=tuple)

    @property
    def formation(self) -> bool:
        """Whether robots are deployed as a swarm (false for the references)."""
        return self.run.method not in ("random", *BASELINES)

    def to_dict(self) -> dict[str, Any]:
        """The config as TOML-shaped plain data (round-trips through :func:`from_dict`)."""
        out: dict[str, Any] = {f.name: dataclasses.asdict(getattr(self, f.name))
                               for f in fields(self) if f.name != "impairment"}
        out["impairment"] = [dict(r) for r in self.impairment]
        return out


_SECTIONS = {f.name: f for f in fields(RunConfig)}

MAX_STEPS = 10_000_000
"""The longest episode ([run] steps): bounds any count of steps."""
MAX_BATCH = 4096
"""Most worlds one batched runner steps together (the bound of [experiment] batch; swarmrt
calibrate runs all its episodes in one): each world costs ~120 kB (Environment A, 20 robots)
plus 1 byte per map cell, and 36 bytes per step it records, so 4096 of them take ~0.5 GB."""
MAX_BATCH_CELLS = 1_000_000_000
"""Most world-cells (worlds x map cells) one batched runner holds: the explored cells of its
worlds take a byte each, 1 GB (4096 worlds of Environment C take 0.13 GB, 250 of a map of
sim.maps.MAX_MAP_CELLS all of it)."""

# Bounds per (section, key): inclusive (lo, hi); None = unbounded on that side. A seed stays
# below 2**62, as the experiment's and the study's do, so that seed + k (calibration episodes,
# batched worlds) still fits the int64 the kernels count with (2**63 passed and crashed).
_BOUNDS: dict[tuple[str, str], tuple[float | None, float | None]] = {
    ("run", "robots"): (1, 500), ("run", "steps"): (1, MAX_STEPS), ("run", "seed"): (0, 2**62),
    ("robot", "radius"): (0.005, 1.0), ("robot", "max_speed"): (0.0, 10.0),
    ("robot", "max_turn_rate"): (0.0, 100.0), ("robot", "dt"): (1e-3, 10.0),
    ("robot", "slip"): (0.0, 1.0),
    ("sensors", "ir_range"): (0.0, 5.0), ("sensors", "ir_noise"): (0.0, 1.0),
    ("sensors", "uwb_range"): (0.0, 1000.0), ("sensors", "uwb_noise"): (0.0, 10.0),
    ("sensors", "uwb_bearing_noise"): (0.0, math.pi),
    ("swarm", "sectors"): (4, 360), ("swarm", "th"): (0.0, 1.0), ("swarm", "k_e"): (0.0, 100.0),
    ("swarm", "k_e_after_stop"): (0.0, 100.0), ("swarm", "stopped_back_weight"): (0.0, 1.0),
    ("swarm", "stopped_back_cone"): (0.0, math.pi), ("swarm", "stopped_back_lift"): (1, 1000),
    ("swarm", "k_c"): (0.0, 100.0), ("swarm", "decay"): (0.0, 1.0),
    ("swarm", "memory"): (1, 4096), ("swarm", "mobility_sectors"): (4, 64),
    ("swarm", "score_smoothing"): (0.0, 1.0), ("swarm", "motion_sigma"): (1e-4, 10.0),
    ("system", "th_b"): (2, 10_000), ("system", "th_i"): (0, 10_000),
    ("system", "decision_period"): (1, 100_000), ("system", "reform_wait"): (0, 10_000_000),
    ("individual", "stop_distance"): (0.0, 1.0), ("individual", "walk_min"): (0.0, 100.0),
    ("individual", "walk_max"): (0.0, 100.0), ("individual", "cohesion_factor"): (0.0, 100.0),
    ("individual", "pdc_step"): (0.0, 10.0), ("individual", "pdc_radius"): (0.0, 10.0),
    ("individual", "pdc_clearance"): (0.0, 10.0),
    ("individual", "pdc_cohesion_gain"): (0.0, 1e6),
    ("individual", "return_spread"): (0.0, math.pi), ("individual", "path_length"): (0.0, 10.0),
    ("individual", "path_width"): (0.0, 10.0), ("individual", "member_margin"): (0.0, 10.0),
    ("individual", "yield_wait"): (0, MAX_STEPS),
    ("individual", "leader_patience"): (0, MAX_STEPS),
    ("individual", "uwb_patience"): (0, MAX_STEPS),
    ("individual", "radio_patience"): (0, MAX_STEPS),
    ("swarm", "hit_range"): (0.0, 100.0), ("swarm", "min_evidence"): (0.0, 1.0),
    ("swarm", "gather_factor"): (0.0, 100.0), ("swarm", "gather_fraction"): (0.0, 1.0),
    ("swarm", "max_hold"): (0, MAX_STEPS), ("swarm", "leader_leg"): (0.0, 10.0),
    ("swarm", "core_fraction"): (0.0, 10.0), ("swarm", "member_hit_margin"): (0.0, 10.0),
    ("swarm", "trail_length"): (0.0, 100.0),
    ("system", "alpha"): (-100.0, 100.0), ("system", "beta"): (-100.0, 100.0),
    ("system", "gamma"): (-100.0, 100.0), ("system", "good_score"): (-300.0, 300.0),
    ("system", "open_score"): (0.0, 1.0), ("system", "back_cone"): (0.0, math.pi),
    ("system", "dead_end_steps"): (1, MAX_STEPS), ("system", "cooldown"): (0, MAX_STEPS),
    ("system", "contact_range"): (0.0, 1000.0), ("system", "contact_memory"): (0, MAX_STEPS),
    ("system", "lost_after"): (1, MAX_STEPS), ("system", "swarm_agents"): (0, 256),
    ("telemetry", "decimation"): (1, 100_000),
    ("runtime", "step_timeout"): (0.01, 3600.0), ("runtime", "ready_timeout"): (0.1, 3600.0),
    ("runtime", "checkpoint_every"): (1, 10_000_000),
    ("levy", "exponent"): (1.0, 3.0), ("levy", "min_leg"): (0.001, 100.0),
    ("levy", "max_leg"): (0.001, 10_000.0),
    ("frontier", "beta"): (0.0, 1000.0), ("frontier", "utility_range"): (0.0, 1000.0),
    ("frontier", "replan_every"): (1, 100_000), ("frontier", "clearance"): (0.0, 10.0),
    ("frontier", "lookahead"): (1, 100),
}
_CHOICES = {("run", "method"): METHODS, ("run", "mode"): MODES,
            ("telemetry", "rerun"): ("save", "spawn", "connect", "web", "off")}

METHOD_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "A": {"system": {"branching": False}},
    "B": {"system": {"branching": True}},
    "C": {"system": {"branching": True}},
    "random": {"system": {"branching": False}},
    "levy": {"system": {"branching": False}},
    "frontier": {"system": {"branching": False}},
}


def check_roster(robots: int, pool: int) -> None:
    """Refuse a roster no run config can have: ``robots`` as [run] robots allows, a pool of
    ``pool`` agents as [system] swarm_agents (+ 1, the standby) allows."""
    lo, hi = _BOUNDS[("run", "robots")]
    if not lo <= robots <= hi:
        raise ConfigError(f"{robots} robots: a run has {lo} to {hi} ([run] robots)")
    lo, hi = _BOUNDS[("system", "swarm_agents")]
    if not lo + 1 <= pool <= hi + 1:
        raise ConfigError(f"a pool of {pool}: a run's pool has {lo + 1} to {hi + 1} swarm agents "
                          "([system] swarm_agents + 1)")


def _check_value(section: str, key: str, value: Any, default: Any) -> Any:
    where = f"[{section}] {key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where} must be finite, got {value!r}")
    elif isinstance(default, str) and not isinstance(value, str):
        raise ConfigError(f"{where} must be a string, got {value!r}")
    lo, hi = _BOUNDS.get((section, key), (None, None))
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(f"{where} = {value!r} is out of range [{lo}, {hi}]")
    choices = _CHOICES.get((section, key))
    if choices and value not in choices:
        raise ConfigError(f"{where} = {value!r}: expected one of {', '.join(choices)}")
    return value


def _section(name: str, current: Any, values: Any) -> Any:
    if not isinstance(values, dict):
        raise ConfigError(f"[{name}] must be a table, got {values!r}")
    known = {f.name: f for f in fields(current)}
    changes = {}
    for key, value in values.items():
        if key not in known:
            raise ConfigError(f"unknown key {key!r} in [{name}]; known: {', '.join(known)}")
        changes[key] = _check_value(name, key, value, getattr(current, key))
    return replace(current, **changes)


def from_dict(data: dict[str, Any], base: RunConfig | None = None) -> RunConfig:
    """Build and validate a config from TOML-shaped data (method preset first)."""
    if not isinstance(data, dict):
        raise ConfigError(f"a config must be a table, got {type(data).__name__}")
    for name in data:
        if name not in _SECTIONS:
            raise ConfigError(f"unknown section [{name}]; known: {', '.join(_SECTIONS)}")
    cfg = base or RunConfig()
    run = _section("run", cfg.run, data.get("run", {}))
    _check_env(run.env)
    for name, values in METHOD_PRESETS[run.method].items():
        cfg = replace(cfg, **{name: _section(name, getattr(cfg, name), values)})
    cfg = replace(cfg, run=run)
    for name in _SECTIONS:
        if name in ("run", "impairment") or name not in data:
            continue
        cfg = replace(cfg, **{name: _section(name, getattr(cfg, name), data[name])})
    if "impairment" in data:
        cfg = replace(cfg, impairment=_impairment(data["impairment"], cfg.run.robots))
    if cfg.system.th_i >= cfg.system.th_b:
        raise ConfigError(f"[system] th_i = {cfg.system.th_i} must be below th_b = "
                          f"{cfg.system.th_b}")
    if cfg.individual.walk_min > cfg.individual.walk_max:
        raise ConfigError("[individual] walk_min must not exceed walk_max")
    if cfg.levy.min_leg >= cfg.levy.max_leg:
        raise ConfigError("[levy] min_leg must be below max_leg")
    if cfg.run.method in BASELINES and cfg.run.mode != "fast":
        raise ConfigError(f"[run] method = {cfg.run.method!r} runs in mode 'fast' only: a "
                          "reference method has no agents and no radio for the other modes "
                          "to run")
    _check_radio(cfg)
    return cfg


def _check_env(env: str) -> None:
    """A ``[run] env`` that names no map is a ConfigError (:func:`load` adds the file); a map
    file is only loaded by the run, which names the file if it is bad."""
    try:
        check_env(env)
    except MapError as err:
        raise ConfigError(f"[run] env: {err}") from None


def _check_radio(cfg: RunConfig) -> None:
    """Radio rules need a method with a radio; the geometry radio's link table (agents x
    places) must fit in the sim's clock."""
    from swarmrt.runtime.bus.messages import MAX_LINKS

    if cfg.impairment and not cfg.formation:
        raise ConfigError(f"[[impairment]] with [run] method = {cfg.run.method!r}: it has no "
                          "radio for the rules to impair (random, levy and frontier send no "
                          "radio messages); remove [[impairment]] or use method A, B or C")
    if any("geometry" in r for r in cfg.impairment):
        size = (1 + cfg.system.swarm_agents) * (cfg.run.robots + 1)
        if size > MAX_LINKS:
            raise ConfigError(
                f"[[impairment]] geometry: {1 + cfg.system.swarm_agents} agents x "
                f"{cfg.run.robots + 1} places = {size} links, more than the clock carries "
                f"({MAX_LINKS}); use fewer robots or [system] swarm_agents")


def _impairment(rules: Any, robots: int) -> tuple[dict, ...]:
    from swarmrt.runtime.bus.impairment import check_robots, parse_rules

    if not isinstance(rules, list):
        raise ConfigError(f"[[impairment]] must be a list of tables, got {rules!r}")
    try:
        for i, rule in enumerate(parse_rules(rules)):
            check_robots(rule, robots, f"impairment[{i}]")
    except ValueError as err:
        raise ConfigError(f"[[impairment]]: {err}") from err
    return tuple(dict(r) for r in rules)


def _read_text(path: str | Path, what: str, error: type[ValueError]) -> str:
    """A config file's text; ``error`` naming ``what`` and the file if it cannot be read."""
    p = Path(path)
    try:
        return p.read_text()
    except FileNotFoundError:
        raise error(f"{what} {p} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise error(f"{what} {p} cannot be read: {err}") from None


def read_json(path: str | Path, what: str) -> dict[str, Any]:
    """A JSON object file as data; ConfigError (naming ``what`` and the file) otherwise."""
    text = _read_text(path, what, ConfigError)
    try:
        data = json.loads(text)
    except ValueError as err:
        raise ConfigError(f"{what} {path} is not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{what} {path}: a run config is an object of sections, got "
                          f"{type(data).__name__}")
    return data


def read_toml(path: str | Path, what: str, error: type[ValueError] = ConfigError
              ) -> dict[str, Any]:
    """A TOML file as data; ``error`` (naming ``what`` and the file) if it cannot be read."""
    text = _read_text(path, what, error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise error(f"{what} {path} is not valid TOML: {err}") from None


def resolve_policy_file(data: dict[str, Any], source: str | Path, needed: bool,
                        error: type[ValueError] = ConfigError) -> dict[str, Any]:
    """``data`` (a TOML file's, TOML-shaped) with its ``[policy] file`` as the run opens it.

    Relative to the file that names it, ``source``, as a study's scenario configs and a ROS
    map's image are (a map file in ``[run] env`` or an ``envs`` list, and an output directory,
    are relative to the current directory, as the command line's). An absolute path, an empty one
    (the shipped policy) and a malformed one (:func:`from_dict` names it) stay as they are.
    A relative path that is not beside ``source`` but is in the current directory stays as
    written: configs written before this rule named paths relative to the current directory
    (the repository's root). When it is in neither place and ``needed`` (the run is Method
    C), ``error`` names both places; otherwise it stays as written (nothing reads it).
    The path becomes ``source``'s directory joined with it (absolute when ``source`` is);
    an experiment's or a study's config hash leaves it out and takes the policy's content."""
    policy = data.get("policy")
    if not isinstance(policy, dict) or not isinstance(policy.get("file"), str):
        return data
    given = policy["file"]
    path = Path(given)
    if not given.strip() or path.is_absolute():
        return data
    beside = Path(source).parent / path
    if beside.exists():
        return {**data, "policy": {**policy, "file": str(beside)}}
    if path.exists() or not needed:
        return data
    raise error(f"[policy] file = {given!r} exists neither relative to the config file ({beside}) "
                f"nor to the current directory ({Path.cwd() / path}); give a path relative to "
                f"the config file, or train one (`swarmrt train`)")


def _method(data: dict[str, Any]) -> Any:
    run = data.get("run")
    return run.get("method", RunSection.method) if isinstance(run, dict) else None


def load(path: str | Path | None = None, overrides: dict[str, dict[str, Any]] | None = None
         ) -> RunConfig:
    """Load a TOML config file, or a run's config.json or replay.json (the run config it
    wrote: ``--config results/b/config.json`` runs it again), or the defaults; apply
    command-line overrides. A TOML file's ``[policy] file`` is relative to it
    (:func:`resolve_policy_file`); a run's config.json holds the path as that run resolved it
    (relative to the directory it ran in)."""
    data: dict[str, Any] = {} if path is None else \
        read_json(path, "config file") if Path(path).suffix == ".json" else \
        read_toml(path, "config file")
    try:
        for section, values in (overrides or {}).items():
            if not isinstance(data.setdefault(section, {}), dict):
                raise ConfigError(f"[{section}] must be a table, got {data[section]!r}")
            data[section] = {**data[section], **values}
        if path is not None and Path(path).suffix != ".json":
            data = resolve_policy_file(data, path, needed=_method(data) == "C")
        return from_dict(data)
    except ConfigError as err:
        where = f"{path}: " if path is not None else ""
        raise ConfigError(f"{where}{err}") from None
