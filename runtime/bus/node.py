"""What every role process shares: its bus session, mailbox, clock and radio views.

One receive path per process, as an executor has (rclpy's): every subscription and liveliness
watch of a node hands its samples, as they come, to one queue (:meth:`Node.on`); the role's own
thread drains it (:meth:`Node.pump`), decoding, checking and storing each message, and
:meth:`Node.wait` is the one place where a process waits. The bus's threads do nothing but
enqueue, so no state is shared with them, no lock is taken per message, and a step costs a
wake-up per message that arrives, not one per message and per waiting predicate.

A node validates every message at the receiving boundary (codec schema, then the key's ids
and the stamp's plausibility); a rejected message is counted per kind and logged once, never
raised. It follows the sim's clock: clock(t) opens step t and says which radio keys were
published in step t-1, so the node knows which copy of each key it needs (:mod:`.inbox`)
and waits only for that one. A wait has a wall-clock timeout only for real faults; a copy missing
after it counts as lost, and the key is then 'suspect' (no further waiting) until a copy of it
arrives again, so a cut link costs one timeout, not one per step.
"""

from __future__ import annotations

import json
import logging
import queue
import time
from collections import defaultdict
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from swarmrt.runtime.bus import codec
from swarmrt.runtime.bus.codec import Rejections
from swarmrt.runtime.bus.fields import Rejected
from swarmrt.runtime.bus.impairment import ImpairmentModel, LinkState, LinkStats
from swarmrt.runtime.bus.inbox import Published, View, account, horizon
from swarmrt.runtime.bus.keys import BadKey, Keys, link_class, parse
from swarmrt.runtime.bus.security import check_identity, endpoint_tls
from swarmrt.runtime.bus.transport import ZenohBus

if TYPE_CHECKING:
    from swarmrt.runtime.config import RunConfig

log = logging.getLogger("swarmrt")

Message = dict[str, Any]
Check = Callable[[str, Message], str | None]


MAX_LATE = 64
"""Lost copies a role lists by step and key family in its exit counters (all are counted)."""


class SimGone(RuntimeError):
    """The simulator process is gone (its liveliness token vanished or its clock stopped)."""


def stamp_problem(stamp: int, newest: int, step: int, depth: int) -> str | None:
    """The stamp rule of every radio, body and control message (docs/protocol.md,
    *Validation*): ``future`` when stamped after ``newest + 2`` (newest: the newest step
    known), ``stale`` when stamped before ``step - depth - 2``; None when neither."""
    if stamp > newest + 2:
        return f"future: stamp {stamp} is ahead of step {newest}"
    if stamp < step - depth - 2:
        return f"stale: stamp {stamp} is older than step {step} - {depth}"
    return None


class Mailbox:
    """Decoded, validated messages by key and stamp, filled by the node's own thread."""

    def __init__(self, role: str, rejections: Rejections) -> None:
        self.role = role
        self.rejections = rejections
        self.store: dict[str, dict[int, Message]] = defaultdict(dict)
        self.step = 0
        self.depth = 2
        self.last_clock: int | None = None
        self.clock_key = ""

    def handler(self, msg_type: str, check: Check | None = None) -> Callable[[str, bytes], None]:
        """A bus handler that decodes ``msg_type``, runs ``check`` and stores the message."""
        def handle(key: str, payload: bytes) -> None:
            msg = self.rejections.decode(self.role, key, payload, msg_type)
            if msg is None:
                return
            problem = check(key, msg) if check is not None else None
            if problem is None:
                problem = self._stamp_problem(key, msg)
            if problem and problem.startswith("future") and self.last_clock is None \
                    and msg_type != "clock":
                problem = None  # before the first clock: judged when it comes (see below)
            if problem is None and msg_type == "clock":
                early: list[str] = []
                problem = self._clock_problem(msg)
                if problem is None:
                    if self.last_clock is None:  # started mid-run: judge stamps from here
                        self.step = max(self.step, msg["step"])
                        early = self._drop_future()
                    self.last_clock = msg["step"]
                    self.store[key][msg["step"]] = msg
                for early_key in early:
                    self.rejections.record(self.role, Rejected(
                        "future", f"stamp ahead of the first clock {msg['step']}"), early_key)
                if problem == "":  # the same clock again (e.g. over a second router)
                    return
            elif problem is None:
                self.store[key][msg["step"]] = msg
            if problem:
                kind, _, detail = problem.partition(":")
                self.rejections.record(self.role, Rejected(kind, detail.strip()), key)
        return handle

    def _drop_future(self) -> list[str]:
        """At the first clock: drop what arrived before it stamped too far ahead of it."""
        dropped = []
        for key, by_stamp in self.store.items():
            for s in [s for s in by_stamp if s > self.step + 2]:
                del by_stamp[s]
                dropped.append(key)
        return dropped

    def _clock_problem(self, msg: Message) -> str | None:
        """The sim publishes clock(t) once per step, in order: after the first clock a
        process hears, only the next one is accepted (so a forged far-future or replayed
        clock cannot move a process's step; see docs/protocol.md for the limits)."""
        stamp, last = msg["step"], self.last_clock
        if last is None or stamp == last + 1:
            return None
        if stamp == last and self.store.get(self.clock_key, {}).get(stamp) == msg:
            return ""
        if stamp <= last:
            return f"stale: clock stamped {stamp} after clock {last}"
        return f"future: clock stamped {stamp}, expected {last + 1}"

    def _stamp_problem(self, key: str, msg: Message) -> str | None:
        try:
            family = link_class(key)
        except BadKey:
            return f"sender: {key} is not a key of the schema"
        if family not in ("radio", "body", "control") or msg["type"] == "clock":
            return None
        # ahead of the sim's newest clock heard (not of this process's own step, which
        # lags it when the sim stopped waiting for the process), nothing is genuine
        newest = self.step if self.last_clock is None else max(self.step, self.last_clock)
        return stamp_problem(msg["step"], newest, self.step, self.depth)

    def has(self, key: str, stamp: int) -> bool:
        """Whether the copy of ``key`` stamped ``stamp`` has arrived."""
        return stamp in self.store.get(key, {})

    def get(self, key: str, stamp: int) -> Message | None:
        """The copy of ``key`` stamped ``stamp``, if it has arrived."""
        return self.store.get(key, {}).get(stamp)

    def forget_before(self, stamp: int) -> None:
        """Drop messages that can no longer be needed."""
        for by_stamp in self.store.values():
            for s in [s for s in by_stamp if s < stamp]:
                del by_stamp[s]


class Node:
    """A role process's connection to the run: buses, mailbox, clock, views and counters.

    A node has up to two Zenoh sessions, as a robot has two links (docs/design.md §3): ``body`` to
    the sim (observations, commands, the clock) and ``radio`` to the agents (reports, swarm
    commands, plans). Locally both go to one router; in containers they are two networks,
    so cutting a robot's radio leaves its body link working. Radio keys travel on the radio
    session, everything else on the body session (or the radio one for a node without a
    body, such as a swarm agent).
    """

    def __init__(self, name: str, run_id: str, cfg: RunConfig, body: str | None = None,
                 radio: str | None = None) -> None:
        self.name = name
        self.cfg = cfg
        self.keys = Keys(run_id)
        self.rejections = Rejections()
        self.mail = Mailbox(name, self.rejections)
        self.published = Published()
        self.model = ImpairmentModel.from_config(cfg.run.seed, cfg.impairment)
        self.links = LinkStats()
        self.suspect: set[str] = set()
        self.heard_since: dict[str, int] = {}
        self.views: dict[str, View] = {}
        self.applied_faults: set[str] = set()
        self.sim_gone = False
        self.t = 0
        self.late: list[tuple[int, str]] = []
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        if body is None and radio is None:
            raise ValueError(f"{name}: no endpoint to connect to (body or radio)")
        tls = endpoint_tls([e for e in (body, radio) if e], None)
        if tls is not None:  # secure: the router lets a certificate act only as its role
            check_identity(tls, name)
        # a router that many processes connect to at once (100 robots starting together on a
        # small machine) accepts them over seconds: keep trying for as long as start-up may take
        patience = cfg.runtime.ready_timeout
        self.body_bus = ZenohBus(body, connect_timeout=patience) if body else None
        self.radio_bus = self.body_bus
        try:
            if radio and radio != body:
                self.radio_bus = ZenohBus(radio, connect_timeout=patience)
            self.bus = self.body_bus or self.radio_bus
            self.buses = [self.bus]
            if self.radio_bus is not None and self.radio_bus is not self.bus:
                self.buses.append(self.radio_bus)
            self.mail.clock_key = self.keys.clock()
            self.on(self.keys.clock(), self.mail.handler("clock"))
            self.watch_alive(self.bus, self.keys.alive("sim"), self._sim_alive)
        except BaseException:  # no node to close later: close the sessions it opened
            for bus in (self.radio_bus, self.body_bus):  # closing twice does nothing
                if bus is not None:
                    bus.close()
            raise
        self.mail.depth = horizon(self.model, self.cfg.run.steps)

    def _sim_alive(self, key: str, alive: bool) -> None:
        if not alive:
            self.sim_gone = True

    # -- the one receive path -------------------------------------------------------------

    def on(self, key_expr: str, handler: Callable[[str, bytes], None], bus=None):
        """Call ``handler(key, payload)`` on this node's thread for each message on
        ``key_expr`` (on ``bus``, default: the session the key travels on); returns the
        subscription (close it to stop)."""
        put = self.inbox.put
        return (bus or self.bus_for(key_expr)).subscribe(
            key_expr, lambda key, payload: put((handler, key, payload)))

    def watch_alive(self, bus, key_expr: str, on_change: Callable[[str, bool], None]) -> None:
        """Call ``on_change(key, alive)`` on this node's thread for tokens on ``key_expr``."""
        put = self.inbox.put
        bus.watch_alive(key_expr, lambda key, alive: put((on_change, key, alive)))

    def pump(self, timeout: float) -> bool:
        """Handle what has arrived, waiting up to ``timeout`` seconds for a first item;
        whether anything was handled."""
        try:
            item = self.inbox.get(timeout=timeout) if timeout > 0 else self.inbox.get_nowait()
        except queue.Empty:
            return False
        get = self.inbox.get_nowait
        while True:
            if item is not None:
                handler, key, value = item
                try:
                    handler(key, value)
                except Exception as err:  # a handler's bug must not kill the receive path
                    self._handler_failed(key, err)
            try:
                item = get()
            except queue.Empty:
                return True

    def _handler_failed(self, key: str, err: Exception) -> None:
        """Count a handler's failure as a ``handler`` rejection (result.json's ``rejected``);
        the first one is logged with its traceback, the rest only counted."""
        if self.rejections.count(self.name, "handler") == 0:
            log.error("%s: a handler failed on %s", self.name, key, exc_info=err)
        self.rejections.record(self.name, Rejected("handler", f"{type(err).__name__}: {err}"),
                               key)

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Handle arrivals until ``predicate()`` holds (True) or ``timeout`` seconds pass
        (False): the one place a role process waits."""
        if predicate():
            return True
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                self.pump(0.0)
                return predicate()
            if self.pump(left) and predicate():
                return True

    # -- start ----------------------------------------------------------------------------

    def answer_probes(self) -> None:
        """Answer the sim's start-up probes on every session. Call it once the role has
        declared every subscription and loaded its kernels: the answer then proves, to the
        sim, that this role hears it and is heard, with every route of the role in place
        (docs/protocol.md, "Start")."""
        for bus in self.buses:
            links = [link for link, b in (("body", self.body_bus), ("radio", self.radio_bus))
                     if b is bus]
            self.on(self.keys.probe(), self._answerer(bus, links), bus)

    def _answerer(self, bus, links: list[str]) -> Callable[[str, bytes], None]:
        answer_key = self.keys.ready(self.name)

        def answer(key: str, payload: bytes) -> None:
            probe = self.rejections.decode(self.name, key, payload, "probe")
            if probe is not None:
                bus.publish(answer_key, codec.encode(
                    "ready", step=0, role=self.name, round=probe["round"], links=links))
        return answer

    def note_late(self, key: str, stamp: int) -> None:
        """Count a copy waited for in vain (lost), and keep its step and key family."""
        self.links.add_key(key, "lost")
        if len(self.late) < MAX_LATE:
            try:
                family = parse(key)[0]
            except BadKey:
                family = "?"
            self.late.append((stamp, family))

    def wake(self) -> None:
        """Make a :meth:`wait` look at its predicate again (safe from a signal handler)."""
        self.inbox.put(None)

    def bus_for(self, key: str):
        """The session a key travels on: radio keys on the radio link, the rest on the body."""
        radio = "/radio/" in key
        bus = self.radio_bus if radio else self.bus
        if bus is None:
            raise ValueError(f"{self.name} has no radio link for {key}")
        return bus

    def subscribe(self, key_expr: str, msg_type: str, check: Check | None = None):
        """Subscribe ``key_expr`` with boundary validation into the mailbox; returns the
        subscription."""
        return self.on(key_expr, self.mail.handler(msg_type, check))

    def heard_from(self, key: str, stamp: int) -> None:
        """Say that copies of ``key`` stamped before ``stamp`` may have gone by unheard (its
        subscription came late): :meth:`see` counts such a copy lost instead of waiting."""
        self.heard_since[key] = stamp

    def subscribe_all(self, key_expr: str, handler) -> None:
        """Subscribe a raw handler on every session (the sim hears agents on the radio)."""
        for bus in self.buses:
            self.on(key_expr, handler, bus)

    def publish(self, key: str, msg_type: str, msg: Message) -> None:
        """Encode (validating) and publish one message; count it as sent."""
        fields = {k: v for k, v in msg.items() if k not in ("v", "type")}
        self.bus_for(key).publish(key, codec.encode(msg_type, **fields))
        self.links.add_key(key, "sent")

    def publish_all(self, key: str, msg_type: str, msg: Message) -> None:
        """Publish on every session (the clock reaches robots and agents alike)."""
        payload = codec.encode(msg_type, **{k: v for k, v in msg.items()
                                            if k not in ("v", "type")})
        for bus in self.buses:
            bus.publish(key, payload)
        self.links.add_key(key, "sent")

    # -- clock ----------------------------------------------------------------------------

    def first_step(self) -> int:
        """The step to start at: 0 before the run starts; when (re)started mid-run, the step
        after the first clock heard after this call. Call it once every subscription is
        declared: messages of earlier steps may have gone by before they were in place."""
        timeout = self.cfg.runtime.ready_timeout
        self.pump(0.0)
        seen = self.mail.last_clock

        def heard() -> bool:
            last = self.mail.last_clock
            return self.sim_gone or (last is not None and (last == 0 or last != seen))

        if not self.wait(heard, timeout):
            raise SimGone(f"{self.name}: no clock from the simulator within {timeout:.0f} s")
        first = self.mail.last_clock
        if first is None:
            raise SimGone(f"{self.name}: the simulator is gone")
        return 0 if first == 0 else first + 1

    def clock(self, t: int) -> Message:
        """Wait for clock(t) (or take the newest clock if the process fell behind: its
        ``step`` says which); learn what was published the step before and the faults."""
        key = self.keys.clock()
        timeout = self.cfg.runtime.step_timeout * 6 + 10.0
        self.wait(lambda: self.mail.has(key, t) or self.sim_gone, timeout)
        if not self.mail.has(key, t):
            why = "its liveliness token vanished" if self.sim_gone else \
                f"no clock for step {t} within {timeout:.0f} s"
            raise SimGone(f"{self.name}: the simulator is gone ({why})")
        self.pump(0.0)
        newest = self.mail.last_clock
        if newest is not None and newest > t:  # left behind (the sim stopped waiting)
            log.warning("%s: at step %d while the sim is at %d; catching up", self.name, t,
                        newest)
            t = newest
        clock = self.mail.get(key, t)
        self.t = t
        self.mail.step = t
        self._learn(clock)
        self.mail.forget_before(t - self.mail.depth - 2)
        self.published.forget_before(t - self.mail.depth - 2)
        return clock

    def _learn(self, clock: Message) -> None:
        s = clock["step"] - 1
        if s >= 0:
            self.published.add_step(s, clock["reported"], clock["swarms"], clock["planned"])
        if clock["links"] is not None:
            try:
                self.model.set_link_state(clock["step"], LinkState.from_message(clock["links"]))
            except ValueError as err:
                log.error("%s: ignoring the link state of step %d: %s", self.name,
                          clock["step"], err)
        for fault in clock["faults"]:
            ident = json.dumps(fault, sort_keys=True)
            if ident in self.applied_faults:
                continue
            self.applied_faults.add(ident)
            try:
                self.model.apply_fault(fault)
            except ValueError as err:
                log.error("%s: ignoring fault %s: %s", self.name, ident, err)
                continue
            self.mail.depth = horizon(self.model, self.cfg.run.steps)
            for view in self.views.values():
                view.depth = self.mail.depth

    # -- radio views ----------------------------------------------------------------------

    def view(self, receiver: str) -> View:
        """The view of ``receiver`` (a robot, a swarm agent's swarm, the system agent)."""
        if receiver not in self.views:
            self.views[receiver] = View(receiver, self.model, self.cfg.run.steps)
        return self.views[receiver]

    def see(self, receiver: str, key: str, count: bool = True) -> Message | None:
        """The newest copy of ``key`` visible to ``receiver`` now, waiting for it if needed.

        ``count``: account the copy as delivered or dropped (see :meth:`count`).
        """
        view = self.view(receiver)
        t = self.t
        if count:
            self.count(receiver, key)
        pending = view.pending(key, t, self.published, self.mail.has)
        if pending is not None:
            unheard = key in self.suspect or pending < self.heard_since.get(key, pending)
            timeout = 0.0 if unheard else self.cfg.runtime.step_timeout
            if self.wait(lambda: self.mail.has(key, pending) or self.sim_gone, timeout):
                if self.sim_gone and not self.mail.has(key, pending):
                    raise SimGone(f"{self.name}: the simulator is gone (its liveliness "
                                  "token vanished)")
                self.suspect.discard(key)
            else:
                self.note_late(key, pending)
                if key not in self.suspect:
                    why = "went by before its subscription was in place" \
                        if pending < self.heard_since.get(key, pending) else \
                        f"did not arrive within {timeout:.1f} s"
                    log.warning("%s: %s stamped %d %s; counted lost", self.name, key, pending,
                                why)
                self.suspect.add(key)
        return view.refresh(key, t, self.published, self.mail.get)

    def count(self, receiver: str, key: str) -> None:
        """Account the copy of ``key`` stamped t-1 for ``receiver``: delivered or dropped."""
        account(self.links, self.model, self.published, key, receiver, self.t)

    # -- exit -----------------------------------------------------------------------------

    def counters(self) -> Message:
        """This role's link and rejection counters."""
        return {"links": self.links.as_dict(), "rejected": self.rejections.as_dict(),
                "late": [list(x) for x in self.late]}

    def close(self, send_stats: bool = True) -> None:
        """Send the counters to the sim (if it is there) and close the session."""
        if send_stats and not self.sim_gone:
            try:
                self.publish(self.keys.role_stats(self.name), "role_stats",
                             {"step": self.t, "role": self.name, **self.counters()})
                time.sleep(0.05)
            except Exception as err:  # exit must not fail on a dead bus
                log.warning("%s: could not send its counters: %s", self.name, err)
        for bus in self.buses:
            bus.close()
