"""What a robot can be commanded: a (v, omega) within its limits, on its firmware's grid.

Limits (all symmetric, so scaling a command keeps it inside):

* each wheel's rim speed within the robot file's full wheel speed limit, ``|v + L omega| <=
  R qd_max[0]`` (right) and ``|v - L omega| <= R qd_max[1]`` (left): plans use only
  ``1 - reserve.wheel_speed`` of it (planner/robot.py), the rest is the tracking
  correction's;
* where the robot file has a ``[cmd_vel]`` table (a base with a firmware of its own, the
  TurtleBot3's OpenCR board): ``|v| <= linear_max``, ``|omega| <= angular_max`` and each
  wheel's rim speed within ``wheel_linear_max``.

A command beyond them is scaled down as a whole, ``s (v, omega)``: the curvature
``omega / v`` is what keeps the robot on its path, so it is kept (the firmware clamps v, omega
and each wheel on its own, which bends the path).

Quantisation: the TurtleBot3's node multiplies by 100 and truncates towards zero
(``static_cast<int32_t>(linear.x * 100)``), so 0.199 is 0.19.  The bridge rounds to the
nearest step itself (towards zero where the nearest step would break a limit) and sends a
value that the firmware's truncation maps to that step exactly: ``0.29 * 100`` is
``28.999999999999996`` in floating point and would be truncated to 28, so such a value is
moved up by an ulp or two (0.2 stays 0.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from twr.planner.robot import RobotParams

INF = math.inf
TOL = 1e-9  # relative slack of the limit checks (float error of scaled commands)


@dataclass(frozen=True)
class CommandLimits:
    half_track: float  # L [m]
    wheel_max: tuple[float, float]  # [m/s] rim speed of the right and left wheel
    linear_max: float = INF  # [m/s]
    angular_max: float = INF  # [rad/s]
    firmware_wheel_max: float = INF  # [m/s] the firmware's own per-wheel clamp
    resolution: float = 0.0  # [m/s] and [rad/s]; 0: no grid

    @classmethod
    def from_robot(cls, robot: RobotParams) -> CommandLimits:
        R = robot.wheel_radius
        wheel = (R * robot.wheel_speed_max[0], R * robot.wheel_speed_max[1])
        fw = robot.cmd_vel
        if fw is None:
            return cls(robot.half_track, wheel)
        return cls(robot.half_track, wheel, fw.linear_max, fw.angular_max,
                   fw.wheel_linear_max, fw.resolution)

    # ------------------------------------------------------------------ limits
    def scale(self, v: float, omega: float) -> float:
        """The largest s in [0, 1] with s (v, omega) within every limit."""
        L = self.half_track
        right, left = abs(v + L * omega), abs(v - L * omega)
        s = 1.0
        for value, limit in ((right, self.wheel_max[0]), (left, self.wheel_max[1]),
                             (abs(v), self.linear_max), (abs(omega), self.angular_max),
                             (right, self.firmware_wheel_max), (left, self.firmware_wheel_max)):
            if value > limit:
                s = min(s, limit / value)
        return s

    def admits(self, v: float, omega: float) -> bool:
        return self.scale(v, omega) >= 1.0 - TOL

    def clip(self, v: float, omega: float) -> tuple[float, float]:
        """``(v, omega)`` scaled into the limits (its curvature kept)."""
        s = self.scale(v, omega)
        return (v, omega) if s >= 1.0 else (s * v, s * omega)

    # ------------------------------------------------------------------ the grid
    def steps(self) -> float:
        """Steps per unit (100 for a resolution of 0.01), as the firmware multiplies."""
        per = 1.0 / self.resolution
        return float(round(per)) if abs(per - round(per)) < 1e-6 else per

    def on_grid(self, n: int) -> float:
        """The value to send for step ``n``: the firmware's ``trunc(value * steps)`` gives
        back ``n``."""
        per = self.steps()
        q = n / per
        toward = math.copysign(INF, n)
        while n and math.trunc(q * per) != n:
            q = math.nextafter(q, toward)
        return q

    def quantize(self, v: float, omega: float) -> tuple[float, float]:
        """``(v, omega)`` (within the limits) on the grid: each rounded to the nearest step,
        or towards zero where the nearest pair breaks a limit; the admissible pair nearest
        in wheel speed."""
        if self.resolution <= 0.0:
            return v, omega
        per, L = self.steps(), self.half_track
        best: tuple[float, float, float] | None = None
        for nv in _candidates(v * per):
            for nw in _candidates(omega * per):
                qv, qw = self.on_grid(nv), self.on_grid(nw)
                if not self.admits(qv, qw):
                    continue
                err = (qv - v) ** 2 + (L * (qw - omega)) ** 2
                if best is None or err < best[0]:
                    best = (err, qv, qw)
        return (0.0, 0.0) if best is None else (best[1], best[2])

    def command(self, v: float, omega: float) -> tuple[float, float]:
        """What to send for a wanted (v, omega): clipped, then on the grid."""
        return self.quantize(*self.clip(v, omega))


def _candidates(x: float) -> tuple[int, ...]:
    """The nearest step of ``x`` (in steps) and the one towards zero."""
    near = round(x)
    zero = math.trunc(x + math.copysign(1e-9, x))  # 28.999999999999996 is step 29
    return (near,) if near == zero else (near, zero)
