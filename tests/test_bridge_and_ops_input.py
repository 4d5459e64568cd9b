"""Malformed input at the telemetry bridge and the operator tools: rejected and counted (never a
traceback), bounded memory, and no half-done state (runtime/roles/telemetry_bridge.py,
runtime/ops/keys.py, runtime/ops/faults.py, runtime/bus/node.py,
runtime/telemetry/screenshot.py)."""

from __future__ import annotations

import json
import logging
import subprocess
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from cryptography import x509
from test_distributed import small_config

from swarmrt.runtime.bus import codec
from swarmrt.runtime.bus.impairment import ImpairmentModel
from swarmrt.runtime.bus.keys import Keys
from swarmrt.runtime.bus.node import Mailbox
from swarmrt.runtime.config import from_dict
from swarmrt.runtime.ops import keys as pki
from swarmrt.runtime.ops.faults import describe_rule, format_rules
from swarmrt.runtime.roles import telemetry_bridge
from swarmrt.runtime.roles.telemetry_bridge import Bridge
from swarmrt.sim.maps import resolve_env

# -- the telemetry bridge -------------------------------------------------------------------


class FakeSink:
    def __init__(self) -> None:
        self.frames: list = []
        self.closed = False

    def log_map(self, *args) -> None:
        pass

    def log_step(self, frame) -> None:
        self.frames.append(frame)

    def log_event(self, *args) -> None:
        pass

    def close(self) -> dict:
        self.closed = True
        return {}


def _frame(scalars: dict, explored: list[int] = ()) -> bytes:
    return codec.encode("frame", step=1, sim_time=0.1, positions=[0.0, 0.0], headings=[0.0],
                        swarm_ids=[-1], leaders=[False], alive=[True], explored=list(explored),
                        scalars=scalars)


def test_a_frame_whose_scalar_is_not_a_number_is_a_counted_rejection_logged_once(caplog):
    rejections = codec.Rejections()
    sink = FakeSink()
    bridge = Bridge(sink, resolve_env("cave:1"), rejections, dt=0.1)
    key = "swarmrt/t1/telemetry/frame"
    bad = [{"x": None}, {"x": [1.0]}, {"x": {"a": 1}}, {"x": "1.5"}, {"x": True}]
    with caplog.at_level(logging.WARNING, logger="swarmrt"):
        for scalars in bad:
            bridge.on_frame(key, _frame(scalars, explored=[5]))  # must not raise
    assert rejections.as_dict() == {"telemetry": {"schema": len(bad)}}
    assert len([r for r in caplog.records if "rejected" in r.getMessage()]) == 1
    assert "scalars.x" in caplog.records[0].getMessage()
    assert sink.frames == []
    assert not bridge.mask.any()  # a rejected frame changes nothing
    bridge.on_frame(key, _frame({"exploration_rate": 0.25, "swarm_count": 2}, explored=[5]))
    assert [f.scalars for f in sink.frames] == [{"exploration_rate": 0.25, "swarm_count": 2.0}]
    assert bridge.mask[5] and sink.frames[0].explored.ravel()[5]
    assert rejections.count() == len(bad)


def _clock(step: int, final: bool = False) -> bytes:
    links = {"swarms": [0, 1], "places": [0, 1], "robots": 4, "loss": [0.5] * 15}
    return codec.encode("clock", step=step, alive=[0, 1, 2, 3], reported=[], swarms=[],
                        planned=False, faults=[], final=final, links=links)


def test_the_bridge_keeps_one_clock_however_long_the_run_and_still_sees_the_final_one():
    keys = Keys("t1")
    rejections = codec.Rejections()
    mail = Mailbox("telemetry", rejections)
    mail.clock_key = keys.clock()
    node = SimpleNamespace(mail=mail, keys=keys, sim_gone=False)
    handle = mail.handler("clock")
    assert not telemetry_bridge.final_heard(node)
    for t in range(2000):
        handle(keys.clock(), _clock(t))
        if t % 7 == 0:  # a wake-up now and then, as Node.wait calls the predicate
            assert not telemetry_bridge.final_heard(node)
    assert not telemetry_bridge.final_heard(node)
    assert len(mail.store[keys.clock()]) == 1
    handle(keys.clock(), _clock(1999))  # the same clock again (a second router): no rejection
    handle(keys.clock(), _clock(2000, final=True))
    assert telemetry_bridge.final_heard(node)
    assert list(mail.store[keys.clock()]) == [2000]
    assert rejections.count() == 0
    gone = SimpleNamespace(mail=Mailbox("telemetry", rejections), keys=keys, sim_gone=True)
    assert telemetry_bridge.final_heard(gone)  # no clock at all, and the sim is gone


def test_the_bridge_over_a_router_forgets_the_clocks_it_no_longer_needs():
    from swarmrt.runtime.bus.node import Node
    from swarmrt.runtime.bus.transport import ZenohBus, start_router

    cfg = from_dict(small_config(robots=4))
    with start_router() as router:
        node = Node("telemetry", "t1", cfg, body=router.endpoint)
        sim = ZenohBus(router.endpoint)
        try:
            key = node.keys.clock()
            deadline = time.monotonic() + 10
            while node.mail.last_clock is None and time.monotonic() < deadline:
                sim.publish(key, _clock(0))  # until the route is in place
                node.wait(lambda: node.mail.last_clock is not None, 0.2)
            assert node.mail.last_clock == 0
            for t in range(1, 500):
                sim.publish(key, _clock(t))
            sim.publish(key, _clock(500, final=True))
            assert node.wait(lambda: telemetry_bridge.final_heard(node), 10)
            assert list(node.mail.store[key]) == [500]
        finally:
            sim.close()
            node.close(send_stats=False)


def test_run_telemetry_closes_its_session_when_the_sink_cannot_open(monkeypatch, tmp_path):
    import swarmrt.runtime.bus.node as nodemod
    import swarmrt.runtime.roles.base as base
    import swarmrt.runtime.telemetry.sink as sinkmod

    closed = []

    class FakeNode:
        def __init__(self, *args, **kwargs) -> None:
            self.bus = SimpleNamespace(close=lambda: closed.append("bus"))

    def no_sink(*args, **kwargs):
        raise OSError("cannot write the recording")

    cfg = from_dict(small_config(robots=4))
    monkeypatch.setattr(nodemod, "Node", FakeNode)
    monkeypatch.setattr(base, "load_run_config", lambda path: cfg)
    monkeypatch.setattr(sinkmod, "open_sink", no_sink)
    with pytest.raises(OSError, match="cannot write"):
        telemetry_bridge.run_telemetry("tcp/127.0.0.1:1", "t1", tmp_path / "run.toml",
                                       tmp_path, "save", None)
    assert closed == ["bus"]


# -- swarmrt keys --keep --------------------------------------------------------------------


def _cert(path: Path):
    return x509.load_pem_x509_certificate(path.read_bytes())


def _sans(path: Path) -> list[str]:
    cert = _cert(path)
    names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    return [str(n.value) for n in names]


def _snapshot(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file()}


def test_keep_without_the_ca_key_refuses_what_needs_a_signature_and_changes_nothing(tmp_path):
    out = tmp_path / "keys"
    pki.issue(out, robots=1, pool=1)
    (out / "ca" / "ca.key").unlink()
    before = _snapshot(out)
    for kwargs in ({"robots": 2, "pool": 1}, {"robots": 1, "pool": 1,
                                              "router_hosts": ("lab.example",)}):
        with pytest.raises(ValueError, match=r"ca\.key is missing: restore it, or pass --force"):
            pki.issue(out, keep=True, **kwargs)
        assert _snapshot(out) == before  # no new CA under the kept certificates
    # nothing to sign: the CA's key may be kept elsewhere
    assert pki.issue(out, robots=1, pool=1, keep=True) == []
    assert _snapshot(out) == before


def test_keep_refuses_certificates_without_their_ca(tmp_path):
    out = tmp_path / "keys"
    pki.issue(out, robots=1, pool=1)
    (out / "ca" / "ca.pem").unlink()
    (out / "ca" / "ca.key").unlink()
    with pytest.raises(ValueError, match=r"without the CA that signed them.*--force"):
        pki.issue(out, robots=1, pool=1, keep=True)
    assert not (out / "ca" / "ca.pem").exists()


def test_keep_with_new_router_hosts_reissues_the_routers_certificate_only(tmp_path):
    out = tmp_path / "keys"
    pki.issue(out, robots=2, pool=1)
    robot0 = (out / "robot-0" / "key.pem").read_bytes()
    router_key = (out / "router" / "key.pem").read_bytes()
    written = pki.issue(out, robots=2, pool=1, router_hosts=("lab.example", "10.0.0.5"),
                        keep=True)
    assert written == ["router"]
    assert _sans(out / "router" / "cert.pem") == ["lab.example", "10.0.0.5"]
    assert (out / "router" / "key.pem").read_bytes() != router_key
    ca = _cert(out / "ca" / "ca.pem")
    _cert(out / "router" / "cert.pem").verify_directly_issued_by(ca)
    assert (out / "robot-0" / "key.pem").read_bytes() == robot0
    assert json.loads((out / "roster.json").read_text())["router_hosts"] == \
        ["lab.example", "10.0.0.5"]
    # --keep without hosts keeps the directory's (as docker-compose's prepare runs it)
    assert pki.issue(out, robots=3, pool=1, keep=True) == ["robot-2"]
    assert _sans(out / "router" / "cert.pem") == ["lab.example", "10.0.0.5"]
    assert json.loads((out / "roster.json").read_text())["router_hosts"] == \
        ["lab.example", "10.0.0.5"]
    assert pki.issue(out, robots=3, pool=1, router_hosts=("10.0.0.5", "lab.example"),
                     keep=True) == []  # the same hosts in another order


def test_keep_reissues_a_certificate_another_ca_signed(tmp_path):
    out, other = tmp_path / "keys", tmp_path / "other"
    pki.issue(out, robots=2, pool=1)
    pki.issue(other, robots=2, pool=1)
    robot0 = (out / "robot-0" / "key.pem").read_bytes()
    for name in ("ca.pem", "cert.pem", "key.pem"):
        (out / "robot-1" / name).unlink()
        (out / "robot-1" / name).write_bytes((other / "robot-1" / name).read_bytes())
    assert pki.issue(out, robots=2, pool=1, keep=True) == ["robot-1"]
    ca = _cert(out / "ca" / "ca.pem")
    _cert(out / "robot-1" / "cert.pem").verify_directly_issued_by(ca)
    assert _cert(out / "robot-1" / "ca.pem") == ca
    assert (out / "robot-0" / "key.pem").read_bytes() == robot0


def test_the_keys_command_says_in_one_line_why_it_refuses(tmp_path, capsys):
    from swarmrt.runtime.cli import main

    out = tmp_path / "keys"
    assert main(["keys", "--out", str(out), "--robots", "1", "--pool", "1",
                 "--router-host", "lab.example"]) == 0
    (out / "ca" / "ca.key").unlink()
    capsys.readouterr()
    assert main(["keys", "--out", str(out), "--robots", "2", "--pool", "1", "--keep"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.startswith("swarmrt keys: error:") and "ca.key is missing" in err
    assert not (out / "robot-1").exists()


# -- swarmrt status / fault show: rules in words ---------------------------------------------


def test_a_geometry_rule_is_described_as_the_radio_it_is():
    model = ImpairmentModel.from_config(1, [{"geometry": {"retries": 2, "retry_delay": 1}},
                                            {"jitter": 2}])
    geometry, jitter = model.describe()
    text = describe_rule(geometry)
    assert "None" not in text and not text.startswith("loss")
    assert text.startswith("geometry radio (range 10.0 m, 6.9 dB per wall")
    assert "2 retries of +1 steps" in text
    assert text.endswith("on radio/** on every link, steps 0..(no end)")
    assert describe_rule(jitter).startswith("delay 0..2 steps on radio/**")
    assert "geometry radio" in format_rules([geometry], 5)
    assert describe_rule({"geometry": None}).startswith("geometry radio on")


# -- Node: no session left open ---------------------------------------------------------------


def test_a_node_whose_radio_session_fails_closes_its_body_session(monkeypatch):
    import swarmrt.runtime.bus.node as nodemod

    opened = []

    class FakeBus:
        def __init__(self, endpoint, connect_timeout=None) -> None:
            if endpoint.endswith(":2"):
                raise ConnectionError(f"cannot open zenoh session (client of {endpoint})")
            self.closed = False
            opened.append(self)

        def close(self) -> None:
            self.closed = True

    monkeypatch.setattr(nodemod, "ZenohBus", FakeBus)
    cfg = from_dict(small_config(robots=2))
    with pytest.raises(ConnectionError):
        nodemod.Node("robot/0", "t1", cfg, body="tcp/127.0.0.1:1", radio="tcp/127.0.0.1:2")
    assert [b.closed for b in opened] == [True]


# -- the screenshot -------------------------------------------------------------------------


def test_a_failing_rerun_analytics_disable_is_one_line_and_starts_no_viewer(monkeypatch,
                                                                          tmp_path, capsys):
    from swarmrt.runtime.telemetry import screenshot

    def failing_run(cmd, **kwargs):
        raise subprocess.CalledProcessError(1, cmd, output=b"",
                                            stderr=b"error: cannot write the config\n")

    def no_viewer(*args, **kwargs):
        raise AssertionError("the viewer must not start")

    rrd = tmp_path / "run.rrd"
    rrd.write_bytes(b"")
    monkeypatch.setattr(screenshot, "last_step", lambda path: 10)
    monkeypatch.setattr(screenshot, "rerun_command", lambda: ["rerun"])
    monkeypatch.setattr(screenshot.subprocess, "run", failing_run)
    monkeypatch.setattr(screenshot.subprocess, "Popen", no_viewer)
    assert screenshot.main([str(rrd), str(tmp_path / "shot.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "rerun analytics disable" in err and "code 1" in err
    assert "cannot write the config" in err
    assert not (tmp_path / "shot.png").exists()
