"""Compiled arithmetic of one corner of the fold (:func:`planner.algorithm1._corner`).

For a corner distance r, Algorithm 1's
  2. the junctions ji = p - r u_in and jj = p + r u_out;
  3. the control points of eq. 8 (as :meth:`planner.path.Bezier5.corner`) and the curve's
     shape key (:func:`planner.optimal_kernels.shape_key`, by which optimal mode's
     retiming cache knows it);
  4. the speeds v_i and v_j of the two lines' TVPs at the junctions (from the current speed
     to rest over the incoming line, from rest to the end speed over the outgoing one);
and the ingredients of step 9's test made in advance (the curve's speed is at most
min(v_i, v_j), and braking to it takes decel(min(v_i, v_j)), eq. 23-2), in one call: in
Python these are some forty small operations and a numpy array per corner, repeated at each
back-off of r.  The floating-point operations are those of the Python they replace
(:meth:`planner.path.Bezier5.corner`, :meth:`planner.segment_limits.LineLimits.decel`), in
the same order, so a plan is the same to the bit (tests/test_fold_kernels.py compares them,
and the junction speeds with the TVP profiles themselves).  Loaded when a Planner is made
(:func:`warm`; numba is imported then), as :mod:`planner.optimal_kernels` is.
"""

from __future__ import annotations

import math

import numpy as np

from .optimal_kernels import _JIT, njit, shape_key
from .segment_limits import LineLimits


def limits_array(lim: LineLimits) -> np.ndarray:
    """The line limits as :func:`corner_at` reads them: accel, v_max, tau_max (2), c (2),
    m (2)."""
    return np.array((lim.accel, lim.v_max, *lim.tau_max, *lim.c, *lim.m), dtype=float)


@njit(**_JIT)
def decel(lim: np.ndarray, v_final: float) -> float:
    """:meth:`planner.segment_limits.LineLimits.decel` (eq. 23-2) of ``lim``
    (:func:`limits_array`)."""
    return min((lim[2] + lim[4] * v_final) / lim[6], (lim[3] + lim[5] * v_final) / lim[7])


@njit(**_JIT)
def tvp_speed_at(lim: np.ndarray, v0: float, v1: float, length: float, x: float) -> float:
    """Speed of the TVP from v0 to v1 over ``length`` at distance x from its start: the
    least of the ramp up from v0, the ramp down to v1 and the top speed."""
    up = math.sqrt(max(v0 * v0 + 2.0 * lim[0] * x, 0.0))
    down = math.sqrt(max(v1 * v1 + 2.0 * decel(lim, v1) * (length - x), 0.0))
    return min(up, down, lim[1])


@njit(**_JIT)
def corner_at(ax: float, ay: float, v_a: float, px: float, py: float, u_in_x: float,
              u_in_y: float, u_out_x: float, u_out_y: float, l_in: float, l_out: float,
              r: float, m: int, v_end: float, lim: np.ndarray):
    """Steps 2-4 of the corner at p = (px, py) for the corner distance r, the robot at
    a = (ax, ay) with speed v_a on the incoming line (length l_in, unit vector u_in), the
    outgoing line (l_out, u_out) ending at v_end; m of eq. 8; ``lim``: :func:`limits_array`.

    Returns (ji_x, ji_y, jj_x, jj_y, d0, v_i, v_j, v_top, decel_top, cp, shape): the
    junctions, d0 = |f_c'(0)| = |f_c'(1)| = (5/m) r (eq. 9), the junction speeds of step 4,
    v_top = min(v_i, v_j) and decel(v_top), the (6, 2) control points and the (12,) shape
    key."""
    ji_x = px - r * u_in_x
    ji_y = py - r * u_in_y
    jj_x = px + r * u_out_x
    jj_y = py + r * u_out_y
    d0 = 5.0 / m * r
    v_i = tvp_speed_at(lim, v_a, 0.0, l_in, l_in - r)
    v_j = tvp_speed_at(lim, 0.0, v_end, l_out, r)
    v_top = min(v_i, v_j)
    # eq. 8: b_k = (k/m)(p - ji) + ji for k = 0, 1, 2 and b_k = ((5-k)/m)(p - jj) + jj for
    # k = 3, 4, 5
    w0, w1, w2 = 0 / m, 1 / m, 2 / m
    dsx, dsy, dex, dey = px - ji_x, py - ji_y, px - jj_x, py - jj_y
    cp = np.empty((6, 2))
    cp[0, 0], cp[0, 1] = ji_x + w0 * dsx, ji_y + w0 * dsy
    cp[1, 0], cp[1, 1] = ji_x + w1 * dsx, ji_y + w1 * dsy
    cp[2, 0], cp[2, 1] = ji_x + w2 * dsx, ji_y + w2 * dsy
    cp[3, 0], cp[3, 1] = jj_x + w2 * dex, jj_y + w2 * dey
    cp[4, 0], cp[4, 1] = jj_x + w1 * dex, jj_y + w1 * dey
    cp[5, 0], cp[5, 1] = jj_x + w0 * dex, jj_y + w0 * dey
    return (ji_x, ji_y, jj_x, jj_y, d0, v_i, v_j, v_top, decel(lim, v_top), cp,
            shape_key(cp))


def warm() -> None:
    """Load the compiled kernel now (compile it, the first time on a machine)."""
    lim = np.array((1.0, 1.0, 1.0, 1.0, 0.1, 0.1, 1.0, 1.0))
    corner_at(0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.1, 3, 0.0, lim)
