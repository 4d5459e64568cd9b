"""A2C (runtime/learn/a2c.py) learns: CartPole-v1's return rises within a short budget, the
run is reproducible for a seed, Box actions train too, and the n-step returns are right."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
gym = pytest.importorskip("gymnasium")

from swarmrt.runtime.learn.a2c import A2CArgs, Agent, nstep_returns, train  # noqa: E402

ARGS = A2CArgs(total_timesteps=16_000, num_envs=8, n_steps=5, learning_rate=2e-3, seed=1)


def _cartpole():
    return gym.make("CartPole-v1")


def test_cartpole_return_rises():
    _, episodes = train(_cartpole, ARGS)
    returns = [r for _, r in episodes]
    first, last = np.mean(returns[:20]), np.mean(returns[-20:])
    # A random policy averages ~22 on CartPole; a learning one is far above it.
    assert first < 40
    assert last > 3 * first, (first, last)


def test_same_seed_same_run():
    args = A2CArgs(total_timesteps=2_000, num_envs=4, n_steps=5, seed=7)
    a, ep_a = train(_cartpole, args)
    b, ep_b = train(_cartpole, args)
    assert ep_a == ep_b
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)


def test_box_actions_train():
    updates = []
    agent, episodes = train(lambda: gym.make("Pendulum-v1"),
                            A2CArgs(total_timesteps=1_000, num_envs=2, n_steps=5),
                            on_update=lambda step, parts: updates.append(parts))
    assert not agent.discrete
    assert len(updates) == 1_000 // 10
    assert all(np.isfinite(u["value_loss"]) for u in updates)
    assert episodes and all(np.isfinite(r) for _, r in episodes)


class ConstantUntilTimeLimit(gym.Env):
    """Reward 1 at every step, one unchanging observation, never terminated: truncated after
    4 steps (a time limit, not an end of the task)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(1, np.float32), 1.0, False, self.t >= 4, {}


def test_a_time_limit_is_bootstrapped_not_cut():
    """V of a state with reward 1 forever is 1 / (1 - gamma) = 5 whatever the time limit;
    cutting the return at the truncation would teach ~2 (the mean of 4, 3, 2, 1 steps'
    discounted rewards)."""
    agent, episodes = train(ConstantUntilTimeLimit,
                            A2CArgs(total_timesteps=2_000, num_envs=2, n_steps=5, gamma=0.8,
                                    learning_rate=1e-2, seed=0))
    assert {r for _, r in episodes} == {4.0}  # the recorded returns are the env's own
    with torch.no_grad():
        value = agent.get_value(torch.zeros(1, 1)).item()
    assert abs(value - 5.0) < 0.25, value


def test_nstep_returns_cut_at_episode_ends():
    rewards = torch.tensor([[1.0], [1.0], [1.0]])
    dones = torch.tensor([[0.0], [0.0], [1.0]])  # observation 2 starts a new episode
    returns = nstep_returns(rewards, dones, torch.tensor([10.0]), torch.tensor([0.0]), 0.5)
    assert returns[:, 0].tolist() == [1.5, 1.0, 1.0 + 0.5 * 10.0]
    ended = nstep_returns(rewards, dones, torch.tensor([10.0]), torch.tensor([1.0]), 0.5)
    assert ended[2, 0].item() == 1.0


def test_unsupported_action_space_is_refused():
    with pytest.raises(ValueError, match="Discrete or 1-d Box"):
        Agent(3, gym.spaces.MultiBinary(2))


@pytest.mark.parametrize("kwargs, message", [
    ({"num_envs": 0}, "num_envs must be in [1, 1024], got 0"),
    ({"n_steps": 0}, "n_steps must be >= 1"),
    ({"gamma": 1.5}, "gamma must be in [0, 1]"),
    ({"learning_rate": float("nan")}, "learning_rate must be finite"),
    ({"hidden": 2.5}, "hidden must be int, got 2.5"),
    ({"num_envs": True}, "num_envs must be int, got True"),
    ({"anneal_lr": "yes"}, "anneal_lr must be bool"),
    ({"seed": -1}, "seed must be >= 0"),
])
def test_bad_hyperparameters_are_refused_where_they_are_made(kwargs, message):
    # the Python API (train, Method C's trainer) gets args no config file checked
    with pytest.raises(ValueError) as info:
        A2CArgs(**kwargs)
    assert message in str(info.value)


def test_an_int_is_a_float_hyperparameter():
    assert A2CArgs(gamma=1, learning_rate=1).gamma == 1
