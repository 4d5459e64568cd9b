"""A docker-compose file for N robots and a pool of K swarm agents (``swarmrt compose``).

In secure mode every robot is a service of its own (robot-<i> mounts robot i's certificate
directory, and replicas of one service would share a mount), and so is every pool agent. The
shipped docker-compose.yml has 8 robots and a pool of 3; this renders the same file with the
robot services, the pool services and the sim's ``--pool`` for any N and K, everything else
(networks, routers, the prepare step, comments) as the template has it. The certificates
follow by themselves: ``prepare`` issues one per role of the run config (``swarmrt keys
--config ... --keep``), so the run config must say ``[run] robots = N`` and ``[system]
swarm_agents = K - 1``.
"""

from __future__ import annotations

import re

KEYS_DIR = "${SWARMRT_KEYS:-./deploy/keys}"

_POOL_BLOCK = re.compile(r"(?ms)^  swarm-agent-0:\n.*?(?=^  # One service per robot)")
_ROBOT_BLOCK = re.compile(r"(?ms)^  robot-0:\n.*?(?=^  telemetry:)")
_SIM_POOL = re.compile(r'("sim", "--out", "/results", "--pool", )"\d+"')


def pool_services(pool: int) -> str:
    """The swarm-agent services, one per pool index."""
    return "".join(
        f"  swarm-agent-{k}:\n"
        f"    <<: *role\n"
        f'    command: ["swarm-agent", "--index", "{k}"]\n'
        f"    networks: [radio]\n"
        f"    volumes:\n"
        f"      - *config-volume\n"
        f"      - *cache-volume\n"
        f"      - {KEYS_DIR}/swarm-agent-{k}:/etc/swarmrt/tls:ro\n\n"
        for k in range(pool))


def robot_services(robots: int) -> str:
    """The robot services, robot-<i> with robot i's certificate directory."""
    return "".join(
        f"  robot-{i}:\n"
        f"    <<: *robot\n"
        f'    volumes: [*config-volume, *cache-volume, "{KEYS_DIR}/robot-{i}:'
        f'/etc/swarmrt/tls:ro"]\n'
        for i in range(robots)) + "\n"


def render(template: str, robots: int, pool: int) -> str:
    """``template`` (the shipped docker-compose.yml) with ``robots`` robot services and a
    pool of ``pool`` swarm agents; ValueError if it lacks the blocks this replaces."""
    if robots < 1 or pool < 1:
        raise ValueError(f"{robots} robots and a pool of {pool}: both must be at least 1")
    for what, pattern in (("swarm-agent-0 ... services", _POOL_BLOCK),
                          ("robot-0 ... services", _ROBOT_BLOCK),
                          ("the sim's --pool", _SIM_POOL)):
        if len(pattern.findall(template)) != 1:
            raise ValueError(f"the template has no single block of {what} to replace (is it "
                             "swarmrt's docker-compose.yml?)")
    text = _POOL_BLOCK.sub(lambda _m: pool_services(pool), template)
    text = _ROBOT_BLOCK.sub(lambda _m: robot_services(robots), text)
    return _SIM_POOL.sub(lambda m: f'{m.group(1)}"{pool}"', text)
