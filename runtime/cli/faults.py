"""``swarmrt fault``: change the radio impairment of a running run, live, or break its network
and containers (docker-compose runs); ``swarmrt status``: the state of a live run.

Every command waits for the sim's answer (:mod:`swarmrt.runtime.ops.faults`): it prints what
was accepted and from which step, or says why it was refused, and exits 1 when the run refused
it, did not answer, has ended or cannot be found; 2 when the command itself is wrong."""

from __future__ import annotations

import argparse
import json
import os
import re
from pathlib import Path
from typing import Any

from swarmrt.runtime.bus.security import TLS_ENV
from swarmrt.runtime.cli.roles import seconds
from swarmrt.runtime.ops.netfault import NET_ACTIONS, NETWORKS

RADIO_ACTIONS = ("loss", "delay", "burst", "partition", "heal", "show")
_BURST = ("p_good_to_bad", "p_bad_to_good", "loss_in_good", "loss_in_bad")
_ARGS = {"loss": "loss", "delay": "delay", "jitter": "jitter", "kind": "kind", "keys": "keys",
         "from": "senders", "to": "receivers", "between": "between",
         **{f"burst.{name}": name for name in _BURST}}
"""A radio fault's arguments as the impairment model names them (``fault.args.PATH``) -> the
attribute of the command line that holds each; its flag is ``--`` and PATH's last part."""
_ARGS_PATH = re.compile(r"fault\.args(?:\.(?P<path>[a-z_.]+))?(?:\[(?P<index>\d+)\])?"
                        r"(?:\[\d+\])*: (?P<why>.*)", re.DOTALL)
_LISTS = (("between", "--between"), ("senders", "--from"), ("receivers", "--to"),
          ("keys", "--keys"))


def radio_args(args: argparse.Namespace) -> dict[str, Any]:
    """The ``fault`` arguments of a radio action, checked here first (a wrong command needs
    no run to be told so; the sim checks again)."""
    from swarmrt.runtime.bus.impairment import ImpairmentModel

    action = args.action
    out: dict[str, Any] = {}
    wanted = {"loss": ("loss",), "delay": ("delay", "jitter"), "burst": _BURST,
              "partition": (), "heal": ("kind",), "show": ()}[action]
    given = {name: getattr(args, name) for name in ("loss", "delay", "jitter", "kind", *_BURST)
             if getattr(args, name) is not None}
    stray = sorted(set(given) - set(wanted))
    if stray:
        raise ValueError(f"`fault {action}` takes no --{stray[0].replace('_', '-')}")
    if action == "burst":
        out["burst"] = {k: v for k, v in given.items() if k in _BURST}
    else:
        out.update(given)
    selectors = {"between": args.between, "from": args.senders, "to": args.receivers,
                 "keys": args.keys, "duration": args.duration}
    if action in ("heal", "show"):
        stray = [k for k, v in selectors.items() if v is not None]
        if stray:
            raise ValueError(f"`fault {action}` takes no --{stray[0]}")
        return out
    out.update({k: v for k, v in selectors.items() if v is not None})
    check = {k: v for k, v in out.items() if k != "duration"}
    try:
        ImpairmentModel(0).apply_fault({"step": 0, "action": action, "args": check})
    except ValueError as err:
        raise ValueError(flag_message(str(err), args)) from None
    if args.duration is not None and args.duration <= 0:
        raise ValueError(f"--duration {args.duration}: expected steps, an integer > 0")
    return out


def flag_message(message: str, args: argparse.Namespace) -> str:
    """A radio fault's error as the impairment model words it, ``fault.args.loss: expected a
    probability in [0, 1], got 1.5``, naming the command line's flag instead: ``--loss 1.5:
    expected a probability in [0, 1]``. Any other message is returned as it is."""
    match = _ARGS_PATH.fullmatch(message)
    if match is None:
        return message
    path, why = match["path"], match["why"]
    if path is None:  # the sim's words on a value of the run (robot/9 is no robot of it)
        return _flag_of_value_named(why, args) or why
    if path not in _ARGS:
        return message
    flag = "--" + path.split(".")[-1].replace("_", "-")
    if why.startswith("missing"):
        return f"`fault {args.action}` needs {flag}{why.removeprefix('missing')}"
    value, index = getattr(args, _ARGS[path]), match["index"]
    if isinstance(value, list) and index is not None and int(index) < len(value):
        value = value[int(index)]
    shown = " ".join(value) if isinstance(value, list) else value
    return f"{flag} {shown}: {why.removesuffix(f', got {value!r}')}"


def _flag_of_value_named(why: str, args: argparse.Namespace) -> str | None:
    """``why`` after the flag and value it begins with or quotes, if one of this command's."""
    for name, flag in _LISTS:
        for value in getattr(args, name) or ():
            if why.startswith(f"{value} ") or repr(value) in why:
                return f"{flag} {value}: {why}"
    return None


def check_run_kind(args: argparse.Namespace) -> None:
    """A container or network fault given ``--run``: those act on a docker-compose project's
    containers, and what ``--run`` names is a local run's directory (only the launcher of
    ``swarmrt up`` writes run.json; a compose run has none), a run of processes that these
    faults cannot reach. A wrong command (exit 2), said before docker is asked anything."""
    if args.run is not None:
        raise ValueError(
            f"`fault {args.action}` acts on docker-compose containers (name the run with "
            f"--project), and --run {args.run} names a local run (`swarmrt up`): for a local "
            f"run use a radio fault: {', '.join(RADIO_ACTIONS)}")


def check_tls(args: argparse.Namespace) -> None:
    """A ``--tls`` (or ``SWARMRT_TLS``) that is not a certificate directory, or whose files
    cannot authenticate (a damaged certificate, a key of another, expired), is a bad argument
    (exit 2), found before any run is looked for: else it reads as a run nobody answers for."""
    if args.tls is not None:
        from swarmrt.runtime.bus.security import TlsFiles

        try:
            TlsFiles.from_dir(args.tls).check()
        except (FileNotFoundError, ValueError) as err:
            raise ValueError(f"--tls {err}") from None


def cmd_fault(args: argparse.Namespace) -> int:
    """``swarmrt fault``: a radio fault (:mod:`swarmrt.runtime.ops.faults`) or a network /
    container fault on a compose run (:mod:`swarmrt.runtime.ops.netfault`)."""
    from swarmrt.runtime.ops import faults, live, netfault

    check_tls(args)

    if args.action in NET_ACTIONS:
        check_run_kind(args)
        netfault.check_request(args.action, container=args.container, robot=args.robot,
                               service=args.service, network_=args.network, loss=args.loss,
                               rate=args.rate, burst=args.burst, latency=args.latency)
        project = args.project or netfault.default_project()
        address = live.locate(project=project, connect=args.connect, run_id=args.run_id,
                              tls=args.tls)

        def record(action: str, fault_args: dict[str, Any]) -> int:
            answer = faults.command(address, action, fault_args, topic="net",
                                    timeout=args.timeout)
            return answer["from_step"]

        done, step = netfault.run(
            args.action, project, record, container=args.container, robot=args.robot,
            service=args.service, index=args.index, network_=args.network, loss=args.loss,
            rate=args.rate, burst=args.burst, latency=args.latency)
        print(f"fault {args.action} {json.dumps(done, sort_keys=True)} done in compose project "
              f"{project}; recorded as an event at step {step}")
        return 0
    fault_args = radio_args(args)
    address = live.locate(args.run, args.project, args.connect, args.run_id, args.tls)
    try:
        answer = faults.command(address, args.action, fault_args, timeout=args.timeout)
    except faults.Refused as err:
        raise err.reworded(flag_message(err.reason, args)) from None
    if args.json:
        print(json.dumps({"run": address.run_id, **answer}, indent=2))
    else:
        print(faults.format_answer(address, answer))
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    """``swarmrt status``: the state of a live run, as a table or JSON."""
    from swarmrt.runtime.ops import live, status

    check_tls(args)
    address = live.locate(args.run, args.project, args.connect, args.run_id, args.tls)
    state = status.read_status(address, timeout=args.timeout)
    if args.json:
        print(json.dumps({"run": address.run_id, "endpoint": address.endpoint, **state},
                         indent=2))
    else:
        print(status.format_status(address, state))
    return 0


def run_options(p: argparse.ArgumentParser) -> None:
    """How a command names the live run it talks to."""
    p.add_argument("--run", type=Path,
                   help="the run's output directory (holds run.json; default results/latest, "
                        "else the compose project of this directory)")
    p.add_argument("--project", "-p",
                   help="docker-compose project of the run (default: COMPOSE_PROJECT_NAME or "
                        "the current directory's name, as compose does)")
    p.add_argument("--connect", help="a router of the run, e.g. tcp/127.0.0.1:7447 (instead "
                                     "of --run / --project)")
    p.add_argument("--run-id", help="the run id (default: from run.json, the compose sim's "
                                    "SWARMRT_RUN_ID, or 'swarm')")
    p.add_argument("--tls", type=Path, default=os.environ.get(TLS_ENV) or None,
                   help="a secure run: the operator's certificate directory (default: "
                        f"{TLS_ENV}, run.json's, or the compose keys' operator/)")
    p.add_argument("--json", action="store_true", help="print the answer as JSON")


def add_commands(sub) -> None:
    """Register ``swarmrt fault`` and ``swarmrt status``."""
    p = sub.add_parser("fault", help="inject or heal a fault in a running run: radio "
                       "impairment (loss, delay, burst, partition, heal, show) or, in a "
                       "docker-compose run, network and container faults")
    p.add_argument("action", choices=(*RADIO_ACTIONS, *NET_ACTIONS))
    run_options(p)
    p.add_argument("--timeout", type=seconds, default=10.0,
                   help="seconds to wait for the sim's answer (default 10)")
    p.add_argument("--container", help="network faults: the target container's name or id")
    p.add_argument("--robot", type=int, help="network faults: the container of this robot id")
    p.add_argument("--service", help="network faults: the target service, e.g. swarm-agent-1")
    p.add_argument("--index", type=int, help="with --service: the replica number (1, 2, ...)")
    p.add_argument("--network", choices=NETWORKS, default="radio",
                   help="cut-radio / heal-radio / net-loss / bandwidth / net-heal: which "
                        "network (default radio)")
    p.add_argument("--rate", help="bandwidth: e.g. 100kbit")
    p.add_argument("--burst", default="32kb", help="bandwidth: tbf bucket (default 32kb)")
    p.add_argument("--latency", default="400ms",
                   help="bandwidth: longest a packet may wait in the bucket (default 400ms)")
    p.add_argument("--loss", type=float, help="drop probability (actions loss, net-loss)")
    p.add_argument("--delay", type=int, help="extra steps (action delay)")
    p.add_argument("--jitter", type=int, help="uniform extra 0..J steps (action delay)")
    for name, what in (("p-good-to-bad", "chance per step of going bad"),
                       ("p-bad-to-good", "chance per step of going good again"),
                       ("loss-in-good", "drop probability when good (default 0)"),
                       ("loss-in-bad", "drop probability when bad (default 1)")):
        p.add_argument(f"--{name}", type=float, help=f"burst (Gilbert-Elliott): {what}")
    p.add_argument("--kind", choices=("loss", "delay", "burst", "partition"),
                   help="heal: only the rules of this kind (default every rule)")
    p.add_argument("--between", nargs=2, metavar=("A", "B"),
                   help="two endpoint groups, both directions, e.g. swarm-agent/2 system")
    p.add_argument("--from", dest="senders", nargs="+", metavar="SENDER",
                   help="sender endpoints, e.g. robot/* (instead of --between)")
    p.add_argument("--to", dest="receivers", nargs="+", metavar="RECEIVER",
                   help="receiver endpoints, e.g. system (instead of --between)")
    p.add_argument("--keys", nargs="+", help="key patterns, e.g. radio/robot/*/report")
    p.add_argument("--duration", type=int, help="steps until the fault heals itself")
    p.set_defaults(func=cmd_fault, operator=True)

    p = sub.add_parser("status", help="the state of a live run: step, steps/s, roles and "
                       "their last step, swarms, live faults, lockstep exact or degraded")
    run_options(p)
    p.add_argument("--timeout", type=seconds, default=4.0,
                   help="seconds to wait for the run's status (default 4)")
    p.set_defaults(func=cmd_status, operator=True)
