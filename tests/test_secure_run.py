"""A secure run (``swarmrt up --secure``) with a rogue that holds a robot's certificate.

While a small run goes, a raw Zenoh client authenticated as ``robot/1`` (its key stolen; raw
``session.put``, so every message goes to the router) sends plausible forgeries of what it
does not own, each stamped with the coming steps: clocks that end the episode, a plan, another
robot's command, report, done and counters, an obs, a swarm command and statistics, a heal, a
telemetry event. Then it sends test_fuzz.py's garbage on every key of the run, as an
authenticated rogue robot.

- The run completes and its coverage.csv and events.csv are the in-process run's: no forged
  clock moved anyone's step, no forged plan or command steered anyone.
- An operator's session subscribed to the whole run heard none of the forgeries and exactly
  one clock per step.
- Only what the certificate may publish reached anyone: each role counted exactly the kinds of
  garbage sent on robot 1's own keys (``body/1/cmd``, ``body/join``,
  ``radio/robot/1/report``, ``ctl/stats/robot/1``) that it subscribes to, and the robots and
  the telemetry bridge, which hear only keys robot 1 cannot publish, counted nothing.
- ``swarmrt fault show`` reaches the secure run with the operator's certificate from run.json.

A tiny plain run checks that plain mode says it is plain.
"""

from __future__ import annotations

import random
import threading
import time
from collections import defaultdict
from pathlib import Path

import msgpack
import pytest
import zenoh
from test_distributed import Run, no_tracebacks, run_inproc, small_config
from test_fuzz import garbage, receivers_of, valid

from swarmrt.runtime.bus import codec, fields
from swarmrt.runtime.bus.keys import Keys
from swarmrt.runtime.bus.security import identity, may_publish
from swarmrt.runtime.bus.transport import zenoh_config
from swarmrt.runtime.ops import faults, live
from swarmrt.runtime.ops import keys as pki

pytestmark = pytest.mark.slow

N, POOL = 4, 3
STEPS = 500
ROGUE = "robot/1"
FORGED_STEPS = 20


def pack(body: dict) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


def forgeries(keys: Keys, step: int) -> list[tuple[str, bytes]]:
    """Plausible forgeries stamped ``step`` on keys the rogue robot does not own: a valid
    schema, the right ids, a current stamp, contents a genuine run never has."""
    def stamped(msg_type: str, ident: int = 0, **fields) -> bytes:
        return pack({**valid(msg_type, step, ident), **fields})

    return [
        (keys.clock(), stamped("clock", alive=[], final=True)),
        (keys.plan(), stamped("plan", events=[{"step": step, "kind": "branch", "swarm": 0,
                                               "detail": "forged"}])),
        (keys.cmd(2), stamped("cmd", 2, value=0.0123)),
        (keys.report(2), stamped("report", 2, pos=[0.0123, 0.0123])),
        (keys.done("swarm-agent/0"), stamped("done", 0, swarms=[7])),
        (keys.done("system"), stamped("done", role="system", swarms=[7])),
        (keys.role_stats("robot/2"), stamped("role_stats", 2, rejected={"forged": 1})),
        (keys.obs(0), stamped("obs", 0, ir=0.0123)),
        (keys.swarm_cmd(0), stamped("swarm_cmd", 0, heading=0.0123)),
        (keys.swarm_stats(0), stamped("swarm_stats", 0, mean_score=0.0123)),
        (keys.admin("fault"), stamped("fault", action="heal", args={})),
        (keys.telemetry("event"), stamped("event", detail="forged")),
    ]


def wait_for_routes(session: zenoh.Session, run: Run, keys: set[str]) -> None:
    """Wait until ``session`` knows a subscriber of every key in ``keys``: a client session
    learns the routes only after it opens, and a put sent before it knows them is dropped at
    the source (on a loaded machine the garbage went nowhere and nothing was counted)."""
    publishers = [session.declare_publisher(key) for key in sorted(keys)]
    try:
        step = run.step
        while not all(p.matching_status.matching for p in publishers):
            waiting = [str(p.key_expr) for p in publishers if not p.matching_status.matching]
            assert run.step < step + 200, f"no route after 200 steps for {waiting}"
            run.wait_step(run.step + 1)
    finally:
        for p in publishers:
            p.undeclare()


class Observer:
    """Everything the operator's session hears of the run (the whole run subscribed)."""

    def __init__(self, run: Run) -> None:
        self.lock = threading.Lock()
        self.payloads: set[bytes] = set()
        self.clocks: dict[int, set[bytes]] = defaultdict(set)
        self.plans: list[dict] = []
        """Every plan heard (only the system agent may publish one)."""
        self.clock_key, self.plan_key = run.keys.clock(), run.keys.plan()
        run.bus.subscribe(run.keys.everything(), self.on)

    def on(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.payloads.add(payload)
            if key == self.clock_key:
                self.clocks[codec.decode(payload, "clock")["step"]].add(payload)
            elif key == self.plan_key:
                self.plans.append(codec.decode(payload, "plan"))

    def serving(self, first: int, last: int) -> set[int]:
        """The pool agents that served a swarm in every plan stamped first .. last."""
        with self.lock:
            during = [p for p in self.plans if first <= p["step"] <= last]
        assert during, f"no plan heard between steps {first} and {last}"
        return set.intersection(*({e["agent"] for e in p["swarms"]} for p in during))


@pytest.fixture(scope="module")
def rogue_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("secure")
    cfg = small_config(steps=STEPS, robots=N)
    assert cfg["system"]["swarm_agents"] + 1 == POOL
    run = Run(cfg, base / "run", "--secure", "--rerun", "save")
    forged: list[bytes] = []
    try:
        info = run.connect()
        observer = Observer(run)
        keys_dir = Path(info["tls"]).parent
        rogue = zenoh.open(zenoh_config("client", [info["endpoint"]],
                                        tls=pki.tls_of(keys_dir, identity(ROGUE))))
        try:
            now = run.wait_step(30)
            for step in range(now + 1, now + 1 + FORGED_STEPS):
                for key, payload in forgeries(run.keys, step):
                    rogue.put(key, payload)
                    forged.append(payload)
                time.sleep(0.01)
            sent = garbage(run.keys, now, random.Random(1))
            wait_for_routes(rogue, run, {key for family, key, _, _ in sent
                                         if may_publish(identity(ROGUE), run.keys.run_id, key)})
            for _family, key, _kind, payload in sent:  # a put drops under congestion: block
                rogue.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            at_end = run.step
            shown = faults.command(live.locate(run.out), "show", {})  # run.json's certificate
        finally:
            rogue.close()
        code = run.wait()
    finally:
        run.stop()
    run_inproc(cfg, base / "inproc")
    return run, code, sent, forged, observer, shown, base, (now, at_end)


def test_the_secure_run_completes_and_is_the_clean_run(rogue_run):
    run, code, _, _, _, _, base, (now, at_end) = rogue_run
    assert code == 0, run.stderr.read_text()
    assert at_end < STEPS - 1, f"the rogue's messages went out after the run ({now}..{at_end})"
    assert run.info["endpoint"].startswith("tls/")
    result = run.result()
    assert not result["partial"] and result["steps"] == STEPS
    assert result["failed_robots"] == []
    no_tracebacks(run.logs())
    assert "secure: TLS with client certificates" in run.log("router")
    assert "plain mode" not in run.stderr.read_text()
    assert (run.out / "coverage.csv").read_text() == (base / "inproc" / "coverage.csv").read_text()
    assert (run.out / "events.csv").read_text() == (base / "inproc" / "events.csv").read_text()


def test_no_forgery_reached_anyone_and_every_step_had_one_clock(rogue_run):
    run, _, _, forged, observer, _, _, _ = rogue_run
    with observer.lock:
        heard = set(observer.payloads)
        clocks = dict(observer.clocks)
    assert len(forged) == 12 * FORGED_STEPS
    assert heard.isdisjoint(forged), "a forged message got through the router"
    steps = sorted(clocks)  # every step from before the rogue started, and the final clock
    assert steps[0] <= 30 and steps == list(range(steps[0], STEPS + 1))
    assert all(len(copies) == 1 for copies in clocks.values()), \
        {s: len(c) for s, c in clocks.items() if len(c) > 1}
    finals = [s for s, copies in clocks.items()
              if codec.decode(next(iter(copies)), "clock")["final"]]
    assert finals == [STEPS]
    assert "forged" not in (run.out / "events.csv").read_text()


def test_only_what_the_rogue_may_publish_was_counted_and_robots_heard_nothing(rogue_run):
    run, _, sent, _, observer, _, _, (now, at_end) = rogue_run
    rogue = identity(ROGUE)
    serving = observer.serving(now - 1, at_end + 1)
    assert serving, "no pool agent served a swarm all the time the garbage went out"
    want: dict[str, set[str]] = defaultdict(set)
    reports: set[str] = set()  # what went to robot 1's report key
    reached = set()
    for family, key, kind, _payload in sent:
        if may_publish(rogue, run.keys.run_id, key):
            reached.add(family)
            if kind:
                for role in receivers_of(family, serving):
                    want[role].add(kind)
                if family == "report":
                    reports.add(kind)
    assert reached == {"cmd", "report", "join", "role_stats"}
    rejected = run.result()["rejected"]
    idle = {f"swarm-agent/{k}" for k in range(POOL)} - {f"swarm-agent/{k}" for k in serving}
    for role, got in rejected.items():
        counted = {k for k, n in got.items() if n > 0}
        assert counted <= set(fields.KINDS)
        if role in idle:
            # an agent serving no swarm hears the reports only around decision steps
            assert counted <= reports, (role, sorted(reports), got)
            continue
        # exactly: every kind sent on robot 1's own keys, and nothing from anywhere else
        assert counted == want.get(role, set()), (role, sorted(want.get(role, set())), got)
    for i in range(N):
        assert rejected[f"robot/{i}"] == {}, rejected[f"robot/{i}"]
    assert "rejected a message" not in run.log("telemetry")


def test_the_operator_reaches_the_secure_run(rogue_run):
    _, _, _, _, _, shown, _, _ = rogue_run
    assert shown["accepted"] and shown["action"] == "show" and shown["rules"] == []


def test_plain_mode_says_it_is_plain(tmp_path):
    run = Run(small_config(steps=5, robots=1), tmp_path / "plain")
    try:
        assert run.wait() == 0, run.stderr.read_text()
    finally:
        run.stop()
    assert "plain mode: any local process can join this run" in run.stderr.read_text()
    assert "plain mode: no TLS and no access control" in run.log("router")


def test_in_plain_mode_the_same_forgeries_are_obeyed(tmp_path):
    """The control of the secure run above: the same forgeries, sent by a client with no
    certificate to a plain run, reach the roles and change the episode (README: in plain
    mode "a plausible forgery ... is obeyed"), so the secure run's clean trajectory is the
    access control's doing, not forgeries too poor to pass the content checks."""
    cfg = small_config(steps=STEPS, robots=N)
    run = Run(cfg, tmp_path / "plain")
    try:
        info = run.connect()
        rogue = zenoh.open(zenoh_config("client", [info["endpoint"]]))
        try:
            run.wait_step(30)
            # a put sent before the session knows a key's subscribers goes nowhere
            wait_for_routes(rogue, run, {run.keys.clock(), run.keys.plan(), run.keys.cmd(2)})
            now = run.step
            for step in range(now + 1, now + 1 + FORGED_STEPS):
                for key, payload in forgeries(run.keys, step):
                    rogue.put(key, payload)
                time.sleep(0.01)
        finally:
            rogue.close()
        run.wait()
    finally:
        run.stop()
    run_inproc(cfg, tmp_path / "inproc")
    assert (run.out / "coverage.csv").read_text() != \
        (tmp_path / "inproc" / "coverage.csv").read_text(), "no forgery changed the episode"
