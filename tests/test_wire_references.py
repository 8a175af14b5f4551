"""The wheels/ref message of the wire: what the planner builds, the simulator parses."""

from __future__ import annotations

import numpy as np
import pytest

from twr.services.wire import MSGPACK, decode, encode, pack_f8
from twr.services.wire.references import build_reference, parse_reference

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
