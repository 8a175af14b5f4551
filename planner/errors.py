"""Exceptions of the planner core.

Every error the library raises on bad input derives from :class:`PlannerError` and names
the offending quantity (and the wheel or corner where there is one), so that a service can
forward ``str(exc)`` and ``exc.code`` to its caller unchanged.
"""

from __future__ import annotations

import reprlib
from typing import Any


class PlannerError(ValueError):
    """Base class; ``code`` is a short stable identifier used on the wire."""

    code = "planner_error"

    def __init__(self, message: str, *, field: str | None = None,
                 details: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.field = field
        # Machine-readable facts beside the message (a collision's segment and point):
        # plain JSON values, sent on the wire next to code, message and field.
        self.details = details or {}


class RobotParamsError(PlannerError):
    """A robot parameter file or value is invalid."""

    code = "invalid_robot"


class WaypointError(PlannerError):
    """The way-points are not usable (NaN, inf, fewer than two distinct points, ...)."""

    code = "invalid_waypoints"


class PathParameterError(PlannerError):
    """A path parameter (r, m, a heading) is out of range."""

    code = "invalid_path_parameter"


class FieldError(PathParameterError):
    """A goal field (an option of the table in :mod:`planner.goal_fields`: r, m, v_final, a
    heading, the mode's type, the jerk limit) of the wrong type or out of its range.

    Its code is the wire's ``invalid_field``; it is a PathParameterError because those
    fields are the path's and the timing's parameters.
    """

    code = "invalid_field"


class UnknownKeyError(PlannerError):
    """A key that names no field (in a scenario's options, say)."""

    code = "unknown_key"


class ModeError(PlannerError):
    """An unknown timing-law mode was asked for."""

    code = "unknown_mode"


class InfeasibleError(PlannerError):
    """No plan satisfies the limits (for instance a final speed that cannot be reached)."""

    code = "infeasible"


class MapError(PlannerError):
    """An occupancy grid or a map file is invalid (``field``: ``resolution``, ``origin``,
    ``occupied_thresh``, ``image``, ``data``, ...)."""

    code = "invalid_map"


class CollisionError(PlannerError):
    """A segment of the path, or a way-point, comes closer to an occupied cell than the
    robot's footprint plus the inflation.  ``details``: ``segment`` (index in the route),
    ``point`` (the first colliding point [x, y]), and ``waypoint`` where one is to blame."""

    code = "collision"


class OutsideMapError(CollisionError):
    """A way-point or a point of the path lies outside the occupancy grid."""

    code = "outside_map"


class ScheduleError(PlannerError):
    """A trajectory document (JSON/msgpack) does not follow the schema."""

    code = "invalid_trajectory"


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict = 3, 4, 4, 4
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = 30


def describe(value: Any) -> str:
    """A bad value as error messages quote it: its type and a short repr (``str 'north'``);
    a float as its repr (``nan``)."""
    # reprlib: bounded work and depth whatever the value (deeply nested or huge lists).
    if isinstance(value, float):
        return repr(value)
    text = _REPR.repr(value)
    if len(text) > 40:
        text = text[:37] + "..."
    return f"{type(value).__name__} {text}"
