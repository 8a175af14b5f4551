"""The simulated robot as a ROS 2 robot: ``twr-simulator --ros2`` (TurtleBot3-like).

Per robot, a ROS 2 node ``twr_simulator`` in namespace ``/<robot>`` (``--ros-namespace``) on
the simulator's Zenoh client session, in rmw_zenoh's format (:class:`twr.services.ros2.node.
RosNode`):

- subscribes ``cmd_vel`` (geometry_msgs/msg/Twist, or TwistStamped with ``--cmd-vel-type
  stamped``), which drives the robot through its base's firmware (:mod:`.firmware`);
- publishes ``odom`` (nav_msgs/msg/Odometry: frame ``odom``, child ``base_footprint``, the
  axle centre's pose and the body twist) and ``joint_states`` (sensor_msgs/msg/JointState:
  ``wheel_left_joint``, ``wheel_right_joint``; position [rad], velocity [rad/s], effort = the
  applied motor torque [N m]) at ``--odom-rate`` Hz, stamped in ROS time: the wall clock at
  the start plus the sim time (:meth:`.pacing.Pacer.unix_time`);
- with a laser (``--map``, ``--scan-rate``), ``scan`` (sensor_msgs/msg/LaserScan, frame
  ``base_scan``, the laser at the axle centre) at the scan rate, stamped the same way.

It neither reads ``wheels/ref`` nor publishes twr ``state`` (a bridge makes states of the
odometry, and twr scans of the ROS scans); it holds ``twr/<robot>/alive/simulator`` and puts
an ``error`` event on ``twr/<robot>/events`` for a cmd_vel sample it refuses (wrong type or
hash, no valid attachment, malformed CDR, a non-finite number: the last valid command holds)
and a ``collision`` event for each contact episode with the map's obstacles.  ROS mode runs
at real time (``--time-scale 1``): ROS stamps are wall-clock times.  docs/ROS2.md.
"""

from __future__ import annotations

import argparse
import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from twr.planner.occupancy import OccupancyGrid
from twr.planner.robot import RobotParams
from twr.services import wire
from twr.services.ros2.messages import (
    JOINT_STATE,
    LASER_SCAN,
    ODOMETRY,
    TWIST,
    TWIST_STAMPED,
    MessageError,
    twist_of,
)
from twr.services.ros2.names import (
    DEFAULT_DISTRO,
    DEFAULT_DOMAIN,
    DISTROS,
    MAX_DOMAIN,
    validate_name,
)
from twr.services.ros2.node import RosNode, RosPublisher, SampleInfo
from twr.services.runtime.daemon import Daemon

from .events import SOURCE, EventSender, collision_event, event_sender
from .firmware import CommandError
from .pacing import Pacer
from .simulation import SimOptions, Simulation

LOG = logging.getLogger("twr.simulator")
NODE_NAME = "twr_simulator"
CMD_VEL_TYPES = {"twist": TWIST, "stamped": TWIST_STAMPED}
ODOM_FRAME = "odom"
BASE_FRAME = "base_footprint"
JOINT_FRAME = "base_link"  # the frame of a TurtleBot3's joint_states
JOINTS = ("wheel_left_joint", "wheel_right_joint")  # a TurtleBot3's order: left first
# At most one error event per robot and error code per this many wall seconds: a publisher
# of the wrong type at 20 Hz must not flood the events key; the next event of that code says
# how many samples were refused meanwhile (``suppressed``).
ERROR_EVENT_PERIOD = 1.0
ERROR_QUEUE = 256  # refused samples waiting for the loop (beyond: the oldest are dropped)


@dataclass(frozen=True)
class RosOptions:
    """The ROS 2 face of the simulated robots (``--ros-*`` flags)."""

    namespace: str = "/{robot}"  # template; {robot} is the robot id
    domain: int = DEFAULT_DOMAIN
    distro: str = DEFAULT_DISTRO
    cmd_vel_type: str = "twist"  # a key of CMD_VEL_TYPES
    odom_rate: float = 20.0  # [Hz] odom and joint_states (a TurtleBot3: about 20 Hz)

    def namespace_of(self, robot: str) -> str:
        return validate_name(self.namespace.format(robot=robot), "--ros-namespace")


def add_ros2_args(ap: argparse.ArgumentParser) -> None:
    """The flags of ROS mode; their values are checked by :func:`ros2_options`."""
    g = ap.add_argument_group("ROS 2 (a TurtleBot3-like robot on cmd_vel, odom, joint_states)")
    g.add_argument("--ros2", action="store_true",
                   help="take only ROS cmd_vel, publish only ROS odom and joint_states "
                   "(rmw_zenoh); needs a robot file with a [cmd_vel] table")
    g.add_argument("--ros-namespace", default=None, metavar="TEMPLATE",
                   help="namespace of each robot's node; {robot} is its id (default /{robot})")
    g.add_argument("--ros-domain", type=int, default=None, metavar="ID",
                   help=f"ROS domain id 0..{MAX_DOMAIN} (default {DEFAULT_DOMAIN})")
    g.add_argument("--ros-distro", choices=DISTROS, default=None,
                   help=f"ROS distribution of the wire format (default {DEFAULT_DISTRO})")
    g.add_argument("--cmd-vel-type", choices=sorted(CMD_VEL_TYPES), default=None,
                   help="geometry_msgs Twist or TwistStamped (default twist)")
    g.add_argument("--odom-rate", type=float, default=None, metavar="HZ",
                   help="odom and joint_states rate (default 20)")


_ROS_FLAGS = ("ros_namespace", "ros_domain", "ros_distro", "cmd_vel_type", "odom_rate")


def ros2_options(args: argparse.Namespace, robot_ids: tuple[str, ...]) -> RosOptions | None:
    """The ROS options of the command line (None without ``--ros2``); a ValueError names the
    flag of a bad value."""
    given = [f for f in _ROS_FLAGS if getattr(args, f) is not None]
    if not args.ros2:
        if given:
            raise ValueError(f"--{given[0].replace('_', '-')} needs --ros2")
        return None
    if args.time_scale != 1.0:
        raise ValueError("--ros2 runs at real time (ROS stamps are wall-clock times and ROS "
                         f"nodes wait in wall time): --time-scale must be 1, got "
                         f"{args.time_scale or 'max'}")
    d = RosOptions()
    opts = RosOptions(
        namespace=d.namespace if args.ros_namespace is None else args.ros_namespace,
        domain=d.domain if args.ros_domain is None else args.ros_domain,
        distro=args.ros_distro or d.distro,
        cmd_vel_type=args.cmd_vel_type or d.cmd_vel_type,
        odom_rate=d.odom_rate if args.odom_rate is None else args.odom_rate,
    )
    if not 0 <= opts.domain <= MAX_DOMAIN:
        raise ValueError(f"--ros-domain must be in 0..{MAX_DOMAIN}, got {opts.domain}")
    if not (opts.odom_rate > 0.0 and opts.odom_rate <= args.physics_rate):
        raise ValueError(f"--odom-rate must be in (0, --physics-rate {args.physics_rate:g}], "
                         f"got {opts.odom_rate:g}")
    try:
        spaces = [opts.namespace_of(r) for r in robot_ids]
    except (KeyError, IndexError) as exc:
        raise ValueError(f"--ros-namespace {opts.namespace!r}: only {{robot}} may be "
                         f"substituted ({exc!r})") from exc
    if len(set(spaces)) != len(spaces):
        raise ValueError(f"--ros-namespace {opts.namespace!r} gives robots the same namespace "
                         f"({spaces}): put {{robot}} in it")
    return opts


class _CmdVelInbox:
    """cmd_vel samples from the subscriptions' callbacks (Zenoh's threads) to the step loop.

    The newest valid command of each robot is one tuple, replaced by the callback and taken
    by identity in the loop (a single reference assignment: no lock, and a command is applied
    once).  Refused samples wait in a bounded queue for the loop to report them."""

    def __init__(self, n: int) -> None:
        self.latest: list[tuple[float, float] | None] = [None] * n
        self.refused: collections.deque[tuple[int, str, str, str | None, str]] = (
            collections.deque(maxlen=ERROR_QUEUE))

    def callbacks(self, i: int, ros_type: str) -> tuple[Callable[[Any, SampleInfo], None],
                                                       Callable[[MessageError, str], None]]:
        def on_msg(msg: Any, info: SampleInfo) -> None:
            try:
                self.latest[i] = twist_of(msg, ros_type)
            except MessageError as exc:  # a NaN or an infinity: refused, the last one holds
                on_error(exc, info.key)

        def on_error(exc: MessageError, key: str) -> None:
            self.refused.append((i, exc.code, exc.message, exc.field, key))

        return on_msg, on_error


@dataclass
class _RobotIO:
    """One robot's ROS node and publishers."""

    node: RosNode
    odom: RosPublisher
    joints: RosPublisher
    scan: RosPublisher | None = None


def run(opts: SimOptions, ros: RosOptions, robot: RobotParams, prefix: str,
        conf: zenoh.Config, daemon: Daemon, grid: OccupancyGrid | None = None,
        map_file: str | None = None) -> int:
    """Run ROS mode until ``daemon.stop`` is set.

    A robot without a ``[cmd_vel]`` table is refused (RobotParamsError, field ``cmd_vel``,
    from the firmware): rather than a base without clamps, which would let a bridge that
    ignores the firmware's limits pass its tests, the robot file is their only home."""
    keys = [wire.Keys(rid, prefix) for rid in opts.robot_ids]
    sim = Simulation(robot, opts, grid)
    line = sim.describe_world(map_file)
    if line:
        print(line, flush=True)
    ros_type = CMD_VEL_TYPES[ros.cmd_vel_type]
    io: list[_RobotIO] = []
    try:
        with daemon.open_session(conf) as session:
            inbox = _CmdVelInbox(len(keys))
            for i, rid in enumerate(opts.robot_ids):
                node = RosNode(session, NODE_NAME, ros.namespace_of(rid), domain=ros.domain,
                               distro=ros.distro)
                io.append(_RobotIO(node, node.publisher("odom", ODOMETRY),
                                   node.publisher("joint_states", JOINT_STATE),
                                   node.publisher("scan", LASER_SCAN) if sim.lasers else None))
                node.subscription("cmd_vel", ros_type, *inbox.callbacks(i, ros_type))
            tokens = [session.liveliness().declare_token(k.alive(SOURCE)) for k in keys]
            event = event_sender(session, keys, lambda: sim.t)

            stride = max(1, round(opts.physics_rate / ros.odom_rate))
            print(f"twr-simulator: ROS 2 mode, {len(keys)} robot(s) "
                  f"{[n.node.namespace for n in io]}, cmd_vel {ros_type}, odom and "
                  f"joint_states at {opts.physics_rate / stride:g} Hz, domain {ros.domain}, "
                  f"{ros.distro}; ready", flush=True)
            daemon.freeze()
            try:
                _loop(sim, io, inbox, stride, event, daemon.stop)
            finally:
                for r in io:
                    r.node.close()
            del tokens  # undeclared when the session closes
    finally:
        sim.close()
    print("twr-simulator: stopped", flush=True)
    return 0


def _loop(sim: Simulation, io: list[_RobotIO], inbox: _CmdVelInbox, stride: int,
          event: EventSender, stop: threading.Event) -> None:
    """Step at real time: apply new commands, control, publish every ``stride`` steps."""
    pacer = Pacer(sim.dt, 1.0)
    dt = sim.dt
    firmwares, bodies, commands, measured = sim.firmwares, sim.bodies, sim.commands, sim.measured
    latest = inbox.latest
    taken: list[tuple[float, float] | None] = [None] * len(firmwares)
    geometry = sim.opts.laser.geometry() if sim.opts.laser is not None else None
    reported: dict[tuple[int, str], float] = {}  # (robot, code) -> monotonic of the last event
    suppressed: dict[tuple[int, str], int] = {}
    while not stop.is_set():
        for i, fw in enumerate(firmwares):
            cmd = latest[i]
            if cmd is not taken[i]:
                taken[i] = cmd
                try:
                    fw.command(cmd[0], cmd[1])
                except CommandError as exc:  # twist_of refuses these first: a second guard
                    inbox.refused.append((i, exc.code, exc.message, exc.field,
                                          io[i].node.topic("cmd_vel")))
        while inbox.refused:  # rare: report what was refused, one event per code and second
            i, code, message, fld, key = inbox.refused.popleft()
            now = time.monotonic()
            last = reported.get((i, code))
            if last is not None and now - last < ERROR_EVENT_PERIOD:
                suppressed[(i, code)] = suppressed.get((i, code), 0) + 1
                continue
            reported[(i, code)] = now
            LOG.warning("%s: refused cmd_vel sample on %s: %s", io[i].node.namespace, key,
                        message)
            event(i, {"type": "error", "topic": io[i].node.topic("cmd_vel"), "key": key,
                      "suppressed": suppressed.pop((i, code), 0),
                      "error": wire.error_body(code, message, fld)["error"]})
        sim.control()
        k = sim.steps
        if k % stride == 0:
            stamp = pacer.unix_time(k * dt)
            for i, r in enumerate(io):
                codec = r.node.codec
                x, y, yaw, v, omega = bodies[i].pose_twist()
                r.odom.publish(codec.odometry(x, y, yaw, v, omega, stamp, ODOM_FRAME,
                                              BASE_FRAME))
                q_r, q_l = bodies[i].wheel_angles()
                qd = measured[i]
                cmd = commands[i]
                assert cmd is not None  # set by control()
                tau = cmd.tau
                r.joints.publish(codec.joint_state(JOINTS, (q_l, q_r), (qd[1], qd[0]),
                                                   (tau[1], tau[0]), stamp, JOINT_FRAME))
        for i in sim.scans_due():
            laser = sim.opts.laser
            scan_pub = io[i].scan
            assert laser is not None and scan_pub is not None
            ranges, _ = sim.scan(i)
            scan_pub.publish(io[i].node.codec.laser_scan(
                geometry, ranges, pacer.unix_time(k * dt), laser.frame_id))
        sim.advance()
        for c in sim.take_collisions():  # rare: the start of a contact episode
            LOG.info("%s: collision at t=%.3f, pose (%.3f, %.3f), contact (%.3f, %.3f) on %s",
                     io[c.index].node.namespace, c.t, c.pose[0], c.pose[1], c.point[0],
                     c.point[1], c.link)
            event(c.index, collision_event(c, None))  # the plan is the bridge's to know
        pacer.wait(sim.steps)
