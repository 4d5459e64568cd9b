"""Writing a run's outputs: result.json, coverage.csv, events.csv, final_map.png, config.json.

Every file is written whole or not at all (:mod:`swarmrt.runtime.files`), so a reader (or a
resumed experiment) never sees half a file.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from swarmrt.agents.policy import policy_identity
from swarmrt.runtime.episode.plots import final_map
from swarmrt.runtime.episode.record import EpisodeRecord
from swarmrt.runtime.files import atomic_path, write_atomic
from swarmrt.sim.maps import GridMap

OUTPUT_FILES = ("result.json", "coverage.csv", "events.csv", "final_map.png", "config.json",
                "run.rrd", "telemetry.json", "replay.json")
"""The files a run writes into its output dir (the distributed launcher adds run.json and
logs/): what :func:`clear_outputs` removes before a new run."""


def clear_outputs(out_dir: Path) -> list[str]:
    """Remove an earlier run's :data:`OUTPUT_FILES` from ``out_dir`` (files only: nothing
    else, no directory), so that a run interrupted early never leaves them next to its own;
    returns the names removed."""
    removed = []
    for name in OUTPUT_FILES:
        path = out_dir / name
        if path.is_symlink() or path.is_file():
            path.unlink(missing_ok=True)
            removed.append(name)
    return removed


def coverage_csv(rec: EpisodeRecord) -> str:
    """``step,explored_cells,exploration_rate``, one row per step (0 = deployment)."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["step", "explored_cells", "exploration_rate"])
    for step, (cells, rate) in enumerate(zip(rec.explored, rec.rates(), strict=True)):
        w.writerow([step, cells, f"{rate:.6f}"])
    return out.getvalue()


def events_csv(events: list[dict[str, Any]]) -> str:
    """``step,kind,swarm,detail``, one row per event in step order."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["step", "kind", "swarm", "detail"])
    for e in sorted(events, key=lambda e: e["step"]):
        w.writerow([e["step"], e["kind"], e.get("swarm", -1), e.get("detail", "")])
    return out.getvalue()


def write_run(out_dir: Path, grid: GridMap, explored: np.ndarray, rec: EpisodeRecord,
              config: dict[str, Any], figure: bool = True) -> dict[str, Any]:
    """Write every output of one episode (the map figure unless ``figure`` is false, e.g.
    for a checkpoint); returns the result summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    result = rec.result()
    if config.get("run", {}).get("method") == "C":
        result["policy"] = policy_identity(config.get("policy", {}).get("file", ""))
    write_atomic(out_dir / "coverage.csv", coverage_csv(rec))
    write_atomic(out_dir / "events.csv", events_csv(rec.events))
    write_atomic(out_dir / "config.json", json.dumps(config, indent=2) + "\n")
    if figure:
        write_final_map(out_dir, grid, explored, rec)
    write_atomic(out_dir / "result.json", json.dumps(result, indent=2) + "\n")
    return result


def write_final_map(out_dir: Path, grid: GridMap, explored: np.ndarray,
                    rec: EpisodeRecord) -> None:
    """final_map.png of the steps in ``rec`` (written whole or not at all)."""
    with atomic_path(out_dir / "final_map.png") as tmp:
        final_map(grid, explored, rec, tmp)
