"""A TurtleBot3's base between ``cmd_vel`` and its wheels, as a pure model (no I/O).

What a real TurtleBot3 does with a velocity command (docs/ROS2.md, "The TurtleBot3-like
simulator"), in order, each limit from the robot file's ``[cmd_vel]`` table
(:class:`twr.planner.robot.CmdVel`) and its kinematics:

1. turtlebot3_node writes ``int(v * 100)`` and ``int(omega * 100)`` to the OpenCR board: the
   command is cut to ``resolution`` towards zero (:func:`truncate`; 0.199 -> 0.19);
2. the OpenCR firmware clamps v to +-``linear_max`` and omega to +-``angular_max``;
3. it turns (v, omega) into rim speeds v +- omega L and clamps each wheel's to
   +-``wheel_linear_max`` on its own (:func:`wheel_targets`): with one wheel clamped the
   robot turns at another curvature than commanded;
4. it holds the last command for ever: there is no cmd_vel timeout (a bridge must send an
   explicit zero to stop);
5. each Dynamixel runs in velocity mode: its own loop turns the wheel-speed error into motor
   torque.  We model it as a PI per wheel (:class:`VelocityLoop`) whose torque saturates at the
   robot's ``wheel_torque_max``, with conditional integration as anti-windup.

The per-step path (:meth:`Firmware.step`) is plain Python floats (PYBULLET-NOTES "Speed").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from twr.planner.errors import RobotParamsError
from twr.planner.robot import CmdVel, RobotParams

from .controller import Command

Pair = tuple[float, float]

# A command beyond this [m/s or rad/s] is cut here before it is truncated: it is far beyond
# every clamp (so the result is the same), and v * 100 of a huge float would overflow int().
_HUGE = 1e9


class CommandError(ValueError):
    """A velocity command the firmware refuses (the last valid command holds)."""

    code = "non_finite"

    def __init__(self, message: str, field: str) -> None:
        super().__init__(message)
        self.message = message
        self.field = field


@dataclass(frozen=True)
class VelocityLoop:
    """Gains of the wheel-velocity PI (the Dynamixel's velocity mode as we model it).

    tau = kp e + ki integral(e), e = qd_target - qd, saturated at +-wheel_torque_max.  Chosen
    for the TurtleBot3 Burger at the 240 Hz physics rate: on a wheel's inertia along a straight
    line (M11 + M12 = 9.4e-4 kg m^2, viscous friction 0.0025 N m s/rad) the closed loop has
    real poles at 26 and 83 rad/s and the PI's zero at ki/kp = 20 rad/s, which gives small
    steps about 10 % overshoot; kp dt / J = 0.44 keeps the sampled loop far from its stability
    limit.  Steps above about 1 rad/s saturate the torque.  tests/test_firmware.py measures the
    step response (docs/ROS2.md has the figures).
    """

    kp: float = 0.1  # N m s/rad
    ki: float = 2.0  # N m / rad

    def __post_init__(self) -> None:
        for name in ("kp", "ki"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"velocity loop {name} must be a finite number >= 0, "
                                 f"got {value!r}")


def truncate(value: float, resolution: float) -> float:
    """``value`` cut to a multiple of ``resolution`` towards zero, as turtlebot3_node does
    (``static_cast<int32_t>(value * 100)`` for a resolution of 0.01: in binary floating point
    0.29 * 100 is 28.999..., so 0.29 becomes 0.28 on the real robot too).  No cut for a
    resolution of 0."""
    if resolution <= 0.0:
        return value
    if value > _HUGE:
        value = _HUGE
    elif value < -_HUGE:
        value = -_HUGE
    return int(value * (1.0 / resolution)) * resolution


def _clamp(value: float, limit: float) -> float:
    return limit if value > limit else -limit if value < -limit else value


def body_command(cmd: CmdVel, v: float, omega: float) -> Pair:
    """(v, omega) after the node's truncation and the firmware's body clamps (steps 1-2)."""
    return (_clamp(truncate(v, cmd.resolution), cmd.linear_max),
            _clamp(truncate(omega, cmd.resolution), cmd.angular_max))


def wheel_targets(cmd: CmdVel, wheel_radius: float, half_track: float, v: float,
                  omega: float) -> Pair:
    """Wheel speeds (right, left) [rad/s] the firmware asks of the motors for a command
    (steps 1-3): each rim speed v +- omega L clamped on its own to ``wheel_linear_max``."""
    v, omega = body_command(cmd, v, omega)
    rim = cmd.wheel_linear_max
    right = _clamp(v + omega * half_track, rim)
    left = _clamp(v - omega * half_track, rim)
    return right / wheel_radius, left / wheel_radius


class Firmware:
    """One robot's base: the last accepted command and a velocity loop per wheel.

    :meth:`command` takes a cmd_vel (v, omega) and holds it until the next one; :meth:`step`
    gives the motor torques for the next physics step from the measured wheel speeds (the
    same interface as :class:`~twr.simulator.controller.WheelController`, so that the
    simulation drives either).
    """

    def __init__(self, robot: RobotParams, dt: float, loop: VelocityLoop | None = None) -> None:
        if robot.cmd_vel is None:
            raise RobotParamsError(
                f"robot {robot.name!r} has no [cmd_vel] table: the TurtleBot3-like simulator "
                "(--ros2) takes the firmware's limits from it (the shipped turtlebot3_burger "
                "has one)",
                field="cmd_vel")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.limits = robot.cmd_vel
        self.loop = loop or VelocityLoop()
        self.dt = dt
        self.wheel_radius = robot.wheel_radius
        self.half_track = robot.half_track
        self.tau_max = (float(robot.wheel_torque_max[0]), float(robot.wheel_torque_max[1]))
        self.received: Pair = (0.0, 0.0)  # the last accepted command, as it came
        self.applied: Pair = (0.0, 0.0)  # the same after the truncation and the body clamps
        self.target: Pair = (0.0, 0.0)  # wheel speeds (right, left) [rad/s]
        self.tau: Pair = (0.0, 0.0)  # the torque of the last step
        self.commands = 0  # accepted commands
        self._integral = [0.0, 0.0]  # [rad] integral of each wheel's speed error

    def command(self, v: float, omega: float) -> None:
        """Accept a velocity command; a non-finite one raises :class:`CommandError` and the
        previous command holds (the real node would cast NaN to an undefined integer)."""
        for value, field in ((v, "twist.linear.x"), (omega, "twist.angular.z")):
            if not math.isfinite(value):
                raise CommandError(f"cmd_vel {field} must be finite, got {value!r}; the "
                                   "last valid command holds", field)
        self.received = (float(v), float(omega))
        self.applied = body_command(self.limits, v, omega)
        self.target = wheel_targets(self.limits, self.wheel_radius, self.half_track, v, omega)
        self.commands += 1

    def step(self, t: float, qd: Pair) -> Command:  # noqa: ARG002 - the drive interface
        """Motor torques (right, left) for the next step from the wheel speeds ``qd``."""
        kp, ki, dt = self.loop.kp, self.loop.ki, self.dt
        integral = self._integral
        tau = [0.0, 0.0]
        for i in (0, 1):
            e = self.target[i] - qd[i]
            acc = integral[i] + e * dt
            u = kp * e + ki * acc
            limit = self.tau_max[i]
            # Conditional integration (anti-windup): at the limit, the integral only takes
            # the error that pulls the torque back off it, so a long saturation (a blocked
            # wheel, a big step) leaves nothing to unwind afterwards.
            if u > limit:
                u = limit
                if e < 0.0:
                    integral[i] = acc
            elif u < -limit:
                u = -limit
                if e > 0.0:
                    integral[i] = acc
            else:
                integral[i] = acc
            tau[i] = u
        self.tau = (tau[0], tau[1])
        moving = self.target[0] != 0.0 or self.target[1] != 0.0
        return Command(self.tau, self.target, "tracking" if moving else "idle", None)
