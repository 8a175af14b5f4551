"""Choosing the path too: a corner distance r per corner that minimises the total time.

The corner distance r (with m) decides how tight each curve is, and a tight curve is slow;
a wide one is faster but strays further from the way-point polyline.  Every corner's curve
is eq. 8 scaled by r, so its largest distance from the polyline is r * g(turn, m), with g
the deviation of the unit corner; a bound ``max_deviation`` therefore caps r at
max_deviation / g.  Within that cap (and the room between neighbouring way-points), a
coordinate search over each corner's r on a geometric grid keeps the fastest plan.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .api import Planner
from .occupancy import OccupancyGrid
from .options import PlanOptions, StartState
from .path import Bezier5
from .trajectory import Trajectory

_S = np.linspace(0.0, 1.0, 801)


def unit_deviation(turn: float, m: int) -> float:
    """Largest distance of the r = 1 corner curve from the two lines it joins."""
    u = np.array([1.0, 0.0])
    v = np.array([math.cos(turn), math.sin(turn)])
    pts = Bezier5.corner(-u, np.zeros(2), v, m).position(_S)
    # Distance to the incoming line (the x axis up to the apex) and to the outgoing ray.
    d_in = np.where(pts[:, 0] <= 0.0, np.abs(pts[:, 1]), np.hypot(pts[:, 0], pts[:, 1]))
    along = pts @ v
    d_out = np.where(
        along >= 0.0, np.abs(pts[:, 0] * v[1] - pts[:, 1] * v[0]), np.hypot(*pts.T)
    )
    return float(np.max(np.minimum(d_in, d_out)))


@dataclass(frozen=True)
class CornerChoice:
    """The fastest plan found, the baseline it is compared with, and what was chosen.

    The baseline is the default r of every corner, reduced where it would break the
    deviation bound: the plan a user would get for the same bound without the search.
    """

    trajectory: Trajectory
    baseline: Trajectory
    radii: tuple[float | None, ...]
    time_saved: float  # [s] baseline.duration - trajectory.duration
    plans_tried: int


def plan_fastest_corners(
    planner: Planner,
    start: StartState,
    points: Sequence[Sequence[float]] | np.ndarray,
    options: PlanOptions | None = None,
    *,
    max_deviation: float,
    candidates: int = 7,
    sweeps: int = 2,
    occupancy: OccupancyGrid | None = None,
) -> CornerChoice:
    """Per-corner r minimising the duration with every curve within ``max_deviation`` [m]
    of the way-point polyline (on the map ``occupancy``, when given: its clearance may
    lower each tried r, :meth:`Planner.plan`)."""
    if not (math.isfinite(max_deviation) and max_deviation > 0.0):
        raise ValueError("max_deviation must be a finite number > 0")
    options = options or PlanOptions()
    default = planner.plan(start, points, options, occupancy=occupancy)
    route = np.asarray(default.info["route"], dtype=float)
    corners = {c["index"]: c for c in default.info["corners"] if c["type"] == "curve"}
    n_targets = len(route) - 1
    radii: list[float | None] = [None] * n_targets
    upper: dict[int, float] = {}
    for k in corners:
        a, p, q = route[k], route[k + 1], route[k + 2]
        turn = math.atan2(
            (p - a)[0] * (q - p)[1] - (p - a)[1] * (q - p)[0], float(np.dot(p - a, q - p))
        )
        room = 0.5 * min(np.hypot(*(p - a)), np.hypot(*(q - p)))
        upper[k] = min(room, max_deviation / unit_deviation(abs(turn), options.m))
        radii[k] = min(corners[k]["r"], upper[k])
    baseline = (planner.plan(start, points, options, radii=radii, occupancy=occupancy)
                if corners else default)
    best = baseline
    tried = 2
    for _ in range(sweeps):
        improved = False
        for k in corners:
            hi = upper[k]
            for r in hi * np.geomspace(0.05, 1.0, candidates):
                trial = list(radii)
                trial[k] = float(r)
                try:
                    traj = planner.plan(start, points, options, radii=trial,
                                        occupancy=occupancy)
                except ValueError:  # an infeasible corner distance: skip it
                    continue
                tried += 1
                if traj.duration < best.duration * (1.0 - 1e-9):
                    best, radii, improved = traj, trial, True
        if not improved:
            break
    return CornerChoice(best, baseline, tuple(radii), baseline.duration - best.duration, tried)
