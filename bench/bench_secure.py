"""What the secure bus costs: lockstep steps/s and round trip, secure vs plain, in one run.

1. ``swarmrt up`` (router, sim, system agent, pool, N robot processes, no telemetry), Method B
   on Environment A, plain and ``--secure`` (TLS with a certificate per role, the router's
   access control) taking turns, ``--repeat`` times each: the sim's steps/s over the episode
   (result.json) and the steady rate of its clock after the first 10 % of the steps, as an
   operator's session hears it; and the ratio secure / plain of each pair.
2. Round trip of a radio message through a router, as roles send it (ZenohBus + codec): a
   robot's ``report`` (``radio/robot/0/report``) decoded, validated and answered by a swarm
   agent with a ``swarm_cmd`` (``radio/swarm/0/cmd``), which the robot decodes. Two routers in
   this process, one plain and one secure (TLS + the access control of a 1-robot run, the two
   clients authenticated as robot/0 and swarm-agent/0); the two variants take turns in blocks
   of 100 round trips, so load from other processes hits both alike.

The plain figures are each run's own reference (the machine is shared; load swings 3-4x):
the ratios are what to read. Prints human lines, then one JSON line ``{"bench": "secure", ...}``.

Run: ``.venv/bin/python bench/bench_secure.py [--robots 20] [--steps 600] [--repeat 2]
[--n 3000]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from bench_transport import Pinger, measure, ping_pong  # noqa: E402

from swarmrt.runtime.bus import codec  # noqa: E402
from swarmrt.runtime.bus.keys import Keys  # noqa: E402
from swarmrt.runtime.bus.security import TlsFiles, access_control, identity, roster  # noqa: E402
from swarmrt.runtime.bus.transport import (  # noqa: E402
    Router,
    ZenohBus,
    on_free_port,
    start_router,
)
from swarmrt.runtime.ops import keys as pki  # noqa: E402

RUN = "bench"
K = Keys(RUN)
REPORT = dict(step=1, robot=0, swarm=0, leader=0, role=1, ready=False, pos=[0.1, 0.2],
              rel_heading=0.3, ir=None, collided=False, odom_kind=0, odom_value=0.05,
              contact=[3, 0.5])
SWARM_CMD = dict(step=1, swarm=0, leader=0, heading=0.5, leg=0.2, answers=-1,
                 members=[0, 1, 2], located=[1, 2], positions=[0.1, 0.1, 0.2, 0.2])


def load() -> float:
    return round(os.getloadavg()[0], 1)


# -- lockstep -----------------------------------------------------------------------------------


def episode(robots: int, steps: int, out: Path, secure: bool) -> dict[str, Any]:
    """One ``swarmrt up``; its steps/s (the sim's, and the clock's steady rate)."""
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    argv = [sys.executable, "-m", "swarmrt.runtime.cli", "up", "--robots", str(robots),
            "--steps", str(steps), "--env", "A", "--method", "B", "--rerun", "off",
            "--out", str(out), "--json", *(["--secure"] if secure else [])]
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)
    clock: dict[int, float] = {}

    def watch() -> None:
        while not (out / "run.json").exists():
            if proc.poll() is not None:
                return
            time.sleep(0.05)
        info = json.loads((out / "run.json").read_text())
        tls = TlsFiles.from_dir(info["tls"]) if "tls" in info else None
        bus = ZenohBus(info["endpoint"], tls=tls)

        def on_clock(_key: str, payload: bytes) -> None:
            clock.setdefault(codec.decode(payload, "clock")["step"], time.perf_counter())

        bus.subscribe(Keys(info["run_id"]).clock(), on_clock)
        while proc.poll() is None:
            time.sleep(0.1)
        bus.close()

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    stdout, _ = proc.communicate()
    watcher.join(timeout=10)
    if proc.returncode != 0:
        raise RuntimeError(f"swarmrt up {'--secure ' if secure else ''}exited "
                           f"{proc.returncode}; logs in {out}/logs")
    result = json.loads(stdout)
    skip = [s for s in sorted(clock) if s >= steps // 10]
    steady = None
    if len(skip) > 10:
        steady = round((skip[-1] - skip[0]) / (clock[skip[-1]] - clock[skip[0]]), 1)
    return {"steps_per_second": result["steps_per_second"], "steady_steps_per_second": steady,
            "lost": sum(v["lost"] for v in result["links"].values()), "load": load()}


def lockstep(robots: int, steps: int, repeat: int, work: Path) -> dict[str, Any]:
    """Plain and secure episodes taking turns; the ratio of each pair."""
    runs: dict[str, list[dict[str, Any]]] = {"plain": [], "secure": []}
    for i in range(repeat):
        for mode in ("plain", "secure") if i % 2 == 0 else ("secure", "plain"):
            fig = episode(robots, steps, work / f"{mode}-{i}", mode == "secure")
            runs[mode].append(fig)
            print(f"  {mode:>6} run {i + 1}: {fig['steps_per_second']:6.1f} steps/s "
                  f"(steady {fig['steady_steps_per_second']}), lost {fig['lost']}, "
                  f"load {fig['load']}")
    ratios = [s["steady_steps_per_second"] / p["steady_steps_per_second"]
              for p, s in zip(runs["plain"], runs["secure"], strict=True)
              if s["steady_steps_per_second"] and p["steady_steps_per_second"]]
    return {"robots": robots, "steps": steps, "runs": runs,
            **{f"{mode}_steady_median": round(float(np.median(
                [r["steady_steps_per_second"] or np.nan for r in runs[mode]])), 1)
               for mode in runs},
            "secure_over_plain": [round(r, 3) for r in ratios],
            "secure_over_plain_median": round(float(np.median(ratios)), 3) if ratios else None}


# -- round trip ---------------------------------------------------------------------------------


def _fields(msg: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in msg.items() if k not in ("v", "type")}


def agent(endpoints: dict[str, str], tls: dict[str, TlsFiles | None], stop: Any) -> None:
    """The swarm agent's side: answer each report with a swarm command, as a role would."""
    buses = {}
    for name, endpoint in endpoints.items():
        bus = ZenohBus(endpoint, tls=tls[name])

        def echo(_key: str, payload: bytes, bus: ZenohBus = bus) -> None:
            codec.decode(payload, "report")
            bus.publish(K.swarm_cmd(0), codec.encode("swarm_cmd", **SWARM_CMD))

        bus.subscribe(K.all_reports(), echo)
        buses[name] = bus
    stop.wait()
    for bus in buses.values():
        bus.close()


def robot(endpoints: dict[str, str], tls: dict[str, TlsFiles | None], n: int, out: Any) -> None:
    """The robot's side: time report -> swarm command round trips, variants in turns."""
    pingers = {}
    buses = []
    for name, endpoint in endpoints.items():
        bus, got = ZenohBus(endpoint, tls=tls[name]), threading.Event()

        def on_cmd(_key: str, message: bytes, got: threading.Event = got) -> None:
            codec.decode(message, "swarm_cmd")
            got.set()

        bus.subscribe(K.all_swarm_cmds(), on_cmd)
        pingers[name] = Pinger(lambda bus=bus: bus.publish(
            K.report(0), codec.encode("report", **REPORT)), got)
        buses.append(bus)
    out.put(measure(pingers, n))
    for bus in buses:
        bus.close()


def round_trip(n: int, work: Path) -> dict[str, Any]:
    """Round trips through a plain and a secure router (both hosted here)."""
    keys = work / "rtt-keys"
    pki.issue(keys, robots=1, pool=1, router_hosts=("127.0.0.1",), force=True)
    acl = access_control(RUN, roster(1, 1))
    def secure_router(endpoint: str) -> Router:
        return Router("tls/" + endpoint.removeprefix("tcp/"), pki.tls_of(keys, "router"), acl)

    # free ports, each replaced by another if another process takes it before the router
    with start_router() as plain, on_free_port(secure_router) as secure:
        endpoints = {"plain": plain.endpoint, "secure": secure.endpoint}
        robot_tls = {"plain": None, "secure": pki.tls_of(keys, identity("robot/0"))}
        agent_tls = {"plain": None, "secure": pki.tls_of(keys, identity("swarm-agent/0"))}
        rtts = ping_pong(robot, (endpoints, robot_tls, n), agent, (endpoints, agent_tls),
                         timeout=300)
    figures: dict[str, Any] = {"n": n, "load": load()}
    for name, values in rtts.items():
        p50, p99 = np.percentile(values, [50, 99])
        figures[f"{name}_p50_us"], figures[f"{name}_p99_us"] = round(p50, 1), round(p99, 1)
    figures["secure_over_plain_p50"] = round(figures["secure_p50_us"] / figures["plain_p50_us"],
                                             3)
    figures["secure_over_plain_p99"] = round(figures["secure_p99_us"] / figures["plain_p99_us"],
                                             3)
    return figures


def main() -> None:
    """Both measurements, printed."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=20)
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--repeat", type=int, default=2, help="episodes per mode")
    parser.add_argument("--n", type=int, default=3000, help="timed round trips per variant")
    args = parser.parse_args()
    results: dict[str, Any] = {"bench": "secure", "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="bench-secure-") as tmp:
        work = Path(tmp)
        rtt = round_trip(args.n, work)
        results["round_trip"] = rtt
        for name in ("plain", "secure"):
            print(f"{name:>6}: report -> swarm_cmd round trip p50 {rtt[f'{name}_p50_us']:7.1f} us"
                  f"   p99 {rtt[f'{name}_p99_us']:7.1f} us")
        print(f"secure/plain round trip: p50 x{rtt['secure_over_plain_p50']}  "
              f"p99 x{rtt['secure_over_plain_p99']}  (load {rtt['load']})")
        print(f"lockstep, {args.robots} robots, {args.steps} steps, Method B on A:")
        step = lockstep(args.robots, args.steps, args.repeat, work)
        results["lockstep"] = step
        print(f"steady steps/s: plain {step['plain_steady_median']}, secure "
              f"{step['secure_steady_median']} (medians); secure/plain per pair "
              f"{step['secure_over_plain']}, median x{step['secure_over_plain_median']}")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
