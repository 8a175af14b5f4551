"""A robot's simulator clock as the planner sees it: the newest measured state and its
extrapolation to now (docs/WIRE.md ``state``: ``t``, ``wall``, ``time_scale``, ``lag``)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any


@dataclass
class MeasuredState:
    t: float
    wall: float
    time_scale: float
    pose: tuple[float, float, float]
    status: str | None
    lag: float = 0.0  # [s of wall time] the simulator was behind its schedule at t
    late_refs: int | None = None  # the simulator's count of plans that started late
    late_last: float = 0.0  # [s] how late the latest of them was

    def sim_now(self, wall_now: float) -> float:
        # A simulator behind its schedule catches up (docs/WIRE.md ``lag``): the sim clock
        # runs ahead of the plain extrapolation by that lag.
        return self.t + (wall_now - self.wall + max(0.0, self.lag)) * self.time_scale


def measured_state(msg: Any) -> MeasuredState | None:
    """The planner's fields of a decoded state message; None when it is not a map or holds a
    non-finite number.  A missing ``t`` or a field of the wrong type raises KeyError,
    TypeError, ValueError, IndexError or OverflowError."""
    if not isinstance(msg, dict):
        return None
    pose = msg.get("pose") or (0.0, 0.0, 0.0)
    state = MeasuredState(
        t=float(msg["t"]),
        wall=float(msg.get("wall", time.time())),
        time_scale=float(msg.get("time_scale", 1.0) or 0.0),
        pose=(float(pose[0]), float(pose[1]), float(pose[2])),
        status=msg.get("status"),
        lag=float(msg.get("lag", 0.0) or 0.0),
        late_refs=msg.get("late_refs") if isinstance(msg.get("late_refs"), int) else None,
        late_last=float(msg.get("late_last", 0.0) or 0.0),
    )
    if not all(math.isfinite(v) for v in (state.t, state.wall, state.time_scale, state.lag,
                                           state.late_last, *state.pose)):
        return None
    return state
