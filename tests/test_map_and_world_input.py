"""Bad input to the map and the world is refused with a clear error, not a crash deep inside.

- a start a rounding step inside the map's top or right edge (``y / resolution`` rounds up to
  the row count) is a ``MapError``, not an ``IndexError``;
- a ``cave:SEED`` whose seed is a non-ASCII digit ("²", "٣") is a ``MapError``, not the bare
  ``ValueError`` of ``int``;
- a ``World`` needs a flat, non-empty list of seeds, and ``World.step`` integer kinds and
  targets (a float kind used to be truncated to DRIVE without a word).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmrt.sim.kernels import DRIVE, IDLE, NO_TARGET
from swarmrt.sim.maps import GridMap, MapError, builtin_map, resolve_env
from swarmrt.sim.world import World

RES = 0.05
EDGE = math.nextafter(17 * RES, 0.0)
"""0.8499999999999999: inside a 17-cell side (0.8500000000000001 m), yet EDGE / RES == 17."""


# -- map start ----------------------------------------------------------------------------


@pytest.mark.parametrize("start", [(0.4, EDGE), (EDGE, 0.4), (EDGE, EDGE), (0.4, 17 * RES)])
def test_a_start_on_the_far_edge_of_the_grid_is_a_map_error(start):
    assert math.floor(EDGE / RES) == 17  # the rounding the check must survive
    with pytest.raises(MapError, match=r"map edge|outside the map"):
        GridMap("edge", np.zeros((17, 17), bool), RES, start)


def test_a_start_on_an_obstacle_in_the_last_row_is_named_as_such():
    occupied = np.zeros((17, 17), bool)
    occupied[16, 8] = True
    with pytest.raises(MapError, match=r"inside an obstacle .*row 16, col 8"):
        GridMap("edge", occupied, RES, (0.4, EDGE))


@pytest.mark.parametrize("start", [(0.4, 0.4), (0.4, 17 * RES - 0.125)])
def test_a_start_inside_the_grid_still_works(start):
    assert GridMap("open", np.zeros((17, 17), bool), RES, start).start == start


@pytest.mark.parametrize("start", [(-1e-9, 0.4), (0.4, 1.0), (1e308, 0.4)])
def test_a_start_outside_the_grid_is_a_map_error(start):
    with pytest.raises(MapError, match="outside the map"):
        GridMap("out", np.zeros((17, 17), bool), RES, start)


# -- cave seeds ---------------------------------------------------------------------------


@pytest.mark.parametrize("spec", ["cave:\u00b2", "cave:\u0663", "cave:1\u00b2", "cave:-1",
                                  "cave:", "cave:1.5"])
def test_a_cave_seed_that_is_not_ascii_decimal_is_a_map_error(spec):
    with pytest.raises(MapError, match="expected cave:SEED"):
        resolve_env(spec)


def test_an_ascii_cave_seed_still_resolves():
    assert resolve_env(" cave: 3 ").name == "cave:3"


# -- world input --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def grid() -> GridMap:
    return builtin_map("A")


@pytest.mark.parametrize("seeds", [[], np.zeros(0, np.int64), [[1, 2]], [[1], [2]]])
def test_a_world_needs_a_flat_non_empty_list_of_seeds(grid, seeds):
    with pytest.raises(ValueError, match="seeds must be one seed or a flat, non-empty list"):
        World(grid, 3, seeds)


@pytest.mark.parametrize("seeds", [5, [5], (5, 6), np.array([5, 6], np.uint64)])
def test_a_world_takes_one_seed_or_a_list_of_them(grid, seeds):
    world = World(grid, 3, seeds)
    shape = world.alive.shape
    world.step(np.full(shape, IDLE), np.zeros(shape), np.full(shape, NO_TARGET))
    assert world.n_worlds == np.size(seeds)


@pytest.mark.parametrize("kind", [[[0.7, 0.0, 0.0]], [[0.0, 0.0, 0.0]], [[True, False, True]]])
def test_step_refuses_a_kind_that_is_not_an_integer(grid, kind):
    world = World(grid, 3, [1])
    before = world.pos.copy()
    with pytest.raises(ValueError, match="kind and uwb_target must be integer arrays"):
        world.step(np.array(kind), np.full((1, 3), 0.05), np.full((1, 3), NO_TARGET))
    assert np.array_equal(world.pos, before) and world.step_count == 0


def test_step_refuses_a_target_that_is_not_an_integer(grid):
    world = World(grid, 3, [1])
    with pytest.raises(ValueError, match="kind and uwb_target must be integer arrays"):
        world.step(np.full((1, 3), IDLE), np.zeros((1, 3)), np.array([[1.5, -1.0, -1.0]]))


def test_step_takes_integer_kinds_of_any_integer_type(grid):
    a, b = World(grid, 3, [1]), World(grid, 3, [1])
    value, target = np.full((1, 3), 0.05), np.full((1, 3), NO_TARGET)
    oa = a.step(np.full((1, 3), DRIVE, np.int64), value, target)
    ob = b.step(np.full((1, 3), DRIVE, np.uint8), value, target.astype(np.int32))
    assert np.array_equal(a.pos, b.pos)
    assert np.array_equal(oa.odom_kind, ob.odom_kind) and (oa.odom_kind == DRIVE).all()


def test_a_world_refuses_seeds_that_are_not_integers(grid):
    with pytest.raises(ValueError, match="seeds must be integers"):
        World(grid, 3, [1.5])
