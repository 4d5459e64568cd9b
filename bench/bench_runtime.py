"""The distributed runtime's figures: lockstep steps/s, startup, RSS per robot process.

Runs ``swarmrt up`` (router, sim, system agent, swarm-agent pool, N robot processes, no
telemetry) with 20 and with 100 robots, samples the robot processes' resident memory mid-run
from /proc, and reads the sim's own timing from result.json. Goals: >= 250 steps/s with 20
robots and >= 30 with 100 (the transport bound measured here with empty logic is 331 and 33);
<= 45 MB per robot process. The round trip through the bus vs raw zenoh is bench_transport.py.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def robot_rss_mb(run_id: str) -> list[float]:
    """VmRSS (MB) of every live robot process of the run."""
    found = subprocess.run(["pgrep", "-f", f"runtime.cli robot .*{run_id}"],
                           capture_output=True, text=True).stdout.split()
    sizes = []
    for pid in found:
        try:
            status = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            continue
        sizes.append(int(status.split("VmRSS:")[1].split()[0]) / 1024)
    return sizes


def run(robots: int, steps: int, out: Path) -> dict:
    """One `swarmrt up`; returns its figures."""
    started = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "up", "--robots", str(robots),
                             "--steps", str(steps), "--env", "A", "--method", "B", "--rerun",
                             "off", "--out", str(out), "--json"], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    rss: list[float] = []

    def sample() -> None:
        while proc.poll() is None:
            try:
                run_id = json.loads((out / "run.json").read_text())["run_id"]
                now = robot_rss_mb(run_id)
                if len(now) == robots:
                    rss[:] = now
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(1.0)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    stdout, _ = proc.communicate()
    sampler.join(timeout=2)
    result = json.loads(stdout)
    return {"robots": robots, "steps": steps,
            "steps_per_second": result["steps_per_second"],
            "startup_seconds": result.get("startup_seconds"),
            "launcher_seconds": round(time.perf_counter() - started, 1),
            "robot_rss_mb_median": round(sorted(rss)[len(rss) // 2], 1) if rss else None,
            "robot_rss_mb_max": round(max(rss), 1) if rss else None}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300, help="steps of the 20-robot run")
    p.add_argument("--big-steps", type=int, default=60, help="steps of the 100-robot run")
    p.add_argument("--skip-big", action="store_true", help="only the 20-robot run")
    args = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="swarmrt-bench-runtime-"))
    figures = [run(20, args.steps, tmp / "r20")]
    if not args.skip_big:
        figures.append(run(100, args.big_steps, tmp / "r100"))
    for f in figures:
        print(f"{f['robots']} robot processes: {f['steps_per_second']} lockstep steps/s over "
              f"{f['steps']} steps; startup {f['startup_seconds']} s (whole launcher "
              f"{f['launcher_seconds']} s); robot RSS median {f['robot_rss_mb_median']} MB, "
              f"max {f['robot_rss_mb_max']} MB; load average {os.getloadavg()[0]:.1f}")
    print(json.dumps({"bench": "runtime", "runs": figures}))


if __name__ == "__main__":
    main()
