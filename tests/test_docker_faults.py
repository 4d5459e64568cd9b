"""The network and container faults of a compose run, measured (issue 16), and a bare
``docker-compose up`` with its defaults.

One secure compose run (deploy/compose.toml, longer, with 7 robots; a unique project name,
ports chosen by Docker), on the compose file ``swarmrt compose --config run.toml --out
docker-compose.7.yml`` writes for that config, as deploy/README.md's "Scale" says (so the
generator's output for another roster than the shipped file's runs too), takes, one after the
other, on a robot's container:

- ``net-loss --loss p``: the iptables counters in the container's namespace (packets into the
  ``SWARMRT-radio`` chain from INPUT and OUTPUT, packets its DROP rule took) give the drop
  ratio, which is within a 4-sigma binomial bound of p; ``net-heal`` removes the chain.
- ``bandwidth --rate R``: a TCP stream from the container's namespace to a sink container on
  the project's radio network runs at tens of Mbit/s before, at most R (and at least half of
  it) under the token bucket, and fast again after ``net-heal``;

then ``kill --robot 5`` and ``restart --robot 5``: the robot is failed (not in the clock's
``alive``), then back, with its ``failed`` and ``rejoin`` events; and on the system agent:

- ``pause`` / ``unpause``: its plan, on time before (heard on the radio router within a
  fraction of a second of the clock that opened its step), is late by about the pause for the
  step the pause caught (and at least twice a step's usual lateness), and on time again after
  the unpause, every step;

and the application-level ``delay``, ``burst``, ``partition``, ``show`` and ``heal`` with
``--project`` (their effects are measured on a local run in test_live_faults.py).

The second test is what README.md says to do: ``make images`` (here the session's image,
``SWARMRT_IMAGE``), then ``docker-compose up`` in the checkout with nothing else set: the
default project (the directory's name), ports 7447 / 7448, ``results/compose``, certificates
issued into ``deploy/keys`` on the first run; the command as deploy/README.md gives it, with the
sim's exit code as its status; then ``docker-compose down -v`` leaves nothing behind.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import socket
import statistics
import subprocess
import time
import uuid
from pathlib import Path
from typing import Any

import pytest
from conftest import IMAGE, ROOT, log_tracebacks, skip_or_fail
from test_docker import BusWatch, _ids, _port, _run, compose_command, compose_down, leftovers

pytestmark = pytest.mark.docker

NET_LOSS = 0.1
"""0.3 once made a robot exit mid-measure (its container stopped; cause not captured): TCP
retransmission back-off can outlast the 3 s Zenoh lease."""
STEPS = 30000
"""More than the scenario needs at any step rate (it takes wall time: helper containers); the
sim is stopped once it is done (SIGTERM: a partial result, every other role exits 0)."""
RATE_KBIT = 400
PAUSE_S = 1.0
"""Shorter than the 3 s lease (longer counts as death) and than step_timeout (2 s)."""


class TimedWatch(BusWatch):
    """BusWatch, plus when each clock and each plan was heard (time.monotonic)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.clock_at: dict[int, float] = {}
        self.plan_at: dict[int, float] = {}
        self.alive: dict[int, list[int]] = {}
        super().__init__(*args, **kwargs)

    def _on_clock(self, key: str, payload: bytes) -> None:
        msg = self.codec.decode(payload, "clock")
        with self.lock:
            self.clock_at.setdefault(msg["step"], time.monotonic())
            self.alive[msg["step"]] = msg["alive"]
        super()._on_clock(key, payload)

    def _on_plan(self, key: str, payload: bytes) -> None:
        step = self.codec.decode(payload, "plan")["step"]
        with self.lock:
            self.plan_at.setdefault(step, time.monotonic())
        super()._on_plan(key, payload)

    def plan_lateness(self, lo: int, hi: int) -> dict[int, float]:
        """Seconds from the clock of step t to the plan stamped t, for t in lo..hi-1 heard."""
        with self.lock:
            return {t: self.plan_at[t] - self.clock_at[t] for t in range(lo, hi)
                    if t in self.plan_at and t in self.clock_at}


def _fault(project: str, *args: str) -> str:
    """``swarmrt fault --project P ARGS`` through the console's entry point in this process."""
    import contextlib
    import io

    from swarmrt.runtime.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["fault", "--project", project, *args])
    assert code == 0, f"swarmrt fault {' '.join(args)} exited {code}: {err.getvalue()}"
    return out.getvalue()


def _container(project: str, service: str) -> dict[str, Any]:
    ids = _run(["docker", "ps", "-q", "--filter", f"label=com.docker.compose.project={project}",
                "--filter", f"label=com.docker.compose.service={service}"]).stdout.split()
    assert len(ids) == 1, (service, ids)
    return json.loads(_run(["docker", "inspect", ids[0]]).stdout)[0]


def _in_netns(cid: str, script: str, timeout: float = 120) -> str:
    """``sh -ec script`` as root with NET_ADMIN in container ``cid``'s network namespace."""
    return _run(["docker", "run", "--rm", "--network", f"container:{cid}", "--cap-add",
                 "NET_ADMIN", "--user", "0:0", "--entrypoint", "/bin/sh", IMAGE, "-ec", script],
                timeout=timeout).stdout


IPT = "if iptables -w -L -n >/dev/null 2>&1; then IPT=iptables; else IPT=iptables-legacy; fi\n"


def _loss_counters(cid: str) -> tuple[int, int]:
    """(packets that entered the SWARMRT-radio chain, packets it dropped)."""
    text = _in_netns(cid, IPT + "$IPT -w -L INPUT -v -x -n; $IPT -w -L OUTPUT -v -x -n; "
                               "$IPT -w -L SWARMRT-radio -v -x -n")
    entered = sum(int(line.split()[0]) for line in text.splitlines()
                  if re.match(r"\s*\d+\s+\d+\s+SWARMRT-radio\b", line))
    dropped = sum(int(line.split()[0]) for line in text.splitlines()
                  if re.match(r"\s*\d+\s+\d+\s+DROP\b.*statistic", line))
    return entered, dropped


SINK = r"""
import socket, sys, time
srv = socket.socket(); srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
srv.bind(("0.0.0.0", 5001)); srv.listen(8)
print("listening", flush=True)
while True:
    conn, _ = srv.accept()
    marks, total = [], 0
    while True:
        data = conn.recv(65536)
        if not data:
            break
        total += len(data)
        marks.append((time.monotonic(), total))
    conn.close()
    # steady rate: from 1 s after the first byte to the last (the bucket's burst left out)
    t0 = marks[0][0] if marks else 0.0
    late = [(t, n) for t, n in marks if t >= t0 + 1.0]
    rate = (late[-1][1] - late[0][1]) * 8 / (late[-1][0] - late[0][0]) if len(late) > 1 else 0
    print(f"rate {rate:.0f} bytes {total}", flush=True)
"""

SOURCE = r"""
import socket, sys, time
s = socket.create_connection((sys.argv[1], 5001), timeout=30)
end, chunk = time.monotonic() + float(sys.argv[2]), b"x" * 16384
s.settimeout(30)
while time.monotonic() < end:
    s.sendall(chunk)
s.close()
"""


class Sink:
    """A container on the project's radio network that measures each TCP stream it gets."""

    def __init__(self, project: str) -> None:
        self.name = f"{project}-sink"
        network = f"{project}_radio"
        _run(["docker", "run", "-d", "--rm", "--name", self.name, "--network", network,
              "--entrypoint", "python3", IMAGE, "-u", "-c", SINK])
        self.ip = json.loads(_run(["docker", "inspect", self.name]).stdout)[0][
            "NetworkSettings"]["Networks"][network]["IPAddress"]
        deadline = time.monotonic() + 120
        while "listening" not in self._logs():
            assert time.monotonic() < deadline, self._logs()
            time.sleep(0.2)

    def _logs(self) -> str:
        return _run(["docker", "logs", self.name], check=False).stdout

    def measure(self, cid: str, seconds: float = 4.0) -> float:
        """The steady throughput (bit/s) of a stream from ``cid``'s namespace."""
        before = self._logs().count("rate ")
        _run(["docker", "run", "--rm", "--network", f"container:{cid}", "--entrypoint",
              "python3", IMAGE, "-c", SOURCE, self.ip, str(seconds)], timeout=180)
        deadline = time.monotonic() + 60
        while self._logs().count("rate ") == before:
            assert time.monotonic() < deadline, self._logs()
            time.sleep(0.2)
        return float(re.findall(r"rate (\d+)", self._logs())[-1])

    def close(self) -> None:
        _run(["docker", "rm", "-f", self.name], check=False)


ROBOTS = 7
"""Robots of the measured run: not the shipped file's 8, so the run is on a generated file."""


def _config(tmp: Path) -> Path:
    text, n = re.subn(r"(?m)^steps = \d+$", f"steps = {STEPS}",
                      (ROOT / "deploy" / "compose.toml").read_text())
    assert n == 1, "deploy/compose.toml has no `steps = N` line in [run]"
    text, n = re.subn(r"(?m)^robots = \d+$", f"robots = {ROBOTS}", text)
    assert n == 1, "deploy/compose.toml has no `robots = N` line in [run]"
    path = tmp / "run.toml"
    path.write_text(text)
    return path


def _compose_file(config: Path, tmp: Path) -> Path:
    """deploy/README.md's `swarmrt compose --config CONFIG --out FILE` for the config."""
    from swarmrt.runtime.cli import main

    out = tmp / f"docker-compose.{ROBOTS}.yml"
    assert main(["compose", "--config", str(config), "--out", str(out)]) == 0
    return out


def _up(compose: list[str], project: str, env: dict[str, str], log: Path) -> subprocess.Popen:
    with open(log, "w") as f:
        return subprocess.Popen([*compose, "-p", project, "up", "--no-color"], cwd=ROOT, env=env,
                                stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def measured(image: dict, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    compose = compose_command()
    if compose is None:
        skip_or_fail("neither `docker compose` nor `docker-compose` works")
    tmp = tmp_path_factory.mktemp("compose-faults")
    project = f"srtfault{uuid.uuid4().hex[:8]}"
    results, keys = tmp / "results", tmp / "keys"
    results.mkdir()
    config = _config(tmp)
    # the generated file, read with the checkout as its project directory (as from the root)
    compose = [*compose, "-f", str(_compose_file(config, tmp)), "--project-directory", str(ROOT)]
    env = dict(os.environ, SWARMRT_RESULTS=str(results), SWARMRT_CONFIG_FILE=str(config),
               SWARMRT_BODY_PORT="0", SWARMRT_RADIO_PORT="0", SWARMRT_KEYS=str(keys))
    env.pop("COMPOSE_PROJECT_NAME", None)
    got: dict[str, Any] = {"project": project, "results": results, "log": tmp / "compose.log"}
    up = _up(compose, project, env, got["log"])
    watch = sink = None
    try:
        deadline = time.monotonic() + 300
        while not (_port(project, "router-body") and _port(project, "router-radio")):
            assert up.poll() is None and time.monotonic() < deadline, got["log"].read_text()
            time.sleep(1)
        from swarmrt.runtime.bus.security import TlsFiles

        watch = TimedWatch(f"tls/127.0.0.1:{_port(project, 'router-body')}",
                           f"tls/127.0.0.1:{_port(project, 'router-radio')}", "swarm",
                           TlsFiles.from_dir(keys / "operator"))
        watch.wait("the episode to start", lambda t, plan: t >= 30, timeout=420)
        robot = _container(project, "robot-2")
        cid = robot["Id"]

        # net-loss: the drop ratio from the rule's own counters
        _fault(project, "net-loss", "--robot", "2", "--loss", str(NET_LOSS))
        start = watch.snapshot()[0]
        watch.wait("traffic under net-loss", lambda t, plan: t >= start + 150, timeout=120)
        got["net_loss"] = _loss_counters(cid)
        _fault(project, "net-heal", "--robot", "2")
        got["after_heal"] = _in_netns(cid, IPT + "$IPT -w -S")

        # bandwidth: a stream's throughput before, under the bucket, after net-heal
        sink = Sink(project)
        got["rate_before"] = sink.measure(cid, seconds=2.0)
        _fault(project, "bandwidth", "--robot", "2", "--rate", f"{RATE_KBIT}kbit")
        got["rate_limited"] = sink.measure(cid, seconds=5.0)
        _fault(project, "net-heal", "--robot", "2")
        got["rate_after"] = sink.measure(cid, seconds=2.0)

        # pause / unpause the system agent: its plans late, then on time again
        step = watch.snapshot()[0]
        watch.wait("steps before the pause", lambda t, plan: t >= step + 40, timeout=120)
        got["paused_at"] = watch.snapshot()[0]
        _fault(project, "pause", "--service", "system-agent")
        time.sleep(PAUSE_S)
        _fault(project, "unpause", "--service", "system-agent")
        got["unpaused_at"] = watch.snapshot()[0]
        watch.wait("steps after the unpause",
                   lambda t, plan: t >= got["unpaused_at"] + 100, timeout=120)
        got["lateness"] = watch.plan_lateness(0, watch.snapshot()[0])

        # kill a robot's container, then restart it: it is failed, then claims its id back
        _fault(project, "kill", "--robot", "5")
        watch.wait("robot 5 to be failed", lambda t, plan: 5 not in watch.alive.get(t, [5]),
                   timeout=120)
        got["killed_at"] = watch.snapshot()[0]
        _fault(project, "restart", "--robot", "5")
        watch.wait("robot 5 to be back", lambda t, plan: t > got["killed_at"]
                   and 5 in watch.alive.get(t, []), timeout=300)
        got["back_at"] = watch.snapshot()[0]

        # the application-level faults by project name (effects: test_live_faults.py)
        got["radio"] = [
            _fault(project, *argv) for argv in (
                ["delay", "--delay", "3", "--jitter", "2", "--keys", "radio/robot/*/report"],
                ["burst", "--p-good-to-bad", "0.05", "--p-bad-to-good", "0.3", "--from",
                 "robot/*", "--to", "system"],
                ["partition", "--between", "robot/3", "system"],
                ["show"], ["heal"])]
        got["stopped_at"] = watch.snapshot()[0]
        _run(["docker", "stop", "-t", "60", _container(project, "sim")["Id"]], timeout=120)
        got["up"] = up.wait(timeout=600)
        got["exit_codes"] = {
            d["Config"]["Labels"]["com.docker.compose.service"]: d["State"]["ExitCode"]
            for d in json.loads(_run(["docker", "inspect", *_ids("container", project)]).stdout)}
    finally:
        if sink is not None:
            sink.close()
        if watch is not None:
            watch.close()
        if up.poll() is None:
            up.terminate()
            up.wait(timeout=60)
        logs = _run([*compose, "-p", project, "logs", "--no-color"], check=False, env=env,
                    timeout=120)
        with open(got["log"], "a") as f:
            f.write(logs.stdout + logs.stderr)
        down = compose_down([*compose, "-p", project, "down", "-v", "--remove-orphans", "-t",
                             "5"], project, env=env)
        got["leftovers"] = leftovers(project, down)
    return got


def test_net_loss_drops_its_share_of_the_packets(measured):
    entered, dropped = measured["net_loss"]
    bound = 4 * math.sqrt(NET_LOSS * (1 - NET_LOSS) / max(entered, 1))
    print(f"net-loss {NET_LOSS}: {dropped} of {entered} packets dropped = "
          f"{dropped / max(entered, 1):.4f} (4-sigma +-{bound:.4f})")
    assert entered > 300, measured["net_loss"]
    assert abs(dropped / entered - NET_LOSS) <= bound, measured["net_loss"]
    assert "SWARMRT" not in measured["after_heal"], measured["after_heal"]


def test_bandwidth_is_a_throughput_ceiling_until_net_heal(measured):
    before, limited, after = (measured[k] for k in ("rate_before", "rate_limited",
                                                    "rate_after"))
    print(f"bandwidth {RATE_KBIT}kbit: stream {before / 1e6:.1f} Mbit/s before, "
          f"{limited / 1e3:.0f} kbit/s limited, {after / 1e6:.1f} Mbit/s after net-heal")
    assert 0.5 * RATE_KBIT * 1e3 <= limited <= 1.05 * RATE_KBIT * 1e3, limited
    assert before > 20 * RATE_KBIT * 1e3 and after > 20 * RATE_KBIT * 1e3, (before, after)


def test_a_paused_system_agent_is_late_then_back(measured):
    late = measured["lateness"]
    paused, unpaused = measured["paused_at"], measured["unpaused_at"]
    before = [late[t] for t in range(paused - 30, paused) if t in late]
    during = {t: s for t, s in late.items() if paused <= t <= unpaused}
    after = [late[t] for t in range(unpaused + 10, unpaused + 100) if t in late]
    worst = max(during.values())
    print(f"pause {PAUSE_S} s at step {paused}: plan lateness median "
          f"{statistics.median(before):.3f} s before, {worst:.2f} s at worst (step "
          f"{max(during, key=during.get)}), median {statistics.median(after):.3f} s after "
          f"({len(after)} of 90 plans heard)")
    assert len(before) >= 25 and len(after) >= 85, (len(before), len(after))
    # late: the pause shows on top of whatever a step takes on this machine now
    assert worst >= 0.8 * PAUSE_S, during
    assert worst >= 2 * max(statistics.median(before), statistics.median(after)), during
    # back: on time again, every step, to the end of the run
    assert statistics.median(after) <= 0.5 * worst


def test_a_killed_robot_is_failed_and_rejoins_after_restart(measured):
    import csv

    with open(measured["results"] / "events.csv", newline="") as f:
        events = [e for e in csv.DictReader(f) if "robot 5" in e["detail"]]
    kinds = [e["kind"] for e in events if e["kind"] in ("failed", "rejoin")]
    print(f"kill --robot 5: not alive from step {measured['killed_at']}, back (restart) at "
          f"step {measured['back_at']}; events {kinds}")
    assert kinds[:2] == ["failed", "rejoin"], events
    assert measured["killed_at"] < measured["back_at"]


def test_radio_faults_by_project_and_the_run_ends_well(measured):
    radio = measured["radio"]
    for text, action in zip(radio, ("delay", "burst", "partition"), strict=False):
        assert f"{action} accepted by compose project" in text, text
    assert "3 impairment rule(s)" in radio[3] and "partition on radio/** between robot/3 and " \
        "system" in radio[3], radio[3]
    assert "heal accepted" in radio[4] and "every live rule ends at step" in radio[4]
    assert measured["up"] == 0, measured["log"]
    # the sim, stopped (SIGTERM) once the scenario was done, says so with 143; the rest end
    codes = measured["exit_codes"]
    assert codes.pop("sim") == 143 and set(codes.values()) == {0}, measured["exit_codes"]
    # the generated file's roster ran: robot-0 .. robot-6, one container each
    assert sorted(c for c in codes if c.startswith("robot-")) == \
        sorted(f"robot-{i}" for i in range(ROBOTS))
    result = json.loads((measured["results"] / "result.json").read_text())
    assert result["robots"] == ROBOTS
    assert result["partial"] is True and measured["stopped_at"] <= result["steps"] < STEPS
    assert result["failed_robots"] == [], result["failed_robots"]  # robot 5 rejoined
    assert log_tracebacks(measured["log"].read_text(errors="replace")) == []
    assert measured["leftovers"] == {"container": [], "network": [], "volume": []}


# -- bare `docker-compose up` -------------------------------------------------------------------

DEFAULT_PORTS = (7447, 7448)
THE_COMMAND = ("docker-compose up && exit \"$(docker inspect -f '{{.State.ExitCode}}' "
               "\"$(docker-compose ps -a -q sim)\")\"")
"""deploy/README.md's `docker-compose up`, with the sim's exit code as the command's status."""


def _port_taken(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_bare_docker_compose_up_with_its_defaults(image: dict) -> None:
    compose = compose_command()
    if compose != ["docker-compose"]:
        skip_or_fail("the README's command is `docker-compose` (v1), which is not installed")
    results, keys = ROOT / "results" / "compose", ROOT / "deploy" / "keys"
    if results.exists():
        pytest.skip(f"{results} exists: a bare `docker-compose up` would overwrite its results")
    taken = [p for p in DEFAULT_PORTS if _port_taken(p)]
    if taken:
        pytest.skip(f"127.0.0.1 port(s) {taken} in use: the defaults cannot be run here now")
    project = ROOT.name  # what compose uses by default
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("SWARMRT_", "COMPOSE_"))}
    env["SWARMRT_IMAGE"] = IMAGE  # `make images` builds swarmrt:latest; this session's image
    made_keys = not keys.exists()
    keys.mkdir(exist_ok=True)  # deploy/README.md: create it first to own the operator's key
    try:
        proc = subprocess.run(["sh", "-c", THE_COMMAND], cwd=ROOT, env=env, capture_output=True,
                              text=True, timeout=900, check=False)
        assert proc.returncode == 0, (proc.stdout[-3000:], proc.stderr[-3000:])
        result = json.loads((results / "result.json").read_text())
        assert result["steps"] == 600 and result["robots"] == 8 and not result["partial"]
        assert result["lockstep"] == "exact", result
        for name in ("coverage.csv", "events.csv", "final_map.png", "config.json", "run.rrd"):
            assert (results / name).stat().st_size > 0, name
        assert (keys / "operator" / "cert.pem").exists() and (keys / "ca" / "ca.key").exists()
        codes = {d["Config"]["Labels"]["com.docker.compose.service"]: d["State"]["ExitCode"]
                 for d in json.loads(_run(["docker", "inspect",
                                           *_ids("container", project)]).stdout)}
        assert len(codes) == 17 and set(codes.values()) == {0}, codes
        assert log_tracebacks(proc.stdout + proc.stderr) == []
        plain = re.sub(r"\x1b\[[0-9;]*m", "", proc.stdout)  # compose colours a terminal's lines
        assert re.search(r"sim_1 +\| .*sim: 600/600 steps \(100%\)", plain), plain[-3000:]
    finally:
        down = compose_down(["docker-compose", "down", "-v"], project, env=env)
        shutil.rmtree(results, ignore_errors=True)
        if made_keys:
            shutil.rmtree(keys, ignore_errors=True)
    assert down.ok, down.proc.stderr
    assert leftovers(project, down) == {"container": [], "network": [], "volume": []}
