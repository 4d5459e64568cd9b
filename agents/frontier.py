"""Coordinated frontier exploration: the upper reference with a shared map and a perfect radio.

Burgard, Moors, Stachniss and Schneider, "Coordinated multi-robot exploration" (IEEE
Transactions on Robotics 21(3), 2005), assign frontier targets to robots centrally: every
frontier cell t starts with utility U_t = 1; while a robot is without a target, the pair
(robot i, target t) maximising U_t - beta V_i(t) is assigned, V_i(t) being i's path cost to t,
and every target t' near t loses utility, U_t' <- U_t' - P(|t - t'|), P the chance that a robot
at t also covers t' (:func:`assign_targets`). Robots then drive their shortest paths.

What we give it, and why it is an upper reference rather than a peer of Methods A-C:

- a shared map: the explored cells of all robots at once (the world's coverage), and which of
  their neighbours are free (the frontier: explored cells next to a free unexplored one,
  :func:`frontier_cells`) - what perfect mapping with an instant radio would give;
- perfect localisation: each robot's true pose;
- paths on the known free cells with room for the robot (``clearance``), by breadth-first
  search from each robot (:func:`grid_distances`), V in metres.

P(d) = max(0, 1 - d / ``utility_range``), the linear fall-off Burgard et al. use for a range
sensor, with about the range our robots cover over a replanning period: ``utility_range`` is
0.75 m, a little more than the 0.69 m of 10 steps of at most 5 cm (0.5 m) plus the robot's
4 cm radius and its 15 cm IR reach from the front. beta = 0.5 per metre: a target of full
utility is worth 2 m more path than a covered one. Targets are re-assigned every
``replan_every`` steps (Burgard et al. re-assign whenever a robot reaches its target; with 20
robots that is every few steps, and a robot that arrives early turns in place, sweeping its IR
beam, until the next assignment).

A robot follows its path by a carrot ``lookahead`` cells ahead: it turns towards it, then
drives (the robot drives or turns in a step, never both); a blocked drive (another robot) makes
it turn by a random angle before it goes on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarmrt.sim.jit import njit
from swarmrt.sim.kernels import DRIVE, IDLE, ROTATE, wrap


@dataclass(frozen=True)
class FrontierParams:
    """The frontier reference's parameters (``[frontier]``)."""

    beta: float = 0.5
    """Weight of the path cost V [1/m] against the utility U (Burgard et al. 2005)."""
    utility_range: float = 0.75
    """Targets within this distance [m] of an assigned one lose utility, linearly."""
    replan_every: int = 10
    """Steps between two assignments."""
    clearance: float = 0.075
    """Paths use cells whose centre is at least this far [m] from an obstacle's centre."""
    lookahead: int = 3
    """Cells ahead on the path the robot steers to."""


@njit(cache=True)
def frontier_cells(explored, free):
    """Explored cells with a free, unexplored 4-neighbour (the frontier of the shared map)."""
    rows, cols = explored.shape
    out = np.zeros((rows, cols), np.bool_)
    for r in range(rows):
        for c in range(cols):
            if not explored[r, c]:
                continue
            for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                rr, cc = r + dr, c + dc
                if 0 <= rr < rows and 0 <= cc < cols and free[rr, cc] and not explored[rr, cc]:
                    out[r, c] = True
                    break
    return out


@njit(cache=True)
def grid_distances(passable, start_r, start_c, out):
    """Breadth-first 4-connected step counts from (start_r, start_c) over ``passable`` cells
    (the start counts as passable); -1 where unreachable."""
    rows, cols = passable.shape
    out[:, :] = -1
    queue = np.empty(rows * cols, np.int64)
    head, tail = 0, 0
    out[start_r, start_c] = 0
    queue[tail] = start_r * cols + start_c
    tail += 1
    while head < tail:
        cell = queue[head]
        head += 1
        r, c = cell // cols, cell % cols
        d = out[r, c] + 1
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < rows and 0 <= cc < cols and passable[rr, cc] and out[rr, cc] < 0:
                out[rr, cc] = d
                queue[tail] = rr * cols + cc
                tail += 1


@njit(cache=True)
def path_to(dist, target_r, target_c):
    """The cells from next to the start to the target, descending ``dist`` (a BFS field)."""
    rows, cols = dist.shape
    n = dist[target_r, target_c]
    path = np.empty((max(n, 0), 2), np.int64)
    r, c = target_r, target_c
    for k in range(n - 1, -1, -1):
        path[k, 0], path[k, 1] = r, c
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < rows and 0 <= cc < cols and dist[rr, cc] == dist[r, c] - 1:
                r, c = rr, cc
                break
    return path


def assign_targets(cost: np.ndarray, targets_xy: np.ndarray, params: FrontierParams
                   ) -> np.ndarray:
    """Burgard et al.'s greedy assignment: per robot (row of ``cost`` [m], inf unreachable)
    the index of its target in ``targets_xy``, or -1 when none is reachable."""
    n, f = cost.shape
    choice = np.full(n, -1, np.int64)
    if f == 0:
        return choice
    utility = np.ones(f)
    free = np.ones(n, bool)
    for _ in range(n):
        score = utility[None, :] - params.beta * cost
        score[~free] = -np.inf
        best = int(np.argmax(score))
        i, t = divmod(best, f)
        if not np.isfinite(score[i, t]):
            break
        choice[i] = t
        free[i] = False
        d = np.sqrt(((targets_xy - targets_xy[t]) ** 2).sum(axis=1))
        utility -= np.maximum(0.0, 1.0 - d / params.utility_range)
    return choice


@njit(cache=True)
def follow(x, y, heading, goal_x, goal_y, max_drive, max_turn):
    """(kind, value) steering a robot at (x, y, heading) to a goal point: turn, then drive."""
    dx, dy = goal_x - x, goal_y - y
    dist = math.sqrt(dx * dx + dy * dy)
    if dist < 1e-6:
        return IDLE, 0.0
    err = wrap(math.atan2(dy, dx) - heading)
    if abs(err) > 0.2:
        return ROTATE, min(max(err, -max_turn), max_turn)
    return DRIVE, min(dist, max_drive)
