"""Training Method C: hierarchical A2C on the batched fast path (Section III-D, eqs. 2-8).

**What is learned.** pi_s (the system agent) chooses a_u = (th_b, th_i) at each decision,
or with ``[actions] system = "eq7"`` eq. 7's maintain / branch / integrate (a categorical
actor); pi_w (every swarm agent, shared weights) chooses a_l = (th, k_e, k_c) one step later,
seeing the thresholds in force in its state (:mod:`swarmrt.agents.policy`,
:mod:`swarmrt.agents.features`). The continuous actions are Gaussian over [-1, 1], mapped
onto the bounds of ``[actions]``.

**One transition = one decision period** ("macro step" k, P = ``decision_period`` steps) of
one world: its state is (s_u at step kP, every swarm's s_l at kP + 1), its joint action is
(a_u, every a_l), its reward r_k is earned over steps kP .. (k+1)P (:func:`reward`). Macro
step 0 has no system decision (the first is at step P) and is not learned from.

**Value and objective.** As eq. 5, V_h(s) = V_s(s_u) + E_pi_w[V_w(s_l, a_u)], the expectation
taken as the mean of V_w over the world's swarms (s_l contains a_u). The n-step return G_k of
the team reward (eq. 6, discount gamma) is bootstrapped from V_h; the advantage
A_k = G_k - V_h(s_k) weights the joint log-probability log pi_s(a_u|s_u) + sum_l
log pi_w(a_l|s_l, a_u); the loss is :func:`swarmrt.runtime.learn.a2c.a2c_loss`'s, with the
entropy bonus of both levels. V_w sees a_u, so the system's baseline depends on its own
action: a small bias we accept for eq. 5's decomposition (the paper's choice, not a CleanRL
one).

**Synchronous and batched.** W = ``num_envs`` worlds (seeds differ per world and episode) run
in one :class:`~swarmrt.runtime.episode.fast.FastRunner`; the policies are evaluated once per
decision for all worlds (pi_s) and all swarms of all worlds (pi_w). Every world ends its
episode at the same step, so an update never straddles two episodes of one world.

**Reproducible.** torch is seeded and single-threaded, the sampling uses torch's generator,
the world seeds follow from (seed, episode, world); a checkpoint holds the networks, the
optimiser, torch's RNG state and the curve so far, and is written at episode ends, so
``--resume`` continues exactly where the run was cut. Only what cannot change the trained
numbers may differ on resume (:func:`resume_differences`).

**Divergence.** Every update checks its loss before the step and the networks after it
(:func:`~swarmrt.runtime.learn.a2c.broken_network`); the first that is not finite stops
training with :class:`~swarmrt.runtime.learn.a2c.TrainingDiverged`, and only the last
finished episode's state (finite) is on disk. Its message, and that of a training stopped
by Ctrl-C, SIGTERM or SIGHUP (:class:`~swarmrt.runtime.interrupt.Interrupted`), names the
checkpoint file the output dir keeps and the episode it is from (:meth:`Trainer.kept`).

**Validation** (``[train] validate_every``): the policy as deployed (numpy, deterministic
actions) is run on validation worlds every so many episodes; validation.csv logs its R(T)
and best_policy.npz is the best so far. A2C's curve can rise and fall again (the eq.-7 run
of docs/method_c.md did), and the last checkpoint is then not the best policy.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import signal
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from swarmrt.agents.features import swarm_feature_names, system_feature_names
from swarmrt.agents.policy import (
    SWARM_ACTIONS,
    SYSTEM_ACTIONS,
    SYSTEM_KINDS,
    load_policy,
    scale_action,
)
from swarmrt.agents.system import DIRECTIVES
from swarmrt.runtime.config import ConfigError, RunConfig, from_dict, read_toml
from swarmrt.runtime.episode.fast import FastRunner
from swarmrt.runtime.files import atomic_path
from swarmrt.runtime.interrupt import Interrupted, stop_signals
from swarmrt.runtime.learn.a2c import (
    A2CArgs,
    Agent,
    TrainingDiverged,
    a2c_loss,
    broken_network,
    nonfinite_loss,
    optimise,
    seed_everything,
)
from swarmrt.runtime.learn.export import export_policy
from swarmrt.runtime.learn.spec import ActionSection, RewardSection, reward
from swarmrt.runtime.progress import Progress
from swarmrt.sim.maps import GridMap, resolve_env


@dataclass(frozen=True)
class TrainSection:
    """``[train]``: what to train on, and where the outputs go."""

    env: str = "C"
    """Environment of the training episodes (A, B, C, cave:SEED or a map file)."""
    robots: int = 20
    """Robots per world."""
    episode_steps: int = 956
    """Steps per training episode (the experiments' T, `[run] steps`' default)."""
    out: str = "results/method_c"
    """Output directory: curve.csv, curve.png, checkpoint.pt, policy.npz (the last), and with
    validation validation.csv and best_policy.npz."""
    checkpoint_every: int = 1
    """Write a checkpoint (and the policy) every this many episodes."""
    validate_every: int = 0
    """Every this many episodes, run the policy as it is deployed (its deterministic actions,
    in numpy) on the validation worlds, log it to validation.csv and keep the best so far as
    best_policy.npz (0: never). It draws on no training randomness: the training run is
    the same with or without it."""
    validate_episodes: int = 24
    """Validation worlds, seeds ``validate_seed`` on."""
    validate_seed: int = 500
    """First validation seed: neither the experiments' (1000..) nor training's (10^7..); the
    last, ``validate_seed + validate_episodes - 1``, must stay below 1000."""


@dataclass(frozen=True)
class TrainConfig:
    """A whole training config (experiments/method_c.toml)."""

    train: TrainSection
    a2c: A2CArgs
    reward: RewardSection
    actions: ActionSection
    run: RunConfig
    """The run config of the training episodes (method C; dynamics sections passed through)."""


_SEED_BASE, _SEED_STRIDE = 10_000_000, 100_003
"""World seeds of training: base + (seed * stride + episode) * worlds + world; a budget is at
most ``stride`` episodes, so no two ``[a2c] seed`` share a world."""

_OWN = {"train": TrainSection, "a2c": A2CArgs, "reward": RewardSection,
        "actions": ActionSection}
_PASSED = ("robot", "sensors", "individual", "swarm", "system")
"""Run-config sections a training config may set (the dynamics it trains on)."""


def _typed(section: str, cls: type, values: Any) -> Any:
    if not isinstance(values, dict):
        raise ConfigError(f"[{section}] must be a table, got {values!r}")
    known = {f.name: f for f in fields(cls)}
    default = cls()
    out = {}
    for key, value in values.items():
        if key not in known:
            raise ConfigError(f"unknown key {key!r} in [{section}]; known: {', '.join(known)}")
        want = type(getattr(default, key))
        ok = isinstance(value, want) and not (want is not bool and isinstance(value, bool))
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            value, ok = float(value), True
        if not ok:
            raise ConfigError(f"[{section}] {key} must be {want.__name__}, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"[{section}] {key} must be finite, got {value!r}")
        out[key] = value
    try:
        return replace(default, **out)
    except ValueError as err:  # the section's own rules (A2CArgs checks its values)
        raise ConfigError(f"[{section}] {err}") from None


def train_config(data: dict[str, Any]) -> TrainConfig:
    """Validate a training config's data (sections ``_OWN`` and the run sections ``_PASSED``)."""
    for name in data:
        if name not in _OWN and name not in _PASSED:
            raise ConfigError(f"unknown section [{name}] in a training config; known: "
                              f"{', '.join([*_OWN, *_PASSED])}")
    parts = {name: _typed(name, cls, data.get(name, {})) for name, cls in _OWN.items()}
    t, a, act = parts["train"], parts["a2c"], parts["actions"]
    for ok, what in ((bool(t.out.strip()), f"[train] out must be a non-empty path, got "
                                           f"{t.out!r}"),
                     (t.robots >= 1, "[train] robots must be >= 1"),
                     (t.episode_steps >= 1, "[train] episode_steps must be >= 1"),
                     (t.checkpoint_every >= 1, "[train] checkpoint_every must be >= 1"),
                     (t.validate_every >= 0, "[train] validate_every must be >= 0"),
                     (t.validate_episodes >= 1, "[train] validate_episodes must be >= 1"),
                     (0 <= t.validate_seed < 1000, "[train] validate_seed must be in [0, 1000): "
                                                   "the experiments use 1000.."),
                     (t.validate_seed + t.validate_episodes <= 1000,
                      f"[train] validate_seed + validate_episodes = "
                      f"{t.validate_seed + t.validate_episodes} must be at most 1000: the "
                      f"validation seeds {t.validate_seed}.."
                      f"{t.validate_seed + t.validate_episodes - 1} must stay below the "
                      f"experiments' (1000..)"),
                     (2 <= act.th_b_min <= act.th_b_max, "[actions] need 2 <= th_b_min <= "
                                                          "th_b_max"),
                     (0 <= act.th_i_min <= act.th_i_max, "[actions] need 0 <= th_i_min <= "
                                                          "th_i_max"),
                     (0 <= act.th_min <= act.th_max <= 1, "[actions] need 0 <= th_min <= "
                                                           "th_max <= 1"),
                     (0 <= act.k_e_min <= act.k_e_max, "[actions] need 0 <= k_e_min <= k_e_max"),
                     (0 <= act.k_c_min <= act.k_c_max, "[actions] need 0 <= k_c_min <= k_c_max"),
                     (act.system in SYSTEM_KINDS, f"[actions] system must be one of "
                                                  f"{', '.join(SYSTEM_KINDS)}")):
        if not ok:
            raise ConfigError(what)
    episodes = budget_episodes(a, t)
    if episodes > _SEED_STRIDE:
        raise ConfigError(f"[a2c] total_timesteps = {a.total_timesteps} buys {episodes} "
                          f"episodes; at most {_SEED_STRIDE} (beyond that a seed's training "
                          f"worlds would be the next seed's)")
    top = max_seed(episodes, a.num_envs)
    if a.seed > top:
        raise ConfigError(f"[a2c] seed = {a.seed} is too large: with {episodes} episode"
                          f"{'s' * (episodes != 1)} of "
                          f"{a.num_envs} worlds the world seeds (10^7 + (seed * 100003 + "
                          f"episode) * num_envs + world) must fit in 64 bits, so seed must be "
                          f"at most {top}")
    run = {"run": {"method": "C", "env": t.env, "robots": t.robots, "steps": t.episode_steps,
                   "seed": a.seed}}
    run.update({name: data[name] for name in _PASSED if name in data})
    cfg = from_dict(run)
    period = cfg.system.decision_period
    if t.episode_steps < 2 * period:
        raise ConfigError(f"[train] episode_steps = {t.episode_steps} is shorter than two "
                          f"decision periods ([system] decision_period = {period}): the first "
                          f"period has no decision, so no transition would be learned; use "
                          f"at least {2 * period} steps")
    return TrainConfig(t, a, parts["reward"], act, cfg)


def budget_episodes(a: A2CArgs, t: TrainSection) -> int:
    """Episodes the budget ``[a2c] total_timesteps`` buys (at least one)."""
    return max(math.ceil(a.total_timesteps / (a.num_envs * t.episode_steps)), 1)


def load_train_config(path: str | Path) -> TrainConfig:
    """Read and validate a training config file."""
    try:
        return train_config(read_toml(path, "training config"))
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


# -- the policy in training -------------------------------------------------------------------


class Rollout:
    """The transitions of the current update: per macro step, per world."""

    def __init__(self) -> None:
        self.steps: list[dict[str, Any]] = []

    def open(self) -> dict[str, Any]:
        """Start a macro step; its system and swarm parts are filled by the decider."""
        self.steps.append({"reward": None})
        return self.steps[-1]


class TrainingDecider:
    """A :class:`~swarmrt.agents.policy.Decider` that samples from the torch policies and
    stores what it chose into the current macro step of the rollout."""

    def __init__(self, system: Agent, swarm: Agent, actions: ActionSection) -> None:
        self.system, self.swarm = system, swarm
        self.system_bounds, self.swarm_bounds = actions.system_bounds(), actions.swarm()
        self.current: dict[str, Any] = {}

    def decide_system(self, obs: np.ndarray) -> np.ndarray:
        """Sample a_u for every world; remember state and action."""
        x = torch.as_tensor(obs, dtype=torch.float32)
        u = _sample(self.system, "pi_s", x)
        self.current["system_obs"], self.current["system_act"] = x, u
        if self.system.discrete:  # eq. 7: the index of the directive
            return u.numpy().astype(np.float64)[:, None]
        return scale_action(u.numpy().astype(np.float64), *self.system_bounds)

    def decide_swarm(self, obs: np.ndarray, worlds: np.ndarray) -> np.ndarray:
        """Sample a_l for every swarm of every world; remember states, actions, worlds."""
        x = torch.as_tensor(obs, dtype=torch.float32)
        u = _sample(self.swarm, "pi_w", x)
        self.current["swarm_obs"], self.current["swarm_act"] = x, u
        self.current["swarm_world"] = torch.as_tensor(worlds, dtype=torch.int64)
        return scale_action(u.numpy().astype(np.float64), *self.swarm_bounds)


def _sample(agent: Agent, name: str, x: torch.Tensor) -> torch.Tensor:
    """An action of ``agent`` per row of ``x``; a distribution whose parameters or samples
    are not finite is a :class:`TrainingDiverged` (every update checks the networks first,
    so this is the last guard)."""
    try:
        with torch.no_grad():
            u = agent.distribution(x).sample()
    except ValueError:  # torch's check of the distribution's parameters
        u = None
    if u is None or not bool(torch.isfinite(u).all()):
        raise TrainingDiverged(f"{name}'s action distribution is not finite")
    return u


def value_h(system: Agent, swarm: Agent, step: dict[str, Any], n_worlds: int) -> torch.Tensor:
    """V_h per world (eq. 5): V_s(s_u) + mean over the world's swarms of V_w(s_l, a_u)."""
    v = system.get_value(step["system_obs"])
    if "swarm_obs" not in step:
        return v
    vw = swarm.get_value(step["swarm_obs"])
    world = step["swarm_world"]
    total = torch.zeros(n_worlds).index_add(0, world, vw)
    count = torch.zeros(n_worlds).index_add(0, world, torch.ones_like(vw))
    return v + total / count.clamp(min=1.0)


def joint_logprob(system: Agent, swarm: Agent, step: dict[str, Any], n_worlds: int
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """log pi_s(a_u) + sum_l log pi_w(a_l), per world, and the mean entropy of both levels."""
    _, logp, ent_s, _ = system.get_action_and_value(step["system_obs"], step["system_act"])
    entropy = ent_s.mean()
    if "swarm_obs" in step:
        _, lw, ent_w, _ = swarm.get_action_and_value(step["swarm_obs"], step["swarm_act"])
        logp = logp + torch.zeros(n_worlds).index_add(0, step["swarm_world"], lw)
        entropy = entropy + ent_w.mean()
    return logp, entropy


# -- the loop ---------------------------------------------------------------------------------

ACTION_FIELDS = ("th_b_mean", "th_i_mean", "th_mean", "k_e_mean", "k_c_mean",
                 "branch_share", "integrate_share")
"""The curve's mean actions in force over an episode's decisions (a_u, then a_l), and with
an eq. 7 pi_s the share of decisions that chose branch and integrate (else empty)."""
CURVE_FIELDS = ("episode", "env_steps", "updates", "seconds", "mean_return",
                "final_rate_mean", "final_rate_median", "final_rate_min", "policy_loss",
                "value_loss", "entropy", *ACTION_FIELDS)
"""The columns of curve.csv, one row per episode."""
CURVE_SMOOTHING = 10
"""Episodes averaged in curve.png's trend line (each episode's worlds have other seeds)."""


def episode_seeds(seed: int, episode: int, worlds: int) -> list[int]:
    """World seeds of one training episode (never the experiments' 1000.. range)."""
    base = _SEED_BASE + (seed * _SEED_STRIDE + episode) * worlds
    return [base + i for i in range(worlds)]


def max_seed(episodes: int, worlds: int) -> int:
    """The largest ``[a2c] seed`` whose :func:`episode_seeds` of ``episodes`` episodes all fit
    in an int64 (the fast path's seed arrays)."""
    # the last seed is _SEED_BASE + (seed * _SEED_STRIDE + episodes) * worlds - 1
    return ((2**63 - _SEED_BASE) // worlds - episodes) // _SEED_STRIDE


CHECKPOINT_KEYS = frozenset({"system", "swarm", "optimizer", "rng", "episode", "env_steps",
                             "updates", "seconds", "curve", "config"})
"""What a checkpoint.pt holds (and ``validations``, absent in older ones): tensors, numbers
and plain containers only, so it is read with ``weights_only``."""


def _first_line(err: BaseException) -> str:
    """The first sentence of an error's message (torch's run to paragraphs)."""
    text = " ".join(str(err).split())
    return text.split(". ")[0][:200] if text else repr(err)


def _unreadable(path: Path, why: str) -> ConfigError:
    return ConfigError(f"{path} is not a readable training checkpoint ({why}); start a new "
                       f"--out")


def _check_saved_network(name: str, saved: Any, own: dict[str, torch.Tensor]) -> None:
    """A checkpoint's network ``saved`` has the layers and shapes of ``own`` and finite
    weights (raises ValueError)."""
    if not isinstance(saved, dict) or saved.keys() != own.keys():
        raise ValueError(f"its {name} network has other layers")
    for key, value in own.items():
        if not isinstance(saved[key], torch.Tensor) or saved[key].shape != value.shape:
            got = getattr(saved[key], "shape", type(saved[key]).__name__)
            raise ValueError(f"its {name} network's {key} is {tuple(got)}, this config's is "
                             f"{tuple(value.shape)} (another feature set or [a2c] hidden?)")
        if not bool(torch.isfinite(saved[key]).all()):
            raise ValueError(f"its {name} network's {key} is not finite (a diverged run)")


class Trainer:
    """One training run: its config, networks, optimiser, curve and outputs."""

    def __init__(self, cfg: TrainConfig, out: Path | None = None) -> None:
        self.cfg = cfg
        if out is not None and not str(out).strip():
            raise ConfigError(f"--out must be a non-empty path, got {str(out)!r}")
        self.out = Path(out if out is not None else cfg.train.out)
        seed_everything(cfg.a2c.seed)
        run = cfg.run
        self.grid: GridMap = resolve_env(run.run.env)
        k = run.swarm.mobility_sectors
        self.features = {"system": system_feature_names(k), "swarm": swarm_feature_names(k)}
        system_space = gym.spaces.Discrete(len(DIRECTIVES)) if cfg.actions.system == "eq7" \
            else _box(len(SYSTEM_ACTIONS))
        a = cfg.a2c
        self.system = Agent(len(self.features["system"]), system_space, a.hidden,
                            a.log_std_init)
        self.swarm = Agent(len(self.features["swarm"]), _box(len(SWARM_ACTIONS)), a.hidden,
                           a.log_std_init)
        self.params = [*self.system.parameters(), *self.swarm.parameters()]
        self.optimizer = torch.optim.Adam(self.params, lr=a.learning_rate, eps=1e-5)
        self.episode = 0
        self.env_steps = 0
        self.updates = 0
        self.seconds = 0.0
        self.curve: list[dict[str, Any]] = []
        self.validations: list[dict[str, Any]] = []
        self.saved_episode: int | None = None
        """The episode of the checkpoint on disk (None: this run has written or resumed
        none)."""

    # -- checkpoints ------------------------------------------------------------------------

    @property
    def checkpoint_path(self) -> Path:
        """Where the checkpoint lives."""
        return self.out / "checkpoint.pt"

    def state(self) -> dict[str, Any]:
        """What a checkpoint holds (:data:`CHECKPOINT_KEYS`); the tensors are the live ones."""
        return {"system": self.system.state_dict(), "swarm": self.swarm.state_dict(),
                "optimizer": self.optimizer.state_dict(), "rng": torch.get_rng_state(),
                "episode": self.episode, "env_steps": self.env_steps,
                "updates": self.updates, "seconds": self.seconds, "curve": self.curve,
                "validations": self.validations, "config": _plain(self.cfg)}

    def save(self) -> None:
        """Checkpoint (at an episode end), curve files and the exported policy."""
        self.out.mkdir(parents=True, exist_ok=True)
        with atomic_path(self.checkpoint_path) as tmp:
            torch.save(self.state(), tmp)
        self.saved_episode = self.episode
        self.export(self.out / "policy.npz")
        write_curve(self.out, self.curve)

    def kept(self) -> str:
        """What the output dir keeps for ``--resume``, for the line a stopped training ends
        with: the checkpoint file and the episode it is from, or that there is none."""
        if self.saved_episode is None:
            return f"no checkpoint was written ({self.checkpoint_path} does not exist)"
        return f"kept {self.checkpoint_path} (episode {self.saved_episode})"

    def resume(self) -> None:
        """Continue from the checkpoint in the output directory.

        Everything is read and checked (keys, network and optimiser shapes) before any state
        of this trainer changes; a file that is no checkpoint of this run is a ConfigError.
        """
        path = self.checkpoint_path
        if not path.exists():
            raise FileNotFoundError(f"no checkpoint to resume at {path}; start without --resume")
        try:
            state = torch.load(path, weights_only=True)
        except Exception as err:  # torch raises many kinds on a damaged or foreign file
            raise _unreadable(path, f"{type(err).__name__}: {_first_line(err)}") from None
        if not isinstance(state, dict):
            raise _unreadable(path, f"it holds a {type(state).__name__}, not a checkpoint")
        missing = sorted(CHECKPOINT_KEYS - state.keys())
        if missing:
            raise _unreadable(path, f"it lacks {', '.join(missing)}")
        if not isinstance(state["config"], dict):
            raise _unreadable(path, f"its config is a {type(state['config']).__name__}")
        differ = resume_differences(state["config"], _plain(self.cfg),
                                    bool(state.get("validations")))
        if differ:
            raise ConfigError(f"{path} was written by another training config "
                              f"({'; '.join(differ[:4])}); only the budget ([a2c] "
                              f"total_timesteps, unless anneal_lr) and where and how often "
                              f"outputs are written ([train] {', '.join(OUTPUT_KEYS)}) may "
                              f"change on --resume: resume with that config or start a new "
                              f"--out")
        try:
            self._adopt(state)
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as err:
            raise _unreadable(path, _first_line(err)) from None
        self.saved_episode = self.episode

    def _adopt(self, state: dict[str, Any]) -> None:
        """Continue from ``state`` (a checkpoint's); raises, leaving this trainer as it was,
        when it does not fit."""
        system, swarm, optimizer = self._restored(state)
        self.system, self.swarm, self.optimizer = system, swarm, optimizer
        self.params = [*system.parameters(), *swarm.parameters()]
        torch.set_rng_state(state["rng"])
        self.episode, self.env_steps = state["episode"], state["env_steps"]
        self.updates, self.seconds = state["updates"], float(state["seconds"])
        self.curve, self.validations = state["curve"], state.get("validations", [])

    def _restored(self, state: dict[str, Any]) -> tuple[Agent, Agent, torch.optim.Optimizer]:
        """Copies of the networks and a new optimiser with the checkpoint's state, checked
        against this config's shapes (raises; this trainer is left as it was)."""
        system, swarm = copy.deepcopy(self.system), copy.deepcopy(self.swarm)
        for name, net in (("system", system), ("swarm", swarm)):
            _check_saved_network(name, state[name], net.state_dict())
            net.load_state_dict(state[name])
        params = [*system.parameters(), *swarm.parameters()]
        optimizer = torch.optim.Adam(params, lr=self.cfg.a2c.learning_rate, eps=1e-5)
        optimizer.load_state_dict(state["optimizer"])
        for i, param in enumerate(params):
            for key, value in optimizer.state.get(param, {}).items():
                if key != "step" and getattr(value, "shape", None) != param.shape:
                    raise ValueError(f"its optimiser state {key} of parameter {i} does not "
                                     f"fit the network")
        rng = state["rng"]
        if not isinstance(rng, torch.Tensor) or rng.dtype != torch.uint8 \
                or rng.shape != torch.get_rng_state().shape:
            raise ValueError("its RNG state is not torch's")
        counts = [state[k] for k in ("episode", "env_steps", "updates")]
        if not all(isinstance(c, int) and c >= 0 for c in counts) \
                or not isinstance(state["seconds"], int | float):
            raise ValueError(f"its counters are malformed: {counts}, {state['seconds']!r}")
        rows = state["curve"], state.get("validations", [])
        if not all(isinstance(x, list) and all(isinstance(r, dict) for r in x) for x in rows):
            raise ValueError("its curve or validations are not lists of rows")
        return system, swarm, optimizer

    def export(self, path: Path) -> Path:
        """The current policies as the .npz Method C runs."""
        bounds = {"system": self.cfg.actions.system_bounds(), "swarm": self.cfg.actions.swarm()}
        meta = {"trained_on": self.cfg.run.run.env, "episodes": self.episode,
                "env_steps": self.env_steps, "seconds": round(self.seconds, 1),
                "config": _plain(self.cfg)}
        return export_policy(path, self.system, self.swarm, bounds, self.features, meta)

    # -- training ---------------------------------------------------------------------------

    def total_episodes(self) -> int:
        """Episodes the budget buys (at least one)."""
        return budget_episodes(self.cfg.a2c, self.cfg.train)

    def train(self, progress: Progress | None = None) -> list[dict[str, Any]]:
        """Train until the budget is spent; returns the learning curve (one row per episode)."""
        total = self.total_episodes()
        try:
            self._train(total, progress)
        except KeyboardInterrupt as err:  # Ctrl-C, or SIGTERM / SIGHUP (stop_signals)
            raise self._interrupted(err) from None
        return self.curve

    def _train(self, total: int, progress: Progress | None) -> None:
        unsaved: dict[str, Any] | None = None  # the last episode's state when not on disk
        while self.episode < total:
            started = time.monotonic()
            try:
                row = self.run_episode()
            except TrainingDiverged as err:
                raise self._diverged(err, unsaved) from None
            self.seconds += time.monotonic() - started
            row["seconds"] = round(self.seconds, 2)
            self.curve.append(row)
            every = self.cfg.train.validate_every
            if every and self.episode % every == 0:
                self.validations.append(self.validate())
            unsaved = self._save_or_keep(total)
            if progress is not None:
                progress.update_to(self.env_steps, episode=self.episode,
                                   R=f"{row['final_rate_mean']:.1%}")

    def _save_or_keep(self, total: int) -> dict[str, Any] | None:
        """At an episode end: save when a checkpoint is due (returns None), else return a
        copy of the state, which a divergence before the next checkpoint saves."""
        if self.episode % self.cfg.train.checkpoint_every == 0 or self.episode == total:
            self.save()
            return None
        return copy.deepcopy(self.state())

    def _diverged(self, err: TrainingDiverged, unsaved: dict[str, Any] | None
                  ) -> TrainingDiverged:
        """Stop a diverged training: the last finished episode's state goes to disk if it is
        not there yet (its weights are finite: every update checks them); returns the
        error to raise."""
        at = self.episode + 1
        if unsaved is not None:
            self._adopt(unsaved)
            self.save()
        kept = (f"kept {self.checkpoint_path} and {self.out / 'policy.npz'} (episode "
                f"{self.saved_episode}, the last finished one)"
                if self.saved_episode is not None else "nothing was written")
        return TrainingDiverged(f"training diverged at episode {at} ({err}): lower [a2c] "
                                f"learning_rate or the [reward] weights and start a new "
                                f"--out; {kept}")

    def _interrupted(self, err: KeyboardInterrupt) -> Interrupted:
        """The error of a training stopped by a signal: which checkpoint the output dir
        keeps (training episodes after it are lost; ``--resume`` runs them again)."""
        signum = getattr(err, "signum", signal.SIGINT)
        if self.saved_episode is None:
            detail = f"{self.kept()}: start again without --resume"
        else:
            lost = self.episode - self.saved_episode
            detail = (f"{self.kept()}: --resume continues from there"
                      + (f" (and runs the {lost} episode{'s' * (lost != 1)} finished after "
                         f"it again)" if lost > 0 else ""))
        return Interrupted(signum, detail)

    def validate(self) -> dict[str, Any]:
        """Run the current policy as deployed on the validation worlds; keep it as
        best_policy.npz when its mean R(T) is the best so far (validation.csv logs each)."""
        t = self.cfg.train
        self.out.mkdir(parents=True, exist_ok=True)
        candidate = self.export(self.out / "candidate.npz")
        policy = load_policy(candidate, self.features["system"], self.features["swarm"])
        seeds = list(range(t.validate_seed, t.validate_seed + t.validate_episodes))
        runner = FastRunner(self.cfg.run, self.grid, seeds, record=False, decider=policy)
        runner.run(t.episode_steps)
        rates = self._final_rates(runner)
        best = max((v["rate_mean"] for v in self.validations), default=-1.0)
        row = {"episode": self.episode, "env_steps": self.env_steps,
               "rate_mean": float(rates.mean()), "rate_median": float(np.median(rates)),
               "rate_min": float(rates.min()), "best": bool(rates.mean() > best)}
        if row["best"]:
            candidate.replace(self.out / "best_policy.npz")
        else:
            candidate.unlink()
        write_validation(self.out, [*self.validations, row])
        return row

    def run_episode(self) -> dict[str, Any]:
        """One episode of every world, updating every ``n_steps`` decision periods."""
        cfg, a = self.cfg, self.cfg.a2c
        w, p = a.num_envs, cfg.run.system.decision_period
        decider = TrainingDecider(self.system, self.swarm, cfg.actions)
        runner = FastRunner(cfg.run, self.grid, episode_seeds(a.seed, self.episode, w),
                            record=False, decider=decider)
        rollout, returns = Rollout(), np.zeros(w)
        losses: list[dict[str, float]] = []
        chosen: list[np.ndarray] = []
        n_macro = cfg.train.episode_steps // p
        for k in range(n_macro):
            step = rollout.open() if k >= 1 else {}
            decider.current = step
            before = self._counts(runner)
            for _ in range(p):
                runner.step()
            if k == 0:
                continue
            step["reward"] = torch.as_tensor(self._reward(before, self._counts(runner)),
                                             dtype=torch.float32)
            returns += step["reward"].numpy()
            chosen.append(self._actions_taken(step, runner))
            last = k == n_macro - 1
            if len(rollout.steps) == a.n_steps + 1 or last:
                losses.append(self.update(rollout, last))
        rest = cfg.train.episode_steps - n_macro * p
        for _ in range(rest):  # the tail shorter than a period: run, not learned from
            runner.step()
        self.env_steps += w * cfg.train.episode_steps
        self.episode += 1
        rates = self._final_rates(runner)
        acts = np.mean(np.array(chosen), axis=0) if chosen \
            else np.full(len(ACTION_FIELDS), np.nan)
        mean_loss = {key: float(np.mean([x[key] for x in losses])) if losses else float("nan")
                     for key in ("policy_loss", "value_loss", "entropy")}
        return {"episode": self.episode, "env_steps": self.env_steps, "updates": self.updates,
                "seconds": 0.0, "mean_return": float(returns.mean()),
                "final_rate_mean": float(rates.mean()),
                "final_rate_median": float(np.median(rates)),
                "final_rate_min": float(rates.min()), **mean_loss,
                **dict(zip(ACTION_FIELDS, acts.tolist(), strict=True))}

    def update(self, rollout: Rollout, last: bool) -> dict[str, float]:
        """One A2C step on the rollout's complete transitions; keeps the bootstrap one."""
        a, w = self.cfg.a2c, self.cfg.a2c.num_envs
        steps = rollout.steps if last else rollout.steps[:-1]
        if last:
            g = torch.zeros(w)
        else:
            with torch.no_grad():
                g = value_h(self.system, self.swarm, rollout.steps[-1], w)
        # Returns: n-step, backwards from the bootstrap (0 at the episode's end).
        targets = []
        for step in reversed(steps):
            g = step["reward"] + a.gamma * g
            targets.append(g)
        targets.reverse()
        # Loss: the joint log-probability weighted by the advantage, plus both critics.
        values, logps, entropies = [], [], []
        for step in steps:
            values.append(value_h(self.system, self.swarm, step, w))
            logp, ent = joint_logprob(self.system, self.swarm, step, w)
            logps.append(logp)
            entropies.append(ent)
        loss, parts = a2c_loss(torch.cat(logps), torch.stack(entropies), torch.cat(values),
                               torch.cat(targets), a)
        why = nonfinite_loss(loss, parts)
        if why is not None:
            raise TrainingDiverged(why)
        if a.anneal_lr:
            done = self.env_steps / max(a.total_timesteps, 1)
            self.optimizer.param_groups[0]["lr"] = a.learning_rate * max(1.0 - done, 0.0)
        optimise(self.params, self.optimizer, loss, a.max_grad_norm)
        self._check_networks(steps)
        self.updates += 1
        rollout.steps = [] if last else rollout.steps[-1:]
        return parts

    def _check_networks(self, steps: list[dict[str, Any]]) -> None:
        """Raise :class:`TrainingDiverged` when an update left a network unusable (checked on
        the update's states)."""
        swarm_obs = [step["swarm_obs"] for step in steps if "swarm_obs" in step]
        why = broken_network(self.system, "pi_s", torch.cat([s["system_obs"] for s in steps])) \
            or broken_network(self.swarm, "pi_w", torch.cat(swarm_obs) if swarm_obs else None)
        if why is not None:
            raise TrainingDiverged(why)

    def _final_rates(self, runner: FastRunner) -> np.ndarray:
        """R(T) of every world of a finished runner (eq. 9)."""
        return np.array([rec.explored[-1] for rec in runner.records]) / self.grid.n_explorable

    @staticmethod
    def _counts(runner: FastRunner) -> tuple[np.ndarray, ...]:
        """Per world: explored cells, blocked drives so far, robots in no swarm now."""
        explored = np.array([rec.explored[-1] for rec in runner.records], dtype=np.float64)
        alone = (runner.belief_swarm.reshape(runner.world.n_worlds, -1) < 0).sum(axis=1)
        return explored, runner.world.collisions.sum(axis=1).astype(np.float64), alone

    def _reward(self, before: tuple[np.ndarray, ...], after: tuple[np.ndarray, ...]
                ) -> np.ndarray:
        return reward(after[0] - before[0], after[1] - before[1], after[2],
                      self.grid.n_explorable, self.cfg.run.run.robots,
                      self.cfg.run.system.decision_period, self.cfg.reward)

    def _actions_taken(self, step: dict[str, Any], runner: FastRunner) -> np.ndarray:
        """Mean (th_b, th_i, th, k_e, k_c) in force after a decision, and the shares of
        branch and integrate among the worlds' eq. 7 choices (for the curve)."""
        th = np.array([s.thresholds for s in runner.systems], dtype=np.float64).mean(axis=0)
        vfh = runner.vfh[runner.binding.slots].mean(axis=0) if len(runner.binding.slots) \
            else np.full(3, np.nan)
        shares = np.full(2, np.nan)
        if self.system.discrete and "system_act" in step:
            u = step["system_act"].numpy()
            shares = np.array([np.mean(u == DIRECTIVES.index(d)) for d in ("branch",
                                                                           "integrate")])
        return np.concatenate([th, vfh, shares])


def _box(n: int) -> gym.spaces.Box:
    return gym.spaces.Box(-1.0, 1.0, (n,), np.float32)


def _plain(cfg: TrainConfig) -> dict[str, Any]:
    return {"train": asdict(cfg.train), "a2c": asdict(cfg.a2c), "reward": asdict(cfg.reward),
            "actions": asdict(cfg.actions),
            **{name: asdict(getattr(cfg.run, name)) for name in _PASSED}}


OUTPUT_KEYS = ("out", "checkpoint_every", "validate_every")
"""``[train]`` keys that may change on ``--resume``: where and how often outputs are written.
None changes the trained weights or the curve (saving and validating draw on no training
randomness), nor what a validation measures."""


def _free_keys(plain: dict[str, Any], validated: bool) -> set[tuple[str, str]]:
    """(section, key) of the settings that may differ on resume: :data:`OUTPUT_KEYS`; the
    budget unless anneal_lr (its learning-rate schedule follows the budget); the validation
    worlds while no validation has been logged (none would compare with the next)."""
    free = {("train", key) for key in OUTPUT_KEYS}
    if not plain["a2c"]["anneal_lr"]:
        free.add(("a2c", "total_timesteps"))
    if not validated:
        free |= {("train", "validate_episodes"), ("train", "validate_seed")}
    return free


def _shown(section: dict[str, Any], key: str) -> str:
    return repr(section[key]) if key in section else "absent"


def resume_differences(old: dict[str, Any], new: dict[str, Any], validated: bool
                       ) -> list[str]:
    """The settings of a checkpoint's config ``old`` that differ from this config ``new``
    and may not change on resume, as "[a2c] learning_rate: 0.001 there, 0.002 here"."""
    free = _free_keys(new, validated)
    out = []
    for name in [*new, *(n for n in old if n not in new)]:
        a, b = old.get(name), new.get(name)
        if not isinstance(a, dict) or not isinstance(b, dict):
            out.append(f"[{name}]: {a!r} there, {b!r} here")
            continue
        for key in [*b, *(k for k in a if k not in b)]:
            if (name, key) not in free and (key in a, a.get(key)) != (key in b, b.get(key)):
                out.append(f"[{name}] {key}: {_shown(a, key)} there, {_shown(b, key)} here")
    return out


def write_curve(out: Path, curve: list[dict[str, Any]]) -> None:
    """curve.csv (one row per episode) and curve.png (final exploration rate over steps)."""
    out.mkdir(parents=True, exist_ok=True)
    with (out / "curve.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CURVE_FIELDS)
        writer.writeheader()
        for row in curve:
            writer.writerow({k: row.get(k) for k in CURVE_FIELDS})  # older rows lack some
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    steps = [r["env_steps"] for r in curve]
    mean = np.array([100 * r["final_rate_mean"] for r in curve])
    ax.plot(steps, mean, marker=".", alpha=0.5, label="mean of the episode's worlds")
    window = min(CURVE_SMOOTHING, len(mean))
    if window > 1:
        smooth = np.convolve(mean, np.ones(window) / window, mode="valid")
        ax.plot(steps[window - 1:], smooth, lw=2, label=f"its mean over {window} episodes")
    ax.set_xlabel("environment steps (world-steps)")
    ax.set_ylabel("final exploration rate R(T) [%]")
    ax.set_title("Method C training: R(T) of the training episodes")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "curve.png", dpi=120)
    plt.close(fig)


VALIDATION_FIELDS = ("episode", "env_steps", "rate_mean", "rate_median", "rate_min", "best")
"""The columns of validation.csv, one row per validation."""


def write_validation(out: Path, rows: list[dict[str, Any]]) -> None:
    """validation.csv: R(T) of the deployed policy on the validation worlds, per validation."""
    with (out / "validation.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=VALIDATION_FIELDS)
        writer.writeheader()
        writer.writerows(rows)


def run_training(config: str | Path, out: Path | None = None, resume: bool = False,
                 quiet: bool = False) -> dict[str, Any]:
    """``swarmrt train``: train (or resume), write the outputs; returns a summary."""
    cfg = load_train_config(config)
    trainer = Trainer(cfg, out)
    if resume:
        trainer.resume()
    elif trainer.checkpoint_path.exists():
        raise ConfigError(f"{trainer.out} holds a training run ({trainer.checkpoint_path.name});"
                          f" pass --resume to continue it or choose a new --out")
    total = trainer.total_episodes() * cfg.a2c.num_envs * cfg.train.episode_steps
    with stop_signals(), Progress(total, "train", unit="step", quiet=quiet) as progress:
        progress.update_to(trainer.env_steps)
        curve = trainer.train(progress)
    last = curve[-1] if curve else {}
    summary = {"out": str(trainer.out), "episodes": trainer.episode,
               "env_steps": trainer.env_steps, "seconds": round(trainer.seconds, 1),
               "seconds_per_1k_env_steps": round(1000 * trainer.seconds
                                                 / max(trainer.env_steps, 1), 3),
               "final_rate_mean": last.get("final_rate_mean"),
               "policy": str(trainer.out / "policy.npz")}
    if trainer.validations:
        best = max(trainer.validations, key=lambda v: v["rate_mean"])
        summary["best_policy"] = str(trainer.out / "best_policy.npz")
        summary["best_validation"] = best
    (trainer.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
