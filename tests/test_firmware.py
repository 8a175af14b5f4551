"""The TurtleBot3 firmware model (simulator/firmware.py) against the published behaviour
(/work/scratch/ROS2-FINDINGS.md section 6, docs/ROS2.md): truncation, clamps, one wheel
clamped on its own, the command held for ever, and the wheel-velocity PI on the analytic
model of the robot (planner.model, RK4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twr.planner.errors import RobotParamsError
from twr.planner.model import DiffDriveModel
from twr.planner.robot import load_robot
from twr.simulator.firmware import (
    CommandError,
    Firmware,
    VelocityLoop,
    body_command,
    truncate,
    wheel_targets,
)

TB3 = load_robot("turtlebot3_burger")
FW = TB3.cmd_vel
R, L = TB3.wheel_radius, TB3.half_track
DT = 1.0 / 240.0  # the simulator's physics rate
TAU_MAX = TB3.wheel_torque_max[0]


def body_of(targets: tuple[float, float]) -> tuple[float, float]:
    """(v, omega) of wheel speeds (right, left) (eq. 2)."""
    return R * (targets[0] + targets[1]) / 2.0, R * (targets[0] - targets[1]) / (2.0 * L)


def test_commands_are_truncated_towards_zero() -> None:
    assert truncate(0.199, 0.01) == pytest.approx(0.19, abs=1e-15)
    assert truncate(-0.199, 0.01) == pytest.approx(-0.19, abs=1e-15)
    assert truncate(0.009, 0.01) == 0.0
    assert truncate(0.2, 0.01) == pytest.approx(0.2, abs=1e-15)
    # int(0.29 * 100) is 28 in binary floating point: the robot's node does the same cast.
    assert truncate(0.29, 0.01) == pytest.approx(0.28, abs=1e-15)
    assert truncate(0.123456, 0.0) == 0.123456  # no resolution: no cut
    assert truncate(1e300, 0.01) > 1e8 and truncate(-1e300, 0.01) < -1e8  # no overflow
    assert body_command(FW, 0.199, -1.239) == pytest.approx((0.19, -1.23), abs=1e-15)


def test_body_clamps_follow_the_truncation() -> None:
    assert body_command(FW, 0.25, 3.0) == (FW.linear_max, FW.angular_max)
    assert body_command(FW, -1e9, -1e9) == (-FW.linear_max, -FW.angular_max)
    # 0.2199 is cut to 0.21 first, which is within the clamp (the node runs before the board).
    assert body_command(FW, 0.2199, 0.0)[0] == pytest.approx(0.21, abs=1e-15)
    # -2.635 is cut to -2.63 (towards zero), within the clamp.
    assert body_command(FW, 0.0, -2.635)[1] == pytest.approx(-2.63, abs=1e-15)


def test_one_wheel_clamped_on_its_own_bends_the_path() -> None:
    # Within every limit: the wheels turn the command exactly, the curvature is kept.
    v, w = body_of(wheel_targets(FW, R, L, 0.1, 0.5))
    assert (v, w) == pytest.approx((0.1, 0.5), abs=1e-12)
    # 0.2 m/s and 1 rad/s: rim speeds 0.28 and 0.12 m/s; only the right wheel is clamped.
    right, left = wheel_targets(FW, R, L, 0.2, 1.0)
    assert right * R == pytest.approx(FW.wheel_linear_max, abs=1e-12)
    assert left * R == pytest.approx(0.2 - 1.0 * L, abs=1e-12)
    v, w = body_of((right, left))
    assert v < 0.2 and w < 1.0
    assert w / v == pytest.approx(4.74, abs=0.01)  # not the 5.0 /m commanded
    # Both clamped the same way (a spin beyond the rim limit): the curvature survives.
    v, w = body_of(wheel_targets(FW, R, L, 0.0, 2.635))
    assert v == pytest.approx(0.0, abs=1e-12) and w == pytest.approx(2.63, abs=1e-12)


def test_the_last_command_holds_and_a_non_finite_one_is_refused() -> None:
    fw = Firmware(TB3, DT)
    assert fw.target == (0.0, 0.0)
    fw.command(0.1, 0.5)
    held = fw.target
    for k in range(int(60.0 / DT)):  # a minute without a command: no timeout
        fw.step(k * DT, held)
    assert fw.target == held and fw.applied == (0.1, 0.5)
    for bad, field in (((math.nan, 0.0), "twist.linear.x"), ((0.0, math.inf), "twist.angular.z"),
                       ((-math.inf, math.nan), "twist.linear.x")):
        with pytest.raises(CommandError) as err:
            fw.command(*bad)
        assert err.value.code == "non_finite" and err.value.field == field
        assert fw.target == held and fw.received == (0.1, 0.5)
    assert fw.commands == 1
    fw.command(0.0, 0.0)  # only an explicit zero stops it
    assert fw.target == (0.0, 0.0)


def test_a_robot_without_its_firmware_table_is_refused() -> None:
    with pytest.raises(RobotParamsError) as err:
        Firmware(load_robot(), DT)
    assert err.value.field == "cmd_vel" and "[cmd_vel]" in str(err.value)


def _crossing(t: np.ndarray, y: np.ndarray, level: float) -> float:
    i = int(np.argmax(y >= level))
    return float(t[i - 1] + (level - y[i - 1]) / (y[i] - y[i - 1]) * (t[i] - t[i - 1]))


def step_response(v: float, omega: float = 0.0, seconds: float = 0.4,
                  block: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, Firmware]:
    """The firmware driving the analytic model of the robot (RK4, the torque held over each
    physics step as PyBullet holds it): times, wheel speeds and torques.  With ``block`` the
    wheels are held at rest for that long first (a blocked robot)."""
    model = DiffDriveModel(TB3)
    fw = Firmware(TB3, DT)
    fw.command(v, omega)
    qd = np.zeros(2)
    ts, qds, taus = [0.0], [qd.copy()], []
    sub = 8
    h = DT / sub
    n_block = int(round(block / DT))
    for k in range(int(round((seconds + block) / DT))):
        tau = np.array(fw.step(k * DT, (float(qd[0]), float(qd[1]))).tau)
        taus.append(tau)
        if k < n_block:
            continue
        for _ in range(sub):
            k1 = model.forward_dynamics(qd, tau)
            k2 = model.forward_dynamics(qd + h / 2 * k1, tau)
            k3 = model.forward_dynamics(qd + h / 2 * k2, tau)
            k4 = model.forward_dynamics(qd + h * k3, tau)
            qd = qd + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ts.append((k + 1 - n_block) * DT)
        qds.append(qd.copy())
    return np.array(ts), np.array(qds), np.array(taus), fw


@pytest.mark.parametrize(("v", "rise_ms", "overshoot", "saturated"), [
    # The TurtleBot3's torque limit is its tyres' traction (0.11 N m): even a small step
    # saturates it for a couple of steps, a large one for twelve and then without overshoot.
    (0.05, 15.4, 0.027, 2),  # 1.5 rad/s
    (0.2, 44.8, 0.0, 12),  # 6.1 rad/s
])
def test_velocity_loop_step_response(v: float, rise_ms: float, overshoot: float,
                                     saturated: int) -> None:
    t, qd, tau, fw = step_response(v)
    target = fw.target[0]
    rise = _crossing(t, qd[:, 0], 0.9 * target) - _crossing(t, qd[:, 0], 0.1 * target)
    assert rise * 1e3 == pytest.approx(rise_ms, abs=0.3)  # 10-90 % rise time
    assert qd[:, 0].max() / target - 1.0 == pytest.approx(overshoot, abs=0.005)
    outside = np.nonzero(np.abs(qd[:, 0] - target) > 0.02 * target)[0]
    assert t[outside[-1] + 1] < 0.12  # within 2 % after 120 ms at most
    assert abs(qd[-1, 0] - target) < 1e-4 * target  # the integral removes the friction's error
    assert np.abs(tau).max() <= TAU_MAX
    at_limit = int(np.sum(np.isclose(np.abs(tau[:, 0]), TAU_MAX, rtol=0, atol=1e-15)))
    assert at_limit == saturated


def test_torque_saturates_and_the_integral_does_not_wind_up() -> None:
    # A second with the wheels blocked under a full-speed command: the torque sits at its
    # limit and the integral takes nothing meanwhile (a plain PI would have integrated
    # 6 rad/s x 1 s, 12 N m of ki x integral), so the released wheels answer exactly as
    # after a plain step.
    t, qd, tau, fw = step_response(0.2, block=1.0)
    n_block = int(round(1.0 / DT))
    assert np.all(tau[:n_block] == TAU_MAX)
    t1, qd1, tau1, _ = step_response(0.2)
    assert np.allclose(qd, qd1, rtol=0, atol=1e-12) and np.allclose(tau[n_block:], tau1)


def test_velocity_loop_gains_are_validated() -> None:
    with pytest.raises(ValueError, match="kp"):
        VelocityLoop(kp=-1.0)
    with pytest.raises(ValueError, match="ki"):
        VelocityLoop(ki=math.nan)
