"""What a run leaves behind: the per-step record of one episode and its result summary."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarmrt.sim.metrics import (
    exploration_efficiency,
    exploration_rate,
    stall_step,
    steps_to_rate,
)


@dataclass
class EpisodeRecord:
    """Everything recorded about one episode, step by step (index 0 = the deployment)."""

    env: str
    method: str
    mode: str
    seed: int
    robots: int
    n_explorable: int
    explored: list[int] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    swarm_ids: list[np.ndarray] = field(default_factory=list)
    leaders: list[np.ndarray] = field(default_factory=list)
    collisions: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        """Steps taken (T)."""
        return max(len(self.explored) - 1, 0)

    def rates(self) -> np.ndarray:
        """R_exp(t) for t = 0..T (eq. 9)."""
        return exploration_rate(np.asarray(self.explored), self.n_explorable)

    def snapshot(self, explored: int, positions: np.ndarray, swarm_ids: np.ndarray,
                 leaders: np.ndarray) -> None:
        """Append one step's state."""
        self.explored.append(int(explored))
        self.positions.append(np.array(positions, dtype=np.float32))
        self.swarm_ids.append(np.array(swarm_ids, dtype=np.int32))
        self.leaders.append(np.array(leaders, dtype=bool))

    def result(self) -> dict[str, Any]:
        """The result.json summary."""
        rates = self.rates()
        final = float(rates[-1]) if len(rates) else 0.0
        kinds = [e["kind"] for e in self.events]
        stalled_at = stall_step(self.explored, explorable=self.n_explorable)
        out = {
            "final_exploration_rate": final,
            "steps_to_50": steps_to_rate(rates, 0.5),
            "steps_to_80": steps_to_rate(rates, 0.8),
            "efficiency": exploration_efficiency(final, self.steps) if self.steps else 0.0,
            "collisions": int(self.collisions),
            "branches": kinds.count("branch"),
            "merges": kinds.count("merge"),
            "stalled": stalled_at is not None,
            "stall_step": stalled_at,
            "steps": self.steps,
            "seed": self.seed,
            "method": self.method,
            "env": self.env,
            "robots": self.robots,
            "mode": self.mode,
            "explorable_cells": self.n_explorable,
            "final_swarms": len(set(self.swarm_ids[-1].tolist()) - {-1})
            if self.swarm_ids else 0,
            "lockstep": "exact",  # one process cannot be late; the sim says otherwise if so
        }
        out.update(self.extra)
        return out
