"""Compiled checks over the points of a long route (hundreds of way-points: a Nav2 path, a
replan's rest of the route), for :func:`planner.waypoints.validate_points` and the planner's
collinear test (:func:`planner.api._drop_collinear`).

In numpy each check is a handful of array expressions, a few microseconds of call overhead
apiece whatever the length; here one loop over the points, with the same floating-point
operations in the same order as the numpy expressions they replace (so the same decisions).
Loaded at a Planner's first use of them (numba is imported then), as
:mod:`planner.optimal_kernels` is.
"""

from __future__ import annotations

import math

import numpy as np

from .optimal_kernels import _JIT, njit

OK, MERGED, BAD = 0, 1, 2  # points_status: all kept, some repeats to merge, not valid


@njit(**_JIT)
def points_status(points: np.ndarray, max_abs: float, merge2: float, keep: np.ndarray
                  ) -> int:
    """BAD if a coordinate is not finite or beyond ``max_abs``; else ``keep[i]`` whether
    point i is kept (the first always; the others where their squared step from the point
    before exceeds ``merge2``) and MERGED if one is not, OK if all are."""
    n = points.shape[0]
    for i in range(n):
        for j in range(2):
            if not abs(points[i, j]) <= max_abs:  # (a NaN fails it too)
                return BAD
    status = OK
    keep[0] = True
    for i in range(1, n):
        dx = points[i, 0] - points[i - 1, 0]
        dy = points[i, 1] - points[i - 1, 1]
        keep[i] = dx * dx + dy * dy > merge2
        if not keep[i]:
            status = MERGED
    return status


@njit(**_JIT)
def turns_clear(route: np.ndarray, eps: float) -> bool:
    """Whether every interior point's turn |atan2(u x w, u . w)| (u, w: the steps into and
    out of it) exceeds ``eps`` (a caller keeps every point then)."""
    for i in range(1, route.shape[0] - 1):
        ux = route[i, 0] - route[i - 1, 0]
        uy = route[i, 1] - route[i - 1, 1]
        wx = route[i + 1, 0] - route[i, 0]
        wy = route[i + 1, 1] - route[i, 1]
        if not abs(math.atan2(ux * wy - uy * wx, ux * wx + uy * wy)) > eps:
            return False
    return True


def warm() -> None:
    """Load (the first time on a machine: compile) both checks."""
    route = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    turns_clear(route, 1e-9)
    points_status(route, 1e6, 1e-18, np.empty(3, dtype=bool))
