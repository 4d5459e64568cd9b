"""Validation helpers shared by the lab's configs (``[experiment]``, ``[study]``): each
raises the error class its caller passes, naming the key (``where``)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from swarmrt.runtime.config import ConfigError
from swarmrt.sim.maps import BUILTIN_NAMES, GridMap, MapError, names_map_file, resolve_env

MAX_RUNS = 1_000_000
"""Most runs (episodes x methods x environments, x conditions in a study) one experiment or
study may hold: each is a run file in OUT/runs and an entry of the plan made before the first
run starts. experiments/comm.toml, the largest shipped, has 7440."""
MAX_WORLD_STEPS = 10_000_000_000
"""Most world-steps (runs x steps) one experiment or study may take: experiments/comm.toml's
7.1 million (7440 runs of 956 steps) took 21 min on 2 workers, so this bound is about three
weeks of that machine; more would run for months or years. ``swarmrt study --estimate``
times a study that is within it."""


def env_label(spec: str) -> str:
    """An environment as the lab names it: built-in names upper-cased, anything else (a map
    file, ``cave:SEED``) as written."""
    text = spec.strip()
    return text.upper() if text.upper() in BUILTIN_NAMES else text


def env_slug(env: str) -> str:
    """An environment made file-name safe (``cave:7`` -> ``cave_7``)."""
    return re.sub(r"[^A-Za-z0-9_.]+", "_", env)


def map_identity(env: str, grid: GridMap) -> str:
    """Which map an environment (made as ``grid``) is, whatever its spelling: the name of a
    map the code makes (``cave:01`` and ``cave:1`` are both ``cave:1``), or a map file's
    resolved path."""
    return str(Path(env.strip()).resolve()) if names_map_file(env) else grid.name


def check_envs(where: str, value: Any, error: type[ConfigError] = ConfigError
               ) -> tuple[str, ...]:
    """A config's environments (:func:`check_names`), as :func:`env_label` names them: each
    a map :func:`resolve_env` makes, no map twice (:func:`map_identity`), and no two whose
    runs would have the same file names (:func:`env_slug`); else ``error``."""
    envs = []
    seen: dict[str, str] = {}
    slugs: dict[str, str] = {}
    for given in check_names(where, value, error=error):
        env = env_label(given)
        try:
            identity = map_identity(env, resolve_env(env))
        except (MapError, OSError) as err:
            raise error(f"{where}: {err}") from None
        if identity in seen:
            raise error(f"{where} lists a value twice: {seen[identity]!r} and {given!r} are "
                        f"the same map")
        if env_slug(env) in slugs:
            raise error(f"{where}: {slugs[env_slug(env)]!r} and {given!r} give the same file "
                        f"names ({env_slug(env)}); rename one of the map files")
        seen[identity] = slugs[env_slug(env)] = given
        envs.append(env)
    return tuple(envs)


def check_numbers(where: str, value: Any, lo: float, hi: float, integer: bool,
                  error: type[ConfigError] = ConfigError) -> tuple:
    """``value`` as a tuple (of floats unless ``integer``) if it is a non-empty list of
    numbers (integers if ``integer``; not bools) in [lo, hi], none twice; else ``error``."""
    kinds = (int,) if integer else (int, float)
    if not isinstance(value, list) or not value or any(
            isinstance(v, bool) or not isinstance(v, kinds) or not lo <= v <= hi
            for v in value):
        what = "integers" if integer else "numbers"
        raise error(f"{where} must be a non-empty list of {what} in [{lo}, {hi}], got "
                    f"{value!r}")
    if len(set(value)) != len(value):
        raise error(f"{where} lists a value twice: {value}")
    return tuple(value if integer else (float(v) for v in value))


def check_int(where: str, value: Any, lo: int, hi: int,
              error: type[ConfigError] = ConfigError) -> int:
    """``value`` if it is an integer (not a bool) in [lo, hi], else ``error``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise error(f"{where} must be an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= value <= hi:
        raise error(f"{where} = {value} is out of range [{lo}, {hi}]")
    return value


def check_names(where: str, value: Any, allowed: tuple[str, ...] | None = None,
                empty: bool = False, error: type[ConfigError] = ConfigError
                ) -> tuple[str, ...]:
    """``value`` as a tuple if it is a list of non-empty strings, none twice, each in
    ``allowed`` (if given), and not empty (unless ``empty``); else ``error``."""
    if not isinstance(value, list) or (not value and not empty) or \
            not all(isinstance(v, str) and v.strip() for v in value):
        raise error(f"{where} must be a non-empty list of strings, got {value!r}")
    if len(set(value)) != len(value):
        raise error(f"{where} lists a value twice: {value}")
    for v in value:
        if allowed is not None and v not in allowed:
            raise error(f"{where}: unknown {v!r}; expected one of {', '.join(allowed)}")
    return tuple(value)


def check_sweep(what: str, factors: list[tuple[int, str]], steps: int | None = None,
                error: type[ConfigError] = ConfigError, extra: tuple[int, str] | None = None
                ) -> int:
    """The runs of a sweep, the product of ``factors`` ((count, what it counts), e.g.
    ``(20, "episodes")``) plus ``extra`` (count, what) if given; ``error`` naming every factor
    if they exceed :data:`MAX_RUNS`, or, with ``steps``, runs x steps exceed
    :data:`MAX_WORLD_STEPS`. Checked before anything is planned or run."""
    runs = 1
    for count, _ in factors:
        runs *= count
    shown = " x ".join(f"{count:,} {name}" for count, name in factors)
    if extra is not None:
        runs += extra[0]
        shown = f"{shown} + {extra[0]:,} {extra[1]}"
    if runs > MAX_RUNS:
        names = [name for _, name in [*factors, *([extra] if extra else [])]]
        fewer = names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"
        raise error(f"{what} of {shown} = {runs:,} runs is more than {MAX_RUNS:,} (MAX_RUNS); "
                    f"use fewer {fewer}")
    if steps is not None and runs * steps > MAX_WORLD_STEPS:
        raise error(f"{what} of {runs:,} runs x {steps:,} steps = {runs * steps:,} world-steps "
                    f"is more than {MAX_WORLD_STEPS:,} (MAX_WORLD_STEPS, weeks of a 2-core "
                    f"machine); use fewer runs or steps")
    return runs
