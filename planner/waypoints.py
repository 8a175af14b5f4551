"""Way-point handling: validation, merging of repeats, and the insertion helpers of Fig. 4.

- :func:`validate_points` turns user input into an (N, 2) float array, naming the first bad
  entry, and merges consecutive repeated points.
- :func:`lane_change` inserts the two way-points of Fig. 4(a);
- :func:`point_to_point` inserts up to three way-points for a final heading, Fig. 4(b):
  p1 fixes the start heading, p3 the final heading, p2 avoids a high curvature.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from shapely import LineString

from .errors import WaypointError

MERGE_DISTANCE = 1e-9  # [m] consecutive points closer than this are one point
MAX_COORDINATE = 1e6  # [m] beyond this a way-point is treated as garbage


def validate_points(points: object, *, name: str = "points") -> np.ndarray:
    """An (N, 2) array of finite coordinates with consecutive repeats merged (N >= 1)."""
    fast = _plain_points(points)
    if fast is None and type(points) is np.ndarray and points.shape[-1:] == (2,) \
            and 0 < len(points) <= 32:
        fast = _plain_points(points.tolist())  # (a few points: their floats checked as lists)
    if fast is not None:
        return merge_repeated(fast)
    if isinstance(points, np.ndarray):
        arr = points
        if arr.ndim == 2 and arr.shape[1] == 2 and arr.dtype == np.float64 and len(arr) > 32:
            # A long route (a Nav2 path, a replan's rest of the route): one compiled loop
            # instead of numpy's several passes; what is not valid is named below.
            from . import route_kernels as rk

            # (one compiled signature: a C-contiguous, writeable array; else a copy first)
            own = arr.flags.c_contiguous and arr.flags.writeable
            work = arr if own else np.array(arr, order="C")
            keep = np.empty(len(work), dtype=bool)
            status = rk.points_status(work, MAX_COORDINATE, MERGE_DISTANCE**2, keep)
            if status == rk.OK:
                return work.copy() if own else work
            if status == rk.MERGED:
                return work[keep]
    else:
        if not isinstance(points, Sequence) or isinstance(points, str | bytes):
            raise WaypointError(f"{name} must be a list of [x, y] pairs", field=name)
        for i, p in enumerate(points):
            if (
                not isinstance(p, Sequence | np.ndarray)
                or isinstance(p, str | bytes)
                or len(p) != 2
            ):
                raise WaypointError(f"{name}[{i}] must be a pair [x, y], got {p!r}", field=name)
            for j, v in enumerate(p):
                if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
                    raise WaypointError(
                        f"{name}[{i}][{j}] must be a number, got {type(v).__name__}", field=name
                    )
        arr = np.asarray(points, dtype=float) if len(points) else np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise WaypointError(f"{name} must have shape (N, 2), got {arr.shape}", field=name)
    if arr.shape[0] == 0:
        raise WaypointError(f"{name} is empty: at least one way-point is needed", field=name)
    if (np.abs(arr) <= MAX_COORDINATE).all():  # (false for a NaN or an infinity too)
        return merge_repeated(arr)
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = map(int, np.argwhere(bad)[0])
        raise WaypointError(f"{name}[{i}][{j}] must be finite, got {arr[i, j]!r}", field=name)
    big = np.abs(arr) > MAX_COORDINATE
    if big.any():
        i, j = map(int, np.argwhere(big)[0])
        raise WaypointError(
            f"{name}[{i}][{j}] = {arr[i, j]:.6g} m is beyond the workspace limit of "
            f"{MAX_COORDINATE:.0e} m",
            field=name,
        )
    return merge_repeated(arr)


def _plain_points(points: object) -> np.ndarray | None:
    """The usual input, a short list of [x, y] lists of Python floats or ints within the
    workspace, as an array without numpy's per-call overhead; None for anything else (the
    general checks then name what is wrong)."""
    if type(points) not in (list, tuple) or not 0 < len(points) <= 32:
        return None
    for p in points:
        if type(p) not in (list, tuple) or len(p) != 2:
            return None
        for v in p:
            if (type(v) is not float and type(v) is not int) or not abs(v) <= MAX_COORDINATE:
                return None  # (a NaN fails the comparison too)
    return np.array(points, dtype=float)


def merge_repeated(arr: np.ndarray) -> np.ndarray:
    """Drop points that repeat their predecessor (within MERGE_DISTANCE)."""
    if len(arr) < 2:
        return arr.copy()
    if len(arr) <= 32:  # the usual few way-points: plain floats beat numpy's call overhead
        pts = arr.tolist()
        keep = [pts[0]]
        for p in pts[1:]:
            if math.hypot(p[0] - keep[-1][0], p[1] - keep[-1][1]) > MERGE_DISTANCE:
                keep.append(p)
        return np.array(keep)
    # (squared steps: np.hypot and np.diff cost several times more on long routes)
    d = arr[1:] - arr[:-1]
    keep_mask = np.empty(len(arr), dtype=bool)
    keep_mask[0] = True
    np.greater(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1], MERGE_DISTANCE**2, out=keep_mask[1:])
    # (nothing to merge, the usual case: a copy costs less than the boolean index)
    return arr.copy() if keep_mask.all() else arr[keep_mask]


def simplify(points: np.ndarray, tolerance: float) -> np.ndarray:
    """A dense polyline (a global planner's path: a pose every few centimetres) reduced to its
    corners: Douglas-Peucker (shapely / GEOS), every input point within ``tolerance`` [m] of
    the simplified polyline, the first and last points kept.  A corner per input pose would
    make the robot crawl (a curve and a slow-down at each)."""
    arr = np.asarray(points, dtype=float)
    if not (isinstance(tolerance, int | float) and math.isfinite(tolerance) and tolerance >= 0):
        raise WaypointError(f"simplify tolerance must be a finite number >= 0 [m], got "
                            f"{tolerance!r}", field="simplify")
    arr = merge_repeated(arr)
    if len(arr) <= 2 or tolerance == 0.0:
        return arr
    line = LineString(arr).simplify(float(tolerance), preserve_topology=False)
    return np.asarray(line.coords, dtype=float)


def turn_angle(a: Sequence[float], b: Sequence[float], c: Sequence[float]) -> float:
    """Signed heading change at b going a -> b -> c, in (-pi, pi]."""
    ux, uy = float(b[0]) - float(a[0]), float(b[1]) - float(a[1])
    vx, vy = float(c[0]) - float(b[0]), float(c[1]) - float(b[1])
    return math.atan2(ux * vy - uy * vx, ux * vx + uy * vy)


def polyline_from_turns(
    turns_deg: Sequence[float],
    lengths: Sequence[float],
    start: Sequence[float] = (0.0, 0.0),
    start_yaw: float = 0.0,
) -> np.ndarray:
    """Way-points of a chain described by its line lengths and the signed turns between them
    (degrees, left > 0): [start, p1, ..., pn] with n = len(lengths) = len(turns_deg) + 1."""
    if len(turns_deg) != len(lengths) - 1:
        raise WaypointError("a chain needs one turn fewer than lines", field="turns")
    pts = [np.asarray(start, dtype=float)]
    yaw = start_yaw
    for i, length in enumerate(lengths):
        if i:
            yaw += math.radians(turns_deg[i - 1])
        pts.append(pts[-1] + length * _unit(yaw))
    return np.array(pts)


def _unit(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw), math.sin(yaw)])


def lane_change(start: Sequence[float], heading: float, offset: float, length: float) -> np.ndarray:
    """Fig. 4(a): from ``start`` along ``heading``, shift sideways by ``offset`` (left > 0)
    over ``length``; returns [p1, p2, goal] (the start is not included)."""
    if not (math.isfinite(offset) and math.isfinite(length)) or length <= 0.0:
        raise WaypointError("lane change needs a finite offset and a length > 0", field="length")
    u, n = _unit(heading), _unit(heading + math.pi / 2.0)
    p0 = np.asarray(start, dtype=float)
    p1 = p0 + 0.25 * length * u
    p2 = p1 + 0.5 * length * u + offset * n
    goal = p2 + 0.25 * length * u
    return np.vstack((p1, p2, goal))


def point_to_point(
    start: Sequence[float],
    start_heading: float,
    goal: Sequence[float],
    goal_heading: float,
    distance: float,
) -> np.ndarray:
    """Fig. 4(b): way-points [p1, (p2), p3, goal] that leave ``start`` along its heading and
    reach ``goal`` along ``goal_heading``; ``distance`` is how far p1 and p3 lie from the
    ends.  p2 (the midpoint of p1 and p3, pushed away from the chord) is added when a turn at
    p1 or p3 would exceed 120 degrees."""
    if not math.isfinite(distance) or distance <= 0.0:
        raise WaypointError("distance must be > 0", field="distance")
    p0 = np.asarray(start, dtype=float)
    g = np.asarray(goal, dtype=float)
    p1 = p0 + distance * _unit(start_heading)
    p3 = g - distance * _unit(goal_heading)
    pts = [p1]
    if np.hypot(*(p3 - p1)) > MERGE_DISTANCE:
        t1 = abs(turn_angle(p0, p1, p3))
        t3 = abs(turn_angle(p1, p3, g))
        if max(t1, t3) > math.radians(120.0):
            chord = p3 - p1
            normal = np.array([-chord[1], chord[0]]) / max(np.hypot(*chord), 1e-12)
            side = math.copysign(1.0, float(np.dot(_unit(start_heading), normal)) or 1.0)
            pts.append(0.5 * (p1 + p3) + side * distance * normal)
    pts += [p3, g]
    return merge_repeated(np.vstack(pts))
