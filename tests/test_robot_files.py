"""The shipped robot files: each loads and round-trips, and plans on the real TurtleBot3 Burger
never ask for what its firmware would clip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twr.planner import Planner, PlanOptions, RobotParamsError, StartState, load_robot
from twr.planner.robot import RobotParams, robot_path, shipped_robots

TB3 = load_robot("turtlebot3_burger")


def test_shipped_robots() -> None:
    assert {"burger", "turtlebot3_burger"} <= set(shipped_robots())
    for name in shipped_robots():
        robot = load_robot(name)
        assert robot.name == name and RobotParams.from_dict(robot.to_dict()) == robot
        assert load_robot(robot_path(name)) == robot
    assert load_robot("burger") == load_robot()


def test_turtlebot3_from_its_published_data() -> None:
    rpm = 57.0  # XL430-W250-T no-load speed at 11.1 V
    assert TB3.wheel_speed_max[0] == pytest.approx(rpm * 2 * math.pi / 60, rel=1e-3)
    # The traction of the tyres binds before 1/5 of the stall torque (1.4 N m / 5).
    traction = 0.8 * 9.81 * (TB3.chassis_mass + 2 * TB3.wheel_mass) * 0.88 / 2 * 0.033
    assert TB3.wheel_torque_max[0] == pytest.approx(traction, rel=0.05)
    assert TB3.wheel_torque_max[0] < 1.4 / 5
    assert TB3.cmd_vel is not None and TB3.cmd_vel.resolution == 0.01
    assert TB3.cmd_vel.linear_max == pytest.approx(0.033 * 2 * math.pi * 61 / 60, rel=1e-3)
    assert TB3.cmd_vel.angular_max == pytest.approx(TB3.cmd_vel.linear_max / 0.080, rel=1e-3)


@pytest.mark.parametrize("mode", ["paper", "optimal"])
def test_plans_never_ask_for_what_the_firmware_clips(mode: str) -> None:
    planner = Planner(TB3)
    fw = TB3.cmd_vel
    rng = np.random.default_rng(3)
    peak = np.zeros(3)
    for _ in range(25):
        pts, p, yaw = [], np.zeros(2), 0.0
        for _ in range(int(rng.integers(1, 5))):
            yaw += rng.uniform(-2.8, 2.8)
            p = p + rng.uniform(0.2, 1.5) * np.array([math.cos(yaw), math.sin(yaw)])
            pts.append(p.tolist())
        traj = planner.plan(StartState((0.0, 0.0), 0.0, 0.0), pts, PlanOptions(mode=mode))
        smp = traj.sample_uniform(500.0)
        rim = np.abs(smp.qd) * TB3.wheel_radius
        peak = np.maximum(peak, [np.max(np.abs(smp.v)), np.max(np.abs(smp.omega)), rim.max()])
    assert peak[0] <= fw.linear_max and peak[1] <= fw.angular_max
    assert peak[2] <= fw.wheel_linear_max
    assert peak[0] > 0.9 * TB3.linear_speed_max * (1 - TB3.reserve.wheel_speed)  # not idle


def test_cmd_vel_table_is_validated() -> None:
    doc = TB3.to_dict()
    for bad, match in (({"linear_max": 0.0}, r"cmd_vel\.linear_max must be > 0"),
                       ({"resolution": -0.01}, r"cmd_vel\.resolution must be >= 0"),
                       ({"spin": 1.0}, r"unknown cmd_vel parameter")):
        with pytest.raises(RobotParamsError, match=match):
            RobotParams.from_dict({**doc, "cmd_vel": {**doc["cmd_vel"], **bad}})
    with pytest.raises(RobotParamsError, match="cmd_vel"):
        RobotParams.from_dict({**doc, "cmd_vel": {"linear_max": 0.2}})
