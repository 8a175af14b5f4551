"""The whole ROS 2 loop with real processes on 127.0.0.1: zenoh-ros2-sdk (an rmw_zenoh client
nobody here wrote) sends a goal_pose -> the bridge -> the planner -> the bridge -> cmd_vel ->
the TurtleBot3-like simulator (PyBullet) -> odom -> the bridge -> the planner, started as
``twr up --ros2`` starts them; ``twr record`` writes the run, read back with rosbags."""

from __future__ import annotations

import json
import math
import signal
import sys
import time
from pathlib import Path

import pytest
import zenoh
from rosbags.highlevel import AnyReader

from tests.procs import NO_MULTICAST, ProcGroup, WireRecorder, endpoint, free_port, wait_for
from tests.test_ros2_node import Peer
from twr.services.runtime.flags import make_config
from twr.services.tools.launcher import ROS2_ROBOT, ROS2_SERVICES, Stack, StackOptions
from twr.services.tools.loopback import file_sink

pytestmark = pytest.mark.system
GOAL = (0.45, 0.25, 1.2)  # x, y, yaw in odom


def test_goal_pose_drives_the_simulated_turtlebot3(tmp_path: Path) -> None:
    ep = endpoint(free_port())
    opts = StackOptions(listen=[ep], robots=1, multicast=False, ros2=True,
                        services=ROS2_SERVICES, robot_file=ROS2_ROBOT,
                        db=str(tmp_path / "m.db"), ready_timeout=90.0)
    group = ProcGroup(tmp_path)
    bag = tmp_path / "run"
    rec = WireRecorder()
    with Stack(opts, file_sink(tmp_path)) as stack:
        port = int(ep.rsplit(":", 1)[1])
        recorder = group.start("record", [sys.executable, "-m", "twr.services.tools.cli",
                                          "record", "--robot", "r1", "--out", str(bag),
                                          "--connect", ep, *NO_MULTICAST])
        try:
            conf = make_config(mode="client", connect=stack.endpoints, multicast=False)
            with zenoh.open(conf) as session:
                rec.subscribe(session)
                wait_for(lambda: "recording r1" in recorder.log(), 30.0, "the recorder")
                wait_for(lambda: rec.last_state("r1") is not None, 30.0, "the bridge's states")
                peer = Peer(group, port, "--sub", "/r1/cmd_vel=geometry_msgs/msg/Twist",
                            "--sub", "/r1/plan=nav_msgs/msg/Path",
                            "--goal", ",".join(map(str, GOAL)), "--seconds", "30")
                wait_for(lambda: peer.events("published"), 30.0, "the SDK's goal_pose")
                reached = lambda: rec.find_event(type="goal_reached")  # noqa: E731
                wait_for(reached, 40.0, "the goal reached")
                wait_for(lambda: any(e["v"] == 0.0 and e["omega"] == 0.0
                                     for e in peer.events("got", topic="/r1/cmd_vel")[-3:]),
                         5.0, "zero twists at the end")
                end = rec.last_state("r1")
                time.sleep(2.5)  # the recorder asks the monitor for the plan's record
        finally:
            recorder.stop(signal.SIGINT)
            group.stop_all()
    x, y, yaw = end["pose"]
    assert math.hypot(x - GOAL[0], y - GOAL[1]) < 0.02, end["pose"]
    assert abs(math.remainder(yaw - GOAL[2], 2 * math.pi)) < 0.05, end["pose"]
    assert end["tau"] is not None  # the simulator's joint efforts through the bridge
    twists = peer.events("got", topic="/r1/cmd_vel")
    assert max(abs(t["v"]) for t in twists) > 0.1  # driven near the planned top speed
    assert all(abs(round(t["v"] * 100) - t["v"] * 100) < 1e-6 for t in twists)  # 0.01 grid
    plan = peer.events("got", topic="/r1/plan")[0]
    assert plan["frame"] == "odom" and plan["n"] > 10
    assert plan["last"][0] == pytest.approx(GOAL[:2], abs=1e-6)
    accepted = rec.find_event(type="plan_accepted")
    assert accepted is not None and accepted["source"] == "planner"
    with AnyReader([bag]) as reader:
        topics = {c.topic for c in reader.connections}
        assert {"/r1/cmd_vel", "/r1/odom", "/r1/plan", "/r1/joint_states",
                "/r1/goal_pose", "/r1/twr/plan_metrics"} <= topics
        metrics = [json.loads(reader.deserialize(raw, c.msgtype).data)
                   for c, _, raw in reader.messages() if c.topic == "/r1/twr/plan_metrics"]
    assert [m["outcome"] for m in metrics] == ["reached"]
    assert metrics[0]["final_pos_error_m"] < 0.02
    # Commands stay within the wheel limits; the simulated Dynamixel's velocity loop may
    # overshoot them by a few per cent for a sample or two (it has no speed-torque curve,
    # docs/ROS2.md), which the monitor counts as violations: a few, and small.
    assert metrics[0]["violations"] <= 5 and metrics[0]["R_v_max"] < 1.03, metrics[0]
