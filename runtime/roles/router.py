"""The router process (``swarmrt router``): plain, or secure (TLS with client certificates and
the access control generated from ROUTES, :mod:`swarmrt.runtime.bus.security`)."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

from swarmrt.runtime.bus.security import TlsFiles

log = logging.getLogger("swarmrt")


ROUTER_GRACE = 2.0
"""Seconds a router with ``--exit-with-sim`` keeps routing after the sim's token vanished."""
READY_FD_ENV = "SWARMRT_READY_FD"
"""A file descriptor (the write end of a pipe the launcher passes to its router) on which
``swarmrt router`` reports, in one JSON line, that it listens, ``{"listening": ENDPOINT}``
(its Zenoh session is open, so the listener is its own), or why it cannot,
``{"error": MESSAGE, "in_use": BOOL}``; it closes the descriptor right after. The launcher
then knows its own router listens, which a TCP connect to the port cannot tell it (another
process may have taken the port)."""
PLAIN_WARNING = ("plain mode: no TLS and no access control; any process that reaches {listen} "
                 "can join the run and publish on any key. For a shared network listen on "
                 "tls/... with certificates from `swarmrt keys` (docs/protocol.md, secure mode)")


def router_security(listen: str, run_id: str, robots: int | None, pool: int | None,
                    tls_dir: Path | None) -> tuple[TlsFiles | None, dict[str, Any] | None]:
    """(TLS files, access control) of a router listening on ``listen``: both None for a plain
    ``tcp/...`` router (which says so once it listens), else its certificate (``tls_dir`` or
    ``SWARMRT_TLS``) and the access control of run ``run_id`` with ``robots`` robots and
    ``pool`` pool agents."""
    from swarmrt.runtime.bus.security import (
        TLS_ENV,
        access_control,
        is_secure,
        roster,
        tls_from_env,
    )

    if not is_secure(listen):
        return None, None
    tls = TlsFiles.from_dir(tls_dir) if tls_dir else tls_from_env()
    if tls is None:
        raise ValueError(f"a router on {listen} needs its certificate: --tls DIR or {TLS_ENV} "
                         "(the router/ directory `swarmrt keys` writes)")
    if robots is None or pool is None:
        raise ValueError("a secure router needs the run's roles for its access control: "
                         "--config FILE, or --robots N --pool K")
    acl = access_control(run_id, roster(robots, pool))
    log.info("secure: TLS with client certificates of the CA in %s; access control for run "
             "%s (%d robots, a pool of %d): %d rules", tls.ca, run_id, robots, pool,
             len(acl["rules"]))
    return tls, acl


def run_router_command(listen: str, exit_with_sim: str | None = None,
                       tls: TlsFiles | None = None,
                       access_control: dict[str, Any] | None = None) -> int:
    """``swarmrt router``: a Zenoh router until SIGINT/SIGTERM, or (``exit_with_sim``: a run
    id) until the sim of that run has come and gone, so a compose run ends by itself.

    A plain router warns that it is plain once it listens: a router that cannot listen (a
    port in use) says only that, in one line. With ``SWARMRT_READY_FD`` it also reports
    either to that descriptor (:data:`READY_FD_ENV`)."""
    import signal
    import threading

    from swarmrt.runtime.bus.keys import Keys
    from swarmrt.runtime.bus.transport import ListenFailed, Router

    stop = threading.Event()
    seen: list[bool] = []

    def on_sim(_key: str, alive: bool) -> None:
        if alive:
            seen.append(True)
        elif seen:
            log.info("the sim of run %s is gone; the router stops in %.0f s", exit_with_sim,
                     ROUTER_GRACE)
            threading.Timer(ROUTER_GRACE, stop.set).start()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        opened = Router(listen, tls, access_control)
    except (ValueError, OSError) as err:  # ListenFailed; a bad endpoint or certificate
        report_ready({"error": str(err), "in_use": isinstance(err, ListenFailed)
                      and err.in_use})
        raise
    with opened as router:
        if tls is None:
            log.warning(PLAIN_WARNING.format(listen=listen))
        if exit_with_sim is None:
            log.info("zenoh router listening on %s", listen)
        else:
            log.info("zenoh router listening on %s until the sim of run %s ends", listen,
                     exit_with_sim)
            router.watch_alive(Keys(exit_with_sim).alive("sim"), on_sim)
        report_ready({"listening": listen})  # after its log says so: the launcher reads it
        while not stop.wait(0.2):
            pass
    return 0


def report_ready(fields: dict[str, Any]) -> None:
    """Write ``fields`` as one JSON line to the descriptor ``SWARMRT_READY_FD`` names, if any,
    and close it; only the first call writes. A descriptor that cannot be written (the
    launcher is gone) costs a warning, never the router."""
    fd = os.environ.pop(READY_FD_ENV, None)
    if fd is None:
        return
    try:
        with os.fdopen(int(fd), "w", encoding="utf-8") as pipe:
            pipe.write(json.dumps(fields) + "\n")
    except (OSError, ValueError) as err:
        log.warning("%s=%s: cannot report to it: %s", READY_FD_ENV, fd, err)
