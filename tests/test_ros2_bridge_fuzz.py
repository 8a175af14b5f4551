"""Bad ROS 2 input against a real bridge process behind a real router (the planner and a
robot stand-in running): at least ``N_PER_INPUT`` generated bad samples on each of the
bridge's ROS 2 inputs (odom, goal_pose, goal_path, joint_states) and ``N_PER_WORLD_INPUT`` on
each of map and scan, each published on the wire as an rmw_zenoh peer would (data key,
attachment, CDR).  Every one must be accounted for by
the bridge's error events (one each, or counted in a ``suppressed`` field: the reports are
rate-limited); afterwards the bridge is alive (process running, liveliness token present),
the robot was never driven, and a valid goal drives it to its end (cmd_vel nonzero, then
zero).  What is bad (docs/ROS2.md, "Bad input"): wrong type or type hash, a missing or
malformed attachment, CDR that does not decode (garbage, truncated, trailing bytes), NaN or
inf, odometry that jumps or whose clock jumps, a Path of 0 or 100 000 poses, an unknown
frame, sizes over the limits, maps whose cells or sizes disagree, scans whose beams do not
add up or that cannot be placed on the odometry.  Neither a map nor a scan reaches the
planner's keys meanwhile; a good map and a good scan afterwards do."""

from __future__ import annotations

import contextlib
import math
import random
import struct
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from tests.procs import wait_for
from tests.ros2_robot import UnicycleRobot, bridge_stack
from twr.planner.occupancy import OccupancyGrid
from twr.planner.robot import load_robot
from twr.services.ros2 import attachment, names
from twr.services.ros2.messages import (
    JOINT_STATE,
    LASER_SCAN,
    OCCUPANCY_GRID,
    ODOMETRY,
    PATH,
    POSE_STAMPED,
    TWIST,
    MessageError,
    codec,
    joint_state_of,
    laser_scan_of,
    occupancy_grid_of,
    odometry_of,
)
from twr.services.ros2.node import RosNode
from twr.services.ros2_bridge.goals import goal_of_path, goal_of_pose
from twr.services.wire import decode
from twr.services.wire.scans import ScanGeometry, decode_scan

pytestmark = pytest.mark.system

N_PER_INPUT = 1000
N_PER_WORLD_INPUT = 300  # map and scan
SEED = 20250612
BLOCK = zenoh.CongestionControl.BLOCK  # lossless bursts: every bad sample must arrive
TYPES = {"odom": ODOMETRY, "goal_pose": POSE_STAMPED, "goal_path": PATH,
         "joint_states": JOINT_STATE, "map": OCCUPANCY_GRID, "scan": LASER_SCAN}
COUNTS = {t: N_PER_WORLD_INPUT if t in ("map", "scan") else N_PER_INPUT for t in TYPES}
GEOMETRY = ScanGeometry(0.0, 2 * math.pi * 359 / 360, 2 * math.pi / 360, 0.0, 0.2, 0.12, 3.5)
C = codec("jazzy")
WHEELS = ["wheel_left_joint", "wheel_right_joint"]


def decodes_to_something_usable(topic: str, raw: bytes) -> bool:
    """Whether a mutated sample still passes what the bridge checks without state (then it
    is not a bad sample, and it is not sent)."""
    try:
        msg = C.deserialize(raw, TYPES[topic])
        if topic == "odom":
            return odometry_of(msg).frame in ("", "odom")  # (the jump check aside)
        if topic == "goal_pose":
            goal_of_pose(msg, "odom")
        elif topic == "goal_path":
            goal_of_path(msg, "odom", (0.0, 0.0), 0.02, 10_000)
        elif topic == "map":
            return occupancy_grid_of(msg).frame_id in ("", "odom")
        elif topic == "scan":
            laser_scan_of(msg)  # (whether its stamp can be placed aside)
        else:
            js = joint_state_of(msg)
            js.efforts(("wheel_right_joint", "wheel_left_joint"))
            return False  # a valid JointState is not bad, but none decodes from garbage
    except (MessageError, ValueError):
        return False
    return True


class BadSamples:
    """Deterministic bad samples of the bridge's four ROS 2 inputs: ``(key, payload,
    attachment or None)``.  ``now`` is the robot's clock (its odometry's stamps)."""

    def __init__(self, seed: int, pose: tuple[float, float, float]) -> None:
        self.rng = random.Random(seed)
        self.pose = pose
        self.seq = 0
        self.gid = bytes(self.rng.randrange(256) for _ in range(16))

    def key(self, topic: str, ros_type: str | None = None, type_hash: str | None = None
            ) -> str:
        ros_type = ros_type or TYPES[topic]
        return names.data_key(0, f"/r1/{topic}", ros_type, type_hash or C.type_hash(ros_type))

    def att(self) -> bytes:
        self.seq += 1
        return attachment.encode(self.seq, time.time_ns(), self.gid)

    def bad_number(self) -> float:
        return self.rng.choice([math.nan, math.inf, -math.inf])

    # ------------------------------------------------------------------ valid messages
    def valid(self, topic: str) -> Any:
        x, y, yaw = self.pose
        now = time.time()
        if topic == "odom":
            return C.odometry(x, y, yaw, 0.0, 0.0, now, "odom", "base_footprint")
        if topic == "goal_pose":
            return C.pose_stamped(x + 0.3, y, 0.0, now, "odom")
        if topic == "goal_path":
            n = self.rng.randrange(2, 30)
            return C.path(x + np.linspace(0.0, 0.5, n), np.full(n, y), np.zeros(n), now, "odom")
        if topic == "map":
            w, h = self.rng.randrange(1, 20), self.rng.randrange(1, 20)
            cells = np.array([self.rng.choice([-1, 0, 0, 100]) for _ in range(w * h)], np.int8)
            return C.occupancy_grid(OccupancyGrid(0.05, (x - 0.5, y - 0.5, 0.0),
                                                  cells.reshape(h, w), "odom"), now)
        if topic == "scan":
            ranges = np.array([self.rng.uniform(0.1, 4.0) for _ in range(360)], np.float32)
            return C.laser_scan(GEOMETRY, ranges, now, "base_scan")
        return C.joint_state(WHEELS, [0.0, 0.0], [0.0, 0.0], [0.01, 0.02], now)

    # ------------------------------------------------------------------ wire-level kinds
    def wrong_hash(self, topic: str) -> tuple:
        h = "RIHS01_" + "".join(self.rng.choice("0123456789abcdef") for _ in range(64))
        return (self.key(topic, type_hash=self.rng.choice([h, names.NO_HASH])),
                C.serialize(self.valid(topic), TYPES[topic]), self.att())

    def wrong_type(self, topic: str) -> tuple:
        other = self.rng.choice([t for t in (TWIST, ODOMETRY, PATH, POSE_STAMPED, JOINT_STATE)
                                 if t != TYPES[topic]])
        return self.key(topic, other), C.serialize(self.valid(topic), TYPES[topic]), self.att()

    def bad_key(self, topic: str) -> tuple:
        key = f"0/r1/{topic}/" + self.rng.choice(["nav_msgs", "x::y", "std_msgs::msg::Int8"]) \
            + "/" + C.type_hash(TYPES[topic])
        return key, C.serialize(self.valid(topic), TYPES[topic]), self.att()

    def no_attachment(self, topic: str) -> tuple:
        return self.key(topic), C.serialize(self.valid(topic), TYPES[topic]), None

    def bad_attachment(self, topic: str) -> tuple:
        good = self.att()
        att = self.rng.choice([
            b"", good[:self.rng.randrange(1, 33)], good + b"\x00",
            good[:16] + b"\x18" + good[17:] + bytes(8),  # a 24-byte GID (Humble's size)
            good[:16] + b"\x0f" + good[17:],  # a wrong GID length
            bytes(77), bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(40, 90))),
        ])
        return self.key(topic), C.serialize(self.valid(topic), TYPES[topic]), att

    def garbage(self, topic: str) -> tuple:
        head = self.rng.choice([b"\x00\x01\x00\x00", b"\x00\x00\x00\x00", b"", b"\xff\xfe"])
        body = bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(0, 300)))
        return self.key(topic), head + body, self.att()

    def truncated(self, topic: str) -> tuple:
        raw = C.serialize(self.valid(topic), TYPES[topic])
        return self.key(topic), raw[:self.rng.randrange(0, len(raw) - 1)], self.att()

    def trailing(self, topic: str) -> tuple:
        raw = C.serialize(self.valid(topic), TYPES[topic])
        extra = bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(9, 200)))
        return self.key(topic), raw + extra, self.att()

    WIRE_KINDS = ("wrong_hash", "wrong_type", "bad_key", "no_attachment", "bad_attachment",
                  "garbage", "truncated", "trailing")

    # ------------------------------------------------------------------ value-level kinds
    def values(self, topic: str) -> tuple:
        msg = self.valid(topic)
        getattr(self, f"bad_{topic}")(msg)
        return self.key(topic), C.serialize(msg, TYPES[topic]), self.att()

    def bad_odom(self, msg: Any) -> None:
        kind = self.rng.choice(["number", "zero_quaternion", "jump", "turn", "old", "clock",
                                "frame", "nanosec"])
        p, tw = msg.pose.pose, msg.twist.twist
        if kind == "number":
            obj, attr = self.rng.choice([(p.position, "x"), (p.position, "y"),
                                         (p.orientation, "z"), (p.orientation, "w"),
                                         (tw.linear, "x"), (tw.angular, "z")])
            setattr(obj, attr, self.bad_number())
        elif kind == "zero_quaternion":
            p.orientation.z = p.orientation.w = 0.0
        elif kind == "jump":  # far away, each somewhere else (no two agree)
            p.position.x += self.rng.choice([-1, 1]) * self.rng.uniform(5.0, 1000.0)
            p.position.y += self.rng.uniform(-1000.0, 1000.0)
        elif kind == "turn":
            q = C.pose(0.0, 0.0, self.pose[2] + self.rng.choice([-1, 1]) * 2.0)
            p.orientation = q.orientation
            p.position.x += self.rng.uniform(-1000.0, 1000.0)  # and away: no two agree
        elif kind == "old":
            msg.header = C.header(time.time() - self.rng.uniform(0.5, 1e6), "odom")
        elif kind == "clock":
            msg.header = C.header(time.time() + self.rng.uniform(5.0, 1e6), "odom")
        elif kind == "frame":
            msg.header.frame_id = self.rng.choice(["map", "r1/odom", "base_link", "ODOM"])
        else:
            msg.header.stamp.nanosec = self.rng.randrange(1_000_000_000, 2**32)

    def bad_goal_pose(self, msg: Any) -> None:
        kind = self.rng.choice(["number", "zero_quaternion", "frame", "nanosec", "huge"])
        p = msg.pose
        if kind == "number":
            obj, attr = self.rng.choice([(p.position, "x"), (p.position, "y"),
                                         (p.orientation, "x"), (p.orientation, "z"),
                                         (p.orientation, "w")])
            setattr(obj, attr, self.bad_number())
        elif kind == "zero_quaternion":
            p.orientation.z = p.orientation.w = 0.0
        elif kind == "frame":
            msg.header.frame_id = self.rng.choice(["map", "base_link", "world", "x" * 70])
        elif kind == "nanosec":
            msg.header.stamp.nanosec = self.rng.randrange(1_000_000_000, 2**32)
        else:  # over the size limit (64 KiB) before it is decoded
            msg.header.frame_id = "o" * self.rng.randrange(70_000, 200_000)

    def bad_goal_path(self, msg: Any) -> None:
        kind = self.rng.choice(["empty", "number", "zero_quaternion", "frame", "pose_frame"])
        poses = msg.poses
        i = self.rng.randrange(len(poses))
        if kind == "empty":
            msg.poses = []
        elif kind == "number":
            setattr(poses[i].pose.position, self.rng.choice("xy"), self.bad_number())
        elif kind == "zero_quaternion":
            poses[i].pose.orientation.z = poses[i].pose.orientation.w = 0.0
        elif kind == "frame":
            msg.header = C.header(time.time(), self.rng.choice(["map", "base_link"]))
        else:
            poses[i].header = C.header(time.time(), "map")

    def bad_map(self, msg: Any) -> None:
        kind = self.rng.choice(["resolution", "size", "cells", "orientation", "frame",
                                "origin", "nanosec"])
        info = msg.info
        if kind == "resolution":
            info.resolution = self.rng.choice([math.nan, math.inf, 0.0, -0.05, 1e9, 1e-9])
        elif kind == "size":
            info.width = info.width + self.rng.choice([-info.width, 1, 7, 5000])
        elif kind == "cells":
            data = msg.data.copy()
            data[self.rng.randrange(len(data))] = self.rng.choice([-128, -2, 101, 127])
            msg.data = data
        elif kind == "orientation":
            info.origin.orientation.x = self.rng.choice([0.3, -0.7, 1.0])
        elif kind == "frame":
            msg.header.frame_id = self.rng.choice(["map", "base_link", "world"])
        elif kind == "origin":
            info.origin.position.x = self.rng.choice([math.nan, math.inf, 5e6, -1e7])
        else:
            msg.header.stamp.nanosec = self.rng.randrange(1_000_000_000, 2**32)

    def bad_scan(self, msg: Any) -> None:
        kind = self.rng.choice(["number", "increment", "ranges", "limits", "intensities",
                                "stamp", "nanosec"])
        if kind == "number":
            setattr(msg, self.rng.choice(["angle_min", "angle_max", "angle_increment",
                                          "range_min", "range_max", "scan_time"]),
                    self.bad_number())
        elif kind == "increment":
            msg.angle_increment = self.rng.choice([0.0, -0.0174, 3.0])
        elif kind == "ranges":
            msg.ranges = np.ones(self.rng.choice([0, 1, 100, 362, 1000]), np.float32)
        elif kind == "limits":
            msg.range_min, msg.range_max = self.rng.choice([(1.0, 0.5), (-1.0, 3.5), (2.0, 2.0)])
        elif kind == "intensities":
            msg.intensities = np.ones(self.rng.choice([1, 359, 361]), np.float32)
        elif kind == "stamp":  # far from any odometry: the scan cannot be placed
            msg.header = C.header(time.time() + self.rng.choice([-1, 1]) *
                                  self.rng.uniform(5.0, 1e6), "base_scan")
        else:
            msg.header.stamp.nanosec = self.rng.randrange(1_000_000_000, 2**32)

    def bad_joint_states(self, msg: Any) -> None:
        kind = self.rng.choice(["effort", "lengths", "nanosec"])
        if kind == "effort":
            msg.effort = np.array([self.bad_number(), 0.0])
        elif kind == "lengths":
            field = self.rng.choice(["position", "velocity", "effort"])
            setattr(msg, field, np.zeros(self.rng.choice([1, 3, 7])))
        else:
            msg.header.stamp.nanosec = self.rng.randrange(1_000_000_000, 2**32)

    def big_paths(self) -> list[tuple]:
        """Paths of 100 000 poses: a real one (refused by its size, never decoded) and
        headers that claim them (refused by the count read before decoding)."""
        n = 100_000
        real = C.serialize(C.path(np.zeros(n), np.zeros(n), np.zeros(n), time.time(), "odom"),
                           PATH)
        small = bytearray(C.serialize(self.valid("goal_path"), PATH))
        at = 4 + ((12 + struct.unpack_from("<I", small, 12)[0] + 3) & ~3)
        struct.pack_into("<I", small, at, n)
        mid = C.serialize(C.path(np.zeros(20_000), np.zeros(20_000), np.zeros(20_000),
                                 time.time(), "odom"), PATH)  # under the byte limit
        return [(self.key("goal_path"), p, self.att()) for p in (real, bytes(small), mid)]

    def samples(self, topic: str, n: int) -> Iterator[tuple]:
        """``n`` bad samples, each made when it is taken: their stamps are those of the
        moment they are sent (a stamp made long before would be an old one, refused as out
        of order before what else is wrong with it is looked at)."""
        first = self.big_paths() if topic == "goal_path" else []
        yield from first
        count = len(first)
        while count < n:
            kind = self.rng.choice(self.WIRE_KINDS + ("values",) * 4)
            sample = getattr(self, kind)(topic)
            if kind in ("garbage", "truncated") and decodes_to_something_usable(topic,
                                                                                sample[1]):
                continue  # a mutation that is still a valid sample is not a bad sample
            count += 1
            yield sample


def reported(events: list[dict[str, Any]], topic: str) -> Counter[str]:
    """Bad samples of ``topic`` that the bridge's events account for, by code (an error
    event's own, and those it or a summary says were suppressed)."""
    codes: Counter[str] = Counter()
    for e in events:
        if e.get("source") == "bridge" and e.get("topic") == topic:
            if e.get("type") == "error":
                codes[e["error"]["code"]] += 1
            if e.get("type") in ("error", "errors_suppressed"):
                codes.update(e.get("suppressed_codes", {}))
                assert sum(e.get("suppressed_codes", {}).values()) == e.get("suppressed", 0)
    return codes


def test_bad_ros2_input_against_a_real_bridge(tmp_path: Path) -> None:
    fw = load_robot("turtlebot3_burger").cmd_vel
    with bridge_stack(tmp_path, {"bridge": []}) as stack, \
            UnicycleRobot(stack.session, "/r1", TWIST, fw) as robot:
        s = stack.session
        wait_for(lambda: stack.alive("twr/r1/alive/planner"), 20, "the planner serving r1")
        pubs: dict[str, Any] = {}
        gen = BadSamples(SEED, robot.pose)
        sent: Counter[str] = Counter()
        mark = stack.events.mark()
        n_cmd = len(robot.commands)
        t_start = time.monotonic()
        forwarded: dict[str, list[bytes]] = {"map": [], "scan": []}  # on the planner's keys
        for name, got_list in forwarded.items():
            s.declare_subscriber(f"twr/r1/{name}",
                                 lambda smp, out=got_list: out.append(smp.payload.to_bytes()))
        for topic in TYPES:
            for key, payload, att in gen.samples(topic, COUNTS[topic]):
                pub = pubs.get(key)
                if pub is None:
                    pub = pubs[key] = s.declare_publisher(key, congestion_control=BLOCK)
                if att is None:
                    pub.put(payload)
                else:
                    pub.put(payload, attachment=att)
                sent[topic] += 1
        t_sent = time.monotonic() - t_start
        events = stack.events

        def accounted() -> bool:
            got = events.since(mark)
            return all(reported(got, f"/r1/{t}").total() >= sent[t] for t in TYPES)

        with contextlib.suppress(TimeoutError):  # the counts below say what is missing
            wait_for(accounted, 20, "every bad sample reported")
        time.sleep(1.2)  # a summary that is still due would show more than was sent
        got = events.since(mark)
        codes = {t: reported(got, f"/r1/{t}") for t in TYPES}
        print(f"\nsent in {t_sent:.1f} s; per input: sent, accounted for by the bridge's "
              "events, by code:")
        for t in TYPES:
            print(f"  {t:12s} {sent[t]:5d} {codes[t].total():5d}  {dict(codes[t])}")
        for t in TYPES:
            assert sent[t] >= COUNTS[t] and codes[t].total() == sent[t], (t, codes[t])
        for e in got:
            if e.get("type") == "error":
                err = e["error"]
                assert err["code"] and err["message"]
                assert err["field"] is None or err["field"] in err["message"], err
        wire = {"wrong_type", "wrong_type_hash", "bad_attachment", "bad_message"}
        assert wire | {"non_finite", "odom_jump", "odom_out_of_order", "odom_clock_jump",
                       "unknown_frame"} <= set(codes["odom"])
        assert wire | {"non_finite", "unknown_frame", "payload_too_large"} <= set(
            codes["goal_pose"])
        assert wire | {"non_finite", "unknown_frame", "payload_too_large",
                       "too_many_points"} <= set(codes["goal_path"])
        assert wire | {"non_finite"} <= set(codes["joint_states"])
        assert wire | {"non_finite", "unknown_frame"} <= set(codes["map"])
        assert wire | {"non_finite", "no_odometry"} <= set(codes["scan"])
        # Never driven, never a plan, a map or a scan, never a rebase; the bridge is alive.
        assert not [e for e in got if e.get("type") in ("plan_accepted", "goal_forwarded",
                                                         "odometry_rebased", "map_accepted",
                                                         "map_rejected")]
        assert forwarded == {"map": [], "scan": []}
        assert not any(c.v or c.omega for c in robot.commands[n_cmd:])
        bridge = stack.bridges["bridge"]
        assert bridge.alive() and stack.alive("twr/r1/alive/bridge")
        # A valid goal afterwards is driven to its end.
        x0, y0, _ = robot.pose
        mark = stack.events.mark()
        n_cmd = len(robot.commands)
        with RosNode(s, "tester", "/r1") as user:
            goal = user.publisher("goal_pose", POSE_STAMPED)
            time.sleep(0.3)  # the router has learnt the publisher
            goal.publish(user.codec.pose_stamped(x0 + 0.3, y0 + 0.1, 0.3, time.time(), "odom"))
            wait_for(lambda: stack.events.since(mark, type="goal_reached"), 20, "goal reached")
            wait_for(lambda: not robot.moving(), 2.0, "the robot at rest")
            cmds = robot.commands[n_cmd:]
            assert max(c.v for c in cmds) > 0.1 and (cmds[-1].v, cmds[-1].omega) == (0.0, 0.0)
            assert math.hypot(robot.pose[0] - x0 - 0.3, robot.pose[1] - y0 - 0.1) < 0.02
            # A good map reaches the planner, a good scan twr/r1/scan at the robot's pose.
            mark = stack.events.mark()
            ros_map = user.publisher("map", OCCUPANCY_GRID)
            ros_scan = user.publisher("scan", LASER_SCAN)
            time.sleep(0.3)
            ros_map.publish(gen.valid("map"))
            ros_scan.publish(gen.valid("scan"))
            wait_for(lambda: stack.events.since(mark, type="map_accepted"), 10, "map accepted")
            wait_for(lambda: forwarded["map"] and forwarded["scan"], 10,
                     "the map and the scan forwarded")
        msg, _ = decode(forwarded["map"][0])
        assert msg["frame_id"] == "odom" and msg["id"].startswith("ros2-map-")
        scan = decode_scan(forwarded["scan"][0])
        assert math.hypot(scan.pose[0] - robot.pose[0], scan.pose[1] - robot.pose[1]) < 0.01
        assert "Traceback" not in bridge.log()
