"""One simulation step as the telemetry shows it: :class:`StepFrame`.

The in-process runner and the ``swarmrt telemetry`` bridge both build these and hand them to
:class:`swarmrt.runtime.telemetry.sink.TelemetrySink`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np


@dataclass
class StepFrame:
    """Everything the telemetry shows about one simulation step.

    Attributes:
        step: Step index (the ``step`` timeline).
        sim_time: Simulated time in seconds (the ``sim_time`` timeline).
        robot_ids: Robot ids, shape (N,).
        positions: Robot positions in metres, world frame, shape (N, 2) as (x, y).
        headings: Robot headings in radians, shape (N,).
        swarm_ids: Swarm id per robot, shape (N,); -1 means the robot is alone.
        is_leader: Whether each robot leads its swarm, shape (N,).
        alive: Whether each robot is alive, shape (N,).
        explored: Full explored mask, shape (rows, cols), or None; logged only every
            ``explored_every`` steps.
        scalars: Named scalars (e.g. ``exploration_rate``), each logged under ``scalars/<name>``.
    """

    step: int
    sim_time: float
    robot_ids: np.ndarray
    positions: np.ndarray
    headings: np.ndarray
    swarm_ids: np.ndarray
    is_leader: np.ndarray
    alive: np.ndarray
    explored: np.ndarray | None = None
    scalars: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Coerce the arrays and check that their shapes agree."""
        self.robot_ids = np.asarray(self.robot_ids, dtype=np.int64)
        n = self.robot_ids.shape[0]
        self.positions = np.asarray(self.positions, dtype=np.float32)
        if self.positions.shape != (n, 2):
            raise ValueError(
                f"StepFrame step {self.step}: positions has shape {self.positions.shape}, "
                f"expected ({n}, 2) for {n} robot ids"
            )
        for name, dtype in (
            ("headings", np.float32),
            ("swarm_ids", np.int64),
            ("is_leader", bool),
            ("alive", bool),
        ):
            value = np.asarray(getattr(self, name), dtype=dtype)
            if value.shape != (n,):
                raise ValueError(
                    f"StepFrame step {self.step}: {name} has shape {value.shape}, "
                    f"expected ({n},) for {n} robot ids"
                )
            setattr(self, name, value)
        if self.explored is not None:
            self.explored = np.asarray(self.explored, dtype=bool)
            if self.explored.ndim != 2:
                raise ValueError(
                    f"StepFrame step {self.step}: explored must be a (rows, cols) mask, "
                    f"got shape {self.explored.shape}"
                )

    def snapshot(self, keep_explored: bool) -> StepFrame:
        """Return a copy the caller may not mutate under us (explored dropped unless kept)."""
        return dataclasses.replace(
            self,
            robot_ids=self.robot_ids.copy(),
            positions=self.positions.copy(),
            headings=self.headings.copy(),
            swarm_ids=self.swarm_ids.copy(),
            is_leader=self.is_leader.copy(),
            alive=self.alive.copy(),
            explored=self.explored.copy() if keep_explored and self.explored is not None else None,
            scalars=dict(self.scalars),
        )
