"""The bridge's tracking law (Kanayama et al., ICRA 1990) and the command limits, pure: a
unicycle integrated here follows a reference from an initial offset; the limits hold and
keep the curvature; the firmware grid is hit exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twr.planner.robot import load_robot
from twr.services.ros2_bridge.limits import CommandLimits
from twr.services.ros2_bridge.tracking import Gains, advance, errors, track, wrap

TB3 = load_robot("turtlebot3_burger")
LIMITS = CommandLimits.from_robot(TB3)


def circle(t: float, v: float, omega: float) -> tuple[float, float, float]:
    """A reference on a circle through the origin, heading 0 at t = 0."""
    if omega == 0.0:
        return v * t, 0.0, 0.0
    r = v / omega
    return r * math.sin(omega * t), r * (1.0 - math.cos(omega * t)), wrap(omega * t)


def follow(v_r: float, omega_r: float, start: tuple[float, float, float], gains: Gains,
           seconds: float, rate: float = 20.0, limits: CommandLimits | None = None
           ) -> np.ndarray:
    """Errors (|e_xy|, |e_theta|) at every command of a unicycle driven by the law at
    ``rate`` (zero-order hold in between, integrated exactly)."""
    pose = start
    out = []
    dt = 1.0 / rate
    for k in range(round(seconds * rate)):
        ref = circle(k * dt, v_r, omega_r)
        v, omega = track(ref, v_r, omega_r, pose, gains)
        if limits is not None:
            v, omega = limits.command(v, omega)
        e_x, e_y, e_th = errors(ref, pose)
        out.append((math.hypot(e_x, e_y), abs(e_th)))
        pose = advance(pose, v, omega, dt)
    return np.asarray(out)


def test_errors_are_in_the_robot_frame() -> None:
    # The reference 1 m ahead of a robot facing +y is at e_x = 1.
    e_x, e_y, e_th = errors((2.0, 4.0, math.pi), (2.0, 3.0, math.pi / 2))
    assert (e_x, e_y, e_th) == pytest.approx((1.0, 0.0, math.pi / 2))
    assert errors((0.0, 0.0, -3.0), (0.0, 0.0, 3.0))[2] == pytest.approx(2 * math.pi - 6.0)


def test_no_error_is_the_feed_forward() -> None:
    assert track((1.0, 2.0, 0.3), 0.15, -0.4, (1.0, 2.0, 0.3), Gains()) == (0.15, -0.4)


@pytest.mark.parametrize("omega_r", [0.0, 0.6, -1.2])
@pytest.mark.parametrize("start", [(-0.05, 0.08, 0.3), (0.04, -0.1, -0.5), (0.0, 0.2, 1.0)])
def test_the_law_converges_from_an_offset(omega_r: float, start: tuple) -> None:
    err = follow(0.19, omega_r, start, Gains(), 15.0)
    assert err[0, 0] > 0.05
    assert err[-20:, 0].max() < 1e-3 and err[-20:, 1].max() < 1e-3, err[-1]
    # Critically damped (k_theta = 2 sqrt(k_y)): the position error after the first
    # second never grows back above what it was.
    assert err[20:, 0].max() <= err[:21, 0].max() + 1e-9


def test_converges_within_the_limits_and_the_firmware_grid() -> None:
    """Through the TurtleBot3's limits and 0.01 grid the errors end within what the grid
    can resolve: the commands step by 0.01 m/s, 0.01 rad/s."""
    err = follow(0.15, 0.5, (-0.04, 0.06, 0.3), Gains(), 20.0, limits=LIMITS)
    assert err[0, 0] > 0.05
    assert err[-40:, 0].max() < 0.01 and err[-40:, 1].max() < 0.03, err[-1]


def test_gains_are_checked() -> None:
    with pytest.raises(ValueError, match="k_y"):
        Gains(1.0, -1.0, 1.0)
    with pytest.raises(ValueError, match="k_x"):
        Gains(math.nan, 1.0, 1.0)


def test_limits_of_the_turtlebot3() -> None:
    R = TB3.wheel_radius
    assert LIMITS.wheel_max == (R * TB3.wheel_speed_max[0], R * TB3.wheel_speed_max[1])
    assert (LIMITS.linear_max, LIMITS.angular_max, LIMITS.firmware_wheel_max,
            LIMITS.resolution) == (0.2108, 2.635, 0.2667, 0.01)
    plain = CommandLimits.from_robot(load_robot())  # no [cmd_vel] table: wheels only
    assert plain.linear_max == math.inf and plain.resolution == 0.0
    assert plain.quantize(0.1234, -0.5678) == (0.1234, -0.5678)


@settings(max_examples=300, deadline=None)
@given(st.floats(-2.0, 2.0), st.floats(-20.0, 20.0))
def test_clip_keeps_the_limits_and_the_curvature(v: float, omega: float) -> None:
    cv, cw = LIMITS.clip(v, omega)
    L, tol = TB3.half_track, 1e-9
    assert abs(cv + L * cw) <= LIMITS.wheel_max[0] + tol
    assert abs(cv - L * cw) <= LIMITS.wheel_max[1] + tol
    assert abs(cv) <= LIMITS.linear_max + tol and abs(cw) <= LIMITS.angular_max + tol
    # One factor for both: the curvature omega / v (the path) is what it was.
    assert cv * omega == pytest.approx(cw * v, abs=1e-12)
    assert abs(cv) <= abs(v) + tol and abs(cw) <= abs(omega) + tol
    if LIMITS.admits(v, omega):
        assert (cv, cw) == (v, omega)


@settings(max_examples=300, deadline=None)
@given(st.floats(-2.0, 2.0), st.floats(-20.0, 20.0))
def test_commands_are_on_the_firmware_grid_and_within_the_limits(v: float, omega: float
                                                                 ) -> None:
    qv, qw = LIMITS.command(v, omega)
    for q in (qv, qw):
        n = round(q * 100)
        assert math.trunc(q * 100) == n, q  # the firmware's truncation keeps the step
        assert abs(q - n / 100) < 1e-15
    assert LIMITS.admits(qv, qw)
    cv, cw = LIMITS.clip(v, omega)
    # The nearest step, or the one towards zero where the nearest breaks a limit.
    assert abs(qv - cv) < 0.01 + 1e-12 and abs(qw - cw) < 0.01 + 1e-12


def test_grid_values() -> None:
    # 0.29 * 100 is 28.999999999999996 in floating point: sent as the next double up.
    assert math.trunc(0.29 * 100) == 28
    assert LIMITS.on_grid(29) == math.nextafter(0.29, 1.0)
    assert LIMITS.on_grid(20) == 0.2  # 0.2 stays 0.2
    assert LIMITS.on_grid(-29) == -math.nextafter(0.29, 1.0)
    assert LIMITS.on_grid(0) == 0.0
    # Rounded to the nearest step, not truncated: 0.196 is 0.20 unless that breaks the
    # wheel limit (0.197 m/s): then 0.19.
    assert LIMITS.quantize(0.146, 0.0) == (0.15, 0.0)
    assert LIMITS.quantize(0.196, 0.0) == (0.19, 0.0)
    assert LIMITS.quantize(0.004, -0.006) == (0.0, -0.01)
    assert LIMITS.command(0.3, 0.0) == (0.19, 0.0)
