"""The scan message of ``twr/<robot>/scan`` (services/wire/scans.py): round trips, and every
bad message refused with the field named."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from twr.services.wire import MSGPACK, encode
from twr.services.wire.scans import (
    MAX_SCAN_PAYLOAD_BYTES,
    ScanGeometry,
    ScanMessageError,
    decode_scan,
    scan_message,
)

GEO = ScanGeometry(0.0, 2 * math.pi * 359 / 360, 2 * math.pi / 360, 0.0, 0.2, 0.12, 3.5)


def good() -> dict:
    return scan_message("r1", 3.5, 2, (1.0, 2.0, 0.5), GEO, np.full(360, 1.5, np.float32))


def test_round_trip_packed_and_as_a_list() -> None:
    scan = decode_scan(encode(good(), MSGPACK))
    assert scan.geometry == GEO and scan.robot == "r1" and scan.seq == 2 and len(scan.ranges) == 360
    as_list = dict(good(), ranges=[1.5] * 359 + [math.inf])
    scan = decode_scan(json.dumps(as_list).encode())  # Python's JSON writes Infinity
    assert scan.ranges.dtype == np.float32 and scan.ranges[-1] == np.inf
    # A TurtleBot3's LDS-01 says angle_max = 2 pi for its 360 beams: one beam either way.
    assert len(decode_scan(encode(dict(good(), angle_max=2 * math.pi), MSGPACK)).ranges) == 360


@pytest.mark.parametrize(("change", "field"), [
    ({"t": math.nan}, "t"),
    ({"t": "now"}, "t"),
    ({"pose": [1.0, 2.0]}, "pose"),
    ({"pose": [1.0, math.inf, 0.0]}, "pose[1]"),
    ({"angle_increment": 0.0}, "angle_increment"),
    ({"angle_increment": -0.1}, "angle_increment"),
    ({"angle_max": 20.0}, "angle_max"),
    ({"range_min": -1.0}, "range_min"),
    ({"range_max": 0.1}, "range_max"),
    ({"time_increment": -1.0}, "time_increment"),
    ({"ranges": b"\x00" * 7}, "ranges"),
    ({"ranges": b"\x00" * 400}, "ranges"),
    ({"ranges": [1.0, "x"]}, "ranges"),
    ({"ranges": "far"}, "ranges"),
    ({"seq": 1.5}, "seq"),
    ({"frame_id": 3}, "frame_id"),
    ({"colour": 1}, "colour"),
    ({"scan_time": None}, "scan_time"),
])
def test_bad_scans_name_the_field(change: dict, field: str) -> None:
    msg = dict(good(), **change)
    with pytest.raises(ScanMessageError) as err:
        decode_scan(encode(msg, MSGPACK))
    assert err.value.field == field and field in err.value.message
    assert err.value.code in ("invalid_scan", "unknown_key")


def test_missing_fields_and_bad_payloads() -> None:
    for key in ("t", "pose", "angle_min", "range_max", "ranges"):
        msg = good()
        del msg[key]
        with pytest.raises(ScanMessageError) as err:
            decode_scan(encode(msg, MSGPACK))
        assert err.value.field == key
    for payload, code in ((b"\xc1", "malformed_payload"), (b"[1, 2]", "invalid_scan"),
                          (b"x" * (MAX_SCAN_PAYLOAD_BYTES + 1), "payload_too_large")):
        with pytest.raises(ScanMessageError) as err:
            decode_scan(payload)
        assert err.value.code == code and err.value.field == "payload"
