"""A simulated 2-D laser scanner: one batch of PyBullet ray tests per scan.

The scanner sits at the robot's axle centre (the pose of ``state``), ``height`` above the
floor, and casts ``beams`` horizontal rays of ``range_max`` at once (``rayTestBatch``), beam k
at ``angle_min + k * angle_increment`` from the robot's heading.  The rays are masked to the
obstacles' collision group (:mod:`.obstacles`): they never see the robot's own body, another
robot or the floor, whatever the height and a tilt of the chassis.  The defaults are a
TurtleBot3's LDS-01 (360 beams, one a degree, 0.12-3.5 m, 5 Hz; its frame ``base_scan``); its
height is that of the LDS-01 above a TurtleBot3's footprint (0.172 m: above every chassis, below
the obstacles' top).

Ranges follow LaserScan (REP 117): the distance from the scanner to the first obstacle
surface, ``+inf`` when there is none within ``range_max``, ``-inf`` for a surface closer than
``range_min`` (the robot is inside an obstacle, or touching one with its centre that close).
``noise`` adds a zero-mean Gaussian error of that standard deviation to every return (from a
generator seeded with ``seed`` plus the robot's index: reproducible; without a seed, from the
OS), before the range limits are applied.  The real LDS-01 differs: it reports 0 for no return,
and its beams are taken during a turn of 0.2 s (``time_increment``); these are all taken at the
scan's instant (``time_increment`` 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from twr.services.wire.scans import MAX_BEAMS, RANGES_DTYPE, ScanGeometry

from .obstacles import OBSTACLE_GROUP


class LaserError(ValueError):
    """Laser parameters that cannot work; ``code`` and ``field`` as on the wire."""

    code = "invalid_laser"

    def __init__(self, message: str, field: str) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class LaserParams:
    """The scanner of every robot (defaults: a TurtleBot3's LDS-01)."""

    beams: int = 360
    angle_min: float = 0.0  # [rad] of the first beam, from the robot's heading
    fov: float = 2.0 * math.pi  # [rad] the beams are fov / beams apart (a full turn: no beam twice)
    range_min: float = 0.12  # [m]
    range_max: float = 3.5  # [m]
    rate: float = 5.0  # [Hz] of sim time
    height: float = 0.172  # [m] of the rays above the floor
    noise: float = 0.0  # [m] standard deviation of the range error
    seed: int | None = None
    frame_id: str = "base_scan"

    @property
    def angle_increment(self) -> float:
        return self.fov / self.beams

    def geometry(self) -> ScanGeometry:
        inc = self.angle_increment
        return ScanGeometry(self.angle_min, self.angle_min + (self.beams - 1) * inc, inc, 0.0,
                            1.0 / self.rate, self.range_min, self.range_max)

    def check(self, obstacle_height: float | None = None) -> None:
        """Raise :class:`LaserError` naming the parameter that cannot work."""
        if not 1 <= self.beams <= MAX_BEAMS:
            raise LaserError(f"beams must be in [1, {MAX_BEAMS}], got {self.beams}", "beams")
        for name in ("angle_min", "fov", "range_min", "range_max", "rate", "height", "noise"):
            if not math.isfinite(getattr(self, name)):
                raise LaserError(f"{name} must be finite, got {getattr(self, name)!r}", name)
        if not 0.0 < self.fov <= 2.0 * math.pi:
            raise LaserError(f"fov must be in (0, 2 pi] rad, got {self.fov!r}", "fov")
        if not 0.0 <= self.range_min < self.range_max:
            raise LaserError(f"need 0 <= range_min < range_max, got {self.range_min!r} and "
                             f"{self.range_max!r}", "range_min")
        if self.rate <= 0.0:
            raise LaserError(f"rate must be > 0 Hz, got {self.rate!r}", "rate")
        if self.noise < 0.0:
            raise LaserError(f"noise must be >= 0 m, got {self.noise!r}", "noise")
        if self.height <= 0.0 or (obstacle_height is not None
                                  and self.height >= obstacle_height):
            raise LaserError(f"height must be above the floor and below the obstacles' top "
                             f"({obstacle_height} m), got {self.height!r}", "height")


class Laser:
    """The scanner of one robot in one physics client."""

    def __init__(self, params: LaserParams, client: int, index: int = 0) -> None:
        self.params = p = params
        self.client = client
        a = p.angle_min + p.angle_increment * np.arange(p.beams)
        self._angles = a
        self._from = np.empty((p.beams, 3))
        self._from[:, 2] = p.height
        self._to = self._from.copy()
        seed = None if p.seed is None else p.seed + index
        self._rng = np.random.default_rng(seed) if p.noise > 0.0 else None

    def scan(self, x: float, y: float, yaw: float) -> np.ndarray:
        """Ranges (float32) from the point (x, y) of the physics world, heading ``yaw``."""
        p = self.params
        a = self._angles + yaw
        fr, to = self._from, self._to
        fr[:, 0] = x
        fr[:, 1] = y
        to[:, 0] = x + p.range_max * np.cos(a)
        to[:, 1] = y + p.range_max * np.sin(a)
        hits = pb.rayTestBatch(fr, to, collisionFilterMask=OBSTACLE_GROUP,
                               physicsClientId=self.client)
        # (objectUniqueId, linkIndex, hitFraction, hitPosition, hitNormal): -1 is no hit.
        frac = np.fromiter((h[2] if h[0] >= 0 else math.inf for h in hits), dtype=float,
                           count=p.beams)
        r = frac * p.range_max
        if self._rng is not None:
            hit = np.isfinite(r)
            r[hit] += self._rng.normal(0.0, p.noise, int(hit.sum()))
        r[r > p.range_max] = math.inf
        r[r < p.range_min] = -math.inf
        return r.astype(RANGES_DTYPE)
