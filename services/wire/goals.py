"""Goal payloads of ``{prefix}/<robot>/waypoints`` and ``{prefix}/<robot>/plan`` (docs/WIRE.md).

Pure parsing and validation, no Zenoh.  Accepted forms::

    {"points": [[x, y], ...], "heading": 1.57, "v_final": 0.0, "mode": "paper",
     "append": false, "r": 0.1, "m": 3, "id": "client id", "execute": true,
     "inflation": 0.05}
    [[x, y], ...]                                   # a bare list of points
    {"x": 1.0, "y": 0.5}                            # a single point (other goal keys allowed)

Every key but ``points`` is optional.  Limits: the payload is refused above
:data:`services.wire.MAX_PAYLOAD_BYTES` bytes *before* it is parsed, and a goal has at
most :data:`MAX_POINTS` (1000) way-points and at least one, each coordinate within
:data:`~twr.planner.waypoints.MAX_COORDINATE` (1e6 m) of the origin.  Every problem raises a
:class:`GoalError` whose ``code`` is stable on the wire, whose ``field`` names the offending
field (``points[2][1]``, ``heading``, ...) and whose message says what was wrong, e.g.
``points[2][1] must be a finite number, got nan``.  Unknown keys are refused by name.

The options (``heading``, ``v_final``, ``mode``, ``r``, ``m``, ``wheel_jerk_max``,
``inflation``) are the planner core's goal fields (:mod:`twr.planner.goal_fields`, which
also parses the command line's and the scenarios'): their types and ranges are checked there,
before planning
(``invalid_field``, ``unknown_mode``).  What depends on the robot or on the path (a
reachable final speed, an ``r`` that fits between corners) is the planner's.  This module
adds what is the wire's own: the points, ``id``, ``append``, ``execute`` and the sizes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from twr.planner.errors import PlannerError, describe
from twr.planner.goal_fields import GOAL_FIELDS, goal_options, parse_goal_fields
from twr.planner.options import PlanOptions
from twr.planner.waypoints import MAX_COORDINATE

from .codec import JSON, MAX_PAYLOAD_BYTES, DecodeError, WireError, check_keys, decode_message

MAX_POINTS = 1000
"""Largest number of way-points in one goal."""

MAX_ID_LENGTH = 200
"""Longest client ``id`` string."""

WIRE_KEYS = frozenset({"points", "append", "id", "execute"})
"""The keys of a goal that are the wire's own; the others are the core's goal fields."""
FIELD_KEYS = frozenset(f.key for f in GOAL_FIELDS)
GOAL_KEYS = WIRE_KEYS | FIELD_KEYS
POINT_KEYS = frozenset({"x", "y"})
ALLOWED_KEYS = tuple(sorted(GOAL_KEYS | POINT_KEYS))  # (sorted: the error lists them)


class GoalError(WireError):
    """A goal payload is unusable; ``code`` and ``field`` go on the wire unchanged.

    Codes: ``malformed_payload`` (not JSON/msgpack, empty), ``payload_too_large``,
    ``invalid_goal`` (wrong shape: not a list/dict, no points, points and x/y together),
    ``invalid_waypoints`` (a point that is not a pair of finite numbers), ``too_many_points``,
    ``unknown_key``, ``invalid_field`` (an option of the wrong type or out of range),
    ``unknown_mode``.
    """

    def __init__(self, code: str, message: str, field: str | None = None,
                 encoding: str = JSON) -> None:
        super().__init__(message, field=field, code=code, encoding=encoding)


@dataclass(frozen=True)
class Goal:
    """A validated goal.  ``None`` means "not given: use the planner's default".

    The attributes other than points, append, id and execute are the goal fields of
    :data:`~twr.planner.goal_fields.GOAL_FIELDS`, by wire key.
    """

    points: tuple[tuple[float, float], ...]
    heading: float | None = None
    v_final: float = PlanOptions.v_final
    mode: str = PlanOptions.mode
    append: bool = False
    r: float | None = None
    m: int | None = None
    id: str | None = None
    execute: bool = True
    wheel_jerk_max: float | None = None
    inflation: float = PlanOptions.inflation

    def options(self) -> PlanOptions:
        """The planner core's options of this goal (None fields keep PlanOptions' defaults)."""
        return goal_options({k: getattr(self, k) for k in FIELD_KEYS}, PlanOptions())


def decode_payload(payload: bytes | bytearray | memoryview) -> tuple[Any, str]:
    """Size check first, then decode JSON or msgpack (sniffed); ``(value, encoding)``."""
    try:
        return decode_message(payload, MAX_PAYLOAD_BYTES)
    except DecodeError as exc:
        raise GoalError(exc.code, exc.message, exc.field) from exc


def decode_goal(payload: bytes | bytearray | memoryview) -> tuple[Goal, str]:
    """Size check, decode (JSON or msgpack, sniffed) and validate; returns ``(goal, encoding)``."""
    value, encoding = decode_payload(payload)
    return goal_from_value(value), encoding


def parse_goal(payload: bytes | bytearray | memoryview) -> Goal:
    """Like :func:`decode_goal` without the encoding."""
    return decode_goal(payload)[0]


def goal_from_value(value: Any) -> Goal:
    """Validate an already decoded goal (dict or list)."""
    if isinstance(value, list | tuple):
        return Goal(points=_points(value, "points"))
    if not isinstance(value, dict):
        raise GoalError(
            "invalid_goal",
            "goal must be an object with 'points', a list of [x, y] points or an object "
            f"with 'x' and 'y', got {describe(value)}",
            "payload",
        )
    try:
        check_keys(value, ALLOWED_KEYS, "goal")
    except WireError as exc:
        raise GoalError(exc.code, exc.message, exc.field) from None
    has_xy = any(k in value for k in POINT_KEYS)
    if "points" in value:
        if has_xy:
            raise GoalError(
                "invalid_goal", "give either 'points' or 'x'/'y', not both", "points"
            )
        points = _points(value["points"], "points")
    elif has_xy:
        for k in ("x", "y"):
            if k not in value:
                raise GoalError("invalid_goal", f"single-point goal is missing '{k}'", k)
        points = ((_coordinate(value["x"], "x"), _coordinate(value["y"], "y")),)
    else:
        raise GoalError("invalid_goal", "goal has no 'points' (nor 'x' and 'y')", "points")

    try:
        fields = parse_goal_fields({k: v for k, v in value.items() if k in FIELD_KEYS})
    except PlannerError as exc:
        raise GoalError(exc.code, str(exc), exc.field) from exc
    ident = value.get("id")
    if ident is not None:
        if isinstance(ident, bool) or not isinstance(ident, str | int):
            raise GoalError(
                "invalid_field", f"id must be a string, got {describe(ident)}", "id"
            )
        ident = str(ident)
        if len(ident) > MAX_ID_LENGTH:
            raise GoalError(
                "invalid_field",
                f"id must be at most {MAX_ID_LENGTH} characters, got {len(ident)}",
                "id",
            )
    return Goal(
        points=points,
        append=_boolean(value.get("append", False), "append"),
        id=ident,
        execute=_boolean(value.get("execute", True), "execute"),
        **fields,
    )


# ---------------------------------------------------------------------------- helpers
def _boolean(value: Any, field: str) -> bool:
    if not isinstance(value, bool):
        raise GoalError(
            "invalid_field", f"{field} must be true or false, got {describe(value)}", field
        )
    return value


def _points(value: Any, field: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, list | tuple):
        raise GoalError(
            "invalid_waypoints", f"{field} must be a list of [x, y] points, got "
            f"{describe(value)}", field,
        )
    if not value:
        raise GoalError("invalid_waypoints", f"{field} must contain at least one point", field)
    if len(value) > MAX_POINTS:
        raise GoalError(
            "too_many_points",
            f"{field} has {len(value)} points, at most {MAX_POINTS} are allowed",
            field,
        )
    out = []
    for i, item in enumerate(value):
        name = f"{field}[{i}]"
        if not isinstance(item, list | tuple) or len(item) != 2:
            raise GoalError(
                "invalid_waypoints", f"{name} must be a pair [x, y], got {describe(item)}", name
            )
        out.append((_coordinate(item[0], f"{name}[0]"), _coordinate(item[1], f"{name}[1]")))
    return tuple(out)


def _coordinate(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise GoalError("invalid_waypoints",
                        f"{field} must be a finite number, got {describe(value)}", field)
    try:
        out = float(value)
    except OverflowError:  # a JSON integer beyond float's range
        out = math.inf
    if not math.isfinite(out):
        raise GoalError("invalid_waypoints",
                        f"{field} must be a finite number, got {describe(value)}", field)
    if abs(out) > MAX_COORDINATE:
        raise GoalError(
            "invalid_waypoints",
            f"{field} = {out:g} m is beyond the workspace limit of {MAX_COORDINATE:g} m", field,
        )
    return out
