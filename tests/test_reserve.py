"""The reserve: plans leave a share of each wheel limit to the feedback that tracks them
(robot file ``[reserve]``), in both modes and for stops; trajectories measure themselves
against the full limits."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from twr.planner import Planner, PlanOptions, RobotParamsError, StartState, load_robot
from twr.planner.model import DiffDriveModel
from twr.planner.robot import Reserve, RobotParams

ROBOT = load_robot()  # the shipped robot, with its default reserve
PLANNER = Planner(ROBOT)
POINTS = [[0.6, 0.0], [0.9, 0.45], [0.2, 0.9]]


def test_the_default_robot_has_a_reserve() -> None:
    assert ROBOT.reserve == Reserve()
    assert 0.0 < ROBOT.reserve.wheel_speed < 0.1 and 0.0 < ROBOT.reserve.wheel_torque < 0.2
    plan = ROBOT.for_planning()
    assert plan.wheel_speed_max == pytest.approx(
        [v * (1 - ROBOT.reserve.wheel_speed) for v in ROBOT.wheel_speed_max], rel=1e-15)
    assert plan.wheel_torque_max == pytest.approx(
        [v * (1 - ROBOT.reserve.wheel_torque) for v in ROBOT.wheel_torque_max], rel=1e-15)
    assert plan.reserve == Reserve(0.0, 0.0)


@pytest.mark.parametrize("mode", ["paper", "optimal"])
def test_a_plan_is_that_of_the_robot_with_the_reduced_limits(mode: str) -> None:
    opts = PlanOptions(mode=mode)
    ours = PLANNER.plan(StartState((0.0, 0.0), 0.0, 0.0), POINTS, opts)
    theirs = Planner(ROBOT.for_planning()).plan(StartState((0.0, 0.0), 0.0, 0.0), POINTS, opts)
    assert ours.duration == theirs.duration
    for a, b in zip(ours.segments, theirs.segments, strict=True):
        np.testing.assert_array_equal(a.profile.t, b.profile.t)
        np.testing.assert_array_equal(a.profile.sd, b.profile.sd)
    assert ours.robot == ROBOT  # the document carries the robot, reserve included


@pytest.mark.parametrize("mode", ["paper", "optimal"])
def test_plans_and_stops_leave_the_reserve_unused(mode: str) -> None:
    traj = PLANNER.plan(StartState((0.0, 0.0), 0.0, 0.0), POINTS, PlanOptions(mode=mode))
    full = DiffDriveModel(ROBOT)
    share_v = 1.0 - ROBOT.reserve.wheel_speed
    share_t = 1.0 - ROBOT.reserve.wheel_torque
    for motion in (traj, PLANNER.stop(traj, 0.6 * traj.duration)):
        smp = motion.sample_uniform(2000.0)
        # Torques recomputed by finite differences, against the full limits.
        qdd = np.gradient(smp.qd, smp.t, axis=0)
        tau = full.inverse_dynamics(smp.qd, qdd)
        assert np.max(np.abs(smp.qd) / full.qd_max) <= share_v * (1 + 1e-6)
        assert np.max(np.abs(tau) / full.tau_max) <= share_t * (1 + 2e-3)
        # The trajectory's own ratios are against the full limits.
        assert motion.metrics().R_v_max <= share_v * (1 + 1e-6)
    # ... and the plan does use what it may (the reserve is not a larger margin).
    assert traj.metrics().R_v_max >= share_v * (1 - 1e-3)


def test_a_start_above_the_planning_top_speed_is_refused() -> None:
    top = PLANNER.line_limits.v_max
    assert top < ROBOT.linear_speed_max
    with pytest.raises(Exception, match=r"start\.speed = .* above the robot's top speed") as err:
        PLANNER.plan(StartState((0.0, 0.0), 0.0, 0.5 * (top + ROBOT.linear_speed_max)),
                     POINTS, PlanOptions())
    assert err.value.field == "start.speed"


def test_reserve_values_are_validated() -> None:
    doc = ROBOT.to_dict()
    assert RobotParams.from_dict(doc) == ROBOT
    for bad, match in (({"wheel_speed": -0.1}, r"reserve\.wheel_speed must be in \[0, 0\.5\]"),
                       ({"wheel_torque": 0.7}, r"reserve\.wheel_torque must be in"),
                       ({"wheel_torque": float("nan")}, "must be finite"),
                       ({"accel": 0.1}, r"unknown reserve parameter\(s\): accel")):
        with pytest.raises(RobotParamsError, match=match) as err:
            RobotParams.from_dict({**doc, "reserve": {**doc["reserve"], **bad}})
        assert err.value.field.startswith("reserve.")
    none = dataclasses.replace(ROBOT, reserve=Reserve(0.0, 0.0))
    assert none.for_planning() == none
