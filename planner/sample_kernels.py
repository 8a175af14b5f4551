"""A trajectory's wheel references at many times in one compiled call: what the planner
service streams (docs/WIRE.md ``wheels/ref``: qd, qdd, tau and the planned pose per sample).

:meth:`planner.trajectory.Trajectory.sample` gives the same quantities (and more) with a
handful of numpy calls per segment the times fall in, each a few microseconds whatever its
length; a goal's first window waits for them on its way to the robot.  Here one loop over
the times does the same floating-point operations as those calls, per sample:

* the segment: the last start <= t (``Trajectory.locate``), t clipped to [0, duration];
* its profile at tau = t - t_start clipped to the profile (``PhaseProfile.evaluate``):
  phase k with t_k <= tau, dt = tau - t_k, sdd = a_k + j_k dt, sd = sd_k + (a_k + j_k dt / 2)
  dt, s = s_k + (sd_k + (a_k / 2 + j_k dt / 6) dt) dt;
* its geometry at s (``Line``, ``Rotation``, ``Bezier5``: position, heading, zeta' and
  zeta''), the Bezier curve's sums over its power basis taken in the order of the powers;
* eq. 18: qd = J^-1 zeta' sd, qdd = J^-1 (zeta' sdd + zeta'' sd^2); eq. 3-4: tau = M qdd
  + k [qd_2 (qd_1 - qd_2), -qd_1 (qd_1 - qd_2)] + f_v qd.

The results agree with ``Trajectory.sample`` to rounding (the products with the 2 x 2 and
6 x 8 matrices may sum in another order there: a few ulp; tests/test_sample_kernels.py).
Imported at the first call; the planner service, which samples every plan it streams, loads
it at start-up (:func:`warm`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .optimal_kernels import _JIT, _zeta_of, njit

LINE, ROTATION, BEZIER = 0, 1, 2
GEOMETRY = 48  # floats per segment's geometry row (a Bezier curve's 6 x 8 power basis)
_KINDS = {"line": LINE, "rotation": ROTATION, "bezier5": BEZIER}


@njit(**_JIT)
def references(t: np.ndarray, starts: np.ndarray, k0: int, kinds: np.ndarray,
               t_start: np.ndarray, geo: np.ndarray, offsets: np.ndarray, pt: np.ndarray,
               ps: np.ndarray, psd: np.ndarray, psdd: np.ndarray, pj: np.ndarray,
               j_inv: np.ndarray, mass: np.ndarray, k: float, fv: np.ndarray,
               qd: np.ndarray, qdd: np.ndarray, tau_out: np.ndarray, pose: np.ndarray
               ) -> None:
    """``qd[i]``, ``qdd[i]``, ``tau_out[i]`` (N, 2) and ``pose[i]`` = (x, y, yaw) (N, 3) at
    ``t[i]`` (module docstring).  ``starts``: the trajectory's segment starts and its
    duration (n + 1, ``Trajectory.locate``'s); segments ``k0 ..`` (every one a time falls
    in) packed: ``kinds``, their own ``t_start``, ``geo`` (rows of GEOMETRY floats: a line's
    x0, y0, dx, dy, yaw, length; a rotation's x, y, yaw0, angle; a curve's power basis,
    row-major) and their profiles' phases end to end (``ps``, ``psd``, ``psdd``, ``pj``:
    segment k0 + j's from ``offsets[j]`` to ``offsets[j + 1]``; ``pt``: the phase
    boundaries, one more per segment, segment k0 + j's from ``offsets[j] + j``)."""
    n_seg = starts.shape[0] - 1
    duration = starts[n_seg]
    for i in range(t.shape[0]):
        ti = min(max(t[i], 0.0), duration)
        # Trajectory.locate: searchsorted(starts[1:-1], t, "right"), at most n - 1
        lo, hi = 1, n_seg
        while lo < hi:
            mid = (lo + hi) // 2
            if starts[mid] <= ti:
                lo = mid + 1
            else:
                hi = mid
        seg = lo - 1
        j = seg - k0
        p0, p1 = offsets[j], offsets[j + 1]
        b0 = p0 + j  # its boundaries in pt: p1 - p0 + 1 of them
        tau = ti - t_start[j]
        tau = min(max(tau, 0.0), pt[b0 + p1 - p0])
        # PhaseProfile.evaluate: searchsorted(t, tau, "right") - 1 in [0, P - 1]
        lo, hi = 0, p1 - p0 + 1
        while lo < hi:
            mid = (lo + hi) // 2
            if pt[b0 + mid] <= tau:
                lo = mid + 1
            else:
                hi = mid
        ph = min(max(lo - 1, 0), p1 - p0 - 1)
        dt = tau - pt[b0 + ph]
        jk = pj[p0 + ph]
        a0 = psdd[p0 + ph]
        v0 = psd[p0 + ph]
        sdd = a0 + jk * dt
        sd = v0 + (a0 + 0.5 * jk * dt) * dt
        s = ps[p0 + ph] + (v0 + (0.5 * a0 + jk * dt / 6.0) * dt) * dt
        g = geo[j]
        kind = kinds[j]
        if kind == LINE:
            x, y, yaw = g[0] + s * g[2], g[1] + s * g[3], g[4]
            z1x, z1y, z2x, z2y = g[5], 0.0, 0.0, 0.0
        elif kind == ROTATION:
            x, y = g[0], g[1]
            yaw = math.pi - (math.pi - (g[2] + g[3] * s)) % (2.0 * math.pi)  # wrap_angle
            z1x, z1y, z2x, z2y = 0.0, g[3], 0.0, 0.0
        else:
            # (s^r as numpy's s ** _POW: pow, not repeated products)
            x = y = x1 = y1 = x2 = y2 = x3 = y3 = 0.0
            for r in range(6):
                pw = s ** float(r)
                row = 8 * r
                x += pw * g[row]
                y += pw * g[row + 1]
                x1 += pw * g[row + 2]
                y1 += pw * g[row + 3]
                x2 += pw * g[row + 4]
                y2 += pw * g[row + 5]
                x3 += pw * g[row + 6]
                y3 += pw * g[row + 7]
            yaw = math.atan2(y1, x1)
            z1x, z1y, z2x, z2y = _zeta_of(x1, y1, x2, y2, x3, y3)
        vx, vy = z1x * sd, z1y * sd
        ax, ay = z1x * sdd + z2x * (sd * sd), z1y * sdd + z2y * (sd * sd)
        qd1 = vx * j_inv[0, 0] + vy * j_inv[0, 1]
        qd2 = vx * j_inv[1, 0] + vy * j_inv[1, 1]
        qdd1 = ax * j_inv[0, 0] + ay * j_inv[0, 1]
        qdd2 = ax * j_inv[1, 0] + ay * j_inv[1, 1]
        diff = qd1 - qd2
        qd[i, 0], qd[i, 1], qdd[i, 0], qdd[i, 1] = qd1, qd2, qdd1, qdd2
        tau_out[i, 0] = qdd1 * mass[0, 0] + qdd2 * mass[0, 1] + qd2 * diff * k + fv[0] * qd1
        tau_out[i, 1] = qdd1 * mass[1, 0] + qdd2 * mass[1, 1] + -qd1 * diff * k + fv[1] * qd2
        pose[i, 0], pose[i, 1], pose[i, 2] = x, y, yaw


def pack(segments: Any, k0: int, k1: int) -> tuple[np.ndarray, ...]:
    """(kinds, t_start, geo, offsets, pt, ps, psd, psdd, pj) of ``segments[k0 : k1 + 1]``
    for :func:`references`."""
    segs = [segments[k] for k in range(k0, k1 + 1)]
    m = len(segs)
    kinds = np.empty(m, dtype=np.int64)
    t_start = np.array([seg.t_start for seg in segs], dtype=float)
    geo = np.zeros((m, GEOMETRY))
    offsets = np.zeros(m + 1, dtype=np.int64)
    profiles = []
    for j, seg in enumerate(segs):
        g, prof = seg.geometry, seg.profile
        kind = _KINDS[g.kind]
        kinds[j] = kind
        if kind == LINE:
            geo[j, :6] = (*g.p0, *g.delta, g.yaw, g.length)
        elif kind == ROTATION:
            geo[j, :4] = (g.position_xy[0], g.position_xy[1], g.yaw0, g.angle)
        else:
            geo[j] = g.power_basis.reshape(-1)
        profiles.append(prof)
        offsets[j + 1] = offsets[j] + prof.s.shape[0]
    cat = np.concatenate
    return (kinds, t_start, geo, offsets, cat([p.t for p in profiles]),
            cat([p.s for p in profiles]), cat([p.sd for p in profiles]),
            cat([p.sdd for p in profiles]), cat([p.sddd for p in profiles]))


def warm() -> None:
    """Load (the first time on a machine: compile) the kernel."""
    pair = np.empty((1, 2))
    references(np.zeros(1), np.array([0.0, 1.0]), 0, np.zeros(1, dtype=np.int64),
               np.zeros(1), np.zeros((1, GEOMETRY)), np.array([0, 1]), np.array([0.0, 1.0]),
               np.zeros(1), np.ones(1), np.zeros(1), np.zeros(1), np.eye(2), np.eye(2), 0.0,
               np.zeros(2), pair, pair.copy(), pair.copy(), np.empty((1, 3)))
