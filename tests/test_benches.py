"""Every benchmark still runs: each bench under bench/ on a tiny budget, ending with its JSON
line (bench/README.md). The figures are not checked (they belong to a quiet machine and a
real budget); that the code runs against today's kernels and runtime is. Two benches had
broken silently when the kernels' signatures changed, which is why this exists.

``bench_study`` is left out: even on its smallest budget it runs a study of every cell
(~2 min here); its code is the study's and ``swarmrt study --estimate``'s, which
tests/test_study.py runs.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

BENCH = Path(__file__).resolve().parents[1] / "bench"

TINY = {
    "world": ["--steps", "200", "--batch-steps", "10"],
    "agents": ["--steps", "100", "--inproc-steps", "20", "--batched-steps", "10",
               "--worlds", "2", "--repeat", "1", "--no-profile"],
    "telemetry": ["--steps", "50"],
    "transport": ["--n", "50"],
    "run_telemetry": ["--steps", "100", "--inproc-steps", "20", "--repeat", "1"],
    "learn": ["--worlds", "1", "--steps", "100", "--repeat", "1"],
    "runtime": ["--steps", "40", "--skip-big", "--n", "50", "--no-profile"],
    "secure": ["--robots", "3", "--steps", "30", "--repeat", "1", "--n", "50"],
}

HANG = 900.0
"""Seconds after which a bench counts as hung (each takes 1-40 s here)."""


def test_every_bench_is_smoke_tested_or_excused() -> None:
    names = {p.stem.removeprefix("bench_") for p in BENCH.glob("bench_*.py")}
    assert names == set(TINY) | {"study"}


@pytest.mark.parametrize("name", sorted(TINY))
def test_bench_runs_and_ends_with_its_json_line(name: str, tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, str(BENCH / f"bench_{name}.py"), *TINY[name]],
                          capture_output=True, text=True, timeout=HANG, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    assert figures["bench"] == name, figures
