"""The settings of a bridge process and the command line that makes them
(``twr-ros2-bridge``).

The defaults are the dataclass field defaults; the parser shows and uses them.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass, field

from twr.services.ros2.names import DEFAULT_DISTRO, DEFAULT_DOMAIN, DISTROS, MAX_DOMAIN
from twr.services.ros2.names import validate_name as validate_ros_name
from twr.services.runtime.daemon import add_daemon_args, non_negative, positive
from twr.services.runtime.flags import add_zenoh_args
from twr.services.wire import DEFAULT_PREFIX, WILDCARD_CHARS

from .tracking import Gains

CMD_VEL_TYPES = ("twist", "stamped")


@dataclass(frozen=True)
class OdomChecks:
    """When two odometry samples are inconsistent (docs/ROS2.md, "Bad input").

    A pose step is a jump when it is longer than ``speed_factor`` times the robot's top
    speed over the samples' stamp difference plus ``step_margin`` (or turns more than
    ``speed_factor`` times the top rotation speed plus ``yaw_margin``); the stamps are a
    clock jump when they advance more than the receipt times by ``clock_tolerance``
    (samples that arrive late lag them, and are not one).  ``rebase_samples`` consistent
    samples in a row after a jump are the robot's odometry from then on (it was reset)."""

    speed_factor: float = 2.0
    step_margin: float = 0.05  # [m]
    yaw_margin: float = 0.2  # [rad]
    clock_tolerance: float = 0.5  # [s]
    rebase_samples: int = 5


@dataclass(frozen=True)
class Settings:
    """One bridge process: the robots it serves, their ROS 2 names, the command loop, the
    tracking law, the checks of what comes in."""

    robot_ids: tuple[str, ...] = ("r1",)
    namespace: str = "/{robot}"  # of each robot's ROS 2 topics; {robot} is its id
    ros_domain: int = DEFAULT_DOMAIN
    ros_distro: str = DEFAULT_DISTRO
    cmd_vel_type: str = "twist"  # geometry_msgs Twist, or TwistStamped ("stamped")
    cmd_rate: float = 20.0  # [Hz] cmd_vel while driving (the TurtleBot3's odometry rate)
    odom_timeout: float = 0.3  # [s] without odometry: zero twist (6 samples at 20 Hz)
    ref_timeout: float = 0.2  # [s] of robot time a reference gap is coasted through
    gains: Gains = field(default_factory=Gains)
    simplify: float = 0.02  # [m] tolerance of goal_path's way-points
    frame: str = "odom"  # the planner's world frame; {robot} is the robot's id
    robot_file: str | None = None  # default: the shipped default robot
    prefix: str = DEFAULT_PREFIX
    node_name: str = "twr_bridge"
    zero_hold: float = 0.5  # [s] of zero twists sent after the robot is brought to rest
    odom: OdomChecks = field(default_factory=OdomChecks)
    max_path_poses: int = 10_000  # a goal_path with more is refused (before decoding)
    max_plan_poses: int = 2_000  # of the plan Path sent for RViz
    plan_spacing: float = 0.02  # [m] between the poses of the plan Path (or 0.1 rad)
    wheel_joints: tuple[str, str] = ("wheel_right_joint", "wheel_left_joint")
    goal_timeout: float = 10.0  # [s] for the planner's reply to a goal
    error_rate: float = 5.0  # bad-input events per second and topic, the rest counted
    # goal_pose to the navigator's twr/<robot>/goal (routed on its map) instead of the
    # planner's way-points (``twr up --ros2 --navigate``)
    navigate: bool = False

    def namespace_of(self, robot: str) -> str:
        return self.namespace.format(robot=robot)

    def frame_of(self, robot: str) -> str:
        return self.frame.format(robot=robot)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Settings:
        return cls(
            robot_ids=tuple(args.robot_id or cls.robot_ids), namespace=args.namespace,
            ros_domain=args.ros_domain, ros_distro=args.ros_distro,
            cmd_vel_type=args.cmd_vel_type, cmd_rate=args.cmd_rate,
            odom_timeout=args.odom_timeout, ref_timeout=args.ref_timeout,
            gains=Gains(args.kx, args.ky, args.ktheta), simplify=args.simplify,
            frame=args.frame, robot_file=args.robot_file, prefix=args.prefix,
            node_name=args.node_name, navigate=args.navigate,
        )

    def check(self) -> None:
        """Raise ValueError naming the setting that cannot work."""
        ids = self.robot_ids
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"--robot-id: robot ids must be distinct, got {list(ids)}")
        for rid in ids:
            if not rid or "/" in rid or any(c in rid for c in WILDCARD_CHARS):
                raise ValueError(f"--robot-id {rid!r} is not one key chunk")
        if len(ids) > 1 and "{robot}" not in self.namespace:
            raise ValueError("--ros-namespace must contain {robot} when the bridge serves "
                             "several robots (their topics would be the same)")
        for rid in ids:
            try:
                validate_ros_name(self.namespace_of(rid), "--ros-namespace")
            except (KeyError, IndexError, ValueError) as exc:
                raise ValueError(f"--ros-namespace {self.namespace!r} for robot {rid!r}: {exc}"
                                 ) from exc
            try:
                self.frame_of(rid)
            except (KeyError, IndexError, ValueError) as exc:
                raise ValueError(f"--frame {self.frame!r}: {exc}") from exc
        try:
            validate_ros_name("/" + self.node_name, "--node-name")
        except ValueError as exc:
            raise ValueError(f"--node-name {self.node_name!r} is not a ROS name") from exc
        if not 0 <= self.ros_domain <= MAX_DOMAIN:
            raise ValueError(f"--ros-domain must be in [0, {MAX_DOMAIN}], got "
                             f"{self.ros_domain}")






def build_parser() -> argparse.ArgumentParser:
    d = Settings
    g = Gains
    parser = argparse.ArgumentParser(
        prog="twr-ros2-bridge",
        description="ROS 2 bridge: drives a ROS 2 robot (rmw_zenoh) from the planner's "
        "wheels/ref and publishes its odometry as the robot's state (docs/ROS2.md).",
    )
    parser.add_argument("--robot-id", action="append", default=None, metavar="ID",
                        help=f"robot id to serve (repeatable; default {d.robot_ids[0]})")
    parser.add_argument("--ros-namespace", dest="namespace", default=d.namespace, metavar="NS",
                        help=f"ROS 2 namespace of a robot's topics, {{robot}} is its id "
                        f"(default {d.namespace!r}; '/' for a single robot's plain topics)")
    parser.add_argument("--ros-domain", type=int, default=d.ros_domain, metavar="ID",
                        help=f"ROS_DOMAIN_ID (default {d.ros_domain})")
    parser.add_argument("--ros-distro", choices=DISTROS, default=d.ros_distro,
                        help=f"ROS 2 distribution of the robot (default {d.ros_distro}; "
                        "humble puts no type hashes in the keys)")
    parser.add_argument("--cmd-vel-type", choices=CMD_VEL_TYPES, default=d.cmd_vel_type,
                        help=f"cmd_vel as geometry_msgs/Twist or TwistStamped (default "
                        f"{d.cmd_vel_type}; a TurtleBot3 on Jazzy takes 'stamped')")
    parser.add_argument("--cmd-rate", type=positive, default=d.cmd_rate, metavar="HZ",
                        help=f"cmd_vel rate while driving (default {d.cmd_rate:g} Hz)")
    parser.add_argument("--odom-timeout", type=positive, default=d.odom_timeout,
                        metavar="S", help="odometry older than this is stale: zero twist "
                        f"(default {d.odom_timeout:g} s)")
    parser.add_argument("--ref-timeout", type=non_negative, default=d.ref_timeout,
                        metavar="S", help="a gap in the references is coasted through for "
                        f"this long, then zero twist (default {d.ref_timeout:g} s)")
    parser.add_argument("--kx", type=non_negative, default=g.k_x,
                        help=f"tracking gain on the along-track error [1/s] (default {g.k_x:g})")
    parser.add_argument("--ky", type=non_negative, default=g.k_y,
                        help=f"tracking gain on the lateral error [1/m^2] (default {g.k_y:g})")
    parser.add_argument("--ktheta", type=non_negative, default=g.k_theta,
                        help=f"tracking gain on the heading error [1/m] (default "
                        f"{g.k_theta:g})")
    parser.add_argument("--simplify", type=non_negative, default=d.simplify, metavar="TOL",
                        help=f"a goal_path is reduced to its corners within TOL m (default "
                        f"{d.simplify:g})")
    parser.add_argument("--frame", default=d.frame,
                        help=f"the planner's world frame: odometry and goals must be in it, "
                        f"{{robot}} is the robot's id (default {d.frame!r})")
    parser.add_argument("--robot-file", default=d.robot_file, metavar="FILE",
                        help="robot TOML file or shipped robot name, e.g. turtlebot3_burger "
                        "(default: the shipped default robot)")
    parser.add_argument("--prefix", default=d.prefix, help=f"key prefix (default {d.prefix})")
    parser.add_argument("--node-name", default=d.node_name,
                        help=f"the ROS 2 node's name (default {d.node_name})")
    parser.add_argument("--navigate", action="store_true",
                        help="send goal_pose to the navigator (twr/<robot>/goal, routed on "
                        "its map) instead of straight to the planner")
    add_daemon_args(parser)
    add_zenoh_args(parser)
    return parser


def parse_args(argv: Sequence[str] | None = None) -> tuple[argparse.Namespace, Settings]:
    """The command line and its settings; exit 2 (argparse) on a setting that cannot work."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        settings = Settings.from_args(args)
        settings.check()
    except ValueError as exc:
        parser.error(str(exc))
    return args, settings
