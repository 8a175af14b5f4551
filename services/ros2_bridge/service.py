"""The ROS 2 bridge service: a ROS 2 robot (rmw_zenoh) driven by the planner, no ROS install.

Per robot (docs/ROS2.md; ``<ns>`` is ``--ros-namespace``, ``/r1`` by default)::

    <ns>/cmd_vel        pub  geometry_msgs/Twist (or TwistStamped): the tracking law's command
    <ns>/plan           pub  nav_msgs/Path: the planned path, for RViz
    <ns>/odom           sub  nav_msgs/Odometry: the robot's measured state
    <ns>/joint_states   sub  sensor_msgs/JointState: wheel efforts, when the robot has them
    <ns>/goal_pose      sub  geometry_msgs/PoseStamped: a goal with a final heading
    <ns>/goal_path      sub  nav_msgs/Path: a chain of way-points
    <ns>/map            sub  nav_msgs/OccupancyGrid: the robot's map, for the planner
    <ns>/scan           sub  sensor_msgs/LaserScan: the robot's laser
    {prefix}/<robot>/wheels/ref     sub  the plan's references (ring channel, drained by the loop)
    {prefix}/<robot>/trajectory     sub  the plan (for <ns>/plan)
    {prefix}/<robot>/events         sub  the planner's (cancel, stop, end); pub  the bridge's
    {prefix}/<robot>/state          pub  msgpack, one per good odometry sample
    {prefix}/<robot>/map            put  the map's cells, to the planner (wire/maps.py)
    {prefix}/<robot>/scan           pub  the scans, at the odometry's pose at their stamps
    {prefix}/<robot>/plan           get  the goals, to the planner
    {prefix}/<robot>/alive/bridge   liveliness token: the robot's endpoint

The session is a client of a router (ROS's ``rmw_zenohd``, or ours): the router routes
between its clients and the robot's peers.  The per-robot logic is :mod:`.core`'s; here
the Zenoh glue, the command loop and ``main``.

Run: ``twr-ros2-bridge --robot-file turtlebot3_burger --cmd-vel-type stamped
--connect tcp/<robot>:7447``.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
import traceback
from typing import Any

import zenoh

from twr.planner.errors import PlannerError
from twr.planner.occupancy import MAX_CELLS
from twr.planner.robot import RobotParams, load_robot
from twr.services.ros2.messages import (
    JOINT_STATE,
    LASER_SCAN,
    OCCUPANCY_GRID,
    ODOMETRY,
    PATH,
    POSE_STAMPED,
    TWIST,
    TWIST_STAMPED,
    MessageError,
    check_path_size,
    joint_state_of,
    laser_scan_of,
    occupancy_grid_of,
    odometry_of,
)
from twr.services.ros2.node import RosNode, SampleInfo
from twr.services.runtime.daemon import Daemon
from twr.services.runtime.flags import EVENTS_CONGESTION, config_from_args
from twr.services.wire import JSON, MSGPACK, Keys, decode, encode

from .core import SOURCE, Command, RobotCore
from .goals import goal_of_path, goal_of_pose
from .plan_path import plan_poses
from .settings import Settings, parse_args

LOG = logging.getLogger("twr.ros2_bridge")
REF_RING = 256  # wheels/ref messages kept between two ticks (20 Hz in: plenty)
TRAJECTORY_MAX_BYTES = 64 << 20  # the planner's documents (as the monitor's limit)
GOAL_POSE_MAX_BYTES = 64 << 10  # a PoseStamped is about 100 bytes
PATH_POSE_BYTES = 200  # a generous bound of one PoseStamped in a Path (frame_id included)
MAP_MAX_BYTES = MAX_CELLS + (1 << 16)  # the planner's largest map (one byte a cell) and a header
SCAN_MAX_BYTES = 1 << 20  # 65 536 beams of ranges and intensities (float32) and a header
EXIT_ZEROS = 3  # zero twists sent at exit: the robot keeps its last command for ever
FLUSH_PERIOD = 1.0  # [s] between the summaries of rate-limited reports


class RobotLink:
    """One robot: its core, its ROS 2 node and its keys."""

    def __init__(self, service: BridgeService, rid: str) -> None:
        s, z = service.settings, service.session
        self.service = service
        self.log = service.log
        self.core = RobotCore(rid, service.robot, s, time.time())
        self.lock = threading.Lock()
        self.keys = Keys(rid, s.prefix)
        self.node = RosNode(z, s.node_name, s.namespace_of(rid), domain=s.ros_domain,
                            distro=s.ros_distro)
        self.codec = self.node.codec
        self.cmd_type = TWIST_STAMPED if s.cmd_vel_type == "stamped" else TWIST
        self.pub_cmd = self.node.publisher("cmd_vel", self.cmd_type)
        self.pub_plan = self.node.publisher("plan", PATH)
        self.topics = {name: self.node.topic(name) for name in
                       ("odom", "joint_states", "goal_pose", "goal_path", "map", "scan")}
        self.node.subscription("odom", ODOMETRY, self._on_odom, self._refused("odom"))
        self.node.subscription("joint_states", JOINT_STATE, self._on_joint_state,
                               self._refused("joint_states"))
        self.node.subscription("goal_pose", POSE_STAMPED, self._on_goal_pose,
                               self._refused("goal_pose"), max_bytes=GOAL_POSE_MAX_BYTES)
        max_poses = s.max_path_poses
        self.node.subscription("goal_path", PATH, self._on_goal_path,
                               self._refused("goal_path"),
                               max_bytes=PATH_POSE_BYTES * max_poses + 4096,
                               precheck=lambda raw: check_path_size(raw, max_poses))
        self.node.subscription("map", OCCUPANCY_GRID, self._on_map, self._refused("map"),
                               max_bytes=MAP_MAX_BYTES)
        self.node.subscription("scan", LASER_SCAN, self._on_scan, self._refused("scan"),
                               max_bytes=SCAN_MAX_BYTES)
        self.ref_sub = z.declare_subscriber(self.keys.wheels_ref,
                                            zenoh.handlers.RingChannel(REF_RING))
        self.pub_state = z.declare_publisher(self.keys.state, encoding=zenoh.Encoding(MSGPACK))
        self.pub_scan = z.declare_publisher(self.keys.scan, encoding=zenoh.Encoding(MSGPACK))
        # A map is put rarely and must arrive whole: BLOCK rather than drop it.
        self.pub_map = z.declare_publisher(self.keys.map, encoding=zenoh.Encoding(MSGPACK),
                                           congestion_control=EVENTS_CONGESTION)
        self.pub_events = z.declare_publisher(self.keys.events,
                                              encoding=zenoh.Encoding.APPLICATION_JSON,
                                              congestion_control=EVENTS_CONGESTION)
        self._subs = [z.declare_subscriber(self.keys.events, self._on_event),
                      z.declare_subscriber(self.keys.trajectory, self._on_trajectory)]
        self.token = z.liveliness().declare_token(self.keys.alive(SOURCE))

    # ------------------------------------------------------------------ out
    def publish_events(self) -> None:
        """The core's events, each with its log line (called with ``lock`` held)."""
        for ev in self.core.take_events():
            err = ev.get("error") or {}
            if ev["type"] == "error":
                self.log.warning("%s %s: %s: %s%s", self.core.id, ev.get("topic"),
                                 err.get("code"), err.get("message"),
                                 f" (+{ev['suppressed']} more)" if ev.get("suppressed") else "")
            elif ev["type"] in ("watchdog", "odometry_rebased", "errors_suppressed"):
                self.log.warning("%s %s: %s", self.core.id, ev["type"],
                                 {k: v for k, v in ev.items() if k not in ("robot", "source",
                                                                          "type", "wall")})
            else:
                self.log.info("%s %s", self.core.id, ev["type"])
            try:
                self.pub_events.put(encode(ev, JSON))
            except Exception:
                self.log.error("cannot publish a %s event:\n%s", ev["type"],
                               traceback.format_exc())

    def send(self, cmd: Command) -> None:
        if self.cmd_type == TWIST_STAMPED:
            last = self.core.odometry.last
            msg = self.codec.twist_stamped(cmd.v, cmd.omega,
                                           cmd.t if cmd.t is not None else time.time(),
                                           last.child_frame if last is not None else "")
        else:
            msg = self.codec.twist(cmd.v, cmd.omega)
        self.pub_cmd.publish(msg)

    def renew_token(self) -> None:
        """Withdraw and renew the liveliness token: the planner cancels the robot's plan and
        waits for new states (an odometry rebase, core._rebased)."""
        try:
            self.token.undeclare()
        finally:
            self.token = self.service.session.liveliness().declare_token(
                self.keys.alive(SOURCE))

    # ------------------------------------------------------------------ in
    def _refused(self, name: str) -> Any:
        """The handler of the samples the node refuses on topic ``name`` (type, hash,
        attachment, size, CDR)."""
        topic = self.topics[name]

        def on_error(exc: MessageError, _key: str) -> None:
            with self.lock:
                self.core.bad_input(topic, exc, time.time())
                self.publish_events()

        return on_error

    def _on_odom(self, msg: Any, info: SampleInfo) -> None:
        topic = self.topics["odom"]
        wall = info.received
        reset = False
        with self.lock:
            try:
                state = self.core.on_odometry(odometry_of(msg), wall, topic)
            except MessageError as exc:
                self.core.bad_input(topic, exc, wall)
                state = None
            reset, self.core.endpoint_reset = self.core.endpoint_reset, False
            self.publish_events()
        if reset:
            self.renew_token()
        if state is not None:
            self.pub_state.put(encode(state, MSGPACK))

    def _on_joint_state(self, msg: Any, info: SampleInfo) -> None:
        topic = self.topics["joint_states"]
        with self.lock:
            try:
                self.core.on_joint_state(joint_state_of(msg), info.received, topic)
            except MessageError as exc:
                self.core.bad_input(topic, exc, info.received)
            self.publish_events()

    def _on_goal_pose(self, msg: Any, info: SampleInfo) -> None:
        topic = self.topics["goal_pose"]
        with self.lock:
            try:
                goal = goal_of_pose(msg, self.core.frame)
            except MessageError as exc:
                self.core.bad_input(topic, exc, info.received)
                goal = None
            self.publish_events()
        if goal is None:
            return
        if self.service.settings.navigate:
            (x, y), theta = goal["points"][0], goal["heading"]
            dest = {"x": x, "y": y, "theta": theta, "id": goal["id"]}
            self.log.info("%s %s -> %s: (%.3f, %.3f)", self.core.id, topic, self.keys.goal, x, y)
            self.service.session.put(self.keys.goal, encode(dest, JSON))
            return
        self.service.goals.submit(self, topic, goal)

    def _on_goal_path(self, msg: Any, info: SampleInfo) -> None:
        topic = self.topics["goal_path"]
        s = self.service.settings
        with self.lock:
            try:
                goal = goal_of_path(msg, self.core.frame, self.core.robot_xy(), s.simplify,
                                    s.max_path_poses)
            except MessageError as exc:
                self.core.bad_input(topic, exc, info.received)
                goal = None
            self.publish_events()
        if goal is not None:
            self.log.info("%s %s: %d poses -> %d way-points", self.core.id, topic,
                          len(msg.poses), len(goal["points"]))
            self.service.goals.submit(self, topic, goal)

    def _on_scan(self, msg: Any, info: SampleInfo) -> None:
        topic = self.topics["scan"]
        with self.lock:
            try:
                out = self.core.on_scan(laser_scan_of(msg), info.received, topic)
            except MessageError as exc:
                self.core.bad_input(topic, exc, info.received)
                out = None
            self.publish_events()
        if out is not None:
            self.pub_scan.put(encode(out, MSGPACK))

    def _on_map(self, msg: Any, info: SampleInfo) -> None:
        topic = self.topics["map"]
        with self.lock:
            try:
                out = self.core.on_map(occupancy_grid_of(msg), info.received, topic)
            except MessageError as exc:
                self.core.bad_input(topic, exc, info.received)
                out = None
            self.publish_events()
        if out is not None:
            self.log.info("%s %s: %d x %d cells of %g m -> %s", self.core.id, topic,
                          out["width"], out["height"], out["resolution"], self.keys.map)
            self.pub_map.put(encode(out, MSGPACK))

    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            msg, _ = decode(sample.payload.to_bytes())
        except ValueError:
            return  # not ours to report: the monitor counts malformed events
        with self.lock:
            self.core.on_event(msg, time.time())
            self.publish_events()

    def _on_trajectory(self, sample: zenoh.Sample) -> None:
        s = self.service.settings
        try:
            doc, _ = decode(sample.payload.to_bytes(), max_bytes=TRAJECTORY_MAX_BYTES)
            poses = plan_poses(doc, s.plan_spacing, s.max_plan_poses)
            self.pub_plan.publish(self.codec.path(poses.x, poses.y, poses.yaw, poses.t0,
                                                  self.core.frame))
        except Exception as exc:  # the planner's document: log, never fail the callback
            self.log.warning("%s: trajectory not shown on %s: %s", self.core.id,
                             self.node.topic("plan"), exc)

    # ------------------------------------------------------------------ the loop's
    def tick(self, wall: float, flush: bool) -> None:
        with self.lock:
            sample = self.ref_sub.try_recv()
            while sample is not None:
                if sample.kind == zenoh.SampleKind.PUT:
                    self.core.on_reference(sample.payload.to_bytes(), wall)
                sample = self.ref_sub.try_recv()
            cmd = self.core.tick(wall)
            if flush:
                self.core.flush_reports(wall)
            self.publish_events()
        if cmd.publish:
            self.send(cmd)

    def close(self) -> None:
        for _ in range(EXIT_ZEROS):
            try:
                self.send(Command(0.0, 0.0, True, "idle", None, None))
            except Exception:
                self.log.debug("zero twist at exit failed", exc_info=True)
        self.node.close()
        for obj in (*self._subs, self.ref_sub, self.pub_state, self.pub_scan, self.pub_map,
                    self.pub_events, self.token):
            try:
                obj.undeclare()
            except Exception:
                self.log.debug("undeclare failed", exc_info=True)


class GoalSender:
    """Sends the goals to the planner (a get on ``plan``) from its own thread; per robot the
    newest goal waiting replaces an older one (a user who clicks twice means the second)."""

    def __init__(self, session: zenoh.Session, timeout: float, log: logging.Logger) -> None:
        self.session = session
        self.timeout = timeout
        self.log = log
        self._cond = threading.Condition()
        self._pending: dict[str, tuple[RobotLink, str, dict[str, Any]]] = {}
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="twr-bridge-goals", daemon=True)
        self._thread.start()

    def submit(self, link: RobotLink, topic: str, goal: dict[str, Any]) -> None:
        with self._cond:
            old = self._pending.get(link.core.id)
            if old is not None:
                self.log.info("%s: goal %s replaced by %s before it was sent", link.core.id,
                              old[2]["id"], goal["id"])
            self._pending[link.core.id] = (link, topic, goal)
            self._cond.notify()

    def close(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(timeout=self.timeout + 1.0)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._pending and not self._stop:
                    self._cond.wait()
                if self._stop:
                    return
                _, (link, topic, goal) = self._pending.popitem()
            try:
                self._send(link, topic, goal)
            except Exception:
                self.log.error("goal %s failed:\n%s", goal.get("id"), traceback.format_exc())

    def _send(self, link: RobotLink, topic: str, goal: dict[str, Any]) -> None:
        body: dict[str, Any] | None = None
        for reply in self.session.get(link.keys.plan, payload=encode(goal, JSON),
                                      timeout=self.timeout):
            if reply.ok is not None:
                summary, _ = decode(reply.ok.payload.to_bytes())
                body = {"type": "goal_forwarded", "topic": topic, "id": goal["id"],
                        "points": len(goal["points"]),
                        "plan_id": summary.get("plan_id") if isinstance(summary, dict) else None,
                        "duration": summary.get("duration") if isinstance(summary, dict)
                        else None}
            else:
                try:
                    err, _ = decode(reply.err.payload.to_bytes())
                except ValueError:
                    err = {}
                error = err.get("error") if isinstance(err, dict) else None
                body = {"type": "error", "topic": topic, "id": goal["id"],
                        "error": error if isinstance(error, dict) else
                        {"code": "planner_error", "message": str(err), "field": None}}
            break
        if body is None:
            body = {"type": "error", "topic": topic, "id": goal["id"], "error": {
                "code": "no_reply", "field": None, "message":
                f"no planner answered {link.keys.plan} within {self.timeout:g} s"}}
        with link.lock:
            link.core.emit(body, time.time())
            link.publish_events()


class BridgeService:
    """Every robot of the process and the command loop."""

    def __init__(self, session: zenoh.Session, robot: RobotParams, settings: Settings,
                 log: logging.Logger | None = None) -> None:
        self.session = session
        self.robot = robot
        self.settings = settings
        self.log = log or LOG
        self.links: list[RobotLink] = []
        self.goals = GoalSender(session, settings.goal_timeout, self.log)

    def __enter__(self) -> BridgeService:
        try:
            for rid in self.settings.robot_ids:
                self.links.append(RobotLink(self, rid))
        except BaseException:
            self.close()
            raise
        s = self.settings
        for link in self.links:
            self.log.info("bridge for %s: %s (%s) out, %s in; ROS 2 %s, domain %d, frame %r",
                          link.core.id, link.pub_cmd.topic, link.cmd_type,
                          link.topics["odom"], s.ros_distro, s.ros_domain, link.core.frame)
        self.log.info("bridge ready")
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.goals.close()
        for link in self.links:
            link.close()
        self.links.clear()

    def run(self, stop: threading.Event) -> None:
        """The command loop: every robot's tick at ``cmd_rate`` until ``stop``."""
        period = 1.0 / self.settings.cmd_rate
        next_tick = time.monotonic()
        next_flush = next_tick + FLUSH_PERIOD
        while True:
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay < -period:  # fell behind (suspended?): no burst of commands
                next_tick = time.monotonic()
                delay = 0.0
            if stop.wait(max(0.0, delay)):
                return
            wall, mono = time.time(), time.monotonic()
            flush = mono >= next_flush
            if flush:
                next_flush = mono + FLUSH_PERIOD
            for link in self.links:
                try:
                    link.tick(wall, flush)
                except Exception:
                    self.log.error("tick of %s failed:\n%s", link.core.id,
                                   traceback.format_exc())


def main(argv: list[str] | None = None) -> int:
    args, settings = parse_args(argv)
    with Daemon(LOG, args.log_level) as daemon:
        try:
            robot = load_robot(settings.robot_file)
        except PlannerError as exc:
            LOG.error("bad robot file: %s", exc)
            return 2
        conf = config_from_args(args, retry_connect=True)
        daemon.freeze()
        with (daemon.open_session(conf) as session,
              BridgeService(session, robot, settings, LOG) as service):
            daemon.freeze()
            service.run(daemon.stop)
    LOG.info("bridge stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
