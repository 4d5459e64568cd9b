"""OUT's manifest (experiment.json, study.json): the code and the config of every pair or
cell whose runs are under OUT/runs, so that a resumed experiment or study reuses a run only
where it would compare with the runs still to come."""

from __future__ import annotations

import hashlib
import importlib.util
import json
from pathlib import Path
from typing import Any

from swarmrt.runtime.config import ConfigError
from swarmrt.runtime.files import write_atomic

DYNAMICS = ("swarmrt.sim", "swarmrt.agents", "swarmrt.runtime.episode",
            "swarmrt.runtime.bus.impairment", "swarmrt.runtime.config")
"""The code a run's trajectory depends on (the world, the agents, the runners, the radio)."""


def code_fingerprint() -> str:
    """A hash of the source of :data:`DYNAMICS`: runs made by other code do not compare with
    these (a changed kernel changes every trajectory while every config stays the same). A
    retrained Method C policy is caught per pair or cell instead: Method C's config hash
    includes the policy file's content, so the A and B runs stay valid when only the policy
    changes."""
    digest = hashlib.sha256()
    for name in DYNAMICS:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise ConfigError(f"cannot find the source of {name}")
        origin = Path(spec.origin)
        files = sorted(origin.parent.rglob("*.py")) if origin.name == "__init__.py" \
            else [origin]
        for f in files:
            digest.update(f.relative_to(origin.parent).as_posix().encode())
            digest.update(f.read_bytes())
    return digest.hexdigest()[:16]


def other_code(out: Path, recorded: str | None, code: str) -> str:
    """The error for an OUT whose runs were made by other code."""
    return (f"{out} holds runs made by other code (dynamics {recorded or 'unrecorded'}, this "
            f"swarmrt's {code}): they would not compare. Use another --out directory, or "
            f"delete {out} to start over")


def recorded_entries(path: Path, key: str, code: str, error: type[ConfigError]
                     ) -> dict[str, Any]:
    """The entries ``{label: {"hash": ..., "config": ...}}`` under ``key`` that the manifest
    ``path`` records, when the code of fingerprint ``code`` made them; {} for a new OUT.
    Raises ``error`` for a file that is no manifest, for runs of other code, and for run
    files under OUT/runs with no manifest beside them (nobody recorded which code made
    them)."""
    out = path.parent
    if not path.exists():
        if next((out / "runs").rglob("*.json"), None) is not None:
            raise error(other_code(out, None, code))
        return {}
    kind = path.stem
    try:
        doc = json.loads(path.read_text())
        entries = doc[key]
        if not isinstance(entries, dict) or not all(
                isinstance(e, dict) and isinstance(e.get("hash"), str)
                and isinstance(e.get("config"), dict) for e in entries.values()):
            raise TypeError(key)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        raise error(f"{path} is not {'an' if kind[0] in 'aeiou' else 'a'} {kind} manifest; "
                    f"use another --out directory, or delete {out}") from None
    if entries and doc.get("code") != code:
        raise error(other_code(out, doc.get("code"), code))
    return entries


def record_entries(path: Path, key: str, code: str, old: dict[str, Any],
                   new: dict[str, tuple[str, dict[str, Any]]], **fields: Any) -> None:
    """Write the manifest: the code's fingerprint ``code``, ``fields``, and the union of
    ``old`` and ``new`` (``{label: (hash, config)}``)."""
    entries = {**old, **{label: {"hash": h, "config": c} for label, (h, c) in new.items()}}
    doc = {**fields, "code": code, key: entries}
    write_atomic(path, json.dumps(doc, indent=1, sort_keys=True) + "\n")
