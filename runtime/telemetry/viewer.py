"""The live end of a telemetry sink: a Rerun viewer process this project starts (bound to
one address), or one already running at a URL; and the small socket helpers both need.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path
from urllib.parse import quote, urlsplit

import rerun_cli

VIEWER_START_TIMEOUT_S = 15.0
PROBE_TIMEOUT_S = 0.5
VIEWER_SETTLE_S = 0.3


def free_port(bind: str) -> int:
    """Ask the OS for a free TCP port on ``bind`` (an IPv4 or IPv6 address)."""
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((bind, 0))
        return int(s.getsockname()[1])


def reachable(host: str, port: int, timeout: float = PROBE_TIMEOUT_S) -> bool:
    """Whether something accepts TCP connections on ``host:port``."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def url_address(url: str) -> tuple[str, int]:
    """Host and port of a ``rerun+http://host:port/proxy`` URL."""
    parts = urlsplit(url)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname:
        raise ValueError(
            f"telemetry url {url!r}: expected rerun+http://HOST:PORT/proxy "
            "(scheme rerun://, rerun+http:// or rerun+https://)"
        )
    default = 80 if parts.scheme == "rerun+http" else 443
    try:
        port = parts.port
    except ValueError:  # urllib's "Port out of range 0-65535" names no url
        raise ValueError(f"telemetry url {url!r}: the port must be in 0..65535") from None
    return parts.hostname, port or default


def rerun_command() -> list[str]:
    """The rerun CLI binary of this interpreter's rerun-sdk (not a wrapper: we signal it)."""
    if "RERUN_CLI_PATH" in os.environ:
        return [os.environ["RERUN_CLI_PATH"]]
    bundled = Path(rerun_cli.__file__).with_name("rerun")
    if bundled.exists():
        return [str(bundled)]
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("telemetry: no rerun CLI binary found; install rerun-sdk==0.41.*")
    return [found]


class Viewer:
    """The live end of a sink: a viewer this sink starts (spawn, web) or one at a URL (connect).

    Viewers started here listen on ``bind`` only (the SDK's own ``spawn`` and
    ``serve_web_viewer`` listen on all interfaces), so they are run as the rerun CLI with
    ``--bind``. A web server is stopped by :meth:`stop`; a native viewer is left open.
    """

    def __init__(self, mode: str, url: str | None, bind: str, web_port: int | None) -> None:
        self.mode = mode
        self.process: subprocess.Popen[bytes] | None = None
        self.web_url: str | None = None
        if mode == "connect":
            assert url is not None
            self.url = url
            return
        host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
        grpc_port = free_port(bind)
        self.url = f"rerun+http://{host}:{grpc_port}/proxy"
        args = [*rerun_command(), "--bind", bind, "--port", str(grpc_port)]
        if mode == "web":
            port = web_port or free_port(bind)
            args += ["--serve-web", "--web-viewer-port", str(port)]
            self.web_url = f"http://{host}:{port}/?url={quote(self.url, safe='')}"
        else:
            args += ["--expect-data-soon", "--hide-welcome-screen"]
        self.process = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )

    def wait_ready(self, abort: threading.Event) -> str | None:
        """Wait until the viewer accepts connections: None when it does, else what went wrong."""
        host, port = url_address(self.url)
        timeout = VIEWER_START_TIMEOUT_S if self.process is not None else 0.0
        deadline = time.monotonic() + timeout
        while not abort.is_set():
            if self.exited():
                why = ("is the web viewer's port taken?" if self.mode == "web"
                       else "no display? use mode 'web' or 'save'")
                return (
                    f"the rerun viewer exited with code {self.process.returncode} before "
                    f"accepting data ({why})"
                )
            if reachable(host, port):
                if self.process is None:
                    return None
                time.sleep(VIEWER_SETTLE_S)  # without a display it opens its port, then exits
                if not self.exited():
                    return None
                continue
            if time.monotonic() >= deadline:
                break
            time.sleep(0.1)
        return (
            f"no Rerun viewer answers at {self.url}: start one (`rerun`, or "
            "`rerun --serve-web`) or use mode 'spawn', 'web' or 'save'"
        )

    def exited(self) -> bool:
        """Whether the viewer process this sink started has exited."""
        return self.process is not None and self.process.poll() is not None

    def alive(self) -> bool:
        """Whether the viewer still accepts TCP connections."""
        return not self.exited() and reachable(*url_address(self.url))

    def stop(self) -> None:
        """Stop the web server this sink started (a native viewer stays open for the user)."""
        if self.mode != "web" or self.process is None or self.exited():
            return
        self.process.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=2.0)
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=2.0)
