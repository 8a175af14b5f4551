"""``twr record``: a run as a rosbag2 in MCAP storage, which opens in the tools robotics people
already use (``ros2 bag``, Foxglove Studio, rosbags' readers).

Per robot, in its ROS namespace (``/{robot}`` by default, as the bridge's):

    <ns>/cmd_vel        geometry_msgs/msg/Twist (TwistStamped with --cmd-vel-type stamped)
    <ns>/odom           nav_msgs/msg/Odometry
    <ns>/plan           nav_msgs/msg/Path
    <ns>/joint_states   sensor_msgs/msg/JointState
    <ns>/goal_pose      geometry_msgs/msg/PoseStamped
    <ns>/goal_path      nav_msgs/msg/Path
    <ns>/twr/events     std_msgs/msg/String: every twr event of the robot, as JSON
    <ns>/twr/plan_metrics  std_msgs/msg/String: the monitor's record of each plan once it has
                        ended (docs/WIRE.md ``metrics/plans/<id>``), as JSON

Samples are stored as received (CDR), stamped with their time of receipt (as ``ros2 bag
record`` does).  The recorder is a ROS 2 node (``twr_record``) on a Zenoh client session;
it stops on SIGINT / SIGTERM or after ``--duration`` and then closes the bag.

    twr record --robot r1 --out run1 [--duration 60]
"""

from __future__ import annotations

import argparse
import json
import logging
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import StoragePlugin, Writer

from twr.services import wire
from twr.services.ros2.messages import (
    JOINT_STATE,
    ODOMETRY,
    PATH,
    POSE_STAMPED,
    TWIST,
    TWIST_STAMPED,
    codec,
)
from twr.services.ros2.names import DEFAULT_DISTRO, DEFAULT_DOMAIN, DISTROS
from twr.services.ros2.node import RosNode
from twr.services.runtime.daemon import Daemon
from twr.services.runtime.flags import add_zenoh_args, config_from_args

LOG = logging.getLogger("twr.record")
STRING = "std_msgs/msg/String"
# A plan's record is complete once the monitor has taken the end event and the last states.
METRICS_DELAY = 1.5  # [s]
END_EVENTS = ("goal_reached", "stopped", "plan_cancelled", "watchdog")


@dataclass(frozen=True)
class RecordSettings:
    robots: tuple[str, ...] = ("r1",)
    out: str = "twr-run"
    duration: float | None = None
    namespace: str = "/{robot}"
    domain: int = DEFAULT_DOMAIN
    distro: str = DEFAULT_DISTRO
    cmd_vel_type: str = TWIST
    prefix: str = wire.DEFAULT_PREFIX


class BagWriter:
    """The bag, written from one thread (rosbags' writer is not thread-safe): samples from
    Zenoh callbacks are queued."""

    def __init__(self, path: Path, distro: str) -> None:
        self.codec = codec(distro)
        self._writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self._queue: queue.Queue = queue.Queue()
        self.counts: dict[str, int] = {}
        self._thread = threading.Thread(target=self._loop, name="twr-record", daemon=True)
        self._thread.start()

    def add(self, topic: str, ros_type: str, data: bytes, stamp_ns: int) -> None:
        self._queue.put((topic, ros_type, data, stamp_ns))

    def add_json(self, topic: str, value: Any) -> None:
        msg = self.codec.types[STRING](data=json.dumps(value, allow_nan=False, default=str))
        self.add(topic, STRING, self.codec.serialize(msg, STRING), time.time_ns())

    def _loop(self) -> None:
        while (item := self._queue.get()) is not None:
            topic, ros_type, data, stamp = item
            conn = self._connections.get(topic)
            if conn is None:
                conn = self._writer.add_connection(topic, ros_type,
                                                   typestore=self.codec.store)
                self._connections[topic] = conn
            self._writer.write(conn, stamp, data)
            self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=10.0)
        self._writer.close()


class Recorder:
    """The subscriptions of every robot, feeding one :class:`BagWriter`."""

    def __init__(self, session: Any, settings: RecordSettings, bag: BagWriter) -> None:
        self.session, self.settings, self.bag = session, settings, bag
        self._nodes: list[RosNode] = []
        self._subs: list[Any] = []
        self._timers: list[threading.Timer] = []
        self._stopped = threading.Event()
        topics = (("cmd_vel", settings.cmd_vel_type), ("odom", ODOMETRY), ("plan", PATH),
                  ("joint_states", JOINT_STATE), ("goal_pose", POSE_STAMPED),
                  ("goal_path", PATH))
        for robot in settings.robots:
            node = RosNode(session, "twr_record", settings.namespace.format(robot=robot),
                           domain=settings.domain, distro=settings.distro)
            self._nodes.append(node)
            for name, ros_type in topics:
                topic = node.topic(name)
                node.subscription(name, ros_type, self._on_ros(topic, ros_type),
                                  self._on_bad(topic))
            keys = wire.Keys(robot, settings.prefix)
            ns = node.topic("twr")
            self._subs.append(session.declare_subscriber(
                keys.events, self._on_event(robot, f"{ns}/events", f"{ns}/plan_metrics")))

    def _on_ros(self, topic: str, ros_type: str) -> Any:
        def callback(msg: Any, info: Any) -> None:
            self.bag.add(topic, ros_type, self.bag.codec.serialize(msg, ros_type),
                         int(info.received * 1e9))
        return callback

    def _on_bad(self, topic: str) -> Any:
        def on_error(exc: Any, key: str) -> None:
            LOG.warning("not recorded on %s (%s): %s", topic, exc.code, exc.message)
        return on_error

    def _on_event(self, robot: str, events_topic: str, metrics_topic: str) -> Any:
        def callback(sample: Any) -> None:
            try:
                msg, _ = wire.decode(sample.payload.to_bytes())
            except wire.DecodeError:
                return
            if not isinstance(msg, dict):
                return
            self.bag.add_json(events_topic, msg)
            plan_id = msg.get("plan_id")
            replaced = msg.get("replaces") if msg.get("type") == "plan_accepted" else None
            for ended in ([plan_id] if msg.get("type") in END_EVENTS else []) + (
                    [replaced] if replaced else []):
                if isinstance(ended, str) and not self._stopped.is_set():
                    timer = threading.Timer(METRICS_DELAY, self._record_metrics,
                                            (robot, ended, metrics_topic))
                    timer.daemon = True
                    self._timers.append(timer)
                    timer.start()
        return callback

    def _record_metrics(self, robot: str, plan_id: str, topic: str) -> None:
        key = f"{wire.Keys(robot, self.settings.prefix).metrics}/plans/{plan_id}"
        try:
            for reply in self.session.get(key, timeout=3.0):
                if reply.ok is not None:
                    value, _ = wire.decode(reply.ok.payload.to_bytes())
                    value.pop("series", None)  # the bag has the samples themselves
                    self.bag.add_json(topic, value)
                    return
            LOG.warning("no metrics for plan %s (is the monitor running?)", plan_id)
        except Exception as exc:  # the session may be closing
            LOG.warning("metrics of plan %s not recorded: %s", plan_id, exc)

    def close(self) -> None:
        self._stopped.set()
        for t in self._timers:
            t.join(timeout=METRICS_DELAY + 4.0)
        for sub in self._subs:
            sub.undeclare()
        for node in self._nodes:
            node.close()


def add_record_arguments(p: argparse.ArgumentParser) -> None:
    d = RecordSettings()
    p.add_argument("--robot", action="append", default=None, metavar="ID",
                   help="robot id to record (repeatable; default r1)")
    p.add_argument("--out", default=d.out, metavar="DIR",
                   help=f"the bag to write (a rosbag2 directory; default {d.out})")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after this many seconds (default: at SIGINT / SIGTERM)")
    p.add_argument("--ros-namespace", dest="namespace", default=d.namespace, metavar="TEMPLATE",
                   help=f"ROS namespace of a robot (default {d.namespace!r})")
    p.add_argument("--ros-domain", type=int, default=d.domain, metavar="ID")
    p.add_argument("--ros-distro", choices=DISTROS, default=d.distro)
    p.add_argument("--cmd-vel-type", choices=("twist", "stamped"), default="twist",
                   help="geometry_msgs/msg/Twist (default) or TwistStamped")
    p.add_argument("--prefix", default=d.prefix, help="twr key prefix (default twr)")


def settings_from_args(args: argparse.Namespace) -> RecordSettings:
    return RecordSettings(
        robots=tuple(args.robot or ["r1"]), out=args.out, duration=args.duration,
        namespace=args.namespace, domain=args.ros_domain, distro=args.ros_distro,
        cmd_vel_type=TWIST_STAMPED if args.cmd_vel_type == "stamped" else TWIST,
        prefix=args.prefix)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="twr record", description=__doc__.splitlines()[0])
    add_record_arguments(p)
    add_zenoh_args(p, mode_flags=("--zenoh-mode",))
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    settings = settings_from_args(args)
    out = Path(settings.out)
    if out.exists():
        print(f"twr record: {out} exists; the bag is a new directory", flush=True)
        return 2
    with Daemon(LOG, "INFO") as daemon:
        conf = config_from_args(args, retry_connect=True)
        with daemon.open_session(conf) as session:
            record(session, settings, out, daemon.stop)
    return 0


def record(session: Any, settings: RecordSettings, out: Path, stop: threading.Event) -> None:
    """Record until ``stop`` is set (or ``settings.duration`` has passed)."""
    bag = BagWriter(out, settings.distro)
    recorder = Recorder(session, settings, bag)
    print(f"twr record: recording {', '.join(settings.robots)} to {out}", flush=True)
    stop.wait(settings.duration)
    recorder.close()
    bag.close()
    counts = ", ".join(f"{t} {n}" for t, n in sorted(bag.counts.items()))
    print(f"twr record: wrote {out}: {counts or 'nothing'}", flush=True)
