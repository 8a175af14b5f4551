"""A path segment with its timing law: the unit that the timing laws produce and that a
:class:`planner.trajectory.Trajectory` chains."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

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


@dataclass(frozen=True, eq=False, init=False)
class TimedSegment:
    """One path segment and its timing law; ``t_start`` is relative to the trajectory."""

    geometry: Segment
    profile: PhaseProfile
    t_start: float
    target: int = -1  # index of the way-point this segment heads to (-1: unknown)
    corner_r: float | None = None  # the corner distance r used for a curve
    limit: SpeedLimit | None = None  # a speed limit of its own (None: the robot's)

    def __init__(self, geometry: Segment, profile: PhaseProfile, t_start: float,
                 target: int = -1, corner_r: float | None = None,
                 limit: SpeedLimit | None = None) -> None:
        # (the fields at once: a plan makes several per corner, and a frozen dataclass's own
        # __init__ sets each through object.__setattr__)
        self.__dict__.update(geometry=geometry, profile=profile, t_start=t_start,
                             target=target, corner_r=corner_r, limit=limit)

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


class SegmentChain(Sequence[TimedSegment]):
    """Segments chained end to end without copying them: ``items[k]`` (any sequence, e.g.
    a :class:`planner.reuse.Spliced` that shares another plan's segments) starts at
    ``starts[k]``, the running sum of the durations (in order, as :func:`chain_segments`
    adds them: the same doubles).  A segment is made when it is first read, then kept."""

    __slots__ = ("items", "starts", "_cache")

    def __init__(self, items: Sequence[TimedSegment], durations: np.ndarray) -> None:
        self.items = items
        starts = np.empty(len(durations) + 1)
        starts[0] = 0.0
        np.cumsum(durations, out=starts[1:])
        self.starts = starts
        self._cache: list[TimedSegment | None] = [None] * len(durations)

    def __len__(self) -> int:
        return len(self._cache)

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return tuple(self[j] for j in range(*i.indices(len(self))))
        n = len(self._cache)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError("SegmentChain index out of range")
        hit = self._cache[i]
        if hit is None:
            hit = self._cache[i] = self.items[i].shifted(float(self.starts[i]))
        return hit

    def __iter__(self):
        for i in range(len(self._cache)):
            yield self[i]

    def __add__(self, other):
        return tuple(self) + tuple(other)

    def __radd__(self, other):
        return tuple(other) + tuple(self)
