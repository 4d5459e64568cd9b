"""The distributed runtime's figures (issue 13's table), each beside its in-run reference.

1. Round trip of a ``report`` through a router: the runtime as a role uses it (the node's one
   receive path: ZenohBus callback -> queue -> the role's thread in Node.wait; decoded,
   validated, re-encoded and published by the echo) vs raw zenoh-python echoing bytes on its
   callback thread, in two processes taking turns in blocks (``Pinger`` of bench_transport.py).
   Goal <= 1.25x. Two more variants split the difference: raw bytes echoed from a Python
   thread the callback hands them to by a queue (the handoff), and the same thread decoding
   and re-encoding the report, decoded again at the pinger (the codec); the rest is the node.
2. The in-run reference: a minimal lockstep with empty logic over its own router (a sim, N
   robot processes, one swarm agent; zenoh-python, msgpack, no validation), its steps/s and
   its CPU per step (every process and the router), at N = 20 and N = 100.
3. ``swarmrt up`` (router, sim, system agent, swarm-agent pool, N robot processes, no
   telemetry) with 20 and with 100 robots, Method B on Environment A: lockstep steps/s (the
   sim's own over the episode, and the steady rate of its clock as a client hears it after the
   first 10% of the steps; goals >= 250 and >= 30), CPU ms per step per role and per robot
   thread from /proc (goal <= 8 ms at 20), VmRSS of every robot process mid-run (goal <= 45
   MB), seconds from launching to step 0 (goal <= 5 s), the lockstep label, and a ``py-spy``
   split of the sim's, a robot's and a swarm agent's main thread.

Prints human lines, the table (before / now / target / reference) and, last, one JSON line
``{"bench": "runtime", ...}``. The machine is shared: the load average is printed with each
figure, and each figure should be read against its reference from the same run.

Run: ``.venv/bin/python bench/bench_runtime.py [--steps 600] [--big-steps 120] [--skip-big]``.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import multiprocessing
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_transport import REPORT, Pinger, measure, ping_pong  # noqa: E402

from swarmrt.runtime.bus import codec  # noqa: E402
from swarmrt.runtime.bus.keys import Keys  # noqa: E402
from swarmrt.runtime.bus.node import Node  # noqa: E402
from swarmrt.runtime.bus.transport import (  # noqa: E402
    ZenohBus,
    express_default,
    start_router,
    zenoh_config,
)
from swarmrt.runtime.config import load as load_config  # noqa: E402

PY_SPY = Path(sys.executable).with_name("py-spy")


def load() -> float:
    return round(os.getloadavg()[0], 1)


# -- a run --------------------------------------------------------------------------------------


def vm_rss_mb(pid: int) -> float | None:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    return int(status.split("VmRSS:")[1].split()[0]) / 1024


def profile(pid: int, seconds: float, out: Path) -> Path | None:
    """``py-spy record`` of one process, raw collapsed stacks (with idle frames)."""
    if not PY_SPY.exists():
        print(f"bench_runtime: no {PY_SPY} (the dev extra installs it): no main-thread samples",
              file=sys.stderr)
        return None
    subprocess.run([str(PY_SPY), "record", "--pid", str(pid), "--duration", str(int(seconds)),
                    "--rate", "200", "--idle", "--format", "raw", "--output", str(out),
                    "--nonblocking"], capture_output=True, text=True, timeout=seconds + 60)
    return out if out.exists() else None


def run_processes(run_id: str, endpoint: str) -> dict[int, str]:
    """pid -> role (sim, robot, swarm-agent, system-agent, router) of a run's processes."""
    out = subprocess.run(["ps", "-ww", "-eo", "pid=,args="], capture_output=True, text=True,
                         check=True).stdout
    procs = {}
    for line in out.splitlines():
        pid, _, args = line.strip().partition(" ")
        argv = args.split()
        if (run_id in args or endpoint in args) and "swarmrt.runtime.cli" in argv:
            procs[int(pid)] = argv[argv.index("swarmrt.runtime.cli") + 1]
    return procs


def cpu_seconds(pid: int, task: str = "") -> float:
    """utime + stime of a process (or of one of its threads)."""
    try:
        path = f"/proc/{pid}/task/{task}/stat" if task else f"/proc/{pid}/stat"
        fields = Path(path).read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def threads(pid: int) -> dict[str, str]:
    """thread id -> name of a process's threads (main: the process's own name)."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            out[task.name] = "main" if task.name == str(pid) else \
                (task / "comm").read_text().strip()
    return out


THREAD_KINDS = {"main": "main thread", "python": "Python callback threads",
                "rx": "Zenoh rx", "tx": "Zenoh tx", "net": "Zenoh net", "app": "Zenoh app"}


def cpu_window(procs: dict[int, str], clock: dict[int, float], seconds: float
               ) -> dict[str, Any]:
    """CPU ms per lockstep step per role (whole class and per process) over ``seconds``,
    and the robots' split by thread (mean per robot; /proc counts in 10 ms ticks, so one
    robot alone is too coarse)."""
    robots = [p for p, r in procs.items() if r == "robot"]
    names = {p: threads(p) for p in robots}
    before = {p: cpu_seconds(p) for p in procs}
    tbefore = {(p, t): cpu_seconds(p, t) for p in robots for t in names[p]}
    s0 = max(clock)
    time.sleep(seconds)
    s1 = max(clock)
    n = max(1, s1 - s0)
    ended = [p for p in procs if not Path(f"/proc/{p}").exists()]
    if ended:  # an ended process reads as 0 s: the split would be negative
        print(f"bench_runtime: {len(ended)} role process(es) ended inside the {seconds:g}-s CPU "
              "window: no CPU split for this run (give it more --steps)", file=sys.stderr)
        return {}
    per: dict[str, list[float]] = collections.defaultdict(list)
    for p, role in procs.items():
        per[role].append((cpu_seconds(p) - before[p]) * 1000 / n)
    split: collections.Counter[str] = collections.Counter()
    for (p, t), start in tbefore.items():
        kind = THREAD_KINDS.get(names[p][t].split("-")[0], names[p][t])
        split[kind] += (cpu_seconds(p, t) - start) * 1000 / n / max(1, len(robots))
    total = sum(sum(v) for v in per.values())
    return {"steps": n, "total_ms": round(total, 2),
            "cores_bound_steps_per_second": round(os.cpu_count() * 1000 / total, 1)
            if total else None,
            "roles": {r: {"processes": len(v), "ms": round(sum(v), 2),
                          "ms_each": round(sum(v) / len(v), 3)} for r, v in
                      sorted(per.items(), key=lambda kv: -sum(kv[1]))},
            "robot_threads_ms": {k: round(v, 3) for k, v in split.most_common() if v > 0}}


CATEGORIES = [  # (name, any of these in the stack) - first match wins
    ("world step (sim)", ("World.step", "step_worlds")),
    ("decisions (role kernels)", ("RobotRole.step", "SwarmAgentRole.step", "robot_step",
                                  "swarm_step", "SystemAgentRole.step")),
    ("receive: decode + check + store", ("Mailbox.handler", "Rejections.decode")),
    ("encode + validate", ("codec.py", "typed.py", "reference.py")),
    ("publish (zenoh put)", ("ZenohBus.publish", "put (")),
    ("record + telemetry frame (sim)", ("_snapshot", "_telemetry", "frame_message",
                                        "explored_counts")),
    ("views + accounting", ("Node.see", "View.", "needed_stamp", "account")),
    ("clock bookkeeping", ("Node.clock", "_learn", "forget_before")),
    ("observations (sim)", ("obs_message",)),
    ("receive path (queue)", ("Node.pump", "Node.on")),
]


def breakdown(path: Path | None) -> dict[str, float]:
    """Share of the main thread's samples per category; "waiting" is the main thread blocked
    in its one receive queue (Node.pump's get, the leaf frame)."""
    if path is None:
        return {}
    counts: collections.Counter[str] = collections.Counter()
    for line in path.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        frames = stack.split(";")
        if frames[0].startswith("Thread._bootstrap"):  # Zenoh's callback threads
            continue
        name = "other"
        if frames[-1].startswith("Node.pump"):
            name = "waiting for messages"
        else:
            for cat, marks in CATEGORIES:
                if any(m in f for f in frames for m in marks):
                    name = cat
                    break
        counts[name] += int(n)
    total = sum(counts.values()) or 1
    return {k: round(100 * v / total, 1) for k, v in counts.most_common()}


def run(robots: int, steps: int, out: Path, spy: bool) -> dict[str, Any]:
    """One ``swarmrt up``; returns its figures."""
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    launched = time.time()
    proc = subprocess.Popen([sys.executable, "-m", "swarmrt.runtime.cli", "up",
                             "--robots", str(robots),
                             "--steps", str(steps), "--env", "A", "--method", "B",
                             "--rerun", "off", "--out", str(out), "--json"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    rss: list[float] = []
    clock: dict[int, float] = {}
    profiles: dict[str, Path | None] = {}
    cpu: dict[str, Any] = {}

    def watch() -> None:
        while not (out / "run.json").exists():
            if proc.poll() is not None:
                return
            time.sleep(0.05)
        info = json.loads((out / "run.json").read_text())
        bus = ZenohBus(info["endpoint"])

        def on_clock(_key: str, payload: bytes) -> None:
            clock.setdefault(codec.decode(payload, "clock")["step"], time.perf_counter())

        bus.subscribe(Keys(info["run_id"]).clock(), on_clock)
        while len(clock) < max(5, steps // 5) and proc.poll() is None:
            time.sleep(0.05)
        procs = run_processes(info["run_id"], info["endpoint"])
        sizes = [s for s in map(vm_rss_mb, [p for p, r in procs.items() if r == "robot"])
                 if s is not None]
        if len(sizes) == robots:
            rss[:] = sizes
        if proc.poll() is None:
            cpu.update(cpu_window(procs, clock, 4.0))
        if spy and proc.poll() is None:
            picks = {role: next((p for p, r in procs.items() if r == role), None)
                     for role in ("sim", "robot", "swarm-agent")}
            workers = [threading.Thread(target=lambda k=k, p=p: profiles.__setitem__(
                k, profile(p, 3, out / f"{k}.spy"))) for k, p in picks.items() if p]
            for w in workers:
                w.start()
            for w in workers:
                w.join()
        while proc.poll() is None:
            time.sleep(0.1)
        bus.close()

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    stdout, _ = proc.communicate()
    watcher.join(timeout=10)
    result = json.loads(stdout)
    stamps = sorted(clock)
    skip = [s for s in stamps if s >= steps // 10]
    steady = None
    if len(skip) > 10:
        steady = round((skip[-1] - skip[0]) / (clock[skip[-1]] - clock[skip[0]]), 1)
    return {
        "robots": robots, "steps": steps, "load": load(),
        "steps_per_second": result["steps_per_second"], "steady_steps_per_second": steady,
        "up_to_first_step_s": round(result["started_at"] - launched, 2)
        if "started_at" in result else None,
        "launcher_startup_s": result.get("startup_seconds"),
        "robot_rss_mb_median": round(float(np.median(rss)), 1) if rss else None,
        "robot_rss_mb_max": round(max(rss), 1) if rss else None,
        "lost": sum(v["lost"] for v in result["links"].values()),
        "lockstep": result.get("lockstep"),
        "cpu_per_step": cpu,
        "sim_profile": breakdown(profiles.get("sim")),
        "robot_profile": breakdown(profiles.get("robot")),
        "swarm-agent_profile": breakdown(profiles.get("swarm-agent")),
    }


# -- the in-run reference: a minimal lockstep with empty logic --------------------------------

MINI = "swarmrt/minimal"
"""Key prefix of the minimal lockstep (its own keys, below the run prefix shape we use)."""


def _session(endpoint: str, patience: float = 30.0) -> Any:
    """A zenoh-python client session of the router at ``endpoint`` (retrying while it starts)."""
    import zenoh

    zenoh.init_log_from_env_or("error")
    deadline = time.monotonic() + patience
    while True:
        try:
            return zenoh.open(zenoh_config("client", [endpoint]))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def _publisher(session: Any, key: str) -> Any:
    """A publisher as ZenohBus declares one: reliable, blocking under congestion, express or
    batched as SWARMRT_EXPRESS says."""
    import zenoh

    return session.declare_publisher(key, express=express_default(),
                                     congestion_control=zenoh.CongestionControl.BLOCK)


def _mini_robot(endpoint: str, rid: int) -> None:
    """A robot with empty logic: on obs(t), publish report(t) and cmd(t) (msgpack maps)."""
    import msgpack
    import zenoh

    session = _session(endpoint)
    report = _publisher(session, f"{MINI}/radio/robot/{rid}/report")
    cmd = _publisher(session, f"{MINI}/body/{rid}/cmd")
    session.declare_subscriber(f"{MINI}/sim/clock", lambda _s: None)
    session.declare_subscriber(f"{MINI}/radio/swarm/*/cmd", lambda _s: None)
    obs = session.declare_subscriber(f"{MINI}/body/{rid}/obs", zenoh.handlers.FifoChannel(64))
    for sample in obs:
        t = msgpack.unpackb(sample.payload.to_bytes())["step"]
        if t < 0:
            break
        report.put(msgpack.packb({"step": t, "robot": rid, "role": 1, "pos": [0.1, 0.2]}))
        cmd.put(msgpack.packb({"step": t, "robot": rid, "kind": 2, "value": 0.0}))
    session.close()


def _mini_agent(endpoint: str) -> None:
    """One swarm agent with empty logic: hears every report; on clock(t), publishes its
    swarm's cmd(t) and done(t)."""
    import msgpack
    import zenoh

    session = _session(endpoint)
    cmd = _publisher(session, f"{MINI}/radio/swarm/0/cmd")
    done = _publisher(session, f"{MINI}/body/agent/cmd")
    session.declare_subscriber(f"{MINI}/radio/robot/*/report", lambda _s: None)
    clock = session.declare_subscriber(f"{MINI}/sim/clock", zenoh.handlers.FifoChannel(64))
    for sample in clock:
        t = msgpack.unpackb(sample.payload.to_bytes())["step"]
        if t < 0:
            break
        cmd.put(msgpack.packb({"step": t, "swarm": 0, "heading": 0.0, "members": [0, 1]}))
        done.put(msgpack.packb({"step": t, "role": "swarm-agent/0"}))
    session.close()


def _mini_sim(endpoint: str, robots: int, steps: int, warm: int, out: Any) -> None:
    """The sim with empty logic: per step, clock(t) and every obs(t), then wait for every
    robot's cmd(t) and the agent's done(t). Puts ("warm", t) and ("done", steps/s)."""
    import msgpack
    import zenoh

    session = _session(endpoint)
    clock = _publisher(session, f"{MINI}/sim/clock")
    obs = [_publisher(session, f"{MINI}/body/{i}/obs")
           for i in range(robots)]
    cmds = session.declare_subscriber(f"{MINI}/body/*/cmd", zenoh.handlers.FifoChannel(4096))
    started = 0.0
    for t in range(warm + steps):
        if t == warm:
            out.put(("warm", t))
            started = time.perf_counter()
        clock.put(msgpack.packb({"step": t, "alive": list(range(robots)), "final": False}))
        for i, pub in enumerate(obs):
            pub.put(msgpack.packb({"step": t, "robot": i, "ir": None, "collided": False}))
        got: set[int] = set()
        asked = time.monotonic()
        while len(got) < robots + 1:
            sample = cmds.recv() if t >= warm else cmds.try_recv()
            if sample is None:  # warming up: a route may not be in place yet; ask again
                if time.monotonic() - asked > 0.5:
                    asked = time.monotonic()
                    clock.put(msgpack.packb({"step": t}))
                    for i, pub in enumerate(obs):
                        pub.put(msgpack.packb({"step": t, "robot": i}))
                time.sleep(0.001)
                continue
            msg = msgpack.unpackb(sample.payload.to_bytes())
            if msg["step"] == t:
                got.add(msg.get("robot", -1))
    out.put(("done", round(steps / (time.perf_counter() - started), 1)))
    for pub in obs:
        pub.put(msgpack.packb({"step": -1}))
    clock.put(msgpack.packb({"step": -1}))
    time.sleep(0.2)
    session.close()


def minimal_lockstep(robots: int, steps: int, warm: int = 50) -> dict[str, Any]:
    """Steps/s and CPU per step of the minimal lockstep over its own router in this process
    (router, sim, N robot processes, one swarm agent; msgpack; empty logic)."""
    ctx = multiprocessing.get_context("spawn")
    with start_router() as router:
        out = ctx.Queue()
        procs = [ctx.Process(target=_mini_robot, args=(router.endpoint, i))
                 for i in range(robots)]
        procs.append(ctx.Process(target=_mini_agent, args=(router.endpoint,)))
        procs.append(ctx.Process(target=_mini_sim,
                                 args=(router.endpoint, robots, steps, warm, out)))
        for p in procs:
            p.start()
        try:
            out.get(timeout=600)  # warm: every route is in place
            pids = [os.getpid()] + [p.pid for p in procs]
            before = sum(cpu_seconds(pid) for pid in pids)
            rate = out.get(timeout=600)[1]
            used = sum(cpu_seconds(pid) for pid in pids) - before
        finally:
            for p in procs:
                p.join(10)
                if p.is_alive():
                    p.kill()
    return {"robots": robots, "steps": steps, "steps_per_second": rate,
            "cpu_ms_per_step": round(used * 1000 / steps, 2), "load": load()}


# -- round trip ---------------------------------------------------------------------------------

KEYS = Keys("bench")
RAW_PING, RAW_PONG = KEYS.telemetry("raw/ping"), KEYS.telemetry("raw/pong")
HAND_PING, HAND_PONG = KEYS.telemetry("handoff/ping"), KEYS.telemetry("handoff/pong")
CODEC_PING, CODEC_PONG = KEYS.telemetry("codec/ping"), KEYS.telemetry("codec/pong")
BUS_PING, BUS_PONG = KEYS.report(0), KEYS.report(1)


def _fields(msg: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in msg.items() if k not in ("v", "type")}


def _echo_report(payload: bytes) -> bytes:
    """A report decoded and validated, then encoded again, as a role echoes it."""
    return codec.encode("report", **_fields(codec.decode(payload, "report")))


def _node(endpoint: str, name: str) -> Node:
    return Node(name, "bench", load_config(), body=endpoint)


def pong(endpoint: str, stop: Any) -> None:
    """Echo raw pings as bytes (zenoh-python, on its callback thread); echo runtime pings as a
    role does: through the node's one receive path to the main thread, decoded and validated,
    re-encoded and published."""
    session = _session(endpoint)
    raw_pub = session.declare_publisher(RAW_PONG)
    session.declare_subscriber(RAW_PING, lambda sample: raw_pub.put(sample.payload))
    _handoff_echo(session, stop, HAND_PING, HAND_PONG, codec_too=False)
    _handoff_echo(session, stop, CODEC_PING, CODEC_PONG, codec_too=True)
    node = _node(endpoint, "pong")
    node.on(BUS_PING, lambda _k, p: node.bus.publish(BUS_PONG, _echo_report(p)))
    while not stop.is_set():
        node.pump(0.1)
    node.close(send_stats=False)
    session.close()


def _handoff_echo(session: Any, stop: Any, ping: str, pong: str, codec_too: bool) -> None:
    """Echo pings on ``ping`` to ``pong`` from a Python thread of their own, handed over from
    zenoh's callback thread by a queue, as the node's receive path hands a message to a
    role's thread: raw zenoh-python plus one thread wake-up at the echo; ``codec_too``: the
    thread also decodes and re-encodes the report, as the runtime's echo does."""
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    pub = session.declare_publisher(pong)
    session.declare_subscriber(ping, lambda sample: inbox.put(sample.payload.to_bytes()))

    def relay() -> None:
        while not stop.is_set():
            with contextlib.suppress(queue.Empty):
                payload = inbox.get(timeout=0.1)
                pub.put(_echo_report(payload) if codec_too else payload)

    threading.Thread(target=relay, daemon=True).start()


class NodePinger:
    """A Pinger (bench_transport.py) whose pong is awaited where a role waits: Node.wait."""

    def __init__(self, node: Node) -> None:
        self.node, self.got = node, False

        def on_pong(_key: str, message: bytes) -> None:
            codec.decode(message, "report")
            self.got = True

        node.on(BUS_PONG, on_pong)

    def _one(self, timeout: float) -> bool:
        self.got = False
        self.node.bus.publish(BUS_PING, codec.encode("report", **REPORT))
        return self.node.wait(lambda: self.got, timeout)

    def sync(self) -> None:
        while not self._one(0.1):
            pass

    def round_trips(self, n: int) -> list[float]:
        rtts = []
        for i in range(n):
            start = time.perf_counter()
            if not self._one(2.0):
                raise TimeoutError(f"no pong for ping {i}")
            rtts.append((time.perf_counter() - start) * 1e6)
        return rtts


def ping(endpoint: str, n: int, out: Any) -> None:
    """Raw and runtime round trips in alternating blocks; puts ``{variant: [us, ...]}``."""
    session = _session(endpoint)
    raw_got, payload = threading.Event(), codec.encode("report", **REPORT)
    session.declare_subscriber(RAW_PONG, lambda _s: raw_got.set())
    raw_pub = session.declare_publisher(RAW_PING)
    hand_got, codec_got = threading.Event(), threading.Event()
    session.declare_subscriber(HAND_PONG, lambda _s: hand_got.set())
    hand_pub = session.declare_publisher(HAND_PING)

    def on_codec_pong(sample: Any) -> None:
        codec.decode(sample.payload.to_bytes(), "report")
        codec_got.set()

    session.declare_subscriber(CODEC_PONG, on_codec_pong)
    codec_pub = session.declare_publisher(CODEC_PING)
    node = _node(endpoint, "ping")
    pingers = {"raw": Pinger(lambda: raw_pub.put(payload), raw_got),
               "handoff": Pinger(lambda: hand_pub.put(payload), hand_got),
               "codec": Pinger(lambda: codec_pub.put(payload), codec_got),
               "bus": NodePinger(node)}
    out.put(measure(pingers, n, drain=lambda: node.pump(0.0)))
    node.close(send_stats=False)
    session.close()


def round_trip(n: int) -> dict[str, float]:
    with start_router() as router:
        rtts = ping_pong(ping, (router.endpoint, n), pong, (router.endpoint,), timeout=120)
    fig: dict[str, float] = {"n": n, "load": load()}
    for name, values in rtts.items():
        fig[f"{name}_p50_us"], fig[f"{name}_p99_us"] = (
            round(float(x), 1) for x in np.percentile(values, [50, 99]))
    fig["ratio_p50"] = round(fig["bus_p50_us"] / fig["raw_p50_us"], 2)
    fig["ratio_p99"] = round(fig["bus_p99_us"] / fig["raw_p99_us"], 2)
    fig["handoff_extra_p50_us"] = round(fig["handoff_p50_us"] - fig["raw_p50_us"], 1)
    fig["codec_extra_p50_us"] = round(fig["codec_p50_us"] - fig["handoff_p50_us"], 1)
    fig["node_extra_p50_us"] = round(fig["bus_p50_us"] - fig["codec_p50_us"], 1)
    start = time.perf_counter()
    for _ in range(5000):
        codec.decode(codec.encode("report", **REPORT), "report")
    fig["codec_us"] = round((time.perf_counter() - start) / 5000 * 1e6, 1)
    return fig


# -- main ---------------------------------------------------------------------------------------


BEFORE = {  # issue 13's "now", measured on this machine before this work
    "steps_20": 12.6, "steps_100": 3.2, "cpu_ms_20": 128.0, "startup_20": 21.7,
    "startup_100": 34.0, "ratio_p50": 1.59, "rss": 59.0}


def describe(f: dict[str, Any], goal: float, ref: dict[str, Any] | None) -> str:
    met = "met" if f["steps_per_second"] >= goal else "NOT met"
    bound = f"{ref['steps_per_second']} steps/s, {ref['cpu_ms_per_step']} ms CPU/step" \
        if ref else "not measured"
    lines = [
        f"{f['robots']} robot processes, {f['steps']} steps: {f['steps_per_second']} lockstep "
        f"steps/s (sim, whole episode), {f['steady_steps_per_second']} steady (clock) - goal "
        f">= {goal:g} {met}; minimal lockstep with empty logic in this run: {bound}; "
        f"lockstep {f['lockstep']}; load {f['load']}",
        f"  startup: {f['up_to_first_step_s']} s from `swarmrt up` to step 0 (launcher: "
        f"{f['launcher_startup_s']} s); robot RSS median {f['robot_rss_mb_median']} MB, max "
        f"{f['robot_rss_mb_max']} MB (goal <= 45); messages lost {f['lost']}",
    ]
    cpu = f["cpu_per_step"]
    if cpu:
        roles = ", ".join(f"{r} x{v['processes']} {v['ms']} ms ({v['ms_each']} each)"
                          for r, v in cpu["roles"].items())
        lines.append(f"  CPU per step (over {cpu['steps']} steps): {cpu['total_ms']} ms = "
                     f"{roles}; so at most {cpu['cores_bound_steps_per_second']} steps/s on "
                     f"{os.cpu_count()} idle cores")
        lines.append("  a robot's CPU per step by thread (mean of all): " + ", ".join(
            f"{k} {v} ms" for k, v in cpu["robot_threads_ms"].items()))
    for who in ("sim", "robot", "swarm-agent"):
        if f.get(f"{who}_profile"):
            parts = ", ".join(f"{k} {v}%" for k, v in f[f"{who}_profile"].items())
            lines.append(f"  {who} main thread (py-spy, 3 s, waiting included): {parts}")
    return "\n".join(lines)


def table(rt: dict[str, Any], runs: dict[int, dict[str, Any]],
          refs: dict[int, dict[str, Any]]) -> str:
    """The issue's table: before, now, target, and this run's reference."""
    def get(n: int, *path: str) -> Any:
        value: Any = runs.get(n)
        for k in path:
            value = value.get(k) if isinstance(value, dict) else None
        return "-" if value is None else value

    def ref(n: int, key: str) -> Any:
        return refs[n][key] if n in refs else "-"

    rows = [
        ("lockstep steps/s, 20 robot processes", BEFORE["steps_20"],
         get(20, "steady_steps_per_second"), ">= 250", f"minimal {ref(20, 'steps_per_second')}"),
        ("lockstep steps/s, 100 robot processes", BEFORE["steps_100"],
         get(100, "steady_steps_per_second"), ">= 30", f"minimal {ref(100, 'steps_per_second')}"),
        ("CPU per step, 20 robots [ms]", BEFORE["cpu_ms_20"], get(20, "cpu_per_step", "total_ms"),
         "<= 8", f"minimal {ref(20, 'cpu_ms_per_step')}"),
        ("`swarmrt up` to step 0, 20 robots [s]", BEFORE["startup_20"],
         get(20, "up_to_first_step_s"), "<= 5", ""),
        ("`swarmrt up` to step 0, 100 robots [s]", BEFORE["startup_100"],
         get(100, "up_to_first_step_s"), "", ""),
        ("report round trip, runtime / raw zenoh-python (p50)", BEFORE["ratio_p50"],
         rt["ratio_p50"], "<= 1.25", f"raw {rt['raw_p50_us']} us, runtime {rt['bus_p50_us']} us"),
        ("RSS per robot process [MB]", BEFORE["rss"], get(20, "robot_rss_mb_median"), "<= 45", ""),
    ]
    out = ["| figure | before | now | target | in-run reference |", "|---|---|---|---|---|"]
    out += [f"| {a} | {b} | {c} | {d} | {e} |" for a, b, c, d, e in rows]
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=600, help="steps of the 20-robot run")
    p.add_argument("--big-steps", type=int, default=120, help="steps of the 100-robot run")
    p.add_argument("--skip-big", action="store_true", help="no 100-robot run")
    p.add_argument("--n", type=int, default=2000, help="timed round trips per variant")
    p.add_argument("--no-profile", action="store_true", help="no py-spy")
    args = p.parse_args()
    signal.signal(signal.SIGINT, signal.default_int_handler)
    tmp = Path(tempfile.mkdtemp(prefix="swarmrt-bench-runtime-"))
    print(f"load average at start: {load()} ({os.cpu_count()} CPUs)")
    rt = round_trip(args.n)
    print(f"round trip of a report via a router: runtime (node receive path + codec) p50 "
          f"{rt['bus_p50_us']} us, p99 {rt['bus_p99_us']} us; raw zenoh-python p50 "
          f"{rt['raw_p50_us']} us, p99 {rt['raw_p99_us']} us; ratio x{rt['ratio_p50']} (p50), "
          f"x{rt['ratio_p99']} (p99) - goal <= 1.25; codec encode+decode {rt['codec_us']} us; "
          f"load {rt['load']}")
    print(f"  the runtime's extra p50, step by step: the echo's thread handoff (raw bytes "
          f"handed to a Python thread by a queue, p50 {rt['handoff_p50_us']} us) "
          f"{rt['handoff_extra_p50_us']} us; the codec at both ends (p50 {rt['codec_p50_us']} "
          f"us) {rt['codec_extra_p50_us']} us more; the node (its receive path and checks on "
          f"both ends, its wait at the pinger) {rt['node_extra_p50_us']} us more")
    sizes = [(20, args.steps, 250)] + ([] if args.skip_big else [(100, args.big_steps, 30)])
    refs, runs = {}, {}
    for robots, steps, goal in sizes:
        refs[robots] = minimal_lockstep(robots, max(100, steps // 2))
        print(f"minimal lockstep, {robots} robots, empty logic: "
              f"{refs[robots]['steps_per_second']} steps/s, {refs[robots]['cpu_ms_per_step']} "
              f"ms CPU per step (every process and the router); load {refs[robots]['load']}")
        runs[robots] = run(robots, steps, tmp / f"r{robots}", spy=not args.no_profile)
        print(describe(runs[robots], goal, refs[robots]))
    shutil.rmtree(tmp, ignore_errors=True)
    print(table(rt, runs, refs))
    print(json.dumps({"bench": "runtime", "round_trip": rt, "minimal": list(refs.values()),
                      "runs": list(runs.values())}))


if __name__ == "__main__":
    main()
