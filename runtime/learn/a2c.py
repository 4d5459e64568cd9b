"""A2C (advantage actor-critic), synchronous, in one file, in the style of CleanRL.

The algorithm (Mnih et al. 2016, the synchronous variant): ``num_envs`` copies of an
environment are stepped together for ``n_steps`` steps with the current policy; each step's
return is the n-step bootstrapped return

    G_t = r_t + gamma r_{t+1} + ... + gamma^{k-1} r_{t+k-1} + gamma^k V(s_{t+k}),

cut where an episode terminates; the advantage is A_t = G_t - V(s_t); one gradient step minimises

    L = -mean(A_t log pi(a_t | s_t)) + vf_coef mean((G_t - V(s_t))^2) - ent_coef mean(H[pi(.|s_t)])

with the gradient norm clipped to ``max_grad_norm``. Discrete action spaces get a categorical
policy, Box spaces a diagonal Gaussian with a state-independent log std (actions are clipped
to the box by the caller, as CleanRL and SB3 do). Everything random is seeded from
``A2CArgs.seed``; on the CPU with one thread a run is reproducible bit for bit.

A truncation (a time limit, Gymnasium's ``truncated``) is not a termination: the state still
has a future, so the last reward before it is bootstrapped with gamma V(final observation),
as SB3 does, and only then is the return cut (the next observation is the new episode's).

The pieces are public because Method C's hierarchical trainer
(:mod:`swarmrt.runtime.learn.method_c`) is built from them: :class:`Agent`, :func:`a2c_loss`,
:func:`optimise` and the divergence checks. Its returns are :func:`nstep_returns`'s without
its episode boundaries (a Method C rollout never spans two episodes), so it sums them in place.
:func:`train` is the plain loop for any Gymnasium environment (and what tests it on
CartPole).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, fields

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical, Normal


@dataclass(frozen=True)
class A2CArgs:
    """Hyperparameters of A2C (defaults: SB3's A2C, except the budget)."""

    seed: int = 1
    """Seed of torch, the action sampling and the environments."""
    total_timesteps: int = 20_000
    """Environment steps in all (summed over the parallel environments)."""
    num_envs: int = 4
    """Environments stepped together (one synchronous batch)."""
    n_steps: int = 5
    """Steps per environment between two updates: the n of the n-step return."""
    gamma: float = 0.99
    """Discount factor."""
    learning_rate: float = 7e-4
    """Adam learning rate."""
    ent_coef: float = 0.0
    """Weight of the entropy bonus."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Gradients are clipped to this global norm."""
    hidden: int = 64
    """Width of the two hidden layers of the actor and of the critic."""
    log_std_init: float = 0.0
    """Initial log standard deviation of a Gaussian policy (Box actions)."""
    anneal_lr: bool = False
    """Decrease the learning rate linearly to 0 over the budget."""

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_type(f.name, getattr(self, f.name), f.type)
        for ok, what in (
                (1 <= self.num_envs <= MAX_NUM_ENVS,
                 f"num_envs must be in [1, {MAX_NUM_ENVS}], got {self.num_envs}"),
                (self.n_steps >= 1, f"n_steps must be >= 1, got {self.n_steps}"),
                (self.total_timesteps >= 1,
                 f"total_timesteps must be >= 1, got {self.total_timesteps}"),
                (0.0 <= self.gamma <= 1.0, f"gamma must be in [0, 1], got {self.gamma}"),
                (0 < self.learning_rate <= MAX_LEARNING_RATE,
                 f"learning_rate must be in (0, {MAX_LEARNING_RATE:g}] (Adam moves every "
                 f"weight by about the learning rate per step), got {self.learning_rate}"),
                (self.seed >= 0, f"seed must be >= 0, got {self.seed}"),
                (1 <= self.hidden <= MAX_HIDDEN,
                 f"hidden must be in [1, {MAX_HIDDEN}], got {self.hidden}"),
                (self.max_grad_norm > 0, f"max_grad_norm must be > 0, got {self.max_grad_norm}"),
                (self.vf_coef >= 0, f"vf_coef must be >= 0, got {self.vf_coef}"),
                (self.ent_coef >= 0, f"ent_coef must be >= 0, got {self.ent_coef}"),
                (LOG_STD_RANGE[0] <= self.log_std_init <= LOG_STD_RANGE[1],
                 f"log_std_init must be in [{LOG_STD_RANGE[0]:g}, {LOG_STD_RANGE[1]:g}] (a "
                 f"standard deviation of {math.exp(LOG_STD_RANGE[0]):.3f} to "
                 f"{math.exp(LOG_STD_RANGE[1]):.1f} on actions in [-1, 1]), got "
                 f"{self.log_std_init}")):
            if not ok:
                raise ValueError(what)


MAX_NUM_ENVS = 1024
"""Upper bound of :attr:`A2CArgs.num_envs` (worlds in one batch)."""
MAX_HIDDEN = 1024
"""Upper bound of :attr:`A2CArgs.hidden` (width of the MLPs' hidden layers)."""
MAX_LEARNING_RATE = 1.0
"""Upper bound of :attr:`A2CArgs.learning_rate`: Adam's step is about the learning rate per
weight, and the initial weights are of order 1."""
LOG_STD_RANGE = (-5.0, 2.0)
"""Allowed :attr:`A2CArgs.log_std_init`: the Gaussian's initial log std on actions in
[-1, 1]."""


def _check_type(name: str, value: object, annotation: str) -> None:
    """``value`` is of the field's type (an int is a float; a bool is no number), finite."""
    want = {"int": int, "float": (int, float), "bool": bool}[annotation]
    if isinstance(value, bool) != (annotation == "bool") or not isinstance(value, want):
        raise ValueError(f"{name} must be {annotation}, got {value!r}")
    if annotation == "float" and not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias: float = 0.0) -> nn.Linear:
    """Orthogonal weights, constant bias (CleanRL's initialisation)."""
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias)
    return layer


def mlp(n_in: int, hidden: int, n_out: int, out_std: float) -> nn.Sequential:
    """Two tanh hidden layers and a linear output: the shape :mod:`swarmrt.agents.policy`
    evaluates in numpy."""
    return nn.Sequential(layer_init(nn.Linear(n_in, hidden)), nn.Tanh(),
                         layer_init(nn.Linear(hidden, hidden)), nn.Tanh(),
                         layer_init(nn.Linear(hidden, n_out), std=out_std))


class Agent(nn.Module):
    """Separate actor and critic MLPs over a flat observation; Discrete or Box actions."""

    def __init__(self, n_obs: int, action_space: gym.spaces.Space, hidden: int = 64,
                 log_std_init: float = 0.0) -> None:
        super().__init__()
        if isinstance(action_space, gym.spaces.Discrete):
            self.discrete, n_act = True, int(action_space.n)
        elif isinstance(action_space, gym.spaces.Box) and len(action_space.shape) == 1:
            self.discrete, n_act = False, int(action_space.shape[0])
        else:
            raise ValueError(f"A2C takes Discrete or 1-d Box actions, got {action_space}")
        self.critic = mlp(n_obs, hidden, 1, out_std=1.0)
        self.actor = mlp(n_obs, hidden, n_act, out_std=0.01)
        if not self.discrete:
            self.log_std = nn.Parameter(torch.full((n_act,), float(log_std_init)))

    def get_value(self, obs: torch.Tensor) -> torch.Tensor:
        """V(s), shape (batch,)."""
        return self.critic(obs).squeeze(-1)

    def distribution(self, obs: torch.Tensor) -> Categorical | Normal:
        """pi(. | s)."""
        out = self.actor(obs)
        if self.discrete:
            return Categorical(logits=out)
        return Normal(out, self.log_std.exp().expand_as(out))

    def get_action_and_value(self, obs: torch.Tensor, action: torch.Tensor | None = None
                             ) -> tuple[torch.Tensor, ...]:
        """(action, log pi(action|s), entropy, V(s)); samples the action when none is given.

        For Box actions the log-probability and entropy are summed over the dimensions.
        """
        dist = self.distribution(obs)
        if action is None:
            action = dist.sample()
        logprob, entropy = dist.log_prob(action), dist.entropy()
        if not self.discrete:
            logprob, entropy = logprob.sum(-1), entropy.sum(-1)
        return action, logprob, entropy, self.get_value(obs)

    def deterministic_action(self, obs: torch.Tensor) -> torch.Tensor:
        """The action a deployed policy takes: the mode (argmax, or the Gaussian's mean)."""
        out = self.actor(obs)
        return out.argmax(-1) if self.discrete else out


def nstep_returns(rewards: torch.Tensor, dones: torch.Tensor, last_value: torch.Tensor,
                  last_done: torch.Tensor, gamma: float) -> torch.Tensor:
    """n-step bootstrapped returns G_t, shape (n_steps, num_envs).

    As in CleanRL's buffers, ``dones[t]`` says that observation t starts a new episode (the
    one before ended with reward t-1), and ``last_done`` the same of the bootstrap
    observation, whose value is ``last_value``.
    """
    returns = torch.zeros_like(rewards)
    next_return = last_value
    for t in reversed(range(rewards.shape[0])):
        ended = last_done if t + 1 == rewards.shape[0] else dones[t + 1]
        next_return = rewards[t] + gamma * (1.0 - ended) * next_return
        returns[t] = next_return
    return returns


def a2c_loss(logprob: torch.Tensor, entropy: torch.Tensor, value: torch.Tensor,
             returns: torch.Tensor, args: A2CArgs) -> tuple[torch.Tensor, dict[str, float]]:
    """The A2C loss of one batch and its parts (for logging)."""
    advantages = (returns - value).detach()
    pg_loss = -(advantages * logprob).mean()
    v_loss = ((returns - value) ** 2).mean()
    ent = entropy.mean()
    loss = pg_loss + args.vf_coef * v_loss - args.ent_coef * ent
    return loss, {"policy_loss": pg_loss.item(), "value_loss": v_loss.item(),
                  "entropy": ent.item()}


class TrainingDiverged(ValueError):
    """An update whose loss, parameters or policy outputs are not finite: training cannot go
    on, and nothing of it after the last finite state may be kept."""


def nonfinite_loss(loss: torch.Tensor, parts: dict[str, float]) -> str | None:
    """The first part of an A2C loss that is not finite, as ``"value_loss inf"``; else None."""
    for name, value in (*parts.items(), ("loss", loss.item())):
        if not math.isfinite(value):
            return f"{name} {value}"
    return None


def broken_network(agent: Agent, name: str, obs: torch.Tensor | None = None) -> str | None:
    """What makes ``agent`` unusable after an update, or None: a parameter that is not
    finite, a Gaussian standard deviation that overflowed or vanished, or (on ``obs``, the
    update's states) an actor or critic output that is not finite."""
    for key, param in agent.named_parameters():
        if not bool(torch.isfinite(param).all()):
            return f"{name}'s {key} is not finite"
    with torch.no_grad():
        if not agent.discrete:
            std = agent.log_std.exp()
            if not bool((torch.isfinite(std) & (std > 0)).all()):
                return f"{name}'s standard deviation is {std.tolist()}"
        if obs is not None and len(obs):
            for part, out in (("actor", agent.actor(obs)), ("critic", agent.critic(obs))):
                if not bool(torch.isfinite(out).all()):
                    return f"{name}'s {part} outputs are not finite"
    return None


def seed_everything(seed: int) -> None:
    """Seed torch and make it deterministic on the CPU (one thread: the machine is shared,
    and the summation order of a parallel reduction would vary)."""
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(1)


def optimise(params: list[nn.Parameter], optimizer: torch.optim.Optimizer, loss: torch.Tensor,
             max_grad_norm: float) -> None:
    """One gradient step with the global gradient norm of ``params`` clipped."""
    optimizer.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(params, max_grad_norm)
    optimizer.step()


def train(make_env: Callable[[], gym.Env], args: A2CArgs,
          on_update: Callable[[int, dict[str, float]], None] | None = None
          ) -> tuple[Agent, list[tuple[int, float]]]:
    """Train A2C on ``args.num_envs`` copies of ``make_env()``.

    Returns the agent and the finished episodes as (global step at its end, return).
    ``on_update(global_step, losses)`` is called after every update.
    """
    seed_everything(args.seed)
    envs = gym.vector.SyncVectorEnv([make_env for _ in range(args.num_envs)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    n_obs = int(np.prod(envs.single_observation_space.shape))
    agent = Agent(n_obs, envs.single_action_space, args.hidden, args.log_std_init)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    box = envs.single_action_space if not agent.discrete else None

    # Buffers of one rollout (n_steps x num_envs).
    shape = (args.n_steps, args.num_envs)
    obs_buf = torch.zeros((*shape, n_obs))
    act_buf = torch.zeros(shape if agent.discrete else (*shape, box.shape[0]))
    rew_buf, done_buf = torch.zeros(shape), torch.zeros(shape)

    episodes: list[tuple[int, float]] = []
    global_step = 0
    obs, _ = envs.reset(seed=args.seed)
    next_obs = torch.as_tensor(obs, dtype=torch.float32).reshape(args.num_envs, -1)
    next_done = torch.zeros(args.num_envs)
    n_updates = max(args.total_timesteps // (args.n_steps * args.num_envs), 1)
    started = time.monotonic()
    for update in range(n_updates):
        if args.anneal_lr:
            optimizer.param_groups[0]["lr"] = args.learning_rate * (1.0 - update / n_updates)

        # Rollout: n_steps synchronous steps of every environment with the current policy.
        for step in range(args.n_steps):
            global_step += args.num_envs
            obs_buf[step], done_buf[step] = next_obs, next_done
            with torch.no_grad():
                action, _, _, _ = agent.get_action_and_value(next_obs)
            act_buf[step] = action
            env_action = action.numpy()
            if box is not None:
                env_action = np.clip(env_action, box.low, box.high)
            obs, reward, terminated, truncated, info = envs.step(env_action)
            rew_buf[step] = torch.as_tensor(reward, dtype=torch.float32)
            cut = np.flatnonzero(truncated & ~terminated)
            if len(cut):  # time limit: the episode goes on in value, bootstrap from its end
                final = np.stack(info["final_obs"][cut]).reshape(len(cut), -1)
                with torch.no_grad():
                    v = agent.get_value(torch.as_tensor(final, dtype=torch.float32))
                rew_buf[step, cut] += args.gamma * v
            next_obs = torch.as_tensor(obs, dtype=torch.float32).reshape(args.num_envs, -1)
            next_done = torch.as_tensor(terminated | truncated, dtype=torch.float32)
            if "episode" in info:
                for i in np.flatnonzero(info["_episode"]):
                    episodes.append((global_step, float(info["episode"]["r"][i])))

        # Returns: n-step, bootstrapped from the critic where the episode goes on. With
        # same-step autoreset the observation after an episode's end is already the next
        # episode's, so the return is cut there; a truncation's bootstrap, from the final
        # observation (info["final_obs"]), is already in its reward.
        with torch.no_grad():
            last_value = agent.get_value(next_obs)
        returns = nstep_returns(rew_buf, done_buf, last_value, next_done, args.gamma)

        # Update: one gradient step on the whole rollout.
        act = act_buf.long() if agent.discrete else act_buf
        _, logprob, entropy, value = agent.get_action_and_value(
            obs_buf.reshape(-1, n_obs), act.reshape(-1, *act.shape[2:]))
        loss, parts = a2c_loss(logprob, entropy, value, returns.reshape(-1), args)
        why = nonfinite_loss(loss, parts)
        if why is None:
            optimise(list(agent.parameters()), optimizer, loss, args.max_grad_norm)
            why = broken_network(agent, "the agent", obs_buf.reshape(-1, n_obs))
        if why is not None:
            envs.close()
            raise TrainingDiverged(f"training diverged at update {update + 1} ({why}): lower "
                                   f"learning_rate or the reward scale")
        if on_update is not None:
            parts["seconds"] = time.monotonic() - started
            on_update(global_step, parts)
    envs.close()
    return agent, episodes
