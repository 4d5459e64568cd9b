"""The role processes' subcommands: ``sim``, ``robot``, ``swarm-agent``, ``system-agent``,
``router`` and ``telemetry``. The launcher starts them as ``python -P -m swarmrt.runtime.cli
ROLE ...``; docker-compose starts them with the same options from the environment."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from swarmrt.runtime.bus.security import TLS_ENV


def _env(name: str) -> str | None:
    return os.environ.get(name) or None


def seconds(text: str) -> float:
    """An argparse type: a number of seconds, finite and >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not 0.0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: expected seconds >= 0")
    return value


def connect_options(p: argparse.ArgumentParser) -> None:
    """The options of a process that joins a run: routers, run id, run config."""
    p.add_argument("--connect", default=_env("SWARMRT_CONNECT"),
                   help="router endpoint of both links, e.g. tcp/127.0.0.1:7447 "
                        "(env SWARMRT_CONNECT)")
    p.add_argument("--body", default=_env("SWARMRT_BODY"),
                   help="router endpoint of the body link (default: --connect; env SWARMRT_BODY)")
    p.add_argument("--radio", default=_env("SWARMRT_RADIO"),
                   help="router endpoint of the radio link (default: --connect; "
                        "env SWARMRT_RADIO)")
    p.add_argument("--run-id", default=_env("SWARMRT_RUN_ID") or "swarm",
                   help="run id: the key prefix swarmrt/<run-id> (env SWARMRT_RUN_ID)")
    p.add_argument("--config", type=Path, default=_env("SWARMRT_CONFIG"),
                   help="run config: the launcher's config.json or a TOML file "
                        "(env SWARMRT_CONFIG)")


def endpoints(a: argparse.Namespace) -> tuple[str, str]:
    """(body, radio) endpoints from the options; errors name what is missing."""
    body = a.body or a.connect
    radio = a.radio or a.connect
    if not body or not radio:
        raise ValueError("no router endpoint: pass --connect (or --body and --radio), or set "
                         "SWARMRT_CONNECT")
    if a.config is None:
        raise ValueError("no run config: pass --config FILE or set SWARMRT_CONFIG")
    return body, radio


def _robot(a: argparse.Namespace) -> int:
    from swarmrt.runtime.roles.base import run_role
    from swarmrt.runtime.roles.robot import run_robot

    return run_role("robot", lambda: run_robot(*endpoints(a), a.run_id, a.config, a.id))


def _swarm_agent(a: argparse.Namespace) -> int:
    from swarmrt.runtime.roles.base import run_role
    from swarmrt.runtime.roles.swarm_agent import run_swarm_agent

    return run_role(f"swarm-agent/{a.index}", lambda: run_swarm_agent(
        endpoints(a)[1], a.run_id, a.config, a.index))


def _system_agent(a: argparse.Namespace) -> int:
    from swarmrt.runtime.roles.base import run_role
    from swarmrt.runtime.roles.system_agent import run_system_agent

    return run_role("system-agent", lambda: run_system_agent(endpoints(a)[1], a.run_id,
                                                             a.config))


def _router(a: argparse.Namespace) -> int:
    from swarmrt.runtime.roles.base import run_role
    from swarmrt.runtime.roles.router import router_security, run_router_command

    def main() -> int:
        from swarmrt.runtime.bus.security import access_control, is_secure, roster

        robots, pool = _roster(a) if a.print_acl or is_secure(a.listen) else (None, None)
        if a.print_acl:
            if robots is None or pool is None:
                raise ValueError("--print-acl needs the run's roles: --config FILE, or "
                                 "--robots N --pool K")
            print(json.dumps(access_control(a.run_id, roster(robots, pool)), indent=2))
            return 0
        tls, acl = router_security(a.listen, a.run_id, robots, pool, a.tls)
        return run_router_command(a.listen, a.run_id if a.exit_with_sim else None, tls, acl)

    return run_role("router", main)


def _roster(a: argparse.Namespace) -> tuple[int | None, int | None]:
    """(robots, pool) of a router's access control: --robots/--pool, else the run config."""
    robots, pool = a.robots, a.pool
    if a.config is not None:
        from swarmrt.runtime.roles.base import load_run_config

        cfg = load_run_config(a.config)
        robots = cfg.run.robots if robots is None else robots
        pool = cfg.system.swarm_agents + 1 if pool is None else pool
    return robots, pool


def _sim(a: argparse.Namespace) -> int:
    from swarmrt.runtime.roles.base import run_role
    from swarmrt.runtime.roles.sim import run_sim

    return run_role("sim", lambda: run_sim(*endpoints(a), a.run_id, a.config, a.out, a.pool,
                                           a.wait_telemetry, a.progress_every))


def _telemetry(a: argparse.Namespace) -> int:
    from swarmrt.runtime.roles.base import run_role
    from swarmrt.runtime.roles.telemetry_bridge import run_telemetry

    return run_role("telemetry", lambda: run_telemetry(endpoints(a)[0], a.run_id, a.config,
                                                       a.out, a.rerun, a.url))


def add_commands(sub) -> None:
    """Register the role processes' subcommands."""
    p = sub.add_parser("robot", help="one robot process")
    connect_options(p)
    p.add_argument("--id", type=int, help="robot id to ask for (default: any free one)")
    p.set_defaults(func=_robot)

    p = sub.add_parser("swarm-agent", help="one swarm agent of the pool")
    connect_options(p)
    p.add_argument("--index", type=int, required=True, help="pool index (0, 1, ...)")
    p.set_defaults(func=_swarm_agent)

    p = sub.add_parser("system-agent", help="the system agent")
    connect_options(p)
    p.set_defaults(func=_system_agent)

    p = sub.add_parser("router", help="a Zenoh router (tls/...: TLS, client certificates "
                                      "and access control)")
    p.add_argument("--listen", default="tcp/127.0.0.1:7447",
                   help="tcp/HOST:PORT (plain) or tls/HOST:PORT (secure)")
    p.add_argument("--exit-with-sim", action="store_true",
                   help="exit once the sim of --run-id has come and gone (compose)")
    p.add_argument("--run-id", default=_env("SWARMRT_RUN_ID") or "swarm",
                   help="run id (key prefix swarmrt/<run-id>) for --exit-with-sim and the "
                        "access control (env SWARMRT_RUN_ID)")
    p.add_argument("--tls", type=Path, default=_env(TLS_ENV),
                   help=f"secure: the router's certificate directory (env {TLS_ENV})")
    p.add_argument("--config", type=Path, default=_env("SWARMRT_CONFIG"),
                   help="secure: the run config the access control is for (robots; pool = "
                        "[system] swarm_agents + 1; env SWARMRT_CONFIG)")
    p.add_argument("--robots", type=int, help="secure: robots of the run (instead of --config)")
    p.add_argument("--pool", type=int, help="secure: pool swarm agents (instead of --config)")
    p.add_argument("--print-acl", action="store_true",
                   help="print the access control (JSON) it would load, and exit")
    p.set_defaults(func=_router)

    p = sub.add_parser("sim", help="the simulator process")
    connect_options(p)
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--pool", type=int, required=True, help="swarm agents to wait for")
    p.add_argument("--wait-telemetry", action="store_true",
                   help="also wait for the telemetry bridge before step 0 (compose)")
    p.add_argument("--progress-every", type=seconds,
                   default=_env("SWARMRT_PROGRESS_EVERY") or "10",
                   help="seconds between two progress lines in the log, 0: none (default 10; "
                        "env SWARMRT_PROGRESS_EVERY)")
    p.set_defaults(func=_sim)

    p = sub.add_parser("telemetry", help="bus telemetry -> Rerun")
    connect_options(p)
    p.add_argument("--out", type=Path, required=True, help="where run.rrd goes (mode save)")
    p.add_argument("--rerun", choices=("save", "spawn", "connect", "web", "off"),
                   help="where the frames go (default: the config's [telemetry] rerun, save); "
                        "off: the bridge joins the run and logs nothing")
    p.add_argument("--url", help="viewer URL for --rerun connect (default: the config's "
                                 "[telemetry] url)")
    p.set_defaults(func=_telemetry)
