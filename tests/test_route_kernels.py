"""The compiled route checks (planner/route_kernels.py) against plain-Python recomputations
of what they replace: validating and merging a long route's points, and the planner's test
for collinear pass-through points."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twr.planner import WaypointError
from twr.planner.api import COLLINEAR_EPS, _drop_collinear
from twr.planner.waypoints import MAX_COORDINATE, MERGE_DISTANCE, validate_points


def _merged(points: list[list[float]]) -> list[list[float]]:
    """Consecutive repeats dropped (a point within MERGE_DISTANCE of the one before it)."""
    return [p for i, p in enumerate(points)
            if i == 0 or math.hypot(p[0] - points[i - 1][0], p[1] - points[i - 1][1])
            > MERGE_DISTANCE]


def _without_collinear(route: list[list[float]]) -> list[list[float]]:
    keep = [route[0]]
    for i in range(1, len(route) - 1):
        a, b, c = keep[-1], route[i], route[i + 1]
        ux, uy, wx, wy = b[0] - a[0], b[1] - a[1], c[0] - b[0], c[1] - b[1]
        if abs(math.atan2(ux * wy - uy * wx, ux * wx + uy * wy)) > COLLINEAR_EPS:
            keep.append(b)
    return [*keep, route[-1]]


@pytest.mark.parametrize("seed", range(6))
def test_long_routes_are_validated_and_merged_as_point_by_point(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = np.cumsum(rng.uniform(-1.0, 1.0, (int(rng.integers(33, 600)), 2)), axis=0)
    for i in rng.integers(1, len(pts), int(rng.integers(0, 5))).tolist():  # repeats
        pts[i] = pts[i - 1] + rng.uniform(-0.4, 0.4, 2) * MERGE_DISTANCE
    got = validate_points(pts)
    assert got.tolist() == _merged(pts.tolist())
    assert got is not pts and not np.shares_memory(got, pts)
    view = np.repeat(pts, 2, axis=1)[:, ::2]  # (not contiguous: the same points)
    assert validate_points(view).tolist() == got.tolist()
    pts.setflags(write=False)
    again = validate_points(pts)
    assert again.tolist() == got.tolist() and again.flags.writeable


@pytest.mark.parametrize("bad, message", [
    (float("nan"), r"points\[40\]\[1\] must be finite"),
    (-float("inf"), r"points\[40\]\[1\] must be finite"),
    (2 * MAX_COORDINATE, r"points\[40\]\[1\] = 2e\+06 m is beyond the workspace limit"),
])
def test_a_bad_point_of_a_long_route_is_named(bad: float, message: str) -> None:
    pts = np.cumsum(np.ones((50, 2)), axis=0)
    pts[40, 1] = bad
    with pytest.raises(WaypointError, match=message) as err:
        validate_points(pts)
    assert err.value.field == "points"


@pytest.mark.parametrize("seed", range(8))
def test_collinear_points_are_dropped_as_point_by_point(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 300))
    route = np.cumsum(rng.uniform(0.2, 1.0, (n, 2)) * rng.choice([-1.0, 1.0], (n, 2)), axis=0)
    # Points on the line through their neighbours, or turned by about the threshold.
    for i in rng.integers(1, n - 1, int(rng.integers(0, 4))).tolist() if n > 2 else []:
        t = rng.uniform(0.2, 0.8)
        route[i] = (1 - t) * route[i - 1] + t * route[i + 1]
        if rng.uniform() < 0.5:
            d = route[i + 1] - route[i - 1]
            route[i] += rng.choice([0.5, 2.0]) * COLLINEAR_EPS * np.array([-d[1], d[0]]) * t
    got = _drop_collinear(route)
    assert got.tolist() == _without_collinear(route.tolist())
    assert not np.shares_memory(got, route)


def test_route_kernels_are_compiled_once() -> None:
    """Short and long routes, lists and arrays, contiguous or not, plans and replans: one
    compiled signature per check (another would be compiled in the middle of a plan)."""
    from twr.planner import Planner, PlanOptions, StartState, load_robot, route_kernels

    planner = Planner(load_robot())
    rng = np.random.default_rng(2)
    long = np.cumsum(rng.uniform(0.3, 1.0, (40, 2)), axis=0)
    frozen = long.copy()
    frozen.setflags(write=False)  # (a trajectory's route: read-only)
    for pts in ([[0.5, 0.0], [0.5, 0.5], [1.0, 0.5]], long, np.repeat(long, 2, axis=1)[:, ::2],
                long.tolist(), frozen):
        traj = planner.plan(StartState(), pts, PlanOptions(mode="optimal"))
        planner.replan(traj, 0.3 * traj.duration, np.asarray(pts)[min(3, len(pts) - 1):])
        validate_points(pts)
    if not hasattr(route_kernels.turns_clear, "signatures"):
        pytest.skip("numba is not installed: the checks run as plain Python")
    assert len(route_kernels.turns_clear.signatures) == 1
    assert len(route_kernels.points_status.signatures) == 1
