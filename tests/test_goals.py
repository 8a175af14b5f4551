"""Goal payload parsing and validation (services/goals.py): pure, no Zenoh."""

from __future__ import annotations

import json
import math

import msgpack
import pytest

from twr.services.wire import JSON, MAX_PAYLOAD_BYTES, MSGPACK
from twr.services.wire.goals import (
    MAX_POINTS,
    Goal,
    GoalError,
    decode_goal,
    goal_from_value,
    parse_goal,
)


def js(value: object) -> bytes:
    return json.dumps(value).encode()


# ---------------------------------------------------------------------------- accepted
def test_full_object() -> None:
    goal, enc = decode_goal(js({
        "points": [[1, 0], [1.5, 2.0]], "heading": 1.57, "v_final": 0.0, "mode": "paper",
        "append": True, "r": 0.1, "m": 3, "id": "client-7", "execute": False,
    }))
    assert enc == JSON
    assert goal == Goal(points=((1.0, 0.0), (1.5, 2.0)), heading=1.57, v_final=0.0,
                        mode="paper", append=True, r=0.1, m=3, id="client-7", execute=False)
    assert all(isinstance(c, float) for p in goal.points for c in p)


def test_defaults() -> None:
    goal = parse_goal(b'{"points": [[1, 0]]}')
    assert goal == Goal(points=((1.0, 0.0),))
    assert goal.heading is None and goal.r is None and goal.m is None and goal.id is None
    assert goal.v_final == 0.0 and goal.mode == "paper"
    assert goal.append is False and goal.execute is True


def test_bare_list() -> None:
    assert parse_goal(b"[[1, 0], [2, 1]]").points == ((1.0, 0.0), (2.0, 1.0))


def test_single_point() -> None:
    assert parse_goal(b'{"x": 1.0, "y": 0.5}').points == ((1.0, 0.5),)


def test_single_point_with_options() -> None:
    goal = parse_goal(b'{"x": 1, "y": 2, "heading": 0.5, "execute": false}')
    assert goal.points == ((1.0, 2.0),) and goal.heading == 0.5 and not goal.execute


def test_msgpack() -> None:
    goal, enc = decode_goal(msgpack.packb({"points": [[1.0, 0.0]], "m": 4}))
    assert enc == MSGPACK and goal.m == 4 and goal.points == ((1.0, 0.0),)


def test_msgpack_bare_list() -> None:
    goal, enc = decode_goal(msgpack.packb([[0.5, 0.5]]))
    assert enc == MSGPACK and goal.points == ((0.5, 0.5),)


def test_leading_whitespace_and_tuples() -> None:
    assert parse_goal(b'  \n {"points": [[1, 2]]}').points == ((1.0, 2.0),)
    assert goal_from_value({"points": ((1, 2),)}).points == ((1.0, 2.0),)


def test_integral_float_m_and_int_id() -> None:
    goal = goal_from_value({"points": [[1, 0]], "m": 3.0, "id": 42})
    assert goal.m == 3 and isinstance(goal.m, int) and goal.id == "42"


def test_null_optionals() -> None:
    goal = goal_from_value({"points": [[1, 0]], "heading": None, "r": None, "m": None,
                            "id": None})
    assert goal == Goal(points=((1.0, 0.0),))


def test_max_points_accepted() -> None:
    pts = [[float(i), 0.0] for i in range(1, MAX_POINTS + 1)]
    assert len(parse_goal(js({"points": pts})).points) == MAX_POINTS


# ---------------------------------------------------------------------------- refused
def err(payload: bytes | object) -> GoalError:
    with pytest.raises(GoalError) as info:
        if isinstance(payload, bytes | bytearray):
            parse_goal(payload)
        else:
            goal_from_value(payload)
    exc = info.value
    assert exc.code and exc.message and str(exc) == exc.message
    return exc


def test_nan_names_the_coordinate() -> None:
    exc = err(b'{"points": [[0, 0], [1, 1], [2, NaN]]}')
    assert exc.code == "invalid_waypoints" and exc.field == "points[2][1]"
    assert exc.message == "points[2][1] must be a finite number, got nan"


@pytest.mark.parametrize("literal", ["Infinity", "-Infinity"])
def test_inf(literal: str) -> None:
    exc = err(f'[[{literal}, 0]]'.encode())
    assert exc.field == "points[0][0]" and "finite" in exc.message and "inf" in exc.message


def test_inf_from_msgpack() -> None:
    exc = err(msgpack.packb({"points": [[1.0, math.inf]]}))
    assert exc.field == "points[0][1]"


def test_huge_integer_coordinate() -> None:
    exc = err(b'{"points": [[1' + b"0" * 400 + b', 0]]}')
    assert exc.code == "invalid_waypoints" and exc.field == "points[0][0]"
    assert exc.message.startswith("points[0][0] must be a finite number, got int 1000")


def test_string_coordinate() -> None:
    exc = err({"points": [[1, "2"]]})
    assert exc.code == "invalid_waypoints" and exc.field == "points[0][1]"
    assert "str" in exc.message and "'2'" in exc.message


def test_bool_coordinate() -> None:
    assert err({"points": [[True, 0]]}).field == "points[0][0]"


@pytest.mark.parametrize("point", [[1], [1, 2, 3], "ab", 5, {"x": 1, "y": 2}, None])
def test_bad_point_shape(point: object) -> None:
    exc = err({"points": [[0, 0], point]})
    assert exc.code == "invalid_waypoints" and exc.field == "points[1]"


def test_missing_points() -> None:
    exc = err({"heading": 1.0})
    assert exc.code == "invalid_goal" and exc.field == "points"


def test_empty_points() -> None:
    assert err({"points": []}).field == "points"
    assert err(b"[]").code == "invalid_waypoints"


def test_points_not_a_list() -> None:
    exc = err({"points": "1,0"})
    assert exc.code == "invalid_waypoints" and exc.field == "points"


def test_too_many_points() -> None:
    exc = err({"points": [[float(i), 0.0] for i in range(MAX_POINTS + 1)]})
    assert exc.code == "too_many_points" and exc.field == "points"
    assert str(MAX_POINTS) in exc.message


def test_payload_too_large_before_parsing() -> None:
    # Not even valid JSON: the size check comes first.
    exc = err(b"{" + b" " * MAX_PAYLOAD_BYTES + b"}")
    assert exc.code == "payload_too_large" and exc.field == "payload"


def test_unknown_key() -> None:
    exc = err({"points": [[1, 0]], "speed": 1.0})
    assert exc.code == "unknown_key" and exc.field == "speed" and "'speed'" in exc.message


def test_non_string_key_from_msgpack() -> None:
    exc = err(msgpack.packb({"points": [[1, 0]], 7: 1}))
    assert exc.code == "unknown_key" and exc.field == "7"


@pytest.mark.parametrize("mode", [3, None, "", ["paper"], True])
def test_bad_mode_type(mode: object) -> None:
    exc = err({"points": [[1, 0]], "mode": mode})
    assert exc.code == "invalid_field" and exc.field == "mode"


@pytest.mark.parametrize("key", ["append", "execute"])
@pytest.mark.parametrize("value", ["yes", 1, 0, None, "true"])
def test_flags_must_be_bool(key: str, value: object) -> None:
    exc = err({"points": [[1, 0]], key: value})
    assert exc.code == "invalid_field" and exc.field == key and "true or false" in exc.message


@pytest.mark.parametrize(
    ("key", "value"),
    [("heading", "north"), ("heading", math.nan), ("heading", math.inf), ("v_final", -0.1),
     ("v_final", "0"), ("v_final", None), ("r", 0.0), ("r", -1.0), ("r", math.nan),
     ("m", 3.5), ("m", "3"), ("m", True), ("id", ["a"]), ("id", True), ("id", "x" * 201)],
)
def test_bad_options(key: str, value: object) -> None:
    exc = err({"points": [[1, 0]], key: value})
    assert exc.code == "invalid_field" and exc.field == key
    assert exc.message.startswith(key)


def test_points_and_xy_together() -> None:
    exc = err({"points": [[1, 0]], "x": 1, "y": 0})
    assert exc.code == "invalid_goal"


def test_single_point_missing_y() -> None:
    exc = err({"x": 1.0})
    assert exc.code == "invalid_goal" and exc.field == "y"


def test_single_point_nan() -> None:
    exc = err(b'{"x": NaN, "y": 0}')
    assert exc.field == "x" and exc.code == "invalid_waypoints"


@pytest.mark.parametrize("value", [3, "go", None, 1.5, True])
def test_wrong_top_level_type(value: object) -> None:
    exc = err(value)
    assert exc.code == "invalid_goal" and exc.field == "payload"


@pytest.mark.parametrize("raw", [b"{not json", b'{"points": [[1, 0]]', b"\xc1", b"   "])
def test_malformed_payload(raw: bytes) -> None:
    exc = err(raw)
    assert exc.code == "malformed_payload" and exc.field == "payload"


def test_empty_payload() -> None:
    exc = err(b"")
    assert exc.code == "malformed_payload" and "empty" in exc.message


def test_deeply_nested_json() -> None:
    exc = err(b"[" * 100_000)
    assert exc.code == "malformed_payload" and exc.field == "payload"


def test_json_scalar_payload() -> None:
    assert err(b"42").code == "invalid_goal"


def test_wheel_jerk_max() -> None:
    assert parse_goal(b'{"points": [[1, 0]], "wheel_jerk_max": 50}').wheel_jerk_max == 50.0
    for bad in (b"0", b"-1", b'"x"', b"NaN"):
        with pytest.raises(GoalError) as info:
            parse_goal(b'{"points": [[1, 0]], "wheel_jerk_max": ' + bad + b"}")
        assert info.value.field == "wheel_jerk_max"
