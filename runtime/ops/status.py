"""``swarmrt status``: the state of a live run, from the sim's ``status`` message.

The sim publishes it twice a second on ``admin/status`` (:mod:`swarmrt.runtime.roles.sim`);
this listens for the next one over a session of its own and shows it as a table: step and
rate, R, the lockstep's verdict so far (exact, or degraded: steps that went on without a
message they waited for, or lost a robot, outside a fault injected on purpose), what the open
step is waiting for, every swarm with its leader, agent and members, every role with its
liveliness and its last step, and the impairment rules.
"""

from __future__ import annotations

from typing import Any

from swarmrt.runtime.bus.keys import Keys
from swarmrt.runtime.ops.faults import format_rules
from swarmrt.runtime.ops.live import OpsError, RunAddress, session
from swarmrt.runtime.roles.status import (
    STATUS_EVERY,
    TELEMETRY,
    WAITING_SHOWN,
    StatusWatch,
    role_counts,
)

STATUS_TIMEOUT = 4 * STATUS_EVERY + 2.0
"""Seconds to wait for the sim's next status message."""


def read_status(address: RunAddress, timeout: float = STATUS_TIMEOUT) -> dict[str, Any]:
    """The run's newest status; :class:`OpsError` if none comes within ``timeout``."""
    with session(address) as bus:
        status = StatusWatch(bus, Keys(address.run_id)).wait(timeout)
    if status is not None:
        status = {k: v for k, v in status.items() if k not in ("v", "type")}
    if status is None:
        raise OpsError(f"{address.where} sent no status within {timeout:.0f} s: its router "
                       f"answers at {address.endpoint}, but no sim of run {address.run_id!r} "
                       "publishes there (has the run ended, or is --run-id wrong?)")
    return status


def _eta(status: dict[str, Any]) -> str:
    left = status["steps"] - status["step"]
    if status["phase"] != "running" or status["rate"] <= 0:
        return ""
    return f", ETA {left / status['rate']:.0f} s"


def _telemetry(roles: list[dict[str, Any]]) -> str:
    """The telemetry bridge beside the role count (:func:`role_counts` leaves it out)."""
    bridge = [r for r in roles if r["role"] == TELEMETRY]
    if not bridge:
        return ""
    return ", telemetry bridge " + ("alive" if bridge[0]["alive"] else "gone")


def format_status(address: RunAddress, status: dict[str, Any]) -> str:
    """The status as a few lines and three tables (swarms, roles, impairment rules)."""
    step, steps = status["step"], status["steps"]
    roles = status["roles"]
    up, total = role_counts(status)
    lines = [
        f"{address.where}: {status['phase']}, Method {status['method']} on {status['env']}",
        f"  step      {step}/{steps} ({step / max(steps, 1):.0%}), {status['rate']:.1f} steps/s,"
        f" {status['elapsed']:.0f} s since step 0{_eta(status)}",
        f"  explored  {status['exploration_rate']:.1%}",
        f"  roles     {up}/{total} alive{_telemetry(roles)}",
        "  lockstep  " + ("exact: every step had every message it waited for"
                          if status["exact"] else
                          f"degraded: {status['degraded_steps']} steps went on without a "
                          f"message or lost a robot (the last at step "
                          f"{status['last_degraded']})"),
    ]
    if status["waiting"] and status["waiting_for"] >= WAITING_SHOWN:
        lines.append(f"  waiting   {status['waiting_for']:.1f} s for "
                     f"{', '.join(status['waiting'])}")
    lines += ["", "swarms", "  swarm  leader  agent          members"]
    for s in status["swarms"]:
        lines.append(f"  {s['swarm']:>5}  {s['leader']:>6}  swarm-agent/{s['agent']:<2}  "
                     f"{' '.join(map(str, s['members']))}")
    if not status["swarms"]:
        lines.append("  none")
    lines += ["", "roles", "  role            alive  last step"]
    for r in roles:
        last = r["last_step"] if r["last_step"] >= 0 else "-"
        lines.append(f"  {r['role']:<14}  {'yes' if r['alive'] else 'NO':<5}  {last:>9}")
    lines += ["", "impairment rules (config and live faults)",
              format_rules(status["rules"], step)]
    return "\n".join(lines)
