"""The secure bus through a real Zenoh router: TLS with client certificates and the access
control generated from ROUTES, as zenoh-python's wheel runs them.

- No certificate, a certificate of another CA, or plain TCP: no session.
- Every role of a roster puts on every family's keys (its own ids and others'), with raw
  ``session.put`` (no declared publisher, so the client sends everything to the router, as a
  hostile client would); an operator's session subscribed to the whole run hears exactly what
  the access control allows (:func:`swarmrt.runtime.bus.security.may_publish`) and nothing
  else. The same rogue puts through a plain router all arrive: the check can fail.
- A robot's subscriptions get only its own keys; a token on another robot's name never shows.
- Declared publishers (what the roles use) reach their subscribers: the rule that tells a
  publisher of its subscribers is there.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh
from test_security import sample_keys

from swarmrt.runtime.bus.keys import ROUTES, Keys
from swarmrt.runtime.bus.security import access_control, identity, may_publish, roster
from swarmrt.runtime.bus.transport import Router, ZenohBus, free_tcp_endpoint, zenoh_config
from swarmrt.runtime.ops import keys as pki

RUN = "sec"
K = Keys(RUN)
ROBOTS, POOL = 2, 2
SETTLE = 0.5
"""Seconds for tokens that would pass to show."""
HANG = 60.0
"""Seconds a wait for something that must come gives up after: only a guard against a hang
(a wait returns as soon as it comes, however loaded the machine)."""
PROBE = b"probe"


def tls_endpoint() -> str:
    return "tls/" + free_tcp_endpoint().removeprefix("tcp/")


@pytest.fixture(scope="module")
def keys(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("secure-bus") / "keys"
    pki.issue(out, ROBOTS, POOL)
    return out


@pytest.fixture(scope="module")
def router(keys):
    acl = access_control(RUN, roster(ROBOTS, POOL))
    with Router(tls_endpoint(), pki.tls_of(keys, "router"), acl) as r:
        yield r


def bus(router_or_endpoint, keys: Path | None, name: str | None) -> ZenohBus:
    endpoint = getattr(router_or_endpoint, "endpoint", router_or_endpoint)
    tls = pki.tls_of(keys, identity(name)) if name else None
    return ZenohBus(endpoint, tls=tls, connect_timeout=2.0)


def raw(endpoint: str, tls) -> zenoh.Session:
    """A raw client session: ``put`` sends to the router whatever it is given."""
    return zenoh.open(zenoh_config("client", [endpoint], tls=tls))


class Heard:
    """Every (key, payload) a subscription hears."""

    def __init__(self, b: ZenohBus, expr: str) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[str, bytes]] = []
        b.subscribe(expr, self.on)

    def on(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.items.append((key, payload))

    def payloads(self) -> set[bytes]:
        """What it heard, but the probes that found the route."""
        with self.lock:
            return {p for _, p in self.items if not p.startswith(PROBE)}

    def wait_for(self, wanted: set[bytes]) -> None:
        deadline = time.monotonic() + HANG
        while not wanted <= self.payloads() and time.monotonic() < deadline:
            time.sleep(0.02)

    def route(self, put: Callable[[bytes], None], probe: bytes = PROBE) -> None:
        """``put(probe)`` until this subscription hears it: the router routes to it now."""
        deadline = time.monotonic() + HANG
        while True:
            put(probe)
            time.sleep(0.05)
            with self.lock:
                if any(p == probe for _, p in self.items):
                    return
            assert time.monotonic() < deadline, f"{probe!r} never came"


# -- who may connect ------------------------------------------------------------------------


def test_no_certificate_no_session(router, keys):
    only_ca = zenoh_config("client", [router.endpoint])
    only_ca.insert_json5("transport/link/tls/root_ca_certificate",
                         f'"{pki.tls_of(keys, "operator").ca}"')
    with pytest.raises(zenoh.ZError):
        zenoh.open(only_ca)
    plain = router.endpoint.replace("tls/", "tcp/")
    with pytest.raises(ConnectionError, match="cannot open zenoh session"):
        ZenohBus(plain, connect_timeout=1.0)


def test_a_certificate_of_another_ca_no_session(router, tmp_path):
    other = tmp_path / "other"
    pki.issue(other, ROBOTS, POOL)
    with pytest.raises(ConnectionError, match="only certificates its CA signed"):
        bus(router, other, "robot/0").close()


def test_a_router_whose_certificate_is_not_for_the_address_dialled_is_not_trusted(tmp_path):
    keys = tmp_path / "k"
    pki.issue(keys, ROBOTS, POOL, router_hosts=("localhost",))
    acl = access_control(RUN, roster(ROBOTS, POOL))
    with Router(tls_endpoint(), pki.tls_of(keys, "router"), acl) as r:
        by_name = r.endpoint.replace("127.0.0.1", "localhost")
        bus(by_name, keys, "operator").close()  # the name it was issued for: trusted
        with pytest.raises(ConnectionError):
            bus(r, keys, "operator").close()  # 127.0.0.1: not in the certificate


# -- what each certificate may put ------------------------------------------------------------


def _families() -> list[str]:
    return [f for f, r in ROUTES.items() if r.message is not None]


def test_each_role_puts_exactly_what_the_access_control_allows(router, keys):
    observer = bus(router, keys, "operator")
    heard = Heard(observer, K.everything())
    sessions = {m.name: raw(router.endpoint, pki.tls_of(keys, m)) for m in roster(ROBOTS, POOL)}
    mine = {m.name: next(k for f in _families() for k in sample_keys(f)
                         if may_publish(m, RUN, k)) for m in roster(ROBOTS, POOL)}
    try:
        for name, key in mine.items():
            heard.route(lambda p, s=sessions[name], k=key: s.put(k, p), PROBE + name.encode())
        allowed, sent = set(), set()
        for member in roster(ROBOTS, POOL):
            for family in _families():
                for key in sample_keys(family):
                    payload = f"{member.name} {key}".encode()
                    sessions[member.name].put(key, payload)
                    sent.add(payload)
                    if may_publish(member, RUN, key):
                        allowed.add(payload)
        # one last allowed put from each: when they have come, so has every put before them
        # (a session's puts arrive in order), the refused ones too had the router let them by
        for name, key in mine.items():
            sessions[name].put(key, f"{name} last".encode())
        heard.wait_for(allowed | {f"{name} last".encode() for name in mine})
        got = heard.payloads() & sent
        assert got - allowed == set(), sorted(got - allowed)[:10]
        assert allowed - got == set(), sorted(allowed - got)[:10]
        assert len(allowed) >= 25 and len(sent) - len(allowed) >= 200  # both ways tested
    finally:
        for s in sessions.values():
            s.close()
        observer.close()


FORGED = [K.clock(), K.plan(), K.cmd(1), K.report(1), K.done("robot/1"), K.done("system"),
          K.obs(0), K.swarm_cmd(0), K.admin("fault"), K.telemetry("event")]


def test_the_same_rogue_puts_all_arrive_through_a_plain_router():
    """The control: without TLS and access control every forged put reaches the observer,
    so the check above would see a leak."""
    with Router(free_tcp_endpoint()) as plain:
        observer = ZenohBus(plain.endpoint)
        heard = Heard(observer, K.everything())
        rogue = raw(plain.endpoint, None)
        try:
            heard.route(lambda p: rogue.put(K.clock(), p))
            for key in FORGED:
                rogue.put(key, f"forged {key}".encode())
            wanted = {f"forged {key}".encode() for key in FORGED}
            heard.wait_for(wanted)
            assert heard.payloads() >= wanted
        finally:
            rogue.close()
            observer.close()


# -- what each certificate may hear and hold ---------------------------------------------------


def test_a_robot_hears_only_its_own_keys(router, keys):
    robot = bus(router, keys, "robot/0")
    own, other, everything = (Heard(robot, e) for e in (K.obs(0), K.obs(1), K.everything()))
    last = Heard(robot, K.obs(0))  # declared last: once it hears, the router has the others
    sim = raw(router.endpoint, pki.tls_of(keys, identity("sim")))
    try:
        last.route(lambda p: sim.put(K.obs(0), p))
        # its own obs last: once it has come, the two before it would have, if let through
        for key in (K.obs(1), K.clock(), K.obs(0)):
            sim.put(key, f"sim {key}".encode())
        own.wait_for({f"sim {K.obs(0)}".encode()})
        assert own.payloads() == {f"sim {K.obs(0)}".encode()}
        assert other.payloads() == set()
        # its subscription to the whole run was refused at the router: it hears only what
        # its allowed subscription brings into the session (not robot 1's obs, not the clock)
        assert everything.payloads() == own.payloads()
    finally:
        sim.close()
        robot.close()


def test_a_token_on_another_robots_name_never_shows(router, keys):
    sim = bus(router, keys, "sim")
    seen: list[tuple[str, bool]] = []
    sim.watch_alive(K.all_alive(), lambda key, up: seen.append((key, up)))
    rogue = raw(router.endpoint, pki.tls_of(keys, identity("robot/0")))
    try:
        tokens = [rogue.liveliness().declare_token(K.alive(n)) for n in
                  ("robot/1", "sim", "system-agent", "robot/0")]
        deadline = time.monotonic() + HANG
        while (K.alive("robot/0"), True) not in seen and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(SETTLE)
        assert [k for k, up in seen if up] == [K.alive("robot/0")], seen
        for token in tokens:
            token.undeclare()
    finally:
        rogue.close()
        sim.close()


def test_the_roles_declared_publishers_reach_their_subscribers(router, keys):
    """Zenoh clients send a declared publisher's messages only to subscribers the router
    announced: the egress rule for each publisher's subscribers is what makes this work."""
    sim, robot, agent, system = (bus(router, keys, n) for n in
                                 ("sim", "robot/1", "swarm-agent/1", "system"))
    try:
        cmds = Heard(sim, K.all_cmds())
        done = Heard(sim, K.all_done())
        reports = Heard(system, K.all_reports())
        swarm_cmds = Heard(robot, K.all_swarm_cmds())
        clocks = Heard(robot, K.clock())
        deadline = time.monotonic() + HANG
        while time.monotonic() < deadline and not all(
                h.payloads() for h in (cmds, done, reports, swarm_cmds, clocks)):
            robot.publish(K.cmd(1), b"cmd")
            robot.publish(K.report(1), b"report")
            agent.publish(K.done("swarm-agent/1"), b"done")
            agent.publish(K.swarm_cmd(3), b"swarm")
            sim.publish(K.clock(), b"clock")
            time.sleep(0.05)
        for h, payload in ((cmds, b"cmd"), (done, b"done"), (reports, b"report"),
                           (swarm_cmds, b"swarm"), (clocks, b"clock")):
            assert h.payloads() == {payload}
    finally:
        for b in (sim, robot, agent, system):
            b.close()


def test_the_router_watches_tokens_from_its_own_session(router, keys):
    seen: list[bool] = []
    router.watch_alive(K.alive("sim"), lambda _key, up: seen.append(up))
    sim = bus(router, keys, "sim")
    token = sim.declare_alive(K.alive("sim"))
    deadline = time.monotonic() + HANG
    while not seen and time.monotonic() < deadline:
        time.sleep(0.02)
    token.close()
    while len(seen) < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    sim.close()
    assert seen[:2] == [True, False]
