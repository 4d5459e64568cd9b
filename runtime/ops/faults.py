"""Live radio faults on a running run: an operator's command, acknowledged by the sim.

The application-level faults (``loss``, ``delay``, ``burst``, ``partition``, ``heal``,
``show``) travel on the run's ``admin/fault`` key to the sim, which checks each on its own
impairment model, relays it in its clocks so every process applies it from the same step
(:mod:`swarmrt.runtime.bus.impairment`), and answers on ``admin/ack/<nonce>``: accepted from step
S (with every rule of the run), or refused and why. A new session's first messages can go
nowhere while the router is still telling it who subscribes; so the command is sent again
every :data:`RESEND_EVERY` seconds, under one request id, until the answer comes (the sim
applies an id once and answers every copy). No answer within the timeout is an error: nothing
is reported done that the run did not confirm (a local run that ended meanwhile, as its
run.json then says, is named as such). Network and container faults on a
docker-compose run are :mod:`swarmrt.runtime.ops.netfault`'s.
"""

from __future__ import annotations

import threading
import time
import uuid
from typing import Any

from swarmrt.runtime.bus import codec, fields
from swarmrt.runtime.bus.keys import Keys
from swarmrt.runtime.ops.live import OpsError, RunAddress, ended, session

ANSWER_TIMEOUT = 10.0
"""Seconds a command waits for the sim's answer."""
RESEND_EVERY = 0.5
"""Seconds between two copies of an unanswered command."""


class Refused(OpsError):
    """The sim refused a command; ``reason`` is its answer's, in the sim's own words."""

    def __init__(self, where: str, action: str, reason: str) -> None:
        super().__init__(f"{where} refused `{action}`: {reason}")
        self.where, self.action, self.reason = where, action, reason

    def reworded(self, reason: str) -> Refused:
        """The same refusal, its reason put in other words (a command line's, say)."""
        return Refused(self.where, self.action, reason)


def command(address: RunAddress, action: str, args: dict[str, Any], topic: str = "fault",
            timeout: float = ANSWER_TIMEOUT) -> dict[str, Any]:
    """Send one command to the run's sim on ``admin/<topic>`` and return its ``fault_ack``
    (accepted). Raises :class:`OpsError` when the sim refused it or did not answer."""
    keys = Keys(address.run_id)
    request = uuid.uuid4().hex[:16]
    payload = codec.encode("fault", step=0, id=request, action=action, args=args)
    answers: list[dict[str, Any]] = []
    heard = threading.Event()

    def on_answer(_key: str, data: bytes) -> None:
        try:
            msg = codec.decode(data, "fault_ack")
        except fields.Rejected:
            return
        if msg["id"] == request:
            answers.append(msg)
            heard.set()

    with session(address) as bus:
        bus.subscribe(keys.fault_ack(request), on_answer)
        deadline = time.monotonic() + timeout
        while not heard.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                raise OpsError(_unanswered(address, action, timeout))
            bus.publish(keys.admin(topic), payload)
            heard.wait(min(RESEND_EVERY, left))
    answer = answers[0]
    if not answer["accepted"]:
        raise Refused(address.where, action, answer["reason"])
    return {k: v for k, v in answer.items() if k not in ("v", "type")}


def _unanswered(address: RunAddress, action: str, timeout: float) -> str:
    """Why no answer came: the run is over, if its run.json says so now; else unknown."""
    over = ended(address)
    if over is not None:
        return (f"{address.where} {over} before it answered `{action}`; its outputs are "
                f"in {address.run_dir}")
    return (f"{address.where} did not answer `{action}` within {timeout:.0f} s, so it may not "
            f"have been applied; is the run still going? (`swarmrt status {address.hint}`)")


def new_rule(answer: dict[str, Any]) -> dict[str, Any] | None:
    """The rule an accepted loss / delay / burst / partition added (the last one that starts
    at the answer's step)."""
    added = [r for r in answer["rules"] if r.get("from_step") == answer["from_step"]]
    return added[-1] if added else None


def describe_rule(rule: dict[str, Any]) -> str:
    """One rule in words: its effect, on which keys and links, in which steps."""
    if "burst" in rule:
        b = rule["burst"]
        effect = (f"burst loss (good->bad {b['p_good_to_bad']}, bad->good {b['p_bad_to_good']}, "
                  f"loss {b['loss_in_good']} / {b['loss_in_bad']})")
    elif "delay" in rule:
        delay, jitter = rule.get("delay") or 0, rule.get("jitter") or 0
        effect = f"delay {delay}+0..{jitter} steps" if delay and jitter else \
            f"delay 0..{jitter} steps" if jitter else f"delay {delay} steps"
    elif "partition" in rule:
        effect = "partition"
    elif "geometry" in rule:
        effect = _describe_geometry(rule["geometry"])
    else:
        effect = f"loss {rule.get('loss')}"
    senders, receivers = rule.get("from", ["**"]), rule.get("to", ["**"])
    if rule.get("between") is not None:
        a, b = (" ".join(g) for g in rule["between"])
        links = f"between {a} and {b}"
    elif senders == receivers == ["**"]:
        links = "on every link"
    else:
        links = f"from {' '.join(senders)} to {' '.join(receivers)}"
    keys = " ".join(rule.get("keys", ["radio/**"]))
    end = rule.get("to_step")
    steps = f"steps {rule.get('from_step', 0)}.." + ("(no end)" if end is None else f"{end - 1}")
    return f"{effect} on {keys} {links}, {steps}"


def _describe_geometry(geo: Any) -> str:
    """A geometry rule's radio in words (its table as the sim reports it; a part it leaves
    out is not named)."""
    if not isinstance(geo, dict):
        return "geometry radio"
    parts = []
    if geo.get("max_range") is not None:
        parts.append(f"range {geo['max_range']} m")
    if geo.get("wall_loss_db") is not None:
        parts.append(f"{geo['wall_loss_db']} dB per wall")
    if geo.get("path_loss_exponent") is not None:
        parts.append(f"path-loss exponent {geo['path_loss_exponent']}")
    if geo.get("base") is not None:
        base = geo["base"]
        parts.append("base at the start" if base == "start" else
                     f"base at {base[0]}, {base[1]}" if isinstance(base, list) and len(base) == 2
                     else f"base {base}")
    where = geo.get("swarm_agents")
    if where is not None:
        parts.append("swarm agents on their leaders" if where == "leader" else
                     "swarm agents at the base" if where == "base" else f"swarm agents {where}")
    if geo.get("retries"):
        delay = geo.get("retry_delay") or 0
        parts.append(f"{geo['retries']} retries" + (f" of +{delay} steps" if delay else ""))
    return "geometry radio" + (f" ({', '.join(parts)})" if parts else "")


def rule_state(rule: dict[str, Any], step: int) -> str:
    """``active``, ``pending`` (starts later) or ``ended`` at ``step``."""
    if rule.get("to_step") is not None and rule["to_step"] <= step:
        return "ended"
    return "pending" if rule.get("from_step", 0) > step else "active"


def format_rules(rules: list[dict[str, Any]], step: int) -> str:
    """The rules as numbered lines with their state at ``step``."""
    if not rules:
        return "  none"
    return "\n".join(f"  {i:>2}  {rule_state(r, step):<7}  {describe_rule(r)}"
                     for i, r in enumerate(rules))


def format_answer(address: RunAddress, answer: dict[str, Any]) -> str:
    """What ``swarmrt fault`` prints when the sim accepted a command."""
    action, step = answer["action"], answer["step"]
    head = f"{action} accepted by {address.where} at step {step}"
    if action == "show":
        return f"{address.where} at step {step}: {len(answer['rules'])} impairment " \
               f"rule(s)\n{format_rules(answer['rules'], step)}"
    if action == "heal":
        return f"{head}: every live rule ends at step {answer['from_step']}\n" \
               f"{format_rules(answer['rules'], answer['from_step'])}"
    rule = new_rule(answer)
    what = describe_rule(rule) if rule is not None else f"from step {answer['from_step']}"
    return f"{head}: {what}"
