"""The navigator's map: an occupancy grid built from laser scans at the robot's pose.

Each cell holds the log-odds ``l = log(p / (1 - p))`` of being occupied (0: unknown, p =
1/2).  A scan updates the cells its beams cross: every beam is traced from the scanner's cell
to the cell of its return with :func:`skimage.draw.line` (Bresenham's line, a library
routine); the cells before the return are seen free (``l -= miss``), the cell of the return
occupied (``l += hit``); a beam with no return within ``range_max`` (+inf in LaserScan's
convention) frees its whole length; NaN and -inf (invalid, too close) change nothing.  A
cell crossed by several beams of one scan is updated once per scan (the beams of one scan
are not independent measurements of it), and a cell that is some beam's return is not
freed by another beam in the same scan: a grazing beam passing next to a wall would
otherwise erase the wall's cells.  ``l`` is clamped to [lo, hi] so that the map can change
its mind about a cell (a door that opens or closes) within a few scans.

The return point is moved half a cell further along its beam before its cell is taken: the
laser measures the obstacle's surface, which lies on the border between the free cell in
front of it and the occupied cell behind it.

Reading the map (``trinary``): occupied where ``l >= occupied_at``, free where ``l <=
free_at``, unknown between.  A prior map (``twr/<robot>/map``, a map_server file) seeds the
log-odds with ``prior_occupied`` / ``prior_free``, weaker than a few scans, so that what the
robot sees overrides a wrong prior (a door drawn open that is closed).  Without a prior
the grid is a square of ``extent`` metres around the robot's start, all unknown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from skimage.draw import line as bresenham

from twr.planner.errors import MapError
from twr.planner.occupancy import OccupancyGrid
from twr.services.wire.scans import Scan

__all__ = ["LogOdds", "Mapping"]


@dataclass(frozen=True)
class LogOdds:
    """The update and reading of the cells' log-odds (module docstring)."""

    hit: float = 0.85  # a return in the cell: p 0.7
    miss: float = 0.6  # a beam through the cell: p 0.35 (one scan makes a cell free)
    lo: float = -2.0
    hi: float = 3.5
    occupied_at: float = 0.5
    free_at: float = -0.5
    prior_occupied: float = 1.5  # overridden by 4 scans through the cell
    prior_free: float = -1.0  # overridden by 2 returns in the cell


class Mapping:
    """A log-odds grid with the geometry of ``frame`` (an OccupancyGrid whose values are not
    used: its resolution, origin and size), updated by :meth:`integrate`.

    ``version`` counts the changes of the trinary map (a route needs checking again only
    when it changes); ``seen`` marks the cells some scan has updated (the plots')."""

    def __init__(self, frame: OccupancyGrid, params: LogOdds | None = None,
                 prior: OccupancyGrid | None = None) -> None:
        self.frame = frame
        self.params = params or LogOdds()
        self.logodds = np.zeros((frame.height, frame.width), dtype=np.float32)
        if prior is not None:
            self.logodds[prior.occupied] = self.params.prior_occupied
            self.logodds[prior.free] = self.params.prior_free
        self.seen = np.zeros((frame.height, frame.width), dtype=bool)
        self.version = 0
        self.scans = 0
        self._trinary = self._read()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_prior(cls, prior: OccupancyGrid, params: LogOdds | None = None) -> Mapping:
        """A map with the prior's geometry, seeded with its cells."""
        return cls(prior, params, prior)

    @classmethod
    def around(cls, centre: tuple[float, float], extent: float, resolution: float,
               params: LogOdds | None = None) -> Mapping:
        """An unknown square of side ``extent`` [m] centred on ``centre``."""
        if not (math.isfinite(extent) and extent > 0.0):
            raise MapError(f"extent must be a number > 0 m, got {extent!r}", field="extent")
        n = max(1, int(math.ceil(extent / resolution)))
        half = 0.5 * n * resolution
        origin = (float(centre[0]) - half, float(centre[1]) - half, 0.0)
        frame = OccupancyGrid(resolution, origin, np.full((n, n), -1, dtype=np.int8))
        return cls(frame, params)

    # ------------------------------------------------------------------ reading
    @property
    def resolution(self) -> float:
        return self.frame.resolution

    def _read(self) -> np.ndarray:
        p = self.params
        out = np.full(self.logodds.shape, -1, dtype=np.int8)
        out[self.logodds <= p.free_at] = 0
        out[self.logodds >= p.occupied_at] = 100
        return out

    @property
    def trinary(self) -> np.ndarray:
        """(height, width) int8: -1 unknown, 0 free, 100 occupied (read-only)."""
        return self._trinary

    @property
    def occupied(self) -> np.ndarray:
        return self._trinary == 100

    @property
    def unknown(self) -> np.ndarray:
        return self._trinary == -1

    def grid(self) -> OccupancyGrid:
        """The trinary map as an OccupancyGrid (the wire's map message, the plots)."""
        return OccupancyGrid(self.frame.resolution, self.frame.origin, self._trinary,
                             self.frame.frame_id)

    def cell_of(self, x: float, y: float) -> tuple[int, int] | None:
        """(row, column) of the cell holding (x, y), None off the grid."""
        u, v = self.frame.to_cells([[x, y]])[0]
        i, j = int(math.floor(u)), int(math.floor(v))
        if 0 <= i < self.frame.width and 0 <= j < self.frame.height:
            return j, i
        return None

    # ------------------------------------------------------------------ update
    def integrate(self, scan: Scan) -> bool:
        """Update the cells that ``scan``'s beams cross; whether the trinary map changed."""
        x, y, yaw = scan.pose
        geo = scan.geometry
        ranges = scan.ranges.astype(float)
        res = self.frame.resolution
        angles = geo.angles(len(ranges)) + yaw
        hit = np.isfinite(ranges) & (ranges >= geo.range_min) & (ranges <= geo.range_max)
        miss = np.isposinf(ranges) | (np.isfinite(ranges) & (ranges > geo.range_max))
        use = hit | miss
        if not use.any():
            return False
        length = np.where(hit, ranges, geo.range_max)[use]
        # The return's cell: half a cell behind the surface (module docstring).
        reach = length + np.where(hit[use], 0.5 * res, 0.0)
        c, s = np.cos(angles[use]), np.sin(angles[use])
        ends = np.stack((x + reach * c, y + reach * s), axis=1)
        u0, v0 = self.frame.to_cells([[x, y]])[0]
        uv = np.floor(self.frame.to_cells(ends)).astype(np.int64)
        i0, j0 = int(math.floor(u0)), int(math.floor(v0))
        h, w = self.logodds.shape
        free_parts: list[np.ndarray] = []
        hit_cells: list[int] = []
        for k, is_hit in enumerate(hit[use]):
            rr, cc = bresenham(j0, i0, int(uv[k, 1]), int(uv[k, 0]))
            if is_hit:
                if 0 <= rr[-1] < h and 0 <= cc[-1] < w:
                    hit_cells.append(int(rr[-1]) * w + int(cc[-1]))
                rr, cc = rr[:-1], cc[:-1]
            inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
            free_parts.append(rr[inside] * w + cc[inside])
        flat = self.logodds.reshape(-1)
        seen = self.seen.reshape(-1)
        hits = np.unique(np.asarray(hit_cells, dtype=np.int64))
        frees = np.setdiff1d(np.concatenate(free_parts) if free_parts else
                             np.zeros(0, np.int64), hits, assume_unique=False)
        p = self.params
        flat[frees] = np.maximum(flat[frees] - p.miss, p.lo)
        flat[hits] = np.minimum(flat[hits] + p.hit, p.hi)
        seen[frees] = True
        seen[hits] = True
        self.scans += 1
        trinary = self._read()
        changed = not np.array_equal(trinary, self._trinary)
        if changed:
            self._trinary = trinary
            self.version += 1
        return changed
