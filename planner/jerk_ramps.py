"""Jerk-limited, torque-saturated ramps on a line (optimal mode with a wheel jerk limit).

On a line (eq. 21) in linear units (v [m/s], a [m/s^2], both wheels turn alike, qd_i = v/R)
the torque bounds depend on the speed:

    a <=  U(v) = min_i (tau_i - c_i v) / m_i      (decreasing: friction eats the torque)
    a >= -D(v),  D(v) = min_i (tau_i + c_i v) / m_i      (increasing)

and a wheel jerk limit J is the linear jerk bound j = J R.  Paper mode's jerk-limited TVP
(:func:`planner.tvp.plan_scurve`) uses the constant accelerations U(v_max) and D(v_final),
the worst cases; here the ramps follow the bounds themselves.  A ramp from v0 to v1 > v0
(both at a = 0) is, time-optimally:

  A. jerk +j until a meets U(v) (or until the remaining speed gain is a^2 / (2 j));
  B. on the bound: a = U(v), i.e. da/dt = U'(v) a = -(c/m) a, an exponential decay of a,
     until v1 - v = a^2 / (2 j);
  C. jerk -j down to a = 0, which it reaches at v1.

Phase B is held in constant-jerk pieces: each piece takes the slope ``beta a_s`` at its
start (``beta = min_i (-c_i / m_i)``, the steepest wheel), so that ``U(v(t)) - a(t)`` can
only grow along it (``dU/dt = -(c_i/m_i) a >= beta a_s = da/dt`` since ``a <= a_s``), plus
``CLOSE g / dt`` to take back most of the gap ``g`` left at its start (the gap then stays
``>= g (1 - CLOSE t / dt) >= 0``): the torque bound holds exactly, and the loss against the
exponential stays second order in the piece length (``RIDE_STEP`` relative change of ``a``
per piece).  A braking ramp is the same
construction in reversed time with D(v) (da/dt = +(c/m) a; ``beta = min_i c_i / m_i``).

A line from v0 to v1 then takes the largest peak speed v_p <= v_max whose two ramps fit in
its length (bisection), and cruises at v_p in between.  Wheel accelerations are continuous
(a = 0 at both ends, where optimal mode with a jerk limit meets constant-speed curves as in
paper mode); wheel jerk is at most J on phases A and C, ``|beta| a`` (much less) on B.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .path import Line
from .profile import PhaseProfile
from .segment_limits import LineLimits
from .timed_segment import TimedSegment
from .tvp import TVPInfeasibleError

__all__ = ["LineBounds", "jerk_limited_line", "retime_lines"]

RIDE_STEP = 0.02  # relative decay of a per constant-jerk piece on the torque bound
CLOSE = 0.9  # share of the gap below the bound that a piece closes
_BISECT = 50


@dataclass(frozen=True)
class LineBounds:
    """The affine bounds of a line: U(v) = min_i (alpha_i + beta_up_i v) and
    D(v) = min_i (alpha_i + beta_down_i v), with alpha = tau/m, beta = -+ c/m."""

    alpha: tuple[float, ...]
    beta_up: tuple[float, ...]
    beta_down: tuple[float, ...]
    v_max: float

    @classmethod
    def of(cls, lim: LineLimits) -> LineBounds:
        alpha = tuple(t / m for t, m in zip(lim.tau_max, lim.m, strict=True))
        k = tuple(c / m for c, m in zip(lim.c, lim.m, strict=True))
        return cls(alpha, tuple(-x for x in k), k, lim.v_max)


def _bound(alpha: tuple[float, ...], beta: tuple[float, ...], v: float) -> float:
    return min(a + b * v for a, b in zip(alpha, beta, strict=True))


@dataclass(frozen=True)
class _RampPath:
    """Phases A and B of every ramp from ``v_from`` (they do not depend on where the ramp
    ends): pieces (duration, a at start, jerk) and the state (v, a, distance) at each piece
    start, run until ``v + a^2/(2j)`` (the speed at which phase C would end) reaches the
    top speed.  A ramp to v_p <= top leaves it where ``v + a^2/(2j) = v_p``, which is
    increasing along the path (in A since a grows, in B since |da/dt| < j)."""

    pieces: list[tuple[float, float, float]]
    v: list[float]
    a: list[float]
    dist: list[float]
    j: float

    @classmethod
    def build(cls, v_from: float, v_top: float, alpha: tuple[float, ...],
              beta: tuple[float, ...], j: float) -> _RampPath:
        slope = min(beta)
        # A decreasing bound (beta < 0) falls at the rate beta a: above a_cap = j/|beta| no
        # jerk-limited acceleration could follow it down (nor leave it in phase C), so a is
        # capped there too and held until the bound comes down to it.
        a_cap = (1.0 - 1e-3) * j / -slope if slope < 0.0 else math.inf
        path = cls([], [v_from], [0.0], [0.0], j)

        def limit(vel: float) -> float:
            return min(_bound(alpha, beta, vel), a_cap)

        # A: jerk up until the limit (a - limit increases with t: bisection) or until the
        # last possible switch to C, v_from + j t^2 = v_top.
        t_last = math.sqrt(max(v_top - v_from, 0.0) / j)
        if j * t_last <= limit(v_from + j * t_last * t_last / 2.0):
            path._advance(t_last, j)
            return path
        lo, hi = 0.0, t_last
        for _ in range(_BISECT):
            mid = 0.5 * (lo + hi)
            if j * mid < limit(v_from + j * mid * mid / 2.0):
                lo = mid
            else:
                hi = mid
        path._advance(lo, j)
        # B: at the limit (held at the cap while the bound is above it; on the bound in
        # pieces of constant jerk) until v + a^2/(2j) reaches v_top.
        for _ in range(100_000):
            v, a = path.v[-1], path.a[-1]
            if v + a * a / (2.0 * j) >= v_top or a <= 0.0:
                break
            bound = _bound(alpha, beta, v)
            if a >= a_cap * (1.0 - 1e-9) and a < bound * (1.0 - 1e-9):
                t_hold = min(
                    ((al + be * v - a) / (-be * a) for al, be in zip(alpha, beta, strict=True)
                     if be < 0.0),
                    default=math.inf,
                )
                t_end = (v_top - v - a * a / (2.0 * j)) / a
                path._advance(min(t_hold, t_end) * (1.0 + 1e-12), 0.0)
                continue
            dt = RIDE_STEP / max(abs(slope), 1e-300)
            if slope == 0.0:
                dt = (v_top - v) / a
            # The bound's own rate at the start, plus what closes CLOSE of the gap left by
            # the earlier pieces: the gap g(t) >= g (1 - CLOSE t / dt) stays >= 0.
            jerk = min(max(slope * a + CLOSE * max(bound - a, 0.0) / dt, -j), j)
            path._advance(dt, jerk)
        return path

    def _advance(self, dt: float, jerk: float) -> None:
        v, a, d = self.v[-1], self.a[-1], self.dist[-1]
        self.pieces.append((dt, a, jerk))
        self.dist.append(d + dt * (v + dt * (a / 2.0 + jerk * dt / 6.0)))
        self.v.append(v + dt * (a + jerk * dt / 2.0))
        self.a.append(a + jerk * dt)

    def to(self, v_p: float) -> tuple[float, list[tuple[float, float, float]]]:
        """(distance, phases) of the ramp ending at v_p (a = 0 there): the path up to where
        v + a^2/(2j) = v_p, then phase C (jerk -j down to a = 0)."""
        j = self.j
        if v_p <= self.v[0] + 1e-15:
            return 0.0, []
        k = 0
        while k < len(self.pieces) - 1 and self.v[k + 1] + self.a[k + 1] ** 2 / (2.0 * j) < v_p:
            k += 1
        dt, a0, jerk = self.pieces[k]
        v0 = self.v[k]
        # v(t) + a(t)^2 / (2j) = v_p on this piece: A t^2 + B t + C = 0, C <= 0, B >= 0.
        qa = 0.5 * jerk * (1.0 + jerk / j)
        qb = a0 * (1.0 + jerk / j)
        qc = v0 + a0 * a0 / (2.0 * j) - v_p
        disc = qb * qb - 4.0 * qa * qc
        t = dt if disc < 0.0 else -2.0 * qc / (qb + math.sqrt(disc)) if qb > 0.0 or qa > 0.0 \
            else dt
        t = min(max(t, 0.0), dt)
        phases = self.pieces[:k] + ([(t, a0, jerk)] if t > 0.0 else [])
        v = v0 + t * (a0 + jerk * t / 2.0)
        a = a0 + jerk * t
        dist = self.dist[k] + t * (v0 + t * (a0 / 2.0 + jerk * t / 6.0))
        tc = a / j  # C
        phases.append((tc, a, -j))
        dist += tc * (v + tc * (a / 2.0 - j * tc / 6.0))
        return dist, phases


def _reversed(phases: list[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
    """Phases of b(t) = x(T - t) read as braking: a_b = -a_x, the same jerk per piece."""
    out = []
    for dt, a0, jerk in reversed(phases):
        out.append((dt, -(a0 + jerk * dt), jerk))
    return out


def jerk_limited_line(
    bounds: LineBounds, length: float, v0: float, v1: float, jerk: float
) -> list[tuple[float, float, float]]:
    """Phases (duration, a at start, jerk) in linear units of the fastest profile over
    ``length`` from v0 to v1 (a = 0 at both ends) under U, D, v_max and |jerk| <= ``jerk``.
    Raises :class:`~planner.tvp.TVPInfeasibleError` when the ramps do not fit."""
    top = bounds.v_max
    v0, v1 = min(v0, top), min(v1, top)
    up = _RampPath.build(v0, top, bounds.alpha, bounds.beta_up, jerk)
    down = _RampPath.build(v1, top, bounds.alpha, bounds.beta_down, jerk)  # reversed time

    def need(vp: float) -> float:
        return up.to(vp)[0] + down.to(vp)[0]

    low = max(v0, v1)
    if need(low) > length + 1e-9 * max(1.0, length):
        raise TVPInfeasibleError(
            f"jerk-limited ramps from {v0:.6g} to {v1:.6g} m/s need more than {length:.6g} m",
            needs_decel=v0 > v1,
        )
    vp = top
    if need(top) > length:
        lo, hi = low, top
        for _ in range(_BISECT):
            mid = 0.5 * (lo + hi)
            if need(mid) <= length:
                lo = mid
            else:
                hi = mid
        vp = lo
    d_up, ph_up = up.to(vp)
    d_down, ph_down = down.to(vp)
    cruise = max(length - d_up - d_down, 0.0) / vp if vp > 0.0 else 0.0
    return ph_up + [(cruise, 0.0, 0.0)] + _reversed(ph_down)


def retime_lines(segments: list[TimedSegment], bounds: LineBounds, jerk: float
                 ) -> list[TimedSegment]:
    """Every line of the fold's jerk-limited plan re-timed with :func:`jerk_limited_line`
    between the same boundary speeds (curves, rotations and lines that do not fit keep
    their profiles: the paper's, which the fold found feasible).  ``jerk`` in m/s^3."""
    return retime_lines_or_keep(segments, bounds, jerk)[0]


def retime_lines_or_keep(segments: list[TimedSegment], bounds: LineBounds, jerk: float
                         ) -> tuple[list[TimedSegment], str | None]:
    """:func:`retime_lines`, and which lines kept the paper's profile (None: none did)."""
    out = []
    kept = 0
    lines = 0
    for seg in segments:
        g, prof = seg.geometry, seg.profile
        # A line with a speed limit of its own (near unknown space) keeps the fold's
        # jerk-limited pieces, which respect it.
        if isinstance(g, Line) and g.length > 1e-12 and prof.s[0] == 0.0 and seg.limit is None:
            L = g.length
            lines += 1
            try:
                phases = jerk_limited_line(bounds, L, float(prof.sd[0]) * L,
                                           prof.sd_end * L, jerk)
            except TVPInfeasibleError:
                kept += 1
                out.append(seg)
                continue
            scaled = [(dt, a / L, jk / L) for dt, a, jk in phases]
            new = PhaseProfile.from_phases(0.0, float(prof.sd[0]), scaled)
            out.append(TimedSegment(g, new, 0.0, seg.target, seg.corner_r))
        else:
            out.append(seg)
    reason = (f"{kept} of {lines} lines kept the paper's jerk-limited profile (the ramps along "
              "the torque bound do not fit between their boundary speeds)") if kept else None
    return out, reason
