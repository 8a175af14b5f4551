"""The TurtleBot3-like simulator (``twr-simulator --ros2``) as a ROS 2 robot, with real
processes: a router, two simulator processes and, as their ROS 2 peers, this test's own
RosNode (services/ros2/node.py) and ROBOTIS's zenoh-ros2-sdk (tests/ros2_peer.py)."""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import zenoh

from tests.procs import (
    Proc,
    ProcGroup,
    WireRecorder,
    alive_tokens,
    client_config,
    endpoint,
    free_port,
    wait_for,
)
from tests.test_ros2_node import Peer
from twr.planner.robot import load_robot
from twr.services import wire
from twr.services.ros2 import attachment, names
from twr.services.ros2.messages import JOINT_STATE, ODOMETRY, TWIST, TWIST_STAMPED, odometry_of
from twr.services.ros2.node import RosNode

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]

TB3 = load_robot("turtlebot3_burger")
FV = TB3.viscous_friction[0]
TAU_MAX = TB3.wheel_torque_max[0]
ODOM_RATE = 60.0  # the first simulator's --odom-rate (the second keeps the default 20 Hz)
COMMON = ["--ros2", "--robot-file", "turtlebot3_burger", "--no-multicast-scouting"]


@dataclass
class Rig:
    """Router, the simulators and this test's own ROS node on /r1."""

    group: ProcGroup
    port: int
    sims: list[Proc]
    session: zenoh.Session
    node: RosNode
    rec: WireRecorder
    lock: threading.Lock = field(default_factory=threading.Lock)
    odoms: list[tuple[float, Any]] = field(default_factory=list)  # (time.time(), Odometry)
    joints: list[tuple[float, Any]] = field(default_factory=list)
    errors: list[Any] = field(default_factory=list)
    states: list[str] = field(default_factory=list)
    cmd_vel: Any = None  # the node's publisher on /r1/cmd_vel

    def odom_since(self, wall: float) -> list[Any]:
        with self.lock:
            return [o for w, o in self.odoms if w >= wall]

    def joints_since(self, wall: float) -> list[Any]:
        with self.lock:
            return [j for w, j in self.joints if w >= wall]

    def last_odom(self) -> Any:
        with self.lock:
            return self.odoms[-1][1] if self.odoms else None

    def drive(self, v: float, omega: float, settle: float) -> float:
        """Publish (v, omega) until the odometry moves at it, then let it settle for
        ``settle`` s; returns the wall time at which it was first seen moving so."""
        pub = self.cmd_vel

        def reached() -> bool:
            pub.publish(self.node.codec.twist(v, omega))
            o = self.last_odom()
            return o is not None and abs(o.v - v) < 0.01 and abs(o.omega - omega) < 0.05

        wait_for(reached, 10.0, f"odom at ({v}, {omega})", poll=0.05)
        seen = time.time()
        time.sleep(settle)
        return seen


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    port = free_port()
    ep = endpoint(port)
    group = ProcGroup(tmp_path_factory.mktemp("ros2sim"))
    try:
        group.python("router", "twr.services.router", "--listen", ep, "--no-multicast-scouting")
        sims = [
            group.python("sim-twist", "twr.simulator", *COMMON, "--connect", ep,
                         "--odom-rate", str(ODOM_RATE)),
            group.python("sim-stamped", "twr.simulator", *COMMON, "--connect", ep,
                         "--robot-id", "r2", "--cmd-vel-type", "stamped"),
        ]
        conf = client_config(ep)
        conf.insert_json5("connect/timeout_ms", "10000")
        with zenoh.open(conf) as session, RosNode(session, "twr_test", "/r1") as node:
            rec = WireRecorder()
            r = Rig(group, port, sims, session, node, rec)
            subs = rec.subscribe(session)
            subs.append(session.declare_subscriber(
                "twr/*/state", lambda s: r.states.append(str(s.key_expr))))
            node.subscription("odom", ODOMETRY,
                              lambda m, i: r.odoms.append((time.time(), odometry_of(m))),
                              lambda e, k: r.errors.append(e))
            node.subscription("joint_states", JOINT_STATE,
                              lambda m, i: r.joints.append((time.time(), m)),
                              lambda e, k: r.errors.append(e))
            r.cmd_vel = node.publisher("cmd_vel", TWIST)
            try:
                wait_for(lambda: all("; ready" in p.log() for p in sims), 60.0,
                         "the simulators")
                wait_for(lambda: len(r.odoms) > 10, 20.0, "odom from the simulator")
            except TimeoutError:
                pytest.fail(group.logs())
            yield r
            for proc in sims:
                assert proc.stop() == 0, group.logs()
                assert "Traceback" not in proc.log(), proc.log()
            del subs
    finally:
        group.stop_all()


def test_cmd_vel_drives_odom_and_joint_states(rig: Rig) -> None:
    alive = alive_tokens(rig.session)
    assert {"twr/r1/alive/simulator", "twr/r2/alive/simulator"} <= alive
    o = rig.last_odom()
    assert (o.frame, o.child_frame) == ("odom", "base_footprint")
    assert abs(o.v) < 1e-3 and abs(o.omega) < 1e-2  # at rest before any command

    # A step to 0.2 m/s from rest: the effort is the applied torque, far above the friction
    # while the wheels accelerate (up to the torque limit), the friction's fv qd after.
    t_cmd = time.time()
    rig.drive(0.2, 0.0, settle=0.6)
    accel = [j for j in rig.joints_since(t_cmd)
             if j.velocity[0] > 0.05 and abs(j.velocity[0] - 0.2 / TB3.wheel_radius) > 0.3]
    assert accel, "no joint state while the wheels accelerated"
    assert max(abs(j.effort[0]) for j in accel) > 0.05  # friction alone: below 0.016 N m
    assert all(abs(e) <= TAU_MAX + 1e-12 for j in rig.joints_since(t_cmd) for e in j.effort)
    t_steady = time.time() - 0.2
    steady = rig.joints_since(t_steady)
    for j in steady:
        assert list(j.name) == ["wheel_left_joint", "wheel_right_joint"]
        assert j.header.frame_id == "base_link"
        assert j.velocity == pytest.approx([0.2 / TB3.wheel_radius] * 2, abs=0.01)  # rad/s
        assert j.effort == pytest.approx(FV * j.velocity, abs=1e-3)
    # Wheel angles in rad: they advance with the wheel speed.
    first, last = steady[0], steady[-1]
    dt = (last.header.stamp.sec - first.header.stamp.sec
          + 1e-9 * (last.header.stamp.nanosec - first.header.stamp.nanosec))
    assert (last.position - first.position) == pytest.approx(last.velocity * dt, rel=0.02)

    # Odometry: the axle centre moves along x at 0.2 m/s; frames, stamps and the rate.
    odoms = rig.odom_since(t_steady)
    for o in odoms:
        assert (o.frame, o.child_frame) == ("odom", "base_footprint")
        assert o.v == pytest.approx(0.2, abs=1e-3) and o.omega == pytest.approx(0.0, abs=3e-3)
    assert odoms[-1].x > odoms[0].x and abs(odoms[-1].y) < 0.01
    t_rate = time.time()
    time.sleep(1.0)
    window = rig.odom_since(t_rate)
    assert len(window) == pytest.approx(ODOM_RATE, abs=0.1 * ODOM_RATE)
    stamps = np.array([o.t for o in window])
    assert np.median(np.diff(stamps)) == pytest.approx(1.0 / ODOM_RATE, abs=1e-6)
    assert abs(stamps[-1] - time.time()) < 0.2  # ROS time: the wall clock's epoch seconds

    # A turn; then no more commands: the last one holds (no cmd_vel timeout), and only an
    # explicit zero stops the robot.
    rig.drive(0.1, 1.0, settle=0.3)
    t_hold = time.time()
    time.sleep(1.0)
    held = rig.odom_since(t_hold)
    assert all(o.v == pytest.approx(0.1, abs=1e-3) and o.omega == pytest.approx(1.0, abs=3e-3)
               for o in held)
    rig.drive(0.0, 0.0, settle=0.3)
    assert not rig.states, "the ROS mode published twr state"
    assert not rig.errors


def _put_raw(rig: Rig, payload: bytes, *, ros_type: str = TWIST, type_hash: str | None = None,
             att: bytes | None = b"auto") -> None:
    """A sample on /r1/cmd_vel as any rmw_zenoh publisher would put it, or not quite."""
    codec = rig.node.codec
    key = names.data_key(0, "/r1/cmd_vel", ros_type, type_hash or codec.type_hash(ros_type))
    if att == b"auto":
        att = attachment.encode(1, time.time_ns(), bytes(16))
    rig.session.put(key, payload, attachment=att)


def test_bad_cmd_vel_samples_are_reported_and_the_last_command_holds(rig: Rig) -> None:
    rig.drive(0.1, 0.0, settle=0.3)
    codec = rig.node.codec
    mark = rig.rec.mark()
    good = codec.serialize(codec.twist(0.05, 0.5), TWIST)  # would change the motion
    nan = codec.serialize(codec.twist(math.nan, 0.0), TWIST)
    _put_raw(rig, b"\x00\x01\x00\x00 not a twist")  # malformed CDR
    _put_raw(rig, good, type_hash="RIHS01_" + "0" * 64)  # another hash
    _put_raw(rig, good, att=None)  # no attachment
    _put_raw(rig, good, att=b"\x01\x02\x03")  # a malformed attachment
    _put_raw(rig, nan)  # NaN
    _put_raw(rig, codec.serialize(codec.twist_stamped(0.05, 0.5, time.time(), "base_footprint"),
                                  TWIST_STAMPED), ros_type=TWIST_STAMPED)  # the other type
    # The simulator takes no wheel references in ROS mode.
    ref = {"robot": "r1", "plan_id": "x", "epoch": "e", "seq": 1, "t0": 0.0, "dt": 0.005,
           "qd": [[3.0, 3.0]] * 400, "qdd": [[0.0, 0.0]] * 400, "tau_ff": [[0.0, 0.0]] * 400,
           "hold": True}
    rig.session.put("twr/r1/wheels/ref", wire.encode(ref, wire.MSGPACK))
    codes = {"bad_message", "wrong_type_hash", "bad_attachment", "non_finite", "wrong_type"}

    def reported() -> set[str]:
        return {e["error"]["code"] for e in rig.rec.since(mark)
                if e.get("robot") == "r1" and e.get("type") == "error"}

    wait_for(lambda: codes <= reported(), 10.0, f"error events {sorted(codes)}")
    events = [e for e in rig.rec.since(mark) if e.get("type") == "error"]
    assert all(e["source"] == "simulator" and e["topic"] == "/r1/cmd_vel" for e in events)
    by_code = {e["error"]["code"]: e["error"] for e in events}
    assert by_code["non_finite"]["field"] == "twist.linear.x"
    assert by_code["bad_attachment"]["field"] == "attachment"
    assert by_code["wrong_type"]["field"] == "type"
    t_after = time.time()
    time.sleep(0.5)
    assert rig.sims[0].alive()
    after = rig.odom_since(t_after)
    assert len(after) > 0.4 * ODOM_RATE  # still stepping and publishing
    assert all(o.v == pytest.approx(0.1, abs=1e-3) and abs(o.omega) < 3e-3 for o in after)
    rig.drive(0.0, 0.0, settle=0.2)


def test_zenoh_ros2_sdk_drives_the_robot_and_reads_its_odometry(rig: Rig) -> None:
    # The second simulator (/r2, TwistStamped, odom at the default 20 Hz) driven by the SDK.
    peer = Peer(rig.group, rig.port, "--twist", "0.1,0.5", "--twist-topic", "/r2/cmd_vel",
                "--twist-type", "stamped", "--sub", f"/r2/odom={ODOMETRY}", "--period", "0.1",
                "--seconds", "3.5")
    wait_for(lambda: peer.events("closed") or not peer.proc.alive(), 60.0, "the SDK peer")
    got = peer.events("got", topic="/r2/odom")
    assert peer.events("twists") and got, peer.proc.log()
    assert all((g["frame"], g["child"]) == ("odom", "base_footprint") for g in got)
    moving = [g for g in got if abs(g["v"] - 0.1) < 1e-3 and abs(g["omega"] - 0.5) < 3e-3]
    assert len(moving) > 20, got[-5:]  # > 1 s of odometry at the commanded twist
    stamps = np.diff([g["stamp"] for g in got])
    assert np.median(stamps) == pytest.approx(0.05, abs=1e-6)
    assert math.hypot(got[-1]["x"], got[-1]["y"]) > 0.1
    assert "Traceback" not in rig.sims[1].log()


def test_ros_mode_refuses_what_it_cannot_simulate() -> None:
    nowhere = endpoint(free_port())  # never reached: each refusal comes before the session
    cases = {
        "no_firmware_table": (["--ros2", "--connect", nowhere],
                              "invalid_robot (field cmd_vel)"),
        "time_scale": ([*COMMON, "--time-scale", "2"], "--time-scale must be 1"),
        "ros_flag_alone": (["--odom-rate", "10"], "--odom-rate needs --ros2"),
        "one_namespace": ([*COMMON, "--robots", "2", "--ros-namespace", "/tb3"],
                          "put {robot} in it"),
    }
    procs = {name: subprocess.Popen([sys.executable, "-m", "twr.simulator", *argv],
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for name, (argv, _) in cases.items()}
    try:
        for name, proc in procs.items():
            out, _ = proc.communicate(timeout=60)
            assert proc.returncode == 2, (name, out)
            assert cases[name][1] in out, (name, out)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)
