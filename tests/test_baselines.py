"""The reference methods: the Lévy walk's leg law, and frontier exploration's lead."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import stats

from swarmrt.agents.frontier import FrontierParams, assign_targets, grid_distances, path_to
from swarmrt.agents.individual import RobotState
from swarmrt.agents.kernel_params import robot_limits
from swarmrt.agents.levy import LevyParams, levy_cdf, levy_leg, levy_step
from swarmrt.runtime.config import ConfigError, from_dict
from swarmrt.runtime.episode.baselines import BaselineRunner, batched_runner
from swarmrt.runtime.episode.fast import FastRunner
from swarmrt.sim.maps import builtin_map


def config(method: str, env: str = "A", **sections):
    return from_dict({"run": {"method": method, "env": env}, **sections})


# -- the Lévy walk's leg lengths -----------------------------------------------------------------


def first_legs(params: LevyParams, robots: int = 20000, t: int = 0) -> np.ndarray:
    """The legs ``robots`` idle Lévy robots in the open draw at step t (the kernel's draws)."""
    cfg = config("levy", levy=vars(params))
    lim = robot_limits(cfg.robot, cfg.individual)
    state = RobotState.new(robots)
    nan, no = np.full(robots, np.nan), np.zeros(robots, bool)
    kind, value, target = (np.empty(robots, np.int64), np.empty(robots),
                           np.empty(robots, np.int64))
    levy_step(t, np.full(robots, 7, np.int64), np.arange(robots), nan, no, ~no, state, lim,
              params.as_array(), kind, value, target)
    return state.plan_drive + np.abs(np.where(kind == 0, value, 0.0))  # a drive may have begun


@pytest.mark.parametrize("exponent", [1.0, 1.5, 2.0, 2.5, 3.0])
def test_leg_lengths_follow_the_truncated_power_law(exponent: float):
    params = LevyParams(exponent=exponent)
    legs = first_legs(params)
    assert legs.min() >= params.min_leg - 1e-12 and legs.max() <= params.max_leg + 1e-12
    test = stats.kstest(legs, lambda x: levy_cdf(x, exponent, params.min_leg, params.max_leg))
    assert test.pvalue > 0.001, test


def test_the_density_falls_as_l_to_the_minus_mu():
    params = LevyParams(exponent=2.0, min_leg=0.05, max_leg=50.0)
    legs = first_legs(params, robots=100000)
    edges = np.geomspace(0.1, 5.0, 12)
    counts, _ = np.histogram(legs, edges)
    density = counts / np.diff(edges)
    slope = np.polyfit(np.log(np.sqrt(edges[1:] * edges[:-1])), np.log(density), 1)[0]
    assert slope == pytest.approx(-2.0, abs=0.1)


def test_the_inverse_cdf_inverts_the_cdf():
    u = np.linspace(0.0, 0.999, 50)
    for mu in (1.0, 1.7, 2.0, 3.0):
        legs = np.array([levy_leg(x, mu, 0.05, 5.0) for x in u])
        assert np.allclose(levy_cdf(legs, mu, 0.05, 5.0), u)


def test_levy_walkers_are_alone_and_explore_more_than_random_walkers():
    grid = builtin_map("A")
    seeds = [1, 2, 3]
    levy = BaselineRunner(config("levy"), grid, seeds).run(800)
    walk = FastRunner(config("random"), grid, seeds).run(800)
    assert all((np.array(r.swarm_ids) == -1).all() and r.events == [] for r in levy)
    assert np.mean([r.explored[-1] for r in levy]) > np.mean([r.explored[-1] for r in walk])


# -- frontier exploration --------------------------------------------------------------------------


def test_grid_distances_and_paths():
    passable = np.ones((5, 7), bool)
    passable[1:4, 3] = False  # a wall with gaps at the top and the bottom
    dist = np.empty(passable.shape, np.int64)
    grid_distances(passable, 2, 1, dist)
    assert dist[2, 1] == 0 and dist[2, 5] == 8  # around the wall
    path = path_to(dist, 2, 5)
    assert len(path) == 8 and tuple(path[-1]) == (2, 5)
    assert all(abs(a - c) + abs(b - d) == 1 for (a, b), (c, d) in itertools.pairwise(path))
    passable[:, 3] = False
    grid_distances(passable, 2, 1, dist)
    assert dist[2, 5] == -1


def test_the_assignment_spreads_robots_over_targets():
    """Burgard et al.'s discount: two robots equally near two far-apart targets take one each,
    not both the nearest."""
    xy = np.array([[0.0, 0.0], [3.0, 0.0]])
    cost = np.array([[1.0, 1.2], [1.0, 1.2]])
    assert sorted(assign_targets(cost, xy, FrontierParams()).tolist()) == [0, 1]
    assert assign_targets(np.full((2, 2), np.inf), xy, FrontierParams()).tolist() == [-1, -1]


def test_frontier_exploration_explores_environment_a_faster_than_random_walkers():
    grid = builtin_map("A")
    seeds = [0, 1, 2]
    frontier = BaselineRunner(config("frontier"), grid, seeds).run(600)
    walk = FastRunner(config("random"), grid, seeds).run(600)
    assert min(r.explored[-1] for r in frontier) > max(r.explored[-1] for r in walk)
    again = BaselineRunner(config("frontier"), grid, seeds).run(600)
    assert [r.explored for r in again] == [r.explored for r in frontier]  # deterministic


def test_reference_methods_run_in_mode_fast_only():
    with pytest.raises(ConfigError, match="mode 'fast' only"):
        from_dict({"run": {"method": "frontier", "mode": "inproc"}})
    assert isinstance(batched_runner(config("levy"), builtin_map("A"), [0]), BaselineRunner)
    assert isinstance(batched_runner(config("B"), builtin_map("A"), [0]), FastRunner)


@pytest.mark.parametrize("method", ["levy", "frontier"])
def test_batched_reference_worlds_equal_each_seed_run_alone(method: str):
    """docs/experiments.md: a resumed experiment is bit-identical whatever the batching; the
    reference methods run batched too, so each world must not depend on its neighbours."""
    grid, seeds = builtin_map("B"), [3, 8, 13]
    together = BaselineRunner(config(method), grid, seeds).run(200)
    for seed, rec in zip(seeds, together, strict=True):
        alone = BaselineRunner(config(method), grid, [seed]).run(200)[0]
        assert rec.explored == alone.explored
        assert np.array_equal(np.asarray(rec.positions), np.asarray(alone.positions))
    assert len({tuple(r.explored) for r in together}) == len(seeds)
