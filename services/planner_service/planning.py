"""Planning one goal of a robot: the core's ``plan`` from its measured pose when it is at
rest, or ``replan`` from the plan it follows, switching a lead ahead of its sim clock so that
the wheel speeds do not jump and the new references arrive in time (docs/WIRE.md, "Start
times").  No Zenoh here: the service installs and streams the result.
"""

from __future__ import annotations

import logging
import math
import time
import traceback
from dataclasses import dataclass
from typing import Any

from twr import planner
from twr.planner.errors import PlannerError, WaypointError
from twr.planner.occupancy import OccupancyGrid
from twr.services.wire.goals import Goal

from .clock import MeasuredState
from .errors import RequestError
from .lead import MAX_LEAD, LeadEstimator
from .settings import Settings
from .streaming import ActivePlan

AT_START = 1e-3  # [m] leading way-points this close to an idle robot are dropped
LATE_RETRIES = 3  # replans from a later switch when planning outlasted the lead


@dataclass(frozen=True)
class Planned:
    """A goal's plan, before it is installed."""

    traj: Any  # planner.Trajectory
    t0: float  # sim time of its start; nan for a robot at rest: it starts once installed
    replaces: str | None  # plan_id of the plan it replaces from t0


def plan_goal(core: planner.Planner, goal: Goal, state: MeasuredState,
              current: ActivePlan | None, now: float, settings: Settings,
              leads: LeadEstimator, log: logging.Logger,
              occupancy: OccupancyGrid | None = None) -> Planned:
    """Plan ``goal`` for a robot whose newest state is ``state`` (its sim clock at ``now``)
    and that follows ``current`` (None: at rest), on the robot's map ``occupancy`` (None:
    no map).

    A moving robot is replanned from ``current`` at the first sample of its grid a lead
    (:meth:`LeadEstimator.lead`) after ``now``; when ``current`` ends before that, the plan
    starts from the measured pose.  Raises :class:`RequestError`: ``plan_rejected`` for an
    error of the core and for a plan longer than ``settings.max_duration``,
    ``internal_error`` for anything else (logged with the inputs)."""
    dt = settings.dt
    began = time.monotonic()
    opts = goal.options()
    points = [list(p) for p in goal.points]
    replaces = None
    t_rel = 0.0
    if current is not None:
        # The lead is wall time (transit, planning); the sim clock runs time_scale faster.
        lead = leads.lead(time.monotonic()) * state.time_scale
        k_sw = math.ceil((now + lead - current.t0) / dt - 1e-9)
        t_rel = max(k_sw, 0) * dt
        if t_rel >= current.traj.duration:
            current = None  # finished: plan from the measured pose
    try:
        if current is not None:
            traj, t_rel = replan_in_time(core, current, t_rel, points, opts, goal.append, state,
                                         leads, dt, occupancy)
            t0 = current.t0 + t_rel
            replaces = current.plan_id
        else:
            x, y, yaw = state.pose
            # Way-points within the measurement noise of the robot are where it is
            # (a goal 1e-6 m away must not make it turn towards the noise).
            while points and math.hypot(points[0][0] - x, points[0][1] - y) < AT_START:
                points.pop(0)
            if not points:
                raise WaypointError(
                    f"points: every way-point is within {AT_START * 1e3:g} mm of the "
                    "robot's position: nothing to do", field="points")
            start = planner.StartState(position=(x, y), heading=yaw, speed=0.0)
            traj = core.plan(start, points, opts, occupancy=occupancy)
            t0 = math.nan  # a robot at rest can start at any time: set at install
    except PlannerError as exc:
        raise RequestError(
            getattr(exc, "code", "planner_error"), str(exc),
            getattr(exc, "field", None), "plan_rejected", details=exc.details,
        ) from exc
    except Exception as exc:
        log.error(
            "planner core failed (%s; points=%s, opts=%s, t_switch=%s, "
            "current plan=%s, its start=%s, its waypoints=%s):\n%s",
            "replan" if current is not None else "plan", points, opts,
            t_rel if current is not None else None,
            current.plan_id if current is not None else None,
            _safe(lambda: current.traj.state_at(0.0)) if current else state.pose,
            _safe(lambda: current.traj.waypoints) if current else None,
            traceback.format_exc(),
        )
        raise RequestError(
            "internal_error", f"internal error in the planner: "
            f"{type(exc).__name__}: {exc}", None,
        ) from exc
    leads.planned_in(time.monotonic() - began)
    if not traj.duration <= settings.max_duration:
        raise RequestError(
            "plan_too_long",
            f"points: the plan would last {float(traj.duration):.1f} s, more than the "
            f"limit of {settings.max_duration:g} s (split the goal)", "points", "plan_rejected",
        )
    return Planned(traj, t0, replaces)


def replan_in_time(core: planner.Planner, current: ActivePlan, t_rel: float,
                   points: list[list[float]], opts: planner.PlanOptions, append: bool,
                   state: MeasuredState, leads: LeadEstimator, dt: float,
                   occupancy: OccupancyGrid | None = None) -> tuple[Any, float]:
    """``core.replan`` of ``current`` from its time ``t_rel``; returns the trajectory and the
    switch time it was planned from.

    A replan that took longer than the lead allowed for (a spike: the lead follows recent
    planning times) would start late: it is planned again from a later switch
    (:func:`later_switch`), at most LATE_RETRIES times, until the start is far enough
    ahead."""
    tic = time.monotonic()
    traj = core.replan(current.traj, t_rel, points, opts, append=append, occupancy=occupancy)
    for _ in range(LATE_RETRIES):
        later = later_switch(current, t_rel, min(time.monotonic() - tic, MAX_LEAD), state,
                             leads, dt)
        if later is None:
            break
        t_rel, tic = later, time.monotonic()
        traj = core.replan(current.traj, t_rel, points, opts, append=append,
                           occupancy=occupancy)
    return traj, t_rel


def later_switch(current: ActivePlan, t_rel: float, took: float, state: MeasuredState,
                 leads: LeadEstimator, dt: float) -> float | None:
    """The switch (``current``'s time, on its grid) of a replan planned again because the
    one from ``t_rel`` took ``took`` s: later than the earliest start now (the sim clock plus
    the lead after planning) by ``took`` again, as the next try may take as long (usually
    less: the planner caches its corners).  None when ``t_rel`` is still ahead of that
    earliest start, or when ``current`` ends before the later switch."""
    scale = state.time_scale  # wall seconds -> sim seconds
    earliest = state.sim_now(time.time()) + leads.lead(time.monotonic(), planning=False) * scale
    if current.t0 + t_rel >= earliest:
        return None
    k_late = math.ceil((earliest + took * scale - current.t0) / dt - 1e-9)
    if k_late * dt >= current.traj.duration:
        return None
    return k_late * dt


def _safe(fn: Any) -> Any:
    try:
        return fn()
    except Exception as exc:
        return f"<{type(exc).__name__}>"
