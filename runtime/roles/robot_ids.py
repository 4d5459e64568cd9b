"""The sim's join desk: which robot process holds which robot id.

A robot process joins by asking for an id (``body/join``); the sim grants one, the same for
every copy of one request. A robot whose process dies is failed (its body stays where it
stopped) and its id is free again: a restarted process may claim it back, and the robot
comes back at the first step boundary after the new process's token appears.
"""

from __future__ import annotations


class RobotIds:
    """The ids of a run of ``n`` robots: granted, failed, and claimed back."""

    def __init__(self, n: int, secure: bool) -> None:
        self.n = n
        self.secure = secure
        self.joined: dict[str, int] = {}
        """The id granted to each join request (its nonce)."""
        self.failed: set[int] = set()
        """Robots whose process is gone."""
        self.rejoining: set[int] = set()
        """Failed robots whose id a new process has been granted."""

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
        taken = set(self.joined.values()) - (self.failed - self.rejoining)
        if 0 <= want < self.n and (want not in taken or self.secure):
            choice = want
        else:
            free = [i for i in range(self.n) if i not in taken]
            if not free:
                return None
            choice = free[0]
        if choice in self.failed:
            self.rejoining.add(choice)
        return choice

    def fail(self, rid: int) -> None:
        """Robot ``rid``'s process is gone."""
        self.failed.add(rid)

    def back(self, alive: set[int]) -> list[int]:
        """The failed robots claimed back whose new process is alive now (no longer
        failed), in id order."""
        back = sorted(self.rejoining & alive)
        for rid in back:
            self.rejoining.discard(rid)
            self.failed.discard(rid)
        return back
