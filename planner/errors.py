"""Exceptions of the planner core.

Every error the library raises on bad input derives from :class:`PlannerError` and names
the offending quantity (and the wheel or corner where there is one), so that a service can
forward ``str(exc)`` and ``exc.code`` to its caller unchanged.
"""

from __future__ import annotations


class PlannerError(ValueError):
    """Base class; ``code`` is a short stable identifier used on the wire."""

    code = "planner_error"

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class RobotParamsError(PlannerError):
    """A robot parameter file or value is invalid."""

    code = "invalid_robot"


class WaypointError(PlannerError):
    """The way-points are not usable (NaN, inf, fewer than two distinct points, ...)."""

    code = "invalid_waypoints"


class PathParameterError(PlannerError):
    """A path parameter (r, m, a heading) is out of range."""

    code = "invalid_path_parameter"


class ModeError(PlannerError):
    """An unknown timing-law mode was asked for."""

    code = "unknown_mode"


class InfeasibleError(PlannerError):
    """No plan satisfies the limits (for instance a final speed that cannot be reached)."""

    code = "infeasible"


class ScheduleError(PlannerError):
    """A trajectory document (JSON/msgpack) does not follow the schema."""

    code = "invalid_trajectory"
