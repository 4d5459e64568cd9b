"""What training and the environments share, without torch: the reward and the action bounds.

Both sections are part of a training config (experiments/method_c.toml) and arguments of the
environments (:mod:`swarmrt.runtime.learn.envs`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from swarmrt.agents.system import DIRECTIVES


@dataclass(frozen=True)
class RewardSection:
    """``[reward]``: r_k = coverage - collision - alone terms over one decision period."""

    coverage: float = 1.0
    """Per percentage point of the exploration rate (eq. 9) gained."""
    collisions: float = 0.5
    """Per blocked drive per robot per step (the fraction of drives blocked)."""
    alone: float = 0.2
    """Per fraction of robots in no swarm at the period's end (lost from their swarm)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            if not ok or not math.isfinite(value) or not 0 <= value <= MAX_REWARD_WEIGHT:
                raise ValueError(f"{f.name} must be a number in [0, {MAX_REWARD_WEIGHT:g}] (the "
                                 f"reward subtracts the collision and alone terms itself; the "
                                 f"shipped configs use 1.0 / 0.1 / 0.05), got {value!r}")


MAX_REWARD_WEIGHT = 1000.0
"""Upper bound of every ``[reward]`` weight: a decision period gains about 0.1 percentage
points of R(t), so a weight of 1000 already makes rewards of order 100, and far larger ones
overflow the returns and the value loss."""


@dataclass(frozen=True)
class ActionSection:
    """``[actions]``: what pi_s chooses, and the bounds the actions are mapped onto."""

    system: str = "thresholds"
    """pi_s's action: ``thresholds`` (th_b, th_i) for the rule (Section IV's reading), or
    ``eq7``, eq. 7's discrete branch / integrate / maintain, with the config's th_b, th_i as
    the size bounds (:mod:`swarmrt.agents.system`)."""

    th_b_min: float = 4.0
    """Smallest th_b (robots)."""
    th_b_max: float = 16.0
    """Largest th_b (robots)."""
    th_i_min: float = 1.0
    """Smallest th_i (robots)."""
    th_i_max: float = 6.0
    """Largest th_i (robots)."""
    th_min: float = 0.2
    """Smallest safety threshold th."""
    th_max: float = 0.8
    """Largest safety threshold th."""
    k_e_min: float = 0.0
    """Smallest von Mises concentration k_e."""
    k_e_max: float = 20.0
    """Largest von Mises concentration k_e."""
    k_c_min: float = 1.0
    """Smallest fuzzy steepness k_c."""
    k_c_max: float = 15.0
    """Largest fuzzy steepness k_c."""

    def system_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of a_u = (th_b, th_i); for eq. 7, per output (one per directive), the
        range of the directive's index (the file format wants bounds; the argmax uses none)."""
        if self.system == "eq7":
            n = len(DIRECTIVES)
            return np.zeros(n), np.full(n, n - 1.0)
        return (np.array([self.th_b_min, self.th_i_min]),
                np.array([self.th_b_max, self.th_i_max]))

    def swarm(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of a_l = (th, k_e, k_c)."""
        return (np.array([self.th_min, self.k_e_min, self.k_c_min]),
                np.array([self.th_max, self.k_e_max, self.k_c_max]))


def reward(explored: np.ndarray, collisions: np.ndarray, alone: np.ndarray, n_explorable: int,
           n_robots: int, steps: int, w: RewardSection) -> np.ndarray:
    """r_k per world over one decision period of ``steps`` steps.

    ``explored``: newly explored cells in the period; ``collisions``: blocked drives in the
    period (all robots); ``alone``: robots in no swarm at its end. The coverage term is the
    team's exploration gain (eq. 9, in percentage points); the swarm-management terms cost
    collisions (robots pushing into walls and each other) and robots lost from every swarm.
    """
    return (w.coverage * 100.0 * explored / n_explorable
            - w.collisions * collisions / (n_robots * steps)
            - w.alone * alone / n_robots)
