"""Export trained actors to the ``.npz`` that :mod:`swarmrt.agents.policy` runs without torch.

Only the actors' MLPs go into the file (the critics and the Gaussian's log std are for
training only: a deployed policy takes the mean action, or a discrete one its most likely).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from torch import nn

from swarmrt.agents.policy import save_policy
from swarmrt.runtime.learn.a2c import Agent


def actor_arrays(agent: Agent) -> dict[str, list[np.ndarray]]:
    """The actor's weights and biases, layer by layer, in torch's (out, in) layout."""
    layers = [m for m in agent.actor if isinstance(m, nn.Linear)]
    if len(layers) != 3:
        raise ValueError("the policy file holds actors of three linear layers")
    return {"weights": [m.weight.detach().cpu().numpy().copy() for m in layers],
            "biases": [m.bias.detach().cpu().numpy().copy() for m in layers]}


def export_policy(path: str | Path, system: Agent, swarm: Agent,
                  bounds: dict[str, tuple[np.ndarray, np.ndarray]],
                  features: dict[str, tuple[str, ...]], meta: dict[str, Any]) -> Path:
    """Write pi_s (``system``) and pi_w (``swarm``) with their action bounds and feature names
    (a discrete pi_s is eq. 7's, kind ``eq7``; pi_w must be a Gaussian)."""
    if swarm.discrete:
        raise ValueError("pi_w's action (th, k_e, k_c) is continuous: a Gaussian actor")
    actors = {}
    for level, agent in (("system", system), ("swarm", swarm)):
        low, high = bounds[level]
        actors[level] = {**actor_arrays(agent), "low": low, "high": high,
                         "features": features[level],
                         "kind": "eq7" if agent.discrete else "thresholds"}
    return save_policy(path, actors, meta)
