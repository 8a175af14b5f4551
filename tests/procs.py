"""Helpers for system tests: real processes, real Zenoh on 127.0.0.1, no multicast.

Test files import every helper from here.  Those that the benchmarks need as well (free
port, endpoint, configs, wait_for, alive_tokens) live in ``twr.services.tools.loopback`` and
are re-exported.  Only processes started here are stopped, by PID.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from twr.services.tools.loopback import (
    alive_tokens,
    client_config,
    endpoint,
    free_port,
    router_config,
    wait_for,
)
from twr.services.wire import decode, encode, robot_of

__all__ = [
    "NO_MULTICAST",
    "REPO",
    "Proc",
    "ProcGroup",
    "WireRecorder",
    "alive_tokens",
    "client_config",
    "endpoint",
    "free_port",
    "get_json",
    "proc_group",
    "router_config",
    "unpack_ref",
    "wait_for",
]

REPO = Path(__file__).resolve().parents[1]
NO_MULTICAST = ["--no-multicast-scouting"]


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


def get_json(session: zenoh.Session, key: str, payload: Any = None,
             timeout: float = 5.0) -> Any:
    """The decoded body of the first reply to a get on ``key`` (``payload`` sent as JSON).

    An error reply gives ``{"reply_err": <its decoded body>}`` (its text if it does not
    decode), and no reply within ``timeout`` gives ``{"no_reply": key}``: a get that finds
    no queryable returns a dict like any other, so a test can poll with it (``wait_for``),
    and an assertion on the result shows what came back.
    """
    kwargs: dict[str, Any] = {"timeout": timeout}
    if payload is not None:
        kwargs["payload"] = encode(payload)
    for reply in session.get(key, **kwargs):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes())[0]
        raw = reply.err.payload.to_bytes()
        try:
            return {"reply_err": decode(raw)[0]}
        except ValueError:
            return {"reply_err": raw.decode(errors="replace")}
    return {"no_reply": key}


def unpack_ref(msg: object) -> object:
    """A wheels/ref message with its packed sample arrays (docs/WIRE.md: little-endian
    float64 pairs, and x, y, yaw triples for ``pose``) turned into lists of [right, left]
    ([x, y, yaw]), as the list form of the wire has them; anything else is returned
    unchanged."""
    if isinstance(msg, dict):
        import numpy as np

        for key, width in (("qd", 2), ("qdd", 2), ("tau_ff", 2), ("pose", 3)):
            raw = msg.get(key)
            if isinstance(raw, bytes | bytearray):
                msg[key] = np.frombuffer(raw, dtype="<f8").reshape(-1, width).tolist()
    return msg


class WireRecorder:
    """States, events and wheel references seen by a test's own session (Zenoh callbacks).

    ``states[robot]`` holds every state message (each stamped ``_wall_seen``, monotonic),
    ``latest[robot]`` the newest one; ``events`` every event; ``refs[robot]`` the last raw
    wheels/ref payloads.
    """

    def __init__(self, keep_refs: int = 50) -> None:
        self._keep_refs = keep_refs
        self.lock = threading.Lock()
        self.states: dict[str, list[dict]] = {}
        self.latest: dict[str, dict] = {}
        self.events: list[dict] = []
        self.refs: dict[str, list[bytes]] = {}

    def on_state(self, sample: zenoh.Sample) -> None:
        msg, _ = decode(sample.payload.to_bytes())
        msg["_wall_seen"] = time.monotonic()
        with self.lock:
            self.states.setdefault(msg["robot"], []).append(msg)
            self.latest[msg["robot"]] = msg

    def on_event(self, sample: zenoh.Sample) -> None:
        msg, _ = decode(sample.payload.to_bytes())
        if isinstance(msg, dict):
            with self.lock:
                self.events.append(msg)

    def subscribe(self, session: zenoh.Session, *, refs: bool = False) -> list[Any]:
        """Subscribe ``session`` to every robot's states and events (and wheel references
        with ``refs``); returns the subscribers."""
        subs = [session.declare_subscriber("twr/*/state", self.on_state),
                session.declare_subscriber("twr/*/events", self.on_event)]
        if refs:
            subs.append(session.declare_subscriber("twr/*/wheels/ref", self.on_ref))
        return subs

    def on_ref(self, sample: zenoh.Sample) -> None:
        robot = robot_of(str(sample.key_expr))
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
