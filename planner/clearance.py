"""Clearance of a path on an occupancy grid: distance fields, dense samples, checks.

The robot is the disc of radius ``footprint`` about its axle centre (:attr:`RobotParams.
footprint <planner.robot.RobotParams.footprint>`); a plan keeps the clearance

    c(p) >= rho = footprint + inflation        at every point p of its path,

where c(p) is the distance from p to the nearest occupied cell centre (as a costmap's
inflation measures it; the inflation is the user's margin for the map's own accuracy, and
for the extent of an obstacle inside its cell).  A rotation in place sweeps the same disc, so
it is checked at its point.  Unknown cells do not block the route (a robotics user expects a
path into unexplored space to be planned, not refused): the speed is capped near them instead
(:mod:`planner.speed_cap`, with g(p), the distance to the nearest cell that is not free:
occupied, unknown, or outside the grid).

Distance fields.  ``scipy.ndimage.distance_transform_edt`` gives the exact Euclidean
distance E(z) = c(z) at every cell centre z (and G(z) = g(z) on the grid padded by one ring
of unknown cells).  At any other point p the triangle inequality gives a lower bound

    c(p) >= c(z) - |p - z|      for every centre z,   so   c(p) >= c_low(p) = max over the four
                                                            centres around p of E(z) - |p - z|.

It is at most 2 |p - z| <= sqrt(2) res below c(p) (the centres are within res/sqrt(2) of p).

Sampling.  c is 1-Lipschitz (|c(p) - c(q)| <= |p - q|: a distance to a set).  Samples along a
segment are at most h = res/2 apart in the plane (lines: uniform in arc length; Bezier
curves: uniform in s with n - 1 >= max|f'| / h intervals, max|f'| <= 5 max|b_{k+1} - b_k|
from the hodograph's control polygon), so every point q of the path is within h/2 of a
sample p, and

    c(q) >= c(p) - h/2 >= c_low(p) - h/2.

A segment is therefore clear when ``c_low >= rho + h/2`` at all its samples: the check is
exact in that it never passes a path that comes closer than rho, and conservative by at most
(sqrt(2) + 1/4) res.  Half a cell is enough because the map does not know anything finer:
a denser sampling would only shrink the h/2 term.
"""

from __future__ import annotations

import math
import threading
import weakref
from dataclasses import dataclass

import numpy as np

from .errors import CollisionError, OutsideMapError
from .occupancy import OccupancyGrid
from .path import Line, Rotation, Segment

__all__ = ["Clearance", "DistanceFields", "distance_fields", "sample_segment"]


@dataclass(frozen=True, eq=False)
class DistanceFields:
    """The EDTs [m] of one grid at its cell centres: ``occupied`` (height, width), the
    distance to the nearest occupied centre (inf when there is none); ``not_free``
    (height + 2, width + 2), the distance to the nearest centre that is not free, on the grid
    padded by one ring of unknown cells (outside the map is not known free)."""

    grid: OccupancyGrid
    occupied: np.ndarray
    not_free: np.ndarray


_CACHE: weakref.WeakKeyDictionary[OccupancyGrid, DistanceFields] = weakref.WeakKeyDictionary()
_CACHE_LOCK = threading.Lock()


def distance_fields(grid: OccupancyGrid) -> DistanceFields:
    """The grid's :class:`DistanceFields`, computed once per grid object (a cache that
    forgets a grid when it is garbage)."""
    with _CACHE_LOCK:
        hit = _CACHE.get(grid)
    if hit is not None:
        return hit
    from scipy.ndimage import distance_transform_edt

    res = grid.resolution
    occ = grid.occupied
    if occ.any():
        to_occ = distance_transform_edt(~occ, sampling=res).astype(np.float32)
    else:
        to_occ = np.full(occ.shape, np.inf, dtype=np.float32)
    free = np.zeros((grid.height + 2, grid.width + 2), dtype=bool)
    free[1:-1, 1:-1] = grid.free
    to_nf = distance_transform_edt(free, sampling=res).astype(np.float32)
    out = DistanceFields(grid, to_occ, to_nf)
    with _CACHE_LOCK:
        _CACHE[grid] = out
    return out


def _lower_bound(field: np.ndarray, u: np.ndarray, shift: int, res: float) -> np.ndarray:
    """max over the four cell centres around each point (cell coordinates u, shifted by
    ``shift`` cells into ``field``'s indices) of field(z) - |p - z|."""
    h, w = field.shape
    base = np.floor(u - 0.5).astype(np.int64)
    best = np.full(u.shape[0], -np.inf)
    for di in (0, 1):
        for dj in (0, 1):
            i = np.clip(base[:, 0] + di + shift, 0, w - 1)
            j = np.clip(base[:, 1] + dj + shift, 0, h - 1)
            du = u[:, 0] - (i - shift + 0.5)
            dv = u[:, 1] - (j - shift + 0.5)
            np.maximum(best, field[j, i] - res * np.hypot(du, dv), out=best)
    return best


def sample_segment(segment: Segment, step: float) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 2), distance along the segment (N,)) at most ``step`` apart in the plane
    (module docstring); the distance is the sum of the chords (at most the arc length)."""
    if isinstance(segment, Rotation):
        return np.asarray(segment.position_xy, dtype=float).reshape(1, 2), np.zeros(1)
    if isinstance(segment, Line):
        n = max(2, math.ceil(segment.length / step) + 1)
        s = np.linspace(0.0, 1.0, n)
        return segment.position(s), s * segment.length
    cp = segment.control_points
    speed = 5.0 * float(np.max(np.hypot(*np.diff(cp, axis=0).T)))
    n = max(2, math.ceil(speed / step) + 1)
    pts = segment.position(np.linspace(0.0, 1.0, n))
    chords = np.hypot(*np.diff(pts, axis=0).T)
    return pts, np.concatenate(([0.0], np.cumsum(chords)))


@dataclass(frozen=True)
class Clearance:
    """The checks of one plan: the grid's fields, rho = footprint + inflation, and the
    sample spacing h = res/2."""

    fields: DistanceFields
    footprint: float
    inflation: float

    @classmethod
    def of(cls, grid: OccupancyGrid, footprint: float, inflation: float) -> Clearance:
        return cls(distance_fields(grid), float(footprint), float(inflation))

    @property
    def grid(self) -> OccupancyGrid:
        return self.fields.grid

    @property
    def radius(self) -> float:
        """rho = footprint + inflation [m]."""
        return self.footprint + self.inflation

    @property
    def step(self) -> float:
        """h [m]: samples at most half a cell apart."""
        return 0.5 * self.grid.resolution

    # ------------------------------------------------------------------ fields at points
    def to_occupied(self, points: np.ndarray) -> np.ndarray:
        """c_low: a lower bound of the distance to the nearest occupied centre (inf: none)."""
        u = self.grid.to_cells(points)
        return _lower_bound(self.fields.occupied, u, 0, self.grid.resolution)

    def to_not_free(self, points: np.ndarray) -> np.ndarray:
        """g_low: a lower bound of the distance to the nearest centre that is not free."""
        u = self.grid.to_cells(points)
        return _lower_bound(self.fields.not_free, u, 1, self.grid.resolution)

    def clear(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: samples on the grid whose half-spacing neighbourhood keeps rho."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        inside = self.grid.contains(pts)
        return inside & (self.to_occupied(pts) >= self.radius + 0.5 * self.step)

    def known_free(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: samples whose inflated footprint (and that of every path point within
        h/2) lies in known free space."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        return self.to_not_free(pts) >= self.radius + 0.5 * self.step

    def room(self, point: np.ndarray) -> float:
        """A lower bound of the free distance along ANY path from ``point`` before its
        inflated footprint leaves known free space (g is 1-Lipschitz too), minus the spacing
        of one more set of samples: max(g_low - rho - 3h/2, 0) (:mod:`planner.speed_cap`)."""
        g = float(self.to_not_free(np.asarray(point, dtype=float).reshape(1, 2))[0])
        return max(g - self.radius - 1.5 * self.step, 0.0)

    def segment_clear(self, segment: Segment) -> bool:
        return bool(self.clear(sample_segment(segment, self.step)[0]).all())

    # ------------------------------------------------------------------ the route
    def check_route(self, route: np.ndarray, points: np.ndarray) -> None:
        """Raise :class:`OutsideMapError` / :class:`CollisionError` for the first point along
        the route's lines (start, way-points, inserted corners and the lines between them)
        that leaves the grid or comes closer than rho to an occupied cell.  ``points`` are
        the goal's own way-points, to name them (``route[0]`` is the start)."""
        route = np.asarray(route, dtype=float)
        for k in range(len(route) - 1):
            line = Line(tuple(route[k]), tuple(route[k + 1]))
            self._check(sample_segment(line, self.step)[0], k, route, points)

    def _check(self, pts: np.ndarray, k: int, route: np.ndarray, points: np.ndarray) -> None:
        inside = self.grid.contains(pts)
        ok = inside & (self.to_occupied(pts) >= self.radius + 0.5 * self.step)
        if ok.all():
            return
        first = int(np.argmin(ok))
        x, y = (float(v) for v in pts[first])
        start, end = _name(route, k, points), _name(route, k + 1, points)
        details = {"segment": k, "point": [x, y], "from": [float(v) for v in route[k]],
                   "to": [float(v) for v in route[k + 1]],
                   "waypoint": _index(route[k + 1], points)}
        if first == 0 and k == 0:
            what, details["waypoint"] = start, None
        elif first == len(pts) - 1:
            what = end  # (the line before it was clear)
        else:
            what = f"segment {k} (the line from {start} to {end})"
            if not ok[-1]:
                what += (" (whose end is outside the map)" if not inside[-1] else
                         " (whose end is too close to an obstacle)")
        if not inside[first]:
            raise OutsideMapError(
                f"{what} is outside the map at ({x:.3f}, {y:.3f}) (the map covers "
                f"{self.grid.width} x {self.grid.height} cells of {self.grid.resolution:g} m "
                f"from its origin {tuple(round(v, 3) for v in self.grid.origin)})",
                field="points", details=details)
        raise CollisionError(
            f"{what} comes within {self.radius:.3f} m (footprint {self.footprint:.3f} m + "
            f"inflation {self.inflation:g} m) of an occupied cell at ({x:.3f}, {y:.3f})",
            field="points", details=details)


def _index(p: np.ndarray, points: np.ndarray) -> int | None:
    hits = np.nonzero(np.all(np.asarray(points, dtype=float) == p, axis=1))[0]
    return int(hits[0]) if hits.size else None


def _name(route: np.ndarray, k: int, points: np.ndarray) -> str:
    p = route[k]
    where = f"({p[0]:.3f}, {p[1]:.3f})"
    if k == 0:
        return f"the start {where}"
    i = _index(p, points)
    return f"points[{i}] {where}" if i is not None else f"the inserted corner {where}"
