"""The ``swarmrt`` command line: the top of the tree, imported by nothing.

Subcommands import their modules lazily, so ``swarmrt --help`` and the role processes start
quickly. Expected failures print one line, ``swarmrt COMMAND: error: what was wrong; what to
do``, never a traceback, and exit with a status that says whose they are:

- 2: the command itself (bad arguments, a bad or unreadable config, map or file);
- 1: the world it meets (no such run, a run that has ended, a router nobody answers at, a
  command the run refused or never answered, a run that failed, a compose project, container
  or docker command that is not as the command needs, the machine's memory running out);
- 130: interrupted (Ctrl-C), at any moment, before the command started too; ``run`` and
  ``up`` also take SIGTERM (143) and SIGHUP (129) that way: the run stops, keeps its
  partial result and reaps its processes, and the one line says what it kept.

A traceback is left only to what is a bug.

- :mod:`.episodes`: ``run``, ``up``, ``maps``, ``calibrate``, ``experiment``, ``study``,
  ``report``;
- :mod:`.roles`: the role processes (``sim``, ``robot``, ``swarm-agent``, ``system-agent``,
  ``router``, ``telemetry``), started by the launcher or by docker-compose;
- :mod:`.faults`: ``fault``, the operator's live faults, and ``status``;
- :mod:`.keys`: ``keys``, the certificates of the secure bus, and ``compose``, a
  docker-compose file with one service (and certificate) per robot.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from typing import NoReturn

REDELIVER_AFTER = 0.01
"""Seconds after which an interrupt swallowed in a callback from C is sent again."""


class _Version(argparse.Action):
    """``--version``, reading the installed metadata only when asked (importlib.metadata
    costs every role process 3 MB otherwise)."""

    def __init__(self, option_strings, dest, **kwargs) -> None:
        super().__init__(option_strings, dest, nargs=0, help="show the version and exit")

    def __call__(self, parser, *_args) -> None:
        from importlib.metadata import PackageNotFoundError, version

        try:
            text = version("swarmrt")
        except PackageNotFoundError:
            text = "unknown (not installed)"
        parser.exit(message=f"swarmrt {text}\n")


class OneLineErrors(argparse.ArgumentParser):
    """An argument parser whose errors are one line, as every other expected failure of the
    command is (argparse prints its whole usage first, 6 to 17 lines for a mistyped choice).
    Subcommands' parsers are of the same class."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}; "
                     f"see `{self.prog} --help`\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    # imported here, inside main's handling of Ctrl-C: they bring numpy, the kernels and
    # cryptography, a second or so in which an interrupt would otherwise print a traceback
    from swarmrt.runtime.cli import episodes, faults, keys, roles

    parser = OneLineErrors(prog="swarmrt", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", required=True)
    episodes.add_commands(sub)
    roles.add_commands(sub)
    faults.add_commands(sub)
    keys.add_commands(sub)
    keys.add_compose_command(sub)
    return parser


def _os_error(err: OSError) -> str:
    """An OSError in words: what, on which file, and what to look at."""
    if isinstance(err, ConnectionError | TimeoutError) or err.filename is None:
        return str(err)
    where = err.filename if err.filename2 is None else f"{err.filename} -> {err.filename2}"
    return f"{where}: {err.strerror or err}; check the path and its permissions"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``swarmrt`` console script: one line, never a traceback, for an
    interrupt (Ctrl-C) at any moment, even while the modules are still being imported."""
    hook = _CallbackInterrupts()
    sys.unraisablehook = hook
    try:
        with _sigint_deferred() as seen:  # numba's C modules turn it into an ImportError
            from swarmrt.runtime.cli import episodes, faults, keys, roles  # noqa: F401
        if seen:
            return _interrupted(argv, signal.SIGINT, "before the command started")
        return _main(argv)
    except KeyboardInterrupt:  # before the command ran: _main handles it after
        return _interrupted(argv, signal.SIGINT, "before the command started")
    except Exception:
        if hook.signum is None:
            raise  # a bug
        return _interrupted(argv, hook.signum, "while numba compiled its kernels")
    finally:
        hook.close()


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[list[int]]:
    """Hold Ctrl-C while the subcommands' modules are imported, noting it in the list
    yielded: a KeyboardInterrupt raised inside a C extension's import (numba's
    ``_devicearray``) comes out as an ImportError traceback. Left alone when SIGINT is not
    Python's default (ignored, as the launcher may start roles, or a test's own handler) or
    off the main thread."""
    seen: list[int] = []
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield seen
        return
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: seen.append(signum))
    try:
        yield seen
    finally:
        signal.signal(signal.SIGINT, previous)


class _CallbackInterrupts:
    """``sys.unraisablehook`` while the command runs: Ctrl-C in a callback from C (numba's
    compiler calls back into Python as it caches a kernel) is swallowed there, printed as
    "Exception ignored", and the command went on, or numba failed with a traceback. This
    notes the signal instead and sends it again a moment later, from a thread (not to be
    taken in this hook), to be taken once the callback has returned."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.default = sys.unraisablehook
        self.timers: list[threading.Timer] = []

    def __call__(self, unraisable) -> None:
        if not isinstance(unraisable.exc_value, KeyboardInterrupt):
            self.default(unraisable)
            return
        self.signum = getattr(unraisable.exc_value, "signum", signal.SIGINT)
        timer = threading.Timer(REDELIVER_AFTER, signal.raise_signal, (self.signum,))
        self.timers.append(timer)
        timer.start()

    def close(self) -> None:
        """Put the previous hook back; send no signal the command no longer needs."""
        sys.unraisablehook = self.default
        for timer in self.timers:
            timer.cancel()


def _interrupted(argv: list[str] | None, signum: int, when: str) -> int:
    """The one line of a command interrupted outside its own handling; 128 + the signal."""
    words = [a for a in (sys.argv[1:] if argv is None else argv) if not a.startswith("-")]
    name = signal.Signals(signum).name
    print(f"swarmrt{' ' + words[0] if words else ''}: interrupted ({name}) {when}",
          file=sys.stderr)
    return 128 + signum


def _main(argv: list[str] | None) -> int:
    from swarmrt.runtime.ops.live import OpsError
    from swarmrt.runtime.ops.netfault import NetFaultError

    parser = build_parser()
    args = parser.parse_args(argv)
    if argv is None and getattr(args, "operator", False):
        # a process of its own that runs no kernel for many robots: no numba, so it starts in
        # a fraction of a second and takes little CPU from the run it talks to
        os.environ.setdefault("SWARMRT_JIT", "0")
    try:
        return int(args.func(args) or 0)
    except (OpsError, NetFaultError) as err:
        return _fail(args.command, str(err), 1)
    except ValueError as err:  # ConfigError, a bad map, argument or request, ...
        return _fail(args.command, str(err), 2)
    except BrokenPipeError:
        return _closed_stdout()
    except MemoryError:  # a size no bound caught: say so, not numpy's traceback
        return _fail(args.command, "out of memory; use a smaller map, fewer robots, episodes "
                                   "or steps", 1)
    except OSError as err:  # a file is the command's (2); a connection is the run's (1)
        file = err.filename is not None or isinstance(err, FileNotFoundError)
        return _fail(args.command, _os_error(err), 2 if file else 1)
    except KeyboardInterrupt as err:  # Ctrl-C, or a run's SIGTERM / SIGHUP (Interrupted)
        detail = getattr(err, "detail", "")
        print(f"swarmrt {args.command}: interrupted ({getattr(err, 'signame', 'SIGINT')})"
              + (f"; {detail}" if detail else ""), file=sys.stderr)
        return getattr(err, "exit_code", 130)


def _closed_stdout() -> int:
    """The reader of our output went away (``swarmrt status | head``): stop quietly."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 1


def _fail(command: str, message: str, code: int) -> int:
    print(f"swarmrt {command}: error: {' '.join(message.split())}", file=sys.stderr)
    return code
