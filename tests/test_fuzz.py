"""Garbage on every key a role subscribes to, during a distributed run and at the boundary.

While a small run goes (every role, the telemetry bridge too), a raw Zenoh client of the run's
router publishes, on every key someone subscribes to: random bytes, msgpack that is not a
message, unknown schema versions and types, missing, extra and mistyped fields, NaN and
infinities, numbers out of range, payloads over 64 KiB, unknown robot / swarm / role ids, ids
that disagree with their key, stale and far-future stamps, and random messages of the right
type. The run must complete with no role crashed (no traceback in any log), every role must
count (result.json ``rejected``) each kind of garbage it was sent and log each kind once, and
the trajectory must be the unfuzzed one: coverage.csv and events.csv equal the in-process
run's. (What a *plausible* forgery - valid schema, right ids, a current stamp - can do is
documented in docs/protocol.md; it is not garbage and is not sent here.)

A property test then drives the receiving boundary itself (the mailbox handlers with the
roles' checks) with hypothesis-generated messages: nothing raises, and whatever is stored
passes the schema, the ids and the stamp window.
"""

from __future__ import annotations

import math
import random
import re
import time
from collections import defaultdict

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_distributed import Run, no_tracebacks, run_inproc, small_config

from swarmrt.runtime.bus import codec, fields
from swarmrt.runtime.bus.codec import Rejections
from swarmrt.runtime.bus.keys import Keys
from swarmrt.runtime.bus.messages import MAX_STEP
from swarmrt.runtime.bus.node import Mailbox
from swarmrt.runtime.config import from_dict
from swarmrt.runtime.roles.checks import CHECKED_TYPES, content_check

N, POOL, SECTORS = 4, 3, 8
STEPS = 500


# -- valid messages of every type, for the run's sizes -----------------------------------------


def valid(msg_type: str, step: int, ident: int = 0) -> dict:
    """A valid body of ``msg_type`` stamped ``step``; ``ident``: its robot / swarm id."""
    members = list(range(N))
    bodies = {
        "obs": {"robot": ident, "alive": True, "ir": 0.1, "collided": False, "odom_kind": 0,
                "odom_value": 0.01, "uwb": {"target": 0, "range": 0.3, "bearing": 0.2,
                                            "rel_heading": 0.1}},
        "cmd": {"robot": ident, "kind": 0, "value": 0.01, "uwb_target": 0},
        "report": {"robot": ident, "swarm": 0, "leader": 0, "role": 1, "ready": False,
                   "pos": [0.1, 0.2], "rel_heading": 0.0, "ir": None, "collided": False,
                   "odom_kind": 2, "odom_value": 0.0, "contact": None},
        "swarm_cmd": {"swarm": ident, "leader": 0, "heading": 0.5, "leg": 0.2, "answers": -1,
                      "members": members, "located": [1, 2], "positions": [0.1, 0.1, 0.2, 0.2]},
        "swarm_stats": {"swarm": ident, "leader": 0, "members": members,
                        "sectors": [0, 1, 2, -1], "scores": [0.5, 0.5, 0.5, 0.5],
                        "sector_scores": [0.5] * SECTORS, "mean_score": 0.5,
                        "open": [0.9] * SECTORS, "back": None},
        "plan": {"swarms": [{"swarm": 0, "leader": 0, "members": members, "agent": 0}],
                 "events": [], "thresholds": None},
        "clock": {"alive": members, "reported": members, "swarms": [0], "planned": True,
                  "faults": [], "final": True, "links": None},
        "done": {"role": f"swarm-agent/{ident}", "swarms": [0]},
        "role_stats": {"role": f"robot/{ident}", "links": {}, "rejected": {}},
        "frame": {"sim_time": 1.0, "positions": [0.0, 0.0] * N, "headings": [0.0] * N,
                  "swarm_ids": [0] * N, "leaders": [True] + [False] * (N - 1),
                  "alive": [True] * N, "explored": [1, 2, 3], "scalars": {"x": 1.0}},
        "event": {"kind": "branch", "swarm": 0, "detail": "forged"},
        "fault": {"id": "fuzz", "action": "loss", "args": {"loss": 7.5}},
        "join": {"nonce": "fuzz", "want": ident},
    }
    return {"v": fields.SCHEMA_VERSION, "type": msg_type, "step": step, **bodies[msg_type]}


def pack(body) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


FLOAT_FIELD = {"obs": "ir", "cmd": "value", "report": "odom_value", "swarm_cmd": "heading",
               "swarm_stats": "mean_score", "frame": "sim_time"}


def crafted(msg_type: str, step: int, ident: int = 0) -> list[tuple[str, bytes]]:
    """(kind the receiver must record, payload) for every codec-level kind."""
    good = valid(msg_type, step, ident)
    other = "done" if msg_type != "done" else "plan"
    out = [
        ("malformed", b"\xc1 not msgpack"),
        ("malformed", pack([1, 2, 3])),
        ("version", pack({**good, "v": 99})),
        ("version", pack({k: v for k, v in good.items() if k != "v"})),
        ("type", pack({**good, "type": "no-such-type"})),
        ("type", pack(valid(other, step))),
        ("schema", pack({k: v for k, v in good.items() if k != "step"})),
        ("schema", pack({**good, "extra": 1})),
        ("schema", pack({**good, "step": "twelve"})),
        ("range", pack({**good, "step": -3})),
        ("oversized", pack({**good, "pad": "x" * 4000}) + b"\x00" * (fields.MAX_PAYLOAD + 1)),
    ]
    if msg_type in FLOAT_FIELD:
        for bad in (math.nan, math.inf, -math.inf):
            out.append(("nonfinite", pack({**good, FLOAT_FIELD[msg_type]: bad})))
    return out


def stamped(msg_type: str, now: int, ident: int = 0) -> list[tuple[str, bytes]]:
    """Valid messages stamped long ago and far ahead."""
    return [("stale", pack(valid(msg_type, 0, ident))),
            ("future", pack(valid(msg_type, now + 1000, ident))),
            ("future", pack(valid(msg_type, MAX_STEP, ident)))]


def randoms(rng: random.Random, msg_type: str, count: int) -> list[bytes]:
    """Random bytes, and random maps claiming to be ``msg_type``."""
    def value(depth: int = 0):
        pick = rng.randrange(9 if depth < 2 else 7)
        makers = [lambda: None, lambda: True, lambda: rng.randint(-2**40, 2**40),
                  lambda: rng.uniform(-1e9, 1e9),
                  lambda: "".join(rng.choice("ab/é*") for _ in range(rng.randrange(8))),
                  lambda: math.nan, lambda: rng.randbytes(rng.randrange(16)),
                  lambda: [value(depth + 1) for _ in range(rng.randrange(4))],
                  lambda: {f"k{i}": value(depth + 1) for i in range(rng.randrange(4))}]
        return makers[pick]()

    out = []
    fields = list(valid(msg_type, 1))
    for _ in range(count):
        out.append(rng.randbytes(rng.randrange(1, 200)))
        body = {"v": 1, "type": msg_type, "step": rng.randint(-5, 10**6)}
        for name in rng.sample(fields[3:], k=rng.randrange(len(fields) - 2)):
            body[name] = value()
        out.append(pack(body))
    return out


# -- the fuzzed run --------------------------------------------------------------------------


def receivers_of(family: str, serving: set[int]) -> list[str]:
    """The roles (result.json names) that subscribe to a key family while the garbage goes
    out; ``serving``: the pool agents that served a swarm all that time (an agent that serves
    none hears the reports only around decision steps: runtime/roles/swarm_agent.py)."""
    robots = [f"robot/{i}" for i in range(N)]
    agents = [f"swarm-agent/{k}" for k in range(POOL)]
    return {"obs": robots, "swarm_cmd": robots, "plan": [*robots, *agents, "sim"],
            "clock": [*robots, *agents, "system", "telemetry"],
            "report": [*(f"swarm-agent/{k}" for k in sorted(serving)), "system"],
            "swarm_stats": ["system"],
            "cmd": ["sim"], "join": ["sim"], "done": ["sim"], "role_stats": ["sim"],
            "fault": ["sim"], "net": ["sim"], "frame": ["telemetry"],
            "event": ["telemetry"]}[family]


def garbage(keys: Keys, now: int, rng: random.Random) -> list[tuple[str, str, str, bytes]]:
    """(family, key, expected kind or '', payload) for every subscribed key."""
    out: list[tuple[str, str, str, bytes]] = []

    def add(family: str, key: str, msg_type: str, ident: int = 0, stamps: bool = True,
            extra: tuple = ()) -> None:
        cases = crafted(msg_type, now, ident) + list(extra)
        if stamps:
            cases += stamped(msg_type, now, ident)
        out.extend((family, key, kind, payload) for kind, payload in cases)
        out.extend((family, key, "", payload) for payload in randoms(rng, msg_type, 4))

    for i in range(N):
        other = valid("obs", now, (i + 1) % N)
        unknown = valid("obs", now, i)
        unknown["uwb"] = {**unknown["uwb"], "target": 77}
        add("obs", keys.obs(i), "obs", i,
            extra=(("sender", pack(other)), ("sender", pack(unknown))))
    add("cmd", keys.cmd(1), "cmd", 1,
        extra=(("sender", pack(valid("cmd", now, 2))),
               ("sender", pack({**valid("cmd", now, 1), "uwb_target": 50}))))
    add("cmd", keys.cmd(9), "cmd", 9, stamps=False,
        extra=(("sender", pack(valid("cmd", now, 9))),))
    add("report", keys.report(1), "report", 1,
        extra=(("sender", pack(valid("report", now, 3))),
               ("sender", pack({**valid("report", now, 1), "leader": 40}))))
    add("report", keys.report(12), "report", 12, stamps=False,
        extra=(("sender", pack(valid("report", now, 12))),))
    bad_positions = {**valid("swarm_cmd", now), "positions": [0.1]}
    add("swarm_cmd", keys.swarm_cmd(0), "swarm_cmd", 0,
        extra=(("sender", pack(valid("swarm_cmd", now, 1))),
               ("sender", pack({**valid("swarm_cmd", now), "located": [1, 99]})),
               ("schema", pack(bad_positions))))
    short = {**valid("swarm_stats", now), "sectors": [0]}
    add("swarm_stats", keys.swarm_stats(0), "swarm_stats", 0,
        extra=(("sender", pack(valid("swarm_stats", now, 5))),
               ("sender", pack({**valid("swarm_stats", now), "members": [0, 1, 2, 300]})),
               ("schema", pack(short))))
    stranger = valid("plan", now)
    stranger["swarms"] = [{"swarm": 0, "leader": 0, "members": [0, 1, 99], "agent": 0}]
    no_agent = valid("plan", now)
    no_agent["swarms"] = [{"swarm": 0, "leader": 0, "members": [0, 1], "agent": 17}]
    add("plan", keys.plan(), "plan",
        extra=(("sender", pack(stranger)), ("sender", pack(no_agent))))
    add("clock", keys.clock(), "clock")
    add("join", keys.join(), "join", stamps=False,
        extra=(("schema", pack({**valid("join", 0), "nonce": "a/b"})),
               ("sender", pack(valid("join", 0, 2)))))
    add("done", keys.done("swarm-agent/1"), "done", 1,
        extra=(("sender", pack(valid("done", now, 2))),))
    add("done", keys.done("robot/77"), "done", stamps=False,
        extra=(("sender", pack({**valid("done", now), "role": "robot/77"})),))
    add("role_stats", keys.role_stats("robot/1"), "role_stats", stamps=False,
        extra=(("sender", pack(valid("role_stats", now, 2))),))
    add("role_stats", keys.role_stats("intruder"), "role_stats", stamps=False,
        extra=(("sender", pack({**valid("role_stats", now), "role": "intruder"})),))
    bad_faults = [{"action": "loss", "args": {"loss": 7.5}},
                  {"action": "delay", "args": {}},
                  {"action": "loss", "args": {"loss": 0.5, "duration": [1]}},
                  {"action": "heal", "args": {"kind": "bogus"}}]
    add("fault", keys.admin("fault"), "fault", stamps=False,
        extra=tuple(("schema", pack({**valid("fault", now), **f})) for f in bad_faults))
    # admin/net only records what it is told: nothing valid is sent there
    out.extend(("net", keys.admin("net"), kind, payload)
               for kind, payload in crafted("fault", now))
    inconsistent = {**valid("frame", now), "headings": [0.0]}
    add("frame", keys.telemetry("frame"), "frame", stamps=False,
        extra=(("schema", pack(inconsistent)),))
    add("event", keys.telemetry("event"), "event", stamps=False)
    return out


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory):
    base = tmp_path_factory.mktemp("fuzz")
    cfg = small_config(steps=STEPS, robots=N)
    assert cfg["system"]["swarm_agents"] + 1 == POOL
    run = Run(cfg, base / "run", "--rerun", "save")
    heard: list[bytes] = []  # the plans on the bus: the system agent's, and the garbage
    try:
        run.connect()
        run.bus.subscribe(run.keys.plan(), lambda _key, payload: heard.append(payload))
        now = run.wait_step(30)
        sent = garbage(run.keys, now, random.Random(1))
        started = time.monotonic()
        for _family, key, _kind, payload in sent:
            run.bus.publish(key, payload)
        took = time.monotonic() - started
        at_end = run.step
        code = run.wait()
    finally:
        run.stop()
    ref = run_inproc(cfg, base / "inproc")
    forged = {payload for family, _, _, payload in sent if family == "plan"}
    plans = [codec.decode(p, "plan") for p in heard if p not in forged]
    during = [p for p in plans if now - 1 <= p["step"] <= at_end + 1]
    assert during, f"no plan heard between steps {now} and {at_end}"
    serving = set.intersection(*({e["agent"] for e in p["swarms"]} for p in during))
    assert serving, "no pool agent served a swarm all the time the garbage went out"
    return run, code, sent, ref, base, (now, at_end, took, serving)


def test_fuzzed_run_completes_and_nothing_crashed(fuzzed):
    run, code, sent, _, _, (now, at_end, took, _) = fuzzed
    assert code == 0, run.stderr.read_text()
    assert at_end < STEPS - 1, f"the garbage ({len(sent)} messages, {took:.1f} s) was sent " \
        f"after the run ended (steps {now}..{at_end})"
    result = run.result()
    assert not result["partial"] and result["steps"] == STEPS
    assert result["failed_robots"] == []
    logs = run.logs()
    no_tracebacks(logs)
    assert "telemetry done" in logs["telemetry"]
    assert "telemetry rejected messages" in logs["telemetry"]  # its counts, not in result.json
    assert (run.out / "run.rrd").stat().st_size > 0
    assert "exited with code" not in run.stderr.read_text()


def test_garbage_does_not_change_the_trajectory(fuzzed):
    run, _, _, ref, base, _ = fuzzed
    assert (run.out / "coverage.csv").read_text() == (base / "inproc" / "coverage.csv").read_text()
    assert (run.out / "events.csv").read_text() == (base / "inproc" / "events.csv").read_text()
    assert run.result()["final_exploration_rate"] == ref["final_exploration_rate"]


def _expected(sent, serving: set[int]) -> dict[str, set[str]]:
    want: dict[str, set[str]] = defaultdict(set)
    for family, _key, kind, _payload in sent:
        if kind:
            for role in receivers_of(family, serving):
                want[role].add(kind)
    return want


def test_every_role_counts_every_kind_it_was_sent(fuzzed):
    run, _, sent, _, _, (*_, serving) = fuzzed
    rejected = run.result()["rejected"]
    want = _expected(sent, serving)
    for role, kinds in sorted(want.items()):
        if role == "telemetry":
            continue  # the bridge sends no counters; its log is checked below
        got = rejected.get(role, {})
        missing = kinds - {k for k, n in got.items() if n > 0}
        assert not missing, f"{role} did not count {sorted(missing)}: {got}"
    assert all(set(got) <= set(fields.KINDS) for got in rejected.values())
    # the robots and agents all heard the same garbage clock
    assert {"stale", "future", "version", "oversized"} <= set(rejected["system"])


def _log_name(role: str) -> str:
    return {"system": "system-agent"}.get(role, role.replace("/", "-"))


def test_each_rejection_kind_is_logged_once_per_role(fuzzed):
    run, _, sent, _, _, (*_, serving) = fuzzed
    rejected = dict(run.result()["rejected"])
    tele = set(re.findall(r"further '(\w+)' rejections by telemetry",
                          run.log("telemetry")))
    assert _expected(sent, serving)["telemetry"] <= tele, tele
    for role, kinds in rejected.items():
        log = run.log(_log_name(role))
        for kind, count in kinds.items():
            lines = re.findall(rf"rejected a message.*further '{kind}' rejections by "
                               rf"{re.escape(role)} are counted", log)
            assert len(lines) == 1, (role, kind, count, lines)
        total = len(re.findall(r"rejected a message", log))
        assert total == len(kinds), f"{role} logged {total} rejections for {len(kinds)} kinds"


# -- the boundary itself, under hypothesis ----------------------------------------------------

CFG = from_dict(small_config(robots=N))
KEYS = Keys("fuzz")
BOUNDARY = {  # (key, message type) of every mailbox subscription of the roles
    "obs": (KEYS.obs(1), "obs"), "cmd": (KEYS.cmd(1), "cmd"),
    "report": (KEYS.report(1), "report"), "swarm_cmd": (KEYS.swarm_cmd(0), "swarm_cmd"),
    "swarm_stats": (KEYS.swarm_stats(0), "swarm_stats"), "plan": (KEYS.plan(), "plan"),
}

scalars = st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats() \
    | st.text(max_size=12) | st.binary(max_size=12)
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=5)
                      | st.dictionaries(st.text(max_size=6), inner, max_size=5), max_leaves=20)


@st.composite
def messages(draw):
    """A valid message with some fields replaced, dropped or added at random."""
    family = draw(st.sampled_from(sorted(BOUNDARY)))
    body = valid(BOUNDARY[family][1], draw(st.integers(-3, 60)), 1 if family in
                 ("obs", "cmd", "report") else 0)
    for name in draw(st.lists(st.sampled_from(sorted(body)), max_size=3, unique=True)):
        choice = draw(st.integers(0, 2))
        if choice == 0:
            body.pop(name)
        else:
            body[name] = draw(values)
    if draw(st.booleans()):
        body[draw(st.text(max_size=5))] = draw(values)
    return family, body


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(messages(), st.integers(0, 50))
def test_the_boundary_never_raises_and_stores_only_valid_messages(case, step):
    family, body = case
    key, msg_type = BOUNDARY[family]
    rejections = Rejections()
    mail = Mailbox("fuzz", rejections)
    mail.step = mail.last_clock = step  # a node in step ``step``
    check = content_check(msg_type, CFG)
    try:
        payload = pack(body)
    except (OverflowError, TypeError, ValueError):
        return  # not even packable: nothing to send
    mail.handler(msg_type, check)(key, payload)
    stored = [m for by in mail.store.values() for m in by.values()]
    assert len(stored) + rejections.count() == 1
    for msg in stored:
        assert codec.decode(pack(msg), msg_type) == msg
        assert check(key, msg) is None
        assert step - mail.depth - 2 <= msg["step"] <= step + 2


def test_content_check_rejects_each_crafted_id_problem():
    """The crafted 'sender' and 'schema' cases of the run above, one by one, offline."""
    sent = garbage(KEYS, 40, random.Random(2))
    families = {"obs", "cmd", "report", "swarm_cmd", "swarm_stats", "plan"}
    def decodes(payload: bytes) -> bool:
        try:
            codec.decode(payload)
        except fields.Rejected:
            return False
        return True

    cases = [(f, k, kind, p) for f, k, kind, p in sent if f in families and kind in
             ("sender", "schema") and decodes(p)]
    assert len(cases) >= 12
    for family, key, kind, payload in cases:
        msg_type = {"swarm_cmd": "swarm_cmd", "swarm_stats": "swarm_stats"}.get(family, family)
        rejections = Rejections()
        mail = Mailbox("fuzz", rejections)
        mail.step = mail.last_clock = 40
        mail.handler(msg_type, content_check(msg_type, CFG))(key, payload)
        assert rejections.count(kind=kind) == 1 and not any(mail.store.values()), \
            (family, key, codec.decode(payload))


def test_content_check_knows_every_bus_type_and_refuses_an_unknown_one():
    assert set(CHECKED_TYPES) == {"obs", "cmd", "report", "swarm_cmd", "swarm_stats", "plan"}
    with pytest.raises(ValueError, match="no content check for 'telemetry'"):
        content_check("telemetry", CFG)


def test_crafted_garbage_covers_every_kind():
    kinds = {kind for _, _, kind, _ in garbage(KEYS, 40, random.Random(3)) if kind}
    assert kinds == set(fields.SENDER_KINDS)  # not OWN_KINDS: no message makes us raise
    for _, _, _, payload in garbage(KEYS, 40, random.Random(3)):
        assert isinstance(payload, bytes)
