"""Bad input to the keys directory, ``swarmrt keys`` and ``swarmrt compose``: one line naming
the file and what to do, found before anything is run, removed or written.

- ``swarmrt up --keys DIR`` loads every role's certificate and key before the run: a cert.pem
  cut short, expired or not yet valid, signed by another CA or issued to another role, a
  key.pem of another certificate, cut short or open to others, a router certificate not for
  the address ``up`` dials, a CA key open to others: each refused, naming the file (each used
  to cost a run of minutes whose last line blamed the sim);
- ``swarmrt keys --keep`` re-issues exactly those identities (it used to say "every
  certificate ... is there"), and refuses an expired CA and a CA key open to others;
- a path an issue writes that is in the way fails the issue before the old CA is removed;
- ``swarmrt compose`` names a template that is not UTF-8, and ``--robots`` / ``--pool`` that
  contradict ``--config`` are refused (the run takes the config's).
"""

from __future__ import annotations

import datetime as dt
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from swarmrt.runtime.bus.security import TlsFiles
from swarmrt.runtime.cli import main
from swarmrt.runtime.ops import keys as pki

ROOT = Path(__file__).resolve().parents[1]
ROBOTS, POOL = 2, 1


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pristine") / "keys"
    pki.issue(out, ROBOTS, POOL)
    return out


@pytest.fixture
def keys(pristine, tmp_path) -> Path:
    """A fresh copy of a whole keys directory (modes kept), for one test to damage."""
    return Path(shutil.copytree(pristine, tmp_path / "keys"))


def _snapshot(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file()}


def _signed(out: Path, where: str, common_name: str, before: dt.datetime,
            after: dt.datetime) -> None:
    """Replace ``out/where``'s certificate and key with ones the directory's CA signed for
    ``common_name``, valid from ``before`` to ``after``: only the dates can be wrong."""
    ca_cert = x509.load_pem_x509_certificate((out / "ca" / "ca.pem").read_bytes())
    ca_key = serialization.load_pem_private_key((out / "ca" / "ca.key").read_bytes(), None)
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(before).not_valid_after(after).sign(ca_key, hashes.SHA256()))
    (out / where / "cert.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    (out / where / "key.pem").write_bytes(key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()))


NOW = dt.datetime.now(dt.UTC)


def _cut(path: Path, size: int) -> None:
    path.write_bytes(path.read_bytes()[:size])


def _swap_in_other_ca(out: Path) -> None:
    other = out.parent / "other"
    pki.issue(other, ROBOTS, POOL)
    for name in ("ca.pem", "cert.pem", "key.pem"):
        (out / "robot-1" / name).write_bytes((other / "robot-1" / name).read_bytes())


# (what is damaged, how, the identity --keep re-issues, what the one line says)
DAMAGES: list[tuple[str, Callable[[Path], None], str, str]] = [
    ("cert cut short", lambda k: _cut(k / "robot-1" / "cert.pem", 200), "robot-1",
     r"robot-1/cert\.pem: not a PEM certificate"),
    ("cert expired", lambda k: _signed(k, "robot-0", "robot/0", NOW - dt.timedelta(days=30),
                                       NOW - dt.timedelta(days=1)), "robot-0",
     r"robot-0/cert\.pem: expired on \d{4}-\d\d-\d\d"),
    ("cert not valid yet", lambda k: _signed(k, "sim", "sim", NOW + dt.timedelta(days=2),
                                             NOW + dt.timedelta(days=30)), "sim",
     r"sim/cert\.pem: not valid before \d{4}-\d\d-\d\d"),
    ("key of another role", lambda k: shutil.copy(k / "robot-1" / "key.pem",
                                                  k / "robot-0" / "key.pem"), "robot-0",
     r"robot-0/key\.pem: not the key of \S+robot-0/cert\.pem"),
    ("key cut short", lambda k: _cut(k / "swarm-agent-0" / "key.pem", 60), "swarm-agent-0",
     r"swarm-agent-0/key\.pem: not an unencrypted PEM private key"),
    ("key open to others", lambda k: os.chmod(k / "operator" / "key.pem", 0o666), "operator",
     r"operator/key\.pem: mode 0666, open to group or others"),
    ("another role's directory", lambda k: [shutil.copy(p, k / "robot-0" / p.name)
                                           for p in (k / "robot-1").iterdir()], "robot-0",
     r"robot-0/cert\.pem: issued to 'robot/1', not to 'robot/0'"),
    ("another CA's", _swap_in_other_ca, "robot-1",
     r"robot-1/(ca|cert)\.pem: not .*CA"),
]


@pytest.mark.parametrize("damage,reissued,says", [d[1:] for d in DAMAGES],
                         ids=[d[0] for d in DAMAGES])
def test_up_refuses_a_damaged_identity_and_keep_reissues_it(keys, damage, reissued, says):
    damage(keys)
    with pytest.raises(ValueError, match=says) as refused:
        pki.run_keys(keys, keys.parent / "run", ROBOTS, POOL)
    assert "re-issue with `swarmrt keys --out" in str(refused.value)
    assert "\n" not in str(refused.value)
    kept = {k: v for k, v in _snapshot(keys).items() if not k.startswith(reissued)}
    assert pki.issue(keys, ROBOTS, POOL, keep=True) == [reissued]
    assert {k: v for k, v in _snapshot(keys).items() if not k.startswith(reissued)} == kept
    pki.check(keys, ROBOTS, POOL)  # and now it holds


def test_the_keys_command_reissues_what_no_longer_holds(keys, capsys):
    shutil.copy(keys / "robot-1" / "key.pem", keys / "robot-0" / "key.pem")
    assert main(["keys", "--out", str(keys), "--robots", str(ROBOTS), "--pool", str(POOL),
                 "--keep"]) == 0
    out = capsys.readouterr().out
    assert "every certificate" not in out and "1 certificates (robot-0)" in out


@pytest.mark.parametrize("mode", [0o644, 0o666])
def test_a_ca_key_open_to_others_is_refused_by_up_and_keep(keys, mode):
    os.chmod(keys / "ca" / "ca.key", mode)
    before = _snapshot(keys)
    says = rf"ca/ca\.key: mode {mode:04o}, open to group or others .*: chmod 600"
    with pytest.raises(ValueError, match=says):
        pki.check(keys, ROBOTS, POOL)
    with pytest.raises(ValueError, match=says):
        pki.issue(keys, ROBOTS, POOL, keep=True)
    assert _snapshot(keys) == before


def test_an_expired_ca_is_refused_by_up_and_keep(keys):
    ca_key = serialization.load_pem_private_key((keys / "ca" / "ca.key").read_bytes(), None)
    old = x509.load_pem_x509_certificate((keys / "ca" / "ca.pem").read_bytes())
    expired = (x509.CertificateBuilder().subject_name(old.subject).issuer_name(old.subject)
               .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(NOW - dt.timedelta(days=9))
               .not_valid_after(NOW - dt.timedelta(days=1)).sign(ca_key, hashes.SHA256()))
    (keys / "ca" / "ca.pem").write_bytes(expired.public_bytes(serialization.Encoding.PEM))
    with pytest.raises(ValueError, match=r"ca/ca\.pem: expired on .*--force"):
        pki.check(keys, ROBOTS, POOL)
    with pytest.raises(ValueError, match=r"ca/ca\.pem: expired on .*--keep cannot issue"):
        pki.issue(keys, ROBOTS, POOL, keep=True)


def test_a_damaged_ca_key_under_keep_is_a_clear_error_only_when_a_signature_is_needed(keys):
    _cut(keys / "ca" / "ca.key", 100)
    assert pki.issue(keys, ROBOTS, POOL, keep=True) == []  # nothing to sign: not read
    _cut(keys / "robot-0" / "cert.pem", 100)
    with pytest.raises(ValueError, match=r"must sign robot-0 .*ca/ca\.key is unreadable"):
        pki.issue(keys, ROBOTS, POOL, keep=True)


def test_up_refuses_a_router_certificate_not_for_the_address_it_dials(tmp_path):
    keys = tmp_path / "keys"
    pki.issue(keys, ROBOTS, POOL, router_hosts=("router.lab",))
    with pytest.raises(ValueError, match=r"router/cert\.pem: for router\.lab, not 127\.0\.0\.1"):
        pki.check(keys, ROBOTS, POOL)


def test_up_says_a_keys_file_is_not_a_directory(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("")
    with pytest.raises(ValueError, match=r"keys directory \S+afile is not a directory"):
        pki.check(afile, ROBOTS, POOL)
    assert main(["up", "--keys", str(afile), "--steps", "5", "--out",
                 str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "is not a directory" in err and "does not exist" not in err


# -- a path in the way --------------------------------------------------------------------------


def test_force_over_a_file_in_the_way_fails_before_removing_or_writing(keys, capsys):
    shutil.rmtree(keys / "robot-1")
    (keys / "robot-1").write_text("not a directory")
    before = _snapshot(keys)
    assert main(["keys", "--out", str(keys), "--robots", str(ROBOTS), "--pool", str(POOL),
                 "--force"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{keys / 'robot-1'} is not a directory" in err, err
    assert _snapshot(keys) == before  # the old CA and certificates, and roster.json, stay


def test_a_directory_where_a_file_goes_and_an_out_that_is_a_file(keys, tmp_path):
    (keys / "robot-0" / "key.pem").unlink()
    (keys / "robot-0" / "key.pem").mkdir()
    before = _snapshot(keys)
    with pytest.raises(ValueError, match=r"robot-0/key\.pem is a directory"):
        pki.issue(keys, ROBOTS, POOL, keep=True)
    assert _snapshot(keys) == before
    afile = tmp_path / "afile"
    afile.write_text("")
    for out in (afile, afile / "keys"):
        with pytest.raises(ValueError, match=r"afile is not a directory"):
            pki.issue(out, ROBOTS, POOL)


# -- the operator's certificate ---------------------------------------------------------------


def test_a_process_certificate_directory_is_checked_file_by_file(keys):
    operator = keys / "operator"
    TlsFiles.from_dir(operator).check()
    _cut(operator / "cert.pem", 150)
    with pytest.raises(ValueError, match=r"operator/cert\.pem: not a PEM certificate"):
        TlsFiles.from_dir(operator).check()
    shutil.copy(keys / "sim" / "cert.pem", operator / "cert.pem")
    with pytest.raises(ValueError, match=r"operator/key\.pem: not the key of"):
        TlsFiles.from_dir(operator).check()


# -- swarmrt compose ---------------------------------------------------------------------------


def test_compose_names_a_template_that_is_not_utf8(tmp_path, capsys):
    template = tmp_path / "bin.yml"
    template.write_bytes(b"services:\n\xff\xfe\n")
    assert main(["compose", "--robots", "3", "--pool", "2", "--template", str(template)]) == 2
    err = capsys.readouterr().err
    assert err == (f"swarmrt compose: error: the template {template} is not UTF-8 text (byte "
                   "0xff at offset 10): give a docker-compose.yml\n"), err


@pytest.mark.parametrize("command", ["compose", "keys"])
def test_robots_or_pool_that_contradict_the_config_are_refused(tmp_path, capsys, command):
    cfg = tmp_path / "cfg5.toml"
    cfg.write_text("[run]\nrobots = 5\n\n[system]\nswarm_agents = 2\n")
    base = [command, "--config", str(cfg)]
    base += (["--template", str(ROOT / "docker-compose.yml")] if command == "compose"
             else ["--out", str(tmp_path / "k")])
    for extra, says in ((["--robots", "3"], "--robots 3 contradicts [run] robots = 5 of"),
                        (["--pool", "2"], "--pool 2 contradicts [system] swarm_agents = 2 of")):
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err
        assert says in err and err.count("\n") == 1, err
    assert not (tmp_path / "k").exists()
    assert main([*base, "--robots", "5", "--pool", "3"]) == 0  # agreeing: fine
