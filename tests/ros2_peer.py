"""A ROS 2 peer for the system tests: ROBOTIS's zenoh-ros2-sdk (an rmw_zenoh client in Python
that nobody here wrote), run as its own process.

    python tests/ros2_peer.py --port P [--sub /r1/cmd_vel=geometry_msgs/msg/Twist ...]
        [--goal X,Y,YAW ...] [--goal-topic /r1/goal_pose] [--goal-frame odom]
        [--path X,Y;X,Y;... ] [--path-topic /r1/goal_path]
        [--twist V,W] [--twist-topic /r1/cmd_vel] [--twist-type twist|stamped]
        [--period 0.2] [--seconds 5]

``--twist`` publishes that velocity command every ``--period`` until the end (a teleop).

Prints one JSON line per event (``{"ev": "ready"}``, ``{"ev": "got", "topic", ...}``,
``{"ev": "published", ...}``).  Offline: the SDK reads the message definitions that the ROS 2
wheels ship (``<venv>/share/<pkg>/msg``) and computes the type hashes itself; it is a client of
the router at 127.0.0.1:P with multicast scouting off.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time

os.environ["ZENOH_CONFIG_OVERRIDE"] = 'mode="client";scouting/multicast/enabled=false'

import zenoh_ros2_sdk._cache as sdk_cache  # noqa: E402
import zenoh_ros2_sdk.message_registry as sdk_registry  # noqa: E402
from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber, ZenohSession  # noqa: E402

_LOCK = threading.Lock()


def emit(**kw: object) -> None:
    with _LOCK:
        print(json.dumps(kw), flush=True)


def _offline(*_a: object, **_k: object) -> None:
    raise RuntimeError("offline: the SDK must not clone message repositories")


def summary(msg: object) -> dict:
    """A few fields of the message types the tests use."""
    if hasattr(msg, "poses"):
        pts = [[p.pose.position.x, p.pose.position.y] for p in msg.poses]
        return {"frame": msg.header.frame_id, "n": len(pts), "first": pts[:1], "last": pts[-1:]}
    if hasattr(msg, "child_frame_id"):  # nav_msgs/Odometry
        p, tw = msg.pose.pose.position, msg.twist.twist
        return {"frame": msg.header.frame_id, "child": msg.child_frame_id, "x": p.x, "y": p.y,
                "v": tw.linear.x, "omega": tw.angular.z,
                "stamp": msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec}
    tw = getattr(msg, "twist", msg)
    if hasattr(tw, "linear"):
        return {"v": tw.linear.x, "omega": tw.angular.z}
    return {"type": type(msg).__name__}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--sub", action="append", default=[], metavar="TOPIC=TYPE")
    ap.add_argument("--goal", action="append", default=[], metavar="X,Y,YAW")
    ap.add_argument("--goal-topic", default="/r1/goal_pose")
    ap.add_argument("--goal-frame", default="odom")
    ap.add_argument("--path", default=None, metavar="X,Y;X,Y;...")
    ap.add_argument("--path-topic", default="/r1/goal_path")
    ap.add_argument("--twist", default=None, metavar="V,W")
    ap.add_argument("--twist-topic", default="/r1/cmd_vel")
    ap.add_argument("--twist-type", choices=["twist", "stamped"], default="twist")
    ap.add_argument("--period", type=float, default=0.2)
    ap.add_argument("--repeat", type=int, default=1, help="times each goal is published")
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args()
    sdk_cache.clone_to_cache = _offline
    sdk_registry.clone_to_cache = _offline
    sdk_registry.get_registry(os.path.join(sys.prefix, "share"))
    session = ZenohSession.get_instance("127.0.0.1", args.port)  # first: a process singleton
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    entities = []
    for spec in args.sub:
        topic, _, ros_type = spec.partition("=")

        def on_msg(msg: object, topic: str = topic) -> None:
            emit(ev="got", topic=topic, **summary(msg))

        entities.append(ROS2Subscriber(topic, ros_type, on_msg, router_port=args.port,
                                       node_name="sdk_" + topic.strip("/").replace("/", "_")))
    S = session.store.types

    def header(frame: str):
        now = time.time_ns()
        return S["std_msgs/msg/Header"](stamp=S["builtin_interfaces/msg/Time"](
            sec=now // 10**9, nanosec=now % 10**9), frame_id=frame)

    def pose(x: float, y: float, yaw: float):
        import math
        return S["geometry_msgs/msg/Pose"](
            position=S["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=S["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                           w=math.cos(yaw / 2)))

    goal_pub = path_pub = twist_pub = None
    if args.twist:
        twist_type = ("geometry_msgs/msg/TwistStamped" if args.twist_type == "stamped"
                      else "geometry_msgs/msg/Twist")
        twist_pub = ROS2Publisher(args.twist_topic, twist_type, router_port=args.port,
                                  node_name="sdk_teleop")
        entities.append(twist_pub)
    if args.goal:
        goal_pub = ROS2Publisher(args.goal_topic, "geometry_msgs/msg/PoseStamped",
                                 router_port=args.port, node_name="sdk_goal")
        entities.append(goal_pub)
    if args.path:
        path_pub = ROS2Publisher(args.path_topic, "nav_msgs/msg/Path", router_port=args.port,
                                 node_name="sdk_path")
        entities.append(path_pub)
    emit(ev="ready", hashes={type(e).__name__ + ":" + e.topic: e.type_hash for e in entities})
    t_end = time.monotonic() + args.seconds
    stop.wait(0.5)  # let the router learn our declarations
    for spec in args.goal:
        x, y, yaw = (float(v) for v in spec.split(","))
        for _ in range(args.repeat):
            goal_pub.publish(header=header(args.goal_frame), pose=pose(x, y, yaw))
            emit(ev="published", topic=args.goal_topic, x=x, y=y, yaw=yaw)
            if stop.wait(args.period):
                break
    if path_pub is not None:
        pts = [tuple(float(v) for v in p.split(",")) for p in args.path.split(";")]
        poses = [S["geometry_msgs/msg/PoseStamped"](header=header(args.goal_frame),
                                                    pose=pose(x, y, 0.0)) for x, y in pts]
        path_pub.publish(header=header(args.goal_frame), poses=poses)
        emit(ev="published", topic=args.path_topic, n=len(poses))
    if twist_pub is not None:
        v, w = (float(x) for x in args.twist.split(","))
        twist = S["geometry_msgs/msg/Twist"](
            linear=S["geometry_msgs/msg/Vector3"](x=v, y=0.0, z=0.0),
            angular=S["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=w))
        sent = 0
        while time.monotonic() < t_end:
            if args.twist_type == "stamped":
                twist_pub.publish(header=header("base_footprint"), twist=twist)
            else:
                twist_pub.publish(linear=twist.linear, angular=twist.angular)
            sent += 1
            if sent == 1:
                emit(ev="published", topic=args.twist_topic, v=v, omega=w)
            if stop.wait(args.period):
                break
        emit(ev="twists", topic=args.twist_topic, count=sent)
    stop.wait(max(0.0, t_end - time.monotonic()))
    for e in entities:
        e.close()
    session.close()
    emit(ev="closed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
