"""What a receiver sees in step t: the latest visible copy of each key (docs/design.md §4).

Every publisher publishes one state message per step per key it owns, and every process
learns from the sim's clock which keys were published in which step. Whether the copy of key
K stamped s is visible to receiver R at step t is the impairment model's pure function, so a
receiver knows exactly which message it needs — the newest visible one — and waits for that
message only. The in-process runner and the role processes share this logic.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from typing import Any

from swarmrt.runtime.bus.impairment import ImpairmentModel
from swarmrt.runtime.bus.keys import parse

Message = dict[str, Any]


def horizon(model: ImpairmentModel | None, steps: int) -> int:
    """How many steps back a copy can still become visible: the largest total delay + 1, but
    no more than the episode's ``steps`` + 1 (a copy visible only after the last step is never
    used, so a delay of a billion steps keeps no more than the episode, and allocates no more)."""
    if model is None:
        return 1
    extra = sum(r.max_delay for r in model.rules)
    return min(extra, steps) + 1


def check_within_horizon(t: int, model: ImpairmentModel | None, steps: int) -> None:
    """Refuse step ``t`` beyond an episode of ``steps`` whose horizon was cut to it (the copies
    such a step may need were not kept)."""
    if t >= steps and model is not None and sum(r.max_delay for r in model.rules) > steps:
        raise ValueError(f"step {t} is beyond the episode's {steps} steps, to which the radio's "
                         "horizon was cut (its delays are longer): set [run] steps to the "
                         "length you run")


class Published:
    """Which stamps of which keys exist: known key by key in-process (:meth:`add`), or learnt
    from the clock, which lists a step's publishers (:meth:`add_step`: kept as the clock's
    lists, and asked by key family, so a process does no work per key it never reads)."""

    def __init__(self) -> None:
        self._stamps: dict[str, set[int]] = defaultdict(set)
        self._steps: dict[int, tuple[frozenset[int], frozenset[int], bool]] = {}

    def add(self, key: str, stamp: int) -> None:
        """Record that ``key`` was published with ``stamp``."""
        self._stamps[key].add(stamp)

    def add_step(self, stamp: int, reported, swarms, planned: bool) -> None:
        """Record the radio publishers of step ``stamp``: the robots that reported, the swarms
        whose agent published cmd and stats, and whether the plan was published."""
        self._steps[stamp] = (frozenset(reported), frozenset(swarms), planned)

    def has(self, key: str, stamp: int) -> bool:
        """Whether ``key`` was published with ``stamp``."""
        if stamp in self._stamps.get(key, ()):
            return True
        step = self._steps.get(stamp)
        if step is None:
            return False
        family, ident = parse(key)
        if family == "report":
            return ident in step[0]
        if family in ("swarm_cmd", "swarm_stats"):
            return ident in step[1]
        return family == "plan" and step[2]

    def forget_before(self, stamp: int) -> None:
        """Drop stamps older than ``stamp`` (they can no longer become visible)."""
        for stamps in self._stamps.values():
            stamps.difference_update([s for s in stamps if s < stamp])
        for s in [s for s in self._steps if s < stamp]:
            del self._steps[s]


def needed_stamp(model: ImpairmentModel | None, published: Published, key: str,
                 receiver: str, t: int, current: int, depth: int) -> int | None:
    """The stamp of the newest copy of ``key`` visible to ``receiver`` at t, if newer than
    ``current`` (the stamp the receiver already uses); None when nothing newer is visible."""
    for s in range(t - 1, max(current, t - 1 - depth), -1):
        if not published.has(key, s):
            continue
        visible = s + 1 if model is None or not model.rules else \
            model.visible_from(key, receiver, s)
        if visible is not None and visible <= t:
            return s
    return None


class View:
    """One receiver's current view: the latest visible message per key."""

    def __init__(self, receiver: str, model: ImpairmentModel | None, steps: int) -> None:
        self.receiver = receiver
        self.model = model
        self.depth = horizon(model, steps)
        self.current: dict[str, Message] = {}

    def refresh(self, key: str, t: int, published: Published,
                fetch: Callable[[str, int], Message | None]) -> Message | None:
        """Bring ``key`` up to step t; ``fetch(key, stamp)`` returns the stored copy (or None
        if it has not arrived: then the view keeps its older copy and the caller may wait)."""
        now = self.current.get(key)
        stamp = needed_stamp(self.model, published, key, self.receiver, t,
                             now["step"] if now is not None else -1, self.depth)
        if stamp is not None:
            msg = fetch(key, stamp)
            if msg is not None:
                self.current[key] = msg
                return msg
        return now

    def pending(self, key: str, t: int, published: Published,
                have: Callable[[str, int], bool]) -> int | None:
        """The stamp this view still needs for ``key`` at t and does not have, or None."""
        now = self.current.get(key)
        stamp = needed_stamp(self.model, published, key, self.receiver, t,
                             now["step"] if now is not None else -1, self.depth)
        return stamp if stamp is not None and not have(key, stamp) else None


def account(links, model: ImpairmentModel | None, published: Published, key: str,
            receiver: str, t: int) -> None:
    """Count the copy of ``key`` stamped t-1 for ``receiver``: delivered or dropped."""
    if t < 1 or not published.has(key, t - 1):
        return
    if model is None or not model.rules or model.visible_from(key, receiver, t - 1) is not None:
        links.add_key(key, "delivered")
    else:
        links.add_key(key, "dropped")
