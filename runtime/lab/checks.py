"""Validation helpers shared by the lab's configs (``[experiment]``, ``[study]``): each
raises the error class its caller passes, naming the key (``where``)."""

from __future__ import annotations

from typing import Any

from swarmrt.runtime.config import ConfigError
from swarmrt.sim.maps import BUILTIN_NAMES


def env_label(spec: str) -> str:
    """An environment as the lab names it: built-in names upper-cased, anything else (a map
    file, ``cave:SEED``) as written."""
    text = spec.strip()
    return text.upper() if text.upper() in BUILTIN_NAMES else text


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
