"""The secure bus: who a process is (its TLS certificate) and what it may do on the router
(Zenoh's access control), both derived from :data:`swarmrt.runtime.bus.keys.ROUTES`.

In secure mode every link is TLS with mutual authentication: the router and every process hold
a certificate signed by the run's CA (``swarmrt keys`` issues them), and the router admits only
clients whose certificate that CA signed. The certificate's common name is the process's role
name (:class:`Identity`: ``sim``, ``robot/3``, ``swarm-agent/0``, ``system``, ``telemetry``,
``operator``), and the router's access control (:func:`access_control`), generated from ROUTES
and nothing else, lets each name

- *publish* (ingress ``put``) only the keys its role publishes, with its own id bound in them:
  ``robot/3`` may put ``body/3/cmd``, ``body/join``, ``radio/robot/3/report`` and
  ``ctl/stats/robot/3``, and nothing else (no ``ctl/done/robot/3``: a robot sends no
  ``done``, its ``cmd`` is what the sim waits for);
- *subscribe* (ingress ``declare_subscriber``, egress ``put``) only to what its role subscribes
  to, a robot only to keys addressed to itself (``body/3/obs``, not ``body/4/obs``);
- *hold* only its own liveliness token (``alive/robot/3``) and watch tokens where its role does;
- learn of the subscribers of the keys it publishes (egress ``declare_subscriber``): a Zenoh
  client does not send a declared publisher's messages unless the router told it someone
  subscribes (measured: without that rule nothing arrives).

Everything else is denied (``default_permission: deny``), queries and deletes included: no role
uses them. The operator (``swarmrt fault``, a person watching a run) may publish ``admin/*``
and subscribe to every key of its run.

Placeholders of a ROUTES pattern, bound per name: ``<robot>`` is the robot's own id in a
robot's keys (published or subscribed: a robot's keys are its own) and ``*`` in everyone
else's; ``<role>`` is the name itself where it publishes (``ctl/done/system``,
``alive/system-agent`` for the system agent's token) and ``**`` where it subscribes;
``<swarm>`` and ``<nonce>`` are ``*``; ``<topic>`` is each of the family's declared topics
(``Route.topics``, one key expression each) where it publishes, so the operator may put
``admin/fault`` and ``admin/net`` and not the sim's ``admin/ack/*`` or ``admin/status``, and
``**`` where it subscribes.

What Zenoh's access control cannot express, and stays with the receiver
(:mod:`swarmrt.runtime.bus.node`, :mod:`swarmrt.runtime.roles.checks`):

- the content of a message: a certificate may publish garbage or lies on its own keys; the
  codec and the content checks still validate every message, and stamps are checked as before;
- a rule per identity with a variable (``robot/<id>`` may put ``body/<id>/cmd`` for every id):
  there is no templating, so the list has a subject and a policy per robot and pool agent of
  the run; the router is given the run's roster (robots, pool) to generate it;
- which swarm a pool agent serves: that is the plan's decision, made at run time, so every pool
  agent may publish on ``radio/swarm/*/...``;
- who sent a message, to its subscribers: Zenoh does not tell a subscriber which certificate a
  sample came from, so receivers still check that ids agree with their key;
- the ``want`` field of a join: any robot may ask for any id on ``body/join``; in secure mode
  the sim grants the wanted id even when an impostor asked for it first (the impostor cannot
  use it: it cannot put that robot's keys or hold its token).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarmrt.runtime.bus.keys import ROUTES, Keys, key_matches

TLS_ENV = "SWARMRT_TLS"
"""Environment variable: the directory of this process's certificate (``ca.pem``,
``cert.pem``, ``key.pem``), used whenever it connects to a ``tls/...`` endpoint."""
CA_FILE, CERT_FILE, KEY_FILE = "ca.pem", "cert.pem", "key.pem"
ROUTER = "router"
"""The router's certificate (its common name and directory); not a subject of the ACL."""
OBSERVER = "operator"
"""The role that may subscribe to every key of its run (it publishes only what ROUTES says)."""

_NAMED = {"sim": ("sim", "sim"), "system": ("system-agent", "system-agent"),
          "telemetry": ("telemetry", "telemetry"), "operator": ("operator", None)}
_NAME_RE = re.compile(r"^(robot|swarm-agent)/(0|[1-9][0-9]{0,8})$")


# -- identities --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Identity:
    """One role of a run as its certificate names it.

    ``kind`` is a :data:`~swarmrt.runtime.bus.keys.ROLES` entry (``system-agent``), ``name``
    the role name of ``ctl/done/<role>`` and the node (``system``), ``token`` the name of its
    liveliness token (``alive/system-agent``; None for the operator), ``number`` the robot id
    or pool index.
    """

    kind: str
    name: str
    token: str | None
    number: int | None = None

    @property
    def dirname(self) -> str:
        """The directory of its certificate under a keys directory (``robot-3``)."""
        return self.name.replace("/", "-")


def identity(name: str) -> Identity:
    """The identity of a certificate's common name; ValueError for anything else."""
    if name in _NAMED:
        kind, token = _NAMED[name]
        return Identity(kind, name, token)
    m = _NAME_RE.match(name) if isinstance(name, str) else None
    if m is None:
        raise ValueError(f"{name!r} is not a swarmrt role: use sim, system, telemetry, "
                         "operator, robot/<id> or swarm-agent/<k>")
    return Identity(m.group(1), name, name, int(m.group(2)))


def roster(robots: int, pool: int) -> list[Identity]:
    """Every identity of a run of ``robots`` robots and ``pool`` pool swarm agents."""
    if robots < 1 or pool < 1:
        raise ValueError(f"a run needs at least one robot and one pool agent "
                         f"(got {robots} robots, pool {pool})")
    return ([identity("sim"), identity("system"), identity("telemetry"), identity("operator")]
            + [identity(f"swarm-agent/{k}") for k in range(pool)]
            + [identity(f"robot/{i}") for i in range(robots)])


# -- key expressions of one identity, from ROUTES ----------------------------------------------


def _bind(pattern: str, who: Identity, publishing: bool, family: str) -> list[str]:
    """The key expressions of one ROUTES pattern for ``who``: one per declared topic
    (``Route.topics``) where it publishes a ``<topic>`` family, else one."""
    topics = ROUTES[family].topics if publishing else ()
    shapes = [pattern.replace("<topic>", t) for t in topics] if topics else [pattern]
    exprs = []
    for shape in shapes:
        out = []
        for chunk in shape.split("/"):
            if chunk == "<robot>":
                chunk = str(who.number) if who.kind == "robot" else "*"
            elif chunk == "<role>":
                own = who.token if family == "alive" else who.name
                chunk = own if publishing and own else "**"
            elif chunk == "<topic>":
                chunk = "**"
            elif chunk.startswith("<"):
                chunk = "*"
            out.append(chunk)
        exprs.append("/".join(out))
    return exprs


def _wild(pattern: str) -> str:
    return "/".join("**" if c in ("<role>", "<topic>") else "*" if c.startswith("<") else c
                    for c in pattern.split("/"))


def publications(who: Identity, run_id: str) -> list[str]:
    """The key expressions ``who`` may put on (liveliness tokens not included)."""
    prefix = Keys(run_id).prefix
    return [f"{prefix}/{e}" for r in ROUTES.values()
            if r.message is not None and who.kind in r.publishers
            for e in _bind(r.pattern, who, True, r.family)]


def subscriptions(who: Identity, run_id: str) -> list[str]:
    """The key expressions ``who`` may subscribe to (liveliness not included)."""
    prefix = Keys(run_id).prefix
    if who.kind == OBSERVER:
        return [f"{prefix}/**"]
    return [f"{prefix}/{e}" for r in ROUTES.values()
            if r.message is not None and who.kind in r.subscribers
            for e in _bind(r.pattern, who, False, r.family)]


def tokens(who: Identity, run_id: str) -> list[str]:
    """The liveliness tokens ``who`` may declare (its own, where its role holds one)."""
    alive = ROUTES["alive"]
    if who.token is None or who.kind not in alive.publishers:
        return []
    return [f"{Keys(run_id).prefix}/{e}" for e in _bind(alive.pattern, who, True, "alive")]


def watches(who: Identity, run_id: str) -> list[str]:
    """The liveliness key expressions ``who`` may watch."""
    alive = ROUTES["alive"]
    if who.kind != OBSERVER and who.kind not in alive.subscribers:
        return []
    return [f"{Keys(run_id).prefix}/{e}" for e in _bind(alive.pattern, who, False, "alive")]


def may_publish(who: Identity, run_id: str, key: str) -> bool:
    """Whether the access control lets ``who`` put on the concrete ``key``."""
    return any(key_matches(expr, key) for expr in publications(who, run_id))


def may_receive(who: Identity, run_id: str, key: str) -> bool:
    """Whether the access control lets the router deliver a put on ``key`` to ``who``."""
    return any(key_matches(expr, key) for expr in subscriptions(who, run_id))


# -- the router's access control ------------------------------------------------------------


def _rule(rule_id: str, messages: list[str], flow: str, exprs: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "messages": messages, "flows": [flow],
            "key_exprs": sorted(set(exprs))}


def rules_of(who: Identity, run_id: str) -> list[dict[str, Any]]:
    """The allow rules of one identity (rules with no key expression are left out)."""
    prefix = Keys(run_id).prefix
    published = [f"{prefix}/{_wild(r.pattern)}" for r in ROUTES.values()
                 if r.message is not None and who.kind in r.publishers]
    candidates = [
        _rule(f"{who.name} publishes", ["put"], "ingress", publications(who, run_id)),
        _rule(f"{who.name} learns its subscribers", ["declare_subscriber"], "egress", published),
        _rule(f"{who.name} subscribes", ["declare_subscriber"], "ingress",
              subscriptions(who, run_id)),
        _rule(f"{who.name} receives", ["put"], "egress", subscriptions(who, run_id)),
        _rule(f"{who.name} holds its token", ["liveliness_token"], "ingress",
              tokens(who, run_id)),
        _rule(f"{who.name} watches tokens",
              ["declare_liveliness_subscriber", "liveliness_query"], "ingress",
              watches(who, run_id)),
        _rule(f"{who.name} hears tokens", ["liveliness_token"], "egress", watches(who, run_id)),
    ]
    return [r for r in candidates if r["key_exprs"]]


def access_control(run_id: str, identities: list[Identity]) -> dict[str, Any]:
    """Zenoh's ``access_control`` section for the router of run ``run_id``: one subject per
    certificate common name, its rules from ROUTES, everything else denied."""
    Keys(run_id)  # a bad run id fails here, with its reason
    rules, subjects, policies = [], [], []
    for who in identities:
        mine = rules_of(who, run_id)
        rules += mine
        subjects.append({"id": who.name, "cert_common_names": [who.name]})
        policies.append({"id": who.name, "subjects": [who.name],
                         "rules": [r["id"] for r in mine]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


# -- TLS files of one process ------------------------------------------------------------------


@dataclass(frozen=True)
class TlsFiles:
    """A process's TLS material: the CA that signs the run's certificates, its own
    certificate and its private key (PEM)."""

    ca: Path
    cert: Path
    key: Path

    @classmethod
    def from_dir(cls, path: str | Path) -> TlsFiles:
        """The files of a certificate directory as ``swarmrt keys`` writes them."""
        path = Path(path)
        files = cls(path / CA_FILE, path / CERT_FILE, path / KEY_FILE)
        missing = [p.name for p in (files.ca, files.cert, files.key) if not p.is_file()]
        if missing:
            raise FileNotFoundError(
                f"{path}: no {', '.join(missing)} (a certificate directory holds {CA_FILE}, "
                f"{CERT_FILE} and {KEY_FILE}; `swarmrt keys --out DIR` writes one per role)")
        return files

    def check(self) -> None:
        """Raise ValueError, in one line naming the file, unless these files can authenticate:
        both certificates PEM and valid now, the certificate signed by ``ca.pem``, the key a
        PEM private key and the certificate's own. (Found here, a damaged file is not taken
        for a router that does not answer.)"""
        ca, cert = load_certificate(self.ca), load_certificate(self.cert)
        check_valid_now(ca, self.ca)
        check_valid_now(cert, self.cert)
        try:
            cert.verify_directly_issued_by(ca)
        except Exception:  # InvalidSignature, ValueError (another issuer), TypeError
            raise ValueError(f"{self.cert}: not signed by the CA of {self.ca}") from None
        if _public_der(load_private_key(self.key)) != _public_der(cert):
            raise ValueError(f"{self.key}: not the key of {self.cert} (a key of another "
                             "certificate?)")

    def common_name(self) -> str:
        """The common name of the certificate (the role it was issued to)."""
        from cryptography.x509.oid import NameOID

        cert = load_certificate(self.cert)
        names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        if not names:
            raise ValueError(f"{self.cert}: the certificate has no common name")
        return str(names[0].value)

    def identity(self) -> Identity:
        """The role this certificate was issued to."""
        name = self.common_name()
        try:
            return identity(name)
        except ValueError as err:
            raise ValueError(f"{self.cert}: {err}") from None


def load_certificate(path: Path):
    """The PEM certificate in ``path``; ValueError naming the file when it holds none."""
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(_read(path))
    except ValueError as err:
        raise ValueError(f"{path}: not a PEM certificate ({_reason(err)})") from None


def load_private_key(path: Path):
    """The (unencrypted) PEM private key in ``path``; ValueError naming the file otherwise."""
    from cryptography.hazmat.primitives import serialization

    try:
        return serialization.load_pem_private_key(_read(path), None)
    except (ValueError, TypeError) as err:  # TypeError: encrypted, or no private key at all
        raise ValueError(f"{path}: not an unencrypted PEM private key ({_reason(err)})"
                         ) from None


def _reason(err: Exception) -> str:
    """cryptography's reason for refusing a file, without the link to its FAQ."""
    return re.sub(r"\s*See https?://\S+ for more details\.", "", str(err))


def _read(path: Path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as err:
        raise ValueError(f"{path}: cannot be read ({err.strerror or err})") from None


def check_valid_now(cert, path: Path) -> None:
    """Raise ValueError, naming ``path``, when certificate ``cert`` has expired or is not valid
    yet (a clock set wrong, or a certificate issued for later)."""
    import datetime as dt

    now = dt.datetime.now(dt.UTC)
    if now > cert.not_valid_after_utc:
        raise ValueError(f"{path}: expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC")
    if now < cert.not_valid_before_utc:
        raise ValueError(f"{path}: not valid before {cert.not_valid_before_utc:%Y-%m-%d %H:%M}"
                         " UTC (is this machine's clock right?)")


def _public_der(holder) -> bytes:
    """The public key of a certificate or a private key, as bytes to compare."""
    from cryptography.hazmat.primitives import serialization

    public = holder.public_key()
    return public.public_bytes(serialization.Encoding.DER,
                               serialization.PublicFormat.SubjectPublicKeyInfo)


def tls_from_env() -> TlsFiles | None:
    """The TLS files named by ``SWARMRT_TLS``, or None when it is not set."""
    path = os.environ.get(TLS_ENV, "").strip()
    return TlsFiles.from_dir(path) if path else None


def is_secure(endpoint: str | None) -> bool:
    """Whether ``endpoint`` is a TLS endpoint (``tls/<host>:<port>``)."""
    return bool(endpoint) and endpoint.startswith("tls/")


def endpoint_tls(endpoints: list[str], tls: TlsFiles | None) -> TlsFiles | None:
    """The TLS files for ``endpoints``: ``tls`` if given, else ``SWARMRT_TLS`` when one of them
    is a ``tls/...`` endpoint (ValueError when it is not set), else None."""
    if tls is not None or not any(is_secure(e) for e in endpoints):
        return tls
    found = tls_from_env()
    if found is None:
        raise ValueError(f"{', '.join(endpoints)}: a TLS endpoint needs this process's "
                         f"certificate: set {TLS_ENV} to its directory (ca.pem, cert.pem, "
                         "key.pem, as `swarmrt keys` writes them)")
    return found


def client_settings(tls: TlsFiles) -> dict[str, Any]:
    """Zenoh config paths -> values of a client that authenticates with ``tls``."""
    base = "transport/link/tls"
    return {f"{base}/root_ca_certificate": str(tls.ca), f"{base}/enable_mtls": True,
            f"{base}/connect_certificate": str(tls.cert),
            f"{base}/connect_private_key": str(tls.key)}


def router_settings(tls: TlsFiles) -> dict[str, Any]:
    """Zenoh config paths -> values of a router that listens with ``tls`` and admits only
    clients whose certificate the same CA signed (mutual TLS)."""
    base = "transport/link/tls"
    return {f"{base}/root_ca_certificate": str(tls.ca), f"{base}/enable_mtls": True,
            f"{base}/listen_certificate": str(tls.cert),
            f"{base}/listen_private_key": str(tls.key)}


def check_identity(tls: TlsFiles, name: str) -> None:
    """Raise ValueError unless ``tls`` was issued to role ``name`` (e.g. ``robot/3``)."""
    issued = tls.common_name()
    if issued != name:
        raise ValueError(f"this process runs as {name}, but its certificate {tls.cert} was "
                         f"issued to {issued!r}: give it its own certificate directory "
                         f"({TLS_ENV})")

