"""Reaching a live run from outside: where it is, whether it is still going, a session to it.

A run is found from the ``run.json`` of a local ``swarmrt up --out DIR`` (it names the run's
router and id, and in a secure run the operator's certificate; the launcher marks it
``ended_at`` when the run is over), from a docker-compose project (the body router's port
published on the host, the sim's run id, the operator's certificate beside the router's), or
from a router named with ``--connect``; ``--tls`` names the operator's certificate directory
instead. Everything that can go wrong on the way (no such run, a
run that has ended, a router nobody answers at, a command the sim refused or never answered)
is an :class:`OpsError`: one line saying what was wrong and what to do, never a traceback.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarmrt.runtime.ops import netfault

DEFAULT_RUN = Path("results/latest")
"""The run directory the commands look at when given none (``make run``'s)."""
CONNECT_TIMEOUT = 3.0
"""Seconds to open a session to the run's router before saying it cannot be reached."""


class OpsError(RuntimeError):
    """An operator command that could not be done; its message says why and what to do."""


@dataclass(frozen=True)
class RunAddress:
    """Where a live run is: its router endpoint and run id, and how to name it to a person."""

    endpoint: str
    run_id: str
    where: str
    """E.g. ``the run in results/latest``, ``compose project swarm``."""
    hint: str
    """The options that name this run again, e.g. ``--run results/latest``."""
    tls: Path | None = None
    """The operator's certificate directory (a secure run), or None."""
    run_dir: Path | None = None
    """The run's output directory, when it was found from its run.json (a local run)."""


def locate(run_dir: Path | None = None, project: str | None = None,
           connect: str | None = None, run_id: str | None = None,
           tls: Path | None = None) -> RunAddress:
    """The address of a live run: the router ``connect``, the compose ``project``, the run in
    ``run_dir``; with none of them the run in results/latest, else the compose project
    of the current directory. ``tls`` (the operator's certificate directory) wins over the
    one the run names. Raises :class:`OpsError` if there is no live run there."""
    if connect:
        return RunAddress(connect, run_id or "swarm", f"the run at {connect}",
                          f"--connect {connect}", tls)
    if project:
        return _compose(project, run_id, tls)
    directory = run_dir or DEFAULT_RUN
    if (directory / "run.json").exists() or run_dir is not None:
        return _local(directory, run_id, tls)
    try:
        return _compose(netfault.default_project(), run_id, tls)
    except OpsError as err:
        raise OpsError(f"no run to talk to: {directory}/run.json does not exist (start a run "
                       f"with `swarmrt up --out DIR` and pass --run DIR), and {err}") from None


def _local(directory: Path, run_id: str | None, tls: Path | None) -> RunAddress:
    path = directory / "run.json"
    hint = f"--run {directory}"
    if not path.exists():
        raise OpsError(f"no run in {directory}: it holds no run.json (start one with "
                       f"`swarmrt up --out {directory}`, or name a compose run with --project)")
    info = _run_json(path, directory)
    endpoint, found_id = info["endpoint"], info["run_id"]
    if info.get("ended_at") is not None:
        ended = _local_time(info["ended_at"])
        raise OpsError(f"the run in {directory} ({found_id}) has ended: at {ended}, exit "
                       f"{info.get('exit')}; its results are in {directory}/result.json "
                       f"(start a new run with `swarmrt up --out {directory}`)")
    pid = info.get("launcher_pid")
    if isinstance(pid, int) and not _alive(pid):
        raise OpsError(f"the run in {directory} ({found_id}) is not running: its launcher "
                       f"(pid {pid}) is gone; whatever it left is in {directory}")
    found_tls = Path(info["tls"]) if info.get("tls") else None
    return RunAddress(endpoint, run_id or found_id, f"the run in {directory} ({found_id})",
                      hint, tls or found_tls, directory)


def ended(address: RunAddress) -> str | None:
    """How the local run at ``address`` is over, as its run.json says now (``ended at T
    (exit N)``, or its launcher gone), or None: still going, not a local run, or a run.json
    that cannot be read any more (a new run starting there, say)."""
    if address.run_dir is None:
        return None
    try:
        info = _run_json(address.run_dir / "run.json", address.run_dir)
    except OpsError:
        return None
    if info.get("ended_at") is not None:
        return f"ended at {_local_time(info['ended_at'])} (exit {info.get('exit')})"
    pid = info.get("launcher_pid")
    if isinstance(pid, int) and not _alive(pid):
        return f"stopped (its launcher, pid {pid}, is gone)"
    return None


def _local_time(stamp: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(stamp))


_RUN_JSON_TYPES = {"endpoint": (str,), "run_id": (str,), "tls": (str, type(None)),
                   "ended_at": (int, float, type(None)), "launcher_pid": (int, type(None))}
"""The fields of run.json this module reads, and the types each may have."""


def _run_json(path: Path, directory: Path) -> dict[str, Any]:
    """``path`` read and checked: its fields of the right types, a launcher pid and an end
    time that can be one; else OpsError."""
    def bad(why: str) -> OpsError:
        return OpsError(f"{path} is not a run's run.json ({why}); is {directory} the output "
                        f"directory of `swarmrt up`?")

    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise bad(f"{type(err).__name__}: {err}") from None
    if not isinstance(info, dict):
        raise bad(f"it holds a {type(info).__name__}, not a map")
    for name, types in _RUN_JSON_TYPES.items():
        if name not in info and type(None) not in types:
            raise bad(f"no {name}")
        value = info.get(name)
        if isinstance(value, bool) or not isinstance(value, types):
            raise bad(f"{name} is {value!r}")
    why = _address_problem(info["endpoint"], info["run_id"])
    if why is not None:
        raise bad(why)
    ended, pid = info.get("ended_at"), info.get("launcher_pid")
    if ended is not None and not 0 <= ended < 2**33:  # a time of this era, in seconds
        raise bad(f"ended_at is {ended!r}")
    if pid is not None and not 0 < pid < 2**31:
        raise bad(f"launcher_pid is {pid!r}")
    return info


def _address_problem(endpoint: str, run_id: str) -> str | None:
    """What is wrong with a run.json's endpoint or run id, or None (found here, it names
    run.json; found when the session opens, it reads as if the command's options were)."""
    from swarmrt.runtime.bus.keys import Keys
    from swarmrt.runtime.bus.transport import zenoh_config

    try:
        zenoh_config("client", connect=[endpoint])  # the one rule of what an endpoint is
        Keys(run_id)
    except ValueError as err:
        return str(err)
    return None


def _compose(project: str, run_id: str | None, tls: Path | None) -> RunAddress:
    try:
        endpoint, found_id, found_tls = netfault.endpoint(project)
    except netfault.NetFaultError as err:
        raise OpsError(f"no live run in compose project {project!r}: {err} (start one with "
                       f"`docker-compose -p {project} up`)") from None
    return RunAddress(endpoint, run_id or found_id, f"compose project {project!r}",
                      f"--project {project}", tls or found_tls)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: it exists
        return True
    return True


@contextmanager
def session(address: RunAddress, timeout: float = CONNECT_TIMEOUT) -> Iterator:
    """A Zenoh session to the run's router, closed at the end; :class:`OpsError` if nothing
    answers there."""
    from swarmrt.runtime.bus.security import TlsFiles
    from swarmrt.runtime.bus.transport import ZenohBus

    tls = TlsFiles.from_dir(address.tls) if address.tls is not None else None
    if tls is not None:
        tls.check()  # a damaged certificate is the file's fault (ValueError), not the run's
    try:
        bus = ZenohBus(address.endpoint, connect_timeout=timeout, tls=tls)
    except ConnectionError as err:
        why = "" if tls is None else f"; {err}"  # in TLS, a certificate it refuses too
        raise OpsError(f"cannot reach {address.where}: no router answers at "
                       f"{address.endpoint} (has the run ended?){why}") from None
    try:
        yield bus
    finally:
        bus.close()
