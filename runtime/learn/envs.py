"""Method C's two levels as standard environments, over the batched fast path (one world).

- :class:`SystemLevelEnv` (Gymnasium): the system agent's decisions, one step per decision
  period; the swarm level is a fixed policy (the config's th, k_e, k_c, or a given one).
- :class:`SwarmLevelParallelEnv` (PettingZoo ``ParallelEnv``): one agent per swarm agent of
  the pool, shared team reward; the system level is the branch / integrate rule with the
  config's thresholds (or a given policy).

``swarmrt train`` trains both levels together (:mod:`swarmrt.runtime.learn.method_c`); these
environments let a Stable-Baselines3 or RLlib user train one level at a time against the
other held fixed. Both step the same :class:`~swarmrt.runtime.episode.fast.FastRunner` the
experiments use, so what is learned here runs as Method C in every mode once exported.
Neither needs torch.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from pettingzoo import ParallelEnv

from swarmrt.agents.features import swarm_feature_names, system_feature_names
from swarmrt.agents.kernel_params import vfh_defaults
from swarmrt.agents.policy import SWARM_ACTIONS, SYSTEM_ACTIONS, Decider, scale_action
from swarmrt.agents.system import DIRECTIVES
from swarmrt.runtime.config import RunConfig, from_dict
from swarmrt.runtime.episode.fast import FastRunner
from swarmrt.runtime.learn.spec import ActionSection, RewardSection, reward
from swarmrt.sim.maps import resolve_env

OBS_LIMIT = 10.0
"""Observations are clipped to [-OBS_LIMIT, OBS_LIMIT] (the features are scaled to ~[0, 1];
the bound only makes the space finite)."""


def method_c_config(cfg: RunConfig | None, env: str) -> RunConfig:
    """The run config of an environment: ``cfg`` (which must be Method C), or the defaults."""
    if cfg is None:
        return from_dict({"run": {"method": "C", "env": env}})
    if cfg.run.method != "C":
        raise ValueError(f"the environments run Method C; the config says method "
                         f"{cfg.run.method!r}")
    return cfg


class _Pending:
    """The decider of an environment's runner: the action the environment was given for the
    level it exposes, and the fixed policy (or the config) for the other level."""

    def __init__(self, cfg: RunConfig, other: Decider | None) -> None:
        self.other = other
        self.system_default = np.array([cfg.system.th_b, cfg.system.th_i], dtype=np.float64)
        self.swarm_default = vfh_defaults(cfg.swarm)
        self.system: np.ndarray | None = None
        self.swarm: np.ndarray | None = None

    def decide_system(self, obs: np.ndarray) -> np.ndarray:
        if self.system is not None:
            action, self.system = self.system, None
            return action
        if self.other is not None:
            return self.other.decide_system(obs)
        return np.tile(self.system_default, (len(obs), 1))

    def decide_swarm(self, obs: np.ndarray, worlds: np.ndarray) -> np.ndarray:
        if self.swarm is not None:
            action, self.swarm = self.swarm, None
            return action
        if self.other is not None:
            return self.other.decide_swarm(obs, worlds)
        return np.tile(self.swarm_default, (len(obs), 1))


class _Episode:
    """One world of Method C stepped one decision period at a time, with its reward."""

    def __init__(self, cfg: RunConfig, seed: int, decider: _Pending, weights: RewardSection
                 ) -> None:
        self.cfg, self.weights = cfg, weights
        self.grid = resolve_env(cfg.run.env)
        self.runner = FastRunner(replace(cfg, run=replace(cfg.run, seed=seed)), self.grid,
                                 [seed], record=False, decider=decider)

    @property
    def period(self) -> int:
        return self.cfg.system.decision_period

    def advance(self, steps: int) -> float:
        """Run ``steps`` steps; the reward earned over them."""
        before = self._counts()
        for _ in range(steps):
            self.runner.step()
        after = self._counts()
        r = reward(after[0] - before[0], after[1] - before[1], after[2],
                   self.grid.n_explorable, self.cfg.run.robots, steps, self.weights)
        return float(r[0])

    def _counts(self) -> tuple[np.ndarray, ...]:
        r = self.runner
        explored = np.array([r.records[0].explored[-1]], dtype=np.float64)
        collisions = r.world.collisions.sum(axis=1).astype(np.float64)
        return explored, collisions, np.array([(r.belief_swarm < 0).sum()])

    def info(self) -> dict[str, Any]:
        r = self.runner
        return {"step": r.t, "exploration_rate": r.records[0].explored[-1] / self.grid.n_explorable,
                "swarms": len(r.systems[0].swarms), "thresholds": list(r.systems[0].thresholds)}


def _observation(x: np.ndarray) -> np.ndarray:
    return np.clip(x, -OBS_LIMIT, OBS_LIMIT).astype(np.float32)


class SystemLevelEnv(gym.Env):
    """The system agent of Method C: choose the branch and integrate thresholds.

    ## Description

    One world of a swarm of robots exploring a cave (Environments A, B, C or any map of the
    run config) runs on swarmrt's fast path. Every ``decision_period`` steps the system agent
    decides branch / integrate / maintain by its rule; this environment's action sets the
    rule's thresholds (th_b, th_i) for that decision (the paper's Section IV: "the System
    Agent learns the threshold parameters for branching and merging"). One environment step
    is one decision period. The swarm agents choose their headings with a fixed policy:
    ``swarm_policy`` (e.g. an exported :class:`swarmrt.agents.policy.Policy`) or the config's
    th, k_e, k_c.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: (th_b, th_i), each mapped affinely from [-1, 1] onto the
    bounds of ``actions`` (default th_b in [4, 16], th_i in [1, 6] robots), then rounded to
    robots with th_i < th_b. Values outside [-1, 1] are clipped.

    With ``actions.system = "eq7"``: ``Discrete(3)``, eq. 7's action itself, 0 maintain,
    1 branch, 2 integrate (:data:`swarmrt.agents.system.DIRECTIVES`); the rule then only
    says how, with the config's th_b and th_i as size bounds.

    ## Observation Space

    ``Box(-10, 10, (15 + mobility_sectors,), float32)``: the system agent's state, from what it
    receives (:mod:`swarmrt.agents.features`, names in ``feature_names``): its odometric
    progress estimate and gain, t / T, swarm count and sizes, the current thresholds, mean and
    lowest mobility score s_m (eq. 1), the share of well-scored sectors, leader and lone-robot
    contacts, and the per-sector s_m of the largest swarm.

    ## Rewards

    Per step (:func:`swarmrt.runtime.learn.spec.reward`): ``coverage`` x the percentage points
    of exploration rate (eq. 9) gained, minus ``collisions`` x the fraction of drives blocked,
    minus ``alone`` x the fraction of robots in no swarm at the step's end.

    ## Starting State

    The robots deployed as one swarm at the map's start with headings drawn from the seed;
    the first decision period (which has no system decision) has already run.

    ## Episode End

    Truncated when the next decision period would pass the episode length T (the config's
    ``[run] steps``); never terminated (exploration has no terminal state).

    ## Arguments

    ``config``: a Method C run config (default: Environment ``env`` with the defaults);
    ``env``: the environment when no config is given; ``reward``: the reward weights;
    ``actions``: the action bounds; ``swarm_policy``: the swarm level's fixed policy.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, config: RunConfig | None = None, env: str = "C",
                 reward: RewardSection | None = None, actions: ActionSection | None = None,
                 swarm_policy: Decider | None = None) -> None:
        self.cfg = method_c_config(config, env)
        self.weights = reward or RewardSection()
        actions = actions or ActionSection()
        self.eq7 = actions.system == "eq7"
        self.bounds = actions.system_bounds()
        self.swarm_policy = swarm_policy
        self.feature_names = system_feature_names(self.cfg.swarm.mobility_sectors)
        self.observation_space = gym.spaces.Box(-OBS_LIMIT, OBS_LIMIT,
                                                (len(self.feature_names),), np.float32)
        self.action_space: gym.spaces.Space = gym.spaces.Discrete(len(DIRECTIVES)) \
            if self.eq7 else gym.spaces.Box(-1.0, 1.0, (len(SYSTEM_ACTIONS),), np.float32)
        self.episode: _Episode | None = None
        self.decider = _Pending(self.cfg, swarm_policy)

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.decider = _Pending(self.cfg, self.swarm_policy)
        world_seed = int(self.np_random.integers(0, 2**31 - 1))
        self.episode = _Episode(self.cfg, world_seed, self.decider, self.weights)
        self.episode.advance(self.episode.period)
        return _observation(self.episode.runner.system_states()[0]), self.episode.info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        ep = self.episode
        self.decider.system = self._system_action(action)
        r = ep.advance(ep.period)
        truncated = ep.runner.t + ep.period > self.cfg.run.steps
        obs = _observation(ep.runner.system_states()[0])
        return obs, r, False, truncated, ep.info()

    def _system_action(self, action: Any) -> np.ndarray:
        """The decider's row for an action of this environment's space (checked)."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if self.eq7:
            if a.shape != (1,) or a[0] not in range(len(DIRECTIVES)):
                raise ValueError(f"action must be 0, 1 or 2 ({', '.join(DIRECTIVES)}), got "
                                 f"{action!r}")
            return a[None, :]
        if a.shape != (len(SYSTEM_ACTIONS),) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {len(SYSTEM_ACTIONS)} finite numbers "
                             f"(th_b, th_i in [-1, 1]), got {action!r}")
        return scale_action(a, *self.bounds)[None, :]


class SwarmLevelParallelEnv(ParallelEnv):
    """The swarm agents of Method C: each chooses its swarm's heading parameters.

    ## Description

    One world of swarmrt's fast path (as :class:`SystemLevelEnv`). The agents are the swarm
    agents of the pool (``swarm_agent_0`` .. ``swarm_agent_{swarm_agents}``, the last the
    standby); an agent serves at most one swarm at a time, as the system agent's plan assigns
    it. One step is one decision period: each serving agent sets (th, k_e, k_c) of its
    swarm's VFH + fuzzy heading choice (Section III-C) until the next period. The system
    level is the branch / integrate rule with the config's thresholds, or ``system_policy``.

    ## Action Space

    Per agent ``Box(-1, 1, (3,), float32)``: (th, k_e, k_c) mapped affinely onto the bounds
    of ``actions`` (default th in [0.2, 0.8], k_e in [0, 20], k_c in [1, 15]); an agent
    serving no swarm has its action ignored.

    ## Observation Space

    Per agent ``Box(-10, 10, (1 + 11 + mobility_sectors,), float32)``: first 1 if the agent
    serves a swarm now (0: the rest is zeros), then its swarm's state
    (:mod:`swarmrt.agents.features`, names in ``feature_names``): the obstacle memory's
    traversability per coarse sector, recent IR hits, size, mean collision / motion /
    exploration measures and s_m, whether its last leg was blocked, how long it has held,
    the system's current (th_b, th_i) and t / T.

    ## Rewards

    The team reward of :class:`SystemLevelEnv`, the same for every agent.

    ## Starting State

    One swarm of every robot, served by ``swarm_agent_0``; step 0 has run.

    ## Episode End

    Every agent is truncated when the next period would pass the episode length T; no agent
    terminates earlier (an agent whose swarm merged away waits, idle, for a new one).

    ## Arguments

    As :class:`SystemLevelEnv`, with ``system_policy`` for the fixed system level.
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "swarmrt_swarm_level_v0", "render_modes": []}

    def __init__(self, config: RunConfig | None = None, env: str = "C",
                 reward: RewardSection | None = None, actions: ActionSection | None = None,
                 system_policy: Decider | None = None) -> None:
        self.cfg = method_c_config(config, env)
        self.weights = reward or RewardSection()
        self.bounds = (actions or ActionSection()).swarm()
        self.system_policy = system_policy
        self.feature_names = ("serving",
                              *swarm_feature_names(self.cfg.swarm.mobility_sectors))
        self.possible_agents = [f"swarm_agent_{i}"
                                for i in range(self.cfg.system.swarm_agents + 1)]
        self.agents: list[str] = []
        self.episode: _Episode | None = None
        self.decider = _Pending(self.cfg, system_policy)
        self.rng = np.random.default_rng()
        self.rows: dict[str, int] = {}
        # PettingZoo asks for the very same space object on every call.
        self._obs_spaces = {a: gym.spaces.Box(-OBS_LIMIT, OBS_LIMIT, (len(self.feature_names),),
                                              np.float32) for a in self.possible_agents}
        self._act_spaces = {a: gym.spaces.Box(-1.0, 1.0, (len(SWARM_ACTIONS),), np.float32)
                            for a in self.possible_agents}

    def observation_space(self, agent: str) -> gym.spaces.Box:
        """The observation space of ``agent`` (the same for every agent)."""
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> gym.spaces.Box:
        """The action space of ``agent`` (the same for every agent)."""
        return self._act_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.decider = _Pending(self.cfg, self.system_policy)
        world_seed = int(self.rng.integers(0, 2**31 - 1))
        self.episode = _Episode(self.cfg, world_seed, self.decider, self.weights)
        self.episode.advance(1)  # step 0; the swarm agents first decide in step 1
        self.agents = self.possible_agents[:]
        return self._observe()

    def step(self, actions: dict[str, np.ndarray]
             ) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, bool],
                        dict[str, bool], dict[str, dict]]:
        if self.episode is None or not self.agents:
            raise RuntimeError("call reset() before step()")
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ValueError(f"actions for unknown agents {sorted(unknown)}; agents: "
                             f"{self.agents}")
        rows = np.tile(vfh_defaults(self.cfg.swarm), (len(self.rows), 1))
        for agent, j in self.rows.items():
            if agent not in actions:
                raise ValueError(f"{agent} serves a swarm and needs an action")
            a = np.asarray(actions[agent], dtype=np.float64).reshape(-1)
            if a.shape != (len(SWARM_ACTIONS),) or not np.all(np.isfinite(a)):
                raise ValueError(f"{agent}: action must be {len(SWARM_ACTIONS)} finite numbers "
                                 f"(th, k_e, k_c in [-1, 1]), got {actions[agent]!r}")
            rows[j] = scale_action(a, *self.bounds)
        ep = self.episode
        self.decider.swarm = rows
        r = ep.advance(ep.period)
        done = ep.runner.t + ep.period > self.cfg.run.steps
        obs, infos = self._observe()
        rewards = dict.fromkeys(self.agents, r)
        terminated = dict.fromkeys(self.agents, False)
        truncated = dict.fromkeys(self.agents, done)
        if done:
            self.agents = []
        return obs, rewards, terminated, truncated, infos

    def _observe(self) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Each agent's observation and info, and which state row each serving agent has."""
        runner = self.episode.runner
        states, _ = runner.swarm_states()
        width = len(self.feature_names)
        obs = {a: np.zeros(width, np.float32) for a in self.agents}
        infos = {a: {"serving": False, "swarm": -1, **self.episode.info()} for a in self.agents}
        self.rows = {}
        for j, entry in enumerate(runner.plans[0]):
            agent = f"swarm_agent_{entry['agent']}"
            if agent not in obs:
                continue
            self.rows[agent] = j
            obs[agent] = _observation(np.concatenate([[1.0], states[j]]))
            infos[agent].update(serving=True, swarm=int(entry["swarm"]))
        return obs, infos
