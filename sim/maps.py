"""Maps of the simulated world: occupancy grids, the built-in environments, loading and saving.

Conventions (others rely on them; see docs/maps.md):

* A map is a ``GridMap``: ``occupied[r, c]`` is True for an obstacle. Cell ``(r, c)`` covers
  x in ``[c*res, (c+1)*res)`` and y in ``[r*res, (r+1)*res)`` metres, so row 0 is the bottom
  (y = 0). Everything outside the grid counts as obstacle.
* ``start`` is the centre (x, y) in metres of the region where the robots spawn.
* Explorable cells are the free cells 4-connected to the start cell (paper eq. 9: obstacle cells
  and unreachable pockets do not count).
* Clearance is the distance from a cell's centre to the nearest obstacle cell's centre.

Environments A (open), B (rooms and corridors) and C (lava tube) are built in code, so they are
the same everywhere; ``generate_cave`` makes seeded families of caves; ``load_map`` reads a ROS
``map_server`` YAML + PGM/PNG or a plain PNG. Only the load/save functions touch files.
"""

from __future__ import annotations

import functools
import io
import json
import logging
import math
import re
import struct
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from swarmrt.sim.cave import carve_cave

if TYPE_CHECKING:  # PIL and PyYAML load only with a map file: a robot process never needs them
    from PIL import Image

__all__ = [
    "BUILTIN_NAMES",
    "DEFAULT_RESOLUTION",
    "MAX_MAP_CELLS",
    "MAX_PICTURE_PIXELS",
    "GridMap",
    "MapError",
    "builtin_map",
    "check_env",
    "check_map_size",
    "generate_cave",
    "load_map",
    "resolve_env",
    "save_png",
    "save_ros_map",
    "write_builtin_pngs",
]

#: Metres per cell of the built-in maps and of plain images loaded without ``resolution=``.
DEFAULT_RESOLUTION = 0.05
#: Names accepted by ``builtin_map`` (case-insensitive).
BUILTIN_NAMES = ("A", "B", "C")
#: Every cell whose centre lies within this distance (m) of ``start`` must be free.
START_CLEAR_RADIUS = 0.1
#: Seed of the generated cave that is Environment C.
C_SEED = 39
#: Colours of ``save_png``; the start mark is light enough (RGB mean > 50 %) to load as free.
FREE_RGB, UNEXPLORED_RGB, OBSTACLE_RGB, START_RGB = (255,) * 3, (200,) * 3, (0,) * 3, (255, 64, 255)
#: ROS map_server defaults (the values ``map_saver`` writes).
ROS_OCCUPIED_THRESH, ROS_FREE_THRESH = 0.65, 0.196
#: The keys of a ROS map YAML that ``load_map`` reads (``start`` and ``name`` are swarmrt's).
ROS_KEYS = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode",
            "start", "name")
#: yaml-cpp (map_server's parser) reads these as booleans; PyYAML leaves them strings.
YAML_CPP_FLAGS = {"y": True, "Y": True, "n": False, "N": False}

MAX_MAP_CELLS = 4_000_000
"""Most cells a map may have (2000 x 2000: 100 m x 100 m at 0.05 m per cell), checked when a
map is loaded (before its image is decoded), generated or built.

Measured: one episode costs about 200 bytes per map cell (blocked_field's fine grid, 16 B kept
and ~50 B while built; the clearance, 8 B, and its distance transform, ~35 B while built; the
explored cells, 1 B per world; the images read and written), so a map of this size takes about
1 GB and half a minute before its first step; each further world of a batch adds 1 B a cell
(its explored cells). Environment C has 32 000 cells."""
MAX_PICTURE_PIXELS = 1024 * 1024 * 1024 // 4 // 3
"""Most pixels of a picture ``save_png`` writes (89 478 485, about 270 MB of RGB): Pillow's
``Image.MAX_IMAGE_PIXELS``, above which it warns of a decompression bomb when reading one."""

_log = logging.getLogger(__name__)


class MapError(ValueError):
    """A map that cannot be built or loaded; the message names the map or file and the fault."""


def check_map_size(rows: int, cols: int) -> None:
    """Refuse a map of more than ``MAX_MAP_CELLS`` cells.

    Raises:
        MapError: naming the size and the limit (without the map's name; the caller adds it).
    """
    if rows * cols > MAX_MAP_CELLS:
        raise MapError(f"{rows} x {cols} = {rows * cols:,} cells is more than a map may have "
                       f"(MAX_MAP_CELLS = {MAX_MAP_CELLS:,}; a run needs about 200 bytes a "
                       "cell)")


# ---------------------------------------------------------------------------------------------
# The grid


@dataclass(frozen=True, eq=False, repr=False)
class GridMap:
    """An occupancy grid with a start region; immutable (its array is read-only).

    Attributes:
        name: Human-readable name ("A", "cave:3"; a file's stem from ``load_map``, the
            path as given from ``resolve_env``).
        occupied: Bool array (rows, cols); True = obstacle; row 0 is y = 0.
        resolution: Metres per cell.
        start: Centre (x, y) in metres of the spawn region. ``None`` picks the free cell with the
            largest clearance (first in row-major order on ties); after construction it is always
            a tuple of floats.

    Raises:
        MapError: if the array is not a non-empty 2-D bool array, the resolution is not positive,
            no cell is free, or the start is outside the grid or within ``START_CLEAR_RADIUS``
            of an obstacle.
    """

    name: str
    occupied: np.ndarray
    resolution: float = DEFAULT_RESOLUTION
    start: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        try:
            occupied, resolution, start = _validated(self.occupied, self.resolution, self.start)
        except MapError as err:
            raise MapError(f"map {self.name!r}: {err}") from None
        object.__setattr__(self, "occupied", occupied)
        object.__setattr__(self, "resolution", resolution)
        object.__setattr__(self, "start", start)

    @property
    def rows(self) -> int:
        """Cells along y."""
        return self.occupied.shape[0]

    @property
    def cols(self) -> int:
        """Cells along x."""
        return self.occupied.shape[1]

    @property
    def width_m(self) -> float:
        """Extent along x in metres."""
        return self.cols * self.resolution

    @property
    def height_m(self) -> float:
        """Extent along y in metres."""
        return self.rows * self.resolution

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """The (row, col) of the cell holding point (x, y) m; not clipped to the grid."""
        return math.floor(y / self.resolution), math.floor(x / self.resolution)

    def occupied_at(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Whether each point (x, y) in metres is in an obstacle cell or outside the grid."""
        r = np.floor(np.asarray(y, dtype=float) / self.resolution).astype(np.int64)
        c = np.floor(np.asarray(x, dtype=float) / self.resolution).astype(np.int64)
        outside = (r < 0) | (r >= self.rows) | (c < 0) | (c >= self.cols)
        inside = self.occupied[np.clip(r, 0, self.rows - 1), np.clip(c, 0, self.cols - 1)]
        return inside | outside

    @functools.cached_property
    def explorable(self) -> np.ndarray:
        """Free cells 4-connected to the start cell (paper eq. 9), bool (rows, cols), read-only."""
        return _read_only(_reachable(~self.occupied, self.cell_of(*self.start)))

    @functools.cached_property
    def n_explorable(self) -> int:
        """Number of explorable cells: N_total of the exploration rate (paper eq. 9)."""
        return int(self.explorable.sum())

    @functools.cached_property
    def clearance(self) -> np.ndarray:
        """Distance (m) from each cell centre to the nearest obstacle cell centre; 0 on obstacles.

        Outside the grid counts as obstacle. Float array (rows, cols), read-only.
        """
        return _read_only(_distance_cells(self.occupied) * self.resolution)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GridMap):
            return NotImplemented
        return (
            self.name == other.name
            and self.resolution == other.resolution
            and self.start == other.start
            and self.occupied.shape == other.occupied.shape
            and bool(np.array_equal(self.occupied, other.occupied))
        )

    def __hash__(self) -> int:
        return hash((self.name, self.occupied.shape, self.resolution, self.start))

    def __repr__(self) -> str:
        return (
            f"GridMap(name={self.name!r}, {self.rows}x{self.cols} cells of {self.resolution} m, "
            f"start={self.start})"
        )


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


def _validated(
    occupied: object, resolution: object, start: object
) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Check the three fields; return a read-only copy of the grid and the normalised values.

    Raises:
        MapError: naming what is wrong (without the map's name; the caller adds it).
    """
    if not isinstance(occupied, np.ndarray) or occupied.dtype != np.bool_:
        kind = getattr(occupied, "dtype", type(occupied).__name__)
        raise MapError(f"occupied must be a numpy bool array, got {kind}")
    if occupied.ndim != 2 or occupied.size == 0:
        raise MapError(f"occupied must be a non-empty 2-D array, got shape {occupied.shape}")
    check_map_size(*occupied.shape)
    if isinstance(resolution, bool) or not isinstance(resolution, int | float | np.number):
        raise MapError(f"resolution must be a number of metres per cell, got {resolution!r}")
    res = float(resolution)
    if not (math.isfinite(res) and res > 0):
        raise MapError(f"resolution must be > 0 metres per cell, got {resolution!r}")
    if occupied.all():
        raise MapError(f"no free cell: all {occupied.size} cells are obstacles")
    grid = _read_only(occupied.copy())
    spot = _best_start(grid, res) if start is None else _as_point(start)
    _check_start(grid, res, spot)
    return grid, res, spot


def _as_point(start: object) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in start)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise MapError(f"start must be a pair (x, y) of metres, got {start!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise MapError(f"start must be finite, got {start!r}")
    return x, y


def _best_start(occupied: np.ndarray, resolution: float) -> tuple[float, float]:
    """Centre of the free cell farthest from any obstacle (first in row-major order on ties)."""
    r, c = np.unravel_index(int(np.argmax(_distance_cells(occupied))), occupied.shape)
    return (float(c) + 0.5) * resolution, (float(r) + 0.5) * resolution


def _check_start(occupied: np.ndarray, resolution: float, start: tuple[float, float]) -> None:
    """Require every cell within ``START_CLEAR_RADIUS`` of the start to be inside and free."""
    rows, cols = occupied.shape
    x, y = start
    width, height = cols * resolution, rows * resolution
    if not (0.0 <= x < width and 0.0 <= y < height):
        raise MapError(
            f"start {start} is outside the map (x in [0, {width:g}), y in [0, {height:g}) m)")
    # A y just below the height can still round to y / resolution = rows: that is the last row.
    row = min(math.floor(y / resolution), rows - 1)
    col = min(math.floor(x / resolution), cols - 1)
    if occupied[row, col]:
        raise MapError(f"start {start} is inside an obstacle (cell row {row}, col {col})")
    reach = math.ceil(START_CLEAR_RADIUS / resolution) + 1
    rr, cc = np.mgrid[row - reach : row + reach + 1, col - reach : col + reach + 1]
    near = np.hypot((cc + 0.5) * resolution - x, (rr + 0.5) * resolution - y)
    near = near <= START_CLEAR_RADIUS + 1e-9
    if not ((rr[near] >= 0) & (rr[near] < rows) & (cc[near] >= 0) & (cc[near] < cols)).all():
        raise MapError(f"start {start} is within {START_CLEAR_RADIUS} m of the map edge")
    if occupied[rr[near], cc[near]].any():
        raise MapError(
            f"start {start} is within {START_CLEAR_RADIUS} m of an obstacle: "
            "move it into open space")


def _reachable(free: np.ndarray, seed: tuple[int, int]) -> np.ndarray:
    """Cells of ``free`` 4-connected to ``seed`` (breadth-first, one frontier per numpy op)."""
    rows, cols = free.shape
    padded = np.zeros((rows + 2, cols + 2), dtype=bool)
    padded[1:-1, 1:-1] = free
    flat = padded.ravel()
    seen = np.zeros_like(flat)
    stride = cols + 2
    first = (seed[0] + 1) * stride + seed[1] + 1
    seen[first] = flat[first]
    frontier = np.array([first]) if flat[first] else np.array([], dtype=np.int64)
    moves = np.array([1, -1, stride, -stride])
    while frontier.size:
        nxt = (frontier[:, None] + moves).ravel()
        nxt = np.unique(nxt[flat[nxt] & ~seen[nxt]])
        seen[nxt] = True
        frontier = nxt
    return seen.reshape(rows + 2, cols + 2)[1:-1, 1:-1].copy()


def _distance_cells(occupied: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance, in cells, from each cell to the nearest obstacle cell.

    Outside the grid counts as obstacle. scipy's exact transform is linear in the cells (the
    pass we had before cost one array operation per cell of the largest clearance: minutes
    for a 2000 x 2000 open map), and gives the same values bit for bit on every map here."""
    from scipy.ndimage import distance_transform_edt

    return distance_transform_edt(~np.pad(occupied, 1, constant_values=True))[1:-1, 1:-1]


# ---------------------------------------------------------------------------------------------
# Built-in environments


class _Sketch:
    """A walled rectangle of free space to draw boxes and discs on, in metres."""

    def __init__(self, width: float, height: float, wall: float = 0.1,
                 resolution: float = DEFAULT_RESOLUTION) -> None:
        self.res = resolution
        self.occ = np.zeros((round(height / resolution), round(width / resolution)), dtype=bool)
        self.box(0, 0, width, wall)
        self.box(0, height - wall, width, height)
        self.box(0, 0, wall, height)
        self.box(width - wall, 0, width, height)

    def box(self, x0: float, y0: float, x1: float, y1: float, solid: bool = True) -> None:
        """Fill (or, with ``solid=False``, clear) the cells of [x0, x1) x [y0, y1)."""
        res = self.res
        self.occ[round(y0 / res) : round(y1 / res), round(x0 / res) : round(x1 / res)] = solid

    def disc(self, x: float, y: float, radius: float) -> None:
        """Fill the cells whose centres lie within ``radius`` of (x, y)."""
        rows, cols = np.indices(self.occ.shape)
        inside = np.hypot((cols + 0.5) * self.res - x, (rows + 0.5) * self.res - y) <= radius
        self.occ |= inside


def _environment_a() -> GridMap:
    """Environment A: a 6 m x 6 m open area with eight scattered rocks and boxes."""
    s = _Sketch(6.0, 6.0)
    for x, y, radius in [(2.6, 4.4, 0.35), (4.7, 3.4, 0.25), (4.9, 5.0, 0.2),
                         (1.6, 5.0, 0.18), (5.1, 1.9, 0.15)]:
        s.disc(x, y, radius)
    for box in [(3.6, 1.1, 4.2, 1.6), (2.0, 1.8, 2.3, 2.7), (3.3, 2.9, 3.7, 3.3)]:
        s.box(*box)
    return GridMap("A", s.occ, DEFAULT_RESOLUTION, (1.0, 3.0))


def _environment_b() -> GridMap:
    """Environment B: 8 m x 6 m; a lobby, a corridor, six rooms with 0.45–0.5 m doors, clutter.

    The lobby (west) opens onto an east-west corridor; three rooms lie north of it and three
    south. Room N3 is reachable only through N2 (a dead-end suite), N1 also has a door to the
    lobby, and S1 has a half wall making an alcove.
    """
    s = _Sketch(8.0, 6.0)
    s.box(1.5, 0.0, 1.6, 2.5)  # lobby | rooms, south part
    s.box(1.5, 3.5, 1.6, 6.0)  # lobby | rooms, north part
    s.box(1.5, 2.4, 8.0, 2.5)  # corridor, south wall
    s.box(1.5, 3.5, 8.0, 3.6)  # corridor, north wall
    for x in (3.7, 5.9):
        s.box(x, 3.6, x + 0.1, 6.0)  # between north rooms
    for x in (4.0, 6.2):
        s.box(x, 0.0, x + 0.1, 2.4)  # between south rooms
    s.box(2.6, 0.1, 2.7, 1.4)  # half wall in S1
    doors = [
        (1.5, 4.6, 1.6, 5.1), (2.4, 3.5, 2.9, 3.6), (4.9, 3.5, 5.4, 3.6),  # lobby-N1, N1, N2
        (3.7, 4.8, 3.8, 5.25), (5.9, 5.0, 6.0, 5.5),  # N1-N2, N2-N3
        (3.2, 2.4, 3.7, 2.5), (4.5, 2.4, 5.0, 2.5), (7.0, 2.4, 7.5, 2.5),  # S1, S2, S3
    ]
    for door in doors:
        s.box(*door, solid=False)
    clutter = [
        (0.5, 1.0, 0.8, 1.3), (0.9, 4.5, 1.2, 4.75), (2.0, 4.3, 2.4, 4.6), (4.3, 4.1, 4.6, 4.4),
        (5.0, 5.3, 5.4, 5.5), (7.3, 5.2, 7.6, 5.5), (1.9, 0.5, 2.2, 0.8), (4.5, 0.6, 5.0, 0.9),
        (6.7, 0.5, 7.0, 1.0), (6.5, 2.5, 6.8, 2.75),
    ]
    for box in clutter:
        s.box(*box)
    for x, y, radius in [(0.6, 5.3, 0.15), (3.2, 5.4, 0.15), (6.9, 4.5, 0.2), (3.3, 1.2, 0.18),
                         (5.6, 1.7, 0.15), (7.4, 1.6, 0.12)]:
        s.disc(x, y, radius)
    return GridMap("B", s.occ, DEFAULT_RESOLUTION, (0.8, 3.0))


def _environment_c() -> GridMap:
    """Environment C: a 10 m x 8 m lava tube, ``generate_cave(C_SEED)``."""
    return replace(generate_cave(C_SEED), name="C")


_BUILDERS: dict[str, Callable[[], GridMap]] = {
    "A": _environment_a, "B": _environment_b, "C": _environment_c,
}


def builtin_map(name: str) -> GridMap:
    """One of the paper's environments, built deterministically at 0.05 m per cell.

    Args:
        name: "A" (open, few obstacles), "B" (rooms, corridors, clutter) or "C" (lava tube);
            case-insensitive.

    Raises:
        MapError: for any other name.
    """
    builder = _BUILDERS.get(str(name).strip().upper())
    if builder is None:
        raise MapError(f"unknown built-in map {name!r}: valid names are {', '.join(BUILTIN_NAMES)}")
    return builder()


def generate_cave(
    seed: int, width_m: float = 10.0, height_m: float = 8.0,
    resolution: float = DEFAULT_RESOLUTION,
) -> GridMap:
    """A seeded lava tube: a winding main tube with branches, chambers, dead ends and pinches.

    Passages are at least 0.28 m wide (0.25 m after rasterising), the start chamber is clear for
    0.6 m around ``start``, and rock unreachable from the start stays rock. Same seed, same map.

    Args:
        seed: Non-negative integer; the map's name is ``f"cave:{seed}"``.
        width_m: Extent along x (m), at least 3.
        height_m: Extent along y (m), at least 3.
        resolution: Metres per cell, in (0, 0.1].

    Raises:
        MapError: for a bad seed or size.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise MapError(f"cave seed must be a non-negative integer, got {seed!r}")
    if not (3.0 <= width_m < math.inf and 3.0 <= height_m < math.inf):
        raise MapError(f"cave:{seed}: size must be finite and at least 3 m x 3 m, got "
                       f"{width_m} x {height_m}")
    if not 0.0 < resolution <= 0.1:
        raise MapError(f"cave:{seed}: resolution must be in (0, 0.1] m, got {resolution}")
    rows, cols = round(height_m / resolution), round(width_m / resolution)
    try:
        check_map_size(rows, cols)
    except MapError as err:
        raise MapError(f"cave:{seed}: {err}") from None
    free, start = carve_cave(np.random.default_rng(int(seed)), rows, cols, resolution)
    probe = GridMap(f"cave:{seed}", ~free, resolution, start)
    return GridMap(probe.name, ~probe.explorable, resolution, start)


def names_map_file(spec: str) -> bool:
    """Whether an environment value names a map file, not a map the code makes (``A``, ``B``,
    ``C``, ``cave:SEED``): the one grammar :func:`resolve_env` reads."""
    text = str(spec).strip()
    return not (text.upper() in BUILTIN_NAMES or text.lower().startswith("cave:"))


def check_env(spec: str) -> None:
    """Refuse a config or command-line value that names no map, without making the map: a
    ``cave:`` whose seed is no integer, or a word that is no built-in name, has no file
    extension and is no file. What is wrong with a map file itself is :func:`load_map`'s.

    Raises:
        MapError: naming the value and what would be valid.
    """
    text = str(spec).strip()
    if text.upper() in BUILTIN_NAMES:
        return
    if text.lower().startswith("cave:"):
        _cave_seed(spec)
    elif not Path(text).suffix and not Path(text).exists():
        raise MapError(f"unknown environment {spec!r}: use one of {', '.join(BUILTIN_NAMES)}, "
                       "cave:SEED, or a map file (.yaml ROS map_server map, .png, .pgm)")


def _cave_seed(spec: str) -> int:
    """The SEED of a ``cave:SEED`` value."""
    seed = str(spec).strip()[5:].strip()
    if not (seed.isascii() and seed.isdigit()):  # "²".isdigit() but int("²") fails
        raise MapError(f"bad environment {spec!r}: expected cave:SEED with SEED an integer >= 0")
    return int(seed)


def resolve_env(spec: str) -> GridMap:
    """The map named by a config or command-line value.

    A map file's map is named by the value as given (its path), not by the file's stem or
    its YAML's ``name``: ``out/maps/C.png`` is another map than Environment ``C``, and
    result.json, the progress line and the lab's tables name it as the config does.

    Args:
        spec: "A", "B" or "C" (built-ins, case-insensitive); "cave:SEED" (``generate_cave``);
            anything else is a path for ``load_map``.

    Raises:
        MapError: for a bad seed or a file that cannot be loaded.
    """
    text = str(spec).strip()
    if text.upper() in BUILTIN_NAMES:
        return builtin_map(text)
    if text.lower().startswith("cave:"):
        return generate_cave(_cave_seed(spec))
    check_env(spec)  # a word that names no map is no file to load
    return replace(load_map(text), name=text)


# ---------------------------------------------------------------------------------------------
# Loading


def load_map(path: str | Path, resolution: float | None = None) -> GridMap:
    """Load a map file, by extension.

    ``.yaml``/``.yml``: ROS ``map_server`` format (PGM or PNG image beside it; optional extra
    key ``start: [x, y]`` in the map frame, i.e. the frame of ``origin``). ``.png``/``.pgm``: a
    plain image, dark (< 50 % grey) = obstacle, top row = largest y. Without a start, the free
    cell with the largest clearance is used.

    Args:
        path: The file.
        resolution: Metres per pixel for plain images (default 0.05); a YAML sets its own.

    Raises:
        MapError: naming the file and what is wrong with it, an image of more than
            ``MAX_MAP_CELLS`` pixels among them (refused before it is decoded).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".yaml", ".yml", ".png", ".pgm"):
        raise MapError(
            f"{path}: unknown map format {suffix or '(no extension)'!r}; "
            "use .yaml/.yml (ROS map_server) or .png/.pgm (plain image)")
    if not path.is_file():
        raise MapError(f"{path}: map file not found")
    if suffix in (".yaml", ".yml"):
        if resolution is not None:
            raise MapError(f"{path}: resolution= is for plain images; a ROS YAML sets its own")
        return _load_ros(path)
    res = DEFAULT_RESOLUTION if resolution is None else resolution
    levels, maxval = _read_levels(path, path)
    return _grid_from(path, path.stem, np.flipud(2 * levels < maxval), res, None)


def _grid_from(
    path: Path, name: str, occupied: np.ndarray, resolution: object, start: object
) -> GridMap:
    """Build a GridMap, reporting a failed check against the file it came from."""
    try:
        _validated(occupied, resolution, start)
    except MapError as err:
        raise MapError(f"{path}: {err}") from None
    return GridMap(name, occupied, float(resolution), start)  # type: ignore[arg-type]


def _load_ros(path: Path) -> GridMap:
    """Read a ROS map_server YAML and its image; unknown cells become obstacles."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise MapError(f"{path}: not a text YAML file") from None
    keys = parse_ros_yaml(text, path)
    _warn_unknown_keys(keys, path)
    get = _Keys(keys, path)
    image = get.text("image")
    resolution = get.number("resolution")
    if resolution <= 0:
        raise MapError(f"{path}: resolution must be > 0 metres per pixel, got {resolution}")
    origin = get.numbers("origin", 3, default=(0.0, 0.0, 0.0))
    negate = get.flag("negate", default=False)
    occupied_thresh = get.number("occupied_thresh", default=ROS_OCCUPIED_THRESH)
    free_thresh = get.number("free_thresh", default=ROS_FREE_THRESH)
    if not 0.0 <= free_thresh <= occupied_thresh <= 1.0:
        raise MapError(
            f"{path}: need 0 <= free_thresh <= occupied_thresh <= 1, "
            f"got free_thresh {free_thresh}, occupied_thresh {occupied_thresh}")
    mode = get.text("mode", default="trinary").lower()
    if mode not in ("trinary", "scale", "raw"):
        raise MapError(f"{path}: mode must be trinary, scale or raw, got {mode!r}")
    levels, maxval = _read_levels(path.parent / image, path)
    free = _ros_free(levels, maxval, negate, free_thresh, mode)
    start = get.numbers("start", 2, default=None)
    local = None if start is None else _to_grid_frame(start, origin)
    return _grid_from(path, get.text("name", default=path.stem), np.flipud(~free),
                      resolution, local)


def _ros_free(levels: np.ndarray, maxval: int, negate: bool, free_thresh: float,
              mode: str) -> np.ndarray:
    """Free pixels as map_server reads them: occupancy p = (max - v)/max (v/max if negated).

    trinary and scale: free iff p < free_thresh. raw: the 0–255 value is an occupancy in percent
    (over 100 = unknown); free iff value/100 < free_thresh. Occupied and unknown are obstacles.
    """
    if mode == "raw":
        value = levels.astype(np.int64) * 255 // maxval
        value = 255 - value if negate else value
        return (value <= 100) & (value / 100.0 < free_thresh)
    p = levels / maxval if negate else (maxval - levels) / maxval
    return p < free_thresh


def _to_grid_frame(point: tuple[float, ...], origin: tuple[float, ...]) -> tuple[float, float]:
    """Map-frame point to grid metres: subtract ``origin`` and undo its yaw."""
    dx, dy = point[0] - origin[0], point[1] - origin[1]
    yaw = origin[2]
    if yaw == 0.0:
        return dx, dy
    cos, sin = math.cos(yaw), math.sin(yaw)
    return cos * dx + sin * dy, -sin * dx + cos * dy


def _warn_unknown_keys(keys: dict[str, object], path: Path) -> None:
    """Log one warning naming the keys ``load_map`` does not read (map_server ignores them)."""
    unknown = [key for key in keys if key not in ROS_KEYS]
    if unknown:
        _log.warning("%s: ignoring unknown key%s %s (a ROS map YAML has %s)", path,
                     "s" if len(unknown) > 1 else "", ", ".join(map(repr, unknown)),
                     ", ".join(ROS_KEYS))


_DECIMAL = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def _yaml_number(value: object) -> float | None:
    """A YAML value as map_server (yaml-cpp) reads a number, or None if it is none.

    An int or float, or a string that is a decimal number: YAML 1.1, and so PyYAML, reads
    ``5e-2`` (no dot) as a string, yaml-cpp as 0.05. Only finite values count."""
    if isinstance(value, str) and _DECIMAL.fullmatch(value.strip()):
        value = float(value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        number = float(value)
    except OverflowError:  # an int of hundreds of digits
        return None
    return number if math.isfinite(number) else None


class _Keys:
    """Typed access to the parsed YAML keys, with errors naming the file."""

    _MISSING = object()

    def __init__(self, keys: dict[str, object], path: Path) -> None:
        self.keys, self.path = keys, path

    def _raw(self, key: str, default: object) -> object:
        value = self.keys.get(key)
        if value is None:
            if default is self._MISSING:
                raise MapError(f"{self.path}: missing key {key!r} (a ROS map YAML needs "
                               "'image: <file>' and 'resolution: <metres per pixel>')")
            return default
        return value

    def text(self, key: str, default: object = _MISSING) -> str:
        value = self._raw(key, default)
        if not isinstance(value, str) or not value:
            raise MapError(f"{self.path}: {key} must be a non-empty string, got {value!r}")
        return value

    def number(self, key: str, default: object = _MISSING) -> float:
        value = self._raw(key, default)
        number = _yaml_number(value)
        if number is None:
            raise MapError(f"{self.path}: {key} must be a number, got {value!r}")
        return number

    def flag(self, key: str, default: object = _MISSING) -> bool:
        """0 or 1, or a boolean as yaml-cpp reads one (true/false, yes/no, on/off, y/n)."""
        value = self._raw(key, default)
        if isinstance(value, str) and value in YAML_CPP_FLAGS:
            return YAML_CPP_FLAGS[value]
        if isinstance(value, bool):
            return value
        number = _yaml_number(value)
        if number not in (0.0, 1.0):
            raise MapError(f"{self.path}: {key} must be 0 or 1 (or true/false), got {value!r}")
        return number == 1.0

    def numbers(self, key: str, n: int, default: object = _MISSING) -> tuple[float, ...] | None:
        value = self._raw(key, default)
        if value is default:
            return value  # type: ignore[return-value]
        numbers = [_yaml_number(v) for v in value] if isinstance(value, list) else []
        if len(numbers) != n or None in numbers:
            example = ", ".join(["0.0"] * n)
            raise MapError(f"{self.path}: {key} must be a list of {n} numbers like "
                           f"[{example}], got {value!r}")
        return tuple(numbers)  # type: ignore[arg-type]


@functools.cache
def _unique_key_loader() -> type:
    """YAML's safe loader, refusing a key given twice (plain YAML keeps the last silently)."""
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        pass

    def unique_mapping(loader: UniqueKeyLoader, node: yaml.MappingNode) -> dict:
        keys = [loader.construct_object(k) for k, _ in node.value]
        for i, key in enumerate(keys):
            if key in keys[:i]:
                raise MapError(f"line {node.value[i][0].start_mark.line + 1}: key {key!r} "
                               "appears twice")
        return loader.construct_mapping(node)

    UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG,
                                    unique_mapping)
    return UniqueKeyLoader


def parse_ros_yaml(text: str, path: Path) -> dict[str, object]:
    """The keys of a ROS map YAML (PyYAML's safe loader; a key may appear once)."""
    import yaml

    try:
        data = yaml.load(text, Loader=_unique_key_loader())
    except MapError as err:
        raise MapError(f"{path}: {err}") from None
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark
        where = f"line {mark.line + 1}: " if mark is not None else ""
        raise MapError(f"{path}: not valid YAML: {where}{err.problem}") from None
    except yaml.YAMLError as err:
        raise MapError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise MapError(f"{path}: a ROS map YAML is a mapping of 'key: value' lines, got "
                       f"{type(data).__name__}")
    return {str(k): v for k, v in data.items()}


def _read_levels(image: Path, source: Path) -> tuple[np.ndarray, int]:
    """Grey levels (rows, cols; row 0 = top) of an image file and their maximum value.

    Pillow reads every format (PGM P2/P5 of 8 or 16 bits scaled to their full range, PNG, ...).
    Colour pixels take the mean of their RGB channels (as map_server does); alpha is ignored.
    """
    where = str(source) if image == source else f"{source}: image {image}"
    try:
        data = image.read_bytes()
    except FileNotFoundError:
        raise MapError(f"{where}: image file not found") from None
    except OSError as err:
        raise MapError(f"{where}: cannot read image ({err.strerror})") from None
    from PIL import Image, UnidentifiedImageError

    try:
        with _open_image(data, where) as img:
            img.load()
            return _pil_levels(img, where)
    except MapError:  # a ValueError, already naming the file
        raise
    except Image.DecompressionBombError:
        raise MapError(f"{where}: image of more than {2 * Image.MAX_IMAGE_PIXELS:,} pixels "
                       "(Pillow refuses it as a decompression bomb); a map has at most "
                       f"MAX_MAP_CELLS = {MAX_MAP_CELLS:,} cells") from None
    except UnidentifiedImageError:
        raise MapError(f"{where}: not a readable image (not PNG, PGM or another format "
                       "Pillow knows)") from None
    except (OSError, SyntaxError, ValueError, EOFError, struct.error) as err:
        raise MapError(f"{where}: not a readable image ({err})") from None


def _open_image(data: bytes, where: str) -> Image.Image:
    """Pillow's lazy open (the header only) of an image file's bytes; refuses an image of
    more than ``MAX_MAP_CELLS`` pixels before it is decoded. Pillow's warning about pictures of
    1 to 2 times its ``MAX_IMAGE_PIXELS`` is not shown: those are refused here."""
    from PIL import Image

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        img = Image.open(io.BytesIO(data))
    width, height = img.size
    try:
        check_map_size(height, width)
    except MapError as err:
        img.close()
        raise MapError(f"{where}: {err}") from None
    return img


def _pil_levels(img: Image.Image, where: str) -> tuple[np.ndarray, int]:
    if img.mode.startswith("I"):
        return np.asarray(img).astype(np.int64), 65535
    if img.mode in ("L", "LA", "1"):
        return np.asarray(img.convert("L")).astype(np.int64), 255
    if img.mode in ("RGB", "RGBA", "P", "PA", "CMYK", "YCbCr", "LAB", "HSV", "RGBX"):
        return np.asarray(img.convert("RGB")).astype(np.int64).sum(axis=2) // 3, 255
    raise MapError(f"{where}: unsupported image mode {img.mode!r}; use 8- or 16-bit grey or RGB")


# ---------------------------------------------------------------------------------------------
# Saving


def save_ros_map(grid: GridMap, yaml_path: str | Path) -> None:
    """Write ``grid`` as a ROS map_server YAML and a binary PGM (same stem) beside it.

    Obstacles are 0 and free cells 254, the origin is (0, 0, 0); the extra keys ``start`` and
    ``name`` make ``load_map`` return a map equal to ``grid``.

    Raises:
        MapError: if ``yaml_path`` does not end in .yaml or .yml.
    """
    yaml_path = Path(yaml_path)
    if yaml_path.suffix.lower() not in (".yaml", ".yml"):
        raise MapError(f"{yaml_path}: a ROS map file must end in .yaml or .yml")
    image = yaml_path.with_suffix(".pgm")
    pixels = np.where(np.flipud(grid.occupied), 0, 254).astype(np.uint8)
    header = f"P5\n# swarmrt map\n{grid.cols} {grid.rows}\n255\n".encode("ascii")
    image.write_bytes(header + pixels.tobytes())
    x, y = grid.start  # type: ignore[misc]
    yaml_path.write_text(
        "# ROS map_server map written by swarmrt; 'start' and 'name' are swarmrt extensions.\n"
        f"image: {json.dumps(image.name)}\n"
        "mode: trinary\n"
        f"resolution: {grid.resolution!r}\n"
        "origin: [0.0, 0.0, 0.0]\n"
        "negate: 0\n"
        f"occupied_thresh: {ROS_OCCUPIED_THRESH}\n"
        f"free_thresh: {ROS_FREE_THRESH}\n"
        f"start: [{x!r}, {y!r}]\n"
        f"name: {json.dumps(grid.name)}\n",
        encoding="utf-8",
    )


def save_png(
    grid: GridMap, path: str | Path, explored: np.ndarray | None = None, scale: int = 1
) -> None:
    """Write a picture of ``grid``: obstacles black, free white, start in magenta, y up.

    With ``scale=1`` each pixel is one cell and the picture loads back (``load_map``) as the
    same obstacles.

    Args:
        grid: The map.
        path: Output file (written as PNG).
        explored: Optional bool (rows, cols); free cells not in it are drawn light grey.
        scale: Pixels per cell side.

    Raises:
        MapError: if ``explored`` has the wrong shape, ``scale`` < 1 or the picture would have
            more than ``MAX_PICTURE_PIXELS`` pixels.
    """
    _check_picture(grid, path, scale)
    rgb = np.empty((grid.rows, grid.cols, 3), dtype=np.uint8)
    rgb[:] = FREE_RGB
    if explored is not None:
        explored = np.asarray(explored, dtype=bool)
        if explored.shape != grid.occupied.shape:
            raise MapError(f"{path}: explored has shape {explored.shape}, map {grid.name!r} "
                           f"is {grid.occupied.shape}")
        rgb[~explored] = UNEXPLORED_RGB
    rgb[grid.occupied] = OBSTACLE_RGB
    rows, cols = np.indices(grid.occupied.shape)
    x, y = grid.start  # type: ignore[misc]
    mark = np.hypot((cols + 0.5) * grid.resolution - x, (rows + 0.5) * grid.resolution - y)
    rgb[(mark <= max(START_CLEAR_RADIUS, 1.5 * grid.resolution)) & ~grid.occupied] = START_RGB
    from PIL import Image

    img = Image.fromarray(np.ascontiguousarray(np.flipud(rgb)), "RGB")
    if scale > 1:
        img = img.resize((grid.cols * scale, grid.rows * scale), Image.Resampling.NEAREST)
    img.save(Path(path), format="PNG")


def _check_picture(grid: GridMap, path: str | Path, scale: int) -> None:
    """Refuse a scale below 1, or one that makes a picture of more than MAX_PICTURE_PIXELS."""
    if scale < 1:
        raise MapError(f"{path}: scale must be >= 1 pixel per cell, got {scale}")
    pixels = grid.rows * grid.cols * scale * scale
    if pixels > MAX_PICTURE_PIXELS:
        largest = math.isqrt(MAX_PICTURE_PIXELS // (grid.rows * grid.cols))
        raise MapError(
            f"{path}: scale {scale} makes a picture of {grid.cols * scale} x {grid.rows * scale}"
            f" = {pixels:,} pixels, more than {MAX_PICTURE_PIXELS:,} (Pillow's decompression-"
            f"bomb limit for reading it back); use a scale of at most {largest} for map "
            f"{grid.name!r}")


def write_builtin_pngs(out_dir: str | Path, scale: int = 1) -> list[Path]:
    """Write A, B, C and the sample caves cave:1..3 as ``<name>.png`` (":" becomes "-").

    Args:
        out_dir: Folder, created if missing.
        scale: Pixels per cell side; with 1 the pictures load back as maps.

    Returns:
        The files written, in the order A, B, C, cave-1, cave-2, cave-3.

    Raises:
        MapError: for a scale ``save_png`` refuses for any of them, before writing one.
    """
    out = Path(out_dir)
    pictures = [(resolve_env(spec), out / f"{spec.replace(':', '-')}.png")
                for spec in (*BUILTIN_NAMES, "cave:1", "cave:2", "cave:3")]
    for grid, target in sorted(pictures, key=lambda picture: -picture[0].occupied.size):
        _check_picture(grid, target, scale)  # the largest first: its bound is the one to use
    out.mkdir(parents=True, exist_ok=True)
    for grid, target in pictures:
        save_png(grid, target, scale=scale)
    return [target for _, target in pictures]
