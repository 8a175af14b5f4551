"""The navigator's decisions, pure (no Zenoh, no clock of its own): destinations, scans,
states and prior maps in; "send these way-points to the planner", "stop" and events out.

Times are the simulation's (the ``t`` of states and scans), so that a faster or slower
simulation makes the same decisions.  One navigation at a time per robot:

1. A destination (``twr/<robot>/goal``) is checked against the map: off the grid
   (``outside_map``, field ``x`` or ``y``), in or within the footprint of an occupied cell
   (``goal_in_obstacle``, field ``goal``), no route to it (``no_route``, field ``goal``):
   a ``navigation_failed`` event with the error body, and a stop.
2. Otherwise a route (:mod:`routing`) goes to the planner as way-points from the robot's
   position (the planner takes the start itself: a robot that moves replans from its moving
   state, the paper's Case I), with the destination's heading, and a ``route_planned``
   event says why (``new``, ``blocked``, ``shorter``, ``rejected``), how long routing took
   and what was sent.
3. Each scan updates the map (:mod:`mapping`).  When the trinary map changed, the rest of
   the route (from the robot on) is checked; one that now crosses an impassable cell is
   routed again.  Every ``improve_period`` the route is searched again anyway and sent when
   it is at least ``improve_gain`` cheaper than the rest of the current one (a door that
   turned out open).  Two routes are never sent less than ``min_period`` apart, nor while
   the robot turns in place (it waits until it drives).
4. The robot within ``tolerance`` of the destination and at rest: ``navigation_reached``.
   A planner that refuses the way-points (the shell reports the reply) is given a new route
   at once, up to ``max_rejections`` times in a row; then ``navigation_failed`` and a stop.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from twr.planner.occupancy import OccupancyGrid
from twr.planner.robot import load_robot
from twr.services.wire.codec import error_body
from twr.services.wire.destinations import Destination
from twr.services.wire.scans import Scan

from .mapping import LogOdds, Mapping
from .routing import CostGrid, RouteCosts, cost_grid, path_cost, route_cells, waypoints_of

__all__ = ["CoreSettings", "Event", "NavigatorCore", "SendWaypoints", "Stop"]

AT_REST = 0.02  # [m/s]
TURNING = 0.05  # [rad/s] with a speed below AT_REST: the robot turns in place


@functools.cache
def _default_footprint() -> float:
    """The default robot's footprint radius (its robot file is the one home of it)."""
    return load_robot().footprint


@dataclass(frozen=True)
class CoreSettings:
    """What the core decides with (lengths in metres, times in sim seconds; the footprint
    radius by default the default robot's)."""

    footprint: float = field(default_factory=_default_footprint)
    inflation: float = 0.2  # the route keeps this far from occupied cells
    resolution: float = 0.05  # of a grid without a prior
    extent: float = 20.0  # side of the square grid about the start without a prior
    tolerance: float = 0.1
    min_period: float = 0.5
    improve_period: float = 2.0
    improve_gain: float = 0.2
    max_rejections: int = 3
    costs: RouteCosts | None = None  # None: RouteCosts with ``inflation``
    logodds: LogOdds = field(default_factory=LogOdds)

    def route_costs(self) -> RouteCosts:
        return self.costs or RouteCosts(inflation=self.inflation)


@dataclass(frozen=True)
class SendWaypoints:
    """Put these way-points (the robot's position not included) to the planner."""

    points: list[list[float]]
    heading: float | None
    id: str


@dataclass(frozen=True)
class Stop:
    reason: str


@dataclass(frozen=True)
class Event:
    type: str
    body: dict[str, Any]


Action = SendWaypoints | Stop | Event


@dataclass
class _Navigation:
    dest: Destination
    route: np.ndarray | None = None  # the way-points sent, the robot's position first
    sent_t: float = -math.inf
    improve_t: float = -math.inf
    checked_version: int = -1
    rejections: int = 0
    routes: int = 0
    pending: str | None = None  # a reason to route again at the next chance
    started_t: float = 0.0


class NavigatorCore:
    """One robot's navigator (module docstring)."""

    def __init__(self, robot: str, settings: CoreSettings | None = None) -> None:
        self.robot = robot
        self.settings = settings or CoreSettings()
        self.mapping: Mapping | None = None
        self.pose: tuple[float, float, float] | None = None
        self.speed = 0.0
        self.omega = 0.0
        self.status = "idle"
        self.t = 0.0
        self.nav: _Navigation | None = None
        self.history: list[dict[str, Any]] = []  # every route sent (the plots')
        self._costs: CostGrid | None = None
        self._costs_version = -1
        self._goals = 0

    # ------------------------------------------------------------------ inputs
    def on_prior(self, grid: OccupancyGrid | None) -> list[Action]:
        """A prior map (``twr/<robot>/map``): the grid's geometry and first beliefs.  It
        replaces what was mapped so far; None (a delete) keeps the map as it is."""
        if grid is None:
            return []
        if abs(grid.origin[2]) > 1e-9:
            return [Event("error", {**error_body(
                "invalid_map", f"origin: the navigator takes maps whose origin yaw is 0 (its "
                f"routes are on axis-aligned cells), got {grid.origin[2]:g} rad", "origin"),
                "topic": "map"})]
        self.mapping = Mapping.from_prior(grid, self.settings.logodds)
        self._costs = None
        out: list[Action] = [Event("navigator_map", {"map": grid.describe(), "prior": True})]
        if self.nav is not None:
            self.nav.pending = self.nav.pending or "blocked"
            out += self._step()
        return out

    def on_state(self, state: dict[str, Any]) -> list[Action]:
        pose = state.get("pose")
        if not (isinstance(pose, list | tuple) and len(pose) == 3):
            return []
        self.pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        self.speed = abs(float(state.get("v") or 0.0))
        self.omega = abs(float(state.get("omega") or 0.0))
        self.status = str(state.get("status") or "idle")
        t = state.get("t")
        if isinstance(t, int | float) and math.isfinite(t):
            self.t = float(t)
        if self.mapping is None:
            s = self.settings
            self.mapping = Mapping.around(self.pose[:2], s.extent, s.resolution, s.logodds)
        return self._step()

    def on_scan(self, scan: Scan) -> list[Action]:
        if self.mapping is None:
            s = self.settings
            self.mapping = Mapping.around(scan.pose[:2], s.extent, s.resolution, s.logodds)
        self.mapping.integrate(scan)
        self.t = max(self.t, float(scan.t))
        return self._step()

    def on_goal(self, dest: Destination | None) -> list[Action]:
        """A new destination (None: cancel the navigation, and stop)."""
        out: list[Action] = []
        if self.nav is not None:
            out.append(Event("navigation_cancelled", {"goal": self._goal_body(self.nav.dest),
                                                      "reason": "replaced" if dest else
                                                      "requested"}))
        self.nav = None
        if dest is None:
            return [*out, Stop("cancelled")]
        self._goals += 1
        self.nav = _Navigation(dest, started_t=self.t)
        out.append(Event("navigation_started", {"goal": self._goal_body(dest)}))
        if self.pose is not None and self.mapping is not None:
            out += self._step()
        return out

    def on_plan_reply(self, ident: str, ok: bool, body: dict[str, Any]) -> list[Action]:
        """The planner's answer to a :class:`SendWaypoints` (``body`` its summary, or its
        error body)."""
        nav = self.nav
        if nav is None or not ident.startswith(self._id_prefix()):
            return []
        if ok:
            nav.rejections = 0
            return []
        err = body.get("error", {}) if isinstance(body, dict) else {}
        if err.get("code") == "invalid_waypoints" and self._near_goal():
            return self._step()  # nothing to do: the robot is there
        nav.rejections += 1
        if nav.rejections > self.settings.max_rejections:
            return self._fail("plan_rejected", "goal",
                              f"the planner refused {nav.rejections} routes in a row, the last "
                              f"with {err.get('code')}: {err.get('message')}")
        nav.pending = "rejected"
        nav.sent_t = -math.inf  # route again at once
        return self._step()

    def tick(self, t: float | None = None) -> list[Action]:
        """The periodic checks between scans (a sim time estimate, when states are slow)."""
        if t is not None:
            self.t = max(self.t, t)
        return self._step()

    # ------------------------------------------------------------------ decisions
    def _id_prefix(self) -> str:
        return f"nav-{self.robot}-{self._goals}-"

    @staticmethod
    def _goal_body(dest: Destination) -> dict[str, Any]:
        body: dict[str, Any] = {"x": dest.x, "y": dest.y, "theta": dest.theta}
        if dest.id is not None:
            body["id"] = dest.id
        return body

    def costs(self) -> CostGrid:
        """The cost grid of the current map (recomputed when the map changed)."""
        assert self.mapping is not None
        if self._costs is None or self._costs_version != self.mapping.version:
            m = self.mapping
            self._costs = cost_grid(m.occupied, m.unknown, m.resolution, m.frame.origin[:2],
                                    self.settings.route_costs())
            self._costs_version = m.version
        return self._costs

    def _tolerance(self) -> float:
        assert self.nav is not None
        return self.nav.dest.tolerance or self.settings.tolerance

    def _near_goal(self) -> bool:
        if self.nav is None or self.pose is None:
            return False
        d = self.nav.dest
        return math.hypot(self.pose[0] - d.x, self.pose[1] - d.y) <= self._tolerance()

    def _turning_in_place(self) -> bool:
        """A robot that turns in place (a plan's first rotation) is not given a new route
        until it drives: a rotation sweeps only the footprint's disc, so waiting is safe,
        and a route sent then starts millimetres from the robot, whose first curve paper
        mode would run at the speed of that short line from rest (docs/NAVIGATOR.md)."""
        return self.status == "tracking" and self.speed < AT_REST and self.omega > TURNING

    def _fail(self, code: str, fieldname: str, message: str,
              details: dict[str, Any] | None = None) -> list[Action]:
        assert self.nav is not None
        body = error_body(code, message, fieldname, details)
        body["goal"] = self._goal_body(self.nav.dest)
        self.nav = None
        return [Event("navigation_failed", body), Stop(code)]

    def _check_goal(self) -> list[Action] | None:
        """The destination's own errors (module docstring, 1.), None when it is fine."""
        assert self.nav is not None and self.mapping is not None
        d = self.nav.dest
        frame = self.mapping.frame
        u, v = frame.to_cells([[d.x, d.y]])[0]
        if not 0.0 <= u < frame.width or not 0.0 <= v < frame.height:
            lo = frame.to_world([[0.0, 0.0]])[0]
            hi = frame.to_world([[frame.width, frame.height]])[0]
            name = "x" if not 0.0 <= u < frame.width else "y"
            return self._fail("outside_map", name,
                              f"goal ({d.x:.3f}, {d.y:.3f}): {name} is outside the map "
                              f"(x in [{lo[0]:.3f}, {hi[0]:.3f}], y in [{lo[1]:.3f}, "
                              f"{hi[1]:.3f}])")
        costs = self.costs()
        cell = costs.cell(d.x, d.y)
        assert cell is not None
        if costs.distance[cell] < self.settings.footprint:
            return self._fail("goal_in_obstacle", "goal",
                              f"goal ({d.x:.3f}, {d.y:.3f}) is within the robot's footprint "
                              f"({self.settings.footprint:.3f} m) of an occupied cell "
                              f"({costs.distance[cell]:.3f} m away)")
        return None

    def _remaining(self) -> np.ndarray | None:
        """The rest of the route sent, from the robot's position on."""
        nav = self.nav
        if nav is None or nav.route is None or self.pose is None:
            return None
        pts = nav.route
        p = np.array(self.pose[:2])
        best, k = math.inf, 0
        for i in range(len(pts) - 1):
            a, b = pts[i], pts[i + 1]
            ab = b - a
            den = float(ab @ ab)
            s = 0.0 if den == 0.0 else min(1.0, max(0.0, float((p - a) @ ab) / den))
            dist = float(np.hypot(*(a + s * ab - p)))
            if dist < best:
                best, k = dist, i
        return np.vstack((p, pts[k + 1:]))

    def _route(self) -> tuple[np.ndarray, float, float] | None:
        """(way-points from the robot, cost, routing ms) on the current map, None: none."""
        assert self.nav is not None and self.pose is not None
        t0 = time.perf_counter()
        d = self.nav.dest
        start = self.pose[:2]
        costs = self.costs().with_escape(start, (d.x, d.y))
        a, b = costs.cell(*start), costs.cell(d.x, d.y)
        if a is None or b is None:
            return None
        found = route_cells(costs, a, b)
        if found is None:
            return None
        points = waypoints_of(costs, found[0], start, (d.x, d.y))
        cost = path_cost(costs, points)
        return points, cost, (time.perf_counter() - t0) * 1e3

    def _send(self, points: np.ndarray, cost: float, ms: float, reason: str) -> list[Action]:
        nav = self.nav
        assert nav is not None
        nav.route = points
        nav.sent_t = self.t
        nav.routes += 1
        nav.pending = None
        ident = f"{self._id_prefix()}{nav.routes}"
        sent = [[float(x), float(y)] for x, y in points[1:]]
        length = float(np.hypot(*np.diff(points, axis=0).T).sum())
        body = {"reason": reason, "routing_ms": round(ms, 3), "points": sent,
                "start": [float(points[0][0]), float(points[0][1])], "length": length,
                "cost": cost, "route": nav.routes, "id": ident,
                "map_version": self.mapping.version if self.mapping else None}
        self.history.append({"t": self.t, **body})
        return [SendWaypoints(sent, nav.dest.theta, ident), Event("route_planned", body)]

    def _step(self) -> list[Action]:
        nav = self.nav
        if nav is None or self.pose is None or self.mapping is None:
            return []
        s = self.settings
        if nav.route is None and nav.routes == 0:
            bad = self._check_goal()
            if bad is not None:
                return bad
        if self._near_goal() and self.speed < AT_REST and self.status != "tracking":
            d = nav.dest
            body = {"goal": self._goal_body(d), "routes": nav.routes,
                    "distance": math.hypot(self.pose[0] - d.x, self.pose[1] - d.y),
                    "duration": self.t - nav.started_t}
            self.nav = None
            return [Event("navigation_reached", body)]
        if nav.route is None:
            nav.pending = "new"
        version = self.mapping.version
        if nav.pending is None and version != nav.checked_version:
            nav.checked_version = version
            rest = self._remaining()
            if rest is not None and not math.isfinite(
                    path_cost(self.costs(), rest, skip=s.inflation)):
                nav.pending = "blocked"
        if self.t - nav.sent_t < s.min_period or self._turning_in_place():
            return []
        if nav.pending is not None:
            found = self._route()
            if found is None:
                if self.nav.routes == 0 or nav.pending == "blocked":
                    return self._fail("no_route", "goal",
                                      f"no route from ({self.pose[0]:.3f}, {self.pose[1]:.3f}) "
                                      f"to the goal ({nav.dest.x:.3f}, {nav.dest.y:.3f}) on "
                                      "the map known so far")
                return []
            return self._send(*found, reason=nav.pending)
        if self.t - nav.improve_t >= s.improve_period and not self._near_goal():
            nav.improve_t = self.t
            rest = self._remaining()
            found = self._route()
            if found is not None and rest is not None:
                old = path_cost(self.costs(), rest, skip=s.inflation)
                new = path_cost(self.costs(), found[0], skip=s.inflation)
                if new < (1.0 - s.improve_gain) * old:
                    return self._send(*found, reason="shorter")
        return []
