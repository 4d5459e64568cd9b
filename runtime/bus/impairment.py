"""Receiver-side, deterministic impairment of radio links (docs/design.md §4).

The one question: :meth:`ImpairmentModel.visible_from` ``(key, receiver, stamp)`` - from which
step is the copy of ``key`` stamped ``stamp`` visible to ``receiver``, or None if it is dropped.
It is a pure function of (seed, key, receiver, stamp) and the rules: randomness is counter-based
(:mod:`swarmrt.sim.rng`, stream IMPAIRMENT), so every process, and the in-process run, agree on it.
Keys are named below their run prefix, so the run id does not change the draws.

Only radio keys are impaired. A radio copy is normally visible from ``stamp + 1`` (a hop costs a
control period); body, control, telemetry and admin messages are visible at their own stamp.

Endpoint names (senders and receivers): ``robot/<id>``, ``swarm-agent/<swarm>`` (the identity of
a swarm agent is the swarm it serves) and ``system``. The sender of a key follows from the key
(:func:`swarmrt.runtime.bus.keys.radio_endpoint`).

Rule config (one TOML table ``[[impairment]]`` per rule; all but the effect optional)::

    from_step = 800            # first stamp affected (default 0)
    to_step = 1200             # first stamp no longer affected (default: never ends)
    keys = ["radio/robot/*/report"]  # key patterns below swarmrt/<run>/ (default ["radio/**"])
    from = ["robot/*"]         # sender endpoint patterns (default all)
    to = ["system"]            # receiver endpoint patterns (default all)
    between = ["swarm-agent/2", "system"]  # instead of from/to: two groups, both directions;
                                           # each group a name or a list of names
    # and exactly one effect:
    loss = 0.4                 # i.i.d. drop probability
    delay = 2                  # extra steps; with or without
    jitter = 3                 # a uniform extra of 0..jitter steps
    burst = {p_good_to_bad = 0.05, p_bad_to_good = 0.3, loss_in_good = 0.0, loss_in_bad = 1.0}
    partition = true           # drop everything selected
    geometry = {}              # the geometry-aware radio (below); {} takes every default

Rules combine: a copy is dropped if any active rule drops it; delays add up. A Gilbert-Elliott
chain runs per (rule, key, receiver) from the rule's ``from_step``: its first state is drawn from
the stationary distribution, then one transition per stamp; the states are memoised, so the
answer stays a pure function.

The ``geometry`` effect drops a copy with the loss probability of its link at the step it was
sent, which :mod:`swarmrt.sim.radio` computes from the map (distance, walls crossed, a hard
range). Its table takes the :class:`swarmrt.sim.radio.RadioChannel` fields (``tx_power_dbm``,
``sensitivity_dbm``, ``reference_loss_db``, ``reference_distance``, ``path_loss_exponent``,
``wall_loss_db``, ``shadowing_db``, ``max_range``) and where the agents are:

    base = "start"             # the base station: the map's start (a cave's entrance), or [x, y]
    swarm_agents = "leader"    # each swarm agent rides on its swarm's leader; or "base"
    retries = 0                # retransmissions after a lost attempt (0..3, as 802.15.4's 3)
    retry_delay = 0            # steps each retransmission adds (0: within the control period)

The system agent sits at the base. The link state of step s (:class:`LinkState`: the loss of
every agent's link to every place) is set on the model by whoever can see the world: the
in-process runners from their world, role processes from the sim's clock of step s
(docs/protocol.md); a copy whose link state the model does not have is dropped. At most one
geometry rule per run (one radio).

Live changes (:meth:`ImpairmentModel.apply_fault`) take an admin ``fault`` message
``{"step": S, "action": ..., "args": {...}}``. ``loss``/``delay``/``jitter``/``burst``/
``partition`` append a rule (``args`` is a rule config without the window's start, which is S);
``heal`` ends every rule (or those of ``args.kind``) at S; ``show`` changes nothing (a
``geometry`` rule comes from the config only). Stamps
before S are never affected, so a live change is deterministic given S; choose S later than any
stamp a receiver has already judged (e.g. the sim's current step + 2).

The decision itself is one compiled function, :func:`copy_visible_from`, which both the
scalar :meth:`ImpairmentModel.visible_from` and the batched fast path call, so they cannot
disagree.
"""

from __future__ import annotations

import dataclasses
import math
import re
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from swarmrt.runtime.bus.keys import (
    LINK_CLASSES,
    BadKey,
    check_expr,
    is_id,
    key_matches,
    link_class,
    matches_a_radio_key,
    radio_endpoint,
    relative,
)
from swarmrt.runtime.bus.messages import MAX_STEP
from swarmrt.sim.jit import njit
from swarmrt.sim.radio import RadioChannel, link_table
from swarmrt.sim.rng import Stream, key_id, uniform_at

SYSTEM = "system"
EFFECTS = ("loss", "delay", "jitter", "burst", "partition", "geometry")
KINDS = ("loss", "delay", "burst", "partition", "geometry")
LIVE_EFFECTS = EFFECTS[:-1]
"""What a live fault may add (a geometry rule is the run's radio: config only)."""
_SELECTORS = ("from_step", "to_step", "keys", "from", "to", "between")
_BURST_KEYS = ("p_good_to_bad", "p_bad_to_good", "loss_in_good", "loss_in_bad")
_CHANNEL_BOUNDS = {
    "tx_power_dbm": (-60.0, 40.0), "sensitivity_dbm": (-140.0, -20.0),
    "reference_loss_db": (0.0, 150.0), "reference_distance": (0.01, 100.0),
    "path_loss_exponent": (1.0, 8.0), "wall_loss_db": (0.0, 150.0),
    "shadowing_db": (0.0, 30.0), "max_range": (0.01, 10_000.0),
}
_PLACEMENTS = ("leader", "base")
_GEOMETRY_KEYS = (*_CHANNEL_BOUNDS, "base", "swarm_agents", "retries", "retry_delay")
MAX_RETRIES = 3
"""Most retransmissions a geometry rule may add (draws 0..3 of the rule are the attempts)."""
_RECEIVER_RE = re.compile(r"^(?:robot/(?:0|[1-9][0-9]*)|swarm-agent/(?:0|[1-9][0-9]*)|system)$")
_ENDPOINT_HELP = "endpoints are robot/<id>, swarm-agent/<swarm>, system (wildcards * and **)"

# Index of a draw within a rule: draw index = rule index * _PURPOSES + purpose. A geometry
# rule uses its four draws as its transmission attempts (attempt k: purpose k).
_LOSS, _JITTER, _GE_STATE, _GE_LOSS = range(4)
_PURPOSES = 4
NEVER = -1
""":func:`copy_visible_from`'s answer for a dropped copy."""
KIND_CODES = {kind: code for code, kind in enumerate(KINDS)}


class ConfigError(ValueError):
    """An invalid impairment rule; the message names the offending key."""


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state bursty loss: Good and Bad, with a loss probability in each."""

    p_good_to_bad: float
    p_bad_to_good: float
    loss_in_good: float = 0.0
    loss_in_bad: float = 1.0

    def stationary_bad(self) -> float:
        """Long-run fraction of stamps spent in the Bad state."""
        total = self.p_good_to_bad + self.p_bad_to_good
        return self.p_good_to_bad / total if total > 0 else 0.0


@dataclass(frozen=True)
class Geometry:
    """The geometry-aware radio: the channel's physics and where the agents are."""

    channel: RadioChannel = RadioChannel()
    base: tuple[float, float] | None = None
    """The base station (the system agent's place) [m]; None: the map's start."""
    swarm_agents: str = "leader"
    """``leader``: a swarm agent rides on its swarm's leader; ``base``: at the base station."""
    retries: int = 0
    """Retransmissions after a lost attempt, each an independent draw at the same link."""
    retry_delay: int = 0
    """Steps each retransmission adds before the copy is visible."""

    def to_config(self) -> dict[str, Any]:
        """The ``geometry`` table (the inverse of parsing it)."""
        cfg: dict[str, Any] = dataclasses.asdict(self.channel)
        cfg.update(base="start" if self.base is None else list(self.base),
                   swarm_agents=self.swarm_agents, retries=self.retries,
                   retry_delay=self.retry_delay)
        return cfg


@dataclass(frozen=True)
class Rule:
    """One impairment: what it selects (keys, senders, receivers, stamps) and its effect."""

    kind: str
    from_step: int = 0
    to_step: int | None = None
    keys: tuple[str, ...] = ("radio/**",)
    senders: tuple[str, ...] = ("**",)
    receivers: tuple[str, ...] = ("**",)
    between: tuple[tuple[str, ...], tuple[str, ...]] | None = None
    loss: float = 0.0
    delay: int = 0
    jitter: int = 0
    burst: GilbertElliott | None = None
    geometry: Geometry | None = None

    @property
    def max_delay(self) -> int:
        """The most steps this rule can add to a copy's visibility."""
        if self.geometry is not None:
            return self.geometry.retries * self.geometry.retry_delay
        return self.delay + self.jitter

    def active(self, stamp: int) -> bool:
        """Whether the rule acts on copies stamped ``stamp``: from_step <= stamp < to_step."""
        return self.from_step <= stamp and (self.to_step is None or stamp < self.to_step)

    def selects(self, rel_key: str, sender: str, receiver: str) -> bool:
        """Whether the rule applies to this (key below the run prefix, sender, receiver)."""
        if not any(key_matches(p, rel_key) for p in self.keys):
            return False
        if self.between is not None:
            a, b = (_in_group(g, sender) for g in self.between)
            c, d = (_in_group(g, receiver) for g in self.between)
            return (a and d) or (b and c)
        return _in_group(self.senders, sender) and _in_group(self.receivers, receiver)

    def to_config(self) -> dict[str, Any]:
        """The rule as a config dict (the inverse of :func:`parse_rule`)."""
        cfg: dict[str, Any] = {"from_step": self.from_step, "keys": list(self.keys)}
        if self.to_step is not None:
            cfg["to_step"] = self.to_step
        if self.between is not None:
            cfg["between"] = [list(g) for g in self.between]
        else:
            cfg["from"], cfg["to"] = list(self.senders), list(self.receivers)
        if self.kind == "delay":
            cfg.update(delay=self.delay, jitter=self.jitter)
        elif self.kind == "burst" and self.burst is not None:
            cfg["burst"] = dataclasses.asdict(self.burst)
        elif self.kind == "geometry" and self.geometry is not None:
            cfg["geometry"] = self.geometry.to_config()
        else:
            cfg[self.kind] = self.loss if self.kind == "loss" else True
        return cfg


def _in_group(patterns: Sequence[str], name: str) -> bool:
    return any(key_matches(p, name) for p in patterns)


# ------------------------------------------------------------------------------ config parsing


def _int(cfg: Mapping[str, Any], name: str, where: str, lo: int = 0) -> int:
    """A step count or step number: an integer in [lo, MAX_STEP] (bounded so that sums of delays
    stay far inside the int64 the compiled rule table computes in)."""
    value = cfg[name]
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= MAX_STEP:
        raise ConfigError(f"{where}.{name}: expected an integer in [{lo}, {MAX_STEP}], "
                          f"got {value!r}")
    return value


def _prob(value: Any, where: str) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not ok or not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ConfigError(f"{where}: expected a probability in [0, 1], got {value!r}")
    return float(value)


def _names(value: Any, where: str) -> list[Any]:
    if isinstance(value, str):
        return [value]
    if not isinstance(value, list | tuple) or not value:
        raise ConfigError(f"{where}: expected a name or a non-empty list of names, got {value!r}")
    return list(value)


def _pattern(value: Any, where: str, heads: tuple[str, ...], what: str, help_: str) -> str:
    try:
        chunks = check_expr(value)
    except BadKey:
        raise ConfigError(f"{where}: bad pattern {value!r}; {help_}") from None
    if chunks[0] not in heads:
        raise ConfigError(f"{where}: {value!r} is not {what}; {help_}")
    return value


def _endpoints(value: Any, where: str) -> tuple[str, ...]:
    out = []
    for i, name in enumerate(_names(value, where)):
        _pattern(name, f"{where}[{i}]", ("robot", "swarm-agent", "system", "*", "**"),
                 "an endpoint", _ENDPOINT_HELP)
        chunks = name.split("/")
        bad_id = chunks[0] in ("robot", "swarm-agent") and not (
            len(chunks) == 2 and (chunks[1] in ("*", "**") or is_id(chunks[1])))
        if bad_id or (chunks[0] == "system" and len(chunks) > 1):
            raise ConfigError(f"{where}[{i}]: unknown endpoint {name!r}; {_ENDPOINT_HELP}")
        out.append(name)
    return tuple(out)


def _key_patterns(value: Any, where: str) -> tuple[str, ...]:
    help_ = ("patterns are radio keys below swarmrt/<run>/: radio/robot/<id>/report, "
             "radio/swarm/<swarm>/cmd, radio/swarm/<swarm>/stats, radio/system/plan "
             "(wildcards * and **)")
    out = []
    for i, p in enumerate(_names(value, where)):
        _pattern(p, f"{where}[{i}]", ("radio", "*", "**"), "a radio key", help_)
        if not matches_a_radio_key(p):
            raise ConfigError(f"{where}[{i}]: {p!r} matches no radio key; {help_}")
        out.append(p)
    return tuple(out)


def _burst(value: Any, where: str) -> GilbertElliott:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: expected a table with {', '.join(_BURST_KEYS)}")
    unknown = sorted(set(value) - set(_BURST_KEYS))
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown key; allowed: {', '.join(_BURST_KEYS)}")
    for name in _BURST_KEYS[:2]:
        if name not in value:
            raise ConfigError(f"{where}.{name}: missing (a transition probability)")
    probs = {k: _prob(value[k], f"{where}.{k}") for k in _BURST_KEYS if k in value}
    return GilbertElliott(**probs)


def _number(value: Any, where: str, lo: float, hi: float) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not ok or not (math.isfinite(value) and lo <= value <= hi):
        raise ConfigError(f"{where}: expected a number in [{lo:g}, {hi:g}], got {value!r}")
    return float(value)


def _base(value: Any, where: str) -> tuple[float, float] | None:
    if value == "start":
        return None
    if isinstance(value, list | tuple) and len(value) == 2:
        return (_number(value[0], f"{where}[0]", -1e6, 1e6),
                _number(value[1], f"{where}[1]", -1e6, 1e6))
    raise ConfigError(f"{where}: expected \"start\" or [x, y] in metres, got {value!r}")


def _geometry(value: Any, where: str) -> Geometry:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: expected a table (geometry = {{}} takes the defaults)")
    unknown = sorted(set(value) - set(_GEOMETRY_KEYS))
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown key; allowed: "
                          f"{', '.join(_GEOMETRY_KEYS)}")
    channel = RadioChannel(**{k: _number(value[k], f"{where}.{k}", *bounds)
                              for k, bounds in _CHANNEL_BOUNDS.items() if k in value})
    placement = value.get("swarm_agents", "leader")
    if placement not in _PLACEMENTS:
        raise ConfigError(f"{where}.swarm_agents: {placement!r}; use one of "
                          f"{', '.join(_PLACEMENTS)}")
    retries = _int(value, "retries", where) if "retries" in value else 0
    if retries > MAX_RETRIES:
        raise ConfigError(f"{where}.retries: {retries} is more than {MAX_RETRIES}")
    delay = _int(value, "retry_delay", where) if "retry_delay" in value else 0
    return Geometry(channel, _base(value.get("base", "start"), f"{where}.base"), placement,
                    retries, delay)


def _effect(cfg: Mapping[str, Any], where: str) -> dict[str, Any]:
    given = [k for k in EFFECTS if k in cfg]
    if not given:
        raise ConfigError(f"{where}: no effect; give one of {', '.join(EFFECTS)}")
    if len(given) > 1 and set(given) != {"delay", "jitter"}:
        raise ConfigError(f"{where}.{given[1]}: one effect per rule, already has {given[0]!r}")
    if "loss" in cfg:
        return {"kind": "loss", "loss": _prob(cfg["loss"], f"{where}.loss")}
    if "burst" in cfg:
        return {"kind": "burst", "burst": _burst(cfg["burst"], f"{where}.burst")}
    if "geometry" in cfg:
        return {"kind": "geometry", "geometry": _geometry(cfg["geometry"], f"{where}.geometry")}
    if "partition" in cfg:
        if cfg["partition"] is not True:
            raise ConfigError(f"{where}.partition: expected true, got {cfg['partition']!r}")
        return {"kind": "partition"}
    delay = _int(cfg, "delay", where) if "delay" in cfg else 0
    jitter = _int(cfg, "jitter", where) if "jitter" in cfg else 0
    return {"kind": "delay", "delay": delay, "jitter": jitter}


def _selection(cfg: Mapping[str, Any], where: str) -> dict[str, Any]:
    sel: dict[str, Any] = {}
    if "from_step" in cfg:
        sel["from_step"] = _int(cfg, "from_step", where)
    if "to_step" in cfg:
        sel["to_step"] = _int(cfg, "to_step", where, lo=sel.get("from_step", 0) + 1)
    if "keys" in cfg:
        sel["keys"] = _key_patterns(cfg["keys"], f"{where}.keys")
    if "between" in cfg:
        clash = [k for k in ("from", "to") if k in cfg]
        if clash:
            raise ConfigError(f"{where}.{clash[0]}: use either between or from/to, not both")
        groups = cfg["between"]
        if not isinstance(groups, list | tuple) or len(groups) != 2:
            raise ConfigError(f"{where}.between: expected two groups, got {groups!r}")
        sel["between"] = tuple(_endpoints(g, f"{where}.between[{i}]")
                               for i, g in enumerate(groups))
    if "from" in cfg:
        sel["senders"] = _endpoints(cfg["from"], f"{where}.from")
    if "to" in cfg:
        sel["receivers"] = _endpoints(cfg["to"], f"{where}.to")
    return sel


def parse_rule(cfg: Mapping[str, Any], where: str = "impairment") -> Rule:
    """Validate one rule config (see the module docstring); errors name the offending key."""
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"{where}: expected a table, got {type(cfg).__name__}")
    unknown = [k for k in cfg if k not in _SELECTORS + EFFECTS]
    if unknown:
        allowed = ", ".join(_SELECTORS + EFFECTS)
        raise ConfigError(f"{where}.{unknown[0]}: unknown key; allowed: {allowed}")
    return Rule(**_selection(cfg, where), **_effect(cfg, where))


def parse_rules(config: Sequence[Mapping[str, Any]], where: str = "impairment") -> list[Rule]:
    """Validate a list of rule configs (the ``[[impairment]]`` array of the run config)."""
    if not isinstance(config, list | tuple):
        raise ConfigError(f"{where}: expected a list of tables, got {type(config).__name__}")
    rules = [parse_rule(c, f"{where}[{i}]") for i, c in enumerate(config)]
    radios = [i for i, r in enumerate(rules) if r.kind == "geometry"]
    if len(radios) > 1:
        raise ConfigError(f"{where}[{radios[1]}].geometry: a run has one radio; rule "
                          f"{radios[0]} is already a geometry rule")
    return rules


# ------------------------------------------------------------------------- the compiled decision

# Columns of the compiled rule table (:func:`rule_table`), one row per rule.
_T_KIND, _T_FROM, _T_TO, _T_LOSS, _T_DELAY, _T_JITTER, _T_GOOD, _T_BAD, _T_RETRIES, \
    _T_RETRY_DELAY = range(10)
_LOSS_KIND, _DELAY_KIND, _BURST_KIND, _PARTITION_KIND, _GEOMETRY_KIND = (
    KIND_CODES[k] for k in ("loss", "delay", "burst", "partition", "geometry"))
_IMPAIRMENT = np.uint64(Stream.IMPAIRMENT)


def rule_table(rules: Sequence[Rule]) -> np.ndarray:
    """The rules as the float table :func:`copy_visible_from` reads (to_step -1: never ends)."""
    table = np.zeros((len(rules), 10), dtype=np.float64)
    for i, r in enumerate(rules):
        ge, geo = r.burst, r.geometry
        table[i] = (KIND_CODES[r.kind], r.from_step, -1 if r.to_step is None else r.to_step,
                    r.loss, r.delay, r.jitter, ge.loss_in_good if ge else 0.0,
                    ge.loss_in_bad if ge else 0.0, geo.retries if geo else 0,
                    geo.retry_delay if geo else 0)
    return table


@njit(cache=True)
def _draw(seed, entity, stamp, index, purpose):
    return uniform_at(np.uint64(seed), np.uint64(entity), np.uint64(stamp), _IMPAIRMENT,
                      np.uint64(index * _PURPOSES + purpose))


@njit(cache=True)
def copy_visible_from(seed, entity, stamp, selected, table, bad, geo_loss):
    """The step from which a radio copy stamped ``stamp`` is visible, or NEVER (dropped).

    ``entity`` names the (key, receiver) link (:func:`link_entity`), ``selected[i]`` whether
    rule i selects it, ``bad[i]`` the state of rule i's Gilbert-Elliott chain at ``stamp`` (for
    an active burst rule), ``geo_loss[i]`` the link's loss probability at ``stamp`` (for a
    geometry rule). Draws are counter-based (seed, entity, stamp, rule, purpose), so the answer
    is a pure function of its arguments.
    """
    visible = stamp + 1
    for i in range(table.shape[0]):
        stop = table[i, _T_TO]
        if not selected[i] or stamp < table[i, _T_FROM] or (stop >= 0.0 and stamp >= stop):
            continue
        kind = int(table[i, _T_KIND])
        if kind == _PARTITION_KIND:
            return NEVER
        if kind == _LOSS_KIND:
            if _draw(seed, entity, stamp, i, _LOSS) < table[i, _T_LOSS]:
                return NEVER
        elif kind == _BURST_KIND:
            p = table[i, _T_BAD] if bad[i] else table[i, _T_GOOD]
            if _draw(seed, entity, stamp, i, _GE_LOSS) < p:
                return NEVER
        elif kind == _DELAY_KIND:
            extra = _draw(seed, entity, stamp, i, _JITTER) * (table[i, _T_JITTER] + 1.0)
            visible += int(table[i, _T_DELAY]) + int(extra)
        elif kind == _GEOMETRY_KIND:
            attempt = -1
            for k in range(int(table[i, _T_RETRIES]) + 1):
                if _draw(seed, entity, stamp, i, k) >= geo_loss[i]:
                    attempt = k
                    break
            if attempt < 0:
                return NEVER
            visible += attempt * int(table[i, _T_RETRY_DELAY])
    return visible


@njit(cache=True)
def chain_states(seed, entity, draw_index, start, first, prev, p_good_to_bad, p_bad_to_good,
                 stationary_bad, out):
    """Fill ``out[k]`` with the Gilbert-Elliott state (Bad = True) at stamp ``first + k``.

    The chain starts at stamp ``start`` (<= first) in the stationary distribution and makes
    one transition per stamp; ``prev`` is its state at ``first - 1`` (unused when first is
    the start).
    """
    bad = prev
    for k in range(out.shape[0]):
        stamp = first + k
        u = uniform_at(np.uint64(seed), np.uint64(entity), np.uint64(stamp), _IMPAIRMENT,
                       np.uint64(draw_index))
        if stamp == start:
            bad = u < stationary_bad
        elif bad:
            bad = u >= p_bad_to_good
        else:
            bad = u < p_good_to_bad
        out[k] = bad


def burst_draw_index(index: int) -> int:
    """The draw index of rule ``index``'s chain transitions."""
    return index * _PURPOSES + _GE_STATE


def link_entity(rel_key: str, receiver: str) -> int:
    """The 64-bit entity of the draws of one (key below the run prefix, receiver) link."""
    return (key_id(rel_key) << 32) | key_id(receiver)


# -------------------------------------------------------------------------------- link state


def endpoint(name: str) -> tuple[str, int]:
    """(``robot`` | ``swarm-agent`` | ``system``, id) of an endpoint name (-1 for the system)."""
    if name == SYSTEM:
        return SYSTEM, -1
    kind, _, ident = name.partition("/")
    return kind, int(ident)


@dataclass(frozen=True, eq=False)
class LinkState:
    """The geometry radio's links in one step: every agent's loss to every place.

    Rows are the agents: the system agent (at the base station), then the swarm agents of
    ``swarms``, each at ``places`` (a robot id when it rides on that robot, -1 at the base).
    Columns are the places: robots 0..N-1, then the base station. A copy between a robot and an
    agent, or between two agents, reads the row of the agent that sends it (of the receiving
    agent when a robot sends) and the column of the other end's place; a swarm agent without a
    row (its swarm is not in the sim's plan) has no link.
    """

    swarms: tuple[int, ...]
    places: tuple[int, ...]
    loss: np.ndarray

    def __post_init__(self) -> None:
        rows = 1 + len(self.swarms)
        if len(self.places) != len(self.swarms) or self.loss.ndim != 2 or \
                self.loss.shape[0] != rows or self.loss.shape[1] < 1:
            raise ValueError(f"link state: {len(self.swarms)} swarms, {len(self.places)} "
                             f"places and a loss table of shape {self.loss.shape}; expected "
                             f"({rows}, robots + 1)")
        robots = self.loss.shape[1] - 1
        if any(not -1 <= p < robots for p in self.places):
            raise ValueError(f"link state: places {list(self.places)} outside -1..{robots - 1}")

    @property
    def robots(self) -> int:
        """Robots of the run (columns before the base station's)."""
        return self.loss.shape[1] - 1

    def _row(self, name: str) -> int | None:
        kind, ident = endpoint(name)
        if kind == SYSTEM:
            return 0
        if kind == "swarm-agent" and ident in self.swarms:
            return 1 + self.swarms.index(ident)
        return None

    def _column(self, name: str) -> int | None:
        kind, ident = endpoint(name)
        if kind == "robot":
            return ident if ident < self.robots else None
        if kind == SYSTEM:
            return self.robots
        if ident not in self.swarms:
            return None
        place = self.places[self.swarms.index(ident)]
        return self.robots if place < 0 else place

    def loss_between(self, sender: str, receiver: str) -> float:
        """The loss probability of a copy from ``sender`` to ``receiver`` (1.0: no link)."""
        agent, other = (receiver, sender) if sender.startswith("robot/") else (sender, receiver)
        row, col = self._row(agent), self._column(other)
        if row is None or col is None:
            return 1.0
        return float(self.loss[row, col])

    def to_message(self) -> dict[str, Any]:
        """The ``links`` field of the sim's clock (docs/protocol.md)."""
        return {"swarms": list(self.swarms), "places": list(self.places),
                "robots": self.robots, "loss": self.loss.ravel().tolist()}

    @staticmethod
    def from_message(msg: Mapping[str, Any]) -> LinkState:
        """The inverse of :meth:`to_message`; ValueError if the sizes disagree."""
        rows, cols = 1 + len(msg["swarms"]), msg["robots"] + 1
        loss = np.asarray(msg["loss"], dtype=np.float64)
        if loss.size != rows * cols:
            raise ValueError(f"link state: {loss.size} losses for {rows} agents x {cols} "
                             "places")
        return LinkState(tuple(msg["swarms"]), tuple(msg["places"]), loss.reshape(rows, cols))


def geometry_link_state(geometry: Geometry, occupied: np.ndarray, resolution: float,
                        start: tuple[float, float], positions: np.ndarray,
                        plan: Sequence[Mapping[str, Any]]) -> LinkState:
    """The link state of one step from the robots' positions at its start and the plan the
    sim holds then (whose leaders carry their swarm agents, when they ride on leaders)."""
    n = len(positions)
    base = geometry.base if geometry.base is not None else start
    swarms = tuple(int(e["swarm"]) for e in plan)
    places = tuple(int(e["leader"]) if geometry.swarm_agents == "leader" else -1 for e in plan)
    xy = np.vstack([np.asarray(positions, dtype=np.float64).reshape(n, 2),
                    np.asarray(base, dtype=np.float64)[None, :]])
    rows = np.array([n, *(p if p >= 0 else n for p in places)], dtype=np.int64)
    loss = np.empty((len(rows), n + 1))
    link_table(np.ascontiguousarray(occupied), float(resolution), xy, rows,
               geometry.channel.as_array(), loss)
    return LinkState(swarms, places, loss)


# ----------------------------------------------------------------------------------- the model


@lru_cache(maxsize=4096)
def _receiver(name: str) -> str:
    if not isinstance(name, str) or not _RECEIVER_RE.match(name):
        raise ValueError(f"unknown receiver {name!r}: receivers are robot/<id>, "
                         "swarm-agent/<swarm> or system")
    return name


LINK_STATES_KEPT = 8
"""Link states a model keeps beyond its largest delay (older copies are never judged)."""


class ImpairmentModel:
    """Seeded impairment rules, answering :meth:`visible_from`. Thread-safe."""

    def __init__(self, seed: int, rules: Sequence[Rule] = ()) -> None:
        self.seed = int(seed)
        self._rules = list(rules)
        self._chains: dict[tuple[int, int], bytearray] = {}
        self._selected: dict[tuple[str, str], np.ndarray] = {}
        self._table = rule_table(self._rules)
        self._links: dict[int, LinkState] = {}
        self._lock = threading.Lock()

    @classmethod
    def from_config(cls, seed: int, config: Sequence[Mapping[str, Any]]) -> ImpairmentModel:
        """A model from the ``[[impairment]]`` tables of a run config."""
        return cls(seed, parse_rules(config))

    @property
    def rules(self) -> tuple[Rule, ...]:
        """The rules, in order (a rule's position seeds its draws)."""
        return tuple(self._rules)

    @property
    def geometry(self) -> Geometry | None:
        """The geometry radio of the run, if a rule has one."""
        return next((r.geometry for r in self._rules if r.geometry is not None), None)

    def set_link_state(self, stamp: int, state: LinkState) -> None:
        """The geometry radio's links for copies stamped ``stamp`` (forgets much older ones)."""
        keep = sum(r.max_delay for r in self._rules) + LINK_STATES_KEPT
        with self._lock:
            self._links[int(stamp)] = state
            for old in [s for s in self._links if s < stamp - keep]:
                del self._links[old]

    def link_state(self, stamp: int) -> LinkState | None:
        """The link state set for ``stamp``, if any."""
        with self._lock:
            return self._links.get(int(stamp))

    def visible_from(self, key: str, receiver: str, stamp: int) -> int | None:
        """The first step at which ``receiver`` may use the copy of ``key`` stamped ``stamp``.

        None: the copy is dropped for this receiver. Non-radio keys: ``stamp`` itself.
        """
        if isinstance(stamp, bool) or not isinstance(stamp, int | np.integer) or stamp < 0:
            raise ValueError(f"stamp {stamp!r}: expected a step >= 0")
        stamp = int(stamp)
        if link_class(key) != "radio":
            return stamp
        rel, sender, receiver = relative(key), radio_endpoint(key), _receiver(receiver)
        entity = link_entity(rel, receiver)
        with self._lock:
            # one consistent snapshot: apply_fault replaces the list, never changes it in
            # place, so these rules match this table and this mask after the lock is let go
            rules, table = self._rules, self._table
            selected = self._selected.get((rel, receiver))
            if selected is None:
                selected = np.array([r.selects(rel, sender, receiver) for r in rules], bool)
                self._selected[(rel, receiver)] = selected
        bad = np.zeros(len(rules), dtype=np.bool_)
        geo = np.zeros(len(rules))
        for index, rule in enumerate(rules):
            if not selected[index] or not rule.active(stamp):
                continue
            if rule.kind == "burst":
                bad[index] = self._chain(index, rule.burst, rule.from_step, entity, stamp)
            elif rule.kind == "geometry":
                state = self.link_state(stamp)
                geo[index] = 1.0 if state is None else state.loss_between(sender, receiver)
        visible = copy_visible_from(self.seed, np.uint64(entity), stamp, selected, table, bad,
                                    geo)
        return None if visible == NEVER else int(visible)

    def _chain(self, index: int, ge: GilbertElliott, start: int, entity: int, stamp: int) -> bool:
        """Whether the chain of (rule ``index``, ``entity``) is Bad at ``stamp`` (>= start)."""
        with self._lock:
            states = self._chains.setdefault((index, entity), bytearray())
            n = stamp - start + 1
            if len(states) < n:
                more = np.zeros(n - len(states), dtype=np.bool_)
                chain_states(self.seed, np.uint64(entity), burst_draw_index(index), start,
                             start + len(states), bool(states[-1]) if states else False,
                             ge.p_good_to_bad, ge.p_bad_to_good, ge.stationary_bad(), more)
                states.extend(more.tobytes())
            return bool(states[n - 1])

    def apply_fault(self, command: Mapping[str, Any], robots: int | None = None
                    ) -> list[dict[str, Any]]:
        """Apply an admin ``fault`` message effective from its ``step``; return the rules.
        With ``robots``, a fault naming a robot the run does not have is refused.

        The rules are replaced, never changed in place (copy on write, under the lock): a
        reader that took ``self._rules`` keeps a list that matches its table and masks."""
        step, action, args = _fault_parts(command)
        with self._lock:
            rules = list(self._rules)
            if action == "heal":
                _heal(rules, step, args)
            elif action != "show":
                rule = _fault_rule(step, action, args)
                check_robots(rule, robots, "fault.args")
                rules.append(rule)
            self._rules = rules
            self._table = rule_table(rules)
            self._selected.clear()
        return self.describe()

    def describe(self) -> list[dict[str, Any]]:
        """Every rule as a config dict, in order (the answer to ``show``)."""
        return [r.to_config() for r in self.rules]


def _heal(rules: list[Rule], step: int, args: Mapping[str, Any]) -> None:
    """End, from ``step``, every rule of ``rules`` (of ``args.kind``) still in force then."""
    unknown = [k for k in args if k != "kind"]
    if unknown:
        raise ConfigError(f"fault.args.{unknown[0]}: heal takes only 'kind'")
    kind = args.get("kind")
    if kind is not None and kind not in KINDS:
        raise ConfigError(f"fault.args.kind: {kind!r}; use one of {', '.join(KINDS)}")
    for i, rule in enumerate(rules):
        if (kind is None or rule.kind == kind) and (rule.to_step is None
                                                    or rule.to_step > step):
            rules[i] = dataclasses.replace(rule, to_step=max(step, rule.from_step))


def _fault_parts(command: Mapping[str, Any]) -> tuple[int, str, Mapping[str, Any]]:
    if not isinstance(command, Mapping):
        raise ConfigError(f"fault: expected a map, got {type(command).__name__}")
    for name in ("step", "action"):
        if name not in command:
            raise ConfigError(f"fault.{name}: missing")
    step = _int(command, "step", "fault")
    action = command["action"]
    if action not in (*LIVE_EFFECTS, "heal", "show"):
        raise ConfigError(f"fault.action: {action!r}; use one of "
                          f"{', '.join((*LIVE_EFFECTS, 'heal', 'show'))}")
    args = command.get("args", {})
    if not isinstance(args, Mapping):
        raise ConfigError(f"fault.args: expected a map, got {type(args).__name__}")
    return step, action, args


def check_robots(rule: Rule, robots: int | None, where: str) -> None:
    """Refuse a rule that names a robot a run of ``robots`` robots does not have, as an
    endpoint or in a key pattern that then selects no radio key (it would select nothing);
    None: the run is not known, nothing to check."""
    if robots is None:
        return
    groups = (rule.senders, rule.receivers, *(rule.between or ()))
    for name in (n for group in groups for n in group):
        chunks = name.split("/")
        if chunks[0] == "robot" and is_id(chunks[-1]) and int(chunks[-1]) >= robots:
            raise ConfigError(f"{where}: {name} is no robot of this run (robot/0 .. "
                              f"robot/{robots - 1})")
    for expr in rule.keys:
        if not matches_a_radio_key(expr, robots):
            raise ConfigError(f"{where}: key pattern {expr!r} selects no radio key of this "
                              f"run (its robots are robot/0 .. robot/{robots - 1})")


def _fault_rule(step: int, action: str, args: Mapping[str, Any]) -> Rule:
    cfg = {"from_step": step, **args}
    if action == "partition":
        cfg.setdefault("partition", True)
    if action not in cfg:
        raise ConfigError(f"fault.args.{action}: missing (the {action} to apply)")
    rule = parse_rule(cfg, "fault.args")
    if rule.from_step < step:
        raise ConfigError(f"fault.args.from_step: {rule.from_step} is before the fault's step "
                          f"{step}; a live fault cannot change the past")
    if rule.kind != ("delay" if action == "jitter" else action):
        raise ConfigError(f"fault.args: a {action!r} fault cannot carry a {rule.kind} effect")
    return rule


# ------------------------------------------------------------------------------------ counters

EVENTS = ("sent", "delivered", "dropped", "lost")


class LinkStats:
    """Message accounting per link class: sent, delivered, dropped (by impairment), lost
    (timed out). Thread-safe."""

    def __init__(self) -> None:
        self._counts = {link: dict.fromkeys(EVENTS, 0) for link in LINK_CLASSES}
        self._lock = threading.Lock()

    def add(self, link: str, event: str, n: int = 1) -> None:
        """Count ``n`` ``event`` on ``link`` (a link class)."""
        if link not in self._counts or event not in EVENTS:
            raise ValueError(f"link {link!r} / event {event!r}: links are {LINK_CLASSES}, "
                             f"events {EVENTS}")
        with self._lock:
            self._counts[link][event] += n

    def add_key(self, key: str, event: str, n: int = 1) -> None:
        """Count ``n`` ``event`` on the link class of ``key``."""
        self.add(link_class(key), event, n)

    def get(self, link: str, event: str) -> int:
        """The count of ``event`` on ``link``."""
        with self._lock:
            return self._counts[link][event]

    def merge(self, other: LinkStats | Mapping[str, Mapping[str, int]]) -> None:
        """Add another process's counts (a LinkStats or its ``as_dict()``)."""
        data = other.as_dict() if isinstance(other, LinkStats) else other
        for link, events in data.items():
            for event, n in events.items():
                self.add(link, event, n)

    def as_dict(self) -> dict[str, dict[str, int]]:
        """``{link class: {event: count}}`` for result.json."""
        with self._lock:
            return {link: dict(events) for link, events in self._counts.items()}
