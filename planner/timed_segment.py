"""A path segment with its timing law: the unit that the timing laws produce and that a
:class:`planner.trajectory.Trajectory` chains."""

from __future__ import annotations

from dataclasses import dataclass

from .path import Segment
from .profile import PhaseProfile


@dataclass(frozen=True)
class SpeedLimit:
    """A segment's own speed limit on top of the robot's (:mod:`planner.speed_cap`, near
    unknown space): ``top`` the largest linear speed [m/s] anywhere on it, ``brake`` the
    largest linear deceleration [m/s^2] on it (None: the robot's own).  The fold's timing
    and the retimings keep it."""

    top: float
    brake: float | None = None


@dataclass(frozen=True, eq=False)
class TimedSegment:
    """One path segment and its timing law; ``t_start`` is relative to the trajectory."""

    geometry: Segment
    profile: PhaseProfile
    t_start: float
    target: int = -1  # index of the way-point this segment heads to (-1: unknown)
    corner_r: float | None = None  # the corner distance r used for a curve
    limit: SpeedLimit | None = None  # a speed limit of its own (None: the robot's)

    @property
    def duration(self) -> float:
        return self.profile.duration

    @property
    def t_end(self) -> float:
        return self.t_start + self.profile.duration

    def shifted(self, t_start: float) -> TimedSegment:
        return TimedSegment(self.geometry, self.profile, t_start, self.target, self.corner_r,
                            self.limit)


def chain_segments(parts: list[TimedSegment]) -> tuple[TimedSegment, ...]:
    """Re-time consecutive segments so that each starts where the previous one ends."""
    out = []
    t = 0.0
    for seg in parts:
        out.append(seg.shifted(t))
        t += seg.duration
    return tuple(out)
