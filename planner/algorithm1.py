"""Algorithm 1 of the paper ("TOTP"), applied way-point by way-point ("paper" mode).

The robot moves along a line towards p_n when p_{n+1} becomes known (Fig. 2).  For the
corner at p_n:
  1. plan s_{n+1}(t) on f_{n+1} with zero boundary velocities (TVP, Section IV-A);
  2. given r, the junctions f_n(s_i) = p_n - r u_n and f_{n+1}(s_j) = p_n + r u_{n+1};
  3. the Bezier curve f_c of eq. 8 between them;
  4. junction pseudovelocities from the two line plans:
       sd_c0 = |f_n'(s_i)| / |f_c'(0)| sd_i,   sd_cf = |f_{n+1}'(s_j)| / |f_c'(1)| sd_j;
  5. sd_c = min(sd_c0, sd_cf);  6. sd_c = min(sd_c, sd_kin);  7. sd_c = min(sd_c, sd_dyn);
  8. sd_i, sd_j back from sd_c (the same linear speed on both sides);
  9. replan s_n(t) (current state -> junction speed) and s_{n+1}(t); if s_n(t) is infeasible
     (too close to decelerate), decrease r and go back to 2 (converges as r -> 0).
A chain of way-points known at once is folded through the same steps, one corner at a time,
exactly as if each next way-point arrived while the robot was on the line before it.
Cases the paper leaves open:
  - a turn sharper than ``pivot_angle`` (a near-reversal) stops at the way-point and rotates
    in place (eq. 17) instead of a curve whose curvature would be hundreds of 1/m; a turn
    sharper than 90 degrees takes the faster of curve and stop-and-rotate (timed up to the
    next way-point), since the constant pseudovelocity of a tight curve can collapse;
  - step 9 does not converge above r_min (way-points a hair apart: a curve that small has
    no speed left): the robot stops at the way-point and rotates in place when it can stop
    there (the corner's diagnostics say ``reason: no_curve``), else the corner is refused;
  - a rest start whose heading does not face the first way-point rotates in place first.
Speeds on lines are handled as linear speeds v = |f'| sd (the lines' own s-scaling is
immaterial); each line segment is parametrised from its start junction to its end junction.

On a map (``FoldContext.space``, :mod:`planner.speed_cap`): step 3's curve must keep the
clearance (:mod:`planner.clearance`), or r is decreased as in step 9 (the curve is the
corner's shape scaled by r about p: a smaller r brings it closer to the way-point polyline,
whose lines the planner checked); a corner where no r >= r_min keeps it stops and rotates in
place.  Steps 5-7 also take the curve's speed cap near unknown space, and step 9's lines are
cut where they cross it, each piece with its speed limit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .curve_speed import CurveSpeed, curve_speed
from .errors import InfeasibleError, PathParameterError
from .model import DiffDriveModel
from .options import DEFAULT_R, PlanOptions
from .path import Bezier5, Line, Rotation, wrap_scalar
from .profile import LazyProfile, PhaseProfile
from .reuse import Aligned, FoldTrace, Runs, Spliced, shift_corner, shift_segment
from .segment_limits import LineLimits, segment_limits
from .speed_cap import CurveRoom, FreeSpace
from .timed_segment import TimedSegment
from .tvp import (
    AccelLimits,
    TVPInfeasibleError,
    constant_speed,
    plan_scurve,
    plan_tvp,
    tvp_time,
)
from .waypoints import turn_angle

V_EPS = 1e-9  # [m/s] below this the robot is at rest
ANGLE_EPS = 1e-9  # [rad] headings closer than this need no rotation
MIN_LINE = 1e-9  # [m] shorter lines (rounding between back-to-back curves) are dropped
COMPARE_PIVOT = math.radians(90.0)  # sharper turns also try stop-and-rotate


class CurveSpeeds(Protocol):
    """Where the fold gets a corner's constant pseudovelocity (steps 6-7) from: the paper's
    splines (:class:`planner.curve_speed.CurveSpeedCache`, paper mode) or the retiming's
    tables (:class:`planner.optimal.RetimeCache`, optimal mode)."""

    def get(self, curve: Bezier5, turn: float, r: float, m: int, rule: Any = None
            ) -> CurveSpeed: ...


@dataclass
class FoldState:
    """The open line of the fold: from A (speed v_a along the line) towards the next target."""

    a: tuple[float, float]
    v_a: float


@dataclass(frozen=True)
class FoldContext:
    """What every corner of one fold shares: the robot, its line limits, the options, where
    the corner speeds come from, the wheel jerk limit as a linear jerk on lines [m/s^3]
    (both wheels turn alike there; None: the paper's TVP) and, on a map, its free space
    (clearance and speed caps; None: no map)."""

    model: DiffDriveModel
    lim: LineLimits
    options: PlanOptions
    curves: CurveSpeeds | None = None
    jerk: float | None = None
    space: FreeSpace | None = None
    # Optimal mode without a jerk limit: the fold's TVPs only decide the corners (by their
    # durations) and are replaced by the retiming, so their phases are made only if used
    # (planner.profile.LazyProfile), and a sharp turn's stop-and-turn alternative is timed
    # from durations alone (``by_durations``); paper mode builds everything as it goes.
    # ``rotations``: the TVP limits of the unit rotations (rotation_units), in whose units
    # every rotation is timed and made.
    lazy: bool = False
    rotations: tuple[AccelLimits, AccelLimits] | None = None
    # Steps 2-4 of a corner at one r, compiled (planner.fold_kernels.corner_at), and the
    # line limits as it reads them.
    corner_at: Any = None
    lim_array: np.ndarray | None = None

    @property
    def by_durations(self) -> bool:
        return self.lazy and self.space is None and self.rotations is not None

    @classmethod
    def of(cls, model: DiffDriveModel, lim: LineLimits, options: PlanOptions,
           curves: CurveSpeeds | None = None, space: FreeSpace | None = None,
           rotations: tuple[AccelLimits, AccelLimits] | None = None) -> FoldContext:
        jerk = (None if options.wheel_jerk_max is None
                else options.wheel_jerk_max * model.robot.wheel_radius)
        lazy = options.mode == "optimal" and jerk is None
        from . import fold_kernels  # (numba: loaded by the first Planner, fold_kernels.warm)

        return cls(model, lim, options, curves, jerk, space, lazy, rotations,
                   fold_kernels.corner_at, fold_kernels.limits_array(lim))


def rotation_units(model: DiffDriveModel) -> tuple[AccelLimits, AccelLimits]:
    """TVP limits of the unit rotations (+1 and -1 rad): a rotation by angle a takes as long
    as the unit rotation of its sign over |a| rad (w, m, c scale with a, b with a^2)."""
    return tuple(segment_limits(model, Rotation((0.0, 0.0), 0.0, sign), 0.0)
                 for sign in (1.0, -1.0))  # type: ignore[return-value]


@dataclass(frozen=True, init=False)
class Corner:
    """The corner at way-point ``p`` (index ``k`` of the targets) on the way to ``q``."""

    k: int
    p: Sequence[float]  # (x, y)
    q: Sequence[float]
    turn: float  # [rad] signed turn angle at p
    v_end: float  # [m/s] speed at the end of the outgoing line (v_final on the last one)
    moving_first: bool  # the first corner of a moving start (its r is clipped, not refused)
    r: float | None = None  # this corner's r instead of the options' one (clipped to fit)

    def __init__(self, k: int, p: Sequence[float], q: Sequence[float], turn: float, v_end: float,
                 moving_first: bool, r: float | None = None) -> None:
        # (the fields at once: one per corner of every fold)
        self.__dict__.update(k=k, p=p, q=q, turn=turn, v_end=v_end, moving_first=moving_first,
                             r=r)


def _line_profile(
    lim: LineLimits, line: Line, v0: float, v1: float, jerk: float | None = None
) -> PhaseProfile:
    """TVP on a line in its own parameter (sd = v / length); jerk-limited ramps when
    ``jerk`` [m/s^3] is given."""
    length = line.length
    if length <= MIN_LINE:
        if abs(v0 - v1) > 1e-9:
            raise TVPInfeasibleError(
                "zero-length line with different end speeds", needs_decel=v0 > v1
            )
        return PhaseProfile.from_phases(0.0, 0.0, [])
    acc = AccelLimits(lim.accel / length, lim.decel(v1) / length, lim.v_max / length)
    if jerk is not None:
        return plan_scurve(1.0, v0 / length, v1 / length, acc, jerk / length)
    return plan_tvp(1.0, v0 / length, v1 / length, acc)


def _lazy_line_profile(lim: LineLimits, line: Line, v0: float, v1: float,
                       length: float | None = None) -> PhaseProfile:
    """:func:`_line_profile` (no jerk limit) with its phases made at their first use; its
    feasibility (TVPInfeasibleError) and duration now, from the same TVP phases
    (``length``: the line's, when known)."""
    if length is None:
        length = line.length
    if length <= MIN_LINE:
        return _line_profile(lim, line, v0, v1)
    a, d, top = lim.accel / length, lim.decel(v1) / length, lim.v_max / length
    sd0, sd1 = v0 / length, v1 / length
    return LazyProfile(_tvp_of, (sd0, sd1, a, d, top), tvp_time(1.0, sd0, sd1, a, d, top))


def _braking_line(lim: LineLimits, line: Line, v0: float, v1: float, target: int
                  ) -> TimedSegment:
    """The line from v0 to v1 < v0 braking all the way at the constant deceleration
    (v0^2 - v1^2) / (2 L) it needs (above the TVP's: :func:`fold`'s final line in optimal
    mode), its phases made when first used."""
    length = line.length
    decel = (v0 * v0 - v1 * v1) / (2.0 * length) * (1.0 + 1e-12) / length
    a, top = lim.accel / length, lim.v_max / length
    sd0, sd1 = v0 / length, v1 / length
    return TimedSegment(line, LazyProfile(_tvp_of, (sd0, sd1, a, decel, top),
                                          tvp_time(1.0, sd0, sd1, a, decel, top)), 0.0, target)


def _tvp_of(sd0: float, sd1: float, accel: float, decel: float, sd_max: float
            ) -> PhaseProfile:
    """:func:`plan_tvp` over s in [0, 1] (a lazy line profile's phases)."""
    return plan_tvp(1.0, sd0, sd1, AccelLimits(accel, decel, sd_max))


def _line_segments(ctx: FoldContext, line: Line, v0: float, v1: float, target: int,
                   after: float | None = None) -> list[TimedSegment]:
    """The timed line from v0 to v1: one segment with the TVP of :func:`_line_profile`, or
    on a map the pieces of :meth:`FreeSpace.line` (``after``: the room beyond its end; None:
    the room around its end point, where the robot stops or the path goes on)."""
    if ctx.space is not None and line.length > MIN_LINE:
        if after is None:
            after = ctx.space.clearance.room(line.p1)
        capped = ctx.space.line(line, after)
        if not capped.plain:
            return capped.segments(v0, v1, ctx.lim, ctx.jerk, target)
    if ctx.lazy:
        return [TimedSegment(line, _lazy_line_profile(ctx.lim, line, v0, v1), 0.0, target)]
    return [TimedSegment(line, _line_profile(ctx.lim, line, v0, v1, ctx.jerk), 0.0, target)]


class _NoClearCurveError(Exception):
    """No r >= r_min gives the corner a curve that keeps the clearance."""


class _BlockedError(Exception):
    """This r's curve does not keep the clearance."""


def rotation_segment(
    model: DiffDriveModel,
    position: Sequence[float],
    yaw0: float,
    angle: float,
    target: int,
    wheel_jerk: float | None = None,
    units: tuple[AccelLimits, AccelLimits] | None = None,
) -> TimedSegment:
    """A rotation in place by ``angle`` from rest to rest, its TVP (or S-curve) on s in
    [0, 1].  ``units``: :func:`rotation_units` of the model, whose limits over |angle| are
    the rotation's (w, m, c scale with the angle, b with its square: eq. 23 divides by
    |angle|), found without evaluating the model again; None: from the model."""
    rot = Rotation((float(position[0]), float(position[1])), float(yaw0), float(angle))
    if units is None:
        limits = segment_limits(model, rot, 0.0)
    else:
        unit, size = units[0 if angle >= 0.0 else 1], abs(float(angle))
        limits = AccelLimits(unit.accel / size, unit.decel / size, unit.sd_max / size)
    if wheel_jerk is None:
        prof = plan_tvp(1.0, 0.0, 0.0, limits)
    else:  # wheel speeds are +-(L |angle| / R) sd
        scale = model.robot.half_track * abs(angle) / model.robot.wheel_radius
        prof = plan_scurve(1.0, 0.0, 0.0, limits, wheel_jerk / scale)
    return TimedSegment(rot, prof, 0.0, target)


def fold(
    model: DiffDriveModel,
    start: np.ndarray,
    heading: float | None,
    speed: float,
    targets: np.ndarray,
    options: PlanOptions,
    lim: LineLimits,
    curves: CurveSpeeds | None = None,
    radii: Sequence[float | None] | None = None,
    space: FreeSpace | None = None,
    previous: FoldTrace | None = None,
    rotations: tuple[AccelLimits, AccelLimits] | None = None,
) -> tuple[Spliced, dict[str, Any], FoldTrace]:
    """Segments (not yet re-timed) from the start through every target, diagnostics and
    the fold's trace (:class:`planner.reuse.FoldTrace`: what a replan may reuse).

    ``radii[k]``, where given, is the corner distance r at targets[k] instead of the
    options' one (clipped to the room there, never an error).  ``space``: the map's free
    space (the route's lines already checked against it), None without a map.

    ``targets`` are the way-points after the start, collinear points already merged; a
    moving start must face targets[0] (the caller inserts a corner ahead otherwise).

    ``previous``: the trace of an earlier fold with the same options, robot and map.  Where
    this fold reaches a corner in the state (A, v_a) that fold had before one of its corners,
    with the same way-points, end speeds and r from there on, that fold's corners are taken
    over as they are (each corner depends on nothing else): the result is the same as
    without ``previous``, bit for bit.  ``rotations``: :func:`rotation_units` of the model
    (every rotation is made from them, and optimal mode times its stop-and-turn
    alternatives with them; None: from the model, and timed as paper mode).
    """
    ctx = FoldContext.of(model, lim, options, curves, space, rotations)
    segs: Runs[TimedSegment] = Runs(shift_segment)
    corners: Runs[dict[str, Any]] = Runs(shift_corner)
    trace = _TraceBuilder()
    state = FoldState((float(start[0]), float(start[1])), float(speed))
    moving = speed > V_EPS
    first_yaw = math.atan2(float(targets[0][1]) - float(state.a[1]),
                           float(targets[0][0]) - float(state.a[0]))
    if state.v_a <= V_EPS:
        state.v_a = 0.0
        if heading is not None:
            turn = wrap_scalar(first_yaw - heading)
            if abs(turn) > ANGLE_EPS:
                segs.append(rotation_segment(model, state.a, heading, turn, 0,
                                             options.wheel_jerk_max, ctx.rotations))
    n = len(targets)
    rows = targets.tolist()  # (the way-points as plain floats: each corner reads three)
    k = 0
    while k < n - 1:
        if previous is not None:
            hit = previous.splice(targets, k, state.a, state.v_a, moving, radii,
                                  options.v_final)
            if hit is not None:
                j, c = hit
                lo, hi = int(previous.seg_at[j]), int(previous.seg_at[j + c])
                if trace.taken is None:
                    trace.taken = Aligned(segs.n, segs.n + hi - lo, lo - segs.n, k - j)
                trace.take(previous, j, c, segs.n - lo)
                segs.add(previous.segments, lo, hi, k - j)
                corners.add(previous.corners, j, j + c, k - j)
                state = FoldState((float(previous.x[j + c]), float(previous.y[j + c])),
                                  float(previous.v[j + c]))
                k += c
                continue
        trace.state(state, segs.n)
        _fold_corner(ctx, k, n, rows, radii, moving, state, segs, corners)
        k += 1
    trace.state(state, segs.n)
    final = Line(state.a, targets[-1])
    after = None
    if space is not None and options.v_final > 0.0:  # the robot goes on: room past the goal
        after = space.clearance.room(targets[-1])
        if options.v_final > space.cap(after) * (1.0 + 1e-9):
            raise InfeasibleError(
                f"v_final = {options.v_final:.3f} m/s is above the speed cap "
                f"{space.cap(after):.3f} m/s at the goal, near space that is not known free",
                field="v_final")
    info: dict[str, Any] = {}
    try:
        final_segs = _line_segments(ctx, final, state.v_a, options.v_final, n - 1, after)
    except TVPInfeasibleError as exc:
        if exc.needs_decel:
            why = (f"cannot stop at the goal from {state.v_a:.3f} m/s within "
                   f"{final.length:.3f} m")
            if not (ctx.lazy and final.length > MIN_LINE
                    and (space is None or space.line(
                        final, space.clearance.room(final.p1) if after is None else after
                    ).plain)):
                raise InfeasibleError(why, field="points") from exc
            # Optimal mode brakes with the model's torque, harder than the TVP's decel(0)
            # (a replan in a plan's last braking starts where only that braking stops): the
            # line at the deceleration it needs, for the retiming to time or refuse
            # (info["stop_beyond_tvp"]: the error to raise if it falls back to this).  Not
            # on a line the map caps (its pieces keep the TVP's braking).
            final_segs = [_braking_line(ctx.lim, final, state.v_a, options.v_final, n - 1)]
            info["stop_beyond_tvp"] = why
        else:
            reach = math.sqrt(state.v_a**2 + 2.0 * lim.accel * final.length)
            raise InfeasibleError(
                f"v_final = {options.v_final:.3f} m/s cannot be reached on the last "
                f"{final.length:.3f} m (at most {min(reach, lim.v_max):.3f} m/s)",
                field="v_final",
            ) from exc
    segs.extend(final_segs)
    out, corner_info = segs.build(), corners.build()
    folded = trace.build(np.asarray(targets, dtype=float), out, corner_info, moving,
                         None if radii is None else tuple(radii), options.v_final)
    info["corners"] = corner_info
    return out, info, folded


class _TraceBuilder:
    """The per-corner states of a fold, as computed or taken over from a previous fold."""

    def __init__(self) -> None:
        self.parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.x: list[float] = []
        self.y: list[float] = []
        self.v: list[float] = []
        self.at: list[int] = []
        self.taken: Aligned | None = None

    def state(self, state: FoldState, seg_at: int) -> None:
        self.x.append(state.a[0])
        self.y.append(state.a[1])
        self.v.append(float(state.v_a))
        self.at.append(seg_at)

    def _flush(self) -> None:
        if self.x:
            self.parts.append((np.array(self.x), np.array(self.y), np.array(self.v),
                               np.array(self.at, dtype=np.int64)))
            self.x, self.y, self.v, self.at = [], [], [], []

    def take(self, previous: FoldTrace, j: int, c: int, seg_shift: int) -> None:
        self._flush()
        self.parts.append((previous.x[j:j + c], previous.y[j:j + c], previous.v[j:j + c],
                           previous.seg_at[j:j + c] + seg_shift))

    def build(self, targets: np.ndarray, segs: Spliced, corners: Spliced, moving: bool,
              radii: tuple | None, v_final: float) -> FoldTrace:
        self._flush()
        if len(self.parts) == 1:  # (a fold from scratch: its own arrays as they are)
            x, y, v, at = self.parts[0]
        else:
            x, y, v, at = (np.concatenate([p[i] for p in self.parts]) for i in range(4))
        return FoldTrace(targets, x, y, v, at, segs, corners, moving, radii, v_final,
                         self.taken)


def _fold_corner(
    ctx: FoldContext,
    k: int,
    n: int,
    targets: Sequence[Sequence[float]],
    radii: Sequence[float | None] | None,
    moving: bool,
    state: FoldState,
    segs: Runs[TimedSegment],
    corners: Runs[dict[str, Any]],
) -> None:
    """Corner k of the fold: its segments and diagnostics appended, ``state`` moved on to
    the line after it.  A function of (ctx, targets k and k + 1, the end speed, r, whether
    it is a moving start's first corner, the state) only: :class:`planner.reuse.FoldTrace`
    relies on it."""
    options = ctx.options
    p, q = targets[k], targets[k + 1]  # (x, y)
    turn = turn_angle(state.a, p, q)
    corner = Corner(
        k, p, q, turn,
        v_end=options.v_final if k + 1 == n - 1 else 0.0,
        moving_first=k == 0 and moving,
        r=radii[k] if radii is not None and k < len(radii) else None,
    )
    if abs(turn) > options.pivot_angle:
        segs.extend(_pivot(ctx, corner, state))
        corners.append({"index": k, "type": "pivot", "turn": turn})
        return
    curve_state = FoldState(state.a, state.v_a)
    try:
        seg_line, seg_curve, info = _corner(ctx, corner, curve_state)
    except _NoClearCurveError:  # stop at the way-point and turn in place (clear: checked)
        segs.extend(_pivot(ctx, corner, state))
        corners.append({"index": k, "type": "pivot", "turn": turn, "reason": "clearance"})
        return
    except InfeasibleError as exc:
        if abs(turn) <= COMPARE_PIVOT:
            # No r >= r_min gives a curve (a corner a millimetre from a robot at rest, whose
            # curve would have no speed left): stop at the way-point and turn in place when
            # that fits, else the curve's own error.
            pivot_state = FoldState(state.a, state.v_a)
            try:
                pivot = _pivot(ctx, corner, pivot_state)
            except InfeasibleError:
                raise exc from None
            segs.extend(pivot)
            corners.append({"index": k, "type": "pivot", "turn": turn, "reason": "no_curve"})
            state.a, state.v_a = pivot_state.a, pivot_state.v_a
            return
        seg_line = None
    if abs(turn) > COMPARE_PIVOT:
        # A sharp turn: a curve whose constant speed collapses can be slower than
        # stopping at the way-point and turning in place; keep the faster of the two,
        # timed up to the next way-point.
        pivot_state = FoldState(state.a, state.v_a)
        if ctx.by_durations and seg_line is not None:
            # Durations only; the stop and the rotation are made if they win.  The
            # stop-and-turn takes after + (stop + rotation): the line after the way-point,
            # the stop before it and the rotation.  The rotation alone, then the rotation and
            # the line after, bound it from below (the other terms are >= 0, and so is a
            # float sum's growth): where a bound is already no faster, the decision is made
            # without timing the rest.
            by_curve = (_time_to(ctx, curve_state.a, curve_state.v_a, q, corner.v_end)
                        + sum(s.duration for s in seg_line)
                        + seg_curve.duration)
            rotation = _rotation_time(ctx, corner)
            wins = rotation < by_curve
            if wins:
                after = _time_to(ctx, p, 0.0, q, corner.v_end)
                wins = after + rotation < by_curve
                if wins:
                    stop = _time_to(ctx, state.a, state.v_a, p, 0.0)  # (inf: no stop fits)
                    wins = stop != math.inf and after + (stop + rotation) < by_curve
            pivot = _pivot(ctx, corner, pivot_state) if wins else None
        else:
            try:
                pivot = _pivot(ctx, corner, pivot_state)
            except InfeasibleError:
                pivot = None
        if pivot is not None and (
            seg_line is None
            or ctx.by_durations  # (it won above)
            or _time_to(ctx, pivot_state.a, pivot_state.v_a, q, corner.v_end)
            + sum(s.duration for s in pivot)
            < _time_to(ctx, curve_state.a, curve_state.v_a, q, corner.v_end)
            + sum(s.duration for s in seg_line)
            + seg_curve.duration
        ):
            segs.extend(pivot)
            corners.append({"index": k, "type": "pivot", "turn": turn})
            state.a, state.v_a = pivot_state.a, pivot_state.v_a
            return
        if seg_line is None:
            raise InfeasibleError(
                f"neither a curve nor a stop fits the corner at way-point {k}",
                field="points",
            )
    state.a, state.v_a = curve_state.a, curve_state.v_a
    # Curves may meet back to back (kappa = 0): no line between them.
    for s in seg_line:
        if s.geometry.length > MIN_LINE:
            segs.append(s)
    segs.append(seg_curve)
    corners.append(info)


def _time_to(ctx: FoldContext, a: Sequence[float], v_a: float, q: Sequence[float], v_end: float
             ) -> float:
    """Duration of the line from a (speed v_a) to q (ending at v_end), inf if none fits."""
    lim, jerk = ctx.lim, ctx.jerk
    try:
        ax, ay = float(a[0]), float(a[1])
        qx, qy = float(q[0]), float(q[1])
        length = math.hypot(qx - ax, qy - ay)  # (= Line.length, without the Line)
        if jerk is not None or length <= MIN_LINE:
            line = Line((ax, ay), (qx, qy))
            return _line_profile(lim, line, v_a, v_end, jerk).duration
        return tvp_time(1.0, v_a / length, v_end / length, lim.accel / length,
                        lim.decel(v_end) / length, lim.v_max / length)  # = _line_profile's
    except TVPInfeasibleError:
        return math.inf


def _rotation_time(ctx: FoldContext, corner: Corner) -> float:
    """Duration of the corner's rotation in place: the unit rotation of its sign over
    |turn| rad (``ctx.rotations``)."""
    assert ctx.rotations is not None
    unit = ctx.rotations[0 if corner.turn >= 0.0 else 1]
    return tvp_time(abs(corner.turn), 0.0, 0.0, unit.accel, unit.decel, unit.sd_max)


def _pivot(ctx: FoldContext, corner: Corner, state: FoldState) -> list[TimedSegment]:
    """Stop at the corner's way-point and rotate in place towards the next one."""
    p, k = corner.p, corner.k
    line = Line(state.a, p)
    try:
        out = _line_segments(ctx, line, state.v_a, 0.0, k)
    except TVPInfeasibleError as exc:
        raise InfeasibleError(
            f"cannot stop at way-point {k} to turn in place ({corner.turn:.3f} rad)",
            field="points",
        ) from exc
    out.append(rotation_segment(ctx.model, p, line.yaw, corner.turn, k + 1,
                                ctx.options.wheel_jerk_max, ctx.rotations))
    state.a = (float(p[0]), float(p[1]))
    state.v_a = 0.0
    return out


def _corner(
    ctx: FoldContext, corner: Corner, state: FoldState
) -> tuple[list[TimedSegment], TimedSegment, dict[str, Any]]:
    """Steps 1-9 of Algorithm 1 for the corner at p (the robot on the line state.a -> p):
    the line's segments (one, or its pieces near unknown space), the curve and its info."""
    model, lim, options, curves, jerk = ctx.model, ctx.lim, ctx.options, ctx.curves, ctx.jerk
    space = ctx.space
    p, q, k, turn, v_next_end = corner.p, corner.q, corner.k, corner.turn, corner.v_end
    ax, ay = state.a
    px, py = float(p[0]), float(p[1])
    qx, qy = float(q[0]), float(q[1])
    l_in = math.hypot(px - ax, py - ay)
    l_out = math.hypot(qx - px, qy - py)
    u_in_x, u_in_y = (px - ax) / l_in, (py - ay) / l_in
    u_out_x, u_out_y = (qx - px) / l_out, (qy - py) / l_out
    # Half of the outgoing line stays for the next corner or for stopping at the goal; from
    # rest half of the incoming line stays for speeding up.
    room = min(l_in if state.v_a > V_EPS else 0.5 * l_in, 0.5 * l_out)
    if corner.r is not None:
        r_wanted = corner.r
    elif options.r is not None and options.r > room * (1.0 + 1e-12) and not corner.moving_first:
        # While moving, the room on the current line shrinks with time: clip, don't fail.
        raise PathParameterError(
            f"r = {options.r:g} m is too large for the corner at way-point {k} "
            f"({p[0]:.3f}, {p[1]:.3f}): at most {room:.4g} m fits between the neighbouring "
            "way-points and corners",
            field="r",
        )
    else:
        r_wanted = options.r if options.r is not None else DEFAULT_R
    r = min(r_wanted, room)
    backoffs = 0
    clear_backoffs = 0
    cap: CurveRoom | None = None
    # Step 1 needs the TVP from rest on f_{n+1}; its feasibility to v_final is checked once.
    if v_next_end > 0.0 and v_next_end * v_next_end > 2.0 * lim.accel * l_out + 1e-12:
        raise InfeasibleError(
            f"v_final = {v_next_end:.3f} m/s cannot be reached on the last {l_out:.3f} m",
            field="v_final",
        )
    while True:
        # Steps 2-4: the junctions, d0 = |f_c'(0)| = |f_c'(1)| = (5/m) r (eq. 9), the
        # junction speeds v_i, v_j and step 3's control points (planner.fold_kernels).
        ji_x, ji_y, jj_x, jj_y, d0, v_i, v_j, v_top, decel_top, cp, shape = ctx.corner_at(
            ax, ay, state.v_a, px, py, u_in_x, u_in_y, u_out_x, u_out_y, l_in, l_out, r,
            options.m, v_next_end, ctx.lim_array)
        line = Line((ax, ay), (ji_x, ji_y))
        length = line.length
        try:
            # Step 9 in advance: the curve's speed is at most v_top = min(v_i, v_j); if even
            # that cannot be braked to, no curve needs computing before r is decreased.
            if state.v_a**2 - v_top**2 > 2.0 * decel_top * length + 1e-12:
                raise TVPInfeasibleError("cannot brake for the curve", needs_decel=True)
            curve = Bezier5.adopt(cp, shape)  # step 3
            if space is not None:
                cap = space.curve(curve)
                if cap is None:
                    raise _BlockedError
            # Steps 6-7 on the same corner in a canonical pose (apex at the origin, arriving
            # along +x): the speed depends only on (turn, r, m), and the knot march, which
            # is not continuous in kappa, then gives the same knots wherever the corner is.
            # (Optimal mode's tables are keyed by the curve's shape, rigid-motion invariant
            # already: the curve itself is looked up.)
            canonical = curve if ctx.lazy else Bezier5.corner(
                (-r, 0.0), (0.0, 0.0), (r * math.cos(turn), r * math.sin(turn)), options.m
            )
            cs = (
                curves.get(canonical, turn, r, options.m, options.knots)
                if curves is not None
                else curve_speed(model, canonical, options.knots)
            )
            if space is None:
                sd_c = v_i / d0  # steps 5-7: min(v_i / d0, v_j / d0, cs.sd), written out
                if v_j / d0 < sd_c:
                    sd_c = v_j / d0
                if cs.sd < sd_c:
                    sd_c = cs.sd
            else:  # and the caps near unknown space: the curve's, the line's reach
                capped = space.line(line, cap.after)
                v_i = min(v_i, capped.reach(state.v_a, lim, jerk))
                sd_c = min(v_i / d0, v_j / d0, cs.sd, cap.top / cap.fmax)
            v_c = sd_c * d0  # step 8
            if v_c <= V_EPS:
                raise TVPInfeasibleError("no speed left for the curve", needs_decel=True)
            if space is None:
                prof = (_lazy_line_profile(lim, line, state.v_a, v_c, length) if ctx.lazy
                        else _line_profile(lim, line, state.v_a, v_c, jerk))
                line_segs = [TimedSegment(line, prof, 0.0, k)]  # step 9
            else:
                line_segs = _line_segments(ctx, line, state.v_a, v_c, k, cap.after)
        except _BlockedError:
            r *= options.r_backoff
            clear_backoffs += 1
            if r < options.r_min:
                raise _NoClearCurveError from None
            continue
        except TVPInfeasibleError as exc:
            if not exc.needs_decel and jerk is None:
                raise InfeasibleError(str(exc)) from exc
            r *= options.r_backoff
            backoffs += 1
            if r < options.r_min:
                raise InfeasibleError(
                    f"cannot slow down for the corner at way-point {k} "
                    f"({px:.3f}, {py:.3f}) from {state.v_a:.3f} m/s, even with r = "
                    f"{options.r_min:g} m",
                    field="points",
                ) from exc
            continue
        break
    speed = (LazyProfile(constant_speed, (1.0, sd_c), 1.0 / sd_c) if ctx.lazy
             else constant_speed(1.0, sd_c))
    curve_seg = TimedSegment(curve, speed, 0.0, k + 1, corner_r=r,
                             limit=cap.limit if cap is not None else None)
    state.a = (jj_x, jj_y)
    state.v_a = v_c
    info = {
        "index": k,
        "type": "curve",
        "r": r,
        "backoffs": backoffs,
        "v_junction": v_c,
        "sd_c": sd_c,
        "sd_kin": cs.sd_kin,
        "sd_boundary": cs.sd_boundary,
        "sd_dyn": cs.sd_dyn,
        "sd_paper": cs.sd_paper,
        "spline_correction": cs.spline_correction,
        "limited_by": _limiter(sd_c, v_i / d0, v_j / d0, cs),
    }
    if cap is not None:
        info["clearance_backoffs"] = clear_backoffs
        if cap.limit is not None and math.isclose(sd_c, cap.top / cap.fmax, rel_tol=1e-12):
            info["limited_by"] = "unknown space"
    return line_segs, curve_seg, info


def _limiter(sd_c: float, sd_i: float, sd_j: float, cs: Any) -> str:
    """Which bound sets sd_c: the first within 1e-12 relative of it (math.isclose's test
    written out, no infinity close to a number: one per corner)."""
    for name, value in (
        ("incoming line", sd_i),
        ("outgoing line", sd_j),
        ("kinematic", cs.sd_kin),
        ("dynamic", min(cs.sd_boundary, cs.sd_dyn)),
    ):
        big = abs(value)  # max(abs(sd_c), abs(value)), written out
        if not big > abs(sd_c):
            big = abs(sd_c)
        if sd_c == value or abs(sd_c - value) <= 1e-12 * big < math.inf:
            return name
    return "spline check"
