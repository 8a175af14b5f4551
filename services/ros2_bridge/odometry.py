"""The robot's odometry as the bridge takes it: consecutive samples must be consistent.

A sample is consistent with the previous one when its stamp is later, the stamps advanced as
much as the receipt times did (within ``clock_tolerance``), and the pose moved no more than
the robot could (``OdomChecks``).  What a user wants from odometry that jumps:

* a single bad sample (a glitch) changes nothing: it is refused and reported, and the next
  sample is checked against the last good one;
* odometry that stays elsewhere (the odometry was reset, the robot's clock jumped) is stale:
  every sample is refused until ``rebase_samples`` of them in a row agree with each other;
  meanwhile the bridge's odometry watchdog stops the robot.  Then those samples are the
  robot's odometry (:attr:`Verdict.rebased`): the plan that was being followed is in the old
  frame or time base, and the bridge drops it (docs/ROS2.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from twr.services.ros2.messages import MessageError

from .settings import OdomChecks
from .tracking import wrap


@dataclass(frozen=True)
class OdomSample:
    """One odometry sample: ``t`` its stamp (the robot's clock), ``wall`` its receipt."""

    t: float
    wall: float
    x: float
    y: float
    yaw: float
    v: float
    omega: float
    child_frame: str = ""


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    rebased: bool = False  # accepted as the start of new odometry after a jump
    error: MessageError | None = None


class OdomTracker:
    """The last good odometry sample of a robot and the check of every new one."""

    def __init__(self, checks: OdomChecks, top_speed: float, top_rate: float) -> None:
        self.checks = checks
        self.top_speed = top_speed  # [m/s]
        self.top_rate = top_rate  # [rad/s]
        self.last: OdomSample | None = None
        self._chain: list[OdomSample] = []  # consistent samples since a jump

    @property
    def jumped(self) -> bool:
        """Whether samples are being refused as inconsistent with the last good one."""
        return bool(self._chain)

    def inconsistency(self, a: OdomSample, b: OdomSample) -> MessageError | None:
        """Why ``b`` cannot follow ``a``; None when it can."""
        c = self.checks
        dt = b.t - a.t
        if dt <= 0.0:
            return MessageError(f"odometry stamp {b.t:.6f} s is not after the previous one "
                                f"({a.t:.6f} s)", "header.stamp", "odom_out_of_order")
        # Only stamps that run ahead of the receipt clock: samples that arrive late (a
        # loaded machine, a stalled link) lag it, and are the robot's odometry all the same;
        # a robot clock that went back is out of order.
        drift = dt - (b.wall - a.wall)
        if drift > c.clock_tolerance:
            return MessageError(f"odometry stamps advanced {dt:.3f} s in {b.wall - a.wall:.3f} "
                                "s of wall time: the robot's clock jumped", "header.stamp",
                                "odom_clock_jump")
        step = math.hypot(b.x - a.x, b.y - a.y)
        reach = c.speed_factor * self.top_speed * dt + c.step_margin
        if step > reach:
            return MessageError(f"odometry pose jumped {step:.3f} m in {dt:.3f} s (at most "
                                f"{reach:.3f} m is possible)", "pose.pose.position",
                                "odom_jump")
        turn = abs(wrap(b.yaw - a.yaw))
        reach = c.speed_factor * self.top_rate * dt + c.yaw_margin
        if turn > reach:
            return MessageError(f"odometry heading jumped {turn:.3f} rad in {dt:.3f} s (at "
                                f"most {reach:.3f} rad is possible)", "pose.pose.orientation",
                                "odom_jump")
        return None

    def take(self, s: OdomSample) -> Verdict:
        if self.last is None:
            self.last = s
            return Verdict(True)
        err = self.inconsistency(self.last, s)
        if err is None:
            self.last = s
            self._chain.clear()
            return Verdict(True)
        if self._chain and self.inconsistency(self._chain[-1], s) is None:
            self._chain.append(s)
        else:
            self._chain = [s]
        if len(self._chain) >= self.checks.rebase_samples:
            self.last = s
            self._chain.clear()
            return Verdict(True, rebased=True, error=err)
        return Verdict(False, error=err)
