"""Stopping a run by a signal: Ctrl-C, ``kill`` (SIGTERM) and a closed terminal (SIGHUP) all
take Ctrl-C's path, so the run keeps its partial result and reaps its children.

Used by the one-process runners (:mod:`swarmrt.runtime.episode.local`) and the launcher of a
local swarm (:mod:`swarmrt.runtime.roles.launcher`); the CLI prints :class:`Interrupted`'s
one line and exits with its code.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable
from typing import Any


class Interrupted(KeyboardInterrupt):
    """A stop signal (SIGINT, SIGTERM, SIGHUP) on Ctrl-C's path: the run stops, keeps its
    partial result and reaps its children; the command then exits ``128 + signum`` (130,
    143, 129) with one line saying so and, in ``detail``, what was kept."""

    def __init__(self, signum: int, detail: str = "") -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)
        self.exit_code = 128 + int(signum)
        self.signame = signal.Signals(signum).name
        self.detail = detail


def exit_code(err: BaseException) -> int:
    """The exit status of an interrupted run: 128 + the signal (a bare KeyboardInterrupt:
    Ctrl-C's 130)."""
    return getattr(err, "exit_code", 128 + signal.SIGINT)


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@contextlib.contextmanager
def stop_signals(defer: Callable[[int], bool] | None = None):
    """While in this block, SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted`, so that a
    ``kill``, ``docker stop`` or a closed terminal stops the run as Ctrl-C does (its partial
    result kept, its children reaped) instead of killing this process and leaving them.

    SIGINT is taken even when this process started with it ignored, as a shell starts a
    background job (``swarmrt up &`` in a script): it is the documented way to stop a run.
    A SIGHUP ignored by ``nohup`` stays ignored. ``defer(signum)``: when it returns true the
    signal is taken for later (the run stops at its next step boundary); a second signal
    raises at once. Outside the main thread the signals are left alone."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, _frame: Any) -> None:
        if defer is not None and defer(signum):
            return
        raise Interrupted(signum)

    previous = {}
    for sig in STOP_SIGNALS:
        old = signal.getsignal(sig)
        if sig == signal.SIGHUP and old == signal.SIG_IGN:
            continue
        previous[sig] = old
        signal.signal(sig, stop)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)
