"""The two levels as standard environments: Gymnasium's and PettingZoo's own checkers pass,
and the environments do what their docstrings say."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("pettingzoo")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from pettingzoo.test import parallel_api_test  # noqa: E402

from swarmrt.runtime.config import from_dict  # noqa: E402
from swarmrt.runtime.learn.envs import SwarmLevelParallelEnv, SystemLevelEnv  # noqa: E402
from swarmrt.runtime.learn.spec import ActionSection  # noqa: E402


def short(env: str = "B", steps: int = 200):
    return from_dict({"run": {"method": "C", "env": env, "steps": steps}})


def test_system_level_env_passes_gymnasium_check_env():
    env = SystemLevelEnv(short())
    check_env(env, skip_render_check=True)


def test_system_level_env_runs_an_episode_and_its_actions_set_the_thresholds():
    env = SystemLevelEnv(short(steps=300))
    obs, info = env.reset(seed=4)
    assert env.observation_space.contains(obs)
    assert info["step"] == 10
    steps, total, truncated = 0, 0.0, False
    while not truncated:
        obs, r, terminated, truncated, info = env.step(np.array([1.0, -1.0], np.float32))
        assert not terminated
        total += r
        steps += 1
        assert info["thresholds"] == [16, 1]  # the bounds' ends: th_b 16, th_i 1
    assert steps == 29  # decisions at steps 10 .. 290 of 300
    assert info["exploration_rate"] > 0 and total > 0


def test_system_level_env_refuses_bad_actions_and_other_methods():
    env = SystemLevelEnv(short())
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="2 finite numbers"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="run Method C"):
        SystemLevelEnv(from_dict({"run": {"method": "B"}}))


def test_the_eq7_system_level_env_passes_check_env_and_its_choices_restructure():
    eq7 = ActionSection(system="eq7")
    check_env(SystemLevelEnv(short(), actions=eq7), skip_render_check=True)
    env = SystemLevelEnv(short(steps=300), actions=eq7)
    assert env.action_space == gym.spaces.Discrete(3)
    env.reset(seed=4)
    swarms, truncated = [], False
    while not truncated:  # branch at every decision: the rule's how, the policy's when
        _, _, _, truncated, info = env.step(1)
        swarms.append(info["swarms"])
        assert info["thresholds"] == [10, 5]  # the config's: size bounds only
    assert swarms[0] == 1 and max(swarms) >= 2
    with pytest.raises(ValueError, match="0, 1 or 2"):
        env.step(3)
    with pytest.raises(ValueError, match="0, 1 or 2"):
        env.step(0.5)


def test_swarm_level_env_passes_pettingzoo_parallel_api_test():
    env = SwarmLevelParallelEnv(short())
    parallel_api_test(env, num_cycles=40)


def test_swarm_level_env_agents_serve_the_plans_swarms():
    env = SwarmLevelParallelEnv(short(steps=400))
    obs, infos = env.reset(seed=2)
    assert env.agents == [f"swarm_agent_{i}" for i in range(5)]
    assert infos["swarm_agent_0"]["serving"] and obs["swarm_agent_0"][0] == 1.0
    assert not infos["swarm_agent_1"]["serving"] and not obs["swarm_agent_1"].any()
    for i, agent in enumerate(env.possible_agents):  # the random actions, reproducibly
        env.action_space(agent).seed(i)
    serving_counts, steps = set(), 0
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, _, truncated, infos = env.step(actions)
        assert len(set(rewards.values())) == 1  # one team reward
        serving_counts.add(sum(i["serving"] for i in infos.values()))
        steps += 1
    assert all(truncated.values())
    assert steps == 39  # periods starting at steps 1, 11, .., 381 of 400
    # a swarm branches where it sees two ways on (issue 10): in this episode, before step 400
    assert max(serving_counts) >= 2, "the swarm never branched in 400 steps of env B"
