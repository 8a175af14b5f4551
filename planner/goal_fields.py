"""The goal fields: the options a goal sets, as the wire, the command line and scenarios
name them.

A goal reaches the planner as a wire message (``services/wire/goals.py``), as flags of
``twr plan`` and ``twr send`` (``services/tools/cli.py``) and as a scenario's
``"options"`` (:mod:`planner.scenario`).  :data:`GOAL_FIELDS` is the one table of its
fields: wire key, type and range, the :class:`~planner.options.PlanOptions` field it
feeds, flag and help text.  :func:`parse_goal_fields` is the one parser all of them use,
and errors name the field as the caller spelled it (``spelling="key"``: the wire key, also
a scenario's; ``spelling="flag"``: the command line's), e.g.
``--final-speed must be in [0, 100] m/s, got -1.0``.

Every check of a field is written once, in :func:`check_field`: its type (a finite number,
an integer, a non-empty string) and its own range (:class:`~planner.errors.FieldError`,
code ``invalid_field``), and for the mode the set of timing laws
(:class:`~planner.errors.ModeError`, ``unknown_mode``).  :meth:`PlanOptions.validate` runs
the same checks on options built in Python.  What depends on the robot or on the path (a
final speed the robot can reach, an r that fits between the way-points) is the planner's.
The wire adds only what is its own: ``points``, ``id``, ``append``, ``execute`` and the
payload's size.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Literal

from .errors import FieldError, ModeError, UnknownKeyError, describe
from .timing_laws import MODES

if TYPE_CHECKING:
    from .options import PlanOptions

# [m/s] speeds above this are input errors, not robots (they would overflow the
# kinematics; whether a robot reaches a lower one is the planner's to say)
MAX_SPEED = 100.0
MAX_INFLATION = 10.0  # [m] a margin around a robot, not around a building

Kind = Literal["number", "integer", "name"]
Spelling = Literal["key", "flag"]


@dataclass(frozen=True)
class GoalField:
    """One field of a goal.

    kind: "number" (a finite float; an integer is taken as one), "integer" (an integral
       float is taken as one) or "name" (a non-empty string among ``choices``).
    minimum, exclusive_minimum, maximum: the range (inclusive unless said otherwise).
    nullable: None (JSON null) means "not given", as an absent key: the planner's default.
    """

    key: str  # wire key, and the key in a scenario's "options"
    option: str  # the PlanOptions field it sets
    kind: Kind
    flag: str  # the flag of `twr plan` and `twr send`
    metavar: str
    help: str
    unit: str = ""
    minimum: float | None = None
    exclusive_minimum: bool = False
    maximum: float | None = None
    choices: tuple[str, ...] = ()
    nullable: bool = True

    def range_text(self) -> str:
        """The range as messages state it: ``> 0 m``, ``in [0, 100] m/s``, ``an integer > 2``."""
        lo, hi = self.minimum, self.maximum
        if lo is not None and hi is not None:
            text = f"in {'(' if self.exclusive_minimum else '['}{lo:g}, {hi:g}]"
        elif lo is not None:
            text = f"{'>' if self.exclusive_minimum else '>='} {lo:g}"
        elif hi is not None:
            text = f"<= {hi:g}"
        else:
            text = "any value"
        if self.kind == "integer":
            text = f"an integer {text}"
        return f"{text} {self.unit}" if self.unit else text

    def in_range(self, value: float) -> bool:
        lo, hi = self.minimum, self.maximum
        if lo is not None and (value <= lo if self.exclusive_minimum else value < lo):
            return False
        return hi is None or value <= hi


GOAL_FIELDS: tuple[GoalField, ...] = (
    GoalField("heading", "final_heading", "number", "--final-heading", "RAD",
              "yaw at the goal (default: free)", unit="rad"),
    GoalField("v_final", "v_final", "number", "--final-speed", "M_PER_S",
              "speed at the goal (default 0)", unit="m/s", minimum=0.0, maximum=MAX_SPEED,
              nullable=False),
    GoalField("mode", "mode", "name", "--mode", "MODE",
              f"timing law: {' or '.join(MODES)} (default paper)", choices=MODES,
              nullable=False),
    GoalField("r", "r", "number", "--r", "M",
              "corner distance r: the curve's junctions lie r before and after each "
              "way-point (default: 0.1 m, clipped to the room available)", unit="m",
              minimum=0.0, exclusive_minimum=True),
    GoalField("m", "m", "integer", "--m", "INT", "Bezier parameter m of eq. 8 (default 3)",
              minimum=2, exclusive_minimum=True),
    GoalField("wheel_jerk_max", "wheel_jerk_max", "number", "--jerk", "RAD_PER_S3",
              "wheel jerk limit: jerk-limited ramps on lines and rotations (default: none, "
              "the paper's trapezoids)", unit="rad/s^3", minimum=0.0, exclusive_minimum=True),
    GoalField("inflation", "inflation", "number", "--inflation", "M",
              "on a map: clearance kept beyond the robot's footprint radius (default 0)",
              unit="m", minimum=0.0, maximum=MAX_INFLATION, nullable=False),
)
"""The goal fields, in the order the wire documents them (and errors are reported)."""

BY_KEY: Mapping[str, GoalField] = {f.key: f for f in GOAL_FIELDS}


def _finite_number(value: Any) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int beyond float's range
        return False


def check_field(f: GoalField, value: Any, name: str) -> None:
    """Raise unless ``value`` is of ``f``'s type and in its range; messages start with
    ``name``, the field as the caller spells it, which is also the error's ``field``."""
    if f.kind == "name":
        if not isinstance(value, str) or not value:
            raise FieldError(f"{name} must be a non-empty string, got {describe(value)}",
                             field=name)
        if value not in f.choices:
            # "name" is the mode's kind: an unknown one has the wire's own code.
            raise ModeError(f"unknown {name} {value!r}; expected one of {', '.join(f.choices)}",
                            field=name)
        return
    if f.kind == "integer":
        ok, what = isinstance(value, int) and not isinstance(value, bool), "an integer"
    else:
        ok, what = _finite_number(value), "a finite number"
    if not ok:
        raise FieldError(f"{name} must be {what}, got {describe(value)}", field=name)
    if not f.in_range(value):
        raise FieldError(f"{name} must be {f.range_text()}, got {value!r}", field=name)


def _from_json(f: GoalField, value: Any) -> Any:
    """JSON's numbers as the field's type: 3 as 3.0 for a number, 3.0 as 3 for an integer."""
    if f.kind == "number" and isinstance(value, int) and not isinstance(value, bool):
        try:
            return float(value)
        except OverflowError:
            return value  # check_field refuses it
    if f.kind == "integer" and isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def parse_goal_fields(values: Any, *, spelling: Spelling = "key",
                      where: str = "goal") -> dict[str, Any]:
    """The goal fields given in ``values`` (a mapping by wire key), checked, as
    ``{key: value}``; a nullable field given as None is left out (not given).

    ``spelling`` names the fields in errors by their ``"key"`` or their ``"flag"``;
    ``where`` names ``values`` in the errors about it as a whole (not a mapping, a key
    that is no goal field).
    """
    if not isinstance(values, Mapping):
        raise FieldError(f"{where} must be an object, got {describe(values)}", field=where)
    for key in values:
        if key not in BY_KEY:
            name = key if isinstance(key, str) and key else repr(key)
            raise UnknownKeyError(
                f"unknown key {key!r} in {where} (allowed: {', '.join(sorted(BY_KEY))})",
                field=name,
            )
    out: dict[str, Any] = {}
    for f in GOAL_FIELDS:
        if f.key not in values or (values[f.key] is None and f.nullable):
            continue
        value = _from_json(f, values[f.key])
        check_field(f, value, getattr(f, spelling))
        out[f.key] = value
    return out


def goal_options(values: Any, base: PlanOptions, *, spelling: Spelling = "key",
                 where: str = "goal") -> PlanOptions:
    """``base`` with the goal fields given in ``values`` (:func:`parse_goal_fields`)."""
    fields = parse_goal_fields(values, spelling=spelling, where=where)
    return replace(base, **{BY_KEY[k].option: v for k, v in fields.items()})
