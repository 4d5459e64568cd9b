"""``swarmrt keys``: a CA and one certificate per role of a run, for the secure bus
(:mod:`swarmrt.runtime.bus.security`; docs/protocol.md, "Secure mode").

The layout of the keys directory::

    ca/ca.pem, ca/ca.key    the CA: its key signs every certificate (keep it off the robots)
    router/                 the router's certificate, valid for the hosts clients dial
    sim/  system/  telemetry/  operator/  swarm-agent-<k>/  robot-<i>/
    roster.json             robots, pool and router hosts the directory was issued for
    .gitignore              "*": nothing here is ever committed

Each role directory holds ``ca.pem`` (the CA's certificate), ``cert.pem`` (common name: the
role's name, e.g. ``robot/3``) and ``key.pem`` (mode 0600): everything that one process needs
and nothing of anyone else's, so a container mounts its own directory and no other.

Keys are ECDSA P-256 (rustls, Zenoh's TLS, takes it; generating one takes ~1 ms). Role
certificates are for client authentication only, the router's for server authentication only,
so neither can stand in for the other. A directory that already holds keys is refused unless
``force`` (replace everything: a new CA) or ``keep``: the existing CA issues the identities that
are missing (e.g. after adding robots) and re-issues those that no longer hold
(:func:`identity_problem`: damaged, expired, not signed by it, issued to another role, a key
not the certificate's or open to others; the router's when ``router_hosts`` changes; without
``router_hosts`` the directory's stay). ``keep`` never puts a new CA under certificates it
keeps: when a signature is needed and ``ca/ca.key`` is gone (or ``ca/ca.pem``), it refuses
and says to restore it or use ``force``; it refuses an expired CA, and a ``ca/ca.key`` open to
others, too. Every path an issue writes is checked before anything is removed or written.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import shutil
import stat
from pathlib import Path

from swarmrt.runtime.bus.security import (
    CA_FILE,
    CERT_FILE,
    KEY_FILE,
    ROUTER,
    Identity,
    TlsFiles,
    check_valid_now,
    identity,
    load_certificate,
    roster,
)

DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1", "router-body", "router-radio")
"""Names the router's certificate is valid for: this machine, and the compose routers."""
UP_ROUTER_HOST = "127.0.0.1"
"""The address ``swarmrt up`` dials its router at: a ``--keys`` router certificate's host."""
DEFAULT_DAYS = 365
MAX_DAYS = 100 * 366
"""The longest validity ``--days`` may ask for (a date far past it is beyond X.509's 9999)."""
CA_DIR = "ca"
CA_KEY = "ca.key"
ROSTER = "roster.json"


class KeysExist(ValueError):
    """The keys directory already holds keys, and neither force nor keep was asked for."""


def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write ``data`` to ``path`` created with ``mode`` (a key is never readable by others,
    not even for a moment)."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


class Authority:
    """The run's CA: a self-signed certificate and its key."""

    def __init__(self, cert, key) -> None:
        self.cert, self.key = cert, key

    @classmethod
    def create(cls, days: int) -> Authority:
        """A new CA valid for ``days``."""
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes
        from cryptography.x509.oid import NameOID

        key = _new_key()
        name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "swarmrt"),
                          x509.NameAttribute(NameOID.COMMON_NAME, "swarmrt run CA")])
        now = dt.datetime.now(dt.UTC)
        cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - dt.timedelta(minutes=5))
                .not_valid_after(now + dt.timedelta(days=days))
                .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                .add_extension(_key_usage(cert_sign=True), critical=True)
                .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                               critical=False)
                .sign(key, hashes.SHA256()))
        return cls(cert, key)

    def save(self, ca_dir: Path) -> None:
        """Write the CA's certificate and key into ``ca_dir``."""
        ca_dir.mkdir(mode=0o700, exist_ok=True)
        _write(ca_dir / CA_FILE, _pem_cert(self.cert), 0o644)
        _write(ca_dir / CA_KEY, _pem_key(self.key), 0o600)

    def issue(self, common_name: str, days: int, hosts: tuple[str, ...] = ()):
        """A (certificate, key) for ``common_name``: a server certificate for ``hosts`` when
        given (the router), else a client certificate (a role)."""
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

        key = _new_key()
        now = dt.datetime.now(dt.UTC)
        usage = ExtendedKeyUsageOID.SERVER_AUTH if hosts else ExtendedKeyUsageOID.CLIENT_AUTH
        builder = (x509.CertificateBuilder()
                   .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME,
                                                               common_name)]))
                   .issuer_name(self.cert.subject).public_key(key.public_key())
                   .serial_number(x509.random_serial_number())
                   .not_valid_before(now - dt.timedelta(minutes=5))
                   .not_valid_after(min(now + dt.timedelta(days=days),
                                        self.cert.not_valid_after_utc))
                   .add_extension(x509.BasicConstraints(ca=False, path_length=None),
                                  critical=True)
                   .add_extension(_key_usage(cert_sign=False), critical=True)
                   .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
                   .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                       self.key.public_key()), critical=False))
        if hosts:
            builder = builder.add_extension(
                x509.SubjectAlternativeName([_general_name(h) for h in hosts]), critical=False)
        return builder.sign(self.key, hashes.SHA256()), key


def _key_usage(cert_sign: bool):
    from cryptography import x509

    return x509.KeyUsage(digital_signature=True, content_commitment=False,
                         key_encipherment=False, data_encipherment=False, key_agreement=False,
                         key_cert_sign=cert_sign, crl_sign=cert_sign, encipher_only=False,
                         decipher_only=False)


def _general_name(host: str):
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


# -- the keys directory -------------------------------------------------------------------------


def _issued_dirs(out: Path) -> list[Path]:
    """The directories of ``out`` an issue writes: ``ca/`` and one per identity (``router``,
    ``robot-3``, ...), each holding nothing but the files an issue puts there. Anything else
    (another tool's ``certs/`` with a cert.pem) is not ours: never held, never removed."""
    if not out.is_dir():
        return []
    ours = []
    for where in sorted(p for p in out.iterdir() if p.is_dir() and not p.is_symlink()):
        if where.name == CA_DIR:
            files = {CA_FILE, CA_KEY}
        elif where.name == ROUTER or _is_identity_dir(where.name):
            files = {CA_FILE, CERT_FILE, KEY_FILE}
        else:
            continue
        names = {p.name for p in where.iterdir()}
        if names and names <= files and all((where / n).is_file() for n in names):
            ours.append(where)
    return ours


def _is_identity_dir(name: str) -> bool:
    """Whether ``name`` is the directory of a role's certificate (``sim``, ``robot-3``)."""
    head, _, number = name.rpartition("-")
    try:
        return identity(f"{head}/{number}" if head in ("robot", "swarm-agent") else name
                        ).dirname == name
    except ValueError:
        return False


def _held(out: Path) -> list[str]:
    """The keys ``out`` already holds (relative paths)."""
    found = [p for where in _issued_dirs(out) for p in (where / KEY_FILE, where / CA_KEY)
             if p.is_file()]
    return sorted(str(p.relative_to(out)) for p in found)


def _save_identity(out: Path, dirname: str, ca: Authority, cert, key) -> None:
    where = out / dirname
    where.mkdir(mode=0o700, exist_ok=True)
    _write(where / CA_FILE, _pem_cert(ca.cert), 0o644)
    _write(where / CERT_FILE, _pem_cert(cert), 0o644)
    _write(where / KEY_FILE, _pem_key(key), 0o600)


def _check_hosts(hosts: tuple[str, ...]) -> tuple[str, ...]:
    if not hosts:
        raise ValueError("the router's certificate needs at least one host name or address")
    for host in hosts:
        if not host or "/" in host or " " in host:
            raise ValueError(f"router host {host!r}: give a DNS name or an IP address")
    return tuple(dict.fromkeys(hosts))


def issue(out: Path, robots: int, pool: int, router_hosts: tuple[str, ...] | None = None,
          days: int = DEFAULT_DAYS, force: bool = False, keep: bool = False) -> list[str]:
    """Write a CA and a certificate per role of a run of ``robots`` robots and a pool of
    ``pool`` swarm agents into ``out``; returns the directories written.

    ``router_hosts``: the names and addresses the router's certificate is for; None: the
    hosts ``out`` was issued for under ``keep``, else :data:`DEFAULT_ROUTER_HOSTS`.

    Refused (:class:`KeysExist`) when ``out`` holds keys already, unless ``force`` (a new CA,
    everything replaced) or ``keep``: the existing CA issues what is missing, and re-issues
    what no longer holds (:func:`identity_problem`; the router's when its hosts change);
    refused (ValueError) when that needs the CA's key and ``ca/ca.key`` is gone, when the CA
    has expired or its key is open to others, or when certificates are there without the CA
    that signed them (never a new CA under them). Refused (ValueError), before anything is
    removed or written, when a path it writes is in the way (a file where a directory goes).
    """
    if force and keep:
        raise ValueError("--force replaces every key, --keep keeps them: pass one")
    if not 1 <= days <= MAX_DAYS:
        raise ValueError(f"--days {days}: certificates are valid from 1 to {MAX_DAYS} days")
    out = Path(out)
    if router_hosts is None:
        router_hosts = (keep and issued_hosts(out)) or DEFAULT_ROUTER_HOSTS
    hosts = _check_hosts(tuple(router_hosts))
    identities = roster(robots, pool)
    wanted: list[tuple[str, str, tuple[str, ...]]] = [(ROUTER, ROUTER, hosts)]
    wanted += [(who.dirname, who.name, ()) for who in identities]
    _refuse_what_is_in_the_way(out, [d for d, _, _ in wanted])
    held = _held(out)
    if held and not (force or keep):
        raise KeysExist(f"{out} already holds keys ({', '.join(held[:4])}"
                        f"{', ...' if len(held) > 4 else ''}): pass --force to replace them "
                        "all (a new CA), or --keep to add only what is missing")
    ca = _kept_authority(out, wanted) if keep else None
    out.mkdir(parents=True, exist_ok=True)
    ignore = out / ".gitignore"
    if not ignore.exists():  # never one of the directory's own (`--out .` in a repository)
        ignore.write_text("*\n")
    if force:
        _remove_issued(out)
    if ca is None:
        ca = Authority.create(days)
        ca.save(out / CA_DIR)
    written = []
    for dirname, common_name, server_hosts in wanted:
        if keep and _reissue_reason(out / dirname, common_name, ca.cert, server_hosts) is None:
            continue
        cert, key = ca.issue(common_name, days, server_hosts)
        _save_identity(out, dirname, ca, cert, key)
        written.append(dirname)
    _write(out / ROSTER, (json.dumps({"robots": robots, "pool": pool,
                                      "router_hosts": list(hosts)}, indent=2) + "\n").encode(),
           0o644)
    return written


def issued_hosts(out: Path) -> tuple[str, ...] | None:
    """The router hosts ``out`` was issued for (its roster, else its router certificate)."""
    try:
        hosts = json.loads((Path(out) / ROSTER).read_text())["router_hosts"]
        if isinstance(hosts, list) and hosts and all(isinstance(h, str) for h in hosts):
            return tuple(hosts)
    except (OSError, ValueError, KeyError, TypeError):
        pass
    cert = _load_cert(Path(out) / ROUTER / CERT_FILE)
    names = _server_names(cert) if cert is not None else None
    return tuple(str(n.value) for n in names) if names else None


def _load_cert(path: Path):
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError):
        return None


def _server_names(cert) -> list | None:
    from cryptography import x509

    try:
        return list(cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value)
    except x509.ExtensionNotFound:
        return None


def _kept_authority(out: Path, wanted: list[tuple[str, str, tuple[str, ...]]]) \
        -> Authority | None:
    """The CA ``keep`` issues with: the directory's (its key only when something must be
    signed), or None for a new one when the directory holds no certificate yet. Raises
    ValueError, with what to do, when the certificates kept would not match the CA."""
    from cryptography.hazmat.primitives import serialization

    ca_dir = out / CA_DIR
    cert = _load_cert(ca_dir / CA_FILE)
    issued = sorted(str(p.parent.relative_to(out)) for p in out.glob(f"*/{CERT_FILE}")) \
        if out.is_dir() else []
    if cert is None:
        if not issued:
            return None
        raise ValueError(
            f"{out}: --keep cannot keep {', '.join(issued[:4])}{', ...' if len(issued) > 4 else ''}"
            f" without the CA that signed them, and {ca_dir / CA_FILE} is missing or unreadable:"
            f" restore {ca_dir}/, or pass --force instead of --keep to replace every key (a new"
            " CA; every role then needs its new directory)")
    _check_authority(out, ca_dir / CA_FILE, "--keep cannot issue under it: pass --force "
                     "instead of --keep to replace every key (a new CA; every role then needs "
                     "its new directory)")
    stale = [d for d, common_name, server_hosts in wanted
             if _reissue_reason(out / d, common_name, cert, server_hosts) is not None]
    if not stale:
        return Authority(cert, None)  # nothing to sign: its key is not needed (may be elsewhere)
    what = f"{', '.join(stale[:4])}{', ...' if len(stale) > 4 else ''}"
    try:
        key = serialization.load_pem_private_key((ca_dir / CA_KEY).read_bytes(), None)
    except (OSError, ValueError, TypeError) as err:
        why = "is missing" if isinstance(err, FileNotFoundError) else f"is unreadable ({err})"
        raise ValueError(
            f"{out}: --keep must sign {what} with the CA of the certificates kept, and its key "
            f"{ca_dir / CA_KEY} {why}: restore it, or pass --force instead of --keep to replace "
            "every key (a new CA; every role then needs its new directory)") from None
    if key.public_key().public_numbers() != cert.public_key().public_numbers():
        raise ValueError(
            f"{out}: {ca_dir / CA_KEY} is not the key of {ca_dir / CA_FILE}: restore the CA's "
            "own key, or pass --force instead of --keep to replace every key (a new CA)")
    return Authority(cert, key)


def _check_authority(out: Path, ca_path: Path, remedy: str) -> None:
    """Raise ValueError unless the CA certificate ``ca_path`` is PEM and valid now (else
    saying ``remedy``), and ``out``'s CA key, where it is here, is its owner's only (a CA
    key others could read may have leaked: whoever holds it can issue any certificate)."""
    try:
        check_valid_now(load_certificate(ca_path), ca_path)
    except ValueError as err:
        raise ValueError(f"{err}: {remedy}") from None
    ca_key = out / CA_DIR / CA_KEY
    problem = _key_mode_problem(ca_key) if ca_key.is_file() else None
    if problem is not None:
        raise ValueError(f"{problem}: chmod 600 {ca_key}, or, if anyone else may have read "
                         f"it, replace every key with `swarmrt keys --out {out} ... --force`")


def identity_problem(where: Path, common_name: str, ca_cert) -> str | None:
    """What keeps ``where`` from holding the identity ``common_name`` issued by the CA
    ``ca_cert``, in one line naming the file, or None: its three files there, both
    certificates PEM and valid now, ``ca.pem`` that CA's and the certificate signed by it
    and issued to ``common_name``, the key the certificate's own and its owner's only (mode
    0600). What ``swarmrt up --keys`` checks before a run and ``--keep`` re-issues."""
    try:
        files = TlsFiles.from_dir(where)
        files.check()
        issued = files.common_name()
    except (OSError, ValueError) as err:  # FileNotFoundError: a file is missing
        return str(err)
    if load_certificate(files.ca) != ca_cert:
        return f"{files.ca}: not the certificate of this keys directory's CA"
    if issued != common_name:
        return f"{files.cert}: issued to {issued!r}, not to {common_name!r}"
    return _key_mode_problem(files.key)


def _key_mode_problem(path: Path) -> str | None:
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        return f"{path}: mode {mode:04o}, open to group or others (a key is 0600)"
    return None


def _reissue_reason(where: Path, common_name: str, ca_cert, hosts: tuple[str, ...]) \
        -> str | None:
    """Why ``--keep`` must re-issue the identity in ``where`` (:func:`identity_problem`; the
    router's: not for exactly ``hosts``), or None when it holds."""
    problem = identity_problem(where, common_name, ca_cert)
    if problem is not None or not hosts:
        return problem
    names = _server_names(load_certificate(where / CERT_FILE)) or []
    if set(names) != {_general_name(h) for h in hosts}:
        return f"{where / CERT_FILE}: for other hosts than {', '.join(hosts)}"
    return None


def _refuse_what_is_in_the_way(out: Path, dirnames: list[str]) -> None:
    """Raise ValueError naming the first path an issue would make a directory of or write a
    file at that is something else, before anything is removed or written (a late failure
    would leave a new CA and no roster)."""
    first = next((p for p in (out, *out.parents) if p.exists() or p.is_symlink()), None)
    if first is not None and not first.is_dir():
        raise ValueError(f"{first} is not a directory: --out names the keys directory")
    dirs = [out / CA_DIR] + [out / d for d in dirnames]
    files = [out / ROSTER, out / CA_DIR / CA_FILE, out / CA_DIR / CA_KEY]
    files += [out / d / name for d in dirnames for name in (CA_FILE, CERT_FILE, KEY_FILE)]
    for where in dirs:
        if (where.exists() or where.is_symlink()) and not where.is_dir():
            raise ValueError(f"{where} is not a directory, and `swarmrt keys` writes "
                             "certificates in it: move it away, or choose another --out")
    for path in files:
        if path.is_dir():
            raise ValueError(f"{path} is a directory, where `swarmrt keys` writes a file: "
                             "move it away, or choose another --out")


def _complete(where: Path) -> bool:
    return all((where / name).is_file() for name in (CA_FILE, CERT_FILE, KEY_FILE))


def _remove_issued(out: Path) -> None:
    """Remove what an earlier issue wrote (the CA and every certificate directory), nothing
    else."""
    for where in _issued_dirs(out):
        shutil.rmtree(where)
    (out / ROSTER).unlink(missing_ok=True)


def check(out: Path, robots: int, pool: int) -> None:
    """Before a ``swarmrt up --keys`` run: raise FileNotFoundError unless ``out`` holds the
    certificate of every role of the run (and the router's), and ValueError, in one line
    naming the file, for one that would fail the run minutes later: not PEM, expired, not
    signed by the directory's CA, issued to another role, a key not its certificate's or
    open to others (:func:`identity_problem`), a router certificate not for
    :data:`UP_ROUTER_HOST`. Each says how to mend it."""
    out = Path(out)
    again = f"`swarmrt keys --out {out} --robots {robots} --pool {pool} --keep`"
    if out.exists() and not out.is_dir():
        raise ValueError(f"keys directory {out} is not a directory: name the directory "
                         f"`swarmrt keys --out` wrote")
    if not out.is_dir():
        raise FileNotFoundError(f"keys directory {out} does not exist: create it with "
                                f"`swarmrt keys --out {out} --robots {robots} --pool {pool}`")
    wanted = [(ROUTER, ROUTER)] + [(who.dirname, who.name) for who in roster(robots, pool)]
    missing = [d for d, _ in wanted if not _complete(out / d)]
    if missing:
        raise FileNotFoundError(
            f"{out} has no certificate for {', '.join(missing[:6])}"
            f"{', ...' if len(missing) > 6 else ''}: add them with {again}")
    ca_path = out / CA_DIR / CA_FILE
    if not ca_path.exists():  # ca/ kept elsewhere: the router trusts its own copy
        ca_path = out / ROUTER / CA_FILE
    _check_authority(out, ca_path, f"restore it, or replace every key (a new CA) with "
                     f"`swarmrt keys --out {out} --robots {robots} --pool {pool} --force`")
    ca_cert = load_certificate(ca_path)
    problems = [p for d, name in wanted if (p := identity_problem(out / d, name, ca_cert))]
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ValueError(f"{problems[0]}{more}: re-issue with {again}")
    _check_up_router_host(out, again)


def _check_up_router_host(out: Path, again: str) -> None:
    """ValueError unless the router's certificate is for the address ``swarmrt up`` dials
    (a client refuses a router whose certificate is for other names)."""
    cert_path = out / ROUTER / CERT_FILE
    names = _server_names(load_certificate(cert_path)) or []
    if _general_name(UP_ROUTER_HOST) not in names:
        found = ", ".join(str(n.value) for n in names) or "no host"
        raise ValueError(f"{cert_path}: for {found}, not {UP_ROUTER_HOST}, the address "
                         f"`swarmrt up` dials: re-issue it with {again} --router-host "
                         f"{UP_ROUTER_HOST} (and a --router-host for each host it keeps)")


def tls_of(out: Path, who: Identity | str) -> TlsFiles:
    """The TLS files of one identity (or of the router) in keys directory ``out``."""
    dirname = who if isinstance(who, str) else who.dirname
    return TlsFiles.from_dir(Path(out) / dirname)


def run_keys(given: Path | None, out_dir: Path, robots: int, pool: int) -> Path:
    """The keys of a ``swarmrt up --secure`` run: ``given`` (checked to cover the run), or a
    fresh CA and certificates for this run in ``out_dir/keys`` (replacing the last run's)."""
    if given is not None:
        check(given, robots, pool)
        return Path(given)
    keys = Path(out_dir) / "keys"
    issue(keys, robots, pool, router_hosts=("localhost", "127.0.0.1"), force=True)
    return keys
