"""The bridge's system tests' helpers: a ROS 2 robot stand-in, the events, the stack.

:class:`UnicycleRobot` integrates the ``cmd_vel`` it receives (Twist or TwistStamped) as a
unicycle and publishes ``nav_msgs/Odometry`` at 20 Hz through our RosNode (as a TurtleBot3
does: frame ``odom``, child ``base_footprint``, stamps of the wall clock), with the
TurtleBot3 firmware's handling of a command: cut to 0.01 towards zero, clamped to its
linear, angular and per-wheel limits.  Not a simulator: no dynamics, the command is the
velocity.  :func:`bridge_stack` runs a router, a planner and bridge processes."""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from tests.procs import (
    NO_MULTICAST,
    Proc,
    ProcGroup,
    alive_tokens,
    client_config,
    endpoint,
    free_port,
    wait_for,
)
from twr.planner.robot import CmdVel
from twr.services.ros2.messages import ODOMETRY, TWIST, MessageError, twist_of
from twr.services.ros2.node import RosNode, SampleInfo
from twr.services.wire import decode

HALF_TRACK = 0.080  # the TurtleBot3 firmware's turning radius (the Burger's half track)
ROBOT_FILE = "turtlebot3_burger"


def firmware(v: float, omega: float, fw: CmdVel) -> tuple[float, float]:
    """What the TurtleBot3 does with a command (turtlebot3_node, then the OpenCR board)."""
    steps = round(1.0 / fw.resolution)
    v = math.trunc(v * steps) / steps
    omega = math.trunc(omega * steps) / steps
    v = max(-fw.linear_max, min(fw.linear_max, v))
    omega = max(-fw.angular_max, min(fw.angular_max, omega))
    right = max(-fw.wheel_linear_max, min(fw.wheel_linear_max, v + HALF_TRACK * omega))
    left = max(-fw.wheel_linear_max, min(fw.wheel_linear_max, v - HALF_TRACK * omega))
    return 0.5 * (right + left), 0.5 * (right - left) / HALF_TRACK


@dataclass
class Received:
    wall: float
    v: float
    omega: float
    cut: bool  # the firmware changed the command


@dataclass
class UnicycleRobot:
    session: zenoh.Session
    namespace: str = "/r1"
    cmd_type: str = TWIST
    fw: CmdVel | None = None
    rate: float = 20.0
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    commands: list[Received] = field(default_factory=list)
    errors: list[MessageError] = field(default_factory=list)
    published: int = 0
    paused: bool = False  # no odometry while set (the robot keeps moving)

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._cmd = (0.0, 0.0)
        self.node = RosNode(self.session, "robot_standin", self.namespace)
        self.codec = self.node.codec
        self.node.subscription("cmd_vel", self.cmd_type, self._on_cmd,
                               lambda exc, key: self.errors.append(exc))
        self.odom_pub = self.node.publisher("odom", ODOMETRY)
        self._thread = threading.Thread(target=self._run, name="standin", daemon=True)

    def __enter__(self) -> UnicycleRobot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.node.close()

    def _on_cmd(self, msg: Any, info: SampleInfo) -> None:
        v, omega = twist_of(msg, self.cmd_type)
        out = firmware(v, omega, self.fw) if self.fw is not None else (v, omega)
        with self._lock:
            self._cmd = out
            self.commands.append(Received(info.received, v, omega,
                                          abs(out[0] - v) + abs(out[1] - omega) > 1e-12))

    def command(self) -> tuple[float, float]:
        with self._lock:
            return self._cmd

    def odometry(self, t: float, pose: tuple[float, float, float] | None = None,
                 twist: tuple[float, float] = (0.0, 0.0), frame: str = "odom") -> Any:
        x, y, yaw = self.pose if pose is None else pose
        return self.codec.odometry(x, y, yaw, twist[0], twist[1], t, frame, "base_footprint")

    def _run(self) -> None:
        period = 1.0 / self.rate
        last = time.time()
        while not self._stop.wait(period):
            now = time.time()
            v, omega = self.command()
            dt = now - last
            last = now
            x, y, th = self.pose
            if abs(omega) < 1e-9:
                x, y = x + v * dt * math.cos(th), y + v * dt * math.sin(th)
            else:
                th1 = th + omega * dt
                x += v / omega * (math.sin(th1) - math.sin(th))
                y -= v / omega * (math.cos(th1) - math.cos(th))
                th = th1
            self.pose = (x, y, math.remainder(th, 2 * math.pi))
            if not self.paused:
                self.odom_pub.publish(self.odometry(now, twist=(v, omega)))
                self.published += 1

    def moving(self) -> bool:
        v, omega = self.command()
        return abs(v) > 1e-9 or abs(omega) > 1e-9


class EventLog:
    """Every event on ``twr/*/events``, decoded."""

    def __init__(self, session: zenoh.Session) -> None:
        self._lock = threading.Lock()
        self.items: list[dict[str, Any]] = []
        self.sub = session.declare_subscriber("twr/*/events", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        msg, _ = decode(sample.payload.to_bytes())
        if isinstance(msg, dict):
            with self._lock:
                self.items.append(msg)

    def find(self, **match: object) -> list[dict[str, Any]]:
        with self._lock:
            return [e for e in self.items if all(e.get(k) == v for k, v in match.items())]

    def mark(self) -> int:
        with self._lock:
            return len(self.items)

    def since(self, mark: int, **match: object) -> list[dict[str, Any]]:
        with self._lock:
            items = self.items[mark:]
        return [e for e in items if all(e.get(k) == v for k, v in match.items())]


@dataclass
class Stack:
    """A router, a planner (TurtleBot3 Burger) and bridge processes on 127.0.0.1, the test's
    client session and its record of the events."""

    group: ProcGroup
    port: int
    session: zenoh.Session
    events: EventLog
    bridges: dict[str, Proc]
    planner: Proc

    def alive(self, key: str) -> bool:
        return bool(alive_tokens(self.session, key))


@contextlib.contextmanager
def bridge_stack(log_dir: Path, bridges: dict[str, list[str]]) -> Iterator[Stack]:
    """``bridges``: name -> the bridge's own flags (``--robot-id``, ...)."""
    port = free_port()
    ep = endpoint(port)
    group = ProcGroup(log_dir)
    common = ["--connect", ep, *NO_MULTICAST]
    try:
        group.python("router", "twr.services.router", "--listen", ep, *NO_MULTICAST)
        time.sleep(0.3)
        planner = group.python("planner", "twr.services.planner_service", *common,
                               "--robot-file", ROBOT_FILE)
        procs = {name: group.python(name, "twr.services.ros2_bridge", *common, "--robot-file",
                                    ROBOT_FILE, *flags) for name, flags in bridges.items()}
        conf = client_config(ep)
        with zenoh.open(conf) as session:
            events = EventLog(session)
            stack = Stack(group, port, session, events, procs, planner)
            for name, proc in procs.items():
                wait_for(lambda p=proc: "bridge ready" in p.log() or not p.alive(), 30,
                         f"{name} ready")
                assert proc.alive(), proc.log()
            wait_for(lambda: stack.alive("twr/_planner/alive/planner"), 30, "the planner")
            yield stack
            events.sub.undeclare()
        for proc in procs.values():
            assert proc.stop() == 0, proc.log()
            assert "Traceback" not in proc.log(), proc.log()
    finally:
        group.stop_all()
        print(group.logs())
