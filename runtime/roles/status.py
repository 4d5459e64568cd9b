"""What a live run says about itself: the lockstep board the sim keeps and the figures of its
``status`` message (``admin/status``), which ``swarmrt status``, the launcher's progress line
and the sim's own log lines are made from.

The sim publishes the status twice a second from its own thread, between steps and inside
its waits, so a step that waits (a role stuck, a partition) still shows, with the roles it
waits for and for how long. Its lockstep verdict is the one result.json gives
(:meth:`swarmrt.runtime.roles.sim.Simulator.lockstep`) so far.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Iterable
from typing import Any

from swarmrt.runtime.bus import codec, fields

STATUS_EVERY = 0.5
"""Seconds between two status messages of the sim."""
RATE_WINDOW = 5.0
"""Seconds of recent steps the step rate is measured over."""
WAITING_SHOWN = 1.0
"""A step that has waited this long for some role shows it in the progress line."""


class LockstepBoard:
    """How far the lockstep has gone for each role, as the sim sees it (its own thread only).

    For every role: the newest step the sim applied with that role's message of the step; and
    the recent step rate, from the times the steps were applied. Whether the run is still
    exact is the sim's verdict (its lockstep issues), not the board's.
    """

    def __init__(self, roles: Iterable[str]) -> None:
        self.last_step = dict.fromkeys(roles, -1)
        self._applied: deque[tuple[float, int]] = deque()

    def applied(self, step: int, kept: Iterable[str], now: float | None = None) -> None:
        """Step ``step`` was applied with the messages of ``kept``."""
        now = time.monotonic() if now is None else now
        for role in kept:
            self.last_step[role] = step
        self._applied.append((now, step))
        while self._applied and self._applied[0][0] < now - RATE_WINDOW:
            self._applied.popleft()

    def rate(self, now: float | None = None) -> float:
        """Steps per second over the last :data:`RATE_WINDOW` seconds (0 if none)."""
        now = time.monotonic() if now is None else now
        recent = [(t, s) for t, s in self._applied if t >= now - RATE_WINDOW]
        if len(recent) < 2:
            return 0.0
        (t0, s0), (t1, s1) = recent[0], recent[-1]
        return (s1 - s0) / max(t1 - t0, 1e-9)

    def snapshot(self) -> dict[str, Any]:
        """The board's part of the status message: each role's last step."""
        return {"last_step": dict(self.last_step)}


def live_rules(rules: Iterable[dict[str, Any]], step: int) -> list[dict[str, Any]]:
    """The rules that act at ``step`` or will later (not those that have ended)."""
    return [r for r in rules if r.get("to_step") is None or r["to_step"] > step]


TELEMETRY = "telemetry"
"""The telemetry bridge's entry in a status's roles."""


def role_counts(status: dict[str, Any]) -> tuple[int, int]:
    """(alive, all) of a run's roles, as the progress line and ``swarmrt status`` give them:
    the robots, the swarm agents and the system agent, which every status of the sim lists.
    The telemetry bridge is not counted: the sim lists it only once its token has been seen
    (it is not told whether one was started; none is with ``--rerun off``), so counting it
    made a start-up's "0/26 roles up" and a later "27/27 alive" of the same run disagree."""
    roles = [r for r in status["roles"] if r["role"] != TELEMETRY]
    return sum(r["alive"] for r in roles), len(roles)


def progress_figures(status: dict[str, Any]) -> dict[str, Any]:
    """The figures beside a run's progress: R, swarms, live faults, and a wait or a degraded
    lockstep when there is one (None hides a figure)."""
    figures: dict[str, Any] = dict.fromkeys(("starting", "R", "swarms", "faults", "waiting",
                                             "lockstep"))
    if status["phase"] == "starting":
        up, total = role_counts(status)
        figures["starting"] = f"{up}/{total} roles up"
        return figures
    waiting = status["waiting"]
    if status["waiting_for"] >= WAITING_SHOWN and waiting:
        names = ", ".join(waiting[:3]) + (f" +{len(waiting) - 3}" if len(waiting) > 3 else "")
        figures["waiting"] = f"{status['waiting_for']:.1f} s for {names}"
    if not status["exact"]:
        figures["lockstep"] = (f"degraded ({status['degraded_steps']} steps, last "
                               f"{status['last_degraded']})")
    figures.update(R=f"{status['exploration_rate']:.1%}", swarms=len(status["swarms"]),
                   faults=len(live_rules(status["rules"], status["step"])))
    return figures


class StatusWatch:
    """The newest ``status`` message of a run, heard on ``bus`` (a session of the caller's):
    the launcher's progress line and ``swarmrt status`` read it. Garbage is ignored."""

    def __init__(self, bus, keys) -> None:
        self._lock = threading.Lock()
        self._heard = threading.Event()
        self._latest: dict[str, Any] | None = None
        self.subscription = bus.subscribe(keys.status(), self._on_status)

    def _on_status(self, _key: str, payload: bytes) -> None:
        try:
            msg = codec.decode(payload, "status")
        except fields.Rejected:
            return
        with self._lock:
            self._latest = msg
        self._heard.set()

    def latest(self) -> dict[str, Any] | None:
        """The newest status heard (None: none yet)."""
        with self._lock:
            return self._latest

    def wait(self, timeout: float) -> dict[str, Any] | None:
        """The newest status, waiting up to ``timeout`` seconds for a first one."""
        self._heard.wait(timeout)
        return self.latest()
