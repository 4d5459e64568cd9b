"""Keys and buses: key grammar, wildcard semantics, MemoryBus, ZenohBus across processes."""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import time
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmrt.runtime.bus import codec
from swarmrt.runtime.bus.keys import (
    LINK_CLASSES,
    ROLES,
    ROUTES,
    BadKey,
    Keys,
    key_matches,
    link_class,
    parse,
    radio_endpoint,
)
from swarmrt.runtime.bus.transport import (
    MemoryBus,
    ZenohBus,
    free_tcp_endpoint,
    spawn_router,
    start_router,
)

K = Keys("t1")
SPAWN = multiprocessing.get_context("spawn")


# ------------------------------------------------------------------------------------------ keys

CONCRETE = {
    K.obs(3): ("obs", 3), K.cmd(0): ("cmd", 0), K.join(): ("join", None),
    K.join_ack("n-1"): ("join_ack", "n-1"), K.clock(): ("clock", None),
    K.probe(): ("probe", None), K.ready("swarm-agent/1"): ("ready", "swarm-agent/1"),
    K.done("robot/3"): ("done", "robot/3"), K.alive("sim"): ("alive", "sim"),
    K.role_stats("robot/3"): ("role_stats", "robot/3"),
    K.report(7): ("report", 7), K.swarm_cmd(2): ("swarm_cmd", 2),
    K.swarm_stats(2): ("swarm_stats", 2), K.plan(): ("plan", None),
    K.telemetry("pose/all"): ("telemetry", "pose/all"), K.admin("fault"): ("admin", "fault"),
    K.fault_ack("r-1"): ("fault_ack", "r-1"), K.status(): ("status", None),
}


def test_every_family_has_a_constructor_that_parses_back() -> None:
    assert {family for family, _ in CONCRETE.values()} == set(ROUTES)
    for key, expected in CONCRETE.items():
        assert key.startswith("swarmrt/t1/")
        assert parse(key) == expected == K.parse(key)
        assert link_class(key) == ROUTES[expected[0]].link


def test_routes_name_known_roles_and_link_classes() -> None:
    for route in ROUTES.values():
        assert route.link in LINK_CLASSES
        assert set(route.publishers) | set(route.subscribers) <= set(ROLES), route


def test_wildcard_helpers_match_their_family_only() -> None:
    helpers = {K.all_reports(): "report", K.all_obs(): "obs", K.all_cmds(): "cmd",
               K.all_swarm_cmds(): "swarm_cmd", K.all_swarm_stats(): "swarm_stats",
               K.all_done(): "done", K.all_alive(): "alive", K.all_telemetry(): "telemetry",
               K.all_join_acks(): "join_ack", K.all_ready(): "ready"}
    for expr, family in helpers.items():
        matched = {f for key, (f, _) in CONCRETE.items() if key_matches(expr, key)}
        assert matched == {family}, expr
    admin = {f for key, (f, _) in CONCRETE.items() if key_matches(K.all_admin(), key)}
    assert admin == {"admin", "fault_ack", "status"}  # commands, their answers, the status
    radio = {f for key, (f, _) in CONCRETE.items() if key_matches(K.all_radio(), key)}
    assert radio == {"report", "swarm_cmd", "swarm_stats", "plan"}
    assert all(key_matches(K.everything(), key) for key in CONCRETE)


@pytest.mark.parametrize("key, message", [
    ("swarmrt/t1/body/x/obs", "malformed robot id 'x'"),
    ("swarmrt/t1/radio/robot/01/report", "malformed robot id '01'"),
    ("swarmrt/t1/radio/swarm/-1/cmd", "malformed swarm id"),
    ("swarmrt/t1/radio/robot/3", "unknown key"),
    ("swarmrt/t1/body/3/obs/extra", "unknown key"),
    ("swarmrt/t1/radio/system/plans", "unknown key"),
    ("swarmrt/t1/nothing", "unknown key"),
    ("swarmrt/t1/ctl/done/", "malformed role"),
    ("other/t1/body/3/obs", "not a swarmrt key"),
    ("swarmrt/t1", "not a swarmrt key"),
    ("swarmrt/t*/body/3/obs", "not a swarmrt key"),
])
def test_parse_rejects_with_a_clear_error(key: str, message: str) -> None:
    with pytest.raises(BadKey, match=message):
        parse(key)


def test_keys_reject_bad_ids_and_names_and_foreign_runs() -> None:
    for bad in (lambda: K.obs(-1), lambda: K.report(True), lambda: K.done("a//b"),
                lambda: K.telemetry("x/*"), lambda: Keys("a/b"), lambda: Keys("")):
        with pytest.raises(BadKey):
            bad()
    with pytest.raises(BadKey, match="another run"):
        Keys("t2").parse(K.plan())


def test_radio_endpoints() -> None:
    assert radio_endpoint(K.report(4)) == "robot/4"
    assert radio_endpoint(K.swarm_stats(1)) == radio_endpoint(K.swarm_cmd(1)) == "swarm-agent/1"
    assert radio_endpoint(K.plan()) == "system"
    with pytest.raises(BadKey, match="not a radio key"):
        radio_endpoint(K.obs(1))


@pytest.mark.parametrize("expr, key, expected", [
    ("a/b", "a/b", True), ("a/b", "a/c", False), ("a/*", "a/b", True), ("a/*", "a", False),
    ("a/*", "a/b/c", False), ("a/**", "a", True), ("a/**", "a/b/c", True),
    ("**/c", "a/b/c", True), ("**/c", "c", True), ("a/**/c", "a/c", True),
    ("a/**/c", "a/b/x/c", True), ("a/**/c", "a/b/x", False), ("*/b/**", "x/b", True),
    ("**", "anything/at/all", True), ("a/*/c/**", "a/b/d", False),
])
def test_key_matches_table(expr: str, key: str, expected: bool) -> None:
    assert key_matches(expr, key) is expected


def _reference_match(pat: list[str], key: list[str]) -> bool:
    if not pat:
        return not key
    if pat[0] == "**":
        return any(_reference_match(pat[1:], key[i:]) for i in range(len(key) + 1))
    return bool(key) and pat[0] in ("*", key[0]) and _reference_match(pat[1:], key[1:])


_chunk = st.sampled_from(["a", "b", "c"])


@settings(max_examples=300, deadline=None)
@given(st.lists(_chunk | st.sampled_from(["*", "**"]), min_size=1, max_size=5),
       st.lists(_chunk, min_size=1, max_size=5))
def test_key_matches_agrees_with_a_reference_matcher(pat: list[str], key: list[str]) -> None:
    assert key_matches("/".join(pat), "/".join(key)) == _reference_match(pat, key)


@settings(max_examples=300, deadline=None)
@given(st.lists(_chunk | st.sampled_from(["*", "**"]), min_size=1, max_size=5),
       st.lists(_chunk, min_size=1, max_size=5))
def test_key_matches_is_zenohs_own_matching(pat: list[str], key: list[str]) -> None:
    """The impairment rules, the memory bus and the access-control checks match keys without
    a zenoh import (mode fast has none); what they decide must be what the router decides:
    Zenoh's own inclusion of a concrete key by an expression."""
    import zenoh

    expr = zenoh.KeyExpr.autocanonize("/".join(pat))  # e.g. **/* -> */**, same meaning
    assert key_matches("/".join(pat), "/".join(key)) == \
        expr.includes(zenoh.KeyExpr("/".join(key)))


def test_partial_wildcards_are_rejected() -> None:
    with pytest.raises(BadKey, match="partial wildcard"):
        key_matches("a/b*", "a/bc")


# ------------------------------------------------------------------------------------- MemoryBus


def test_memory_bus_delivers_synchronously_to_matching_subscribers() -> None:
    bus, got = MemoryBus(), []
    bus.subscribe(K.all_reports(), lambda k, p: got.append(("reports", k, p)))
    one = bus.subscribe(K.report(1), lambda k, p: got.append(("one", k, p)))
    bus.subscribe(K.everything(), lambda k, p: got.append(("all", k, p)))
    bus.publish(K.report(1), b"a")
    assert got == [("reports", K.report(1), b"a"), ("one", K.report(1), b"a"),
                   ("all", K.report(1), b"a")]
    got.clear()
    one.close()
    one.close()
    bus.publish(K.report(1), b"b")
    bus.publish(K.plan(), b"c")
    assert got == [("reports", K.report(1), b"b"), ("all", K.report(1), b"b"),
                   ("all", K.plan(), b"c")]


def test_memory_bus_handlers_may_publish_and_subscribe() -> None:
    bus, got = MemoryBus(), []
    bus.subscribe("x/ping", lambda k, p: bus.publish("x/pong", p + b"!"))
    bus.subscribe("x/pong", lambda k, p: (got.append(p), bus.subscribe("x/late", print)))
    bus.publish("x/ping", b"hi")
    assert got == [b"hi!"]


def test_memory_bus_rejects_wildcard_publish_and_propagates_handler_errors() -> None:
    bus = MemoryBus()
    with pytest.raises(ValueError, match="wildcard"):
        bus.publish("a/*", b"")

    def boom(_key: str, _payload: bytes) -> None:
        raise RuntimeError("handler failed")

    bus.subscribe("a/b", boom)
    with pytest.raises(RuntimeError, match="handler failed"):
        bus.publish("a/b", b"")
    bus.close()
    with pytest.raises(RuntimeError, match="closed"):
        bus.publish("a/b", b"")


def test_memory_bus_liveliness_reports_history_and_changes() -> None:
    bus, seen = MemoryBus(), []
    early = bus.declare_alive(K.alive("sim"))
    watch = bus.watch_alive(K.all_alive(), lambda k, alive: seen.append((k, alive)))
    assert seen == [(K.alive("sim"), True)]
    robot = bus.declare_alive(K.alive("robot/1"))
    twice = bus.declare_alive(K.alive("robot/1"))
    robot.close()
    assert seen[-1] == (K.alive("robot/1"), True)  # still one token on the key
    twice.close()
    early.close()
    early.close()
    assert seen[1:] == [(K.alive("robot/1"), True), (K.alive("robot/1"), False),
                        (K.alive("sim"), False)]
    watch.close()
    bus.declare_alive(K.alive("robot/2"))
    assert len(seen) == 4


# --------------------------------------------------------------------------------------- Zenoh


HANG = 60.0
"""Seconds a wait for something that must come gives up after: only a guard against a hang
(a wait returns as soon as it comes, however loaded the machine)."""
PROBE = b"probe"


def _wait_for(predicate: Callable[[], bool], timeout: float = HANG) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def _route(publish: Callable[[], None], heard: queue.Queue) -> None:
    """Publish PROBE until the first copy is heard: the route is in place (a new session's
    first messages can go nowhere while the router is still telling it who subscribes)."""
    deadline = time.monotonic() + HANG
    while True:
        publish()
        try:
            heard.get(timeout=0.1)
            return
        except queue.Empty:
            assert time.monotonic() < deadline, "no route"


def _next(heard: queue.Queue) -> Any:
    """The next item heard that is not a PROBE (copies of it may still be on their way)."""
    while True:
        item = heard.get(timeout=HANG)
        if (item[1] if isinstance(item, tuple) else item) != PROBE:
            return item


def _echo_role(endpoint: str, run: str) -> None:
    """Child: announce itself, answer every ``done`` with a ``clock`` of the same step."""
    keys = Keys(run)
    bus = ZenohBus(endpoint)

    def echo(_key: str, payload: bytes) -> None:
        msg = codec.decode(payload, "done")
        clock = codec.encode("clock", step=msg["step"], alive=[1], reported=[], swarms=[],
                             planned=False, faults=[], final=False, links=None)
        bus.publish(keys.clock(), clock)

    # subscribe before announcing, as the roles do: the parent publishes on seeing the token,
    # and a subscription declared after it could miss that first message
    bus.subscribe(keys.done("sim"), echo)
    bus.declare_alive(keys.alive("robot/1"))
    time.sleep(60)  # until the parent kills it


def _open_close_exit(endpoint: str, out: Any) -> None:
    """Child: use a bus, close it, report the time, and return (the process should exit)."""
    bus = ZenohBus(endpoint)
    bus.subscribe("swarmrt/x/**", lambda k, p: None)
    bus.declare_alive("swarmrt/x/alive/child")
    bus.publish("swarmrt/x/telemetry/a", b"1")
    bus.close()
    out.put(time.monotonic())


@pytest.fixture()
def router():
    with start_router() as r:
        yield r


def test_zenoh_pubsub_and_liveliness_across_processes_and_sigkill(router) -> None:
    bus, alive, clocks = ZenohBus(router.endpoint), {}, queue.Queue()
    try:
        bus.watch_alive(K.all_alive(), lambda k, a: alive.__setitem__(k, a))
        bus.subscribe(K.clock(), lambda k, p: clocks.put(codec.decode(p, "clock")))
        child = SPAWN.Process(target=_echo_role, args=(router.endpoint, K.run_id), daemon=True)
        child.start()
        assert _wait_for(lambda: alive.get(K.alive("robot/1")) is True), alive
        for step in range(3):
            bus.publish(K.done("sim"), codec.encode("done", step=step, role="sim", swarms=[]))
            assert clocks.get(timeout=HANG)["step"] == step
        os.kill(child.pid, signal.SIGKILL)
        assert _wait_for(lambda: alive.get(K.alive("robot/1")) is False), alive
        child.join(HANG)
    finally:
        bus.close()


def test_a_process_exits_promptly_after_closing_its_bus(router) -> None:
    """An unclosed session (or a forked copy of one) keeps a process from ever exiting;
    once closed, the process ends by itself."""
    out = SPAWN.Queue()
    child = SPAWN.Process(target=_open_close_exit, args=(router.endpoint, out))
    child.start()
    out.get(timeout=HANG)
    child.join(HANG)
    assert child.exitcode == 0, "the child did not exit after closing its bus"


def test_zenoh_bus_in_process_with_wildcards_and_close(router) -> None:
    a, b = ZenohBus(router.endpoint), ZenohBus(router.endpoint)
    got, plans = queue.Queue(), queue.Queue()
    try:
        sub = b.subscribe(K.all_reports(), lambda k, p: got.put((k, p)))
        b.subscribe(K.plan(), lambda k, p: plans.put(p))
        _route(lambda: a.publish(K.report(5), PROBE), got)
        _route(lambda: a.publish(K.plan(), PROBE), plans)
        a.publish(K.report(5), b"r5")
        a.publish(K.plan(), b"plan")
        assert _next(got) == (K.report(5), b"r5")
        assert _next(plans) == b"plan"
        sub.close()
        a.publish(K.report(5), b"again")
        a.publish(K.plan(), b"after")
        # what `a` published before "after" has come by the time it has (one session's
        # messages arrive in order): neither the plan nor "again" reached the reports' sub
        assert _next(plans) == b"after"
        assert got.empty()
        with pytest.raises(ValueError, match="wildcard"):
            a.publish(K.all_reports(), b"")
    finally:
        a.close()
        b.close()
        b.close()
    with pytest.raises(RuntimeError, match="closed"):
        a.publish(K.plan(), b"")


def test_zenoh_client_without_router_fails_within_its_timeout() -> None:
    start = time.monotonic()
    with pytest.raises(ConnectionError, match="cannot open zenoh session"):
        ZenohBus(free_tcp_endpoint(), connect_timeout=0.3)
    # its 0.3 s, with room for a loaded machine: far from the default 10 s it would take
    # had it not been honoured
    assert time.monotonic() - start < 5.0


def test_run_router_in_a_child_serves_clients_and_stops_on_sigterm() -> None:
    router = spawn_router(timeout=HANG)
    try:
        bus, got = ZenohBus(router.endpoint), queue.Queue()
        bus.subscribe("swarmrt/r/admin/**", lambda k, p: got.put(p))
        _route(lambda: bus.publish("swarmrt/r/admin/show", PROBE), got)
        bus.publish("swarmrt/r/admin/show", b"x")
        assert _next(got) == b"x"
        bus.close()
    finally:
        # 0: it stopped by itself on SIGTERM (close() SIGKILLs it after the timeout: -9)
        assert router.close(timeout=HANG) == 0


def test_a_handler_that_raises_is_counted_and_the_receive_path_goes_on(caplog) -> None:
    """A handler's exception was logged at every message and counted nowhere, so a bug could
    drop every message of a kind while result.json showed no rejection."""
    from test_distributed import small_config

    from swarmrt.runtime.bus.node import Node
    from swarmrt.runtime.config import from_dict

    cfg = from_dict(small_config(robots=2))
    got: list[bytes] = []

    def handler(key: str, payload: bytes) -> None:
        if payload == b"bad":
            raise KeyError("a bug")
        got.append(payload)

    with start_router() as router:
        node = Node("telemetry", "t1", cfg, body=router.endpoint)
        sender = ZenohBus(router.endpoint)
        try:
            key = node.keys.plan()
            node.on(key, handler)
            while not got:  # until the route is in place
                sender.publish(key, b"good")
                node.wait(lambda: bool(got), 0.2)
            for payload in (b"bad", b"bad", b"good again"):
                sender.publish(key, payload)
            assert node.wait(lambda: got[-1] == b"good again", 60)
        finally:
            sender.close()
            node.close(send_stats=False)
    assert node.rejections.count("telemetry", "handler") == 2
    tracebacks = [r for r in caplog.records if r.exc_info and "handler failed" in r.message]
    assert len(tracebacks) == 1
