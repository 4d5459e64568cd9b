"""The sim's join desk: which robot process holds which robot id.

A robot process joins by asking for an id (``body/join``); the sim grants one, the same for
every copy of one request. A robot whose process dies is failed (its body stays where it
stopped) and its id is free again: a restarted process may claim it back, and the robot
comes back at the first step boundary after the new process's token appears. A claim whose
process never shows its token (it died while starting) lapses after ``claim_timeout``
seconds, so the id is not lost for good.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class RobotIds:
    """The ids of a run of ``n`` robots: granted, failed, and claimed back."""

    def __init__(self, n: int, secure: bool, claim_timeout: float = 60.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.n = n
        self.secure = secure
        self.claim_timeout = claim_timeout
        self._clock = clock
        self.joined: dict[str, int] = {}
        """The id granted to each join request (its nonce)."""
        self.failed: set[int] = set()
        """Robots whose process is gone."""
        self.rejoining: dict[int, float] = {}
        """Failed robots whose id a new process has been granted, and when (by ``clock``)."""

    def join(self, nonce: str, want: int) -> int | None:
        """The id for join request ``nonce`` (a repeated request gets the same one); None
        when every id is taken."""
        rid = self.joined.get(nonce)
        if rid is None:
            rid = self.grant(want)
            if rid is not None:
                self.joined[nonce] = rid
        return rid

    def grant(self, want: int) -> int | None:
        """An id for a joining robot process: the one it wants if free, else the lowest free
        one; a failed robot's id is free (its body waits where it stopped).

        Secure mode: the id it wants, taken or not. Only the holder of that robot's
        certificate can act as it (the router refuses its keys and its token to anyone
        else), and a join does not say who sent it: an impostor that asked first must not
        keep the real robot out."""
        self._lapse_claims()
        taken = set(self.joined.values()) - (self.failed - self.rejoining.keys())
        if 0 <= want < self.n and (want not in taken or self.secure):
            choice = want
        else:
            free = [i for i in range(self.n) if i not in taken]
            if not free:
                return None
            choice = free[0]
        if choice in self.failed:
            self.rejoining[choice] = self._clock()
        return choice

    def _lapse_claims(self) -> None:
        """Forget claims older than ``claim_timeout`` whose process has not come back."""
        now = self._clock()
        for rid in [r for r, since in self.rejoining.items() if now - since > self.claim_timeout]:
            del self.rejoining[rid]

    def fail(self, rid: int) -> None:
        """Robot ``rid``'s process is gone."""
        self.failed.add(rid)

    def back(self, alive: set[int]) -> list[int]:
        """The failed robots claimed back whose new process is alive now (no longer
        failed), in id order."""
        back = sorted(self.rejoining.keys() & alive)
        for rid in back:
            del self.rejoining[rid]
            self.failed.discard(rid)
        return back
