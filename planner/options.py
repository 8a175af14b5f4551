"""Parameter sets of a planning request."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from .errors import PathParameterError, WaypointError
from .goal_fields import GOAL_FIELDS, MAX_SPEED, check_field
from .spline import KnotRule
from .timing_laws import MODES
from .waypoints import MAX_COORDINATE

__all__ = ["DEFAULT_R", "MAX_SPEED", "MODES", "PlanOptions", "StartState"]

DEFAULT_R = 0.1  # [m] corner distance when none is given (clipped to the room available)


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


@dataclass(frozen=True)
class StartState:
    """Where the robot is: position [m], heading [rad] and speed along the heading [m/s].

    ``heading=None`` means "facing the first way-point": at rest no rotation in place, moving
    no corner on the current line (the planner resolves it with the way-points).
    """

    position: tuple[float, float] = (0.0, 0.0)
    heading: float | None = 0.0
    speed: float = 0.0

    def validate(self) -> None:
        pos = self.position
        if (
            not isinstance(pos, tuple | list)
            or len(pos) != 2
            or not all(_is_number(v) and math.isfinite(v) for v in pos)
        ):
            raise WaypointError(
                f"start position must be two finite numbers, got {pos!r}", field="start.position"
            )
        if any(abs(v) > MAX_COORDINATE for v in pos):
            raise WaypointError(
                f"start position {pos!r} is beyond the workspace limit of {MAX_COORDINATE:.0e} m",
                field="start.position",
            )
        if self.heading is not None and not (
            _is_number(self.heading) and math.isfinite(self.heading)
        ):
            raise PathParameterError(
                f"start heading must be a finite number or None, got {self.heading!r}",
                field="start.heading",
            )
        if (not (_is_number(self.speed) and math.isfinite(self.speed)) or self.speed < 0.0
                or self.speed > MAX_SPEED):
            raise PathParameterError(
                f"start speed must be a number in [0, {MAX_SPEED:g}] m/s, got {self.speed!r}",
                field="start.speed",
            )


@dataclass(frozen=True)
class PlanOptions:
    """Options of the timing law and of the concatenated Bezier path.

    r: corner distance (junctions lie r before and after each way-point); None: DEFAULT_R,
       clipped to the room available.  An explicit r that does not fit is an error.
    m: Bezier control-point parameter of eq. 8, an integer > 2 (the paper uses 3).
    final_heading: yaw at the goal; a way-point is inserted before the goal (Fig. 4b).
    v_final: speed at the goal [m/s].
    pivot_angle: turns sharper than this stop at the way-point and rotate in place.
    wheel_jerk_max: a wheel jerk limit [rad/s^3]: the ramps on lines and rotations become
       jerk-limited (wheel accelerations continuous there); None keeps the paper's TVP.  In
       optimal mode the curves then keep a constant speed and the lines get jerk-limited
       ramps along the speed-dependent torque bound (planner/jerk_ramps.py).
    inflation: on a map, the clearance kept beyond the robot's footprint radius [m]
       (planner/clearance.py); no effect without a map.
    creep_speed: on a map, the speed [m/s] at most where the robot's inflated footprint is
       not in known free space, the floor of the speed cap near it (planner/speed_cap.py).
    """

    mode: str = "paper"
    r: float | None = None
    m: int = 3
    final_heading: float | None = None
    v_final: float = 0.0
    pivot_angle: float = math.radians(170.0)
    approach_distance: float | None = None
    r_backoff: float = 0.7
    r_min: float = 1e-4
    knots: KnotRule = field(default_factory=KnotRule)
    wheel_jerk_max: float | None = None  # [rad/s^3] None: no jerk limit (the paper's TVP)
    inflation: float = 0.0  # [m] clearance beyond the footprint on a map
    creep_speed: float = 0.05  # [m/s] speed in space that is not known free, on a map

    def validate(self) -> None:
        if self.__dict__.get("_valid"):  # (frozen: once valid, always; a plan validates)
            return
        # The goal fields' checks (planner/goal_fields.py), named as the fields here.
        for f in GOAL_FIELDS:
            value = getattr(self, f.option)
            if value is None and f.option in _UNSET_IS_NONE:
                continue
            check_field(f, value, f.option)
        if not 0.0 < self.pivot_angle <= math.pi:
            raise PathParameterError("pivot_angle must be in (0, pi]", field="pivot_angle")
        if not 0.0 < self.r_backoff < 1.0:
            raise PathParameterError("r_backoff must be in (0, 1)", field="r_backoff")
        if not (_is_number(self.creep_speed) and 0.0 < self.creep_speed <= MAX_SPEED):
            raise PathParameterError(f"creep_speed must be in (0, {MAX_SPEED:g}] m/s, got "
                                     f"{self.creep_speed!r}", field="creep_speed")
        if self.approach_distance is not None and not self.approach_distance > 0.0:
            raise PathParameterError("approach_distance must be > 0", field="approach_distance")
        if not isinstance(self.knots, KnotRule):
            raise PathParameterError("knots must be a KnotRule", field="knots")
        self.knots.validate()
        object.__setattr__(self, "_valid", True)


# Options whose default None means "not set" (r, final_heading, wheel_jerk_max).
_UNSET_IS_NONE = frozenset(f.name for f in fields(PlanOptions) if f.default is None)
