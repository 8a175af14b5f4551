"""Map messages of ``twr/<robot>/map`` (services/wire/maps.py): a round trip in both
encodings, and bad messages refused with the field named."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_maps import grid_of, mark, room
from twr.services.wire import MSGPACK, decode, encode
from twr.services.wire.maps import MapMessageError, decode_map, map_message


def test_map_message_round_trip() -> None:
    grid = mark(room(0.05), 100, 0.0, 0.5, 0.0, 0.5)
    for packed, enc in ((True, MSGPACK), (False, "application/json")):
        payload = encode(map_message(grid, ident="m1", packed=packed), enc)
        back, ident, encoding = decode_map(payload)
        assert ident == "m1" and encoding == enc
        assert np.array_equal(back.data, grid.data) and back.origin == grid.origin
    assert decode(encode(map_message(grid), MSGPACK))[0]["width"] == grid.width


def bad_map_messages() -> list[tuple[dict | bytes, str]]:
    good = map_message(grid_of(np.zeros((3, 4))), packed=False)
    out: list[tuple[dict | bytes, str]] = []
    for key, value, field in [
        ("resolution", float("nan"), "resolution"), ("resolution", 1e300, "resolution"),
        ("resolution", -0.1, "resolution"), ("resolution", "0.05", "resolution"),
        ("origin", [0, 0], "origin"), ("origin", [1e300, 0, 0], "origin"),
        ("origin", [0, float("inf"), 0], "origin"), ("origin", "here", "origin"),
        ("width", 5, "data"), ("width", 0, "width"), ("width", 2.5, "width"),
        ("height", -3, "height"), ("height", True, "height"),
        ("data", [0] * 11, "data"), ("data", [0] * 11 + [101], "data"),
        ("data", [0] * 11 + [0.5], "data"), ("data", "cells", "data"),
        ("data", b"\x00" * 11, "data"), ("data", [[0] * 4] * 3, "data"), ("data", [], "data"),
        ("frame_id", 7, "frame_id"), ("id", ["x"], "id"), ("color", "blue", "color"),
    ]:
        out.append(({**good, key: value}, field))
    out.append(({**good, "width": 5000, "height": 5000}, "width"))
    for key in ("resolution", "origin", "width", "height", "data"):
        out.append(({k: v for k, v in good.items() if k != key}, key))
    out += [([1, 2, 3], "payload"), (b"\xc1\xc1", "payload"), (b"", "payload")]
    return out


@pytest.mark.parametrize(("msg", "field"), bad_map_messages())
def test_bad_map_messages_name_the_field(msg: dict | bytes, field: str) -> None:
    payload = msg if isinstance(msg, bytes) else encode(msg, MSGPACK)
    with pytest.raises(MapMessageError) as err:
        decode_map(payload)
    assert err.value.field == field, (err.value.field, err.value.message)
    assert err.value.code in ("invalid_map", "unknown_key", "malformed_payload")
