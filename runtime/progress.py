"""Progress of long work (experiments, calibration, training, runs), shown as a person expects.

On a terminal, a tqdm bar redrawn in place. Anywhere else (a log file, a pipe, CI) a redraw
would pile hundreds of ``\\r`` frames onto one line, so a plain line is written instead every
``every`` seconds, plus one at the end (``every`` 0: no plain lines at all); ``emit`` sends those
lines elsewhere (e.g. a logger, so a role process's log shows them with its other lines).
``quiet`` shows nothing. :meth:`Progress.write`
prints a message without tearing the bar, :meth:`Progress.begin` restarts the clock when the
work proper starts after a start-up (a run's step 0).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from typing import IO, Any

from tqdm import tqdm

PLAIN_EVERY = 30.0
"""Seconds between two plain lines when the stream is not a terminal."""
FALLBACK_COLUMNS = 100
"""The bar's width on a terminal that reports no size (a pty of `script`, `docker exec -t`):
tqdm sizes itself from the terminal and draws nothing at 0 columns."""


def terminal_columns(stream: IO[str]) -> int:
    """The width of the terminal ``stream`` writes to (0: unknown, or not a terminal)."""
    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, OSError, ValueError):
        return 0


def is_terminal(stream: IO[str]) -> bool:
    """Whether ``stream`` is an interactive terminal."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except ValueError:  # closed
        return False


class Progress:
    """Progress towards ``total`` units of work, with a few named figures beside it.

    Args:
        total: Units of work in all (e.g. world-steps).
        desc: What is progressing, e.g. ``experiment``.
        unit: The unit's name, e.g. ``step``.
        stream: Where to show it (default stderr).
        every: Seconds between plain lines off a terminal (0: no plain lines).
        quiet: Show nothing.
        emit: Where plain lines go instead of ``stream`` (then never a bar).
    """

    def __init__(self, total: int, desc: str, unit: str = "it", stream: IO[str] | None = None,
                 every: float = PLAIN_EVERY, quiet: bool = False,
                 emit: Callable[[str], None] | None = None) -> None:
        self.total = max(int(total), 1)
        self.desc = desc
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.every = every
        self.done = 0
        self.figures: dict[str, Any] = {}
        self.started = time.monotonic()
        self.last_line = self.started
        self.closed = False
        self.emit = emit
        self.bar = None
        if not quiet and emit is None and is_terminal(self.stream):
            size: dict[str, Any] = ({"dynamic_ncols": True} if terminal_columns(self.stream)
                                    else {"ncols": FALLBACK_COLUMNS, "nrows": 20})
            self.bar = tqdm(total=self.total, desc=desc, unit=unit, file=self.stream,
                            unit_scale=True, mininterval=0.25, **size)
        self.plain = not quiet and self.bar is None and every > 0
        self.unshown = False
        """Whether the state has changed since the last plain line (close adds one then; none
        when nothing ever happened, e.g. a run that failed before its first step)."""

    def update_to(self, done: int, **figures: Any) -> None:
        """``done`` units so far (absolute, not an increment); ``figures`` shown beside."""
        done = min(max(int(done), 0), self.total)
        self.figures.update(figures)
        if self.bar is not None:
            self.bar.update(done - self.done)
            if figures:
                self.bar.set_postfix_str(self._figures(), refresh=False)
        if done != self.done or figures:
            self.unshown = True
        self.done = done
        now = time.monotonic()
        if self.plain and now - self.last_line >= self.every:
            self._plain_line(now)

    def line(self, now: float | None = None) -> str:
        """The plain line: ``desc: done/total unit (pct), rate, ETA; figures``."""
        now = time.monotonic() if now is None else now
        elapsed = max(now - self.started, 1e-9)
        rate = self.done / elapsed
        text = f"{self.desc}: {self.done}/{self.total} {self.unit}s ({self.done / self.total:.0%})"
        text += f", {rate:.1f} {self.unit}s/s"
        if self.done >= self.total:
            text += f", took {elapsed:.0f} s"
        elif self.done > 0:
            text += f", ETA {(self.total - self.done) / rate:.0f} s"
        figures = self._figures()
        return f"{text}; {figures}" if figures else text

    def _figures(self) -> str:
        return ", ".join(f"{k} {v}" for k, v in self.figures.items() if v is not None)

    def _plain_line(self, now: float) -> None:
        if self.emit is not None:
            self.emit(self.line(now))
        else:
            self.stream.write(self.line(now) + "\n")
            self.stream.flush()
        self.last_line = now
        self.unshown = False

    def begin(self) -> None:
        """The work proper starts now: rate and ETA count from here (not from a start-up)."""
        self.started = self.last_line = time.monotonic()
        if self.bar is not None:
            self.bar.reset(total=self.total)
            self.bar.update(self.done)

    def write(self, text: str) -> None:
        """Print one message line (a warning, a note) above the bar, or on the stream."""
        if self.bar is not None:
            self.bar.write(text, file=self.stream)
        elif self.emit is not None:
            self.emit(text)
        else:
            self.stream.write(text + "\n")
            self.stream.flush()

    def close(self) -> None:
        """End the display (off a terminal, a last plain line unless the last one shown is
        already of the final state)."""
        if self.closed:
            return
        self.closed = True
        if self.bar is not None:
            self.bar.set_postfix_str(self._figures(), refresh=False)
            self.bar.close()
        elif self.plain and self.unshown:
            self._plain_line(time.monotonic())

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
