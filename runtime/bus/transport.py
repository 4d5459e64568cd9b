"""The bus: one interface, two implementations (docs/design.md §3).

:class:`Bus` is what every role sees: publish bytes on a concrete key, subscribe a handler to a
key expression, declare and watch liveliness. :class:`MemoryBus` runs everything in one process
and delivers synchronously; :class:`ZenohBus` is a Zenoh session (a client of a router by
default). Payload encoding is :mod:`.codec`'s business, key names :mod:`.keys`'s.

Process rules for Zenoh (measured on these machines):

- open sessions after ``fork`` (or start processes with the multiprocessing "spawn" method),
  and close them: a forked copy of a session, or an unclosed one, can hang the process at exit;
- use a router and clients: a full peer mesh degrades past ~60 processes;
- multicast scouting is off everywhere; every endpoint is explicit;
- puts are batched (not ``express``) unless ``SWARMRT_EXPRESS=1``: a lockstep step's burst
  (the sim's obs and clock, a role's messages of one step) then costs one write and one
  wake-up at the router instead of one per message (20 robots: about 15% less CPU per step).

Zenoh itself may log ``Received Data for unknown expr_id`` at ERROR while sessions start: a
sample that names a key-expression id its receiver has not learnt yet, dropped by Zenoh. The
bench's minimal lockstep (plain zenoh-python, none of this module) logs it too. Before step 0
every message is repeated until answered (joins, probes), so such a drop costs nothing there.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import multiprocessing.connection
import os
import re
import signal
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any, Protocol, TypeVar

import zenoh

from swarmrt.runtime.bus.keys import check_expr, key_matches
from swarmrt.runtime.bus.security import TlsFiles, client_settings, endpoint_tls, router_settings

_T = TypeVar("_T")
Handler = Callable[[str, bytes], None]
AliveHandler = Callable[[str, bool], None]

log = logging.getLogger(__name__)


class Closeable(Protocol):
    """Anything a bus hands out that must be released: a subscription, a liveliness token."""

    def close(self) -> None:
        """Release it; idempotent."""


Subscription = Closeable
Token = Closeable


class Bus(Protocol):
    """The transport every role talks through."""

    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` on the concrete key ``key``."""

    def subscribe(self, key_expr: str, handler: Handler) -> Subscription:
        """Call ``handler(key, payload)`` for every message on a key matching ``key_expr``."""

    def declare_alive(self, name: str) -> Token:
        """Declare a liveliness token on key ``name``; it vanishes on close or process death."""

    def watch_alive(self, key_expr: str, on_change: AliveHandler) -> Subscription:
        """Call ``on_change(key, alive)`` for tokens matching ``key_expr``, current ones too."""

    def close(self) -> None:
        """Release every subscription and token; the bus is unusable afterwards."""


def check_concrete(key: str) -> str:
    """Return ``key`` if it is a concrete key (no wildcard); raise ValueError otherwise."""
    if any(c in ("*", "**") for c in check_expr(key)):
        raise ValueError(f"cannot publish on {key!r}: a wildcard is not a concrete key")
    return key


class _Handle:
    """A closeable handle that runs ``on_close`` once."""

    def __init__(self, on_close: Callable[[], None]) -> None:
        self._on_close: Callable[[], None] | None = on_close

    def close(self) -> None:
        """Release the resource; later calls do nothing."""
        on_close, self._on_close = self._on_close, None
        if on_close is not None:
            on_close()


# ------------------------------------------------------------------------------------ in-memory


class MemoryBus:
    """In-process bus: ``publish`` calls matching handlers synchronously, in subscription order.

    A handler's exception propagates to the publisher (there is no other caller to tell).
    Handlers may publish, subscribe and close subscriptions while being called.
    """

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._next = 0
        self._subs: dict[int, tuple[str, Handler]] = {}
        self._routes: dict[str, list[Handler]] = {}
        self._tokens: Counter[str] = Counter()
        self._watchers: dict[int, tuple[str, AliveHandler]] = {}
        self._closed = False

    def _id(self) -> int:
        self._check_open()
        self._next += 1
        return self._next

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("bus is closed")

    def publish(self, key: str, payload: bytes) -> None:
        """Deliver ``payload`` to every handler whose expression matches ``key``."""
        with self._lock:
            self._check_open()
            handlers = self._routes.get(key)
            if handlers is None:
                check_concrete(key)
                handlers = [h for expr, h in self._subs.values() if key_matches(expr, key)]
                self._routes[key] = handlers
        for handler in handlers:
            handler(key, payload)

    def subscribe(self, key_expr: str, handler: Handler) -> Subscription:
        """Register ``handler`` for keys matching ``key_expr``."""
        check_expr(key_expr)
        with self._lock:
            sid = self._id()
            self._subs[sid] = (key_expr, handler)
            self._routes.clear()
        return _Handle(lambda: self._unsubscribe(sid))

    def _unsubscribe(self, sid: int) -> None:
        with self._lock:
            self._subs.pop(sid, None)
            self._routes.clear()

    def declare_alive(self, name: str) -> Token:
        """Declare a token on ``name``; watchers hear ``(name, True)`` when it first appears."""
        check_concrete(name)
        with self._lock:
            self._check_open()
            self._tokens[name] += 1
            first = self._tokens[name] == 1
        if first:
            self._notify(name, True)
        return _Handle(lambda: self._undeclare(name))

    def _undeclare(self, name: str) -> None:
        with self._lock:
            if self._tokens[name] <= 0:
                return  # the bus was closed meanwhile
            self._tokens[name] -= 1
            gone = self._tokens[name] == 0
            if gone:
                del self._tokens[name]
        if gone:
            self._notify(name, False)

    def _notify(self, name: str, alive: bool) -> None:
        with self._lock:
            watchers = [fn for expr, fn in self._watchers.values() if key_matches(expr, name)]
        for fn in watchers:
            fn(name, alive)

    def watch_alive(self, key_expr: str, on_change: AliveHandler) -> Subscription:
        """Report current matching tokens as alive, then every appearance and disappearance."""
        check_expr(key_expr)
        with self._lock:
            wid = self._id()
            self._watchers[wid] = (key_expr, on_change)
            present = [k for k in self._tokens if key_matches(key_expr, k)]
        for name in present:
            on_change(name, True)
        return _Handle(lambda: self._watchers.pop(wid, None))

    def close(self) -> None:
        """Drop every subscription and watcher; tokens vanish silently. Idempotent."""
        with self._lock:
            self._closed = True
            self._subs.clear()
            self._routes.clear()
            self._watchers.clear()
            self._tokens.clear()


# ---------------------------------------------------------------------------------------- zenoh

_log_ready = False


def _init_zenoh_log() -> None:
    global _log_ready
    if not _log_ready:
        zenoh.init_log_from_env_or("error")
        _log_ready = True


def zenoh_config(mode: str, connect: Sequence[str] = (), listen: Sequence[str] = (), *,
                 tls: TlsFiles | None = None,
                 access_control: dict[str, Any] | None = None) -> Any:
    """A ``zenoh.Config`` with explicit endpoints and no multicast scouting.

    ``tls``: this process's certificate, for ``tls/...`` endpoints (a router listens with it
    and admits only clients the same CA signed; a client authenticates with it; a peer does
    both). A router may take ``access_control``
    (:func:`swarmrt.runtime.bus.security.access_control`).
    """
    if mode not in ("client", "peer", "router"):
        raise ValueError(f"zenoh mode {mode!r}: use 'client', 'peer' or 'router'")
    for endpoint in (*connect, *listen):
        if not _ENDPOINT_RE.match(str(endpoint)):
            raise ValueError(f"endpoint {endpoint!r}: expected <protocol>/<address>, e.g. "
                             "tcp/127.0.0.1:7447")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/delay", "0")  # no scouting to wait for; a router opens at once
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if tls is not None:
        settings = {"client": client_settings(tls), "router": router_settings(tls),
                    "peer": {**router_settings(tls), **client_settings(tls)}}[mode]
        for path, value in settings.items():
            conf.insert_json5(path, json.dumps(value))
    if access_control is not None:
        conf.insert_json5("access_control", json.dumps(access_control))
    for path, value in _env_overrides().items():
        conf.insert_json5(path, json.dumps(value))
    return conf


_ENDPOINT_RE = re.compile(r"^[a-z][a-z0-9-]*/\S+$")
_SOURCE_RE = re.compile(r"\s+at /\S+\.rs:\d+\.?")
"""The source location zenoh appends to its errors (of no use to a reader)."""

ZENOH_ENV = "SWARMRT_ZENOH_CONFIG"
"""Environment variable with extra Zenoh settings: a JSON object of config path -> value, e.g.
``{"transport/link/tx/lease": 3000}`` (docker-compose.yml sets it for real networks)."""


def _env_overrides() -> dict[str, Any]:
    text = os.environ.get(ZENOH_ENV, "").strip()
    if not text:
        return {}
    try:
        values = json.loads(text)
    except ValueError as err:
        raise ValueError(f"{ZENOH_ENV}: not JSON ({err})") from None
    if not isinstance(values, dict):
        raise ValueError(f"{ZENOH_ENV}: expected a JSON object of config path -> value")
    return values


EXPRESS_ENV = "SWARMRT_EXPRESS"
"""``1``: every put leaves at once in a batch of its own (Zenoh's ``express``); ``0`` (the
default): puts that come together share a batch (one write, one wake-up at the router)."""


def express_default() -> bool:
    """Whether a :class:`ZenohBus` sends each put unbatched (``SWARMRT_EXPRESS``)."""
    value = os.environ.get(EXPRESS_ENV, "0").strip()
    if value not in ("0", "1"):
        raise ValueError(f"{EXPRESS_ENV}={value!r}: use 0 (batch) or 1 (express)")
    return value == "1"


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A ``tcp/<host>:<port>`` endpoint on a port the OS reported free just now.

    Only a hint: the port is free when this returns, not when a router binds it; any process
    may take it in between. :func:`start_router` and :func:`spawn_router` without an endpoint
    therefore choose with :func:`on_free_port`, which tries another port when that happened.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = s.getsockname()[1]
    return f"tcp/{host}:{port}"


PORT_ATTEMPTS = 5
"""Free ports a router whose port is chosen for it tries: each one the OS reported free, and
another only when the one before was taken (by another process) before the router bound it."""

_IN_USE_RE = re.compile(r"address already in use|os error (?:98|48|10048)\b", re.IGNORECASE)
"""EADDRINUSE as zenoh reports it (Linux 98, macOS 48, Windows 10048)."""


class ListenFailed(ConnectionError):
    """A router could not listen on ``endpoint``; ``in_use``: another process holds its port
    (the message says so and names the endpoint, in one line)."""

    def __init__(self, endpoint: str, message: str, in_use: bool = False) -> None:
        super().__init__(message)
        self.endpoint = endpoint
        self.in_use = in_use

    def __reduce__(self) -> tuple[Any, ...]:
        return type(self), (self.endpoint, str(self), self.in_use)


def on_free_port(start: Callable[[str], _T], host: str = "127.0.0.1",
                 attempts: int = PORT_ATTEMPTS) -> _T:
    """``start(endpoint)`` on a free ``tcp/<host>:<port>``: when it raises ListenFailed
    because the port was taken before it bound it, again on another free port, up to
    ``attempts`` ports; any other error at once."""
    for attempt in range(1, attempts + 1):
        endpoint = free_tcp_endpoint(host)
        try:
            return start(endpoint)
        except ListenFailed as err:
            if not err.in_use:
                raise
            if attempt == attempts:
                raise ListenFailed(err.endpoint, f"{attempts} ports the OS reported free were "
                                   "each taken by another process before the router bound "
                                   f"them (the last: {err.endpoint})", in_use=True) from None
            log.info("%s was taken before the router bound it; trying another port", endpoint)
    raise AssertionError("unreachable")


def _host_port(endpoint: str) -> tuple[str, int]:
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto not in ("tcp", "tls") or not host or not port.isdigit():
        raise ValueError(f"endpoint {endpoint!r}: expected tcp/<host>:<port> or "
                         "tls/<host>:<port>")
    return host.strip("[]"), int(port)


def _open(conf: Any, timeout: float, what: str, hint: str, tls: TlsFiles | None = None) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                why = _SOURCE_RE.sub("", str(exc))
                if tls is not None:
                    hint += (f"; TLS: the router admits only certificates its CA signed; this "
                             f"process's is {tls.cert}")
                raise ConnectionError(f"cannot open zenoh session ({what}): {why} ({hint})") \
                    from None
            time.sleep(0.05)


def _listen_failed(listen: str, error: str, tls: TlsFiles | None) -> ListenFailed:
    """Zenoh's error of a router that could not open on ``listen``, in one line."""
    why = _SOURCE_RE.sub("", error)
    if _IN_USE_RE.search(why):
        port = _host_port(listen)[1]
        return ListenFailed(listen, f"cannot listen on {listen}: port {port} is in use: "
                            "Address already in use (is the port free? stop the process that "
                            "holds it, or listen on another port)", in_use=True)
    hint = "is the port free, and the address this host's?"
    if tls is not None:
        hint += (f"; TLS: the router admits only certificates its CA signed; this process's "
                 f"is {tls.cert}")
    return ListenFailed(listen, f"cannot open zenoh session (router {listen}): {why} ({hint})")


class ZenohBus:
    """A Zenoh session behind the :class:`Bus` interface.

    ``mode="client"`` (the default) connects to the router at ``endpoint``, e.g.
    ``tcp/127.0.0.1:7447``; ``mode="peer"`` also connects to ``endpoint`` (if given) and listens
    on ``listen`` (default: an OS-chosen port on 127.0.0.1). Opening retries for up to
    ``connect_timeout`` seconds, so a role may start before its router; then ConnectionError.
    A ``tls/...`` endpoint authenticates with ``tls`` (default: the directory ``SWARMRT_TLS``
    names; :mod:`.security`), kept as :attr:`tls`.

    Handlers run on Zenoh's threads, concurrently with the caller and with each other: guard
    shared state with a lock or hand messages over through a queue. An exception in a handler
    is logged, not raised. Do not close the bus from inside a handler.
    """

    def __init__(self, endpoint: str | None = None, mode: str = "client", *,
                 listen: Sequence[str] = (), connect_timeout: float = 10.0,
                 express: bool | None = None, tls: TlsFiles | None = None) -> None:
        if mode == "client" and not endpoint:
            raise ValueError("a zenoh client needs the router endpoint, e.g. tcp/127.0.0.1:7447")
        if mode == "peer" and not listen:
            listen = ("tcp/127.0.0.1:0",)
        _init_zenoh_log()
        connect = [endpoint] if endpoint else []
        self.tls = endpoint_tls([*connect, *listen], tls)
        conf = zenoh_config(mode, connect, listen, tls=self.tls)
        self.endpoint = endpoint
        self._session = _open(conf, connect_timeout, f"{mode} of {endpoint}",
                              "is the router up, and the endpoint right?", self.tls)
        self._express = express_default() if express is None else express
        self._lock = threading.Lock()
        self._publishers: dict[str, Any] = {}
        self._entities: dict[int, Any] = {}
        self._next = 0
        self._closed = False

    def _publisher(self, key: str) -> Any:
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._session.declare_publisher(
                    check_concrete(key), congestion_control=zenoh.CongestionControl.BLOCK,
                    express=self._express)
                self._publishers[key] = pub
            return pub

    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` on ``key`` (reliable; blocks rather than drops under congestion)."""
        self._publisher(key).put(payload)

    def _keep(self, entity: Any) -> _Handle:
        """Hold ``entity`` (a subscriber, a token) until its handle or the bus is closed."""
        with self._lock:
            if self._closed:
                entity.undeclare()
                raise RuntimeError("bus is closed")
            self._next += 1
            eid = self._next
            self._entities[eid] = entity

        def undeclare() -> None:
            with self._lock:
                if self._entities.pop(eid, None) is None:
                    return  # the bus was closed, and the session with it
            entity.undeclare()

        return _Handle(undeclare)

    def subscribe(self, key_expr: str, handler: Handler) -> Subscription:
        """Call ``handler(key, payload)`` on a Zenoh thread for each matching sample."""
        check_expr(key_expr)

        def on_sample(sample: Any) -> None:
            try:
                handler(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:
                log.exception("handler for %s failed on %s", key_expr, sample.key_expr)

        return self._keep(self._session.declare_subscriber(key_expr, on_sample))

    def declare_alive(self, name: str) -> Token:
        """A Zenoh liveliness token on ``name``."""
        return self._keep(self._session.liveliness().declare_token(check_concrete(name)))

    def watch_alive(self, key_expr: str, on_change: AliveHandler) -> Subscription:
        """A Zenoh liveliness subscriber with history (current tokens are reported alive)."""
        check_expr(key_expr)

        def on_sample(sample: Any) -> None:
            try:
                on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                log.exception("liveliness handler for %s failed", key_expr)

        sub = self._session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
        return self._keep(sub)

    def close(self) -> None:
        """Undeclare everything and close the session. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._publishers.clear()
            self._entities.clear()
        self._session.close()


# -------------------------------------------------------------------------------------- routers


class Router:
    """A Zenoh router running inside this process (a router-mode session).

    A ``tls/...`` listen endpoint takes ``tls`` (default: ``SWARMRT_TLS``) and admits only
    clients with a certificate of the same CA; ``access_control`` then says what each may do.

    Once constructed it listens: ``zenoh.open`` in router mode binds the listen endpoints
    before it returns and, with Zenoh's defaults (``listen/timeout_ms`` 0,
    ``listen/exit_on_failure`` true), fails at once when one cannot be bound; that is
    :class:`ListenFailed` here, with ``in_use`` when another process holds the port.
    """

    def __init__(self, listen: str, tls: TlsFiles | None = None,
                 access_control: dict[str, Any] | None = None) -> None:
        _host_port(listen)
        _init_zenoh_log()
        self.endpoint = listen
        self.tls = endpoint_tls([listen], tls)
        conf = zenoh_config("router", listen=[listen], tls=self.tls,
                            access_control=access_control)
        try:  # returns once the listener is bound; fails at once when it cannot be
            self._session = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise _listen_failed(listen, str(exc), self.tls) from None
        self._watchers: list[Any] = []

    def watch_alive(self, key_expr: str, on_change: AliveHandler) -> None:
        """Call ``on_change(key, alive)`` for tokens matching ``key_expr`` (current ones too),
        from the router's own session: no client, no certificate (access control applies to
        the router's links, not to itself); until close."""
        check_expr(key_expr)

        def on_sample(sample: Any) -> None:
            try:
                on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                log.exception("liveliness handler for %s failed", key_expr)

        self._watchers.append(self._session.liveliness().declare_subscriber(
            key_expr, on_sample, history=True))

    def close(self) -> None:
        """Stop routing; idempotent."""
        self._watchers.clear()
        if not self._session.is_closed():
            self._session.close()

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def start_router(listen: str | None = None, tls: TlsFiles | None = None,
                 access_control: dict[str, Any] | None = None) -> Router:
    """Start a router in this process, listening on ``listen`` (default: a free local port,
    another one if that is taken before the router binds it; :func:`on_free_port`)."""
    if listen:
        return Router(listen, tls, access_control)
    return on_free_port(lambda endpoint: Router(endpoint, tls, access_control))


def run_router(listen: str, tls: TlsFiles | None = None,
               access_control: dict[str, Any] | None = None,
               ready: Callable[[], None] | None = None) -> int:
    """Run a router until SIGINT or SIGTERM, then close it and return 0 (``swarmrt router``).
    ``ready()`` is called once it listens (a failure to listen raises ListenFailed first).

    Must be called from the main thread (it installs signal handlers).
    """
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with Router(listen, tls, access_control):
            log.info("zenoh router listening on %s", listen)
            if ready is not None:
                ready()
            while not stop.wait(0.2):
                pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


class ListenerExited(RuntimeError):
    """The process that was to listen on an endpoint exited before it did."""


def wait_listening(endpoint: str, timeout: float = 5.0,
                   alive: Callable[[], bool] | None = None) -> None:
    """Block until something accepts TCP connections at ``endpoint``: TimeoutError after
    ``timeout`` s, ListenerExited as soon as ``alive()`` (the listener's process) is false.

    What it proves is only that *some* process accepts TCP connections at that host and
    port, at that moment: not which process, nor that it speaks Zenoh (or TLS). A port chosen
    with :func:`free_tcp_endpoint` may have been taken by another process meanwhile, and then
    this returns while the process meant to listen failed to bind. So it is for listeners this
    code does not start; a router started here reports for itself that it listens
    (:class:`RouterProcess`, and ``swarmrt router`` through ``SWARMRT_READY_FD``)."""
    host, port = _host_port(endpoint)
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            if alive is not None and not alive():
                raise ListenerExited(f"it exited before it listened on {endpoint}") from None
            if time.monotonic() >= deadline:
                raise TimeoutError(f"nothing listens on {endpoint} after {timeout} s") from None
            time.sleep(0.02)


def _router_child(listen: str, tls: TlsFiles | None, access_control: dict[str, Any] | None,
                  report: multiprocessing.connection.Connection) -> None:
    """A RouterProcess's child: run the router, telling the parent through ``report``
    ``("listening",)`` once it listens, or ``("failed", message, in_use)`` (exit code 1)."""
    def ready() -> None:
        report.send(("listening",))
        report.close()

    try:
        run_router(listen, tls, access_control, ready)
    except ListenFailed as err:
        report.send(("failed", str(err), err.in_use))
        raise SystemExit(1) from None
    except (ValueError, OSError) as err:  # a bad endpoint or certificate, ...
        report.send(("failed", f"router on {listen}: {err}", False))
        raise SystemExit(1) from None


class RouterProcess:
    """A router in a child process (multiprocessing "spawn"), stopped with SIGTERM.

    The constructor returns once the child reports that its router listens on ``listen``
    (its session is open, so the listener is its own, not another process's that took the
    port); it raises ListenFailed (with the child's reason, e.g. the port in use) as soon as
    the child reports it cannot listen, ListenerExited when it exits without a word, and
    TimeoutError when it says nothing within ``timeout`` s (then it is killed).
    """

    def __init__(self, listen: str, timeout: float = 10.0, tls: TlsFiles | None = None,
                 access_control: dict[str, Any] | None = None) -> None:
        _host_port(listen)
        self.endpoint = listen
        ctx = multiprocessing.get_context("spawn")
        reader, writer = ctx.Pipe(duplex=False)
        self.process = ctx.Process(target=_router_child,
                                   args=(listen, tls, access_control, writer),
                                   name="zenoh-router")
        try:
            self.process.start()
        finally:
            writer.close()  # the child's copy only: its exit is then the reader's EOF
        try:
            report = self._wait_report(reader, timeout)
        except BaseException:
            self.close(timeout=1.0)
            raise
        finally:
            reader.close()
        if report[0] == "failed":
            self.process.join(5.0)
            self.close(timeout=1.0)
            raise ListenFailed(listen, report[1], in_use=report[2])

    def _wait_report(self, reader: multiprocessing.connection.Connection,
                     timeout: float) -> tuple[Any, ...]:
        deadline = time.monotonic() + timeout
        while True:
            if reader.poll():
                try:
                    return reader.recv()
                except EOFError:
                    self.process.join(5.0)
                    code = self.process.exitcode
                    raise ListenerExited(f"the router process exited with code {code} before "
                                         f"it listened on {self.endpoint}") from None
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"the router process did not report listening on "
                                   f"{self.endpoint} within {timeout} s")
            multiprocessing.connection.wait([reader, self.process.sentinel], left)

    def close(self, timeout: float = 5.0) -> int | None:
        """SIGTERM the router, wait for it (kill after ``timeout``); return its exit code."""
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout)
            if self.process.is_alive():
                self.process.kill()
                self.process.join()
        return self.process.exitcode

    def __enter__(self) -> RouterProcess:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def spawn_router(listen: str | None = None, timeout: float = 10.0, tls: TlsFiles | None = None,
                 access_control: dict[str, Any] | None = None) -> RouterProcess:
    """Start a router in a child process and wait until it reports that it listens (default
    endpoint: a free local port, another one if that is taken before the router binds it)."""
    if listen:
        return RouterProcess(listen, timeout, tls, access_control)
    return on_free_port(lambda endpoint: RouterProcess(endpoint, timeout, tls, access_control))
