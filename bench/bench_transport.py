"""Round trip through a Zenoh router: raw zenoh-python vs ZenohBus + codec.

Two processes (multiprocessing "spawn") play ping and pong through a router hosted by this process;
ping measures the round trip of one message at a time. The raw baseline uses zenoh-python directly
(this benchmark measures Zenoh itself, so it imports it) and echoes the bytes; the bus variant sends
a ``report`` through :class:`swarmrt.runtime.bus.transport.ZenohBus`, and the pong decodes,
validates and re-encodes it (:mod:`swarmrt.runtime.bus.codec`), as a role would. The two variants
take turns in blocks of 100 round trips, so that load from other processes hits both alike. Prints
p50/p99 in microseconds, their ratio, and one JSON line.

Run: ``.venv/bin/python bench/bench_transport.py [--n 3000]``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from swarmrt.runtime.bus import codec
from swarmrt.runtime.bus.keys import Keys
from swarmrt.runtime.bus.transport import ZenohBus, start_router, zenoh_config

KEYS = Keys("bench")
RAW_PING, RAW_PONG = KEYS.telemetry("raw/ping"), KEYS.telemetry("raw/pong")
BUS_PING, BUS_PONG = KEYS.report(0), KEYS.report(1)
REPORT = dict(step=1, robot=0, swarm=0, leader=0, role=1, ready=False, pos=[0.1, 0.2],
              rel_heading=0.3, ir=None, collided=False, odom_kind=0, odom_value=0.05,
              contact=[3, 0.5])
"""A realistic report (the fields of messages.SCHEMAS["report"])."""
WARMUP = 200
BLOCK = 100  # round trips per turn; raw and bus take turns so that load spikes hit both


class Pinger:
    """One way of sending a ping and being told its pong arrived."""

    def __init__(self, send: Callable[[], None], got: threading.Event) -> None:
        self.send, self.got = send, got

    def sync(self) -> None:
        """Ping until pong answers (subscriptions take a moment to reach the router)."""
        while True:
            self.got.clear()
            self.send()
            if self.got.wait(0.1):
                return

    def round_trips(self, n: int) -> list[float]:
        """Time ``n`` round trips, one at a time, in microseconds."""
        rtts = []
        for i in range(n):
            self.got.clear()
            start = time.perf_counter()
            self.send()
            if not self.got.wait(2.0):
                raise TimeoutError(f"no pong for ping {i}")
            rtts.append((time.perf_counter() - start) * 1e6)
        return rtts


def _fields(msg: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in msg.items() if k not in ("v", "type")}


def pong(endpoint: str, stop: Any) -> None:
    """Echo raw pings with zenoh-python, and bus pings by decoding and re-encoding a report."""
    zenoh.init_log_from_env_or("error")
    session = zenoh.open(zenoh_config("client", [endpoint]))
    raw_pub = session.declare_publisher(RAW_PONG)
    session.declare_subscriber(RAW_PING, lambda sample: raw_pub.put(sample.payload))
    bus = ZenohBus(endpoint)

    def echo(_key: str, payload: bytes) -> None:
        msg = codec.decode(payload, "report")
        bus.publish(BUS_PONG, codec.encode("report", **_fields(msg)))

    bus.subscribe(BUS_PING, echo)
    stop.wait()
    bus.close()
    session.close()


def ping(endpoint: str, n: int, out: Any) -> None:
    """Time raw and bus round trips in alternating blocks; put ``{variant: [us, ...]}``."""
    zenoh.init_log_from_env_or("error")
    session = zenoh.open(zenoh_config("client", [endpoint]))
    raw_got, payload = threading.Event(), codec.encode("report", **REPORT)
    session.declare_subscriber(RAW_PONG, lambda _sample: raw_got.set())
    raw_pub = session.declare_publisher(RAW_PING)
    bus, bus_got = ZenohBus(endpoint), threading.Event()

    def on_pong(_key: str, message: bytes) -> None:
        codec.decode(message, "report")
        bus_got.set()

    bus.subscribe(BUS_PONG, on_pong)
    pingers = {"raw": Pinger(lambda: raw_pub.put(payload), raw_got),
               "bus": Pinger(lambda: bus.publish(BUS_PING, codec.encode("report", **REPORT)),
                             bus_got)}
    out.put(measure(pingers, n))
    bus.close()
    session.close()


def measure(pingers: dict[str, Any], n: int, drain=lambda: None) -> dict[str, list[float]]:
    """Synchronise every pinger, let late echoes of the synchronisation drain (``drain``
    collects them where a receive path needs pumping), warm up, then time ``n`` round trips
    per variant in alternating blocks of BLOCK, so that load swings hit every variant alike."""
    for p in pingers.values():
        p.sync()
    time.sleep(0.2)
    drain()
    for p in pingers.values():
        p.round_trips(WARMUP)
    rtts: dict[str, list[float]] = {name: [] for name in pingers}
    for _ in range(max(1, n // BLOCK)):
        for name, p in pingers.items():
            rtts[name] += p.round_trips(BLOCK)
    return rtts


def ping_pong(ping_target, ping_args: tuple, pong_target, pong_args: tuple,
              timeout: float) -> dict[str, np.ndarray]:
    """Run a pong process (``pong_target(*pong_args, stop)``) and a ping process
    (``ping_target(*ping_args, out)``, which puts its round trips on ``out``) in fresh
    interpreters; return the round trips of each variant (us)."""
    ctx = multiprocessing.get_context("spawn")
    stop, out = ctx.Event(), ctx.Queue()
    procs = [ctx.Process(target=pong_target, args=(*pong_args, stop)),
             ctx.Process(target=ping_target, args=(*ping_args, out))]
    for p in procs:
        p.start()
    try:
        return {name: np.array(v) for name, v in out.get(timeout=timeout).items()}
    finally:
        stop.set()
        for p in procs:
            p.join(10)
            if p.is_alive():
                p.kill()


def run_pair(endpoint: str, n: int) -> dict[str, np.ndarray]:
    """Run the ping and pong processes; return the round trips of each variant (us)."""
    return ping_pong(ping, (endpoint, n), pong, (endpoint,), timeout=60)


def codec_cost(repeat: int = 5000) -> float:
    """Microseconds to encode and decode one report in-process."""
    start = time.perf_counter()
    for _ in range(repeat):
        codec.decode(codec.encode("report", **REPORT), "report")
    return (time.perf_counter() - start) / repeat * 1e6


def main() -> None:
    """Run both variants and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3000, help="timed round trips per variant")
    n = parser.parse_args().n
    results: dict[str, Any] = {"bench": "transport", "n": n}
    with start_router() as router:
        rtts = run_pair(router.endpoint, n)
    for name, values in rtts.items():
        p50, p99 = np.percentile(values, [50, 99])
        results.update({f"{name}_p50_us": round(p50, 1), f"{name}_p99_us": round(p99, 1)})
        print(f"{name:>4}: round trip via router  p50 {p50:7.1f} us   p99 {p99:7.1f} us")
    results["ratio_p50"] = round(results["bus_p50_us"] / results["raw_p50_us"], 2)
    results["ratio_p99"] = round(results["bus_p99_us"] / results["raw_p99_us"], 2)
    results["codec_encode_decode_us"] = round(codec_cost(), 1)
    print(f"bus/raw: p50 x{results['ratio_p50']}  p99 x{results['ratio_p99']}   "
          f"(codec encode+decode of a report: {results['codec_encode_decode_us']} us)")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
