"""The swarm as docker-compose containers, with real faults on the live run.

One episode (deploy/compose.toml, longer) runs under `docker-compose up` (attached, as the
README says: it must return by itself), with a unique project name. While it runs, the test
watches the plan and the clock on the bus through the routers' ports published on 127.0.0.1,
and through `swarmrt fault`:

- kills the swarm agent that serves a swarm (from the plan) -> the standby takes over
  (``failover`` event; the plan names another agent);
- cuts the radio network of a follower robot -> the system agent drops it from its swarm
  (``lost``); its body keeps stepping; once dropped it is healed -> it is re-admitted
  (``join``, or it founds a swarm: ``form``) and reports from a swarm again;
- meanwhile an application-level radio loss (and `fault show` with it live), and iptables loss
  plus a tbf bandwidth limit on another robot, then heals them; then restarts the killed agent;
- asks `swarmrt status --project P` once, after the failover.

Then it checks the outputs, that every fault and heal is an event in events.csv and in
run.rrd, every role's exit code, the sim's progress lines and no traceback in the compose
output, and that `down -v` leaves nothing of the project behind.
Skips when Docker (or compose) is unusable, unless REQUIRE_DOCKER=1.

The compose file is secure by default, and so is this run: the host watches it with the
operator's certificate, which `prepare` issued on this first run into the test's keys
directory. The last section checks the secure mode itself: each container mounts only its own
certificate, read-only; a client without a certificate gets no session on the published port;
a rogue with a robot's certificate cannot end the episode with a forged clock.
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
import uuid
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from conftest import ROOT, log_tracebacks, skip_or_fail

pytestmark = pytest.mark.docker

STEPS = 3000
"""Episode length of the test run (the shipped compose.toml has fewer: faults need time)."""
ROBOTS = 8
SCENARIO_TIMEOUT_S = 540
OUTPUTS = ("result.json", "coverage.csv", "events.csv", "final_map.png", "config.json",
           "run.rrd")
SWARMRT = [sys.executable, "-m", "swarmrt.runtime.cli"]


def compose_command() -> list[str] | None:
    """`docker compose` (v2) when present, else `docker-compose` (v1), else None."""
    v2 = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True,
                        check=False)
    if v2.returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        v1 = subprocess.run(["docker-compose", "version"], capture_output=True, text=True,
                            check=False)
        if v1.returncode == 0:
            return ["docker-compose"]
    return None


def _run(cmd: list[str], timeout: float = 120, check: bool = True,
         env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False,
                          cwd=ROOT, env=env)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} -> {proc.returncode}\n{proc.stdout[-3000:]}\n"
                             f"{proc.stderr[-3000:]}")
    return proc


@dataclass
class Down:
    """What a compose ``down`` did: its process, and the project's networks the Docker daemon
    would not remove although no container is attached to them (a stale endpoint count in
    the daemon, seen in CI after a fault run on a loaded machine: the network stayed,
    "has active endpoints", with no container attached, ten minutes later)."""

    proc: subprocess.CompletedProcess[str]
    daemon_leaked: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Everything was removed, or all that is left is networks the daemon leaked."""
        return self.proc.returncode == 0 or bool(self.daemon_leaked)


def compose_down(cmd: list[str], project: str, env: dict[str, str] | None = None,
                 attempts: int = 5) -> Down:
    """Run a compose ``down -v`` command, again while the daemon is still tearing down the
    endpoints of the containers it has just removed: on a loaded machine the first call can
    fail with "network ... has active endpoints" and a later one finds them gone. If it
    still fails so, and no container is attached to any of the project's networks, those
    networks are the daemon's leak, not the project's: they are named (a warning), and the
    project's volumes, which compose would have removed next, are removed here. Any other
    failure is returned at once."""
    for attempt in range(attempts):
        down = _run(cmd, check=False, env=env, timeout=300)
        if down.returncode == 0 or "has active endpoints" not in down.stderr:
            return Down(down)
        time.sleep(1.0 + attempt)
    networks = _ids("network", project)
    attached = [n for n in networks if json.loads(_run(
        ["docker", "network", "inspect", "--format", "{{json .Containers}}", n]).stdout)]
    if attached or _ids("container", project):
        return Down(down)
    for volume in _ids("volume", project):
        _run(["docker", "volume", "rm", volume], check=False)
    warnings.warn(f"the Docker daemon keeps networks {networks} of {project} with no container "
                  "attached: 'docker network rm' says 'has active endpoints' (a stale endpoint "
                  "in the daemon, not a container of the project)", stacklevel=2)
    return Down(down, networks)


def leftovers(project: str, down: Down) -> dict[str, list[str]]:
    """The project's containers, networks (but those the daemon leaked) and volumes."""
    out = {kind: _ids(kind, project) for kind in ("container", "network", "volume")}
    out["network"] = [n for n in out["network"] if n not in down.daemon_leaked]
    return out


def _ids(kind: str, project: str) -> list[str]:
    """IDs of the project's containers / networks / volumes, by compose label and by name."""
    label = f"label=com.docker.compose.project={project}"
    if kind == "container":
        cmds = [["docker", "ps", "-a", "-q", "--filter", label],
                ["docker", "ps", "-a", "-q", "--filter", f"name={project}_"]]
    else:
        cmds = [["docker", kind, "ls", "-q", "--filter", label],
                ["docker", kind, "ls", "-q", "--filter", f"name={project}_"]]
    found: set[str] = set()
    for cmd in cmds:
        found.update(_run(cmd).stdout.split())
    return sorted(found)


# -- watching the run on the bus -----------------------------------------------------------


class BusWatch:
    """Clock and plan of the run, and one robot's reports, seen from the host."""

    def __init__(self, body: str, radio: str, run_id: str, tls=None) -> None:
        from swarmrt.runtime.bus import codec
        from swarmrt.runtime.bus.keys import Keys
        from swarmrt.runtime.bus.transport import ZenohBus

        self.codec = codec
        self.keys = Keys(run_id)
        self.lock = threading.Lock()
        self.step = -1
        self.final = False
        self.plan: dict[str, Any] | None = None
        self.reports: dict[int, list[tuple[int, int, int]]] = {}
        # A published port is open before the router inside its container listens: keep
        # trying as long as a role would (deploy/compose.toml's ready_timeout); 10 s ran out
        # at load 24.
        self.body = ZenohBus(body, tls=tls, connect_timeout=240.0)
        self.radio = ZenohBus(radio, tls=tls, connect_timeout=240.0)
        self.body.subscribe(self.keys.clock(), self._on_clock)
        self.radio.subscribe(self.keys.plan(), self._on_plan)
        self.radio.subscribe(self.keys.all_reports(), self._on_report)

    def _on_clock(self, _key: str, payload: bytes) -> None:
        msg = self.codec.decode(payload, "clock")
        with self.lock:
            self.step = max(self.step, msg["step"])
            self.final = self.final or msg["final"]

    def _on_plan(self, _key: str, payload: bytes) -> None:
        msg = self.codec.decode(payload, "plan")
        with self.lock:
            if self.plan is None or msg["step"] > self.plan["step"]:
                self.plan = msg

    def _on_report(self, _key: str, payload: bytes) -> None:
        msg = self.codec.decode(payload, "report")
        with self.lock:
            self.reports.setdefault(msg["robot"], []).append(
                (msg["step"], msg["role"], -1 if msg["swarm"] is None else msg["swarm"]))

    def snapshot(self) -> tuple[int, bool, dict[str, Any] | None]:
        with self.lock:
            return self.step, self.final, self.plan

    def wait(self, what: str, predicate, timeout: float) -> Any:
        """Poll ``predicate(step, plan)`` until it returns something truthy. ``timeout``
        counts seconds without progress (a new step of the clock), not in all: a run that
        is still stepping is not stuck, however loaded the machine is."""
        seen, quiet_since = self.snapshot()[0], time.monotonic()
        while time.monotonic() - quiet_since < timeout:
            step, final, plan = self.snapshot()
            if step != seen:
                seen, quiet_since = step, time.monotonic()
            if plan is not None:
                got = predicate(step, plan)
                if got:
                    return got
            if final:
                raise AssertionError(f"the episode ended (step {step}) before {what}")
            time.sleep(0.05)
        raise AssertionError(f"no progress for {timeout:.0f} s waiting for {what} "
                             f"(step {self.snapshot()[0]})")

    def close(self) -> None:
        self.body.close()
        self.radio.close()


def swarm_of(plan: dict[str, Any], robot: int) -> dict[str, Any] | None:
    return next((e for e in plan["swarms"] if robot in e["members"]), None)


# -- the scenario ---------------------------------------------------------------------------


@dataclass
class Scenario:
    """What the run did and left behind."""

    project: str
    results: Path
    config: Path
    log: Path
    keys: Path
    up_returncode: int | None = None
    episode_seconds: float = 0.0
    killed_agent: int = -1
    served_swarm: int = -1
    agent_after_kill: int = -1
    cut_robot: int = -1
    other_robot: int = -1
    rejoined_plan_step: int = -1
    status: str = ""
    """What `swarmrt status --project P` printed mid-run."""
    faults: list[str] = field(default_factory=list)
    exit_codes: dict[str, int] = field(default_factory=dict)
    volumes: set[str] = field(default_factory=set)
    """Every volume mounted in the project's containers (named or anonymous)."""
    binds: dict[str, list[tuple[str, str, bool]]] = field(default_factory=dict)
    """Each container's bind mounts: (host source, mount point, read-write)."""
    probes: dict[str, str] = field(default_factory=dict)
    """What the secure-mode probes of the live run saw (see _security_probes)."""
    reports: list[tuple[int, int, int]] = field(default_factory=list)
    leftovers: dict[str, list[str]] = field(default_factory=dict)
    error: str | None = None


def _config(tmp: Path) -> Path:
    text = (ROOT / "deploy" / "compose.toml").read_text()
    text, n = re.subn(r"(?m)^steps = \d+$", f"steps = {STEPS}", text)
    assert n == 1, "deploy/compose.toml has no `steps = N` line in [run]"
    assert re.search(rf"(?m)^robots = {ROBOTS}$", text), "compose.toml: [run] robots changed?"
    path = tmp / "run.toml"
    path.write_text(text)
    return path


def _fault(sc: Scenario, *args: str, console: bool = False) -> None:
    """``swarmrt fault --project P ARGS``: through the console script (``console``), or the
    same entry point in this process (no interpreter start-up: a loaded machine makes that
    seconds, i.e. hundreds of steps)."""
    argv = ["fault", "--project", sc.project, *args]
    if console:
        _run([*SWARMRT, *argv], timeout=180)
    else:
        from swarmrt.runtime.cli import main

        code = main(argv)
        assert code == 0, f"swarmrt {' '.join(argv)} exited {code} (its error is on stderr)"
    sc.faults.append(" ".join(args))


def _side_faults(sc: Scenario, errors: list[str]) -> None:
    """Faults on the side, while the cut runs: application-level loss between the agents,
    iptables loss and a bandwidth limit on another robot, then their heal."""
    try:
        _fault(sc, "loss", "--loss", "0.3", "--between", "swarm-agent/*", "system",
               "--duration", "30")
        _fault(sc, "show")  # with a `between` rule live (it used to time out)
        _fault(sc, "net-loss", "--robot", str(sc.other_robot), "--loss", "0.2")
        _fault(sc, "bandwidth", "--robot", str(sc.other_robot), "--rate", "200kbit")
        _fault(sc, "net-heal", "--robot", str(sc.other_robot))
    except AssertionError as err:
        errors.append(str(err))


def _port(project: str, service: str) -> int:
    ids = _run(["docker", "ps", "-q", "--filter", f"label=com.docker.compose.project={project}",
                "--filter", f"label=com.docker.compose.service={service}"]).stdout.split()
    if not ids:
        return 0
    mapped = _run(["docker", "port", ids[0], "7447/tcp"], check=False).stdout.split()
    return int(mapped[0].rsplit(":", 1)[1]) if mapped else 0


def _drive(sc: Scenario, compose: list[str], env: dict[str, str]) -> None:
    """Start the run, inject the faults, wait for the end."""
    with open(sc.log, "w") as log:
        up = subprocess.Popen([*compose, "-p", sc.project, "up", "--no-color"], cwd=ROOT,
                              env=env, stdout=log, stderr=subprocess.STDOUT,
                              stdin=subprocess.DEVNULL)
    started = time.monotonic()
    watch = None
    try:
        deadline = started + 300
        body = radio = 0
        while not (body and radio):
            assert up.poll() is None, f"`up` exited early ({up.returncode}); see {sc.log}"
            assert time.monotonic() < deadline, f"the routers did not start; see {sc.log}"
            time.sleep(1)
            body, radio = _port(sc.project, "router-body"), _port(sc.project, "router-radio")
        from swarmrt.runtime.bus.security import TlsFiles

        operator = TlsFiles.from_dir(sc.keys / "operator")  # issued by `prepare`, as root
        watch = BusWatch(f"tls/127.0.0.1:{body}", f"tls/127.0.0.1:{radio}", "swarm", operator)
        # Building the numba cache and starting 15 roles takes a while on a small machine.
        watch.wait("the episode to start", lambda t, plan: t >= 30, timeout=420)
        t0 = time.monotonic()
        _security_probes(sc, body)

        # 1. Kill the agent serving a swarm; the standby (or another free agent) takes over.
        _, _, plan = watch.snapshot()
        entry = plan["swarms"][-1]
        sc.served_swarm, sc.killed_agent = entry["swarm"], entry["agent"]
        _fault(sc, "kill", "--service", f"swarm-agent-{sc.killed_agent}")

        def taken_over(_t, plan):
            e = next((e for e in plan["swarms"] if e["swarm"] == sc.served_swarm), None)
            return e is not None and e["agent"] != sc.killed_agent and e

        sc.agent_after_kill = watch.wait("a failover", taken_over, timeout=60)["agent"]
        sc.status = _run([*SWARMRT, "status", "--project", sc.project], timeout=120).stdout

        # 2. Cut the radio of a follower (not a leader: a lone leader keeps its swarm id).
        _, _, plan = watch.snapshot()
        followers = sorted(m for e in plan["swarms"] for m in e["members"] if m != e["leader"])
        assert len(followers) >= 2, plan
        sc.cut_robot, sc.other_robot = followers[0], followers[-1]
        _fault(sc, "cut-radio", "--robot", str(sc.cut_robot), console=True)
        cut_step = watch.snapshot()[0]
        side_errors: list[str] = []
        side = threading.Thread(target=_side_faults, args=(sc, side_errors), daemon=True)
        side.start()

        # 3. Heal the cut once the system agent dropped the robot (and it was alone a while).
        watch.wait("the cut robot to leave its swarm",
                   lambda t, plan: t >= cut_step + 60 and swarm_of(plan, sc.cut_robot) is None,
                   timeout=120)
        _fault(sc, "heal-radio", "--robot", str(sc.cut_robot))
        back = watch.wait("the healed robot to be re-admitted",
                          lambda t, plan: swarm_of(plan, sc.cut_robot) and plan, timeout=300)
        sc.rejoined_plan_step = back["step"]
        side.join(timeout=120)
        assert not side.is_alive(), "the side faults did not finish"
        assert not side_errors, side_errors

        # 4. The killed agent comes back into the pool (and must exit 0 at the end).
        _fault(sc, "restart", "--service", f"swarm-agent-{sc.killed_agent}")

        # 5. The end: `up` returns by itself once every service has exited.
        sc.up_returncode = up.wait(timeout=max(30, SCENARIO_TIMEOUT_S
                                               - (time.monotonic() - started)))
        sc.episode_seconds = time.monotonic() - t0
        with watch.lock:
            sc.reports = list(watch.reports.get(sc.cut_robot, []))
    except (AssertionError, subprocess.TimeoutExpired) as err:
        sc.error = f"{type(err).__name__}: {err}"
    finally:
        if watch is not None:
            watch.close()
        if up.poll() is None:
            up.terminate()
            try:
                up.wait(timeout=30)
            except subprocess.TimeoutExpired:
                up.kill()


def _security_probes(sc: Scenario, body_port: int) -> None:
    """While the run goes, through the body router's published port: a client without a
    certificate (TLS with the CA only, and plain TCP) is refused; a client with robot 0's
    certificate puts forged final clocks stamped with the coming steps (if one got through,
    every robot would end its episode and `up` would not complete the run)."""
    import zenoh

    from swarmrt.runtime.bus import codec
    from swarmrt.runtime.bus.keys import Keys
    from swarmrt.runtime.bus.security import TlsFiles
    from swarmrt.runtime.bus.transport import ZenohBus, zenoh_config

    endpoint = f"tls/127.0.0.1:{body_port}"
    only_ca = zenoh_config("client", [endpoint])
    only_ca.insert_json5("transport/link/tls/root_ca_certificate",
                         json.dumps(str(sc.keys / "operator" / "ca.pem")))
    try:
        zenoh.open(only_ca).close()
        sc.probes["no certificate"] = "a session"
    except zenoh.ZError as err:
        sc.probes["no certificate"] = f"refused: {err}"
    try:
        ZenohBus(f"tcp/127.0.0.1:{body_port}", connect_timeout=1.0).close()
        sc.probes["plain tcp"] = "a session"
    except ConnectionError as err:
        sc.probes["plain tcp"] = f"refused: {err}"
    rogue = zenoh.open(zenoh_config("client", [endpoint],
                                    tls=TlsFiles.from_dir(sc.keys / "robot-0")))
    try:
        key = Keys("swarm").clock()
        for step in range(40, 400):
            rogue.put(key, codec.encode("clock", step=step, alive=[], reported=[], swarms=[],
                                        planned=False, faults=[], final=True, links=None))
        sc.probes["forged clocks"] = "sent"
    finally:
        rogue.close()


def _collect(sc: Scenario, compose: list[str], env: dict[str, str]) -> None:
    ids = _run(["docker", "ps", "-a", "-q", "--filter",
                f"label=com.docker.compose.project={sc.project}"]).stdout.split()
    if ids:
        for d in json.loads(_run(["docker", "inspect", *ids]).stdout):
            labels = d["Config"]["Labels"]
            name = labels["com.docker.compose.service"]
            sc.exit_codes[name] = d["State"]["ExitCode"]
            sc.volumes.update(m["Name"] for m in d["Mounts"] if m["Type"] == "volume")
            sc.binds[name] = [(m["Source"], m["Destination"], m["RW"]) for m in d["Mounts"]
                              if m["Type"] == "bind"]
    logs = _run([*compose, "-p", sc.project, "logs", "--no-color", "--timestamps"],
                check=False, env=env, timeout=120)
    with open(sc.log, "a") as f:
        f.write("\n---- docker-compose logs ----\n" + logs.stdout + logs.stderr)


@pytest.fixture(scope="module")
def scenario(image: dict, tmp_path_factory: pytest.TempPathFactory) -> Scenario:
    compose = compose_command()
    if compose is None:
        skip_or_fail("neither `docker compose` nor `docker-compose` works")
    tmp = tmp_path_factory.mktemp("compose")
    sc = Scenario(project=f"srttest{uuid.uuid4().hex[:8]}", results=tmp / "results",
                  config=_config(tmp), log=tmp / "compose.log", keys=tmp / "keys")
    sc.results.mkdir()
    env = dict(os.environ, SWARMRT_RESULTS=str(sc.results), SWARMRT_CONFIG_FILE=str(sc.config),
               SWARMRT_BODY_PORT="0", SWARMRT_RADIO_PORT="0", SWARMRT_KEYS=str(sc.keys))
    env.pop("COMPOSE_PROJECT_NAME", None)
    try:
        _drive(sc, compose, env)
        _collect(sc, compose, env)
    finally:
        down = compose_down([*compose, "-p", sc.project, "down", "-v", "--remove-orphans",
                             "-t", "5"], sc.project, env=env)
        sc.leftovers = leftovers(sc.project, down)
        sc.leftovers["volume"] += sorted(
            v for v in sc.volumes - set(sc.leftovers["volume"])
            if _run(["docker", "volume", "inspect", v], check=False).returncode == 0)
    print(f"compose run {sc.project}: episode {sc.episode_seconds:.1f} s after the start; "
          f"log {sc.log}")
    return sc


def _events(sc: Scenario) -> list[dict[str, Any]]:
    with open(sc.results / "events.csv", newline="") as f:
        return [dict(r, step=int(r["step"])) for r in csv.DictReader(f)]


def _net_event(events, action: str, robot: int | None = None) -> dict[str, Any]:
    """The sim's ``fault`` event of a network-level action (its detail is JSON)."""
    for e in events:
        if e["kind"] == "fault" and e["detail"].startswith(f"net {action} "):
            args = json.loads(e["detail"][len(f"net {action} "):].rsplit(" at step ", 1)[0])
            if robot is None or args.get("robot") == robot:
                return dict(e, args=args)
    raise AssertionError(f"no fault event for {action} (robot {robot}) in {events}")


def _ok(sc: Scenario) -> None:
    assert sc.error is None, f"{sc.error}\nsee {sc.log}"


# -- the checks -------------------------------------------------------------------------------


def test_episode_completes_with_every_output(scenario: Scenario) -> None:
    _ok(scenario)
    for name in OUTPUTS:
        path = scenario.results / name
        assert path.is_file() and path.stat().st_size > 0, f"{path} missing; see {scenario.log}"
    result = json.loads((scenario.results / "result.json").read_text())
    assert result["steps"] == STEPS, result
    assert result["partial"] is False, result
    assert result["robots"] == ROBOTS, result
    with open(scenario.results / "coverage.csv") as f:
        assert len(f.read().splitlines()) == STEPS + 2  # header, deployment, one per step


def test_up_returns_by_itself_and_roles_exit_zero(scenario: Scenario) -> None:
    _ok(scenario)
    assert scenario.up_returncode == 0, scenario.log
    codes = scenario.exit_codes
    expected = {"prepare", "router-body", "router-radio", "sim", "system-agent", "telemetry",
                *(f"swarm-agent-{k}" for k in range(3)),
                *(f"robot-{i}" for i in range(ROBOTS))}
    assert set(codes) == expected, codes
    # Every role, the swarm agent killed and restarted mid-run included, ended by itself.
    assert all(c == 0 for c in codes.values()), codes


def test_standby_takes_over_the_killed_agents_swarm(scenario: Scenario) -> None:
    _ok(scenario)
    events = _events(scenario)
    kill = _net_event(events, "kill")
    assert kill["args"]["service"] == f"swarm-agent-{scenario.killed_agent}"
    # The fault event is recorded right before the kill, so the failover comes after it.
    failovers = [e for e in events if e["kind"] == "failover"
                 and int(e["swarm"]) == scenario.served_swarm]
    assert failovers, events
    assert kill["step"] <= failovers[0]["step"] <= kill["step"] + 100, (kill, failovers)
    assert (f"swarm agent {scenario.killed_agent} of swarm {scenario.served_swarm} is gone; "
            f"agent {scenario.agent_after_kill} takes over") in failovers[0]["detail"]
    assert scenario.agent_after_kill != scenario.killed_agent


def test_cut_robot_is_alone_during_the_cut_and_in_a_swarm_after(scenario: Scenario) -> None:
    """Evidence: the system agent's ``lost`` event for the robot between the cut and the heal
    (no radio message of it arrived for lost_after steps, while its body kept stepping), its
    ``join`` (or ``form``: it founds a swarm) after the heal; the robot's own reports after the
    heal (alone, then in a swarm); and the recorded swarm ids in run.rrd (none at the heal,
    one after the join)."""
    _ok(scenario)
    from swarmrt.runtime.telemetry.writer import read_rrd

    r = scenario.cut_robot
    events = _events(scenario)
    cut, heal = _net_event(events, "cut-radio", r), _net_event(events, "heal-radio", r)
    assert cut["step"] < heal["step"]
    lost = [e for e in events if e["kind"] == "lost" and cut["step"] <= e["step"] <= heal["step"]
            and re.search(rf"robots \[[^\]]*\b{r}\b", e["detail"])]
    assert lost, (cut, heal, events)
    # back in a swarm: it joins one whose leader it meets, or founds one (agents.system)
    join = [e for e in events if e["kind"] in ("join", "form") and e["step"] > heal["step"]
            and re.match(rf"robot {r}\b", e["detail"])]
    assert join, (heal, events)
    # Its body kept working: it was never failed, and it commanded every step to the end.
    assert not [e for e in events if e["kind"] == "failed" and f"robot {r}'" in e["detail"]]
    # Its own reports (as heard on the radio router): they stopped with the cut (the last one
    # before the heal is lost_after steps before the `lost`); right after the heal it explores
    # alone (role 0: no radio for more than radio_patience steps); later ones follow a swarm
    # again. Its first report after the heal may still follow its old swarm: that swarm's
    # command (published every step) can reach it a step before the plan that dropped it.
    before = [(s, swarm) for s, _, swarm in scenario.reports if s < heal["step"]]
    assert before and max(before)[0] <= lost[0]["step"] - 30, (max(before), lost[0])
    old_swarm = max(before)[1]
    after = [(s, role, swarm) for s, role, swarm in scenario.reports if s >= heal["step"]]
    stale = list(itertools.takewhile(lambda report: report[1] != 0, after))
    assert len(stale) <= 2 and all(swarm == old_swarm for _, _, swarm in stale), after[:5]
    assert len(after) > len(stale) and after[len(stale)][1] == 0, after[:5]
    assert any(role != 0 and swarm >= 0 for _, role, swarm in after), after[-5:]
    # The recording: no swarm at the heal, a swarm right after the join.
    robots = read_rrd(scenario.results / "run.rrd")["/world/robots"].to_pylist()
    by_step = {row["step"]: row for row in robots if row["step"] is not None}
    assert by_step[heal["step"]]["swarm_id"][r] == -1
    j = join[0]["step"]
    assert any(by_step[s]["swarm_id"][r] >= 0 for s in range(j, j + 5) if s in by_step)


def test_every_fault_and_heal_is_an_event_in_csv_and_rrd(scenario: Scenario) -> None:
    _ok(scenario)
    from swarmrt.runtime.telemetry.writer import read_rrd

    events = _events(scenario)
    for action, robot in (("kill", None), ("restart", None), ("cut-radio", scenario.cut_robot),
                          ("heal-radio", scenario.cut_robot),
                          ("net-loss", scenario.other_robot),
                          ("bandwidth", scenario.other_robot),
                          ("net-heal", scenario.other_robot)):
        _net_event(events, action, robot)
    loss = [e for e in events if e["kind"] == "fault" and e["detail"].startswith("loss ")]
    assert loss and '"loss": 0.3' in loss[0]["detail"], events
    # Every event of events.csv (faults, failover, lost, join, branch, ...) is in run.rrd too.
    rrd = read_rrd(scenario.results / "run.rrd")
    logged = {(row["step"], text) for entity, table in rrd.items()
              if entity.startswith("/events/") for row in table.to_pylist()
              for text in row["TextLog:text"]}
    missing = [e for e in events if (e["step"], f"[{e['kind']}] {e['detail']}") not in logged]
    assert not missing, (missing, sorted(logged)[:20])
    for kind in ("fault", "failover", "lost"):
        assert f"/events/{kind}" in rrd, sorted(rrd)
    assert "/events/join" in rrd or "/events/form" in rrd, sorted(rrd)


def test_status_progress_and_no_traceback_in_the_compose_output(scenario: Scenario) -> None:
    _ok(scenario)
    assert f"compose project '{scenario.project}': running, Method B" in scenario.status
    assert re.search(r"step +\d+/3000 \(\d+%\), [\d.]+ steps/s", scenario.status)
    assert re.search(rf"swarm-agent/{scenario.agent_after_kill} +yes", scenario.status)
    output = scenario.log.read_text(errors="replace")
    assert re.search(rf"sim INFO sim: \d+/{STEPS} steps \(\d+%\), [\d.]+ steps/s, ETA \d+ s; "
                     r"R [\d.]+%, swarms \d+, faults \d+", output), "no progress in the sim's log"
    assert log_tracebacks(output) == []


def test_down_leaves_no_container_network_or_volume(scenario: Scenario) -> None:
    # The only volume is the named numba cache (no anonymous /results volume per role).
    assert scenario.volumes == {f"{scenario.project}_numba-cache"}, scenario.volumes
    assert scenario.leftovers == {"container": [], "network": [], "volume": []}, \
        scenario.leftovers


# -- secure by default (issue 14) -------------------------------------------------------------

ROLE_KEYS = {"router-body": "router", "router-radio": "router", "sim": "sim",
             "system-agent": "system", "telemetry": "telemetry",
             **{f"swarm-agent-{k}": f"swarm-agent-{k}" for k in range(3)},
             **{f"robot-{i}": f"robot-{i}" for i in range(ROBOTS)}}


def test_the_first_run_issued_keys_and_each_container_mounts_only_its_own(
        scenario: Scenario) -> None:
    from swarmrt.runtime.bus.security import TlsFiles

    _ok(scenario)
    keys = str(scenario.keys)
    for name, binds in sorted(scenario.binds.items()):
        mine = [(src, dst, rw) for src, dst, rw in binds if src.startswith(keys)]
        if name == "prepare":  # it issues them
            assert mine == [(keys, "/keys", True)], binds
            continue
        assert mine == [(f"{keys}/{ROLE_KEYS[name]}", "/etc/swarmrt/tls", False)], (name, binds)
        where = scenario.keys / ROLE_KEYS[name]
        assert sorted(p.name for p in where.iterdir()) == ["ca.pem", "cert.pem", "key.pem"]
        expected = ROLE_KEYS[name].replace("robot-", "robot/").replace("swarm-agent-",
                                                                      "swarm-agent/")
        assert TlsFiles.from_dir(where).common_name() == expected
        assert where.stat().st_uid == 1000 and (where / "key.pem").stat().st_mode & 0o077 == 0
    assert (scenario.keys / "ca" / "ca.key").exists()  # on the host, in no container
    assert scenario.keys.stat().st_uid == (scenario.keys / "operator").stat().st_uid


def test_no_certificate_no_session_and_a_robot_cannot_forge_the_clock(scenario: Scenario) -> None:
    _ok(scenario)
    probes = scenario.probes
    assert probes["no certificate"].startswith("refused"), probes
    assert probes["plain tcp"].startswith("refused"), probes
    assert probes["forged clocks"] == "sent", probes
    # the forged final clocks changed nothing: the episode ran to its end (see also
    # test_episode_completes_with_every_output), and the routers ran with access control
    result = json.loads((scenario.results / "result.json").read_text())
    assert result["steps"] == STEPS and result["failed_robots"] == []
    log = scenario.log.read_text()
    assert re.search(r"router-body.*secure: TLS with client certificates", log), \
        "router-body did not log its access control"
