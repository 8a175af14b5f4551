"""Running the stack on 127.0.0.1 from a script: what the system tests (tests/) and the
benchmarks (bench/) both need around the launcher's :class:`~twr.services.tools.launcher.Stack`.

A free port and its endpoint, Zenoh client and router configurations with multicast
scouting off (nothing leaves the loopback), polling for a condition, the liveliness tokens
alive under a key expression, and a :class:`Stack` log sink that writes one file per
process.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

import zenoh


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free when asked (the OS's next ephemeral port)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def client_config(ep: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{ep}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def router_config(ep: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", f'["{ep}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def wait_for(predicate: Callable[[], object], timeout: float, what: str,
             poll: float = 0.02) -> None:
    """Poll ``predicate`` until it is true; TimeoutError naming ``what`` after ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(poll)
    raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")


def alive_tokens(session: zenoh.Session, keyexpr: str = "twr/**",
                 timeout: float = 1.0) -> set[str]:
    """The keys of the liveliness tokens alive under ``keyexpr`` (one liveliness query)."""
    replies = session.liveliness().get(keyexpr, timeout=timeout)
    return {str(r.ok.key_expr) for r in replies if r.ok is not None}


def file_sink(log_dir: Path) -> Callable[[str, str], None]:
    """A :class:`Stack` sink appending each process's lines to ``<log_dir>/<name>.log``."""
    log_dir.mkdir(parents=True, exist_ok=True)
    lock = threading.Lock()

    def sink(name: str, line: str) -> None:
        with lock, open(log_dir / f"{name}.log", "a", encoding="utf-8") as log:
            log.write(line + "\n")

    return sink
