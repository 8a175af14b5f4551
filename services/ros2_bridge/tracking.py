"""The tracking law of the bridge: a unicycle follows a planned pose trajectory.

Y. Kanayama, Y. Kimura, F. Miyazaki, T. Noguchi, "A stable tracking control method for an
autonomous mobile robot", Proc. IEEE ICRA 1990, pp. 384-389.  With the reference pose
``p_r = (x_r, y_r, theta_r)`` moving at ``(v_r, omega_r)`` and the measured pose
``p = (x, y, theta)``, the error in the robot's frame is::

    [e_x]   [ cos theta   sin theta] [x_r - x]
    [e_y] = [-sin theta   cos theta] [y_r - y],        e_theta = theta_r - theta

and the command::

    v     = v_r cos(e_theta) + k_x e_x
    omega = omega_r + v_r (k_y e_y + k_theta sin(e_theta))

For constant ``v_r > 0`` and positive gains the zero error is asymptotically stable
(Lyapunov function ``V = (e_x^2 + e_y^2)/2 + (1 - cos e_theta)/k_y``).  Linearised about zero
error the lateral and heading errors form a second-order system with natural frequency
``v_r sqrt(k_y)`` and damping ``k_theta / (2 sqrt(k_y))``; ``k_theta = 2 sqrt(k_y)`` is
critical damping.  At ``v_r = 0`` (a rotation in place, a plan at rest) only the along-track
error is corrected: the law gives no lateral or heading feedback there.

Pure: plain floats, no I/O.  The limits the command must then respect are
:mod:`.limits`' concern.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Pose = tuple[float, float, float]  # x [m], y [m], yaw [rad]


@dataclass(frozen=True)
class Gains:
    """The law's gains.  Chosen on a TurtleBot3 Burger (v_r about 0.19 m/s; commands at
    20 Hz cut to 0.01; odometry at 20 Hz, 50 ms old): ``k_y = 40`` puts the lateral mode at
    ``0.19 sqrt(40) = 1.2 rad/s``, well below what 20 Hz sampling and the delay allow;
    ``k_theta = 2 sqrt(k_y)`` damps it critically; ``k_x = 2/s`` closes the along-track
    error in about 0.5 s without chattering on the 0.01 m/s grid (docs/ROS2.md has the
    measurements)."""

    k_x: float = 2.0  # [1/s]
    k_y: float = 40.0  # [1/m^2]
    k_theta: float = 12.65  # [1/m]: 2 sqrt(k_y)

    def __post_init__(self) -> None:
        for name in ("k_x", "k_y", "k_theta"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"gain {name} must be a finite number >= 0, got {value!r}")


def wrap(angle: float) -> float:
    """``angle`` in (-pi, pi]."""
    a = math.fmod(angle + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def errors(ref: Pose, pose: Pose) -> Pose:
    """(e_x, e_y, e_theta): the reference pose seen from the robot's frame."""
    x, y, th = pose
    dx, dy = ref[0] - x, ref[1] - y
    c, s = math.cos(th), math.sin(th)
    return c * dx + s * dy, -s * dx + c * dy, wrap(ref[2] - th)


def track(ref: Pose, v_r: float, omega_r: float, pose: Pose, gains: Gains
          ) -> tuple[float, float]:
    """(v, omega) that brings ``pose`` onto the reference ``ref`` moving at (v_r, omega_r)."""
    e_x, e_y, e_th = errors(ref, pose)
    v = v_r * math.cos(e_th) + gains.k_x * e_x
    omega = omega_r + v_r * (gains.k_y * e_y + gains.k_theta * math.sin(e_th))
    return v, omega


def advance(pose: Pose, v: float, omega: float, dt: float) -> Pose:
    """The unicycle's pose after ``dt`` at a constant (v, omega) (exact arc)."""
    x, y, th = pose
    if abs(omega) < 1e-9:
        return x + v * dt * math.cos(th), y + v * dt * math.sin(th), th
    th1 = th + omega * dt
    r = v / omega
    return x + r * (math.sin(th1) - math.sin(th)), y - r * (math.cos(th1) - math.cos(th)), th1
