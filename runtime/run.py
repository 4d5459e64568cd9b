"""One episode in any of the three modes: the library's entry point, and ``swarmrt run``'s.

``fast`` and ``inproc`` run in this process (:mod:`swarmrt.runtime.episode.local`);
``distributed`` starts the local swarm of processes (:mod:`swarmrt.runtime.roles.launcher`).
Every mode writes the same files into ``out_dir`` and returns result.json's content, and shows
its progress on a :class:`swarmrt.runtime.progress.Progress` if given one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from swarmrt.runtime.config import RunConfig
from swarmrt.runtime.progress import Progress


def run_episode(cfg: RunConfig, out_dir: Path, rerun: str | None = None,
                url: str | None = None, progress: Progress | None = None) -> dict[str, Any]:
    """Run ``cfg`` in its mode, stream telemetry, write the outputs; returns result.json."""
    out_dir = Path(out_dir)
    if cfg.run.mode == "distributed":
        from swarmrt.runtime.roles.launcher import run_distributed

        return run_distributed(cfg, out_dir, rerun=rerun, url=url, progress=progress)
    from swarmrt.runtime.episode.local import run_local

    return run_local(cfg, out_dir, rerun=rerun, url=url, progress=progress)
