"""The radio channel over the map: path loss, walls and range decide a link's loss.

The geometry-aware radio (the ``geometry`` kind of :mod:`swarmrt.runtime.bus.impairment`) asks
one question of the world: the probability that a copy sent at the start of step s from a
point A is lost at point B. This module answers it from the map alone, as a pure function of
the two points (:func:`link_loss`), with the log-distance path-loss model plus a per-wall
attenuation (the multi-wall model) and log-normal shadowing:

    PL(d) = PL(d0) + 10 n log10(d / d0) + W L_w                      [dB]
    margin = P_tx - PL(d) - S                                        [dB]
    p_loss = P(X > margin) = Q(margin / sigma),   X ~ N(0, sigma^2)  (shadowing, dB)

with d the distance, W the number of walls the straight segment A-B crosses on the map
(:func:`walls_crossed`: maximal runs of obstacle cells entered along it), and p_loss = 1 beyond
a hard range. The shadowing is drawn independently per copy (the receiver's counter-based
draw against p_loss), so a link near its margin flickers, as real links in their
"transitional region" do (Zuniga & Krishnamachari 2004).

Defaults, and where they come from (:class:`RadioChannel`):

- 2.4 GHz, so PL(d0 = 1 m) = 20 log10(4 pi d0 / lambda) = 40.0 dB (Friis, free space).
- n = 3.0: Rappaport (Wireless Communications, 2nd ed., 2002, Table 4.2; also the ns-2
  manual's shadowing model) tabulates 2-3 for obstructed factory floors and 4-6 for obstructed
  buildings; walls are counted separately here, so we take the middle of the lower range.
- L_w = 6.9 dB per wall: the COST 231 multi-wall model's "heavy wall" (Damosso, ed., COST 231
  final report, 1999, §4.7). Rock between two cave passages is at least that; it is a
  conservative (weak) value for a cave.
- sigma = 4.0 dB: the ns-2 manual's example and within Rappaport's 3-6 dB for line-of-sight
  factory floors.
- P_tx = -25 dBm and S = -95 dBm: a TI CC2420 (IEEE 802.15.4) radio at its lowest output
  setting and its typical sensitivity (datasheet SWRS041) - the small robot's radio, saving
  power. The link budget of 70 dB reaches 10 m in the open at the median, which is also the
  default hard range; one heavy wall cuts that median range to 5.9 m (10^(23.1 / 30)), and a
  5 m link through one wall keeps a margin of 2.1 dB (9.0 dB without it), so it loses about
  30 % of its copies.

The maps are at the robots' scale (5 cm cells, 6-10 m environments), so these numbers put
the radio's edge inside the map: radio shadow in a cave is real, and a swarm that goes deep
loses its base station.

Every function here is compiled (or plain Python with ``SWARMRT_JIT=0``); only ``math`` on
scalars and ``sqrt(x*x + y*y)``, so both give the same numbers (:mod:`swarmrt.sim.jit`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarmrt.sim.jit import njit


@dataclass(frozen=True)
class RadioChannel:
    """The radio's physics: link budget, path loss, walls, shadowing and range."""

    tx_power_dbm: float = -25.0
    """Transmit power P_tx [dBm] (CC2420 lowest setting)."""
    sensitivity_dbm: float = -95.0
    """Receiver sensitivity S [dBm] (CC2420 typical)."""
    reference_loss_db: float = 40.0
    """PL(d0): free-space loss at the reference distance at 2.4 GHz [dB]."""
    reference_distance: float = 1.0
    """d0 [m]; closer links count as d0."""
    path_loss_exponent: float = 3.0
    """n of the log-distance model."""
    wall_loss_db: float = 6.9
    """L_w: attenuation per wall crossed [dB] (COST 231 heavy wall)."""
    shadowing_db: float = 4.0
    """sigma of the log-normal shadowing [dB]; 0: a hard threshold at the margin."""
    max_range: float = 10.0
    """Hard range [m]: no link beyond it."""

    def as_array(self) -> np.ndarray:
        """The parameters in the order :func:`link_loss` takes them."""
        return np.array([self.tx_power_dbm, self.sensitivity_dbm, self.reference_loss_db,
                         self.reference_distance, self.path_loss_exponent, self.wall_loss_db,
                         self.shadowing_db, self.max_range], dtype=np.float64)


@njit(cache=True)
def walls_crossed(occupied, res, ax, ay, bx, by):
    """Walls on the straight segment from A to B: the runs of obstacle cells it enters.

    The segment's cells are visited in order (Amanatides & Woo 1987, "A fast voxel traversal
    algorithm"); each free -> obstacle transition is one wall, so a thick wall counts once and
    two walls with a room between count twice. Outside the grid counts as obstacle.
    """
    rows, cols = occupied.shape
    r, c = int(np.floor(ay / res)), int(np.floor(ax / res))
    r_end, c_end = int(np.floor(by / res)), int(np.floor(bx / res))
    dx, dy = bx - ax, by - ay
    step_c = 1 if dx > 0 else -1
    step_r = 1 if dy > 0 else -1
    inf = math.inf
    t_dc = abs(res / dx) if dx != 0.0 else inf
    t_dr = abs(res / dy) if dy != 0.0 else inf
    if dx > 0:
        t_c = ((c + 1) * res - ax) / dx
    elif dx < 0:
        t_c = (c * res - ax) / dx
    else:
        t_c = inf
    if dy > 0:
        t_r = ((r + 1) * res - ay) / dy
    elif dy < 0:
        t_r = (r * res - ay) / dy
    else:
        t_r = inf
    walls = 0
    inside = r < 0 or c < 0 or r >= rows or c >= cols or occupied[r, c]
    steps = abs(r_end - r) + abs(c_end - c)
    for _ in range(steps):
        if t_c < t_r:
            c += step_c
            t_c += t_dc
        else:
            r += step_r
            t_r += t_dr
        blocked = r < 0 or c < 0 or r >= rows or c >= cols or occupied[r, c]
        if blocked and not inside:
            walls += 1
        inside = blocked
    return walls


@njit(cache=True)
def path_loss_db(distance, walls, channel):
    """PL(d) + W L_w [dB] of the log-distance multi-wall model (see the module docstring)."""
    d = max(distance, channel[3])
    return channel[2] + 10.0 * channel[4] * math.log10(d / channel[3]) + walls * channel[5]


@njit(cache=True)
def loss_probability(margin_db, sigma_db):
    """P(shadowing > margin) = Q(margin / sigma): the chance a copy is not received."""
    if sigma_db <= 0.0:
        return 1.0 if margin_db < 0.0 else 0.0
    return 0.5 * math.erfc(margin_db / (sigma_db * math.sqrt(2.0)))


@njit(cache=True)
def link_loss(occupied, res, ax, ay, bx, by, channel):
    """Loss probability of one copy from (ax, ay) to (bx, by) [m]; ``channel`` is
    :meth:`RadioChannel.as_array`."""
    dx, dy = bx - ax, by - ay
    d = math.sqrt(dx * dx + dy * dy)
    if d > channel[7]:
        return 1.0
    walls = walls_crossed(occupied, res, ax, ay, bx, by)
    margin = channel[0] - path_loss_db(d, walls, channel) - channel[1]
    return loss_probability(margin, channel[6])


@njit(cache=True)
def link_table(occupied, res, xy, rows, channel, out):
    """``out[r, c]``: loss from point ``xy[rows[r]]`` to point ``xy[c]``, for every c.

    ``xy`` holds every place (robots, then the base station); ``rows`` the places of the
    agents (the system agent's, then one per swarm agent). Each entry is computed from the
    agent's point, so every mode reads the same number for a link.
    """
    for r in range(rows.shape[0]):
        a = rows[r]
        for c in range(xy.shape[0]):
            out[r, c] = link_loss(occupied, res, xy[a, 0], xy[a, 1], xy[c, 0], xy[c, 1],
                                  channel)
