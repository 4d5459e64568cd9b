"""The secure bus without a router: identities, the access control generated from ROUTES, the
TLS settings, and ``swarmrt keys`` (the certificates, their files, never committed).

The access control is checked two ways: against the rules the issue lists (a robot may put
``body/<id>/cmd``, ``body/join``, ``radio/robot/<id>/report``, ``ctl/*/robot/<id>``; a pool
agent ``radio/swarm/*/...``; ...), and against ROUTES itself, family by family, for every role of
a roster: a role may put on a key of a family exactly when ROUTES lists it as a publisher and
the key's ids are its own. tests/test_secure_bus.py runs the same rules through Zenoh.
"""

from __future__ import annotations

import os
import stat
import subprocess
from pathlib import Path

import pytest

from swarmrt.runtime.bus import security
from swarmrt.runtime.bus.keys import ROUTES, Keys, key_matches
from swarmrt.runtime.bus.security import (
    TLS_ENV,
    TlsFiles,
    access_control,
    identity,
    may_publish,
    may_receive,
    roster,
)
from swarmrt.runtime.cli import main
from swarmrt.runtime.ops import keys as pki

RUN = "sec"
K = Keys(RUN)
ROOT = Path(__file__).resolve().parents[1]


def who(name: str) -> security.Identity:
    return identity(name)


# -- identities -------------------------------------------------------------------------------


def test_identities_name_roles_tokens_and_directories():
    assert who("robot/3") == security.Identity("robot", "robot/3", "robot/3", 3)
    assert who("swarm-agent/0").kind == "swarm-agent"
    system = who("system")
    assert (system.kind, system.name, system.token, system.dirname) == \
        ("system-agent", "system", "system-agent", "system")
    assert who("operator").token is None
    assert who("robot/12").dirname == "robot-12"
    names = [i.name for i in roster(3, 2)]
    assert names == ["sim", "system", "telemetry", "operator", "swarm-agent/0",
                     "swarm-agent/1", "robot/0", "robot/1", "robot/2"]


@pytest.mark.parametrize("bad", ["robot", "robot/-1", "robot/01", "robot/x", "router", "", "root",
                                 "swarm-agent/", "robot/3/cmd", None])
def test_a_name_that_is_no_role_is_refused(bad):
    with pytest.raises(ValueError, match="not a swarmrt role"):
        identity(bad)


def test_a_roster_needs_a_robot_and_a_pool_agent():
    with pytest.raises(ValueError, match="at least one robot"):
        roster(0, 2)


# -- the access control, against the issue's list ----------------------------------------------


def test_a_robot_publishes_only_its_own_keys():
    r3 = who("robot/3")
    for key in (K.cmd(3), K.join(), K.report(3), K.role_stats("robot/3")):
        assert may_publish(r3, RUN, key), key
    # a robot sends no done (its cmd is what the sim waits for): not even its own
    for key in (K.done("robot/3"), K.cmd(4), K.report(4), K.done("robot/4"),
                K.role_stats("robot/4"), K.clock(),
                K.plan(), K.obs(3), K.swarm_cmd(0), K.swarm_stats(0), K.join_ack("n1"),
                K.admin("fault"), K.telemetry("frame"), K.done("system"),
                Keys("other").cmd(3)):
        assert not may_publish(r3, RUN, key), key


def test_a_robot_hears_only_what_is_addressed_to_it_or_to_all():
    r3 = who("robot/3")
    for key in (K.obs(3), K.clock(), K.plan(), K.swarm_cmd(5), K.join_ack("abc")):
        assert may_receive(r3, RUN, key), key
    for key in (K.obs(4), K.report(4), K.cmd(3), K.swarm_stats(0), K.telemetry("frame"),
                K.fault_ack("r1"), K.status(), K.done("system")):
        assert not may_receive(r3, RUN, key), key


def test_agents_the_sim_and_the_operator_publish_what_they_own():
    a1, system, sim, op, tele = (who(n) for n in ("swarm-agent/1", "system", "sim",
                                                  "operator", "telemetry"))
    assert all(may_publish(a1, RUN, k) for k in (K.swarm_cmd(7), K.swarm_stats(7),
                                                 K.done("swarm-agent/1")))
    assert not any(may_publish(a1, RUN, k) for k in (K.done("swarm-agent/2"), K.plan(),
                                                     K.clock(), K.report(0)))
    assert all(may_publish(system, RUN, k) for k in (K.plan(), K.done("system")))
    assert not any(may_publish(system, RUN, k) for k in (K.swarm_cmd(0), K.clock(),
                                                         K.done("swarm-agent/0")))
    assert all(may_publish(sim, RUN, k) for k in (K.clock(), K.obs(4), K.join_ack("n"),
                                                  K.telemetry("frame"), K.fault_ack("r1"),
                                                  K.status()))
    assert not any(may_publish(sim, RUN, k) for k in (K.cmd(0), K.plan(), K.report(0)))
    assert may_publish(op, RUN, K.admin("fault")) and may_publish(op, RUN, K.admin("net"))
    assert not any(may_publish(op, RUN, k) for k in (K.clock(), K.plan(), K.cmd(0)))
    # the sim's answers and status are the sim's: the operator cannot forge them
    assert not any(may_publish(op, RUN, k) for k in (K.fault_ack("r1"), K.status(),
                                                     f"{K.prefix}/admin/other"))
    assert not any(may_publish(tele, RUN, k) for k in (K.clock(), K.telemetry("frame")))
    # the operator watches everything of its run, nothing of another run
    assert all(may_receive(op, RUN, k) for k in (K.clock(), K.obs(2), K.report(1)))
    assert not may_receive(op, RUN, Keys("other").clock())


def test_tokens_are_each_roles_own():
    assert security.tokens(who("robot/2"), RUN) == [K.alive("robot/2")]
    assert security.tokens(who("system"), RUN) == [K.alive("system-agent")]
    assert security.tokens(who("operator"), RUN) == []
    assert security.watches(who("robot/2"), RUN) == [K.all_alive()]


# -- the access control, against ROUTES --------------------------------------------------------


def sample_keys(family: str) -> dict[str, tuple[str, ...]]:
    """Concrete keys of one family -> the robot / role names they belong to (for ids)."""
    pattern = ROUTES[family].pattern
    out: dict[str, tuple[str, ...]] = {}
    for robot in (0, 1):
        for role in ("robot/0", "robot/1", "swarm-agent/0", "swarm-agent/1", "system", "sim",
                     "system-agent", "telemetry"):
            rel = (pattern.replace("<robot>", str(robot)).replace("<swarm>", "4")
                   .replace("<nonce>", "n0nce").replace("<role>", role)
                   .replace("<topic>", ROUTES[family].topics[0] if ROUTES[family].topics else "x"))
            out[f"{K.prefix}/{rel}"] = (f"robot/{robot}" if "<robot>" in pattern else "",
                                        role if "<role>" in pattern else "")
    return out


@pytest.mark.parametrize("family", [f for f, r in ROUTES.items() if r.message is not None])
def test_each_role_may_put_exactly_the_keys_routes_gives_it(family):
    route = ROUTES[family]
    for member in roster(2, 2):
        for key, (robot, role) in sample_keys(family).items():
            own_robot = not robot or member.kind != "robot" or robot == member.name
            own_role = not role or role == member.name
            expected = member.kind in route.publishers and own_robot and own_role
            assert may_publish(member, RUN, key) == expected, (member.name, key)


def test_every_rule_names_a_subject_that_exists_and_ids_are_unique():
    acl = access_control(RUN, roster(3, 2))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rule_ids = [r["id"] for r in acl["rules"]]
    assert len(rule_ids) == len(set(rule_ids))
    subjects = {s["id"] for s in acl["subjects"]}
    assert subjects == {i.name for i in roster(3, 2)}
    assert all(s["cert_common_names"] == [s["id"]] for s in acl["subjects"])
    for policy in acl["policies"]:
        assert set(policy["subjects"]) <= subjects and set(policy["rules"]) <= set(rule_ids)
    for rule in acl["rules"]:
        assert rule["key_exprs"] and rule["permission"] == "allow"
        assert rule["flows"] in (["ingress"], ["egress"])
        assert all(e.startswith(f"swarmrt/{RUN}/") for e in rule["key_exprs"])
    # no queries, no deletes: no role uses them
    messages = {m for r in acl["rules"] for m in r["messages"]}
    assert messages.isdisjoint({"query", "reply", "declare_queryable", "delete"})


def test_a_publisher_learns_of_every_subscription_its_subscribers_declare():
    """A Zenoh client sends a declared publisher's messages only to subscribers the router
    told it of: each publisher's egress rule must include the expressions the roles declare
    (body/*/cmd, ctl/done/**, ...), not only its own concrete keys."""
    declared = {"cmd": K.all_cmds(), "report": K.all_reports(), "swarm_cmd": K.all_swarm_cmds(),
                "swarm_stats": K.all_swarm_stats(), "done": K.all_done(),
                "role_stats": K.all_role_stats(), "obs": K.obs(1), "join": K.join(),
                "join_ack": K.join_ack("n"), "clock": K.clock(), "plan": K.plan(),
                "telemetry": K.telemetry("frame"), "admin": K.admin("fault"),
                "fault_ack": K.fault_ack("r1"), "status": K.status()}
    for family, expr in declared.items():
        for member in roster(2, 2):
            if member.kind not in ROUTES[family].publishers:
                continue
            learns = next(r for r in security.rules_of(member, RUN)
                          if r["id"].endswith("learns its subscribers"))
            assert any(_includes(rule, expr) for rule in learns["key_exprs"]), \
                (member.name, expr)


def _includes(rule: str, expr: str) -> bool:
    """Whether key expression ``rule`` includes ``expr`` (wildcards of ``expr`` read as
    sample chunks; enough for the expressions above)."""
    return key_matches(rule, expr.replace("**", "x").replace("*", "x"))


def test_a_bad_run_id_is_refused():
    with pytest.raises(ValueError, match="bad run id"):
        access_control("a/b", roster(1, 1))


# -- TLS files and settings ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def issued(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("keys") / "keys"
    pki.issue(out, robots=3, pool=2)
    return out


def test_the_tls_settings_of_a_client_and_a_router(issued):
    files = pki.tls_of(issued, who("robot/1"))
    client = security.client_settings(files)
    assert client["transport/link/tls/enable_mtls"] is True
    assert client["transport/link/tls/connect_certificate"] == str(issued / "robot-1" /
                                                                    "cert.pem")
    router = security.router_settings(pki.tls_of(issued, "router"))
    assert router["transport/link/tls/listen_private_key"].endswith("router/key.pem")
    assert router["transport/link/tls/root_ca_certificate"].endswith("router/ca.pem")


def test_a_certificate_directory_says_what_it_lacks(tmp_path):
    (tmp_path / "ca.pem").write_text("x")
    with pytest.raises(FileNotFoundError, match=r"no cert\.pem, key\.pem"):
        TlsFiles.from_dir(tmp_path)
    (tmp_path / "cert.pem").write_text("not a certificate")
    (tmp_path / "key.pem").write_text("x")
    with pytest.raises(ValueError, match="not a PEM certificate"):
        TlsFiles.from_dir(tmp_path).common_name()


def test_a_process_refuses_a_certificate_issued_to_another_role(issued, monkeypatch):
    files = pki.tls_of(issued, who("robot/1"))
    assert files.identity() == who("robot/1")
    security.check_identity(files, "robot/1")
    with pytest.raises(ValueError, match="issued to 'robot/1'"):
        security.check_identity(files, "robot/2")
    from swarmrt.runtime.roles.robot import certified_id

    monkeypatch.setenv(TLS_ENV, str(issued / "robot-1"))
    assert certified_id("tls/127.0.0.1:1", None) == 1
    assert certified_id("tls/127.0.0.1:1", 1) == 1
    assert certified_id("tcp/127.0.0.1:1", 2) is None
    with pytest.raises(ValueError, match="runs as robot 2, but its certificate"):
        certified_id("tls/127.0.0.1:1", 2)
    monkeypatch.setenv(TLS_ENV, str(issued / "sim"))
    with pytest.raises(ValueError, match="'sim''s"):
        certified_id("tls/127.0.0.1:1", None)


def test_a_tls_endpoint_without_a_certificate_is_an_error(monkeypatch):
    from swarmrt.runtime.bus.security import endpoint_tls
    from swarmrt.runtime.bus.transport import ZenohBus

    monkeypatch.delenv(TLS_ENV, raising=False)
    assert endpoint_tls(["tcp/127.0.0.1:1"], None) is None
    with pytest.raises(ValueError, match="needs this process's certificate"):
        ZenohBus("tls/127.0.0.1:1")


# -- swarmrt keys -------------------------------------------------------------------------------


def _cert(path: Path):
    from cryptography import x509

    return x509.load_pem_x509_certificate(path.read_bytes())


def test_keys_issue_a_ca_and_one_certificate_per_role(issued):
    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    ca = _cert(issued / "ca" / "ca.pem")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    dirs = sorted(p.name for p in issued.iterdir() if p.is_dir())
    assert dirs == sorted(["ca", "router", "sim", "system", "telemetry", "operator",
                           "swarm-agent-0", "swarm-agent-1", "robot-0", "robot-1", "robot-2"])
    for member in roster(3, 2):
        where = issued / member.dirname
        assert sorted(p.name for p in where.iterdir()) == ["ca.pem", "cert.pem", "key.pem"]
        cert = _cert(where / "cert.pem")
        cert.verify_directly_issued_by(ca)
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
        assert cn == member.name
        usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert list(usage) == [ExtendedKeyUsageOID.CLIENT_AUTH]
        assert (where / "ca.pem").read_bytes() == (issued / "ca" / "ca.pem").read_bytes()
        assert stat.S_IMODE((where / "key.pem").stat().st_mode) == 0o600
        assert not (where / "ca.key").exists()
    router = _cert(issued / "router" / "cert.pem")
    names = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(n.value) for n in names] == list(pki.DEFAULT_ROUTER_HOSTS)
    usage = router.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert list(usage) == [ExtendedKeyUsageOID.SERVER_AUTH]
    assert stat.S_IMODE((issued / "ca" / "ca.key").stat().st_mode) == 0o600
    pki.check(issued, 3, 2)


def test_keys_are_refused_over_keys_unless_forced_and_kept_with_keep(tmp_path):
    out = tmp_path / "k"
    pki.issue(out, robots=2, pool=1)
    ca_before = (out / "ca" / "ca.pem").read_bytes()
    robot0 = (out / "robot-0" / "key.pem").read_bytes()
    with pytest.raises(pki.KeysExist, match="already holds keys"):
        pki.issue(out, robots=2, pool=1)
    assert (out / "robot-0" / "key.pem").read_bytes() == robot0
    with pytest.raises(FileNotFoundError, match=r"robot-2, robot-3.*--keep"):
        pki.check(out, 4, 1)
    written = pki.issue(out, robots=4, pool=2, keep=True)
    assert written == ["swarm-agent-1", "robot-2", "robot-3"]
    assert (out / "ca" / "ca.pem").read_bytes() == ca_before
    assert (out / "robot-0" / "key.pem").read_bytes() == robot0
    _cert(out / "robot-3" / "cert.pem").verify_directly_issued_by(_cert(out / "ca" / "ca.pem"))
    assert pki.issue(out, robots=4, pool=2, keep=True) == []
    pki.issue(out, robots=1, pool=1, force=True)
    assert (out / "ca" / "ca.pem").read_bytes() != ca_before
    assert not (out / "robot-3").exists()  # nothing of the old CA is left behind
    with pytest.raises(ValueError, match="pass one"):
        pki.issue(out, robots=1, pool=1, force=True, keep=True)


def test_force_removes_only_what_an_issue_wrote_and_the_ignore_file_is_kept(tmp_path):
    """--force used to remove every directory holding a cert.pem (another tool's certs), and
    every issue wrote .gitignore over the directory's own."""
    out = tmp_path / "proj"
    (out / "webcerts").mkdir(parents=True)
    (out / "webcerts" / "cert.pem").write_text("c")
    (out / "webcerts" / "key.pem").write_text("k")
    (out / ".gitignore").write_text("node_modules/\n")
    pki.issue(out, robots=1, pool=1)  # not "already holds keys": webcerts is not ours
    assert (out / ".gitignore").read_text() == "node_modules/\n"
    (out / "robot-0" / "notes.txt").write_text("mine")  # a role directory with more in it
    pki.issue(out, robots=1, pool=1, force=True)
    assert (out / "webcerts" / "key.pem").read_text() == "k"
    assert (out / "robot-0" / "notes.txt").read_text() == "mine"
    assert (out / "swarm-agent-0" / "cert.pem").is_file()
    with pytest.raises(ValueError, match="valid from 1 to"):
        pki.issue(tmp_path / "long", robots=1, pool=1, days=99999999)
    assert not (tmp_path / "long").exists()


def test_keys_never_land_in_git(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    pki.issue(repo / "anywhere" / "keys", robots=1, pool=1)
    status = subprocess.run(["git", "-C", str(repo), "status", "--porcelain",
                             "--untracked-files=all"], capture_output=True, text=True,
                            check=True).stdout
    assert status == "", status
    ignored = subprocess.run(["git", "-C", str(ROOT), "check-ignore", "-q",
                              "deploy/keys/robot-0/key.pem"], check=False)
    assert ignored.returncode == 0, "deploy/keys/ (compose's keys) must be git-ignored"


def test_the_keys_command(tmp_path, capsys):
    out = tmp_path / "k"
    assert main(["keys", "--out", str(out), "--robots", "2", "--pool", "1",
                 "--router-host", "router.lab", "--router-host", "10.0.0.5"]) == 0
    assert "8 certificates (router, sim, system" in capsys.readouterr().out
    from cryptography import x509

    router = _cert(out / "router" / "cert.pem")
    names = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(n.value) for n in names] == ["router.lab", "10.0.0.5"]
    assert main(["keys", "--out", str(out), "--robots", "2", "--pool", "1"]) == 2
    assert "already holds keys" in capsys.readouterr().err
    assert main(["keys", "--out", str(out)]) == 2
    assert "--robots N --pool K, or --config" in capsys.readouterr().err
    assert main(["keys", "--out", str(tmp_path / "j"), "--robots", "1", "--pool", "1",
                 "--router-host", "a b"]) == 2
    assert "give a DNS name or an IP address" in capsys.readouterr().err


def test_keys_of_a_secure_up_are_fresh_per_run_or_checked(tmp_path):
    first = pki.run_keys(None, tmp_path, robots=2, pool=1)
    ca = (first / "ca" / "ca.pem").read_bytes()
    again = pki.run_keys(None, tmp_path, robots=2, pool=1)
    assert again == first and (again / "ca" / "ca.pem").read_bytes() != ca
    assert pki.run_keys(first, tmp_path / "elsewhere", robots=2, pool=1) == first
    with pytest.raises(FileNotFoundError, match="robot-2"):
        pki.run_keys(first, tmp_path, robots=3, pool=1)
    assert os.listdir(tmp_path) == ["keys"]


def test_in_secure_mode_the_sim_grants_the_wanted_id_even_if_an_impostor_asked_first():
    """A join does not say who sent it; in secure mode only the certificate holder can act as
    a robot, so the id it wants is granted even if taken (plain mode: the lowest free one)."""
    from swarmrt.runtime.roles.robot_ids import RobotIds

    def ids(secure: bool) -> RobotIds:
        ids = RobotIds(4, secure)
        assert ids.join("impostor", 2) == 2
        return ids

    assert ids(secure=True).grant(2) == 2
    assert ids(secure=False).grant(2) == 0
    assert ids(secure=True).grant(-1) == 0
    assert ids(secure=True).grant(9) == 0


def _router(*args: str, env: dict | None = None) -> subprocess.CompletedProcess[str]:
    import sys

    clean = {k: v for k, v in os.environ.items() if k not in (TLS_ENV, "SWARMRT_CONFIG")}
    return subprocess.run([sys.executable, "-m", "swarmrt.runtime.cli", "router", *args],
                          capture_output=True, text=True, timeout=120, check=False,
                          env={**clean, **(env or {})})


def test_the_router_prints_its_access_control_and_says_what_it_lacks(issued):
    import json

    printed = _router("--print-acl", "--robots", "2", "--pool", "1", "--run-id", "x")
    assert printed.returncode == 0, printed.stderr
    assert json.loads(printed.stdout) == access_control("x", roster(2, 1))
    no_cert = _router("--listen", "tls/127.0.0.1:9", "--robots", "1", "--pool", "1")
    assert no_cert.returncode == 1 and "needs its certificate: --tls DIR" in no_cert.stderr
    no_roster = _router("--listen", "tls/127.0.0.1:9", "--tls", str(issued / "router"))
    assert no_roster.returncode == 1 and "needs the run's roles" in no_roster.stderr

    from swarmrt.runtime.roles.router import router_security

    # plain: nothing to load (the router warns once it listens: test_secure_run's plain run)
    assert router_security("tcp/127.0.0.1:9", "x", None, None, None) == (None, None)
