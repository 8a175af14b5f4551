"""Trapezoidal velocity profile on a segment with constant coefficients (eq. 21-23).

On a straight line zeta' is constant and zeta'' = 0, so tau = m sdd + c sd (eq. 21) with
constant m, c.  The TVP ramps up at sdd_max, cruises at sd_max and ramps down at sdd_min:
    sdd_max = min_i ( |tau_max_i| - c_i sd_max ) / m_i            (eq. 23-1, top speed)
    sdd_min = max_i ( -|tau_max_i| - c_i sd_f ) / m_i             (eq. 23-2, final speed)
A rotation in place (eq. 17) also has constant coefficients, but a non-zero Coriolis term
b sd^2 and one wheel with m_i < 0; :func:`accel_limits` takes the worst case of the same
bounds over the speed range, which reduces exactly to eq. 23 when b = 0 and m > 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .profile import PhaseProfile


@dataclass(frozen=True, init=False)
class AccelLimits:
    """Constant pseudo-acceleration bounds of a TVP: accel > 0, decel > 0 (magnitude)."""

    accel: float
    decel: float
    sd_max: float

    def __init__(self, accel: float, decel: float, sd_max: float) -> None:
        # (the fields at once: the fold makes one or two per line it times)
        self.__dict__.update(accel=accel, decel=decel, sd_max=sd_max)


def _extreme_speeds(b: float, c: float, lo: float, hi: float) -> tuple[float, float, float]:
    """Candidate speeds where q = b sd^2 + c sd is extremal on [lo, hi] (one wheel)."""
    vertex = -c / (2.0 * b) if b != 0.0 else lo
    return lo, hi, min(max(vertex, lo), hi)


def _sdd_bound(m: list[float], b: list[float], c: list[float], tau: list[float], lo: float,
               hi: float, upper: bool) -> float:
    """min over wheels and candidate speeds in [lo, hi] of the upper sdd bound of
    |m sdd + q| <= tau (``upper``), or max of the lower bound (m != 0, plain floats: a
    segment has two wheels, where numpy's per-call cost would dominate)."""
    out = math.inf if upper else -math.inf
    for mi, bi, ci, ti in zip(m, b, c, tau, strict=True):
        for sd in _extreme_speeds(bi, ci, lo, hi):
            q = bi * sd * sd + ci * sd
            a1 = (-ti - q) / mi
            a2 = (ti - q) / mi
            out = min(out, max(a1, a2)) if upper else max(out, min(a1, a2))
    return out


def accel_limits(
    m: np.ndarray,
    b: np.ndarray,
    c: np.ndarray,
    tau_max: np.ndarray,
    sd_max: float,
    sd_final: float,
) -> AccelLimits:
    """eq. 23 generalised: worst-case constant bounds for the ramp-up on [0, sd_max] and the
    ramp-down on [sd_final, sd_max]; sd_max is lowered where friction leaves no acceleration."""
    ms, bs, cs, ts = (np.asarray(x, dtype=float).tolist() for x in (m, b, c, tau_max))
    sd_cap = float(sd_max)
    for _ in range(60):
        accel = _sdd_bound(ms, bs, cs, ts, 0.0, sd_cap, True)
        if accel > 1e-9 * max(1.0, sd_cap):
            break
        sd_cap *= 0.9  # friction eats the torque near the top speed
    else:
        raise ValueError("no positive acceleration is possible on this segment")
    decel = -_sdd_bound(ms, bs, cs, ts, min(sd_final, sd_cap), sd_cap, False)
    if decel <= 0.0:
        raise ValueError("no deceleration is possible on this segment")
    return AccelLimits(accel, decel, sd_cap)


class TVPInfeasibleError(Exception):
    """The boundary speeds cannot be joined on this length with these limits."""

    def __init__(self, message: str, *, needs_decel: bool) -> None:
        super().__init__(message)
        self.needs_decel = needs_decel


def plan_tvp(
    length: float, sd0: float, sdf: float, limits: AccelLimits, s0: float = 0.0
) -> PhaseProfile:
    """TVP of sd over s in [s0, s0 + length] from sd0 to sdf (eq. 21-23).

    Peak speed of the triangle: sd_p^2 = (2 a d L + d sd0^2 + a sdf^2) / (a + d); if it is
    above sd_max the profile cruises.  Raises :class:`TVPInfeasibleError` when the end speed can
    be neither reached nor braked to.
    """
    sd0, phases = _tvp_phases(length, sd0, sdf, limits)
    return PhaseProfile.from_phases(s0, sd0, phases)


def tvp_time(length: float, sd0: float, sdf: float, accel: float, decel: float,
             sd_max: float) -> float:
    """The duration of :func:`plan_tvp`'s profile (the same sum), without building it, the
    limits as plain floats (the fold times a few TVPs per corner it decides: no limits
    record, no phase list)."""
    _, t_up, cruise, t_down = _tvp_times(length, sd0, sdf, accel, decel, sd_max)
    total = t_up if t_up > 0.0 else 0.0  # (the non-empty phases summed in their order)
    if cruise is not None and cruise > 0.0:
        total += cruise
    if t_down > 0.0:
        total += t_down
    return total


def _tvp_phases(
    length: float, sd0: float, sdf: float, limits: AccelLimits
) -> tuple[float, list[tuple[float, float]]]:
    """(start speed, [(duration, sdd)]) of the TVP (see :func:`plan_tvp`)."""
    a, d = limits.accel, limits.decel
    sd0, t_up, cruise, t_down = _tvp_times(length, sd0, sdf, a, d, limits.sd_max)
    if cruise is None:
        return sd0, [(t_up, a), (t_down, -d)]
    return sd0, [(t_up, a), (cruise, 0.0), (t_down, -d)]


def _tvp_times(
    length: float, sd0: float, sdf: float, a: float, d: float, top: float
) -> tuple[float, float, float | None, float]:
    """(start speed, ramp-up time, cruise time (None: a triangle, no cruise), ramp-down
    time) of the TVP."""
    # (min and max written out, as the builtins decide: a few TVPs per corner of a fold)
    q0, q1 = sd0 * sd0, sdf * sdf
    big = q0 if q0 > 1.0 else 1.0
    tol = 1e-9 * (q1 if q1 > big else big)  # max(1.0, q0, q1)
    if q0 - q1 > 2.0 * d * length + tol:
        raise TVPInfeasibleError(
            f"cannot decelerate from {sd0:.6g} to {sdf:.6g} within {length:.6g}", needs_decel=True
        )
    if q1 - q0 > 2.0 * a * length + tol:
        raise TVPInfeasibleError(
            f"cannot accelerate from {sd0:.6g} to {sdf:.6g} within {length:.6g}",
            needs_decel=False,
        )
    if top < sd0:
        sd0 = top
    if top < sdf:
        sdf = top
    peak2 = (2.0 * a * d * length + d * sd0 * sd0 + a * sdf * sdf) / (a + d)
    low2 = (sdf if sdf > sd0 else sd0) ** 2
    peak = math.sqrt(low2 if low2 > peak2 else peak2)  # max(peak2, max(sd0, sdf) ** 2)
    if peak >= top:
        t_up = (top - sd0) / a
        t_down = (top - sdf) / d
        dist_up = (top * top - sd0 * sd0) / (2.0 * a)
        dist_down = (top * top - sdf * sdf) / (2.0 * d)
        cruise = length - dist_up - dist_down
        return sd0, t_up, (0.0 if cruise < 0.0 else cruise) / top, t_down
    up, down = peak - sd0, peak - sdf
    return sd0, (0.0 if up < 0.0 else up) / a, None, (0.0 if down < 0.0 else down) / d


def constant_speed(length: float, sd: float, s0: float = 0.0) -> PhaseProfile:
    """Constant pseudovelocity over [s0, s0 + length] (eq. 24's sdd = 0)."""
    if sd <= 0.0:
        raise ValueError("constant pseudovelocity must be positive")
    return PhaseProfile.from_phases(s0, sd, [(length / sd, 0.0)])


def _ramp(v_from: float, v_to: float, acc: float, jerk: float) -> tuple[float, list]:
    """Jerk-limited ramp of sd from v_from to v_to at |sdd| <= acc, |sddd| <= jerk:
    (distance, phases).  It is point-symmetric about its middle, so its distance is the mean
    speed times its duration."""
    dv = v_to - v_from
    if abs(dv) <= 1e-15:
        return 0.0, []
    sign = 1.0 if dv > 0.0 else -1.0
    dv = abs(dv)
    if dv >= acc * acc / jerk:  # reaches the acceleration limit
        t_j = acc / jerk
        t_c = dv / acc - t_j
        phases = [(t_j, 0.0, sign * jerk), (t_c, sign * acc, 0.0), (t_j, sign * acc, -sign * jerk)]
        duration = dv / acc + t_j
    else:
        a_pk = math.sqrt(dv * jerk)
        t_j = a_pk / jerk
        phases = [(t_j, 0.0, sign * jerk), (t_j, sign * a_pk, -sign * jerk)]
        duration = 2.0 * t_j
    return 0.5 * (v_from + v_to) * duration, phases


def plan_scurve(
    length: float, sd0: float, sdf: float, limits: AccelLimits, jerk: float, s0: float = 0.0
) -> PhaseProfile:
    """The TVP of :func:`plan_tvp` with jerk-limited ramps (|sddd| <= jerk): sdd is
    continuous and stays within [-decel, accel], so the torque bounds of eq. 23 still hold.
    The peak speed is the largest one whose two ramps fit in ``length`` (bisection)."""
    a, d, top = limits.accel, limits.decel, limits.sd_max
    sd0, sdf = min(sd0, top), min(sdf, top)

    def need(vp: float) -> float:
        return _ramp(sd0, vp, a, jerk)[0] + _ramp(vp, sdf, d, jerk)[0]

    low = max(sd0, sdf)
    tol = 1e-9 * max(1.0, length)
    if need(low) > length + tol:
        raise TVPInfeasibleError(
            f"jerk-limited ramps from {sd0:.6g} to {sdf:.6g} need more than {length:.6g}",
            needs_decel=sd0 > sdf,
        )
    if need(top) <= length:
        vp = top
    else:
        lo, hi = low, top
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if need(mid) <= length:
                lo = mid
            else:
                hi = mid
        vp = lo
    up = _ramp(sd0, vp, a, jerk)
    down = _ramp(vp, sdf, d, jerk)
    cruise = max(length - up[0] - down[0], 0.0) / vp if vp > 0.0 else 0.0
    return PhaseProfile.from_phases(s0, sd0, up[1] + [(cruise, 0.0, 0.0)] + down[1])
