"""What every role process shares beyond its node: its run config, the lockstep loop, the wait
for a body message, and the frame of the process itself (logging, exit)."""

from __future__ import annotations

import json
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path

from swarmrt.runtime.bus.node import Message, Node, SimGone
from swarmrt.runtime.config import RunConfig, from_dict, load

log = logging.getLogger("swarmrt")


def load_run_config(path: Path) -> RunConfig:
    """A role's run config: the launcher's config.json, or a TOML run config (compose)."""
    path = Path(path)
    if path.suffix == ".toml":
        return load(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"cannot read run config {path}: {err}") from None
    return from_dict(data)


def lockstep(node: Node, token, step: Callable[[int, Message], bool]) -> int:
    """Answer the sim's start-up probes, then call ``step(t, clock)`` for every step from the
    node's first clock to the final one (or until it returns False); then close. Exit code 3
    when the sim is gone. Call it once every subscription is declared and the role's kernels
    are loaded: the sim starts step 0 only when every role has answered."""
    code = 0
    try:
        node.answer_probes()
        t = node.first_step()
        while True:
            clock = node.clock(t)
            t = clock["step"]
            if clock["final"] or not step(t, clock):
                break
            t += 1
    except SimGone as err:
        log.error("%s", err)
        code = 3
    token.close()
    node.close(send_stats=code == 0)
    return code


def wait_body(node: Node, key: str, t: int) -> Message | None:
    if node.wait(lambda: node.mail.has(key, t) or node.sim_gone, node.cfg.runtime.step_timeout):
        return node.mail.get(key, t)
    node.note_late(key, t)
    return None



LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def _setup_logging(role: str) -> None:
    """Log to stderr at ``SWARMRT_LOG`` (a level name, default INFO); an unknown name is
    reported in the log and INFO is used, so a typo cannot stop a role."""
    wanted = os.environ.get("SWARMRT_LOG", "INFO")
    level = wanted.upper() if wanted.upper() in LEVELS else "INFO"
    logging.basicConfig(level=level, stream=sys.stderr,
                        format=f"%(asctime)s {role} %(levelname)s %(message)s")
    if level != wanted.upper():
        log.warning("SWARMRT_LOG=%r is not a level (%s): logging at INFO", wanted,
                    ", ".join(LEVELS))



PROFILE_ENV = "SWARMRT_PROFILE"
"""A directory: every role process then runs its main thread under cProfile and writes
``<role>-<pid>.prof`` there when it ends, e.g. ``SWARMRT_PROFILE=/tmp/prof swarmrt up ...``
(the launcher's children inherit it); read them with ``pstats``."""

PROFILE_CLOCK_ENV = "SWARMRT_PROFILE_CLOCK"
"""``cpu`` (default): the profile counts the main thread's CPU time, so waiting for messages
and being preempted by the other processes of a busy machine cost nothing in it; ``wall``:
elapsed time, where the waits show (in ``SimpleQueue.get``)."""


def _profiler():
    """A running cProfile.Profile when ``SWARMRT_PROFILE`` is set, else None."""
    if not os.environ.get(PROFILE_ENV):
        return None
    import cProfile
    import time

    clock = os.environ.get(PROFILE_CLOCK_ENV, "cpu")
    if clock not in ("cpu", "wall"):
        log.warning("%s=%r is neither 'cpu' nor 'wall': profiling CPU time",
                    PROFILE_CLOCK_ENV, clock)
    profiler = cProfile.Profile(time.perf_counter if clock == "wall" else time.thread_time)
    profiler.enable()
    return profiler


def _dump_profile(profiler, name: str) -> None:
    """Write the role's profile into ``SWARMRT_PROFILE`` (created if missing); a directory
    that cannot be written costs a warning, never the role's exit code."""
    profiler.disable()
    where = Path(os.environ[PROFILE_ENV]) / f"{name.replace('/', '-')}-{os.getpid()}.prof"
    try:
        where.parent.mkdir(parents=True, exist_ok=True)
        profiler.dump_stats(where)
    except OSError as err:
        log.warning("%s: could not write its profile to %s: %s", name, where, err)


def run_role(name: str, body) -> int:
    """Run a role's main and end the process right after it.

    Zenoh's native threads can keep an interpreter from finishing its shutdown even after
    the session is closed; a role has flushed and closed everything it owns by then, so it
    leaves with ``os._exit``. That exit would also swallow the traceback of an error nobody
    expected (a bug), so such an error is logged with its traceback first: the role's log
    is where the launcher's "see <role>.log" points.
    """
    _setup_logging(name)
    code = 1
    profiler = _profiler()
    try:
        code = int(body() or 0)
    except (ValueError, OSError, TimeoutError, SimGone) as err:
        log.error("%s: %s", name, err)
    except KeyboardInterrupt:
        log.error("%s: interrupted (SIGINT)", name)
        code = 130
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 1
    except BaseException:
        log.exception("%s: failed on an unexpected error", name)
    finally:
        if profiler is not None:
            _dump_profile(profiler, name)
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code
