"""Seeded lava-tube generator: the carving behind ``swarmrt.sim.maps.generate_cave``.

A cave is grown as a tree of tubes in solid rock. A main tube winds from an entrance chamber
on the west side to the east side; side branches then root on random points of the tubes dug so
far and head for the rock farthest from any tube, so the tree spreads over the whole area.
Each tube is carved as a chain of discs whose radius varies slowly along it (rough walls, wide
halls) and drops to 0.14–0.19 m at constrictions (passages 0.28–0.38 m wide). A branch ends
either in a chamber or in a tapering dead end; a few boulders stand in the widest halls.

Only numpy; the caller turns the carved mask into a validated ``GridMap``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Smallest carving radius (m): every passage is at least twice as wide, 0.28 m.
MIN_RADIUS = 0.14
#: Radius (m) of the entrance chamber around the start; robots spawn within 0.4 m of it.
START_RADIUS = 0.6
#: Thickness (m) of the solid rock left at the map edge.
BORDER = 0.1
#: Rock (m) a branch keeps between itself and the other tubes: branches end, never merge.
ROCK_GAP = 0.3


@dataclass(frozen=True)
class _Frame:
    """Size of the rock block being carved."""

    rows: int
    cols: int
    resolution: float

    @property
    def width(self) -> float:
        return self.cols * self.resolution

    @property
    def height(self) -> float:
        return self.rows * self.resolution


def carve_cave(
    rng: np.random.Generator, rows: int, cols: int, resolution: float
) -> tuple[np.ndarray, tuple[float, float]]:
    """Carve a cave out of a ``rows`` x ``cols`` block of rock.

    Args:
        rng: Generator that owns every random choice (same state, same cave).
        rows: Cells along y.
        cols: Cells along x.
        resolution: Metres per cell.

    Returns:
        ``(free, start)``: the carved cells (bool, row 0 at y = 0) and the centre of the
        entrance chamber in metres.
    """
    frame = _Frame(rows, cols, resolution)
    free = np.zeros((rows, cols), dtype=bool)
    row = int(rng.uniform(0.35, 0.65) * rows)
    start = (min(0.9, frame.width / 2), (row + 0.5) * resolution)
    _carve_disc(free, frame, start, START_RADIUS)
    target = (frame.width - 0.9, float(rng.uniform(0.2, 0.8)) * frame.height)
    main = _wander(rng, frame, start, target, meander=1.0)
    _carve_tube(free, frame, main, _radii(rng, main, base=0.38, n_narrow=2, skip=1.2))
    tubes = [main]
    wanted = max(4, round(frame.width * frame.height / 7.0))
    for _ in range(4 * wanted):
        branch = _branch(rng, free, frame, tubes, start)
        if branch is not None:
            tubes.append(branch)
        if len(tubes) > wanted:
            break
    _remove_specks(free, frame)
    _place_boulders(rng, free, frame, start)
    return free, start


def _branch(
    rng: np.random.Generator,
    free: np.ndarray,
    frame: _Frame,
    tubes: list[np.ndarray],
    start: tuple[float, float],
) -> np.ndarray | None:
    """Dig one side branch from a point of an existing tube towards untouched rock.

    The branch stops (a dead end) before it would come within ``ROCK_GAP`` of another tube,
    so branches do not merge into loops; ``None`` if it never gets clear of its root tube.
    """
    points = np.concatenate(tubes)
    away = np.hypot(*(points - start).T) > 1.2
    root = points[rng.choice(np.flatnonzero(away))] if away.any() else points[-1]
    target = _far_target(rng, frame, points, root)
    path = _wander(rng, frame, root, target, meander=0.7)
    base = float(rng.uniform(0.17, 0.3))
    path = path[: _clear_run(free, frame, path, 1.4 * base + ROCK_GAP)]
    if len(path) < 12:
        return None
    radii = _radii(rng, path, base=base, n_narrow=int(rng.random() < 0.6), skip=0.0)
    if rng.random() < 0.5:
        radii = np.minimum(radii, np.linspace(radii.max(), MIN_RADIUS + 0.01, len(radii)))
    chamber = float(rng.uniform(0.35, 0.6))
    room = _is_solid_rock(free, frame, path[-1], chamber + ROCK_GAP)
    _carve_tube(free, frame, path, radii)
    if room and rng.random() < 0.5:
        _carve_disc(free, frame, tuple(path[-1]), chamber)
    return path


def _clear_run(free: np.ndarray, frame: _Frame, path: np.ndarray, reach: float) -> int:
    """How many leading points of ``path`` to keep so that its end stays clear of other tubes.

    The path starts inside its root tube; once a point has no free cell within ``reach``, the
    run ends just before the first later point that has one again. 0 if the path does not get
    clear within its first 1 m + ``reach`` (it would run alongside an existing tube).
    """
    lead = int((1.0 + reach) / frame.resolution)
    left = next((i for i, p in enumerate(path[:lead]) if _is_solid_rock(free, frame, p, reach)),
                None)
    if left is None:
        return 0
    return next((i for i in range(left + 1, len(path))
                 if not _is_solid_rock(free, frame, path[i], reach)), len(path))


def _is_solid_rock(free: np.ndarray, frame: _Frame, point: np.ndarray, reach: float) -> bool:
    """Whether ``point`` is in solid rock: no cell within ``reach`` of it is free (carved) yet."""
    rs, cs, inside = _disc_window(frame, (float(point[0]), float(point[1])), reach)
    return not free[rs, cs][inside].any()


def _far_target(
    rng: np.random.Generator, frame: _Frame, points: np.ndarray, root: np.ndarray
) -> tuple[float, float]:
    """Pick, among random candidates 1.5–4 m from ``root``, the one farthest from any tube."""
    margin = 0.8
    cand = rng.uniform((margin, margin), (frame.width - margin, frame.height - margin), (40, 2))
    reach = np.hypot(*(cand - root).T)
    ok = (reach > 1.5) & (reach < 4.0)
    cand = cand[ok] if ok.any() else cand
    gap = np.min(np.hypot(*(cand[:, None, :] - points[::4][None, :, :]).transpose(2, 0, 1)), 1)
    return tuple(cand[int(np.argmax(gap))])


def _wander(
    rng: np.random.Generator,
    frame: _Frame,
    origin: tuple[float, float] | np.ndarray,
    target: tuple[float, float],
    meander: float,
) -> np.ndarray:
    """A smooth random walk from ``origin`` towards ``target``, one cell per step.

    The turn rate is itself a damped random walk, so the path winds in long bends rather than
    jittering; a pull towards the target keeps it heading somewhere, and a push towards the
    middle keeps it off the map edge. (Scalar maths: this loop is the generator's hot spot.)
    """
    step, width, height = frame.resolution, frame.width, frame.height
    x = min(max(float(origin[0]), 0.5), width - 0.5)
    y = min(max(float(origin[1]), 0.5), height - 0.5)
    gx, gy = float(target[0]), float(target[1])
    kicks = rng.normal(0.0, 0.012 * meander, int(2.0 * math.hypot(gx - x, gy - y) / step) + 2)
    heading = math.atan2(gy - y, gx - x) + float(rng.normal(0.0, 0.5))
    turn = 0.0
    path = [(x, y)]
    for kick in kicks.tolist():
        edge = min(x, y, width - x, height - y)
        turn = 0.96 * turn + kick
        heading += turn + 0.04 * _wrap(math.atan2(gy - y, gx - x) - heading)
        if edge < 1.0:
            centre = math.atan2(height / 2 - y, width / 2 - x)
            heading += 0.2 * (1.0 - edge) * _wrap(centre - heading)
        x = min(max(x + step * math.cos(heading), 0.5), width - 0.5)
        y = min(max(y + step * math.sin(heading), 0.5), height - 0.5)
        path.append((x, y))
        if math.hypot(gx - x, gy - y) < 2 * step:
            break
    return np.array(path)


def _wrap(angle: float) -> float:
    """Angle folded into (-pi, pi]."""
    return math.atan2(math.sin(angle), math.cos(angle))


def _radii(
    rng: np.random.Generator, path: np.ndarray, base: float, n_narrow: int, skip: float
) -> np.ndarray:
    """Carving radius along ``path``: slow swells, rough jitter, and ``n_narrow`` pinches.

    Pinches are placed at least ``skip`` metres along the path from its start.
    """
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    swell = sum(
        a * np.sin(2 * np.pi * s / lam + phase)
        for a, lam, phase in zip(
            rng.uniform(0.1, 0.25, 2), rng.uniform(1.5, 4.0, 2), rng.uniform(0, 2 * np.pi, 2),
            strict=True,
        )
    )
    radii = base * (1.0 + swell) + rng.normal(0.0, 0.012, len(s))
    length = s[-1]
    for _ in range(n_narrow):
        if length - skip < 0.6:
            break
        centre = rng.uniform(skip + 0.2, length - 0.2) if skip else rng.uniform(0.1, 0.4) * length
        half = rng.uniform(0.1, 0.25)
        pinch = rng.uniform(MIN_RADIUS, 0.19) + 0.6 * np.maximum(np.abs(s - centre) - half, 0.0)
        radii = np.minimum(radii, pinch)
    return np.maximum(radii, MIN_RADIUS)


def _carve_tube(free: np.ndarray, frame: _Frame, path: np.ndarray, radii: np.ndarray) -> None:
    """Carve a disc of the given radius at every point of ``path``."""
    for point, radius in zip(path, radii, strict=True):
        _carve_disc(free, frame, tuple(point), float(radius))


def _disc_window(
    frame: _Frame, centre: tuple[float, float], radius: float
) -> tuple[slice, slice, np.ndarray]:
    """Cells (inside the border) whose centres lie within ``radius`` of ``centre``."""
    res = frame.resolution
    edge = int(np.ceil(BORDER / res))
    x, y = centre
    r0, r1 = max(edge, int((y - radius) / res)), min(frame.rows - edge, int((y + radius) / res) + 1)
    c0, c1 = max(edge, int((x - radius) / res)), min(frame.cols - edge, int((x + radius) / res) + 1)
    yy = (np.arange(r0, r1) + 0.5) * res - y
    xx = (np.arange(c0, c1) + 0.5) * res - x
    inside = xx[None, :] ** 2 + yy[:, None] ** 2 <= radius * radius
    return slice(r0, r1), slice(c0, c1), inside


def _carve_disc(
    free: np.ndarray, frame: _Frame, centre: tuple[float, float], radius: float
) -> None:
    """Mark free every cell (inside the border) whose centre is within ``radius``."""
    rs, cs, inside = _disc_window(frame, centre, radius)
    free[rs, cs] |= inside


def _remove_specks(free: np.ndarray, frame: _Frame) -> None:
    """Clear rock cells left with three or four free 4-neighbours (carving debris), twice.

    The border rock stays solid.
    """
    edge = int(np.ceil(BORDER / frame.resolution))
    inner = np.zeros_like(free)
    inner[edge:-edge, edge:-edge] = True
    for _ in range(2):
        padded = np.pad(free, 1).astype(np.int8)
        around = padded[:-2, 1:-1] + padded[2:, 1:-1] + padded[1:-1, :-2] + padded[1:-1, 2:]
        free |= (around >= 3) & inner


def _place_boulders(
    rng: np.random.Generator, free: np.ndarray, frame: _Frame, start: tuple[float, float]
) -> None:
    """Drop a few boulders where the hall around them stays at least 0.35 m wide.

    A boulder of radius b goes only where the disc of radius b + 0.35 m around it is free, at
    least 1.2 m from the start and from other boulders, so it never closes a passage.
    """
    rows, cols = np.nonzero(free)
    if len(rows) == 0:
        return
    picks = rng.choice(len(rows), size=min(len(rows), 60), replace=False)
    placed: list[tuple[float, float]] = [start]
    for i in picks:
        centre = ((cols[i] + 0.5) * frame.resolution, (rows[i] + 0.5) * frame.resolution)
        if min(np.hypot(centre[0] - p[0], centre[1] - p[1]) for p in placed) < 1.2:
            continue
        radius = float(rng.uniform(0.08, 0.16))
        reach = radius + 0.35
        lo, hi = reach + BORDER, np.array([frame.width, frame.height]) - reach - BORDER
        if min(centre) < lo or (np.array(centre) > hi).any():
            continue
        rs, cs, inside = _disc_window(frame, centre, reach)
        if not free[rs, cs][inside].all():
            continue
        rs, cs, inside = _disc_window(frame, centre, radius)
        free[rs, cs] &= ~inside
        placed.append(centre)
