"""Tests of swarmrt.sim.maps: the grid, the built-in environments, the cave generator, load
and save."""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from PIL import Image

from swarmrt.sim.maps import (
    BUILTIN_NAMES,
    GridMap,
    MapError,
    builtin_map,
    generate_cave,
    load_map,
    resolve_env,
    save_png,
    save_ros_map,
    write_builtin_pngs,
)

# ---------------------------------------------------------------------------------------------
# Independent helpers (plain BFS / brute force, not the module's vectorised code)

MOVES = ((1, 0), (-1, 0), (0, 1), (0, -1))


def components(mask: np.ndarray) -> list[set[tuple[int, int]]]:
    """4-connected components of ``mask``, largest first."""
    left = {tuple(int(v) for v in rc) for rc in np.argwhere(mask)}
    found = []
    while left:
        first = left.pop()
        comp, todo = {first}, [first]
        while todo:
            r, c = todo.pop()
            for dr, dc in MOVES:
                nb = (r + dr, c + dc)
                if nb in left:
                    left.remove(nb)
                    comp.add(nb)
                    todo.append(nb)
        found.append(comp)
    return sorted(found, key=len, reverse=True)


def steps_from(free: np.ndarray, seed: tuple[int, int]) -> np.ndarray:
    """BFS step count from ``seed`` over 4-connected free cells; -1 where unreachable."""
    dist = np.full(free.shape, -1)
    dist[seed] = 0
    queue = deque([seed])
    while queue:
        r, c = queue.popleft()
        for dr, dc in MOVES:
            nr, nc = r + dr, c + dc
            inside = 0 <= nr < free.shape[0] and 0 <= nc < free.shape[1]
            if inside and free[nr, nc] and dist[nr, nc] < 0:
                dist[nr, nc] = dist[r, c] + 1
                queue.append((nr, nc))
    return dist


def dead_ends(grid: GridMap, depth_m: float) -> int:
    """Maxima of the distance from the start that stand at least ``depth_m`` above where they
    join the rest (0-dim persistence of the superlevel sets): pockets you must back out of."""
    dist = steps_from(grid.explorable, grid.cell_of(*grid.start))
    depth = depth_m / grid.resolution
    cells = sorted((tuple(int(v) for v in rc) for rc in np.argwhere(grid.explorable)),
                   key=lambda rc: -dist[rc])
    parent: dict[tuple[int, int], tuple[int, int]] = {}

    def find(a: tuple[int, int]) -> tuple[int, int]:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    count = 1  # the farthest point
    for cell in cells:
        parent[cell] = cell
        for dr, dc in MOVES:
            nb = (cell[0] + dr, cell[1] + dc)
            if nb not in parent:
                continue
            a, b = find(cell), find(nb)
            if a != b:
                old, young = (a, b) if dist[a] >= dist[b] else (b, a)
                count += dist[young] - dist[cell] >= depth
                parent[young] = old
    return count


def brute_clearance(occupied: np.ndarray) -> np.ndarray:
    """Distance in cells to the nearest obstacle, the outside ring counting as obstacle."""
    padded = np.pad(occupied, 1, constant_values=True)
    obstacles = np.argwhere(padded)
    out = np.zeros(occupied.shape)
    for r, c in np.argwhere(~occupied):
        out[r, c] = np.hypot(*(obstacles - (r + 1, c + 1)).T).min()
    return out


def narrow_cut_regions(grid: GridMap, wide_m: float, neck_m: float, min_cells: int) -> int:
    """Regions of >= ``min_cells`` cells with clearance >= ``wide_m`` that the start reaches
    only through a neck whose clearance is <= ``neck_m``."""
    clear, ex = grid.clearance, grid.explorable
    seed = grid.cell_of(*grid.start)
    main = steps_from(ex & (clear > neck_m + 1e-9), seed) >= 0
    return sum(len(comp) >= min_cells for comp in components(ex & (clear >= wide_m) & ~main))


def open_grid(rows: int, cols: int) -> np.ndarray:
    """Free cells inside a one-cell wall."""
    occ = np.zeros((rows, cols), dtype=bool)
    occ[[0, -1], :] = occ[:, [0, -1]] = True
    return occ


@pytest.fixture(scope="module")
def builtins() -> dict[str, GridMap]:
    return {name: builtin_map(name) for name in BUILTIN_NAMES}


# ---------------------------------------------------------------------------------------------
# The grid


def test_geometry_follows_the_cell_convention() -> None:
    grid = GridMap("g", open_grid(8, 10), 0.05, (0.25, 0.2))
    assert (grid.rows, grid.cols) == (8, 10)
    assert (grid.width_m, grid.height_m) == pytest.approx((0.5, 0.4))
    assert grid.cell_of(0.07, 0.12) == (2, 1)
    assert grid.cell_of(-0.01, 0.0) == (0, -1)
    blocked = grid.occupied_at(np.array([0.07, 0.02, -0.1, 0.3, 0.6]),
                               np.array([0.12, 0.2, 0.2, 0.42, 0.2]))
    assert blocked.tolist() == [False, True, True, True, True]


def test_explorable_excludes_an_enclosed_pocket() -> None:
    occ = open_grid(12, 14)
    occ[2:7, 8:13] = True
    occ[3:6, 9:12] = False  # a 3x3 free pocket walled in
    grid = GridMap("pocket", occ, 0.05, (0.2, 0.4))
    pocket = np.zeros_like(occ)
    pocket[3:6, 9:12] = True
    assert not grid.explorable[pocket].any()
    assert np.array_equal(grid.explorable, ~occ & ~pocket)
    assert grid.n_explorable == int((~occ).sum()) - 9
    with pytest.raises(ValueError):
        grid.explorable[5, 5] = False


def test_start_defaults_to_the_cell_of_largest_clearance() -> None:
    occ = open_grid(9, 15)
    occ[1:8, 5] = True
    grid = GridMap("auto", occ, 0.1)
    assert grid.start == pytest.approx((9.5 * 0.1, 4.5 * 0.1))  # first of (4, 9) and (4, 10)
    assert grid.clearance[grid.cell_of(*grid.start)] == pytest.approx(0.4)


@pytest.mark.parametrize(
    ("kwargs", "phrase"),
    [
        ({"occupied": [[False]]}, "numpy bool array"),
        ({"occupied": np.zeros((5, 5), dtype=int)}, "numpy bool array"),
        ({"occupied": np.zeros(5, dtype=bool)}, "2-D"),
        ({"resolution": 0.0}, "resolution must be > 0"),
        ({"resolution": "fine"}, "resolution must be a number"),
        ({"occupied": np.ones((9, 9), dtype=bool)}, "no free cell"),
        ({"start": (1.0, 0.2)}, "outside the map"),
        ({"start": (0.02, 0.22)}, "inside an obstacle"),
        ({"start": (0.08, 0.22)}, "within 0.1 m of an obstacle"),
        ({"start": (0.2,)}, "pair (x, y)"),
    ],
)
def test_invalid_grids_raise_map_error_naming_the_map(kwargs: dict, phrase: str) -> None:
    fields = {"name": "bad-map", "occupied": open_grid(9, 9), "resolution": 0.05,
              "start": (0.22, 0.22)} | kwargs
    with pytest.raises(MapError, match="bad-map") as err:
        GridMap(**fields)
    assert phrase in str(err.value)


def test_clearance_is_exact_on_a_known_room() -> None:
    grid = GridMap("room", open_grid(7, 7), 1.0, (3.5, 3.5))
    assert grid.clearance[3, 3] == 3.0
    assert grid.clearance[1, 1] == 1.0
    assert grid.clearance[0, 0] == 0.0
    assert grid.clearance[2, 1] == 1.0


@st.composite
def grids(draw: st.DrawFn) -> GridMap:
    rows, cols = draw(st.integers(5, 12)), draw(st.integers(5, 12))
    occ = draw(hnp.arrays(np.bool_, (rows, cols)))
    r, c = draw(st.integers(2, rows - 3)), draw(st.integers(2, cols - 3))
    occ[r - 2 : r + 3, c - 2 : c + 3] = False
    return GridMap("random", occ, 0.05, ((c + 0.5) * 0.05, (r + 0.5) * 0.05))


@settings(max_examples=60, deadline=None)
@given(grids())
def test_explorable_is_the_free_component_of_the_start(grid: GridMap) -> None:
    seed = grid.cell_of(*grid.start)
    assert grid.explorable[seed]
    assert not (grid.explorable & grid.occupied).any()
    assert np.array_equal(grid.explorable, steps_from(~grid.occupied, seed) >= 0)


@settings(max_examples=40, deadline=None)
@given(grids())
def test_clearance_matches_brute_force(grid: GridMap) -> None:
    expected = brute_clearance(grid.occupied) * grid.resolution
    np.testing.assert_allclose(grid.clearance, expected, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Built-in environments


def test_builtins_are_deterministic(builtins: dict[str, GridMap]) -> None:
    for name, grid in builtins.items():
        again = builtin_map(name.lower())
        assert again is not grid
        assert again == grid
        assert np.array_equal(again.explorable, grid.explorable)


def test_unknown_builtin_lists_the_valid_names() -> None:
    with pytest.raises(MapError, match=r"'D'.*A, B, C"):
        builtin_map("D")


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_builtin_conventions(builtins: dict[str, GridMap], name: str) -> None:
    grid = builtins[name]
    assert grid.name == name and grid.resolution == 0.05
    assert grid.rows <= 200 and grid.cols <= 200
    assert 5.0 <= grid.width_m <= 10.0 and 5.0 <= grid.height_m <= 10.0
    occ = grid.occupied
    assert occ[0].all() and occ[-1].all() and occ[:, 0].all() and occ[:, -1].all()
    rows, cols = np.indices(occ.shape)
    x, y = grid.start
    spawn = np.hypot((cols + 0.5) * 0.05 - x, (rows + 0.5) * 0.05 - y) <= 0.4
    assert grid.explorable[spawn].all()


def test_explorable_fractions_fit_each_environment(builtins: dict[str, GridMap]) -> None:
    fraction = {n: g.n_explorable / g.occupied.size for n, g in builtins.items()}
    assert fraction["A"] > 0.85
    assert 0.7 < fraction["B"] < 0.9
    assert 0.2 < fraction["C"] < 0.5


def test_a_is_one_open_area(builtins: dict[str, GridMap]) -> None:
    grid = builtins["A"]
    assert len(components(grid.explorable & (grid.clearance > 0.3))) == 1
    assert dead_ends(grid, 1.5) <= 2


def test_b_has_rooms_behind_doors(builtins: dict[str, GridMap]) -> None:
    grid = builtins["B"]
    rooms = [c for c in components(grid.explorable & (grid.clearance > 0.25)) if len(c) >= 400]
    assert len(rooms) == 7  # lobby + corridor, and six rooms reached through ~0.5 m doors
    robot_space = grid.explorable & (grid.clearance >= 0.1)
    assert len(components(robot_space)) == 1  # every door lets a robot through
    assert dead_ends(grid, 1.5) >= 5


def test_c_has_narrow_passages_robots_can_pass(builtins: dict[str, GridMap]) -> None:
    grid = builtins["C"]
    assert narrow_cut_regions(grid, wide_m=0.25, neck_m=0.2, min_cells=50) >= 3
    assert len(components(grid.explorable & (grid.clearance >= 0.1))) == 1


def test_c_has_dead_ends(builtins: dict[str, GridMap]) -> None:
    assert dead_ends(builtins["C"], 1.5) >= 5


# ---------------------------------------------------------------------------------------------
# Cave generator


def test_generate_cave_is_deterministic_and_varied() -> None:
    first, again = generate_cave(5), generate_cave(5)
    assert first == again and first.name == "cave:5"
    others = [generate_cave(seed) for seed in (6, 7)]
    assert not np.array_equal(first.occupied, others[0].occupied)
    assert not np.array_equal(others[0].occupied, others[1].occupied)


@pytest.mark.parametrize(("seed", "size"), [(0, (10.0, 8.0)), (11, (4.0, 3.0)), (3, (9.0, 5.0))])
def test_generated_caves_are_valid(seed: int, size: tuple[float, float]) -> None:
    grid = generate_cave(seed, *size)
    assert (grid.cols, grid.rows) == (round(size[0] / 0.05), round(size[1] / 0.05))
    assert grid.clearance[grid.cell_of(*grid.start)] >= 0.4
    assert np.array_equal(~grid.occupied, grid.explorable)  # unreachable rock stays rock
    assert len(components(grid.explorable & (grid.clearance >= 0.1))) == 1


@pytest.mark.parametrize(
    ("args", "phrase"),
    [((-1,), "non-negative integer"), (("3",), "non-negative integer"),
     ((1, 2.0, 8.0), "at least 3 m"), ((1, 10.0, 8.0, 0.5), "resolution")],
)
def test_generate_cave_rejects_bad_arguments(args: tuple, phrase: str) -> None:
    with pytest.raises(MapError, match=phrase):
        generate_cave(*args)


# ---------------------------------------------------------------------------------------------
# Loading and saving


@pytest.mark.parametrize("spec", ["A", "B", "C", "cave:2"])
def test_ros_round_trip(tmp_path: Path, spec: str) -> None:
    grid = resolve_env(spec)
    save_ros_map(grid, tmp_path / "world.yaml")
    assert (tmp_path / "world.pgm").read_bytes().startswith(b"P5\n")
    loaded = load_map(tmp_path / "world.yaml")
    assert loaded == grid


def write_p2(path: Path, values: np.ndarray, maxval: int = 255) -> None:
    rows = [" ".join(str(v) for v in row) for row in values]
    path.write_text("P2\n# hand-written\n"
                    f"{values.shape[1]} {values.shape[0]}\n# comment\n{maxval}\n"
                    + "\n".join(rows[:3]) + "\n# mid-data comment\n" + "\n".join(rows[3:]) + "\n")


def test_hand_written_p2_with_origin_and_comments(tmp_path: Path) -> None:
    values = np.full((10, 12), 254)
    values[0, :] = 0  # top row of the image: occupied
    values[9, 3:5] = 205  # bottom row: unknown -> obstacle
    values[5, 8] = 230  # p = 0.098 < free_thresh: free
    values[4, 10] = 0
    write_p2(tmp_path / "cave map.pgm", values)
    (tmp_path / "site.yaml").write_text(
        "# a ROS map\n"
        "image: 'cave map.pgm'   # quoted, with a space\n"
        "resolution: 0.1\n"
        "origin: [-1.0, -2.0, 0.0]\n"
        "negate: 0\n"
        "occupied_thresh: 0.65\n"
        "free_thresh: 0.196\n"
        "mode: trinary\n"
        "start: [-0.35, -1.45]\n")
    grid = load_map(tmp_path / "site.yaml")
    expected = np.flipud((values == 0) | (values == 205))
    assert np.array_equal(grid.occupied, expected)
    assert grid.occupied[grid.rows - 1].all() and grid.occupied[0, 3:5].all()
    assert not grid.occupied[4, 8]
    assert grid.start == pytest.approx((0.65, 0.55))
    assert grid.name == "site" and grid.resolution == 0.1


def test_16_bit_pgm_negate_and_rotated_origin(tmp_path: Path) -> None:
    values = np.zeros((8, 9), dtype=">u2")
    values[0, :] = 65535
    values[:, 0] = 60000
    header = b"P5\n9 8\n65535\n"
    (tmp_path / "deep.pgm").write_bytes(header + values.tobytes())
    (tmp_path / "deep.yml").write_text(
        "image: deep.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 1.5707963267948966]\n"
        "negate: 1\noccupied_thresh: 0.65\nfree_thresh: 0.196\nstart: [-0.2, 0.2]\n")
    grid = load_map(tmp_path / "deep.yml")
    assert np.array_equal(grid.occupied, np.flipud(values > 0))
    assert grid.start == pytest.approx((0.2, 0.2))


def test_ros_yaml_with_png_image(tmp_path: Path) -> None:
    pixels = np.full((10, 10, 3), 254, dtype=np.uint8)
    pixels[:2] = (0, 0, 0)
    pixels[9, 9] = (204, 204, 204)  # p = 0.2, not below free_thresh: unknown
    pixels[9, 0] = (255, 204, 207)  # mean 222: p = 0.129, free
    Image.fromarray(pixels, "RGB").save(tmp_path / "img.png")
    (tmp_path / "m.yaml").write_text("image: img.png\nresolution: 0.05\n"
                                     "origin: [0, 0, 0]\nnegate: 0\nfree_thresh: 0.2\n")
    grid = load_map(tmp_path / "m.yaml")
    assert grid.occupied[-2:].all() and grid.occupied[0, 9]
    assert grid.occupied[:-2].sum() == 1
    best = np.unravel_index(np.argmax(brute_clearance(grid.occupied)), grid.occupied.shape)
    assert grid.cell_of(*grid.start) == tuple(int(v) for v in best)  # first in row order


def test_plain_png_dark_is_obstacle(tmp_path: Path) -> None:
    grey = np.full((12, 16), 200, dtype=np.uint8)
    grey[0, :] = 127  # just darker than 50 %
    grey[5, 7] = 128  # just lighter
    grey[:, -1] = 0
    Image.fromarray(grey, "L").save(tmp_path / "room.png")
    grid = load_map(tmp_path / "room.png", resolution=0.1)
    assert grid.resolution == 0.1 and grid.name == "room"
    assert np.array_equal(grid.occupied, np.flipud(grey < 128))
    expected = np.unravel_index(np.argmax(brute_clearance(grid.occupied)), grid.occupied.shape)
    assert grid.cell_of(*grid.start) == tuple(int(v) for v in expected)


def test_save_png_draws_y_up_and_loads_back(tmp_path: Path) -> None:
    occ = open_grid(10, 12)
    occ[1, 1] = True
    grid = GridMap("pic", occ, 0.05, (0.3, 0.25))
    explored = np.zeros_like(occ)
    explored[1:5, 1:11] = True
    save_png(grid, tmp_path / "pic.png", explored=explored)
    pixels = np.asarray(Image.open(tmp_path / "pic.png").convert("RGB"))
    assert pixels.shape == (10, 12, 3)
    assert tuple(pixels[-2, 1]) == (0, 0, 0)  # cell (1, 1), near the bottom of the picture
    assert tuple(pixels[-2, 10]) == (255, 255, 255)  # explored
    assert tuple(pixels[2, 3]) == (200, 200, 200)  # free, unexplored
    assert tuple(pixels[-6, 6]) == (255, 64, 255)  # start cell (5, 6)
    assert np.array_equal(load_map(tmp_path / "pic.png").occupied, occ)
    save_png(grid, tmp_path / "big.png", scale=3)
    assert Image.open(tmp_path / "big.png").size == (36, 30)
    with pytest.raises(MapError, match="explored has shape"):
        save_png(grid, tmp_path / "x.png", explored=np.zeros((3, 3), dtype=bool))


def test_write_builtin_pngs(tmp_path: Path) -> None:
    paths = write_builtin_pngs(tmp_path / "maps")
    assert [p.name for p in paths] == ["A.png", "B.png", "C.png",
                                       "cave-1.png", "cave-2.png", "cave-3.png"]
    assert np.array_equal(load_map(paths[1]).occupied, builtin_map("B").occupied)


def test_resolve_env(tmp_path: Path) -> None:
    assert resolve_env(" b ") == builtin_map("B")
    assert resolve_env("cave:4") == generate_cave(4)
    a, path = builtin_map("A"), str(tmp_path / "a.yaml")
    save_ros_map(a, path)
    # Environment A's map, named by the path given: a map file is never labelled as a built-in
    assert resolve_env(path) == GridMap(path, a.occupied, a.resolution, a.start)
    with pytest.raises(MapError, match="cave:SEED"):
        resolve_env("cave:x")


def _yaml(image: str = "ok.pgm", extra: str = "") -> str:
    return f"image: {image}\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n{extra}"


def _good_pgm(path: Path) -> None:
    values = np.full((10, 10), 254)
    values[0] = 0
    write_p2(path, values)


BAD_FILES = [
    # (file to load, {file: content}, phrase in the message)
    ("gone.yaml", {}, "not found"),
    ("map.txt", {"map.txt": "x"}, "unknown map format '.txt'"),
    ("m.yaml", {"m.yaml": "resolution: 0.05\n"}, "missing key 'image'"),
    ("m.yaml", {"m.yaml": "image: ok.pgm\n"}, "missing key 'resolution'"),
    ("m.yaml", {"m.yaml": "image: ok.pgm\nresolution: fine\n"}, "resolution must be a number"),
    ("m.yaml", {"m.yaml": "image: ok.pgm\nresolution: -1\n"}, "resolution must be > 0"),
    ("m.yaml", {"m.yaml": _yaml(extra="origin2: 1\norigin: [1, 2]\n")}, "appears twice"),
    ("m.yaml", {"m.yaml": "image: ok.pgm\nresolution: 0.1\norigin: [1, x, 0]\n"},
     "origin must be a list of 3 numbers"),
    ("m.yaml", {"m.yaml": "image ok.pgm\n"}, "a ROS map YAML is a mapping of 'key: value' lines"),
    ("m.yaml", {"m.yaml": "image: ok.pgm\n  nested: 1\n"},
     "not valid YAML: line 2: mapping values are not allowed"),
    ("m.yaml", {"m.yaml": _yaml(extra="negate: 2\n")}, "negate must be 0 or 1"),
    ("m.yaml", {"m.yaml": _yaml(extra="free_thresh: 0.9\n")}, "free_thresh"),
    ("m.yaml", {"m.yaml": _yaml(extra="mode: fuzzy\n")}, "mode must be"),
    ("m.yaml", {"m.yaml": _yaml("none.pgm")}, "none.pgm: image file not found"),
    ("m.yaml", {"m.yaml": _yaml("junk.png"), "junk.png": "hello"}, "not a readable image"),
    ("m.yaml", {"m.yaml": _yaml("t.pgm"), "t.pgm": b"P5\n4 4\n255\n" + bytes(10)},
     "not a readable image (image file is truncated"),
    ("m.yaml", {"m.yaml": _yaml("t.pgm"), "t.pgm": "P2\n3 3\n255\n1 2 3 4\n"},
     "not a readable image (not enough image data"),
    ("m.yaml", {"m.yaml": _yaml("h.pgm"), "h.pgm": "P2\n3 x\n255\n"},
     "not a readable image (invalid literal"),
    ("m.yaml", {"m.yaml": _yaml("v.pgm"), "v.pgm": "P2\n2 1\n15\n3 16\n"},
     "not a readable image (Channel value too large"),
    ("m.yaml", {"m.yaml": _yaml(extra="start: [0.2, 0.47]\n")}, "inside an obstacle"),
    ("m.yaml", {"m.yaml": _yaml(extra="start: [2.0, 0.2]\n")}, "outside the map"),
    ("m.yaml", {"m.yaml": _yaml(extra="start: 3\n")}, "start must be a list of 2 numbers"),
    ("fake.png", {"fake.png": "not a picture"}, "not a readable image (not PNG, PGM"),
    ("dark.png", {}, "no free cell"),
    ("m.yaml", {"m.yaml": b"image: \xff\xfe\n"}, "not a text YAML"),
]


@pytest.mark.parametrize(("target", "files", "phrase"), BAD_FILES)
def test_bad_files_raise_map_error_naming_the_file(
    tmp_path: Path, target: str, files: dict[str, str | bytes], phrase: str
) -> None:
    _good_pgm(tmp_path / "ok.pgm")
    Image.new("L", (6, 6), 10).save(tmp_path / "dark.png")
    for name, content in files.items():
        if isinstance(content, bytes):
            (tmp_path / name).write_bytes(content)
        else:
            (tmp_path / name).write_text(content)
    with pytest.raises(MapError) as err:
        load_map(tmp_path / target)
    message = str(err.value)
    assert target in message
    assert phrase in message


def test_resolution_keyword_is_for_plain_images_only(tmp_path: Path) -> None:
    save_ros_map(builtin_map("A"), tmp_path / "a.yaml")
    with pytest.raises(MapError, match=r"a\.yaml: resolution= is for plain images"):
        load_map(tmp_path / "a.yaml", resolution=0.1)


def test_start_far_from_walls_in_a_narrow_map_is_reported(tmp_path: Path) -> None:
    Image.fromarray(np.pad(np.full((1, 20), 255, np.uint8), 1)).save(tmp_path / "slit.png")
    with pytest.raises(MapError, match=r"slit\.png: start .* within 0\.1 m"):
        load_map(tmp_path / "slit.png")
    assert math.isclose(load_map(tmp_path / "slit.png", resolution=0.2).resolution, 0.2)
