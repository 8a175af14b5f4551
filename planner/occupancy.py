"""An occupancy grid: cells free, occupied or unknown, and the world <-> cell transforms.

The grid is nav_msgs/OccupancyGrid's: ``width`` x ``height`` cells of ``resolution`` metres,
cell (i, j) (column i along the map's x, row j along its y) with its lower-left corner at

    world = origin_xy + R(yaw) (i, j) resolution,      R(yaw) the rotation by the origin's yaw

so ``origin`` = (x, y, yaw) is the pose of the lower-left corner of cell (0, 0), and the cell
values are stored row-major from that cell: row 0 is the BOTTOM of the map (ROS map_server
flips its image, whose row 0 is the top: :mod:`planner.map_file`).  The origin's yaw is
honoured: points are taken into the map frame by ``R(-yaw) (p - origin_xy)``.

Cell values as nav_msgs has them: -1 unknown, 0..100 the occupancy probability in percent.
The planner reads them with map_server's default thresholds: a cell is

    free      0 <= value <= FREE_MAX (25),
    occupied  value >= OCCUPIED_MIN (65),
    unknown   value = -1, or between the two (26..64: neither free nor occupied).

A trinary map (map_server's default mode) has only -1, 0 and 100.

Size: at most :data:`MAX_CELLS` (4096 x 4096) cells, checked before anything is allocated
(the distance fields of :mod:`planner.clearance` cost a few bytes per cell each).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from .errors import MapError
from .waypoints import MAX_COORDINATE

UNKNOWN_VALUE = -1
FREE_MAX = 25  # cell values 0..FREE_MAX are free
OCCUPIED_MIN = 65  # cell values OCCUPIED_MIN..100 are occupied
MAX_SIDE = 4096
MAX_CELLS = MAX_SIDE * MAX_SIDE  # [cells] the memory cap of one grid
MIN_RESOLUTION = 1e-4  # [m] per cell
MAX_RESOLUTION = 100.0  # [m] per cell

__all__ = [
    "FREE_MAX",
    "MAX_CELLS",
    "OCCUPIED_MIN",
    "UNKNOWN_VALUE",
    "OccupancyGrid",
    "check_size",
]


def _number(value: Any) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def check_size(width: Any, height: Any, *, fields: tuple[str, str] = ("width", "height")
               ) -> tuple[int, int]:
    """``(width, height)`` as ints, or :class:`MapError` naming the field: each an integer
    >= 1, and at most :data:`MAX_CELLS` cells in all (the cap is in the message)."""
    out = []
    for name, value in zip(fields, (width, height), strict=True):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise MapError(f"{name} must be an integer >= 1, got {value!r}", field=name)
        out.append(value)
    w, h = out
    if w * h > MAX_CELLS:
        raise MapError(
            f"{fields[0]} x {fields[1]} = {w} x {h} = {w * h} cells is above the cap of "
            f"{MAX_SIDE} x {MAX_SIDE} = {MAX_CELLS} cells", field=fields[0])
    return w, h


def _check_geometry(resolution: Any, origin: Any) -> tuple[float, tuple[float, float, float]]:
    if not _number(resolution) or not MIN_RESOLUTION <= resolution <= MAX_RESOLUTION:
        raise MapError(f"resolution must be a number in [{MIN_RESOLUTION:g}, "
                       f"{MAX_RESOLUTION:g}] m per cell, got {resolution!r}", field="resolution")
    if not isinstance(origin, list | tuple) or len(origin) != 3:
        raise MapError(f"origin must be [x, y, yaw], got {origin!r}", field="origin")
    for k, value in enumerate(origin):
        if not _number(value):
            raise MapError(f"origin[{k}] must be a finite number, got {value!r}",
                           field="origin")
    x, y, yaw = (float(v) for v in origin)
    if abs(x) > MAX_COORDINATE or abs(y) > MAX_COORDINATE:
        raise MapError(f"origin ({x:g}, {y:g}) is beyond the workspace limit of "
                       f"{MAX_COORDINATE:g} m", field="origin")
    if abs(yaw) > 2.0 * math.pi:
        raise MapError(f"origin[2] (yaw) must be in [-2 pi, 2 pi] rad, got {yaw!r}",
                       field="origin")
    return float(resolution), (x, y, yaw)


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A validated grid (module docstring).  ``data`` is (height, width) int8, row 0 at the
    origin (the bottom of the map); build one with :meth:`from_cells` from a flat array."""

    resolution: float
    origin: tuple[float, float, float]
    data: np.ndarray
    frame_id: str = "map"
    _rot: tuple[float, float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        res, origin = _check_geometry(self.resolution, self.origin)
        data = np.asarray(self.data)
        if data.ndim != 2:
            raise MapError(f"data must be a 2-D array of cells, got {data.ndim} dimensions",
                           field="data")
        check_size(int(data.shape[1]), int(data.shape[0]), fields=("data width", "data height"))
        if data.dtype != np.int8:
            if not np.issubdtype(data.dtype, np.integer):
                raise MapError(f"data must hold integers, got {data.dtype}", field="data")
            if data.size and (data.min() < -128 or data.max() > 127):
                raise MapError("data values must be -1 or in [0, 100]", field="data")
            data = data.astype(np.int8)
        bad = (data < UNKNOWN_VALUE) | (data > 100)
        if bad.any():
            j, i = (int(v) for v in np.argwhere(bad)[0])
            raise MapError(f"data: cell ({i}, {j}) is {int(data[j, i])}; a cell is -1 "
                           "(unknown) or an occupancy in [0, 100]", field="data")
        data = np.ascontiguousarray(data)
        data.setflags(write=False)
        if not isinstance(self.frame_id, str):
            raise MapError(f"frame_id must be a string, got {self.frame_id!r}", field="frame_id")
        object.__setattr__(self, "resolution", res)
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "_rot", (math.cos(origin[2]), math.sin(origin[2])))

    @classmethod
    def from_cells(cls, resolution: Any, origin: Any, width: Any, height: Any, cells: Any,
                   frame_id: str = "map") -> OccupancyGrid:
        """A grid from nav_msgs/OccupancyGrid's fields: ``cells`` a flat sequence (or array)
        of ``width * height`` values, row-major from cell (0, 0)."""
        w, h = check_size(width, height)
        _check_geometry(resolution, origin)
        arr = np.asarray(cells)
        if arr.ndim != 1:
            raise MapError("data must be a flat array of cells", field="data")
        if arr.size != w * h:
            raise MapError(f"data has {arr.size} cells, width x height = {w} x {h} needs "
                           f"{w * h}", field="data")
        return cls(resolution, origin, arr.reshape(h, w), frame_id)

    # ------------------------------------------------------------------ shape
    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        return int(self.data.shape[0])

    @cached_property
    def occupied(self) -> np.ndarray:
        """(height, width) bool: the occupied cells."""
        return self.data >= OCCUPIED_MIN

    @cached_property
    def free(self) -> np.ndarray:
        """(height, width) bool: the free cells (everything else is occupied or unknown)."""
        return (self.data >= 0) & (self.data <= FREE_MAX)

    def counts(self) -> dict[str, int]:
        occupied = int(self.occupied.sum())
        free = int(self.free.sum())
        return {"free": free, "occupied": occupied,
                "unknown": self.data.size - free - occupied}

    # ------------------------------------------------------------------ transforms
    def to_cells(self, points: Any) -> np.ndarray:
        """(N, 2) continuous cell coordinates (u, v) of world points: cell (i, j) covers
        i <= u < i + 1, j <= v < j + 1, its centre at (i + 1/2, j + 1/2)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        c, s = self._rot
        dx = p[:, 0] - self.origin[0]
        dy = p[:, 1] - self.origin[1]
        out = np.empty_like(p)
        out[:, 0] = (c * dx + s * dy) / self.resolution
        out[:, 1] = (-s * dx + c * dy) / self.resolution
        return out

    def to_world(self, cells: Any) -> np.ndarray:
        """(N, 2) world points of continuous cell coordinates (the inverse of to_cells);
        the centre of cell (i, j) is ``to_world([[i + 0.5, j + 0.5]])``."""
        u = np.asarray(cells, dtype=float).reshape(-1, 2) * self.resolution
        c, s = self._rot
        out = np.empty_like(u)
        out[:, 0] = self.origin[0] + c * u[:, 0] - s * u[:, 1]
        out[:, 1] = self.origin[1] + s * u[:, 0] + c * u[:, 1]
        return out

    def contains(self, points: Any) -> np.ndarray:
        """(N,) bool: which world points lie on the grid."""
        u = self.to_cells(points)
        return ((u[:, 0] >= 0.0) & (u[:, 0] < self.width)
                & (u[:, 1] >= 0.0) & (u[:, 1] < self.height))

    def cell_centres(self, mask: np.ndarray) -> np.ndarray:
        """(K, 2) world centres of the cells where ``mask`` (height, width) is true."""
        j, i = np.nonzero(mask)
        return self.to_world(np.stack((i + 0.5, j + 0.5), axis=1))

    def describe(self) -> dict[str, Any]:
        """Size, resolution, origin and cell counts (events, summaries)."""
        return {"width": self.width, "height": self.height, "resolution": self.resolution,
                "origin": list(self.origin), "frame_id": self.frame_id, **self.counts()}
