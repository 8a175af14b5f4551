"""Speed where the map is unknown: the robot can always stop inside known free space.

Known free space: the points p whose inflated footprint (the disc of radius rho = footprint
+ inflation about p, :mod:`planner.clearance`) holds free cells only.  Unknown cells do not
block a route; near them (and near the map's edge) the speed is capped so that the robot can
stop before its footprint leaves known free space.

Braking.  On a line the robot brakes as :func:`planner.braking.brake` does, at
``a = decel(0) = min_i tau_i / m_i`` (eq. 23-2 with the final speed 0, the planning
limits): from v it stops within v^2 / (2a).  Conservative here: friction helps braking,
the real deceleration (tau_i + c_i v) / m_i is larger at v > 0.  On a curve the paper's
constant speed may leave no torque to brake (brake() then finishes the curve at its speed):
conservative here too, a curve is taken not to brake at all.

The cap.  With D(x) the free distance ahead along the path (how far the robot can go from x
before its footprint leaves known free space) and a creep speed v_creep
(:attr:`PlanOptions.creep_speed <planner.options.PlanOptions>`):

    v(x)^2 <= v_creep^2 + 2 a D(x)                                                    (1)

Braking at a from v(x) then stops within v^2 / (2a) <= D(x) + b with b = v_creep^2 / (2a)
(2 mm for the default robot at 0.05 m/s): inside known free space, or within b of it; where
the footprint is not in known free space (D = 0) the robot creeps at v_creep at most (a
route into unexplored space is driven, slowly: the robot can stop within b wherever it is).

How (1) is kept: a per-segment speed limit (:class:`SpeedLimit`: a top speed and a braking
limit) that the fold (:mod:`planner.algorithm1`) and the retiming (:mod:`planner.optimal`,
:mod:`planner.jerk_ramps`) both respect.

- Lines.  Samples at most h apart (:func:`planner.clearance.sample_segment`); a sample is
  free when ``g_low >= rho + h/2`` (then every path point within h/2 of it is known free).
  Each run of samples that are not free, widened by one sample on both sides, is a creep
  piece (top speed v_creep); the line is cut into pieces (line segments of their own) at
  the ends of those runs.  Before a creep piece that starts at x_b, D(x) >= x_b - x; after
  the last one, D(x) >= (L - x) + E, with E the room beyond the line's end (below).
  A free piece that ends at a creep piece ends at v <= v_creep and brakes at most at a, so
  v(x)^2 <= v(x_b)^2 + 2a (x_b - x), which is (1); the last piece ends at v <= V(L) =
  sqrt(v_creep^2 + 2aE) and brakes at most at a: (1) again.  A piece whose cap cannot bind
  (V >= v_max on all of it) gets no limit: lines far from unknown space keep their plain
  profile, bit for bit.
- Curves.  A curve whose samples are all free gets the top speed V_c = sqrt(v_creep^2 +
  2a E_c), E_c the room beyond its end; since it does not brake, its speed must be one from
  which the robot stops within E_c (+ b) once the curve is done; the line before it has
  E = E_c.  A curve that is not all in known free space creeps (V_c = v_creep, E = 0).
  V_c bounds the linear speed |f'| sd: the curve's sd is at most V_c / max|f'|
  (:func:`speed_bound`).
- The room E beyond the known path (the end of a curve, or the goal of a plan that ends
  moving) is ``max(g_low - rho - 3h/2, 0)`` (:meth:`planner.clearance.Clearance.room`):
  g is 1-Lipschitz, so any path from there keeps its footprint in known free space that
  far, and the next line's first free piece (whose samples' ends are h apart, free at
  rho + h/2) has D(0) >= E: the two caps meet.
- Rotations in place do not move the footprint (a disc about the axle centre).

A moving start may be above (1) (a new map, or a new path turning into unknown space): its
first piece then brakes as hard as the robot can (no braking limit), and the plan is refused
when even that cannot slow it to v_creep where it must.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .clearance import Clearance, sample_segment
from .errors import InfeasibleError
from .path import Bezier5, Line
from .segment_limits import LineLimits
from .timed_segment import SpeedLimit, TimedSegment
from .tvp import AccelLimits, TVPInfeasibleError, _ramp, plan_scurve, plan_tvp

__all__ = ["CappedLine", "CurveRoom", "FreeSpace", "SpeedLimit", "speed_bound"]

_BISECT = 60
_DENSE = np.linspace(0.0, 1.0, 129)


def speed_bound(curve: Bezier5) -> float:
    """An upper bound of max_s |f'(s)|: the largest |f'| at 129 samples plus the most it can
    grow between them (|f'| is Lipschitz with max|f''| <= 20 max|b_{k+2} - 2 b_{k+1} + b_k|,
    the second hodograph's control polygon; half a spacing is 1/256)."""
    d1 = curve.derivatives(_DENSE, 1)[1]
    second = np.diff(curve.control_points, n=2, axis=0)
    lip = 20.0 * float(np.max(np.hypot(second[:, 0], second[:, 1])))
    return float(np.max(np.hypot(d1[:, 0], d1[:, 1]))) + lip / 256.0


@dataclass(frozen=True)
class CurveRoom:
    """A curve's cap: its top linear speed and the room it leaves the line before it."""

    top: float  # [m/s] V_c
    after: float  # [m] E for the line before the curve
    limit: SpeedLimit | None  # None: the cap cannot bind
    fmax: float  # max |f'| bound of the curve (sd <= top / fmax)


@dataclass(frozen=True)
class _Piece:
    start: float  # [m] along the line
    end: float
    creep: bool
    brake: float | None  # the braking limit [m/s^2] (None: the robot's)


@dataclass(frozen=True)
class FreeSpace:
    """What the fold needs to cap speeds on one plan's map: its clearance, the braking rate
    a [m/s^2], the creep speed and the lines' top speed [m/s]."""

    clearance: Clearance
    brake: float
    creep: float
    v_max: float

    def cap(self, room: float) -> float:
        """V = sqrt(v_creep^2 + 2 a room), eq. (1)."""
        return math.sqrt(self.creep * self.creep + 2.0 * self.brake * max(room, 0.0))

    def curve(self, curve: Bezier5) -> CurveRoom | None:
        """The curve's cap, or None when it does not keep the clearance (the fold then backs
        off its r)."""
        pts = sample_segment(curve, self.clearance.step)[0]
        if not self.clearance.clear(pts).all():
            return None
        fmax = speed_bound(curve)
        if self.clearance.known_free(pts).all():
            after = self.clearance.room(curve.control_points[-1])
            top = self.cap(after)
        else:
            after, top = 0.0, self.creep
        limit = SpeedLimit(top) if top < self.v_max else None
        return CurveRoom(top, after, limit, fmax)

    def line(self, line: Line, after: float) -> CappedLine:
        """The line cut into pieces (module docstring) with E = ``after``."""
        length = line.length
        pts, x = sample_segment(line, self.clearance.step)
        creep = ~self.clearance.known_free(pts)
        if creep.any():
            creep[:-1] |= creep[1:].copy()  # widen by one sample on each side
            creep[1:] |= creep[:-1].copy()
        pieces: list[_Piece] = []
        n = len(x)
        k = 0
        while k < n - 1:
            j = k + 1
            if creep[k] and creep[j]:
                while j < n - 1 and creep[j + 1]:
                    j += 1
                pieces.append(_Piece(float(x[k]), float(x[j]), True, None))
            else:
                while j < n - 1 and not (creep[j] and creep[j + 1]):
                    j += 1
                pieces.append(_Piece(float(x[k]), float(x[j]), False, None))
            k = j
        # Free pieces: a braking limit where their cap can bind.
        out = []
        for i, p in enumerate(pieces):
            if not p.creep:
                end_cap = self.creep if i + 1 < len(pieces) else self.cap(after)
                if end_cap < self.v_max:
                    p = _Piece(p.start, p.end, False, self.brake)
            out.append(p)
        return CappedLine(self, line, length, out, self.cap(after))


@dataclass(frozen=True)
class CappedLine:
    """A line cut into pieces; :meth:`reach` and :meth:`segments` time them."""

    space: FreeSpace
    line: Line
    length: float
    pieces: list[_Piece]
    end_cap: float  # [m/s] V(L)

    @property
    def plain(self) -> bool:
        """One piece without a limit: the line's own profile applies."""
        return len(self.pieces) == 1 and self.pieces[0].brake is None and \
            not self.pieces[0].creep

    def _top(self, p: _Piece, lim: LineLimits) -> float:
        return min(self.space.creep, lim.v_max) if p.creep else lim.v_max

    def _forward(self, v0: float, lim: LineLimits, jerk: float | None) -> list[float]:
        w = [v0]
        for i, p in enumerate(self.pieces):
            top = self._top(p, lim)
            u = _reach(w[-1], p.end - p.start, lim.accel, top, jerk)
            nxt_creep = i + 1 < len(self.pieces) and self.pieces[i + 1].creep
            if p.creep or nxt_creep:
                u = min(u, self.space.creep)
            w.append(u)
        return w

    def reach(self, v0: float, lim: LineLimits, jerk: float | None) -> float:
        """The highest speed the line can end at from v0 (at most V(L))."""
        return min(self._forward(v0, lim, jerk)[-1], self.end_cap)

    def segments(self, v0: float, v1: float, lim: LineLimits, jerk: float | None,
                 target: int) -> list[TimedSegment]:
        """Timed pieces from v0 to v1 (at most V(L)).  Raises TVPInfeasibleError as a
        line's TVP does when v1 cannot be reached or braked to, and
        :class:`InfeasibleError` when the start cannot slow down to v_creep before the first
        piece of unknown space."""
        n = len(self.pieces)
        w = self._forward(v0, lim, jerk)
        if v1 > w[-1] * (1.0 + 1e-9) + 1e-12:
            raise TVPInfeasibleError(f"cannot accelerate to {v1:.6g} m/s on the line",
                                     needs_decel=False)
        w[-1] = v1
        brakes = [p.brake for p in self.pieces]
        rates = [0.0] * n
        for i in range(n - 1, -1, -1):
            p = self.pieces[i]
            length, top = p.end - p.start, self._top(p, lim)

            def back(brake: float | None, i: int = i, length: float = length,
                     top: float = top) -> tuple[float, float]:
                rate = lim.decel(w[i + 1])
                rate = rate if brake is None else min(brake, rate)
                return rate, _reach(w[i + 1], length, rate, top, jerk)

            rates[i], limit = back(brakes[i])
            if i > 0:
                w[i] = min(w[i], limit)
                continue
            if v0 > limit * (1.0 + 1e-9) + 1e-12 and brakes[0] is not None:
                brakes[0] = None  # a start above the cap brakes as hard as the robot can
                rates[0], limit = back(None)
            if v0 > limit * (1.0 + 1e-9) + 1e-12:
                if n == 1:
                    raise TVPInfeasibleError(f"cannot brake from {v0:.6g} to {v1:.6g} m/s "
                                             "on the line", needs_decel=True)
                x, y = self.line.position(np.array([p.end / self.length]))[0]
                raise InfeasibleError(
                    f"points: cannot slow down from {v0:.3f} m/s to the creep speed "
                    f"{self.space.creep:g} m/s before unknown space at ({x:.3f}, {y:.3f})",
                    field="points")
        out = []
        for i, p in enumerate(self.pieces):
            length, top = p.end - p.start, self._top(p, lim)
            acc = AccelLimits(lim.accel / length, rates[i] / length, top / length)
            if jerk is None:
                prof = plan_tvp(1.0, w[i] / length, w[i + 1] / length, acc)
            else:
                prof = plan_scurve(1.0, w[i] / length, w[i + 1] / length, acc, jerk / length)
            a, b = self.line.position(np.array([p.start, p.end]) / self.length)
            geo = self.line if n == 1 else Line(tuple(a), tuple(b))
            limit = SpeedLimit(top, brakes[i]) if p.creep or brakes[i] is not None else None
            out.append(TimedSegment(geo, prof, 0.0, target, limit=limit))
        return out


def _reach(v: float, length: float, rate: float, top: float, jerk: float | None) -> float:
    """The highest speed <= top that a ramp from v at ``rate`` [m/s^2] (jerk-limited with
    ``jerk`` [m/s^3]) reaches within ``length`` (the same in reverse for braking)."""
    v = min(v, top)
    if jerk is None:
        return min(top, math.sqrt(v * v + 2.0 * rate * length))
    if _ramp(v, top, rate, jerk)[0] <= length:
        return top
    lo, hi = v, top
    for _ in range(_BISECT):
        mid = 0.5 * (lo + hi)
        if _ramp(v, mid, rate, jerk)[0] <= length:
            lo = mid
        else:
            hi = mid
    return lo
