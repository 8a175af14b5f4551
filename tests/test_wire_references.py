"""The wheels/ref message of the wire: what the planner builds, the simulator parses."""

from __future__ import annotations

import numpy as np
import pytest

from twr.services.wire import MSGPACK, decode, encode, pack_f8
from twr.services.wire.references import BadReferenceError, build_reference, parse_reference

QD = np.array([[1.0, 2.0], [1.5, 2.5], [2.0, 3.0]])
QDD = np.array([[10.0, 10.0], [10.0, 10.0], [0.0, 0.0]])
TAU = np.array([[0.01, -0.02], [0.011, -0.021], [0.0, 0.0]])


@pytest.mark.parametrize("packed", [True, False])
def test_parse_of_build_round_trips(packed: bool) -> None:
    arrays = ([pack_f8(a) for a in (QD, QDD, TAU)] if packed
              else [a.tolist() for a in (QD, QDD, TAU)])
    msg = build_reference(robot="r1", plan_id="r1-3fa2b1c0-000003", epoch="3fa2b1c0", seq=17,
                          t0=12.34, dt=0.005, qd=arrays[0], qdd=arrays[1], tau_ff=arrays[2],
                          hold=True)
    value, _ = decode(encode(msg, MSGPACK))  # as it travels
    assert value == msg
    seg = parse_reference(value)
    assert (seg.t0, seg.dt, seg.hold, seg.plan_id) == (12.34, 0.005, True, "r1-3fa2b1c0-000003")
    assert seg.qd == [tuple(p) for p in QD.tolist()]
    assert seg.tau_ff == [tuple(p) for p in TAU.tolist()]
    assert seg.end == pytest.approx(12.34 + 3 * 0.005)


def test_build_has_every_field_of_the_wire() -> None:
    msg = build_reference(robot="r1", plan_id="p", epoch="e", seq=1, t0=0.0, dt=0.005,
                          qd=b"", qdd=b"", tau_ff=b"", hold=False)
    assert list(msg) == ["robot", "plan_id", "epoch", "seq", "t0", "dt", "qd", "qdd", "tau_ff",
                         "hold"]  # docs/WIRE.md, in its order


POSE = np.array([[0.0, 0.0, 3.1], [0.01, 0.0, -3.1], [0.02, 0.01, -3.0]])


@pytest.mark.parametrize("packed", [True, False])
def test_pose_is_optional_and_round_trips(packed: bool) -> None:
    pose = pack_f8(POSE) if packed else POSE.tolist()
    msg = build_reference(robot="r1", plan_id="p", epoch="e", seq=1, t0=2.0, dt=0.005,
                          qd=pack_f8(QD), qdd=pack_f8(QDD), tau_ff=pack_f8(TAU), hold=False,
                          pose=pose)
    assert list(msg)[-1] == "pose"
    seg = parse_reference(decode(encode(msg, MSGPACK))[0])
    assert seg.pose_at(2.0) == tuple(POSE[0])
    assert seg.pose_at(2.0025) == pytest.approx((0.005, 0.0, 3.1 + 0.5 * (2 * np.pi - 6.2)))
    assert seg.pose_at(9.0) == tuple(POSE[-1])  # after the last sample: the last pose
    without = dict(msg)
    del without["pose"]
    assert parse_reference(without).pose_at(2.0) is None


@pytest.mark.parametrize("pose, match", [
    (pack_f8(POSE)[:-8], "not a whole number"),
    (pack_f8(POSE[:2]), "pose has 2 samples, qd has 3"),
    (pack_f8(np.where(POSE == 0.01, np.nan, POSE)), "non-finite"),
    ([[0.0, 0.0]] * 3, "triples"),
    ([[0.0, 0.0, "a"]] * 3, "numbers"),
    ("xyz", "packed float64 triples"),
])
def test_bad_pose_is_refused_naming_the_field(pose: object, match: str) -> None:
    msg = build_reference(robot="r1", plan_id="p", epoch="e", seq=1, t0=0.0, dt=0.005,
                          qd=QD.tolist(), qdd=QDD.tolist(), tau_ff=TAU.tolist(), hold=False,
                          pose=pose)
    with pytest.raises(BadReferenceError, match=match) as err:
        parse_reference(msg)
    assert err.value.field == "pose"
