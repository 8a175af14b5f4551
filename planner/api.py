"""The planner's entry points: :class:`Planner` (reuse it: it precomputes the robot's
constants) and the functions :func:`plan`, :func:`replan`, :func:`stop`, which reuse one
Planner per robot (:func:`planner_for`)."""

from __future__ import annotations

import functools
import math
import threading
import time
import weakref
from collections.abc import Sequence

import numpy as np

from .algorithm1 import V_EPS, fold, rotation_units
from .braking import brake
from .clearance import Clearance
from .curve_speed import CurveSpeedCache
from .errors import InfeasibleError, PathParameterError, PlannerError, WaypointError
from .jerk_ramps import LineBounds
from .model import DiffDriveModel
from .occupancy import OccupancyGrid
from .optimal import DEFAULT_SETTINGS, RetimeCache
from .options import DEFAULT_R, PlanOptions, StartState
from .path import Bezier5, Line, Rotation
from .profile import PhaseProfile
from .reuse import PlanRecord, Runs, shift_segment
from .robot import RobotParams
from .segment_limits import line_limits
from .speed_cap import FreeSpace
from .timed_segment import SegmentChain, TimedSegment
from .timing_laws import TIMING_LAWS
from .trajectory import Trajectory
from .waypoints import (
    MAX_COORDINATE,
    MERGE_DISTANCE,
    merge_repeated,
    turn_angle,
    validate_points,
)

COLLINEAR_EPS = 1e-9  # [rad] turns smaller than this need no curve
AHEAD_EPS = 1e-6  # [rad] a moving robot "faces" a point within this angle
# [m] a replaced plan's turn point is on the robot's line within this distance of it (the
# robot's pose is sampled on that line: it is off by rounding only)
HOLD_OFFSET = 1e-6


class Planner:
    """Plans for one robot; construct once, call many times (thread-safe; its caches are its
    only state).

    A replan reuses what planning the trajectory it replaces computed, where the change
    cannot reach (:mod:`planner.reuse`): the result is the same as without reuse, and its
    cost depends on the change, not on the length of the path.  The records are kept per
    trajectory (weakly: a record goes with its trajectory); ``reuse=False`` keeps none."""

    def __init__(self, robot: RobotParams, reuse: bool = True) -> None:
        self.robot = robot
        # Plans use each limit less its reserve (robot.reserve, the feedback's share); the
        # trajectories' own model has the full limits, so their metrics are against those.
        self.model = DiffDriveModel(robot.for_planning())
        self.full_model = DiffDriveModel(robot)
        self.line_limits = line_limits(self.model)
        self.line_bounds = LineBounds.of(self.line_limits)
        self.rotation_units = rotation_units(self.model)
        self.curve_cache = CurveSpeedCache(self.model)
        self.curve_cache.warm()
        self.retime_cache = RetimeCache(self.model)
        self.retime_cache.warm(DEFAULT_SETTINGS)
        from . import fold_kernels, route_kernels  # (loaded now, not at the first plan)

        route_kernels.warm()
        fold_kernels.warm()
        self.reuse = reuse
        self._records: weakref.WeakKeyDictionary[Trajectory, PlanRecord] = (
            weakref.WeakKeyDictionary())
        self._records_lock = threading.Lock()

    def _remember(self, traj: Trajectory, record: PlanRecord | None) -> Trajectory:
        if record is not None and self.reuse:
            with self._records_lock:
                self._records[traj] = record
        return traj

    def record_of(self, traj: Trajectory) -> PlanRecord | None:
        """What a replan of ``traj`` may reuse (None: it was not planned here, or reuse is
        off)."""
        with self._records_lock:
            return self._records.get(traj)

    # ------------------------------------------------------------------ plan
    def plan(
        self,
        start: StartState,
        points: Sequence[Sequence[float]] | np.ndarray,
        options: PlanOptions | None = None,
        *,
        radii: Sequence[float | None] | None = None,
        occupancy: OccupancyGrid | None = None,
    ) -> Trajectory:
        """Trajectory from ``start`` through ``points`` (the last is the goal).

        ``radii`` optionally sets the corner distance r per corner of the route (the
        way-points as in ``info["route"][1:]``; None keeps the default), see
        :mod:`planner.corners`.  ``occupancy``: a map the plan keeps clearance on (the
        robot's footprint plus ``options.inflation``, :mod:`planner.clearance`) and whose
        unknown space it slows down for (:mod:`planner.speed_cap`); None: no map.
        """
        t0 = time.perf_counter()
        options = options or PlanOptions()
        options.validate()
        segs, info, pts, record = self._segments(start, validate_points(points), options,
                                                 radii, occupancy)
        traj = Trajectory(
            self.robot,
            _chained([], segs),
            pts,
            options.mode,
            time.perf_counter() - t0,
            info,
            self.full_model,
        )
        return self._remember(traj, record)

    def _segments(
        self,
        start: StartState,
        pts: np.ndarray,
        options: PlanOptions,
        radii: Sequence[float | None] | None = None,
        occupancy: OccupancyGrid | None = None,
        previous: PlanRecord | None = None,
        hold: np.ndarray | None = None,
    ) -> tuple[Sequence[TimedSegment], dict, np.ndarray, PlanRecord]:
        """The timed segments (not yet chained) of a plan from ``start`` through the
        validated ``pts`` with validated ``options``; also its info, the points and its
        record (what a replan may reuse).  On a map the route (start, way-points, inserted
        corners and the lines between them) is checked first: every line of the path lies
        on it.  ``previous``: the record of the plan being replaced; it is used only where
        it was made with the same options and map (the result is the same either way).
        ``hold``: the turn point the plan being replaced put on the robot's current line
        (:meth:`_insert_moving_corner`, :func:`_held_turn`)."""
        start.validate()
        top = self.line_limits.v_max
        for name, value in (("start.speed", start.speed), ("v_final", options.v_final)):
            if value > top * (1.0 + 1e-9):
                raise PathParameterError(
                    f"{name} = {value:g} m/s is above the robot's top speed on a line for "
                    f"plans ({top:.4g} m/s: its wheel speed limit less the "
                    f"{100 * self.robot.reserve.wheel_speed:g} % reserve)",
                    field=name,
                )
        route, turn = self._route(np.asarray(start.position, dtype=float), start, pts, options,
                                  hold)
        space = None
        if occupancy is not None:
            clearance = Clearance.of(occupancy, self.robot.footprint, options.inflation)
            clearance.check_route(route, pts)
            lim = self.line_limits
            # a: braking on a line as planner.braking does (eq. 23-2 at the final speed 0)
            space = FreeSpace(clearance, lim.decel(0.0), min(options.creep_speed, lim.v_max),
                              lim.v_max)
        law = TIMING_LAWS[options.mode]
        key = (options, occupancy)
        if previous is not None and not (previous.key[0] == options
                                         and previous.key[1] is occupancy):
            previous = None
        segs, info, trace = fold(
            self.model,
            route[0],
            start.heading,
            start.speed,
            route[1:],
            options,
            self.line_limits,
            law.corner_speeds(self, options),
            radii,
            space,
            previous.fold if previous is not None else None,
            self.rotation_units,
        )
        timed = law.retime(self, segs, start.speed, options,
                           previous.retime if previous is not None else None, trace.taken)
        beyond = info.pop("stop_beyond_tvp", None)
        if beyond is not None and timed.mode_used != "optimal":
            # (the fold's final line brakes harder than its TVP may: no fallback to it)
            raise InfeasibleError(beyond, field="points")
        route.setflags(write=False)  # (a new array: kept as it is, not as a list)
        info["route"] = route
        if turn is not None:
            info["turn_point"] = [float(turn[0]), float(turn[1])]
        info["mode_used"] = timed.mode_used
        info["fallback"] = timed.fallback
        if space is not None:
            info["map"] = {
                "footprint_radius": space.clearance.footprint,
                "inflation": space.clearance.inflation,
                "creep_speed": space.creep,
                "braking": space.brake,
                "limited_segments": sum(s.limit is not None for s in segs),
            }
        return timed.segments, info, pts, PlanRecord(key, trace, timed.trace)

    def _route(
        self, p0: np.ndarray, start: StartState, pts: np.ndarray, options: PlanOptions,
        hold: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Start + targets: repeats merged, final-heading and moving-start corners inserted,
        collinear pass-through points dropped; and the moving start's corner (None: none)."""
        # (pts are validated, repeats merged: only the first may repeat the start)
        first = pts[0]
        same = math.hypot(float(first[0] - p0[0]), float(first[1] - p0[1])) <= MERGE_DISTANCE
        route = np.vstack((p0, pts[1:] if same else pts))
        # A leading way-point closer to the start than the smallest corner (a route that
        # begins where the robot already is) would need a corner no r fits: it is reached.
        while len(route) > 2 and math.hypot(*(route[1] - route[0])) < options.r_min:
            route = np.delete(route, 1, axis=0)
        if len(route) < 2:
            raise WaypointError(
                "fewer than two distinct points: the goal is where the robot already is",
                field="points",
            )
        if options.final_heading is not None:
            route = self._insert_approach(route, options)
        turn = None
        if start.speed > V_EPS and start.heading is not None:
            # Without a heading the robot faces the first way-point (StartState): no corner.
            route, turn = self._insert_moving_corner(route, start, options, hold)
        return _drop_collinear(route), turn

    def _insert_approach(self, route: np.ndarray, options: PlanOptions) -> np.ndarray:
        """Fig. 4(b)'s p3: a way-point behind the goal along the final heading."""
        h = float(options.final_heading)
        goal = route[-1]
        last = goal - route[-2]
        if abs(math.remainder(math.atan2(last[1], last[0]) - h, 2 * math.pi)) <= COLLINEAR_EPS:
            return route
        # Room for the corner before p3 and, with v_final > 0, for speeding up to it.
        ramp = options.v_final**2 / (2.0 * self.line_limits.accel)
        dist = options.approach_distance or 2.0 * (options.r or DEFAULT_R) + 2.0 * ramp
        p3 = goal - dist * np.array([math.cos(h), math.sin(h)])
        field = "approach_distance" if options.approach_distance else "r"
        _inside_workspace(p3, field, getattr(options, field), "the final heading's approach")
        return merge_repeated(np.vstack((route[:-1], p3, goal)))

    def _insert_moving_corner(
        self, route: np.ndarray, start: StartState, options: PlanOptions,
        hold: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """A moving robot cannot turn on the spot: unless it already faces the first target,
        the first corner goes on its current line, far enough ahead to slow down for it: at
        least its stopping distance ``b``, at most ``b + r``.  At ``b + r`` unless ``hold``
        (in a replan: the corner the replaced plan put so, the robot still on the line to
        it) lies ahead on the line at most that far: then there, or at ``b`` if it is
        nearer (the replaced plan brakes harder than the fold's ramps: optimal mode).  A
        corner put ``b + r`` ahead anew at each replan would run ahead of a robot replanned
        more often than it takes to cover r: its line would speed it up again each time, and
        it would never reach the corner (a goal behind it, resent a few times a second,
        never turned it round).  Returns the route and the corner (None: none needed)."""
        h = float(start.heading)
        d = route[1] - route[0]
        if abs(math.remainder(math.atan2(d[1], d[0]) - h, 2 * math.pi)) <= AHEAD_EPS:
            return route, None
        stopping = self.line_limits.stopping_distance(start.speed)
        ahead = stopping + (options.r or DEFAULT_R)
        u = np.array([math.cos(h), math.sin(h)])
        corner = route[0] + ahead * u
        _inside_workspace(corner, "r", options.r, "the moving start's first corner")
        if hold is not None:
            dx, dy = float(hold[0] - route[0][0]), float(hold[1] - route[0][1])
            along, off = dx * u[0] + dy * u[1], abs(dx * u[1] - dy * u[0])
            if off <= HOLD_OFFSET and 0.0 < along <= ahead:
                # (the point itself: the same route point as the replaced plan's)
                corner = hold if along >= stopping else route[0] + stopping * u
        return np.vstack((route[0], corner, route[1:])), corner

    # ------------------------------------------------------------------ replan
    def replan(
        self,
        current: Trajectory,
        t: float,
        points: Sequence[Sequence[float]] | np.ndarray,
        options: PlanOptions | None = None,
        append: bool = False,
        *,
        occupancy: OccupancyGrid | None = None,
    ) -> Trajectory:
        """New plan from ``current``'s state at its time ``t``; time 0 of the result is t.

        Rule for a way-point that arrives mid-curve (or mid-rotation): the committed curve is
        finished at its constant pseudovelocity and the new plan starts where it ends, on the
        line that follows it; the result begins with the rest of that curve, so it is
        curvature continuous and feasible from the current state.  With ``append`` the new
        points come after the way-points ``current`` still had to pass.  ``occupancy`` as in
        :meth:`plan` (the rest of a committed curve is not checked again).
        """
        t0 = time.perf_counter()
        options = options or PlanOptions()
        options.validate()
        t = min(max(float(t), 0.0), current.duration)
        pts = validate_points(points)
        k = current.segment_index(t)
        seg = current.segments[k]
        prefix: list[TimedSegment] = []
        tau = t - seg.t_start
        if isinstance(seg.geometry, Bezier5 | Rotation) and tau < seg.duration - 1e-12:
            prefix.append(
                TimedSegment(
                    seg.geometry, seg.profile.truncated(tau), 0.0, seg.target, seg.corner_r
                )
            )
            t_branch = seg.t_end
        else:
            t_branch = t
        pos, heading, speed = current.state_at(t_branch)
        if append:
            # Fold targets are route[1:]: a segment heading to target k heads to route[k + 1].
            route = np.asarray(current.info.get("route", current.waypoints), dtype=float)
            target = current.segments[current.segment_index(t_branch)].target
            remaining = route[target + 1 :] if target >= 0 else route[1:]
            # Both parts are validated (the route is the current plan's own): only the
            # repeat at their junction is left to merge.
            pts = merge_repeated(np.vstack((remaining, pts))) if len(remaining) else pts
        start = StartState((float(pos[0]), float(pos[1])), heading, max(speed, 0.0))
        hold = _held_turn(current, t_branch)
        try:
            segs, info, pts, record = self._segments(start, pts, options, occupancy=occupancy,
                                                     previous=self.record_of(current),
                                                     hold=hold)
        except PlannerError:
            if hold is None:
                raise
            # No corner fits at the replaced plan's turn point (a sharper turn needs more
            # room to slow down for its curve): the default one, further ahead.
            segs, info, pts, record = self._segments(start, pts, options, occupancy=occupancy,
                                                     previous=self.record_of(current))
        info["replanned_at"] = t
        info["branch_at"] = t_branch
        traj = Trajectory(
            self.robot,
            _chained(prefix, segs),
            pts,
            options.mode,
            time.perf_counter() - t0,
            info,
            self.full_model,
        )
        return self._remember(traj, record)

    # ------------------------------------------------------------------ stop
    def stop(self, current: Trajectory, t: float) -> Trajectory:
        """Stop along ``current``'s path from its time ``t`` (time 0 of the result)."""
        t0 = time.perf_counter()
        out = brake(current, t, self.model)
        return Trajectory(
            out.robot,
            out.segments,
            out.waypoints,
            current.mode,
            time.perf_counter() - t0,
            out.info,
            self.full_model,
        )


def _inside_workspace(point: np.ndarray, field: str, value: float | None, what: str) -> None:
    """A point the planner puts on the route from an option (``field`` = ``value``) is held
    to the workspace limit of the way-points themselves (planner.waypoints.validate_points):
    beyond it the option is garbage, and the plan would run off the workspace (or, on a
    curve ~1e84 m across, divide by a speed that underflowed to zero)."""
    if not (abs(float(point[0])) <= MAX_COORDINATE and abs(float(point[1])) <= MAX_COORDINATE):
        raise PathParameterError(
            f"{field} = {value:.6g} m puts {what} at ({float(point[0]):.6g}, "
            f"{float(point[1]):.6g}), beyond the workspace limit of {MAX_COORDINATE:g} m",
            field=field,
        )


def _held_turn(current: Trajectory, t: float) -> np.ndarray | None:
    """The corner ``current`` put ahead of its moving start (``info["turn_point"]``) while
    it is still on the line to it at its time ``t``; None otherwise.  (Only that corner is
    held: a way-point or the goal ahead is where the replaced route turned or stopped, not
    a turn toward the new way-points, which a first replan puts at ``b + r``.)"""
    turn = current.info.get("turn_point")
    route = current.info.get("route")
    if turn is None or route is None:
        return None
    seg = current.segments[current.segment_index(t)]
    if not isinstance(seg.geometry, Line) or not 0 <= seg.target + 1 < len(route):
        return None
    end = route[seg.target + 1]
    if float(end[0]) != turn[0] or float(end[1]) != turn[1]:
        return None
    return np.array(turn, dtype=float)


def _chained(prefix: list[TimedSegment], segs: Sequence[TimedSegment]) -> SegmentChain:
    """``prefix`` then ``segs``, each starting where the previous one ends (as
    :func:`planner.timed_segment.chain_segments`; shared, not copied, when ``segs`` is a
    :class:`planner.reuse.Spliced`)."""
    if not prefix and hasattr(segs, "durations"):  # (a Spliced already: as it is)
        return SegmentChain(segs, segs.durations())  # type: ignore[arg-type]
    runs: Runs[TimedSegment] = Runs(shift_segment)
    runs.extend(prefix)
    if hasattr(segs, "part"):
        runs.add(segs, 0, len(segs), 0)  # type: ignore[arg-type]
    else:
        runs.extend(segs)
    items = runs.build()
    return SegmentChain(items, items.durations())


def _drop_collinear(route: np.ndarray) -> np.ndarray:
    """Remove interior points where the path goes straight on."""
    from . import route_kernels  # (numba: loaded when a Planner is made, not at import)

    if len(route) > 2 and route_kernels.turns_clear(route, COLLINEAR_EPS + 1e-15):
        # Every turn at once (the same products as turn_angle's, compiled), with a margin
        # for atan2's last bits: where none is near the threshold, none is dropped and the
        # loop below would keep every point.
        return route.copy()
    pts = route.tolist()  # (plain floats: the same doubles, no numpy call per point)
    keep = [pts[0]]
    for i in range(1, len(pts) - 1):
        if abs(turn_angle(keep[-1], pts[i], pts[i + 1])) > COLLINEAR_EPS:
            keep.append(pts[i])
    keep.append(pts[-1])
    return np.array(keep)


# ---------------------------------------------------------------------- functions
@functools.lru_cache(maxsize=16)
def planner_for(robot: RobotParams) -> Planner:
    """The one :class:`Planner` of ``robot`` that the functions below reuse (its constants,
    curve caches and warmed kernels are made once per robot, not per call)."""
    return Planner(robot)


def plan(
    robot: RobotParams,
    start: StartState,
    points: Sequence[Sequence[float]] | np.ndarray,
    options: PlanOptions | None = None,
) -> Trajectory:
    """See :meth:`Planner.plan` (on :func:`planner_for` ``(robot)``)."""
    return planner_for(robot).plan(start, points, options)


def replan(
    current: Trajectory,
    t: float,
    points: Sequence[Sequence[float]] | np.ndarray,
    options: PlanOptions | None = None,
    append: bool = False,
) -> Trajectory:
    """See :meth:`Planner.replan` (on the Planner of ``current``'s robot)."""
    return planner_for(current.robot).replan(current, t, points, options, append)


def stop(current: Trajectory, t: float) -> Trajectory:
    """See :meth:`Planner.stop` (on the Planner of ``current``'s robot)."""
    return planner_for(current.robot).stop(current, t)


__all__ = ["Planner", "PhaseProfile", "plan", "planner_for", "replan", "stop"]
