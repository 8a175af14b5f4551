"""The "optimal" timing mode: near time-optimal retiming of the paper fold's path.

The geometry that Algorithm 1 (:mod:`planner.algorithm1`) produces is kept unchanged; only the
timing law of every segment is replaced, so that along the whole concatenated path

    tau_i = m_i(s) sdd + b_i(s) sd^2 + c_i(s) sd,   |tau_i| <= tau_max_i,   |w_i(s) sd| <= qd_max_i

(MATH.md eq. 19-20) holds and the time is close to the least possible one.

Phase plane in ``q = sd^2`` (twice the usual ``x = sd^2/2``): ``dq/ds = 2 sdd``.  If ``q`` is
linear in ``s`` on an interval, ``sdd`` is constant there, so a profile with ``q`` piecewise
linear on a grid is exactly a :class:`~planner.profile.PhaseProfile` with one phase per
interval: ``sdd_k = (q_{k+1} - q_k) / (2 h_k)``, ``dt_k = 2 h_k / (sd_k + sd_{k+1})``.

Segments and their boundaries.  Lines and curves meet where the curvature is zero, with the
same linear speed ``v = |f'| sd`` on both sides; rotations in place start and end at rest, so
they cut the chain into independent pieces.  The optimum over the chain is found with one
backward pass over all segments (from the final speed: the largest speed at every point from
which the rest can still be braked for) and one forward pass (from the start speed: the
largest acceleration, capped by the backward limit and the maximum velocity curve).

Lines and rotations (constant ``m, b, c``; ``b = 0`` on lines, eq. 21).  The bounds depend on
``sd`` only: ``U(sd) = min_i (tau_i - sgn(m_i) p_i)/|m_i|``, ``D(sd) = min_i (tau_i + sgn(m_i)
p_i)/|m_i|`` with ``p_i = b_i sd^2 + c_i sd``.  On a line ``U = (tau - c sd)/m``: the
torque-saturated ramp is ``sd(t) = V + (sd_0 - V) exp(-c t/m)``, ``V = tau/c``, i.e. in the phase
plane ``s(sd) = (m/c) [sd_0 - sd + V ln((V - sd_0)/(V - sd))]``.  A PhaseProfile cannot hold
an exponential, so the ramp is a staircase: speed nodes ``v_j`` chosen so that the rate changes
by at most a relative ``ramp_step`` from node to node, and on ``[v_j, v_{j+1}]`` the constant
rate ``min U`` over the phase (for a line the value at the faster end): feasible everywhere
under the real model and slower than the exponential by about ``ramp_step / 2`` of the ramp
time.  Acceleration staircase from the start speed, deceleration staircase to the end speed
(both are piecewise linear in ``q(s)``), capped by the top speed; the profile is their minimum,
with the one crossing inserted exactly.

Curves (Bezier5).  A grid of ``curve_nodes`` points, denser where ``|kappa|`` is large.  The
coefficients are evaluated in one compiled loop.  Per interval ``[s_k, s_{k+1}]`` (width
``h``) the constant ``sdd = (q_{k+1} - q_k)/(2h)`` must satisfy the torque bounds at BOTH ends.
With the known end fixed, each bound at the other end is a quadratic in the unknown ``sd``
(no division by ``m_i``):

    forward (y = sd_{k+1}, q_k known):   sgn(m) tau(node k+1) <= tau_max
        (|m|/(2h) + sgn(m) b) y^2 + sgn(m) c y - (tau_max + |m| q_k/(2h)) <= 0
    backward (u = sd_k, q_{k+1} known):  sgn(m) tau(node k) >= -tau_max
        (|m|/(2h) - sgn(m) b) u^2 - sgn(m) c u - (tau_max + |m| q_{k+1}/(2h)) <= 0

Each ``A z^2 + B z - C <= 0`` with ``C > 0`` gives ``z <= 2C / (B + sqrt(B^2 + 4 A C))`` when
that root is positive (for ``A < 0`` the smaller positive root: conservative) and no bound
otherwise.  The bound at the known end is explicit: ``q_{k+1} <= q_k + 2h U_k(sd_k)``
(forward), ``q_k <= q_{k+1} + 2h D_{k+1}(sd_{k+1})`` (backward).  A wheel with
``m_i ~ 0`` (zero effective inertia near a curvature of 10.6 1/m) bounds ``sd`` only: it is left
out of the ``sdd`` bounds and enters through the maximum velocity curve.

Maximum velocity curve (MVC), as caps on ``q`` at the nodes: the torque MVC of
:func:`planner.reference.torque_mvc` (closed form, division free) lowered by ``mvc_margin`` so
that a feasible ``sdd`` interval of non-zero width remains, and the speed limit
``(qd_max/|w_i(s)|)^2`` taken as its minimum over ``fine`` sub-samples of both neighbouring
intervals, lowered by the largest second difference there (``q`` is linear between nodes, the
limit is not: the chord must stay below it).  Torques use ``tau_max (1 - torque_margin)``
(between the nodes the coefficients vary; the margin absorbs it).

Check and repair.  After the forward pass the torque is evaluated at the
sub-samples of every curve interval with its constant ``sdd``.  Where it exceeds the limit
(the coefficients vary between the nodes; or the node bounds conflict where ``m_i(s)`` changes
sign fast), that interval's own torque limit is lowered by the excess and, for a conflict at
the nodes, both node caps are lowered; the passes are repeated (at most ``_REPAIRS`` rounds,
typically 0 or 1; segments whose inputs did not change are reused).

Caches (:class:`RetimeCache`, one per :class:`~planner.api.Planner`, bounded): the line
staircases from rest (all lines share them, in linear units; computed when the Planner is
made) and each curve's grid and coefficients keyed by its shape (control polygon in a
canonical pose; the coefficients do not change under a rigid motion), so a replan that meets
the same corner again skips that work.

Corner decisions.  Optimal mode's fold (Algorithm 1's step 9 back-off of r, and curve or
stop at sharp turns) needs a constant curve speed, as paper mode's does; it takes eq. 24 on
the true coefficients at this module's sub-samples (:func:`_constant_speed`, no splines)
instead of the paper's splines, so that the curve is evaluated once for both.

Speed limits of a segment's own (:class:`~planner.timed_segment.SpeedLimit`, near unknown
space on a map: :mod:`planner.speed_cap`).  A curve's top speed V lowers its node caps to
``(V / max|f'|)^2`` (q is linear between the nodes: the caps hold between them too).  A
line's top speed cuts its staircases there, and its braking limit replaces the braking
staircase by one phase at that rate (at most the torque bound D(0), with the margin).

If the retiming finds the plan infeasible (which the paper's plan, being feasible, should
exclude), :func:`retime` returns the paper's segments unchanged.

The inner loops (passes, curve terms, cache key, torque check, line profiles, curve grid) are
in :mod:`planner.optimal_kernels`, compiled by numba; this module keeps the algorithm.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from .curve_speed import CurveSpeed
from .model import DiffDriveModel
from .path import _D5, Bezier5, Line, Rotation
from .profile import PackedProfile, PhaseProfile
from .reference import SINGULAR_RTOL, solve_time_optimal_path, torque_mvc
from .reuse import (
    Aligned,
    Repairs,
    RetimeTrace,
    RoundTrace,
    Runs,
    Spliced,
    overlay,
    same_float,
    shift_segment,
)
from .segment_limits import constant_coefficients
from .speed_cap import speed_bound
from .timed_segment import SpeedLimit, TimedSegment


class _Kernels:
    """:mod:`planner.optimal_kernels`, imported at the first use: numba and the compiled
    kernels cost about 125 MB and 0.7 s (loaded from its cache), which a process that only
    reads the robot file (the simulator, the monitor) does not pay; a Planner loads them
    when it is made (RetimeCache.warm), so that no plan waits for them."""

    def __getattr__(self, name: str):
        global kernels
        from . import optimal_kernels

        kernels = optimal_kernels  # type: ignore[assignment]  # later lookups: the module
        return getattr(optimal_kernels, name)


kernels = _Kernels()

__all__ = [
    "ChainPath",
    "RetimeSettings",
    "RetimeCache",
    "path_chains",
    "reference_time",
    "retime",
    "retime_or_keep",
]


@dataclass(frozen=True)
class RetimeSettings:
    """Discretisation of the retiming.

    curve_nodes:   grid points per Bezier curve (curvature-based spacing), before the ends
                   are refined.
    end_splits:    intervals at each end of a curve split in half (where the curve meets its
                   line the coefficients bend fastest: a torque peak between two nodes there
                   would otherwise cost a repair round on most curves).
    curvature_weight: share of the curve's grid placed by |kappa| and |kappa'| (half each;
                   the rest uniform in s).
    fine:          sub-samples per curve interval for the speed cap.
    ramp_step:     largest relative change of the ramp rate within one staircase phase on a
                   line or rotation (time excess of a ramp about ramp_step / 2).
    max_phases:    cap on staircase phases per ramp (ramp_step is coarsened beyond it).
    torque_margin: tau_max is used as tau_max (1 - torque_margin).
    mvc_margin:    relative distance in sd kept below the torque MVC on curves.
    """

    curve_nodes: int = 56
    end_splits: int = 2
    curvature_weight: float = 0.6
    fine: int = 4
    ramp_step: float = 4e-3
    max_phases: int = 600
    torque_margin: float = 5e-4
    mvc_margin: float = 2e-3

    def __hash__(self) -> int:
        # (part of every new curve's cache key: the fields' hash made once)
        h = self.__dict__.get("_hash")
        if h is None:
            h = hash(tuple(getattr(self, f.name) for f in fields(self)))
            object.__setattr__(self, "_hash", h)
        return h


DEFAULT_SETTINGS = RetimeSettings()
_FINE_V = 1024  # speed samples of a ramp's rate function
_TOP_RATE = 1e-3  # a ramp ends where the acceleration has dropped to this share of U(0)
_TOL = 1e-7  # relative tolerance on boundary speeds
_REPAIRS = 12  # rounds of lowering the limits where a curve interval exceeds the torque


class RetimeInfeasibleError(Exception):
    """The retiming found no feasible profile (the caller falls back to the paper's)."""


_NO_SPEED = CurveSpeed(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, np.zeros(0), ())  # a curve with none


# ---------------------------------------------------------------------- constant segments
@dataclass(frozen=True, eq=False)
class _Stairs:
    """Staircase from rest to the top speed: nodes v, rates g(v) at the nodes, per phase
    the least rate over it (the constant pseudo-acceleration of that phase), and the
    staircase from rest itself (q = v^2, distance from rest at every node).  ``rows``:
    v, g, q and dist as the rows of one array (what the compiled passes read: one array
    handed over, not four), the four fields its views."""

    v: np.ndarray
    g: np.ndarray
    rate: np.ndarray
    q: np.ndarray
    dist: np.ndarray
    rows: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rows = np.array((self.v, self.g, self.q, self.dist), dtype=float)
        for i, name in enumerate(("v", "g", "q", "dist")):
            object.__setattr__(self, name, rows[i])
        object.__setattr__(self, "rows", rows)


@dataclass(frozen=True, eq=False)
class _ConstSeg:
    """Line (in linear units: unit-line coefficients, ``length`` metres) or rotation (in
    angular units: unit-rotation coefficients, ``length`` |angle| rad; see
    :meth:`RetimeCache.rotation`)."""

    m: tuple[float, float]
    b: tuple[float, float]
    c: tuple[float, float]
    tau: tuple[float, float]
    top: float  # highest speed used (speed limit, or where friction leaves _TOP_RATE of U(0))
    length: float
    rotation: bool
    up: _Stairs
    down: _Stairs
    # (m0, m1, b0, b1, c0, c1, tau0, tau1) for the compiled passes (kernels.const_profile)
    k: np.ndarray = field(default=None, repr=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.k is None:
            k = np.array((*self.m, *self.b, *self.c, *self.tau), dtype=float)
            k.setflags(write=False)
            object.__setattr__(self, "k", k)

    def of_length(self, length: float) -> _ConstSeg:
        """The same unit segment over ``length`` (a cached unit line's or rotation's copy per
        segment of a plan: its fields as they are, without the dataclass's checks)."""
        out = object.__new__(_ConstSeg)
        out.__dict__.update(self.__dict__)
        out.__dict__["length"] = float(length)
        return out


def _rates(m: np.ndarray, b: np.ndarray, c: np.ndarray, tau: np.ndarray, v: np.ndarray,
           accel: bool) -> np.ndarray:
    """U(v) (accel) or D(v) (braking magnitude) of a constant segment at the speeds v (the
    compiled passes: kernels._rate, the same formula at one speed)."""
    sg = np.sign(m)
    p = (b * (v * v)[:, None] + c * v[:, None]) * sg
    return np.min(((tau - p) if accel else (tau + p)) / np.abs(m), axis=1)


def _stairs(m: np.ndarray, b: np.ndarray, c: np.ndarray, tau: np.ndarray, top: float,
            accel: bool, st: RetimeSettings) -> _Stairs:
    """Nodes from 0 to top such that log g changes by at most ramp_step per phase."""
    v = np.linspace(0.0, top, _FINE_V)
    g = _rates(m, b, c, tau, v, accel)
    if np.any(g <= 0.0):
        raise RetimeInfeasibleError("a ramp rate is not positive")
    cum = np.concatenate(([0.0], np.cumsum(np.abs(np.diff(np.log(g))))))
    step = max(st.ramp_step, cum[-1] / st.max_phases)
    marks = np.searchsorted(cum, np.arange(1, int(cum[-1] / step) + 1) * step)
    idx = np.minimum(np.concatenate(([0], marks, [_FINE_V - 1])), _FINE_V - 1)  # sorted
    idx = idx[np.concatenate(([True], np.diff(idx) > 0))]  # (np.unique would import numpy.ma)
    rate = np.minimum.reduceat(np.minimum(g[:-1], g[1:]), idx[:-1])
    q = v[idx] ** 2
    dist = np.concatenate(([0.0], np.cumsum((q[1:] - q[:-1]) / (2.0 * rate))))
    return _Stairs(v[idx], g[idx], rate, q, dist)


def _const_segment(
    model: DiffDriveModel, geo: Line | Rotation, tau: np.ndarray, st: RetimeSettings
) -> _ConstSeg:
    """Coefficients and staircases of a line (in linear units: the unit line's, ``length``
    metres) or a rotation."""
    rotation = isinstance(geo, Rotation)
    if rotation:
        m, b, c, sd_max = constant_coefficients(model, geo)
    else:
        m, b, c, sd_max = constant_coefficients(model, Line((0.0, 0.0), (1.0, 0.0)))
    if np.any(np.abs(m) <= 1e-300):
        raise RetimeInfeasibleError("zero effective inertia on a constant segment")
    # Friction may leave no acceleration below the speed limit (the torque-saturated ramp only
    # tends to V = tau/c): stop at the speed where U has dropped to TOP_RATE of U(0).
    u0 = float(_rates(m, b, c, tau, np.zeros(1), True)[0])
    if u0 <= 0.0:
        raise RetimeInfeasibleError("no acceleration from rest")
    top = float(sd_max)
    if float(_rates(m, b, c, tau, np.array([top]), True)[0]) < _TOP_RATE * u0:
        lo, hi = 0.0, top
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if float(_rates(m, b, c, tau, np.array([mid]), True)[0]) < _TOP_RATE * u0:
                hi = mid
            else:
                lo = mid
        top = lo
    return _ConstSeg(
        tuple(map(float, m)),
        tuple(map(float, b)),
        tuple(map(float, c)),
        tuple(map(float, tau)),
        top,
        1.0 if rotation else geo.length,
        rotation,
        _stairs(m, b, c, tau, top, True, st),
        _stairs(m, b, c, tau, top, False, st),
    )


def _cut_stairs(stairs: _Stairs, top: float) -> _Stairs:
    """The staircase up to ``top`` (below its own top speed): the phase that holds top
    keeps its rate (the least over a wider range)."""
    keep = int(np.searchsorted(stairs.v, top, side="left"))  # nodes below top
    v = np.append(stairs.v[:keep], top)
    g = np.append(stairs.g[:keep], np.interp(top, stairs.v, stairs.g))
    rate = stairs.rate[: keep]
    q = v * v
    dist = np.concatenate(([0.0], np.cumsum((q[1:] - q[:-1]) / (2.0 * rate))))
    return _Stairs(v, g, rate, q, dist)


def _limited(seg: _ConstSeg, limit: SpeedLimit) -> _ConstSeg:
    """A line with a speed limit of its own: staircases cut at its top speed, and one
    braking phase at its braking limit (at most D(0), the lowest of the torque bound)."""
    top = min(seg.top, limit.top)
    up = _cut_stairs(seg.up, top) if top < seg.top else seg.up
    down = _cut_stairs(seg.down, top) if top < seg.top else seg.down
    if limit.brake is not None:
        d0 = float(_rates(np.array(seg.m), np.array(seg.b), np.array(seg.c), np.array(seg.tau),
                          np.zeros(1), False)[0])  # D(0)
        rate = min(limit.brake, d0)
        v = np.array([0.0, top])
        down = _Stairs(v, np.array([rate, rate]), np.array([rate]), v * v,
                       np.array([0.0, top * top / (2.0 * rate)]))
    return _ConstSeg(seg.m, seg.b, seg.c, seg.tau, top, seg.length, seg.rotation, up, down,
                     seg.k)


def _const_brake(seg: _ConstSeg, v_b: float) -> float:
    """The braking limit at the start of a line whose end is limited to v_b: the braking
    staircase from min(v_b, top) (cut from the one from rest; the cut phase at the least
    rate over [v_b, v_j], the rates being monotone in v on lines), read at its length."""
    return kernels.line_brake(seg.down.rows, seg.k, seg.top, seg.length, v_b)


def _const_profile(seg: _ConstSeg, v0: float, v_b: float) -> tuple[PhaseProfile, float]:
    """min(acceleration ramp from v0, top speed, braking ramp to v_b) over [0, length]
    (both cut from the staircases from rest as in :func:`_const_brake`), in the segment's
    own s in [0, 1] (s = x / length, sd^2 = q / length^2), and sd at its end.  Both ramps are
    monotone and piecewise linear in q(s): their one crossing is found by binary search and
    inserted exactly (:func:`planner.optimal_kernels.line_profile`)."""
    status, buf, sd_end = kernels.const_profile(seg.up.rows, seg.down.rows, seg.k, seg.top,
                                                seg.length, v0, v_b, _TOL)
    return _phases(status, buf), sd_end


class _Grid:
    """A curve's node values from a forward pass and their torque check (views of the
    kernel's array; the ratios made when read: most curves pass by ``worst``)."""

    __slots__ = ("q", "worst", "_buf")

    def __init__(self, buf: np.ndarray, n: int, worst: float) -> None:
        self.q = buf[:n]  # (N,) q = sd^2 at the nodes
        self.worst = worst  # the largest ratio (NaN if any is)
        self._buf = buf

    @property
    def ratio(self) -> np.ndarray:
        """(N-1, 2) max |tau_i| / tau_i over each interval's sub-samples."""
        n = self.q.shape[0]
        return self._buf[n:3 * n - 2].reshape(n - 1, 2)


def _curve_forward(cs: _CurveState, q0: float, qb: np.ndarray, tau: np.ndarray
                   ) -> tuple[_Grid, PhaseProfile]:
    """:func:`_forward` from q0 under the braking limit qb, its profile and its torque check
    (per interval and wheel, max |tau_i| / tau_i over its sub-samples, both ends included:
    :func:`planner.optimal_kernels.torque_ratio`), in one compiled call."""
    cv = cs.cv
    status, worst, buf = kernels.curve_forward(cv.buf, cv.n, cv.f, cv.sing, cs.tables.block,
                                               q0, qb, cs.cap, tau)
    n = cv.n  # (the kernel's layout: q, the ratios, the profile)
    grid = _Grid(buf, n, worst)
    return grid, _phases(status, buf[3 * n - 2:])


def _phases(status: int, buf: np.ndarray) -> PhaseProfile:
    """The profile of a kernels.grid_profile result (its array is new: the profile takes
    it, read-only, and makes its views when they are read)."""
    if status == 0:
        buf.setflags(write=False)
        return PackedProfile(buf, (buf.shape[0] - 1) // 4)  # [t (P+1) | s | sd | sdd]
    if status == 1:  # a single node
        return PhaseProfile.from_phases(float(buf[1]), float(buf[2]), [])
    if status == 2:
        raise RetimeInfeasibleError("the profile stalls")
    raise RetimeInfeasibleError("start speed above the braking limit")


# ---------------------------------------------------------------------- curves
@dataclass(eq=False, slots=True)  # (not frozen: one per new corner, made fast)
class _Curve:
    """A Bezier curve on its grid: node coefficients, sub-sample coefficients (for the
    interior check) and the speed/torque caps, in the one array ``buf`` that
    :func:`planner.optimal_kernels.curve_entry` makes (the compiled passes read it as it
    is; the arrays below are its views, made at their first read)."""

    buf: np.ndarray  # the entry (kernels.entry_views' layout)
    n: int  # N nodes
    f: int  # sub-samples per interval
    sing: np.ndarray  # (N, 2) zero effective inertia
    cap: np.ndarray  # (N,) q caps at the nodes (speed and torque MVC)
    scale0: float  # |f'(0)|
    scale1: float  # |f'(1)|
    speed: CurveSpeed  # the largest constant sd on the sub-samples (the fold's step 5-7)
    _views: tuple | None = None  # (entry_views of buf, at the first read of one; two threads
    #                              may make them twice: the same views)

    def _view(self, i: int) -> np.ndarray:
        views = self._views
        if views is None:
            views = self._views = kernels.entry_views(self.buf, self.n, self.f)
        return views[i]

    s = property(lambda self: self._view(0))  # (N,) nodes
    h = property(lambda self: self._view(1))  # (N-1,)
    m = property(lambda self: self._view(3))  # (N, 2) node coefficients
    b = property(lambda self: self._view(4))
    c = property(lambda self: self._view(5))
    # ((N-1) f + 1, 2) coefficients at the sub-samples, in s order: sub-sample j of interval
    # k is row k f + j (node k is row k f)
    sub_m = property(lambda self: self._view(6))
    sub_b = property(lambda self: self._view(7))
    sub_c = property(lambda self: self._view(8))

    def _fine(self, sub: np.ndarray) -> np.ndarray:
        n1, f = self.n - 1, self.f
        step, wheel = sub.strides
        return np.lib.stride_tricks.as_strided(sub, (f + 1, n1, 2), (step, f * step, wheel),
                                               writeable=False)

    # The same as (f + 1, N-1, 2) views, sub-sample first: fine_m[j, k] = sub_m[k f + j].
    fine_m = property(lambda self: self._fine(self.sub_m))
    fine_b = property(lambda self: self._fine(self.sub_b))
    fine_c = property(lambda self: self._fine(self.sub_c))


@dataclass(eq=False, slots=True)
class _Tables:
    """What the sequential passes (:mod:`planner.optimal_kernels`) keep of a curve besides
    its coefficients, in one array ``block`` (the passes read it as it is): per interval k
    its own torque limits ``tau[k]`` = (t0, t1) (lowered where a repair found an interior
    excess), from which a step over interval k makes its row of 14 floats
    (``kernels.table_rows`` gives them as tables):

    fwd[k] = (T0, B0, C0, T1, B1, C1,  A0, A1, Bq0, Bq1, K0, K1,  t0, t1):
             explicit bounds at node k (sgn(m) sdd <= T - B q - C sd) and the forward
             quadratic at node k+1 (A z^2 + Bq z - (t + K q_k) <= 0 per wheel);
    bwd[k] = the explicit bounds at node k+1 and the backward quadratic at node k.

    Most pass steps start on the speed cap (95 % of the backward steps on the benchmark's
    curves), and the step from the cap does not depend on the rest of the plan: a pass keeps
    each one it computes, ``fcap[k]`` the largest q_{k+1} reachable from q_k = cap[k],
    ``bcap[k]`` the largest q_k from which q_{k+1} = cap[k+1] is reachable (before the caps
    and the clipping at 0, which the passes apply; NaN until computed), so that the next
    pass over the same (cached) curve skips it.  Two threads may fill the same entry with
    the same value.
    """

    block: np.ndarray  # [tau (N-1, 2) row by row | fcap (N-1) | bcap (N-1)]

    # (views of block, kernels.block_views: where a repair, a speed limit or a test reads
    # them; the passes read the block itself)
    tau = property(lambda self: self._views()[0])  # (N-1, 2)
    fcap = property(lambda self: self._views()[1])  # (N-1,)
    bcap = property(lambda self: self._views()[2])  # (N-1,)

    def _views(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return kernels.block_views(self.block, self.block.shape[0] // 4)


_GRID_U = np.linspace(0.0, 1.0, 49)  # samples of the curvature for the node density
_EMPTY = np.zeros(0)
_EMPTY.setflags(write=False)
_amin, _amax = np.minimum.reduce, np.maximum.reduce  # (the array methods cost more)


def _curve_grid(curve: Bezier5, st: RetimeSettings) -> np.ndarray:
    """Nodes in s with density 1 - w + (w/2) |kappa| / mean |kappa| + (w/2) |kappa'| /
    mean |kappa'| (w = curvature_weight): kappa' is largest where the curve leaves its lines,
    where the coefficients change fastest; then the first and last ``end_splits`` intervals
    halved (:func:`planner.optimal_kernels.curve_grid`)."""
    power = kernels.power_basis(np.array(curve.control_points), _D5)
    return kernels.curve_grid(power, _GRID_U, st.curve_nodes, st.curvature_weight,
                              st.end_splits)


def _curve(model: DiffDriveModel, curve: Bezier5, tau: np.ndarray, st: RetimeSettings,
           consts: np.ndarray | None = None) -> _Curve:
    """A curve on its grid (:func:`_curve_grid`): coefficients at the nodes and sub-samples,
    caps (module docstring: the speed limit's chords, the torque MVC, the sdd = 0 limit where
    a wheel's m_i(s) changes sign inside an interval) and the constant curve speed."""
    return _new_curve(np.array(curve.control_points), tau, st,
                      _model_constants(model) if consts is None else consts)[0]


def _new_curve(cp: np.ndarray, tau: np.ndarray, st: RetimeSettings, consts: np.ndarray
               ) -> tuple[_Curve, _Tables]:
    """:func:`_curve` of the control points ``cp`` (6, 2) and its pass data with every
    interval at ``tau``, in one compiled call (:func:`planner.optimal_kernels.curve_entry`)."""
    (buf, sing, cap, block, lo_cap, hi_cap, scale0, scale1, sd_kin, sd_boundary, sd_dyn,
     any_singular) = kernels.curve_entry(
        cp, _D5, _GRID_U, st.curve_nodes, st.curvature_weight, st.end_splits, st.fine, consts,
        tau, st.mvc_margin, SINGULAR_RTOL)
    cv = _Curve(buf, sing.shape[0], st.fine, sing, cap, scale0, scale1, _NO_SPEED)
    if any_singular:  # a wheel with m_i ~ 0 at a node: the exact MVC criterion there
        np.minimum(cap, ((1.0 - st.mvc_margin) * torque_mvc(cv.m, cv.b, cv.c, tau)) ** 2,
                   out=cap)
        lo_cap, hi_cap = float(_amin(cap)), float(_amax(cap))
    if not (lo_cap > 0.0 and hi_cap < math.inf):
        raise RetimeInfeasibleError("maximum velocity curve not positive on a curve")
    sd_table = sd_kin  # min(sd_kin, sd_boundary, sd_dyn), written out (one per new corner)
    if sd_boundary < sd_table:
        sd_table = sd_boundary
    if sd_dyn < sd_table:
        sd_table = sd_dyn
    sd = math.sqrt(lo_cap)
    if not sd < sd_table:
        sd = sd_table
    # Eq. 24 on the true coefficients at every sub-sample (no splines): optimal mode's fold
    # takes its corner decisions (step 9's back-off of r, curve or stop) with this constant
    # speed; the retiming then replaces it by a variable one.
    cv.speed = CurveSpeed(sd, sd_kin, sd_boundary, sd_dyn, sd_table, sd / sd_table, _EMPTY, ())
    return cv, _Tables(block)


def _model_constants(model: DiffDriveModel) -> np.ndarray:
    """J^-1, M (row-major), k, fv, qd_max^2 as one array (kernels.curve_terms)."""
    return np.concatenate((model.J_inv.ravel(), model.M.ravel(), [model.k], model.fv,
                           model.qd_max**2))


class RetimeCache:
    """What the retiming of one robot can reuse (a :class:`~planner.api.Planner` owns one).

    * the line staircases from rest: every line of the robot shares them (in linear units:
      lines differ by their length only), computed once per torque limit and settings; the
      same for rotations in angular units (one staircase per direction of rotation);
    * each curve's grid and pass data, keyed by the curve's shape: zeta'(s) and zeta''(s)
      (|f'|, kappa, kappa') do not change under a rigid motion, so the key is the control
      polygon moved to start at the origin along +x (on a 1e-12 m grid; the entry is
      computed from that polygon, so it depends on the key only).  A replan that meets
      the same corner again skips that work.  At most ``max_curves`` entries (the oldest go;
      an entry is about 18 kB: 1024 of them, 18 MB, hold the corners of a 500-corner plan
      from its fold to its retiming, and those a replan of it meets first).

    Thread-safe: two threads may compute the same entry at once (the same value); the
    dictionaries are only changed under a lock.
    """

    def __init__(self, model: DiffDriveModel, max_curves: int = 1024) -> None:
        self.model = model
        self.max_curves = max_curves
        self._consts = _model_constants(model)
        self._lock = threading.Lock()
        self._torques: dict[float, np.ndarray] = {}
        self._tau_keys: dict[int, bytes] = {}  # id -> bytes of the arrays torques() made
        self._tau = self.torques(DEFAULT_SETTINGS)  # (get's limits)
        self._lines: dict[tuple, _ConstSeg] = {}
        self._curves: OrderedDict[tuple, tuple[_Curve, _Tables]] = OrderedDict()
        # What a curve's stashed entry names its cache by (not the cache itself: a
        # trajectory that outlives its Planner must not keep every cached curve alive).
        self._token = object()

    def clear(self) -> None:
        """Forget everything (for benchmarks of a cold start)."""
        with self._lock:
            self._lines.clear()
            self._curves.clear()

    def clear_curves(self) -> None:
        """Forget the curves only (for benchmarks of a corner never seen before)."""
        with self._lock:
            self._curves.clear()

    def torques(self, st: RetimeSettings) -> np.ndarray:
        """tau_max (1 - torque_margin), the torque limits the retiming works with: one array
        per margin, kept (its bytes, part of a curve entry's key, are then known)."""
        tau = self._torques.get(st.torque_margin)
        if tau is None:
            with self._lock:  # (the first one made is kept: its id stays its own)
                tau = self._torques.setdefault(st.torque_margin,
                                               self.model.tau_max * (1.0 - st.torque_margin))
                self._tau_keys[id(tau)] = tau.tobytes()
        return tau

    def warm(self, st: RetimeSettings) -> None:
        """Compute the line and rotation staircases now (the robot's constants), not at the
        first plan."""
        tau = self.torques(st)
        line = self.line(Line((0.0, 0.0), (1.0, 0.0)), tau, st)
        for sign in (1.0, -1.0):
            self.rotation(Rotation((0.0, 0.0), 0.0, sign), tau, st)
        # Load the compiled kernels now (compile them, the first time on a machine): one
        # curve through every step of a retiming, not kept.
        curve = Bezier5.corner((-0.1, 0.0), (0.0, 0.0), (0.0, 0.1), 3)
        kernels.curve_shape(curve.control_points)
        cv, tb = _new_curve(np.array(curve.control_points), tau, st, self._consts)
        qb = _backward(cv, tb, 0.0, cv.cap)
        _curve_forward(_CurveState(cv, cv.cap, tb), 0.0, qb, tau)
        _node_excess(cv, qb, 0, tau)  # (a repair's first reads of the curve's views)
        _patched(tb, cv, tb.tau.copy(), np.zeros(0, dtype=np.int64))
        _const_profile(line, 0.5, _const_brake(line, 0.3))

    def line(self, geo: Line, tau: np.ndarray, st: RetimeSettings) -> _ConstSeg:
        return self.unit_line(tau, st).of_length(geo.length)

    def unit_line(self, tau: np.ndarray, st: RetimeSettings) -> _ConstSeg:
        """The unit line (every line is it over its length, :meth:`_ConstSeg.of_length`)."""
        key = (self._tau_key(tau), st.ramp_step, st.max_phases)
        u = self._lines.get(key)
        if u is None:
            u = _const_segment(self.model, Line((0.0, 0.0), (1.0, 0.0)), tau, st)
            with self._lock:
                self._lines[key] = u
        return u

    def _tau_key(self, tau: np.ndarray) -> bytes:
        key = self._tau_keys.get(id(tau))
        return tau.tobytes() if key is None else key

    def rotation(self, geo: Rotation, tau: np.ndarray, st: RetimeSettings) -> _ConstSeg:
        """A rotation by ``angle`` in angular units: zeta' = [0, angle] makes w, m, c
        proportional to the angle and b to its square, so in phi = |angle| s the rotation is
        the unit rotation of its sign (+-1 rad) over a "length" of |angle| rad; the two unit
        rotations' staircases are computed once."""
        sign = 1.0 if geo.angle >= 0.0 else -1.0
        key = ("rotation", sign, self._tau_key(tau), st.ramp_step, st.max_phases)
        u = self._lines.get(key)
        if u is None:
            u = _const_segment(self.model, Rotation((0.0, 0.0), 0.0, sign), tau, st)
            with self._lock:
                self._lines[key] = u
        return u.of_length(abs(geo.angle))

    def get(self, curve: Bezier5, turn: float, r: float, m: int, rule: object = None
            ) -> CurveSpeed:
        """The constant curve speed for optimal mode's fold (the signature of
        :meth:`planner.curve_speed.CurveSpeedCache.get`; the curve's shape is the key, the
        knot rule of the paper's splines does not apply).  A curve whose maximum velocity
        curve is not positive anywhere (a corner micrometres across) has no speed: the fold
        then backs off r or refuses the corner, with its own error, as in paper mode."""
        try:
            return self.curve(curve, self._tau, DEFAULT_SETTINGS)[0].speed
        except RetimeInfeasibleError:
            return _NO_SPEED

    def curve(self, curve: Bezier5, tau: np.ndarray, st: RetimeSettings
              ) -> tuple[_Curve, _Tables]:
        tau_key = self._tau_key(tau)
        seen = curve.__dict__.get("_entry")  # (the fold's lookup of the same curve left it)
        if (seen is not None and seen[0] is self._token and seen[1] == tau_key
                and (seen[2] is st or seen[2] == st)):
            return seen[3]
        shape = curve.__dict__.get("_shape")
        if shape is None:
            shape = kernels.curve_shape(curve.control_points)
            object.__setattr__(curve, "_shape", shape)  # a rigid-motion invariant of it
        key = (tau_key, st, shape.tobytes())
        hit = self._curves.get(key)
        if hit is not None:
            object.__setattr__(curve, "_entry", (self._token, tau_key, st, hit))
            return hit
        # From the key's own polygon, not from this curve: an entry is then a function of
        # its key alone, whichever curve of that shape came first or after an eviction
        # (a replan's reuse, planner.reuse, needs the same values where the shape repeats).
        out = _new_curve(shape.reshape(6, 2), tau, st, self._consts)
        with self._lock:
            while len(self._curves) >= self.max_curves:
                self._curves.popitem(last=False)  # (O(1): a dict's first key is not)
            self._curves[key] = out
        # The retiming looks the curve up again: the entry goes with it (a function of its
        # key: the same after an eviction).
        object.__setattr__(curve, "_entry", (self._token, tau_key, st, out))
        return out


def _patched(tb: _Tables, cv: _Curve, tau_int: np.ndarray, rows: np.ndarray) -> _Tables:
    """``tb`` with the new torque limits ``tau_int`` (lowered on the intervals ``rows``) and
    no cap steps kept next to those intervals (a repair lowers their limits and maybe the
    caps of their nodes; ``tb`` itself may be a cached entry's: not modified)."""
    out = _Tables(tb.block.copy())
    out.tau[:] = tau_int
    fcap, bcap = out.fcap, out.bcap
    n = fcap.shape[0]
    for j in rows.tolist():
        lo, hi = max(j - 1, 0), min(j + 2, n)  # the steps from the caps of nodes j and j + 1
        fcap[lo:hi] = np.nan
        bcap[lo:hi] = np.nan
    return out


def _backward(cv: _Curve, tb: _Tables, q_end: float, cap: np.ndarray) -> np.ndarray:
    """Largest q at every node (at most ``cap``) from which q_end at the end is reachable:
    per interval, q_k <= q_{k+1} + 2h D_{k+1}(sd_{k+1}) and the quadratic bound at node k.
    A step from the cap is kept in ``tb.bcap`` for the next pass with the same limits."""
    return kernels.curve_backward(cv.buf, cv.n, cv.f, cv.sing, tb.block, q_end, cap)


def _forward(cv: _Curve, tb: _Tables, q0: float, qb: np.ndarray, cap: np.ndarray
             ) -> np.ndarray:
    """Largest acceleration from q0, capped by the backward limit qb (itself below the
    caps ``cap``): q_{k+1} <= q_k + 2h U_k(sd_k) and the quadratic bound at node k+1.
    A step from the cap is kept in ``tb.fcap`` for the next pass with the same limits."""
    return kernels.forward_pass(cv.m, cv.b, cv.c, cv.sing, cv.h, tb.tau, q0, qb, cap,
                                tb.fcap)


# ---------------------------------------------------------------------- the chain
def retime(
    model: DiffDriveModel,
    segments: Sequence[TimedSegment],
    v_start: float,
    v_end: float,
    settings: RetimeSettings = DEFAULT_SETTINGS,
    cache: RetimeCache | None = None,
) -> list[TimedSegment]:
    """New timing laws for the paper fold's ``segments`` (same geometry, new profiles).

    ``v_start``: linear speed at the start of the first segment; ``v_end``: at the goal.
    ``cache``: the robot's :class:`RetimeCache` (a fresh one when None: nothing reused).
    Returns the input unchanged when no feasible retiming is found.
    """
    return retime_or_keep(model, segments, v_start, v_end, settings, cache)[0]


def retime_or_keep(
    model: DiffDriveModel,
    segments: Sequence[TimedSegment],
    v_start: float,
    v_end: float,
    settings: RetimeSettings = DEFAULT_SETTINGS,
    cache: RetimeCache | None = None,
) -> tuple[list[TimedSegment], str | None]:
    """:func:`retime` and why it kept the input: ``(segments, None)`` when the retiming
    succeeded, ``(the input, reason)`` when it found no feasible retiming."""
    out, why, _ = retime_traced(model, segments, v_start, v_end, settings, cache)
    return list(out), why


def retime_traced(
    model: DiffDriveModel,
    segments: Sequence[TimedSegment],
    v_start: float,
    v_end: float,
    settings: RetimeSettings = DEFAULT_SETTINGS,
    cache: RetimeCache | None = None,
    previous: RetimeTrace | None = None,
    aligned: Aligned | None = None,
) -> tuple[Sequence[TimedSegment], str | None, RetimeTrace | None]:
    """:func:`retime_or_keep` with the retiming's trace (None when it kept the input), for a
    replan to reuse: ``previous`` is the trace of the plan being replaced and ``aligned``
    where this plan's segments are that plan's (:class:`planner.reuse.Aligned`); the result
    is the same as without them (module docstring of :mod:`planner.reuse`)."""
    if cache is None:
        cache = RetimeCache(model)
    elif cache.model is not model:
        raise ValueError("the cache belongs to another robot model")
    try:
        out, trace = _retime(cache, segments, float(v_start), float(v_end), settings,
                             previous if aligned is not None else None, aligned)
        return out, None, trace
    except RetimeInfeasibleError as exc:
        return segments, str(exc), None


@dataclass(slots=True)
class _CurveState:
    """Per-curve pass data: caps and per-interval torque limits (in ``tables``; a repair
    makes a new state with them lowered: a round's states stay as they were, for
    :class:`RoundTrace`)."""

    cv: _Curve
    cap: np.ndarray  # (N,) (not written to: the curve's own caps where nothing lowers them)
    tables: _Tables
    version: int = 0


def _item(cache: RetimeCache, seg: TimedSegment, tau: np.ndarray, st: RetimeSettings,
          unit: _ConstSeg) -> _ConstSeg | _CurveState | None:
    """What the passes need of one segment (None: a zero-length line, kept as it is);
    ``unit``: the cache's unit line for these limits (:meth:`RetimeCache.unit_line`)."""
    g = seg.geometry
    if isinstance(g, Bezier5):
        cv, tables = cache.curve(g, tau, st)
        cap = cv.cap
        if seg.limit is not None:
            cap = np.minimum(cap, (seg.limit.top / speed_bound(g)) ** 2)
            # The entry's kept steps start from the curve's own caps: none apply now.
            tables = _Tables(tables.block.copy())
            tables.fcap[:] = np.nan
            tables.bcap[:] = np.nan
        return _CurveState(cv, cap, tables)
    if isinstance(g, Line):
        length = g.length
        if length <= 1e-12:
            return None
        line = unit.of_length(length)
        return line if seg.limit is None else _limited(line, seg.limit)
    if isinstance(g, Rotation):
        return cache.rotation(g, tau, st)
    raise TypeError(f"unknown segment type {type(g).__name__}")


def _retime(
    cache: RetimeCache,
    segments: Sequence[TimedSegment],
    v_start: float,
    v_end: float,
    st: RetimeSettings,
    previous: RetimeTrace | None = None,
    aligned: Aligned | None = None,
) -> tuple[Spliced, RetimeTrace]:
    """The rounds of backward pass, forward pass and repairs (module docstring).

    With ``previous`` (the trace of a plan whose segments ``aligned.lo + delta : aligned.hi
    + delta`` are this plan's ``aligned.lo : aligned.hi``), each round r reuses that plan's
    round r (its last round when it had fewer) on the segments of ``same``, the range whose
    states are that plan's in this round: the backward pass from where its limit at a
    junction is the previous one to the start of ``same``, the forward pass from where its
    speed at a junction is the previous one to the end of that backward splice, and the
    repairs that round made there.  A state computed here that can differ from the
    previous plan's (a repair on one side only) leaves ``same`` for the later rounds."""
    tau = cache.torques(st)
    unit = cache.unit_line(tau, st)
    if previous is None and hasattr(segments, "tolist"):
        # A Spliced read at once, not item by item; a replan reads only the segments it
        # computes (the shifted ones it takes over are not made).
        segments = segments.tolist()
    n = len(segments)
    if previous is not None and aligned is not None:
        delta = aligned.delta
        lo0, hi0 = aligned.lo, aligned.hi
        items: Sequence = overlay(
            n, [_item(cache, segments[k], tau, st, unit) for k in range(lo0)],
            lo0, previous.rounds[0].items, hi0, delta,
            [_item(cache, segments[k], tau, st, unit) for k in range(hi0, n)], -hi0)
        same = (lo0, hi0)
    else:
        delta = 0
        items = [_item(cache, seg, tau, st, unit) for seg in segments]
        same = (0, 0)
    # A repair is due where an interval's torque exceeds tau_max (1 - margin / 2): the other
    # half of the margin is left for what the sub-samples do not see.
    tol = 0.5 * st.torque_margin / (1.0 - st.torque_margin)
    # A replan's later rounds meet most segments again with the same inputs (the memo keeps
    # their results); a plan from scratch takes those over from its round before instead
    # (``again`` below: only what a repair can reach is computed again), and keeps none.
    memo: dict | None = {} if previous is not None else None
    passed: dict[int, np.ndarray] = {}  # curves whose node values (that array) were checked
    rounds: list[RoundTrace] = []
    for r in range(_REPAIRS):
        old = None
        if previous is not None and same[0] < same[1]:
            old = previous.rounds[min(r, len(previous.rounds) - 1)]
            old_final = r >= len(previous.rounds) - 1
        again = None
        if previous is None and rounds:  # (a plan from scratch: what its last round changed)
            last = rounds[-1]
            again = (last.brakes, last.vb, last.repairs.own)
        brakes, vb, spliced_b, computed = _backward_chain(items, v_end, memo, old, same, delta,
                                                          again)
        outs, vf, grids, spliced_f = _forward_chain(
            items, segments, brakes, vb, v_start, v_end, memo, tau, old, spliced_b, delta,
            aligned.d if aligned is not None else 0,
            None if again is None else (rounds[-1].outs, rounds[-1].vf, computed[::-1]))
        own: dict[int, _CurveState] = {}  # the repairs of the curves computed here
        for k, grid in grids.items():
            q = grid.q
            if passed.get(k) is q:
                continue
            if grid.worst <= 1.0 + tol:  # (the usual case)
                passed[k] = q
                continue
            cs = items[k]
            assert isinstance(cs, _CurveState)
            ratio = grid.ratio  # (N-1, 2), against tau (1 - margin)
            worst = np.maximum(ratio[:, 0], ratio[:, 1])
            bad = np.nonzero(worst > 1.0 + tol)[0]
            if not bad.size:  # (NaN ratios: no excess, as before)
                passed[k] = q
                continue
            # Interior excess (the coefficients vary between the nodes): lower that interval's
            # torque limit by the excess; a conflict at the nodes themselves (where m_i(s)
            # changes fast, near zero effective inertia): lower the caps of both nodes.
            excess = np.maximum(ratio[bad] - 1.0, 0.0)
            tau_k = cs.tables.tau.copy()
            tau_k[bad] = tau_k[bad] * (1.0 - 3.0 * excess - 0.5 * tol)
            cap_k = cs.cap.copy()
            for j in bad.tolist():
                if _node_excess(cs.cv, q, j, tau) > tol:
                    shrink = 1.0 - max(0.02, 2.0 * (float(worst[j]) - 1.0))
                    for node in (j, j + 1):
                        cap_k[node] = min(cap_k[node], float(q[node]) * shrink)
            own[k] = _CurveState(cs.cv, cap_k, _patched(cs.tables, cs.cv, tau_k, bad),
                                 cs.version + 1)
        # Where the forward pass was taken over, this round's profiles, and so its repairs,
        # are the previous plan's: the next round's states there are that plan's next ones
        # (the same as this round's where it repaired nothing).
        taken = None
        if old is not None and not old_final:
            for a, b in spliced_f:
                if old.repairs.any_in(a + delta, b + delta):
                    taken = (a, b)  # (one forward splice at most)
            # A segment computed here inside ``same`` stays the previous plan's only if
            # neither plan repaired it (the forward pass computes none it took over).
            diverged = sorted(k for k in grids if same[0] <= k < same[1]
                              and (k in own or (k + delta) in old.repairs))
        elif old is not None:
            diverged = sorted(k for k in grids if same[0] <= k < same[1] and k in own)
        else:
            diverged = []
        repairs = Repairs(own) if taken is None else Repairs(own, old.repairs, *taken, delta)
        rounds.append(RoundTrace(items, brakes, vb, vf, outs, repairs))
        if not repairs:
            return outs, RetimeTrace(rounds)
        if previous is None:  # (a plan from scratch: lists, every state is read)
            items = list(items)
            for k, it in own.items():
                items[k] = it
        elif taken is None:
            items = overlay(n, items, n, None, n, 0, None, 0, own)
        else:
            items = overlay(n, items, taken[0], previous.rounds[r + 1].items, taken[1], delta,
                            items, 0, own)
        if diverged:
            same = _widest_gap(same, diverged)
    raise RetimeInfeasibleError("torque violations remain after repairing the caps")


def _widest_gap(same: tuple[int, int], cut: list[int]) -> tuple[int, int]:
    """The widest range inside ``same`` that holds none of the sorted indices ``cut``."""
    best = (same[0], same[0])
    lo = same[0]
    for k in [*cut, same[1]]:
        if k - lo > best[1] - best[0]:
            best = (lo, k)
        lo = k + 1
    return best


def _node_excess(cv: _Curve, q: np.ndarray, j: int, tau: np.ndarray) -> float:
    """Torque excess (relative) at the two nodes of interval j with its constant sdd."""
    a = float((q[j + 1] - q[j]) / (2.0 * cv.h[j]))
    m, b, c = cv.m, cv.b, cv.c
    out = 0.0
    for node in (j, j + 1):  # (plain floats: two wheels, where numpy's per-call cost rules)
        sd = math.sqrt(max(float(q[node]), 0.0))
        for w in (0, 1):
            torque = float(m[node, w]) * a + float(b[node, w]) * sd * sd + float(c[node, w]) * sd
            out = max(out, abs(torque) / float(tau[w]) - 1.0)
    return out


def _backward_chain(
    items: Sequence[_ConstSeg | _CurveState | None],
    v_end: float,
    memo: dict | None,
    old: RoundTrace | None = None,
    same: tuple[int, int] = (0, 0),
    delta: int = 0,
    again: tuple[Sequence, Sequence[float], Sequence[int]] | None = None,
) -> tuple[Sequence, Sequence[float], tuple[int, int], list[int]]:
    """Braking limits of every segment, from the end: the limit speed at its end (line,
    rotation: its braking ramp is the staircase cut there, :func:`_const_brake`) or the
    node values q_back (curve), and ``vb``, the limit speed at each segment's start
    (``vb[n]`` = v_end).  Linear speeds carry the limit across the junctions.  ``memo``
    keeps the results of segments whose inputs did not change (a replan's repair rounds;
    None: none kept).

    ``old``: the previous plan's round; inside ``same``, from the first junction (from the
    end) where the limit equals its limit there, its limits are taken over down to the
    start of ``same`` (the range returned; (0, 0): none).

    ``again``: (brakes, vb) of this plan's round before and the sorted indices of the
    segments its repairs changed (a plan from scratch): where the limit at a junction is
    that round's (as a memo's key compares it) and no changed segment lies below it down to
    the next changed one, the segments down to there have that round's inputs, and so its
    results: they are taken over as they are.  Returns also the segments computed here
    (from the end; with ``again`` only)."""
    n = len(items)
    # Computed from the end: brakes[k], vb[k] for k = n - 1, n - 2, ... (then, after a
    # splice, those below it in new lists).
    brakes: list = []
    vb = [v_end]
    v_b = v_end
    spliced = (0, 0)
    above: tuple = ()
    computed: list[int] = []
    if again is not None:
        prior_b, prior_vb, changed = again
        todo = list(changed)  # (the changed ones below k: the last is the next one down)
    k = n - 1
    while k >= 0:
        if again is not None:
            while todo and todo[-1] > k:
                todo.pop()
            nxt = todo[-1] if todo else -1
            if k > nxt and v_b == prior_vb[k + 1]:
                brakes.extend(prior_b[nxt + 1:k + 1][::-1])
                vb.extend(prior_vb[nxt + 1:k + 1][::-1])
                v_b = prior_vb[nxt + 1]
                k = nxt
                continue
            computed.append(k)
        if old is not None and same[0] <= k < same[1] and same_float(v_b, old.vb[k + 1 + delta]):
            lo = same[0]
            spliced = (lo, k + 1)
            v_b = old.vb[lo + delta]
            above = (brakes, vb, old)
            brakes, vb = [], []
            old = None  # (one splice: the range ends at the start of ``same``)
            k = lo - 1
            continue
        it = items[k]
        brake = None
        if it is not None:
            hit = None
            if memo is not None:
                key = ("b", k, v_b, it.version if isinstance(it, _CurveState) else 0)
                hit = memo.get(key)
            if hit is not None:
                brake, v_b = hit
            else:
                if isinstance(it, _CurveState):
                    brake = _backward(it.cv, it.tables, (v_b / it.cv.scale1) ** 2, it.cap)
                    v_b = math.sqrt(brake[0]) * it.cv.scale0
                elif it.rotation:  # rest to rest
                    brake = 0.0
                    v_b = 0.0
                else:
                    brake = v_b  # (its braking ramp: from min(v_b, top), _const_brake)
                    v_b = _const_brake(it, v_b)
                if memo is not None:
                    memo[key] = (brake, v_b)
        brakes.append(brake)
        vb.append(v_b)
        k -= 1
    brakes.reverse()
    vb.reverse()
    if not above:
        return brakes, vb, spliced, computed
    # Segments lo:hi are the previous plan's (its lo + delta : hi + delta), those from hi on
    # were computed first.
    lo, hi = spliced
    hi_b, hi_v, prev = above
    hi_b.reverse()
    hi_v.reverse()
    return (overlay(n, brakes, lo, prev.brakes, hi, delta, hi_b, -hi),
            overlay(n + 1, vb, lo, prev.vb, hi, delta, hi_v, -hi), spliced, computed)


def _forward_chain(
    items: Sequence[_ConstSeg | _CurveState | None],
    segments: Sequence[TimedSegment],
    brakes: Sequence,
    vb: Sequence[float],
    v_start: float,
    v_end: float,
    memo: dict | None,
    tau: np.ndarray,
    old: RoundTrace | None = None,
    spliced_b: tuple[int, int] = (0, 0),
    delta: int = 0,
    d: int = 0,
    again: tuple[Spliced, Sequence[float], list[int]] | None = None,
) -> tuple[Spliced, Sequence[float], dict[int, _Grid], list[tuple[int, int]]]:
    """Profiles of every segment from v_start, capped by the braking limits (``memo`` as in
    :func:`_backward_chain`); also the speed at every segment's start (``vf[n]``: the end),
    the curves' node values computed here and the ranges taken over from ``old``: inside the
    range ``spliced_b`` whose braking limits are the previous plan's, from a junction where
    the speed equals the one it had there to the end of that range (its way-point indices
    shifted by ``d``).

    ``again``: (profiles, vf) of this plan's round before and the sorted segments whose
    braking limits :func:`_backward_chain` computed in this round: from a junction where
    the speed is that round's up to the next of them, the inputs are that round's and so
    are the profiles, taken over as they are (its curves there passed their check)."""
    v_b = vb[0]
    if v_start > v_b * (1.0 + _TOL) + 1e-12:
        raise RetimeInfeasibleError("start speed above the braking limit")
    n = len(segments)
    out: Runs[TimedSegment] = Runs(shift_segment)
    v = min(v_start, v_b)
    vf = [v]
    grids: dict[int, _Grid] = {}
    spliced: list[tuple[int, int]] = []
    below: tuple = ()
    if again is not None:
        prior_outs, prior_vf, computed = again
        ci = 0
    k = 0
    while k < n:
        if again is not None:
            while ci < len(computed) and computed[ci] < k:
                ci += 1
            nxt = computed[ci] if ci < len(computed) else n
            if k < nxt and v == prior_vf[k]:
                out.add(prior_outs, k, nxt, 0)
                vf.extend(prior_vf[k + 1:nxt + 1])
                v = prior_vf[nxt]
                k = nxt
                continue
        if (old is not None and spliced_b[0] <= k < spliced_b[1]
                and same_float(v, old.vf[k + delta])):
            e = spliced_b[1]
            out.add(old.outs, k + delta, e + delta, d)
            below = (vf, k + 1, e + 1, old.vf)  # vf[k + 1 : e + 1] are the previous plan's
            vf = []
            spliced.append((k, e))
            v = old.vf[e + delta]
            old = None  # (one splice: it ends where the backward one does)
            k = e
            continue
        it = items[k]
        seg = segments[k]
        if it is None:
            out.append(seg)
            vf.append(v)
            k += 1
            continue
        brake = brakes[k]
        if memo is not None:
            key = ("f", k, v, id(brake) if isinstance(brake, np.ndarray) else brake)
            hit = memo.get(key)
            if hit is not None:
                new, v, q = hit
                out.append(new)
                if q is not None:
                    grids[k] = q
                vf.append(v)
                k += 1
                continue
        q = None
        if isinstance(it, _CurveState):
            qb = brake
            assert isinstance(qb, np.ndarray)
            q0 = (v / it.cv.scale0) ** 2
            if q0 > qb[0] * (1.0 + 2.0 * _TOL) + 1e-300:
                raise RetimeInfeasibleError("junction speed above a curve's braking limit")
            q, prof = _curve_forward(it, min(q0, float(qb[0])), qb, tau)
            grids[k] = q
            v = math.sqrt(q.q[-1]) * it.cv.scale1
        else:
            v_b = brake
            if it.rotation:
                if v > 1e-9:
                    raise RetimeInfeasibleError("a rotation must start at rest")
                prof, _ = _const_profile(it, 0.0, v_b)
                v = 0.0
            else:
                prof, sd_end = _const_profile(it, v, v_b)
                v = sd_end * it.length
        new = TimedSegment(seg.geometry, prof, 0.0, seg.target, seg.corner_r)
        if memo is not None:
            memo[key] = (new, v, q)
        out.append(new)
        vf.append(v)
        k += 1
    if abs(v - v_end) > 1e-6 * max(1.0, v_end):
        raise RetimeInfeasibleError(f"final speed {v:.6g} instead of {v_end:.6g}")
    if below:
        head, lo, hi, prev = below
        return out.build(), overlay(n + 1, head, lo, prev, hi, delta, vf, -hi), grids, spliced
    return out.build(), vf, grids, spliced


# ---------------------------------------------------------------------- reference
def _pieces(segments: Sequence[TimedSegment]) -> list[list[tuple[object, float, float, float]]]:
    """Chains of (geometry, s_a, s_b, scale): rotations alone, the rest joined end to end.
    ``scale`` is dsigma/ds: the line length, |f'(0)| of a curve, 1 for a rotation."""
    chains: list[list[tuple[object, float, float, float]]] = []
    cur: list[tuple[object, float, float, float]] = []
    for seg in segments:
        g = seg.geometry
        sa, sb = float(seg.profile.s[0]), float(seg.profile.s_end)
        if sb - sa <= 1e-12 or (isinstance(g, Line) and g.length <= 1e-12):
            continue
        if isinstance(g, Rotation):
            if cur:
                chains.append(cur)
                cur = []
            if chains and chains[-1] and chains[-1][0][0] is g:
                chains[-1].append((g, sa, sb, 1.0))
            else:
                chains.append([(g, sa, sb, 1.0)])
            continue
        scale = g.length if isinstance(g, Line) else float(g.zeta(np.zeros(1))[0][0, 0])
        cur.append((g, sa, sb, scale))
    if cur:
        chains.append(cur)
    return chains


@dataclass(frozen=True, eq=False)
class ChainPath:
    """One piece of a path between rest points (or a rotation), in one parameter sigma in
    [0, length] with dsigma/ds = scale per segment (arc length on lines), so that sd_sigma is
    continuous (the linear speed) at the junctions.

    ``zeta(sigma) -> (zeta', zeta'')`` and ``coeffs(sigma) -> (m, b, c, w)`` (eq. 19) are
    vectorised; ``grid`` is a dense grid with nodes at the junctions; ``sd0``, ``sd1`` are the
    boundary pseudovelocities."""

    zeta: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    coeffs: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
    edges: np.ndarray
    length: float
    sd0: float
    sd1: float
    rotation: bool

    def grid(self, per_line: int, per_curve: int, kinds: Sequence[bool]) -> np.ndarray:
        """Uniform grid per segment (per_curve points on curves, per_line elsewhere)."""
        parts = [
            np.linspace(a, b, per_curve if curve else per_line)[:-1]
            for a, b, curve in zip(self.edges[:-1], self.edges[1:], kinds, strict=True)
        ]
        return np.append(np.concatenate(parts), self.length)


def path_chains(
    model: DiffDriveModel, segments: Sequence[TimedSegment], v_start: float, v_end: float
) -> list[tuple[ChainPath, list[bool]]]:
    """The path of ``segments`` (each over the s-range its profile covers) as
    :class:`ChainPath` pieces, with per segment whether it is a curve."""
    out = []
    chains = _pieces(segments)
    for ci, chain in enumerate(chains):
        edges = np.concatenate(([0.0], np.cumsum([lam * (sb - sa) for _, sa, sb, lam in chain])))

        def zeta(sig: np.ndarray, chain=chain, edges=edges) -> tuple[np.ndarray, np.ndarray]:
            sig = np.atleast_1d(np.asarray(sig, dtype=float))
            idx = np.clip(np.searchsorted(edges, sig, side="right") - 1, 0, len(chain) - 1)
            z1 = np.empty((sig.size, 2))
            z2 = np.empty((sig.size, 2))
            for j, (g, sa, _sb, lam) in enumerate(chain):
                sel = idx == j
                if np.any(sel):
                    a1, a2 = g.zeta(sa + (sig[sel] - edges[j]) / lam)
                    z1[sel] = a1 / lam
                    z2[sel] = a2 / (lam * lam)
            return z1, z2

        def coeffs(sig: np.ndarray, zeta=zeta):
            z1, z2 = zeta(sig)
            m, b, c = model.path_coefficients(z1, z2)
            return m, b, c, z1 @ model.J_inv.T

        rot = isinstance(chain[0][0], Rotation)
        g0, sa0, _, lam0 = chain[0]
        g1, _, sb1, lam1 = chain[-1]
        speed0 = float(g0.zeta(np.array([sa0]))[0][0, 0]) / lam0  # |df/dsigma| at the start
        speed1 = float(g1.zeta(np.array([sb1]))[0][0, 0]) / lam1
        sd0 = 0.0 if rot or ci > 0 or v_start < 1e-9 else v_start / speed0
        sd1 = 0.0 if rot or ci < len(chains) - 1 or v_end < 1e-9 else v_end / speed1
        path = ChainPath(zeta, coeffs, edges, float(edges[-1]), sd0, sd1, rot)
        out.append((path, [isinstance(p[0], Bezier5) for p in chain]))
    return out


def reference_time(
    model: DiffDriveModel,
    segments: Sequence[TimedSegment],
    v_start: float,
    v_end: float,
    nodes_per_line: int = 800,
    nodes_per_curve: int = 2000,
) -> float:
    """T of the exact time-optimal law (:func:`planner.reference.solve_time_optimal_path`)
    along the path of ``segments`` (:func:`path_chains`), from linear speed ``v_start`` to
    ``v_end``; rotations are solved rest to rest on their own.  For tests and benchmarks
    (tens of ms), not the hot path."""
    total = 0.0
    for path, kinds in path_chains(model, segments, v_start, v_end):
        grid = path.grid(nodes_per_line, nodes_per_curve, kinds)
        sol = solve_time_optimal_path(
            path.coeffs, grid, model.tau_max, model.qd_max, path.sd0, path.sd1
        )
        if not sol.feasible:
            raise ValueError(f"reference infeasible: {sol.status}")
        total += sol.duration
    return total
