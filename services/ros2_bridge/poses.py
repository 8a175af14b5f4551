"""Where the robot was at a given time of its clock, from its recent odometry: the pose a
laser scan is placed at (``twr/<robot>/scan`` carries it, docs/WIRE.md).

A scan's stamp falls between two odometry samples (20 Hz on a TurtleBot3) or after the
newest one (the scan came first).  Between two samples the pose is interpolated (position
linearly, heading along the shorter turn); after the newest it is advanced with the newest
sample's twist (the unicycle's exact arc, as the command loop does), for at most
``max_ahead``; a stamp before the oldest sample kept, or too far beyond the newest, is refused
(``no_odometry``, field ``header.stamp``): the scan cannot be placed.
"""

from __future__ import annotations

import bisect
from collections import deque

from twr.services.ros2.messages import MessageError

from .odometry import OdomSample
from .tracking import Pose, advance, wrap


class PoseHistory:
    """The good odometry samples of the last ``keep`` seconds of the robot's clock."""

    def __init__(self, keep: float, max_ahead: float) -> None:
        self.keep = keep
        self.max_ahead = max_ahead
        self._samples: deque[OdomSample] = deque()

    def add(self, s: OdomSample) -> None:
        """A good sample, later than the ones before (the odometry checks say so)."""
        self._samples.append(s)
        while self._samples and self._samples[0].t < s.t - self.keep:
            self._samples.popleft()

    def clear(self) -> None:
        """Forget everything (the odometry was rebased: the old poses are another frame's)."""
        self._samples.clear()

    def pose_at(self, t: float) -> Pose:
        """The robot's pose at time ``t`` of its clock; MessageError when it is not known."""
        if not self._samples:
            raise MessageError("no odometry yet: a scan is placed at the robot's pose from "
                               "its odometry", "header.stamp", "no_odometry")
        first, last = self._samples[0], self._samples[-1]
        if t >= last.t:
            if t - last.t > self.max_ahead:
                raise MessageError(
                    f"header.stamp {t:.3f} s is {t - last.t:.3f} s after the newest odometry "
                    f"(at most {self.max_ahead:g} s is extrapolated)", "header.stamp",
                    "no_odometry")
            return advance((last.x, last.y, last.yaw), last.v, last.omega, t - last.t)
        if t < first.t:
            raise MessageError(
                f"header.stamp {t:.3f} s is before the odometry kept (from {first.t:.3f} s)",
                "header.stamp", "no_odometry")
        times = [s.t for s in self._samples]
        k = bisect.bisect_right(times, t)  # samples[k-1].t <= t < samples[k].t
        a, b = self._samples[k - 1], self._samples[k]
        w = (t - a.t) / (b.t - a.t)
        return (a.x + w * (b.x - a.x), a.y + w * (b.y - a.y),
                wrap(a.yaw + w * wrap(b.yaw - a.yaw)))
