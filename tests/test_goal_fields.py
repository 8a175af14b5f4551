"""The goal fields (planner/goal_fields.py): one table and one parser for the wire's goals,
the command line's flags and the scenarios' options."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest

from twr.planner import PlannerError, PlanOptions, load_robot
from twr.planner.errors import FieldError, ModeError, PathParameterError, UnknownKeyError
from twr.planner.goal_fields import (
    BY_KEY,
    GOAL_FIELDS,
    goal_options,
    parse_goal_fields,
)
from twr.planner.scenario import load_case, parse_scenario, run_scenario
from twr.services.wire.goals import GOAL_KEYS, WIRE_KEYS, Goal, GoalError, goal_from_value

# A bad value of every goal field (type or range) and the error's code.
BAD_VALUES: list[tuple[str, Any, str]] = [
    ("heading", "north", "invalid_field"), ("heading", math.nan, "invalid_field"),
    ("v_final", -0.1, "invalid_field"), ("v_final", 1e3, "invalid_field"),
    ("v_final", None, "invalid_field"), ("mode", "fast", "unknown_mode"),
    ("mode", 3, "invalid_field"), ("r", 0.0, "invalid_field"), ("r", "0.1", "invalid_field"),
    ("m", 2, "invalid_field"), ("m", 3.5, "invalid_field"), ("m", True, "invalid_field"),
    ("wheel_jerk_max", 0, "invalid_field"), ("wheel_jerk_max", math.inf, "invalid_field"),
]


def test_the_table() -> None:
    options = {f.name for f in dataclasses.fields(PlanOptions)}
    for column in ("key", "option", "flag"):
        values = [getattr(f, column) for f in GOAL_FIELDS]
        assert len(set(values)) == len(values), column
    assert {f.option for f in GOAL_FIELDS} <= options
    assert all(f.flag.startswith("--") and f.help and f.metavar for f in GOAL_FIELDS)
    # The wire's keys are the table's and its own, and a Goal has an attribute per field.
    assert set(BY_KEY) | WIRE_KEYS == GOAL_KEYS
    assert set(BY_KEY) <= {f.name for f in dataclasses.fields(Goal)}


def test_parse_converts_json_numbers_and_drops_nulls() -> None:
    fields = parse_goal_fields({"m": 4.0, "r": 1, "heading": None, "v_final": 0})
    assert fields == {"m": 4, "r": 1.0, "v_final": 0.0}
    assert isinstance(fields["m"], int) and isinstance(fields["r"], float)
    opts = goal_options({"heading": 1.5, "mode": "optimal", "wheel_jerk_max": 30},
                        PlanOptions(m=5))
    assert opts == PlanOptions(m=5, final_heading=1.5, mode="optimal", wheel_jerk_max=30.0)


@pytest.mark.parametrize(("key", "value", "code"), BAD_VALUES)
def test_errors_name_the_field_as_spelled(key: str, value: Any, code: str) -> None:
    f = BY_KEY[key]
    for spelling in ("key", "flag"):
        name = getattr(f, spelling)
        with pytest.raises(PlannerError) as info:
            parse_goal_fields({key: value}, spelling=spelling)
        assert info.value.code == code and info.value.field == name
        assert str(info.value).startswith(name) or str(info.value).startswith(f"unknown {name}")


@pytest.mark.parametrize(("key", "value", "code"), [b for b in BAD_VALUES if b[1] is not None])
def test_plan_options_run_the_same_checks(key: str, value: Any, code: str) -> None:
    f = BY_KEY[key]
    if f.kind == "number" and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    with pytest.raises(PlannerError) as info:
        dataclasses.replace(PlanOptions(), **{f.option: value}).validate()
    assert info.value.code == code and info.value.field == f.option
    # As the checks they replaced: range errors are PathParameterErrors, the mode's ModeError.
    assert isinstance(info.value, ModeError if code == "unknown_mode" else PathParameterError)


def test_messages() -> None:
    def message(values: dict[str, Any]) -> str:
        with pytest.raises(PlannerError) as info:
            parse_goal_fields(values, spelling="flag")
        return str(info.value)

    assert message({"v_final": -1.0}) == "--final-speed must be in [0, 100] m/s, got -1.0"
    assert message({"r": 0.0}) == "--r must be > 0 m, got 0.0"
    assert message({"m": 2}) == "--m must be an integer > 2, got 2"
    assert message({"wheel_jerk_max": -5.0}) == "--jerk must be > 0 rad/s^3, got -5.0"
    assert message({"heading": "no"}) == "--final-heading must be a finite number, got str 'no'"
    assert message({"mode": "fast"}) == "unknown --mode 'fast'; expected one of paper, optimal"


def test_unknown_key_and_not_an_object() -> None:
    with pytest.raises(UnknownKeyError) as info:
        parse_goal_fields({"m": 3, "final_heading": 1.0}, where="options")
    assert info.value.code == "unknown_key" and info.value.field == "final_heading"
    assert "in options" in str(info.value) and "heading" in str(info.value)
    with pytest.raises(FieldError) as err:
        parse_goal_fields([["m", 3]], where="options")
    assert err.value.field == "options"


# ---------------------------------------------------------------------- the same parser
@pytest.mark.parametrize(("key", "value", "code"), BAD_VALUES)
def test_scenario_option_fails_as_the_wire_field(key: str, value: Any, code: str) -> None:
    """A bad scenario option gives the wire's code, field and message."""
    with pytest.raises(GoalError) as wire:
        goal_from_value({"points": [[1.0, 0.0]], key: value})
    doc = {**load_case("I"), "options": {key: value}}
    with pytest.raises(PlannerError) as scenario:
        parse_scenario(doc)
    assert (scenario.value.code, scenario.value.field) == (wire.value.code, wire.value.field)
    assert str(scenario.value) == wire.value.message
    assert wire.value.code == code and wire.value.field == key
    with pytest.raises(PlannerError):
        run_scenario(load_robot(), doc)


def test_scenario_options_are_goal_fields() -> None:
    doc = {**load_case("I"), "options": {"m": 4, "mode": "optimal", "heading": 0.5,
                                         "wheel_jerk_max": 300}}
    assert parse_scenario(doc)[2] == PlanOptions(m=4, mode="optimal", final_heading=0.5,
                                                 wheel_jerk_max=300.0)
    assert parse_scenario(load_case("II"))[2] == PlanOptions(m=3)
    # ... and they are a valid goal as they stand (the demo sends them so).
    goal = goal_from_value({"points": [[1.0, 0.0]], **doc["options"]})
    assert goal.options() == parse_scenario(doc)[2]
