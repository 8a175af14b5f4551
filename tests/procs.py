"""Helpers for system tests: real processes, real Zenoh on 127.0.0.1, no multicast.

Only processes started here are stopped, by PID.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

REPO = Path(__file__).resolve().parents[1]
NO_MULTICAST = ["--no-multicast-scouting"]


def free_port() -> int:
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


@dataclass
class Proc:
    """A started process whose output is captured in a log file."""

    name: str
    popen: subprocess.Popen
    log_path: Path
    _stopped: bool = field(default=False)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.popen.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int | None:
        if self.popen.poll() is None:
            os.kill(self.popen.pid, sig)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                os.kill(self.popen.pid, signal.SIGKILL)
                self.popen.wait(5)
        self._stopped = True
        return self.popen.returncode

    def kill9(self) -> None:
        if self.popen.poll() is None:
            os.kill(self.popen.pid, signal.SIGKILL)
            self.popen.wait(5)


class ProcGroup:
    """Starts processes and stops exactly those, by PID, at exit."""

    def __init__(self, log_dir: Path | None = None) -> None:
        self.log_dir = Path(log_dir or tempfile.mkdtemp(prefix="twr-test-"))
        self.procs: list[Proc] = []

    def start(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> Proc:
        log_path = self.log_dir / f"{name}-{len(self.procs)}.log"
        full_env = dict(os.environ)
        full_env["PYTHONUNBUFFERED"] = "1"
        if env:
            full_env.update(env)
        with open(log_path, "wb") as log:
            popen = subprocess.Popen(
                argv, stdout=log, stderr=subprocess.STDOUT, env=full_env, cwd=REPO,
                start_new_session=True,
            )
        proc = Proc(name, popen, log_path)
        self.procs.append(proc)
        return proc

    def python(self, name: str, module: str, *args: str, **kw) -> Proc:
        return self.start(name, [sys.executable, "-m", module, *args], **kw)

    def stop_all(self) -> None:
        for proc in reversed(self.procs):
            with contextlib.suppress(Exception):
                proc.stop()

    def logs(self) -> str:
        return "\n".join(f"----- {p.name} -----\n{p.log()[-4000:]}" for p in self.procs)


@contextlib.contextmanager
def proc_group() -> Iterator[ProcGroup]:
    group = ProcGroup()
    try:
        yield group
    finally:
        group.stop_all()


def wait_for(predicate: Callable[[], bool], timeout: float, what: str, poll: float = 0.02) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(poll)
    raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")


class Collector:
    """Thread-safe list of decoded samples from a subscriber callback."""

    def __init__(self, decode: Callable[[bytes], object]) -> None:
        self._decode = decode
        self._lock = threading.Lock()
        self.items: list[tuple[str, object]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        value = self._decode(sample.payload.to_bytes())
        with self._lock:
            self.items.append((str(sample.key_expr), value))

    def values(self) -> list[object]:
        with self._lock:
            return [v for _, v in self.items]


def unpack_ref(msg: object) -> object:
    """A wheels/ref message with its packed sample arrays (docs/WIRE.md: little-endian
    float64 pairs) turned into lists of [right, left], as the list form of the wire has them;
    anything else is returned unchanged."""
    if isinstance(msg, dict):
        import numpy as np

        for key in ("qd", "qdd", "tau_ff"):
            raw = msg.get(key)
            if isinstance(raw, bytes | bytearray):
                msg[key] = np.frombuffer(raw, dtype="<f8").reshape(-1, 2).tolist()
    return msg


class WireRecorder:
    """States, events and wheel references seen by a test's own session (Zenoh callbacks).

    ``states[robot]`` holds every state message (each stamped ``_wall_seen``, monotonic),
    ``latest[robot]`` the newest one; ``events`` every event; ``refs[robot]`` the last raw
    wheels/ref payloads.
    """

    def __init__(self, keep_refs: int = 50) -> None:
        from twr.services.wire import decode, robot_of

        self._decode = decode
        self._robot_of = robot_of
        self._keep_refs = keep_refs
        self.lock = threading.Lock()
        self.states: dict[str, list[dict]] = {}
        self.latest: dict[str, dict] = {}
        self.events: list[dict] = []
        self.refs: dict[str, list[bytes]] = {}

    def on_state(self, sample: zenoh.Sample) -> None:
        msg, _ = self._decode(sample.payload.to_bytes())
        msg["_wall_seen"] = time.monotonic()
        with self.lock:
            self.states.setdefault(msg["robot"], []).append(msg)
            self.latest[msg["robot"]] = msg

    def on_event(self, sample: zenoh.Sample) -> None:
        msg, _ = self._decode(sample.payload.to_bytes())
        if isinstance(msg, dict):
            with self.lock:
                self.events.append(msg)

    def on_ref(self, sample: zenoh.Sample) -> None:
        robot = self._robot_of(str(sample.key_expr))
        with self.lock:
            refs = self.refs.setdefault(robot, [])
            refs.append(sample.payload.to_bytes())
            del refs[: -self._keep_refs]

    def last_state(self, robot: str) -> dict | None:
        with self.lock:
            return self.latest.get(robot)

    def states_since(self, robot: str, mono: float) -> list[dict]:
        with self.lock:
            return [s for s in self.states.get(robot, []) if s["_wall_seen"] >= mono]

    def where(self, pred: Callable[[dict], bool]) -> list[dict]:
        with self.lock:
            return [e for e in self.events if pred(e)]

    def first(self, pred: Callable[[dict], bool]) -> dict | None:
        found = self.where(pred)
        return found[0] if found else None

    def find_events(self, **match: object) -> list[dict]:
        return self.where(lambda e: all(e.get(k) == v for k, v in match.items()))

    def find_event(self, **match: object) -> dict | None:
        found = self.find_events(**match)
        return found[0] if found else None

    def mark(self) -> int:
        with self.lock:
            return len(self.events)

    def since(self, mark: int) -> list[dict]:
        with self.lock:
            return list(self.events[mark:])
