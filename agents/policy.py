"""Method C's learned policy at run time: the numpy forward pass of an exported ``.npz``.

Method C (Section III-D, eqs. 2-8) is a hierarchical policy pi_h = (pi_s, pi_w): the
system-level policy pi_s maps the system agent's state s_u to a_u = (th_b, th_i), the
thresholds the branch / integrate rule uses at that decision (Section IV: "the System Agent
learns the threshold parameters for branching and merging"); the swarm-level policy pi_w,
shared by every swarm agent, maps (s_l, a_u) to a_l = (th, k_e, k_c), the parameters of the
VFH + fuzzy heading choice. The states are :mod:`swarmrt.agents.features`. pi_s may instead
be discrete, eq. 7 as written: a_u in {maintain, branch, integrate}
(:data:`swarmrt.agents.system.DIRECTIVES`), and the rule then only says how (which swarm,
which members, which way); the config's th_b and th_i stay.

Training happens in torch (:mod:`swarmrt.runtime.learn`); what runs an episode never imports
torch. The trained actors are exported to a small ``.npz`` and evaluated here with numpy:

- each level is an MLP with two tanh hidden layers and a linear output (the shape of
  :func:`swarmrt.runtime.learn.a2c.mlp`); the deployed action is the Gaussian's mean (no
  sampling at run time), clipped to [-1, 1] and mapped affinely onto the level's bounds, or
  for a discrete pi_s the index of its largest logit (the first of equals, as torch's argmax);
- a matrix product is summed input by input in a fixed order (:func:`_dense`), not by BLAS,
  whose blocking and so rounding depend on the batch size: a swarm agent evaluating its one
  swarm gets bit for bit the numbers the fast path gets in a batch of hundreds, which keeps
  the three modes on one trajectory.

File format (``FORMAT``): per level ``{level}/w{i}``, ``{level}/b{i}`` (torch's (out, in)
layout, i = 0, 1, 2), ``{level}/low`` and ``{level}/high`` (action bounds in real units),
``{level}/features`` (the feature names the actor was trained on, checked on load),
``system/kind`` (``thresholds``, or ``eq7`` for a discrete pi_s; absent in files from
before it: ``thresholds``), and ``meta``, a JSON string (how it was trained).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from swarmrt.agents.features import swarm_feature_names, system_feature_names
from swarmrt.agents.system import DIRECTIVES

if TYPE_CHECKING:
    from swarmrt.runtime.config import RunConfig

FORMAT = "swarmrt-method-c/1"
LEVELS = ("system", "swarm")
SYSTEM_ACTIONS = ("th_b", "th_i")
"""pi_s's action, in this order."""
SWARM_ACTIONS = ("th", "k_e", "k_c")
"""pi_w's action, in this order."""
SYSTEM_KINDS = ("thresholds", "eq7")
"""pi_s's action: the thresholds (th_b, th_i), or eq. 7's discrete branch / integrate /
maintain (:data:`swarmrt.agents.system.DIRECTIVES`)."""


class PolicyError(ValueError):
    """A policy file is missing, malformed, or was trained on other features."""


def _dense(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x @ w.T + b, summed over the inputs in order: each row's result does not depend on
    the other rows of the batch (BLAS's does, in the last bits)."""
    out = np.broadcast_to(b, (x.shape[0], b.shape[0])).copy()
    for j in range(w.shape[1]):
        out += x[:, j : j + 1] * w[:, j]
    return out


@dataclass(frozen=True)
class Actor:
    """One level's deterministic actor: features -> action in real units."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    low: np.ndarray
    high: np.ndarray
    features: tuple[str, ...]
    kind: str = "thresholds"
    """pi_s's kind (:data:`SYSTEM_KINDS`; pi_w is always a Gaussian): ``eq7`` chooses among
    :data:`DIRECTIVES`, every other actor outputs a Gaussian's mean."""

    def raw(self, obs: np.ndarray) -> np.ndarray:
        """The MLP's output (the Gaussian's mean), shape (batch, actions)."""
        x = np.asarray(obs, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != len(self.features):
            raise PolicyError(f"expected observations of shape (batch, {len(self.features)}), "
                              f"got {x.shape}")
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = _dense(x, w, b)
            if i < last:
                x = np.tanh(x)
        return x

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action in real units: the mean, clipped to [-1, 1], mapped onto [low, high];
        for ``eq7``, the index of the largest logit, shape (batch, 1)."""
        if self.kind == "eq7":
            return np.argmax(self.raw(obs), axis=1)[:, None].astype(np.float64)
        return scale_action(self.raw(obs), self.low, self.high)


def scale_action(u: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map a normalised action in [-1, 1] (clipped first) affinely onto [low, high]."""
    u = np.clip(u, -1.0, 1.0)
    return low + 0.5 * (u + 1.0) * (high - low)


def thresholds_of(action: np.ndarray) -> tuple[int, int]:
    """(th_b, th_i) from pi_s's action in real units: rounded to robots, th_i < th_b."""
    th_b = max(int(np.rint(action[0])), 2)
    th_i = min(max(int(np.rint(action[1])), 0), th_b - 1)
    return th_b, th_i


def system_choice(action: np.ndarray) -> tuple[tuple[int, int] | None, str | None]:
    """(thresholds, directive) of one row of pi_s's action: (th_b, th_i) and None from a
    threshold action, or None and eq. 7's directive from a discrete one (its index)."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape == (1,):
        k = int(a[0])
        if not 0 <= k < len(DIRECTIVES) or k != a[0]:
            raise PolicyError(f"eq. 7's action is an index into {DIRECTIVES}, got {a[0]!r}")
        return None, DIRECTIVES[k]
    return thresholds_of(a), None


def system_decision(t: int, period: int) -> bool:
    """Whether pi_s acts at step t: at every system decision (eq. 7's rule runs then)."""
    return t > 0 and t % period == 0


def swarm_decision(t: int, period: int) -> bool:
    """Whether pi_w acts at step t: one step after each system decision, when the plan with
    the new a_u has crossed the radio (and at step 1, with the config's thresholds)."""
    return t >= 1 and (t - 1) % period == 0


class Decider(Protocol):
    """What chooses Method C's actions: the exported :class:`Policy`, or a policy in training.

    Both take a batch of states (rows) and return actions in real units.
    """

    def decide_system(self, obs: np.ndarray) -> np.ndarray:
        """a_u = (th_b, th_i) per row of system states, shape (batch, 2); or eq. 7's
        directive as an index into :data:`DIRECTIVES`, shape (batch, 1)."""
        ...

    def decide_swarm(self, obs: np.ndarray, worlds: np.ndarray) -> np.ndarray:
        """a_l = (th, k_e, k_c) per row of swarm states (of world ``worlds[row]``)."""
        ...


@dataclass(frozen=True)
class Policy:
    """pi_s and pi_w as exported by training (a :class:`Decider`)."""

    pi_s: Actor
    pi_w: Actor
    meta: dict[str, Any] = field(default_factory=dict)

    def decide_system(self, obs: np.ndarray) -> np.ndarray:
        """a_u per row: pi_s's deterministic action in real units."""
        return self.pi_s.act(obs)

    def decide_swarm(self, obs: np.ndarray, worlds: np.ndarray) -> np.ndarray:
        """a_l per row: pi_w's deterministic action in real units."""
        return self.pi_w.act(obs)


SHIPPED = Path(__file__).resolve().parent / "policies" / "method_c.npz"
"""The policy shipped with swarmrt, used when ``[policy] file`` is empty."""


def policy_path(cfg: RunConfig) -> Path:
    """The policy file a config names (``[policy] file``, or :data:`SHIPPED`)."""
    return Path(cfg.policy.file) if cfg.policy.file else SHIPPED


def policy_for(cfg: RunConfig) -> Policy:
    """The policy of a Method C config, read once per file version."""
    path = policy_path(cfg)
    try:
        stamp = path.stat().st_mtime_ns
    except OSError:
        stamp = -1
    k = cfg.swarm.mobility_sectors
    return _load_cached(str(path), stamp, system_feature_names(k), swarm_feature_names(k))


@functools.lru_cache(maxsize=4)
def _load_cached(path: str, stamp: int, system: tuple[str, ...], swarm: tuple[str, ...]
                 ) -> Policy:
    return load_policy(path, system, swarm)


def policy_identity(file: str | Path = "") -> dict[str, Any]:
    """Which policy a Method C run used (its result.json's ``policy``): the file (empty: the
    shipped one), its content's sha256 and what training wrote about it."""
    path = Path(file) if file else SHIPPED
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        meta = _read_meta(_read_arrays(path), path, required=False)
    except OSError as err:
        return {"file": str(path), "error": f"cannot be read: {err}"}
    except PolicyError as err:
        return {"file": str(path), "error": str(err)}
    trained = {k: meta[k] for k in ("trained_on", "episodes", "env_steps", "seconds")
               if k in meta}
    return {"file": str(path), "shipped": path == SHIPPED, "sha256": digest, **trained}


def save_policy(path: str | Path, actors: dict[str, dict[str, Any]], meta: dict[str, Any]
                ) -> Path:
    """Write a policy file. ``actors[level]`` has ``weights``, ``biases`` (lists of arrays),
    ``low``, ``high`` and ``features``."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {"format": np.array(FORMAT),
                                     "meta": np.array(json.dumps(meta, sort_keys=True))}
    for level in LEVELS:
        a = actors[level]
        for i, (w, b) in enumerate(zip(a["weights"], a["biases"], strict=True)):
            arrays[f"{level}/w{i}"] = np.asarray(w, dtype=np.float32)
            arrays[f"{level}/b{i}"] = np.asarray(b, dtype=np.float32)
        arrays[f"{level}/low"] = np.asarray(a["low"], dtype=np.float64)
        arrays[f"{level}/high"] = np.asarray(a["high"], dtype=np.float64)
        arrays[f"{level}/features"] = np.array(list(a["features"]))
    arrays["system/kind"] = np.array(actors["system"].get("kind", "thresholds"))
    path.parent.mkdir(parents=True, exist_ok=True)
    # a temporary file beside it, renamed: a reader (or a killed writer) never sees half a file
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with tmp.open("wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def load_policy(path: str | Path, system_features: tuple[str, ...],
                swarm_features: tuple[str, ...]) -> Policy:
    """Read a policy file and check it was trained on these features."""
    path = Path(path)
    if not path.exists():
        raise PolicyError(f"policy file {path} does not exist: train one with `swarmrt train "
                          f"--config experiments/method_c.toml`, or name another in "
                          f"[policy] file")
    data = _read_arrays(path)
    if "format" not in data or str(data["format"]) != FORMAT:
        raise PolicyError(f"policy file {path} is not a {FORMAT} file")
    meta = _read_meta(data, path, required=True)
    expected = {"system": system_features, "swarm": swarm_features}
    actors = {level: _actor(data, level, expected[level], path) for level in LEVELS}
    return Policy(actors["system"], actors["swarm"], meta)


_UNREADABLE = (KeyError, ValueError, OSError, zipfile.BadZipFile, zlib.error, EOFError,
               TypeError)
"""What numpy raises on a damaged .npz: a cut zip, a bad member."""
_ZIP_STARTS = (b"PK\x03\x04", b"PK\x05\x06")
"""How a zip file (an .npz) begins: what ``np.load`` reads as an archive; anything else it
tries as an .npy array, then as a pickle."""
_NPY_START = b"\x93NUMPY"
_TEXT_BYTES = bytes([*range(32, 127), *b"\t\n\r\f", *range(128, 256)])
"""The bytes of text: printable ASCII, white space, and those of non-ASCII UTF-8."""


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    """Every array of an .npz, read in full (a damaged member fails here, not later)."""
    try:
        with path.open("rb") as f:
            head = f.read(512)
        if head.startswith(_ZIP_STARTS):
            with np.load(path, allow_pickle=False) as data:
                return {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise
    except _UNREADABLE as err:
        raise PolicyError(f"policy file {path} cannot be read as .npz "
                          f"({type(err).__name__}: {err})") from None
    kind = _kind_of(head)
    but = f" but {kind}" if kind else ""
    raise PolicyError(f"policy file {path} cannot be read: it is not an archive (.npz, a zip "
                      f"file){but}; `swarmrt train` exports one")


def _kind_of(head: bytes) -> str | None:
    """What a file that is no zip is, from its first bytes (None: some other binary file)."""
    if not head:
        return "an empty file"
    if head.startswith(_NPY_START):
        return "one .npy array"
    if not head.translate(None, _TEXT_BYTES):
        return "a text file"
    return None


def _read_meta(data: dict[str, np.ndarray], path: Path, required: bool) -> dict[str, Any]:
    """The ``meta`` member: a JSON object (how the policy was trained)."""
    if "meta" not in data:
        if required:
            raise PolicyError(f"policy file {path} lacks meta")
        return {}
    try:
        meta = json.loads(str(data["meta"]))
    except ValueError as err:
        raise PolicyError(f"policy file {path}: its meta is not JSON ({err})") from None
    if not isinstance(meta, dict):
        raise PolicyError(f"policy file {path}: its meta must be a JSON object, got "
                          f"{type(meta).__name__}")
    return meta


def _actor(data: dict[str, np.ndarray], level: str, features: tuple[str, ...], path: Path
           ) -> Actor:
    try:
        weights = tuple(data[f"{level}/w{i}"].astype(np.float64) for i in range(3))
        biases = tuple(data[f"{level}/b{i}"].astype(np.float64) for i in range(3))
        low = data[f"{level}/low"].astype(np.float64)
        high = data[f"{level}/high"].astype(np.float64)
        names = tuple(str(x) for x in data[f"{level}/features"])
    except KeyError as err:
        raise PolicyError(f"policy file {path} lacks {err.args[0]}") from None
    except (ValueError, TypeError) as err:
        raise PolicyError(f"policy file {path}: its {level} arrays are malformed "
                          f"({err})") from None
    if names != tuple(features):
        raise PolicyError(f"policy file {path}: its {level} policy was trained on features "
                          f"{list(names)}, this version computes {list(features)}; retrain it")
    kind = str(data["system/kind"]) if level == "system" and "system/kind" in data \
        else "thresholds"
    if kind not in SYSTEM_KINDS:
        raise PolicyError(f"policy file {path}: system/kind must be one of {SYSTEM_KINDS}, "
                          f"got {kind!r}")
    n_actions = len(DIRECTIVES) if kind == "eq7" else \
        len(SYSTEM_ACTIONS if level == "system" else SWARM_ACTIONS)
    n_in = len(features)
    for w, b in zip(weights, biases, strict=True):
        if w.ndim != 2 or w.shape[1] != n_in or b.shape != (w.shape[0],):
            raise PolicyError(f"policy file {path}: {level} layer shapes do not chain "
                              f"({w.shape} after {n_in} inputs)")
        n_in = w.shape[0]
    if n_in != n_actions or low.shape != (n_actions,) or high.shape != (n_actions,):
        raise PolicyError(f"policy file {path}: {level} policy must output {n_actions} actions")
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low <= high)):
        raise PolicyError(f"policy file {path}: {level} action bounds are not ordered and finite")
    if not all(np.all(np.isfinite(a)) for a in (*weights, *biases)):
        raise PolicyError(f"policy file {path}: {level} weights are not finite")
    return Actor(weights, biases, low, high, names, kind)
