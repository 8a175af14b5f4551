"""The ROS 2 bridge with real processes and real Zenoh sessions on 127.0.0.1: a router, the
planner (TurtleBot3 Burger), two bridge processes (r1 with Twist, r2 with TwistStamped) and,
in this process, two robot stand-ins (tests/ros2_robot.py: a unicycle integrating cmd_vel,
odometry at 20 Hz through our RosNode, the TurtleBot3 firmware's cut and clamps).  Goals come
on the ROS 2 topics (from our node, and from ROBOTIS's zenoh-ros2-sdk in its own process)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.procs import REPO, wait_for
from tests.ros2_robot import EventLog, Stack, UnicycleRobot, bridge_stack
from twr.planner.robot import load_robot
from twr.services.ros2.messages import (
    JOINT_STATE,
    ODOMETRY,
    PATH,
    POSE_STAMPED,
    TWIST,
    TWIST_STAMPED,
    path_of,
)
from twr.services.ros2.node import RosNode
from twr.services.wire import decode

pytestmark = pytest.mark.system
PEER = str(REPO / "tests" / "ros2_peer.py")
SDK_ENV = {"ZENOH_CONFIG_OVERRIDE": 'mode="client";scouting/multicast/enabled=false'}
FIRMWARE = load_robot("turtlebot3_burger").cmd_vel


class Rig:
    def __init__(self, stack: Stack, robots: dict[str, UnicycleRobot], user: RosNode) -> None:
        self.stack, self.robots, self.user = stack, robots, user
        self.events: EventLog = stack.events
        self.plans: list[Any] = []
        self.states: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        user.subscription("/r1/plan", PATH, lambda m, i: self._keep(self.plans, m),
                          lambda e, k: None)
        self._sub = stack.session.declare_subscriber(
            "twr/r1/state", lambda s: self._keep(self.states, decode(s.payload.to_bytes())[0]))
        self.goal_pose = {r: user.publisher(f"/{r}/goal_pose", POSE_STAMPED) for r in robots}
        self.goal_path = user.publisher("/r1/goal_path", PATH)

    def _keep(self, into: list, item: Any) -> None:
        with self._lock:
            into.append(item)

    def reached(self, mark: int, robot: str = "r1", timeout: float = 20.0) -> dict[str, Any]:
        wait_for(lambda: self.events.since(mark, robot=robot, type="goal_reached"), timeout,
                 f"{robot} reaching its goal")
        # The end of the plan: the bridge sends zeros, the stand-in stops.
        wait_for(lambda: not self.robots[robot].moving(), 2.0, f"{robot} at rest")
        return self.events.since(mark, robot=robot, type="goal_reached")[0]


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    log_dir = tmp_path_factory.mktemp("bridge")
    with bridge_stack(log_dir, {"bridge-r1": [], "bridge-r2": ["--robot-id", "r2",
                                                               "--cmd-vel-type", "stamped"]}
                      ) as stack:
        s = stack.session
        with UnicycleRobot(s, "/r1", TWIST, FIRMWARE) as r1, \
                UnicycleRobot(s, "/r2", TWIST_STAMPED, FIRMWARE, pose=(0.0, 1.0, 0.0)) as r2, \
                RosNode(s, "tester", "/") as user:
            rig = Rig(stack, {"r1": r1, "r2": r2}, user)
            for robot in ("r1", "r2"):  # the planner knows a robot from its states
                wait_for(lambda r=robot: stack.alive(f"twr/{r}/alive/planner"), 20,
                         f"the planner serving {robot}")
            time.sleep(0.3)  # the router has learnt every declaration
            yield rig
            rig._sub.undeclare()


def pose_goal(rig: Rig, robot: str, x: float, y: float, yaw: float, frame: str = "odom"
              ) -> None:
    rig.goal_pose[robot].publish(rig.user.codec.pose_stamped(x, y, yaw, time.time(), frame))


def test_a_dense_goal_path_is_driven_to_its_end(rig: Rig) -> None:
    """A global planner's path (a pose every 1 cm, one corner) from where the robot is: its
    corners only go to the planner, the robot follows and stops at the end with the last
    pose's heading; every command is on the firmware's grid and within its limits."""
    r1 = rig.robots["r1"]
    x0, y0, yaw0 = r1.pose
    c, s = math.cos(yaw0), math.sin(yaw0)
    u = np.linspace(0.0, 0.7, 71)
    along, side = np.minimum(u, 0.4), np.maximum(u - 0.4, 0.0)
    xs, ys = x0 + c * along - s * side, y0 + s * along + c * side
    yaws = np.where(u <= 0.4, yaw0, yaw0 + math.pi / 2)
    mark = rig.events.mark()
    n_cmd = len(r1.commands)
    rig.goal_path.publish(rig.user.codec.path(xs, ys, yaws, time.time(), "odom"))
    wait_for(lambda: rig.events.since(mark, type="goal_forwarded"), 10, "the goal sent")
    fwd = rig.events.since(mark, type="goal_forwarded")[0]
    assert fwd["source"] == "bridge" and fwd["topic"] == "/r1/goal_path"
    assert fwd["points"] == 2 and fwd["plan_id"]  # 71 poses: the corner and the end
    rig.reached(mark)
    x, y, yaw = r1.pose
    assert math.hypot(x - xs[-1], y - ys[-1]) < 0.02, (r1.pose, xs[-1], ys[-1])
    assert abs(math.remainder(yaw - yaws[-1], 2 * math.pi)) < 0.05
    cmds = r1.commands[n_cmd:]
    assert max(c.v for c in cmds) > 0.15 and not any(c.cut for c in cmds)
    assert (cmds[-1].v, cmds[-1].omega) == (0.0, 0.0)
    # The plan for RViz: in the planner's frame, thinned, ending at the goal.
    wait_for(lambda: rig.plans, 5, "the plan on /r1/plan")
    frame, pts, _ = path_of(rig.plans[-1], 5000)
    assert frame == "odom" and 10 < len(pts) < 200
    assert np.hypot(*(pts[-1] - (xs[-1], ys[-1]))) < 1e-6
    # The robot's state: the odometry's stamps (the robot's clock: epoch seconds here).
    st = rig.states[-1]
    assert abs(st["t"] - time.time()) < 1.0 and st["tau"] is None
    assert st["pose"] == pytest.approx([x, y, yaw], abs=0.02)
    assert not rig.events.since(mark, source="bridge", type="watchdog")


def test_twist_stamped_robot_is_driven_and_stopped(rig: Rig) -> None:
    r2 = rig.robots["r2"]
    x0, y0, _ = r2.pose
    mark = rig.events.mark()
    pose_goal(rig, "r2", x0 + 0.3, y0 - 0.1, -0.5)
    rig.reached(mark, "r2")
    assert math.hypot(r2.pose[0] - x0 - 0.3, r2.pose[1] - y0 + 0.1) < 0.02
    assert max(c.v for c in r2.commands) > 0.1 and r2.commands[-1].v == 0.0
    assert not r2.errors and not any(c.cut for c in r2.commands)


def test_a_goal_in_another_frame_is_refused(rig: Rig) -> None:
    mark = rig.events.mark()
    pose_goal(rig, "r1", 5.0, 5.0, 0.0, frame="map")
    wait_for(lambda: rig.events.since(mark, source="bridge", type="error"), 5, "the refusal")
    err = rig.events.since(mark, source="bridge", type="error")[0]
    assert err["topic"] == "/r1/goal_pose"
    assert (err["error"]["code"], err["error"]["field"]) == ("unknown_frame", "header.frame_id")
    assert "'map'" in err["error"]["message"] and "'odom'" in err["error"]["message"]
    assert "unknown_frame" in rig.stack.bridges["bridge-r1"].log()
    time.sleep(0.3)
    assert not rig.events.since(mark, type="plan_accepted") and not rig.robots["r1"].moving()


def sdk_topic_list(port: int) -> str:
    cli = Path(sys.executable).parent / "zenoh-ros2"
    out = subprocess.run([str(cli), "--router", f"127.0.0.1:{port}", "--timeout", "1.0",
                          "--no-daemon", "topic", "list", "-t"], capture_output=True, text=True,
                         timeout=60, env=dict(os.environ, **SDK_ENV))
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_zenoh_ros2_sdk_drives_the_robot_and_hears_the_bridge(rig: Rig) -> None:
    """ROBOTIS's zenoh-ros2-sdk (software nobody here wrote) lists our node's topics, sends a
    goal_pose that drives the robot to its goal, and receives our cmd_vel and plan."""
    listing = sdk_topic_list(rig.stack.port)
    for topic, ros_type in (("/r1/cmd_vel", TWIST), ("/r1/plan", PATH),
                            ("/r1/odom", ODOMETRY), ("/r1/joint_states", JOINT_STATE),
                            ("/r1/goal_pose", POSE_STAMPED), ("/r1/goal_path", PATH),
                            ("/r2/cmd_vel", TWIST_STAMPED)):
        assert f"{topic} [{ros_type}]" in listing, listing
    r1 = rig.robots["r1"]
    x0, y0, _ = r1.pose
    goal = (x0 + 0.25, y0 + 0.15, 1.0)
    mark = rig.events.mark()
    peer = rig.stack.group.start(
        "sdk-peer", [sys.executable, PEER, "--port", str(rig.stack.port), "--sub",
                     f"/r1/cmd_vel={TWIST}", "--sub", f"/r1/plan={PATH}", "--goal",
                     ",".join(f"{v:.6f}" for v in goal), "--seconds", "8"], env=SDK_ENV)
    rig.reached(mark, timeout=25.0)
    assert math.hypot(r1.pose[0] - goal[0], r1.pose[1] - goal[1]) < 0.02
    assert abs(math.remainder(r1.pose[2] - goal[2], 2 * math.pi)) < 0.05
    fwd = rig.events.since(mark, type="goal_forwarded")
    assert fwd and fwd[0]["topic"] == "/r1/goal_pose"
    log = peer.log()
    got_cmd = [ln for ln in log.splitlines() if '"topic": "/r1/cmd_vel"' in ln]
    assert any('"v": 0.0' not in ln for ln in got_cmd), "the SDK heard a moving command"
    wait_for(lambda: '"topic": "/r1/plan"' in peer.log(), 5, "the SDK hearing the plan")
    assert peer.stop() == 0


def test_stale_then_reset_odometry_stops_the_robot_and_cancels_the_plan(rig: Rig) -> None:
    """Mid-plan the odometry stops (zero twists, a watchdog event), then comes back reset to
    the origin (refused as a jump, still zeros) until it is consistent again: then the
    bridge renews its liveliness token, the planner cancels the plan of the old frame, and
    the robot stays at rest; a goal from the new pose is driven."""
    r1 = rig.robots["r1"]
    x0, y0, yaw0 = r1.pose
    mark = rig.events.mark()
    pose_goal(rig, "r1", x0 + 0.8 * math.cos(yaw0), y0 + 0.8 * math.sin(yaw0), yaw0)
    wait_for(lambda: r1.moving(), 10, "the robot moving")
    time.sleep(0.5)
    r1.paused = True
    wait_for(lambda: rig.events.since(mark, source="bridge", type="watchdog"), 5,
             "the odometry watchdog")
    assert rig.events.since(mark, source="bridge", type="watchdog")[0]["code"] == "odom_stale"
    wait_for(lambda: not r1.moving(), 1.0, "zero twist")
    n = len(r1.commands)
    wait_for(lambda: len(r1.commands) > n + 5, 1.0, "zeros at the command rate while unsafe")
    assert all((c.v, c.omega) == (0.0, 0.0) for c in r1.commands[n:])
    # The odometry comes back reset, farther than the robot could have gone meanwhile.
    r1.pose = (x0 - 2.0, y0 - 2.0, 0.0)
    r1.paused = False
    wait_for(lambda: rig.events.since(mark, type="plan_cancelled"), 5, "the plan cancelled")
    cancelled = rig.events.since(mark, type="plan_cancelled")[0]
    assert cancelled["reason"] == "bridge_gone"
    rebased = rig.events.since(mark, type="odometry_rebased")
    assert rebased and cancelled["plan_id"] in rebased[0]["plans_dropped"]
    assert rig.events.since(mark, source="bridge", topic="/r1/odom", type="error")
    time.sleep(0.5)
    assert not r1.moving() and r1.pose == (x0 - 2.0, y0 - 2.0, 0.0)
    mark = rig.events.mark()
    wait_for(lambda: rig.stack.alive("twr/r1/alive/bridge"), 2, "the bridge's token")
    pose_goal(rig, "r1", x0 - 1.8, y0 - 1.9, 0.0)
    rig.reached(mark)
    assert math.hypot(r1.pose[0] - x0 + 1.8, r1.pose[1] - y0 + 1.9) < 0.02


def test_a_bridge_stopped_mid_plan_leaves_the_robot_at_rest(rig: Rig) -> None:
    """The TurtleBot3 keeps its last command for ever: a bridge that stops sends zeros; the
    planner cancels the plan when its token goes.  (Last: it stops bridge-r1.)"""
    r1 = rig.robots["r1"]
    x0, y0, yaw0 = r1.pose
    mark = rig.events.mark()
    pose_goal(rig, "r1", x0 + 0.8 * math.cos(yaw0), y0 + 0.8 * math.sin(yaw0), yaw0)
    wait_for(lambda: r1.moving(), 10, "the robot moving")
    time.sleep(0.3)
    bridge = rig.stack.bridges["bridge-r1"]
    assert bridge.stop() == 0
    assert not r1.moving() and (r1.commands[-1].v, r1.commands[-1].omega) == (0.0, 0.0)
    wait_for(lambda: rig.events.since(mark, type="plan_cancelled"), 5, "the plan cancelled")
    assert rig.events.since(mark, type="plan_cancelled")[0]["reason"] == "bridge_gone"


def test_with_navigate_goal_pose_goes_to_the_navigator(tmp_path: Path) -> None:
    """``twr up --ros2 --navigate``: the bridge (``--navigate``) puts RViz's goal_pose on the
    navigator's ``twr/<robot>/goal`` as a destination, and not to the planner."""
    from twr.services.wire.destinations import decode_destination

    got: list[Any] = []
    with bridge_stack(tmp_path, {"bridge-n1": ["--robot-id", "n1", "--navigate"]}) as stack:
        sub = stack.session.declare_subscriber(
            "twr/n1/goal", lambda s: got.append(decode_destination(s.payload.to_bytes())[0]))
        with RosNode(stack.session, "tester", "/") as user:
            pub = user.publisher("/n1/goal_pose", POSE_STAMPED)
            time.sleep(0.5)  # the router has learnt the declarations
            mark = stack.events.mark()
            pub.publish(user.codec.pose_stamped(2.5, -1.0, 0.75, time.time(), "odom"))
            wait_for(lambda: got, 10.0, "the destination on twr/n1/goal")
        sub.undeclare()
        dest = got[0]
        assert (dest.x, dest.y) == pytest.approx((2.5, -1.0), abs=1e-9)
        assert dest.theta == pytest.approx(0.75, abs=1e-9)
        assert dest.id.startswith("ros2-goal_pose-")
        assert not stack.events.since(mark, robot="n1", type="goal_forwarded")
