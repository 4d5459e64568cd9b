"""Compiled inner loops of :mod:`swarmrt.sim.world` (numba, no Python objects).

One call advances every world of a batch by one step. The loops are plain per-robot code so
that they read like the physics they implement; :mod:`swarmrt.sim.world` owns the arrays and
the API.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from swarmrt.sim.jit import njit
from swarmrt.sim.rng import Stream, normal_at

DRIVE, ROTATE, IDLE = 0, 1, 2
NO_TARGET = -1
_IR_STREAM = np.uint64(Stream.IR_NOISE)
_UWB_STREAM = np.uint64(Stream.UWB_NOISE)
_SLIP_STREAM = np.uint64(Stream.ODOMETRY_SLIP)


class Params(NamedTuple):
    """Scalars the kernels need (metres, radians)."""

    resolution: float
    fine: float
    radius: float
    max_drive: float
    max_turn: float
    slip: float
    drive_samples: int
    ir_range: float
    ir_noise: float
    ir_samples: int
    uwb_range: float
    uwb_noise: float
    uwb_bearing_noise: float
    uwb_line_of_sight: bool


def wrap_angle(a):
    """Wrap angles to [-pi, pi): floats or numpy arrays, in Python (``world.wrap_angle``)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


wrap = njit(inline="always", cache=True)(wrap_angle)
""":func:`wrap_angle` compiled, for use inside the kernels."""


@njit(inline="always", cache=True)
def blocked_at(blocked, fine, x, y):
    i = int(np.floor(y / fine))
    j = int(np.floor(x / fine))
    if i < 0 or j < 0 or i >= blocked.shape[0] or j >= blocked.shape[1]:
        return True
    return blocked[i, j]


@njit(inline="always", cache=True)
def occupied_at(occupied, res, x, y):
    r = int(np.floor(y / res))
    c = int(np.floor(x / res))
    if r < 0 or c < 0 or r >= occupied.shape[0] or c >= occupied.shape[1]:
        return True
    return occupied[r, c]


@njit(cache=True)
def _paths(pos, heading, dist, n_samples):
    """Sample points (N, S, 2) along each robot's straight drive, the last one its goal."""
    n = pos.shape[0]
    path = np.empty((n, n_samples, 2))
    for i in range(n):
        c, s = np.cos(heading[i]), np.sin(heading[i])
        for k in range(n_samples):
            f = dist[i] * (k + 1) / n_samples
            path[i, k, 0] = pos[i, 0] + f * c
            path[i, k, 1] = pos[i, 1] + f * s
    return path


@njit(cache=True)
def _conflicts(pos, path, moving, min_gap2):
    """Drives to cancel because their robot would come closer than 2r to another one.

    Drives run at constant speed through the step, so a pair's separation is
    ``d0 + t * (move_j - move_i)`` for t in [0, 1]. A pair conflicts when, while approaching,
    its closest separation falls below 2r; a robot following another at the same speed, or
    moving away from it, never conflicts. Every moving robot of a conflicting pair is
    cancelled, so the outcome does not depend on robot order.
    """
    n, s = path.shape[0], path.shape[1]
    move = np.zeros((n, 2))
    for i in range(n):
        if moving[i]:
            move[i, 0] = path[i, s - 1, 0] - pos[i, 0]
            move[i, 1] = path[i, s - 1, 1] - pos[i, 1]
    cancel = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        for j in range(i + 1, n):
            if not (moving[i] or moving[j]):
                continue
            px, py = pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1]
            vx, vy = move[j, 0] - move[i, 0], move[j, 1] - move[i, 1]
            closing = -(px * vx + py * vy)
            if closing <= 0.0:
                continue
            t = min(closing / (vx * vx + vy * vy), 1.0)
            dx, dy = px + t * vx, py + t * vy
            if dx * dx + dy * dy < min_gap2:
                cancel[i] |= moving[i]
                cancel[j] |= moving[j]
    return cancel


@njit(cache=True)
def drive_world(pos, heading, dist, blocked, p):
    """Move robots of one world straight by ``dist``; returns the blocked flags.

    A drive is checked against walls at sample points no further apart than the fine grid, so
    no wall is skipped at any speed. Drives that would bring two robots closer than 2r on the
    way (see ``_conflicts``) are cancelled until no conflict is left; the outcome does not
    depend on robot order.
    """
    n = pos.shape[0]
    s = p.drive_samples
    path = _paths(pos, heading, dist, s)
    moving = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        if dist[i] == 0.0:
            continue
        moving[i] = True
        for k in range(s):
            if blocked_at(blocked, p.fine, path[i, k, 0], path[i, k, 1]):
                moving[i] = False
                break
    min_gap2 = 4.0 * p.radius * p.radius
    while True:
        cancel = _conflicts(pos, path, moving, min_gap2)
        if not cancel.any():
            break
        moving &= ~cancel
    hit = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        if moving[i]:
            pos[i, 0], pos[i, 1] = path[i, s - 1, 0], path[i, s - 1, 1]
        hit[i] = dist[i] != 0.0 and not moving[i]
    return hit


@njit(cache=True)
def ray_to_obstacle(occupied, res, x, y, c, s, max_t):
    """Exact distance along the ray (x, y) + t (c, s) to the first obstacle cell; inf past max_t.

    Walks the grid cell by cell (Amanatides-Woo), so no cell the ray crosses is skipped and
    the distance is not quantised; outside the map counts as obstacle.
    """
    rows, cols = occupied.shape
    col = int(np.floor(x / res))
    row = int(np.floor(y / res))
    step_c, next_c, delta_c = 0, np.inf, np.inf
    if c > 0.0:
        step_c, next_c, delta_c = 1, ((col + 1) * res - x) / c, res / c
    elif c < 0.0:
        step_c, next_c, delta_c = -1, (col * res - x) / c, -res / c
    step_r, next_r, delta_r = 0, np.inf, np.inf
    if s > 0.0:
        step_r, next_r, delta_r = 1, ((row + 1) * res - y) / s, res / s
    elif s < 0.0:
        step_r, next_r, delta_r = -1, (row * res - y) / s, -res / s
    t = 0.0
    while t <= max_t:
        if row < 0 or col < 0 or row >= rows or col >= cols or occupied[row, col]:
            return t
        if next_c < next_r:
            t, col, next_c = next_c, col + step_c, next_c + delta_c
        else:
            t, row, next_r = next_r, row + step_r, next_r + delta_r
    return np.inf


@njit(cache=True)
def ir_world(pos, heading, occupied, p, out):
    """Noise-free forward IR distance from each robot's front; inf when nothing in range."""
    n = pos.shape[0]
    r = p.radius
    for i in range(n):
        c, s = np.cos(heading[i]), np.sin(heading[i])
        best = ray_to_obstacle(occupied, p.resolution, pos[i, 0] + c * r, pos[i, 1] + s * r,
                               c, s, p.ir_range)
        for j in range(n):
            if j == i:
                continue
            rx = pos[j, 0] - pos[i, 0]
            ry = pos[j, 1] - pos[i, 1]
            along = rx * c + ry * s
            perp2 = rx * rx + ry * ry - along * along
            if along > 0.0 and perp2 < r * r:
                d = max(along - np.sqrt(r * r - perp2) - r, 0.0)
                if d <= p.ir_range and d < best:
                    best = d
        out[i] = best


@njit(cache=True)
def cover_world(pos, heading, alive, ir_true, explorable, explored, p):
    """Mark cells under each body and along each IR beam (up to its hit) as explored.

    Returns how many cells became explored.
    """
    rows, cols = explorable.shape
    new = 0
    res = p.resolution
    r = p.radius
    reach = int(np.ceil(r / res)) + 1
    for i in range(pos.shape[0]):
        if not alive[i]:
            continue
        x, y = pos[i, 0], pos[i, 1]
        cr, cc = int(np.floor(y / res)), int(np.floor(x / res))
        for rr in range(cr - reach, cr + reach + 1):
            for c in range(cc - reach, cc + reach + 1):
                if rr < 0 or c < 0 or rr >= rows or c >= cols or not explorable[rr, c]:
                    continue
                dx = max(c * res - x, x - (c + 1) * res, 0.0)
                dy = max(rr * res - y, y - (rr + 1) * res, 0.0)
                if dx * dx + dy * dy < r * r and not explored[rr * cols + c]:
                    explored[rr * cols + c] = True
                    new += 1
        beam = ir_true[i] if np.isfinite(ir_true[i]) else p.ir_range
        ch, sh = np.cos(heading[i]), np.sin(heading[i])
        for k in range(p.ir_samples):
            t = r + (k + 0.5) * p.fine
            if t - r >= beam:
                break
            br = int(np.floor((y + sh * t) / res))
            bc = int(np.floor((x + ch * t) / res))
            if 0 <= br < rows and 0 <= bc < cols and explorable[br, bc] \
                    and not explored[br * cols + bc]:
                explored[br * cols + bc] = True
                new += 1
    return new


@njit(cache=True)
def _line_of_sight(occupied, p, ax, ay, bx, by):
    n = int(np.ceil(np.hypot(bx - ax, by - ay) / (p.resolution / 2.0))) + 1
    for k in range(n + 1):
        f = k / n
        if occupied_at(occupied, p.resolution, ax + (bx - ax) * f, ay + (by - ay) * f):
            return False
    return True


@njit(cache=True)
def observe_world(seed, step, pos, heading, alive, target, ir_true, occupied, p,
                  ir, uwb_range, uwb_bearing, uwb_rel_heading):
    """Noisy IR and UWB readings of one world (NaN = no reading)."""
    n = pos.shape[0]
    useed = np.uint64(seed)
    ustep = np.uint64(step)
    for i in range(n):
        ui = np.uint64(i)
        ir[i] = np.nan
        uwb_range[i] = np.nan
        uwb_bearing[i] = np.nan
        uwb_rel_heading[i] = np.nan
        if not alive[i]:
            continue
        if np.isfinite(ir_true[i]):
            noisy = ir_true[i] + p.ir_noise * normal_at(useed, ui, ustep, _IR_STREAM,
                                                        np.uint64(0))
            ir[i] = min(max(noisy, 0.0), p.ir_range)
        t = target[i]
        if t < 0 or t >= n or t == i or not alive[t]:
            continue
        dx = pos[t, 0] - pos[i, 0]
        dy = pos[t, 1] - pos[i, 1]
        dist = np.hypot(dx, dy)
        if dist > p.uwb_range:
            continue
        if p.uwb_line_of_sight and not _line_of_sight(occupied, p, pos[i, 0], pos[i, 1],
                                                      pos[t, 0], pos[t, 1]):
            continue
        n0 = normal_at(useed, ui, ustep, _UWB_STREAM, np.uint64(0))
        n1 = normal_at(useed, ui, ustep, _UWB_STREAM, np.uint64(1))
        n2 = normal_at(useed, ui, ustep, _UWB_STREAM, np.uint64(2))
        uwb_range[i] = max(dist + p.uwb_noise * n0, 0.0)
        uwb_bearing[i] = wrap(np.arctan2(dy, dx) - heading[i] + p.uwb_bearing_noise * n1)
        uwb_rel_heading[i] = wrap(heading[t] - heading[i] + p.uwb_bearing_noise * n2)


@njit(cache=True)
def step_worlds(seeds, step, pos, heading, alive, kind, value, target, collisions,
                explored, explored_count, blocked, occupied, explorable, p, collided,
                odom_value, ir, uwb_range, uwb_bearing, uwb_rel_heading):
    """Advance every world one step in place and write the new observations."""
    n_worlds, n = alive.shape
    ir_true = np.empty(n)
    dist = np.empty(n)
    for w in range(n_worlds):
        useed = np.uint64(seeds[w])
        for i in range(n):
            k = kind[w, i] if alive[w, i] else IDLE
            kind[w, i] = k
            slip = 1.0
            if p.slip > 0.0:
                noise = normal_at(useed, np.uint64(i), np.uint64(step), _SLIP_STREAM,
                                  np.uint64(0))
                slip = max(1.0 + p.slip * noise, 0.0)
            v = value[w, i] if np.isfinite(value[w, i]) else 0.0
            dist[i] = 0.0
            odom_value[w, i] = 0.0
            if k == DRIVE:
                v = min(max(v, -p.max_drive), p.max_drive)
                dist[i] = v * slip
                odom_value[w, i] = v
            elif k == ROTATE:
                v = min(max(v, -p.max_turn), p.max_turn)
                heading[w, i] = wrap(heading[w, i] + v * slip)
                odom_value[w, i] = v
        hit = drive_world(pos[w], heading[w], dist, blocked, p)
        for i in range(n):
            collided[w, i] = hit[i]
            if hit[i]:
                collisions[w, i] += 1
        ir_world(pos[w], heading[w], occupied, p, ir_true)
        explored_count[w] += cover_world(pos[w], heading[w], alive[w], ir_true, explorable,
                                         explored[w], p)
        observe_world(seeds[w], step + 1, pos[w], heading[w], alive[w], target[w], ir_true,
                      occupied, p, ir[w], uwb_range[w], uwb_bearing[w], uwb_rel_heading[w])
