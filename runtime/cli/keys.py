"""``swarmrt keys``: the CA and the certificate of every role of a run, for the secure bus;
``swarmrt compose``: a docker-compose file with a service (and a certificate) per robot."""

from __future__ import annotations

import argparse
from pathlib import Path

from swarmrt.runtime.ops.keys import DEFAULT_DAYS, DEFAULT_ROUTER_HOSTS


def roster_of(args: argparse.Namespace) -> tuple[int, int]:
    """(robots, pool) from --robots/--pool, or from a run config (pool = swarm_agents + 1,
    as ``swarmrt up`` and docker-compose start it). Both given must agree: the run takes its
    roster from the config, so a flag that says otherwise would issue certificates or render
    services for a run that never happens."""
    robots, pool = args.robots, args.pool
    if args.config is not None:
        from swarmrt.runtime.roles.base import load_run_config

        cfg = load_run_config(args.config)
        _refuse_contradiction("--robots", robots, cfg.run.robots,
                              f"[run] robots = {cfg.run.robots} of {args.config}")
        _refuse_contradiction("--pool", pool, cfg.system.swarm_agents + 1,
                              f"[system] swarm_agents = {cfg.system.swarm_agents} of "
                              f"{args.config} (a pool of {cfg.system.swarm_agents + 1})")
        robots, pool = cfg.run.robots, cfg.system.swarm_agents + 1
    if robots is None or pool is None:
        raise ValueError("name the run's roles: --robots N --pool K, or --config FILE")
    from swarmrt.runtime.config import check_roster

    check_roster(robots, pool)
    return robots, pool


def _refuse_contradiction(flag: str, given: int | None, configured: int, where: str) -> None:
    if given is not None and given != configured:
        raise ValueError(f"{flag} {given} contradicts {where}: the run takes the config's; "
                         f"drop {flag}, or change the config")


def cmd_keys(args: argparse.Namespace) -> int:
    """``swarmrt keys``: issue the certificates, or say why not."""
    from swarmrt.runtime.ops.keys import issue, issued_hosts

    robots, pool = roster_of(args)
    hosts = tuple(args.router_host) if args.router_host else None
    written = issue(args.out, robots, pool, router_hosts=hosts, days=args.days,
                    force=args.force, keep=args.keep)
    if not written:
        print(f"{args.out}: every certificate of {robots} robots and a pool of {pool} is there")
        return 0
    hosts = issued_hosts(args.out) or ()
    router = f"; the router's for {', '.join(hosts)}" if "router" in written else ""
    print(f"{args.out}: {len(written)} certificates ({', '.join(written)}), valid "
          f"{args.days} days{router}.\n"
          f"Give each process only its own directory (SWARMRT_TLS=DIR/<role>); keep "
          f"{args.out}/ca/ca.key off the robots.")
    return 0


def add_commands(sub) -> None:
    """Register ``swarmrt keys``."""
    p = sub.add_parser("keys", help="a CA and one certificate per role, for `swarmrt up "
                                    "--secure`, docker-compose and routers on a real network")
    p.add_argument("--out", type=Path, required=True, help="keys directory (never commit it)")
    p.add_argument("--robots", type=int, help="robots of the run")
    p.add_argument("--pool", type=int, help="pool swarm agents of the run "
                                            "([system] swarm_agents + 1)")
    p.add_argument("--config", type=Path, help="take robots and pool from this run config")
    p.add_argument("--router-host", action="append", metavar="HOST",
                   help="a name or address clients reach the router at (repeatable; default: "
                        f"{', '.join(DEFAULT_ROUTER_HOSTS)}; with --keep, the hosts the "
                        "directory was issued for). With --keep, new hosts re-issue the "
                        "router's certificate (same CA: the roles' stay valid)")
    p.add_argument("--days", type=int, default=DEFAULT_DAYS, help="validity in days")
    p.add_argument("--force", action="store_true", help="replace every key (a new CA)")
    p.add_argument("--keep", action="store_true",
                   help="keep what is there, and with its CA issue what is missing and "
                        "re-issue what no longer holds (damaged, expired, not signed by that "
                        "CA, issued to another role, a key not its certificate's or not mode "
                        "0600; the router's when --router-host changes); refused, saying what "
                        "to do, when that needs ca/ca.key and it is gone: never a new CA "
                        "under kept certificates")
    p.set_defaults(func=cmd_keys)


def cmd_compose(args: argparse.Namespace) -> int:
    """``swarmrt compose``: the docker-compose file for the run's robots and pool."""
    import sys

    from swarmrt.runtime.ops.compose import render

    robots, pool = roster_of(args)
    try:
        template = args.template.read_text(encoding="utf-8")
    except OSError as err:
        raise ValueError(f"cannot read the template {args.template}: {err}") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"the template {args.template} is not UTF-8 text (byte "
                         f"{err.object[err.start]:#04x} at offset {err.start}): give a "
                         "docker-compose.yml") from None
    text = render(template, robots, pool)
    if args.out is None:
        sys.stdout.write(text)
        return 0
    args.out.write_text(text)
    print(f"{args.out}: {robots} robot services and a pool of {pool}; run it with a run config "
          f"of [run] robots = {robots} and [system] swarm_agents = {pool - 1} "
          f"(SWARMRT_CONFIG_FILE), so that `prepare` issues the certificates they mount",
          file=sys.stderr)
    return 0


def add_compose_command(sub) -> None:
    """Register ``swarmrt compose``."""
    p = sub.add_parser("compose", help="docker-compose.yml for N robots and a pool of K "
                                       "(one service and certificate each)")
    p.add_argument("--robots", type=int, help="robots of the run")
    p.add_argument("--pool", type=int, help="pool swarm agents ([system] swarm_agents + 1)")
    p.add_argument("--config", type=Path, help="take robots and pool from this run config")
    p.add_argument("--template", type=Path, default=Path("docker-compose.yml"),
                   help="the compose file to start from (default: ./docker-compose.yml)")
    p.add_argument("--out", type=Path, help="write here (default: standard output)")
    p.set_defaults(func=cmd_compose)
