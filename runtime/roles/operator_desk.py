"""The sim's operator desk: its answers to ``swarmrt fault``, and the faults it keeps.

Commands arrive on ``admin/fault`` (``admin/net`` for network faults done outside the run,
recorded as events). Each carries a request id; the desk checks it on the sim's own
impairment model, applies it from a step later than any a process has judged yet (the sim
relays it in every clock from then on, so every process applies it from the same step), and
answers on ``admin/ack/<nonce>``: accepted from step S, or refused and why. A repeated id (the
operator re-sends until it hears the answer) is applied once and answered again.

The desk runs on the sim's thread (its handlers are the sim node's, run by Node.pump); it
reads the sim's clock through ``clock_step`` and whether the episode is over through
``over``, and the sim takes its events at each clock (:meth:`OperatorDesk.take_events`).
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, NamedTuple

import msgpack

from swarmrt.runtime.bus import codec, fields, messages
from swarmrt.runtime.bus.keys import BadKey
from swarmrt.runtime.bus.node import Message, Node

MAX_FAULTS = 64
"""Live faults a run accepts: each is re-sent in every clock (the clock carries at most 64)."""
FAULT_LEAD = 2
"""A live fault takes effect this many steps after the first clock that relays it."""
MAX_FAULT_BYTES = 512
"""A live fault's arguments, packed, at most: every clock carries every fault."""
ANSWERS_KEPT = 256
"""Answers to operator commands kept for repeated request ids."""
RULES_BUDGET = 32 * 1024
"""Bytes of impairment rules at most in one answer or status message (64 KiB in all)."""
NET_FAULTS = {"cut-radio": "cut", "net-loss": "shaped", "bandwidth": "shaped",
              "pause": "paused", "kill": "killed"}
"""``admin/net`` actions that put their target in a faulty state (``swarmrt fault``)."""
NET_HEALS = {"heal-radio": "cut", "net-heal": "shaped", "unpause": "paused",
             "restart": "killed"}
"""``admin/net`` actions that end one state of their target."""
_PER_NETWORK = ("cut", "shaped")
"""States held per network of a container (``--network``, radio by default)."""


class PendingEvent(NamedTuple):
    """A fault event to record at the next clock."""

    detail: str
    net_action: str | None = None
    """The ``admin/net`` action (a fault done outside the run), or None for a live fault."""
    net_args: dict[str, Any] | None = None
    """That action's arguments (its target), kept for the lockstep's expected issues."""


class OperatorDesk:
    """The live faults of one run, the network faults recorded, and the answers given."""

    def __init__(self, node: Node, steps: int, clock_step: Callable[[], int],
                 over: Callable[[], bool]) -> None:
        self.node = node
        self.steps = steps
        self.clock_step = clock_step
        """The step of the sim's newest clock (-1: none yet)."""
        self.over = over
        """Whether the episode is over (or stopping): every command is refused then."""
        self.faults: list[Message] = []
        """The live faults accepted, as every clock relays them."""
        self.pending_events: list[PendingEvent] = []
        """Fault events to record at the next clock."""
        self.net_faults: list[tuple[int, str] | tuple[int, str, dict[str, Any]]] = []
        """Network and container faults recorded (admin/net): (step, action, its args)."""
        self.acks: OrderedDict[str, bytes] = OrderedDict()
        """The answer to each recent operator request id (a repeat is answered alike)."""

    def on_fault(self, key: str, payload: bytes) -> None:
        """A live fault (``admin/fault``): checked, applied from a later step, answered."""
        self.on_admin(key, payload, net=False)

    def on_net(self, key: str, payload: bytes) -> None:
        """A network-level fault or heal done outside the run (``swarmrt fault cut-radio``,
        ...): nothing to apply here, only an event to record."""
        self.on_admin(key, payload, net=True)

    def on_admin(self, key: str, payload: bytes, net: bool) -> None:
        """An operator command: apply it once per request id, answer every copy of it."""
        msg = self.node.rejections.decode("sim", key, payload, "fault")
        if msg is None:
            return
        try:
            answer_key = self.node.keys.fault_ack(msg["id"])
        except BadKey as err:
            self.node.rejections.record("sim", fields.Rejected("schema", str(err)), key)
            return
        answer = self.acks.get(msg["id"])
        if answer is None:
            answer = self._answer(msg, net, key)
            self.acks[msg["id"]] = answer
            while len(self.acks) > ANSWERS_KEPT:
                self.acks.popitem(last=False)
        for bus in self.node.buses:
            bus.publish(answer_key, answer)

    def take_events(self, t: int) -> list[str]:
        """The fault events to record at clock ``t`` (each once); a network fault is noted
        as done at ``t``, for :meth:`expected`."""
        events, self.pending_events = self.pending_events, []
        details = []
        for detail, net, args in events:
            if net is not None:  # a network fault: done now, outside the run
                self.net_faults.append((t, net, args or {}))
                detail = f"{detail} at step {t}"
            details.append(detail)
        return details

    def expected(self, step: int) -> bool:
        """Whether a network or container fault injected on purpose (``swarmrt fault``,
        recorded on admin/net) was in force at ``step``: what goes late then is expected.
        Faults are in force per target (:func:`faults_in_force`)."""
        return bool(faults_in_force(self.net_faults, step))

    def rules(self) -> list[dict[str, Any]]:
        """The impairment rules, in order, as many as fit :data:`RULES_BUDGET`."""
        rules, size = [], 0
        for rule in json.loads(json.dumps(self.node.model.describe())):
            size += len(msgpack.packb(rule))
            if size > RULES_BUDGET or len(rules) >= messages.MAX_RULES:
                break
            rules.append(rule)
        return rules

    def _answer(self, msg: Message, net: bool, key: str) -> bytes:
        """Apply one command; the ``fault_ack`` that answers it."""
        action = msg["action"]
        clock = self.clock_step()
        if self.over():
            from_step, reason = -1, (f"the episode is over (it ended at step {clock} of "
                                     f"{self.steps}); nothing changed")
        elif net:
            from_step, reason = clock + 1, ""
            self.pending_events.append(PendingEvent(
                f"net {action} {json.dumps(msg['args'], sort_keys=True)}", action,
                dict(msg["args"])))
        elif action == "show":
            from_step, reason = -1, ""
        else:
            from_step, reason = self._apply_fault(action, dict(msg["args"]))
            if reason:
                self.node.rejections.record("sim", fields.Rejected("schema", reason), key)
        return codec.encode("fault_ack", step=max(clock, 0), id=msg["id"], action=action,
                            accepted=not reason, from_step=from_step if not reason else -1,
                            reason=reason[:256], rules=self.rules())

    def _apply_fault(self, action: str, args: dict[str, Any]) -> tuple[int, str]:
        """Check a live fault on the sim's own model and apply it from the step after the
        next clock's (relayed in every clock from the next one on): (from step, "") or
        (-1, why it was refused)."""
        step = self.clock_step() + 1 + FAULT_LEAD
        if len(msgpack.packb(args)) > MAX_FAULT_BYTES:
            return -1, (f"fault arguments of {len(msgpack.packb(args))} bytes; at most "
                        f"{MAX_FAULT_BYTES}")
        duration = args.pop("duration", None)
        if duration is not None:
            if isinstance(duration, bool) or not isinstance(duration, int) or \
                    not 0 < duration <= messages.MAX_STEP - step:
                return -1, (f"fault duration {duration!r}: expected steps, an integer in "
                            f"[1, {messages.MAX_STEP - step}]")
            args["to_step"] = step + duration
        if len(self.faults) >= MAX_FAULTS:
            return -1, (f"this run has had its {MAX_FAULTS} live faults (every clock carries "
                        "each); start a new run for more")
        fault = {"step": step, "action": action, "args": args}
        try:
            self.node.model.apply_fault(fault, robots=self.node.cfg.run.robots)
        except ValueError as err:
            return -1, str(err)
        self.faults.append(fault)
        self.pending_events.append(
            PendingEvent(f"{action} {json.dumps(args, sort_keys=True)} from step {step}"))
        return step, ""


def faults_in_force(net_faults: list, step: int) -> set[tuple[str, str, str | None]]:
    """The network and container faults in force at ``step``, as (container, state,
    network or None): each ``admin/net`` note ``(at, action[, args])`` acts on its target
    (``args.container``, ``args.network`` for the network actions, radio by default) from
    step ``at`` on. ``cut-radio`` puts it in state ``cut`` until ``heal-radio``, ``net-loss``
    and ``bandwidth`` in ``shaped`` until ``net-heal`` (per network), ``pause`` in ``paused``
    until ``unpause``, ``kill`` in ``killed`` until ``restart``; a heal of one target ends
    nothing on another. ``<action>-failed`` says that the latest ``action`` on that target
    was not done: it is dropped."""
    def target(args: dict[str, Any]) -> tuple[str, str]:
        return str(args.get("container", "")), str(args.get("network", "radio"))

    notes = [(entry[0], entry[1], entry[2] if len(entry) > 2 else {}) for entry in net_faults]
    done: list[tuple[int, str, dict[str, Any]]] = []
    for at, action, args in notes:
        if not action.endswith("-failed"):
            done.append((at, action, args))
            continue
        tried = action.removesuffix("-failed")
        for i in range(len(done) - 1, -1, -1):
            if done[i][1] == tried and target(done[i][2]) == target(args):
                del done[i]
                break
    in_force: set[tuple[str, str, str | None]] = set()
    for at, action, args in done:
        if at > step:
            continue
        container, network = target(args)
        state = NET_FAULTS.get(action) or NET_HEALS.get(action)
        if state is None:
            continue
        item = (container, state, network if state in _PER_NETWORK else None)
        (in_force.add if action in NET_FAULTS else in_force.discard)(item)
    return in_force
