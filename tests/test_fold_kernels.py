"""The compiled corner arithmetic of the fold (planner/fold_kernels.py) against what it stands
for: eq. 8's control points as planner.path.Bezier5 makes them and the curve's shape key
(bit for bit: plans must not change with it), eq. 23-2 as LineLimits has it, and the
junction speeds read off the TVP profiles themselves (planner.tvp.plan_tvp)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twr.planner import Planner, fold_kernels, load_robot, optimal_kernels
from twr.planner.path import Bezier5
from twr.planner.tvp import AccelLimits, plan_tvp

LIM = Planner(load_robot()).line_limits


def _tvp_speed(v0: float, v1: float, length: float, x: float) -> float:
    """The speed [m/s] at distance x of the line's TVP from v0 to v1 (its profile in s in
    [0, 1], the time where s = x / length found by bisection)."""
    acc = AccelLimits(LIM.accel / length, LIM.decel(v1) / length, LIM.v_max / length)
    prof = plan_tvp(1.0, v0 / length, v1 / length, acc)
    lo, hi = 0.0, prof.duration
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if prof.scalar(mid)[0] < x / length:
            lo = mid
        else:
            hi = mid
    return prof.scalar(0.5 * (lo + hi))[1] * length


@pytest.mark.parametrize("seed", range(4))
def test_corner_at_is_the_python_arithmetic(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lim = fold_kernels.limits_array(LIM)
    for _ in range(200):
        a, p, q = rng.uniform(-5.0, 5.0, (3, 2))
        l_in, l_out = math.hypot(*(p - a)), math.hypot(*(q - p))
        u_in, u_out = (p - a) / l_in, (q - p) / l_out
        r = float(rng.uniform(0.01, 0.5)) * min(l_in, l_out)
        m = int(rng.integers(3, 7))
        v_a = float(rng.uniform(0.0, LIM.v_max))
        v_end = float(rng.choice([0.0, rng.uniform(0.0, 0.1)]))
        (ji_x, ji_y, jj_x, jj_y, d0, v_i, v_j, v_top, decel_top, cp,
         shape) = fold_kernels.corner_at(
            float(a[0]), float(a[1]), v_a, float(p[0]), float(p[1]), float(u_in[0]),
            float(u_in[1]), float(u_out[0]), float(u_out[1]), l_in, l_out, r, m, v_end, lim)
        ji = (float(p[0]) - r * float(u_in[0]), float(p[1]) - r * float(u_in[1]))
        jj = (float(p[0]) + r * float(u_out[0]), float(p[1]) + r * float(u_out[1]))
        assert (ji_x, ji_y, jj_x, jj_y) == ji + jj
        assert d0 == 5.0 / m * r
        curve = Bezier5.corner(ji, p, jj, m)
        assert cp.tobytes() == curve.control_points.tobytes()
        key = optimal_kernels.curve_shape(curve.control_points)
        assert shape.tobytes() == key.tobytes()
        assert v_top == min(v_i, v_j)
        assert decel_top == LIM.decel(v_top)
        # Step 4: the speeds of the two lines' TVPs at the junctions (the incoming one from
        # v_a to rest, where it is feasible; the outgoing one from rest to v_end).
        if v_a * v_a <= 2.0 * LIM.decel(0.0) * l_in:
            assert v_i == pytest.approx(_tvp_speed(v_a, 0.0, l_in, l_in - r), rel=1e-9,
                                        abs=1e-12)
        assert v_j == pytest.approx(_tvp_speed(0.0, v_end, l_out, r), rel=1e-9, abs=1e-12)


def test_adopted_curves_keep_their_key() -> None:
    made = Bezier5.corner((-0.2, 0.0), (0.0, 0.0), (0.1, 0.15), 3)
    key = optimal_kernels.curve_shape(made.control_points)  # (read-only, as the planner's)
    cp = made.control_points.copy()
    curve = Bezier5.adopt(cp, key)
    assert curve.control_points is cp and not cp.flags.writeable
    assert curve.__dict__["_shape"] is key
    assert "_shape" not in Bezier5.adopt(cp.copy()).__dict__
    assert curve.__getstate__() == {"control_points": cp, "kind": "bezier5"}
