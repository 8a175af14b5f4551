"""Laser scans on ``{prefix}/<robot>/scan`` (docs/WIRE.md): sensor_msgs/LaserScan's fields,
the time of the scan and the robot's pose at that time, msgpack.

Pure parsing and validation, no Zenoh::

    {"robot": "r1", "t": 12.4, "seq": 62, "frame_id": "base_scan", "pose": [x, y, yaw],
     "angle_min": 0.0, "angle_max": 6.2657, "angle_increment": 0.017453, "time_increment": 0.0,
     "scan_time": 0.2, "range_min": 0.12, "range_max": 3.5, "ranges": <bin: N float32>}

``ranges`` is a msgpack ``bin`` of N little-endian IEEE-754 **float32** (LaserScan's own type,
so that a scan passes through the ROS 2 bridge bit for bit; a list of numbers is read too),
beam k at ``angle_min + k * angle_increment`` in the robot's frame (x forward, CCW).  As in
LaserScan (REP 117): ``+inf`` is no return within ``range_max``, ``-inf`` a return closer
than ``range_min``, NaN an invalid reading; consumers take only values in [range_min,
range_max].  ``t`` and ``pose`` (the world frame of ``state``, the axle centre) are the
instant the ranges were taken (a real scanner's first beam; the simulator's beams are all
taken at once: ``time_increment`` 0).  Every problem is a :class:`ScanMessageError` whose
``field`` names the field (code ``invalid_scan``; ``malformed_payload`` /
``payload_too_large`` for the payload itself, ``unknown_key``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from twr.planner.errors import describe

from .codec import WireError, check_keys, decode_message

RANGES_DTYPE = np.dtype("<f4")
MAX_BEAMS = 65_536  # more than any 2-D scanner gives in one scan
MAX_SCAN_PAYLOAD_BYTES = MAX_BEAMS * RANGES_DTYPE.itemsize + (1 << 12)
GEOMETRY_FIELDS = ("angle_min", "angle_max", "angle_increment", "time_increment", "scan_time",
                   "range_min", "range_max")
SCAN_KEYS = ("robot", "t", "seq", "frame_id", "pose", *GEOMETRY_FIELDS, "ranges")
MAX_NAME_LENGTH = 200

__all__ = ["GEOMETRY_FIELDS", "MAX_BEAMS", "MAX_SCAN_PAYLOAD_BYTES", "RANGES_DTYPE", "SCAN_KEYS",
           "Scan", "ScanGeometry", "ScanMessageError", "decode_scan", "scan_from_value",
           "scan_message"]


class ScanMessageError(WireError):
    """A scan message is unusable (code ``invalid_scan`` unless said otherwise)."""

    code = "invalid_scan"


def _finite(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScanMessageError(f"{field} must be a number, got {describe(value)}", field=field)
    try:
        ok = math.isfinite(value)
    except OverflowError:
        ok = False
    if not ok:
        raise ScanMessageError(f"{field} must be finite, got {value!r}", field=field)
    return float(value)


@dataclass(frozen=True)
class ScanGeometry:
    """The beams of a scan: LaserScan's fields other than the header and the data."""

    angle_min: float
    angle_max: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float

    @classmethod
    def of(cls, values: dict[str, Any]) -> ScanGeometry:
        """From the fields' values, each checked (finite, and :meth:`check`)."""
        geo = cls(*(_finite(values.get(f), f) for f in GEOMETRY_FIELDS))
        geo.check()
        return geo

    @property
    def nominal_beams(self) -> int:
        """(angle_max - angle_min) / angle_increment + 1, rounded."""
        return int(round((self.angle_max - self.angle_min) / self.angle_increment)) + 1

    def check(self, beams: int | None = None) -> None:
        """The rules of a usable scan (``beams``: the number of ranges, when known)."""
        for f in GEOMETRY_FIELDS:
            _finite(getattr(self, f), f)
        if self.angle_increment == 0.0:
            raise ScanMessageError("angle_increment must not be 0", field="angle_increment")
        span = (self.angle_max - self.angle_min) / self.angle_increment
        if span < -1e-6:
            raise ScanMessageError(
                f"angle_increment ({self.angle_increment:g}) goes away from angle_max "
                f"({self.angle_max:g}) from angle_min ({self.angle_min:g})",
                field="angle_increment")
        if abs(self.angle_max - self.angle_min) > 2.0 * math.pi + abs(self.angle_increment):
            raise ScanMessageError(
                f"angle_max - angle_min = {self.angle_max - self.angle_min:g} rad is more than "
                "a turn", field="angle_max")
        if self.time_increment < 0.0 or self.scan_time < 0.0:
            field = "time_increment" if self.time_increment < 0.0 else "scan_time"
            raise ScanMessageError(f"{field} must be >= 0 s, got {getattr(self, field)!r}",
                                   field=field)
        if self.range_min < 0.0:
            raise ScanMessageError(f"range_min must be >= 0 m, got {self.range_min!r}",
                                   field="range_min")
        if not self.range_max > self.range_min:
            raise ScanMessageError(f"range_max ({self.range_max:g} m) must be above range_min "
                                   f"({self.range_min:g} m)", field="range_max")
        if beams is not None:
            if not 1 <= beams <= MAX_BEAMS:
                raise ScanMessageError(f"ranges has {beams} beams; a scan has 1 to {MAX_BEAMS}",
                                       field="ranges")
            # Drivers differ on whether angle_max is the last beam's angle (a TurtleBot3's
            # LDS-01 says 2 pi for 360 beams): one beam either way is accepted.
            if abs(beams - self.nominal_beams) > 1:
                raise ScanMessageError(
                    f"ranges has {beams} beams; angle_min {self.angle_min:g}, angle_max "
                    f"{self.angle_max:g} and angle_increment {self.angle_increment:g} make "
                    f"{self.nominal_beams}", field="ranges")

    def angles(self, beams: int) -> np.ndarray:
        """The angle of each beam in the robot's frame."""
        return self.angle_min + self.angle_increment * np.arange(beams)


@dataclass(frozen=True)
class Scan:
    """A decoded scan message."""

    t: float
    pose: tuple[float, float, float]
    geometry: ScanGeometry
    ranges: np.ndarray  # float32
    frame_id: str = "base_scan"
    robot: str | None = None
    seq: int | None = None


def scan_message(robot: str, t: float, seq: int, pose: tuple[float, float, float],
                 geometry: ScanGeometry, ranges: np.ndarray, frame_id: str = "base_scan"
                 ) -> dict[str, Any]:
    """The message of a scan (``ranges`` packed as little-endian float32)."""
    return {
        "robot": robot, "t": float(t), "seq": int(seq), "frame_id": frame_id,
        "pose": [float(pose[0]), float(pose[1]), float(pose[2])],
        **{f: float(getattr(geometry, f)) for f in GEOMETRY_FIELDS},
        "ranges": np.asarray(ranges, dtype=RANGES_DTYPE).tobytes(),
    }


def decode_scan(payload: bytes | bytearray | memoryview) -> Scan:
    """Size check, decode and validate a scan message."""
    value, _ = decode_message(payload, MAX_SCAN_PAYLOAD_BYTES, "scan", f" ({MAX_BEAMS} beams)",
                              ScanMessageError)
    return scan_from_value(value)


def scan_from_value(value: Any) -> Scan:
    """Validate an already decoded scan message."""
    if not isinstance(value, dict):
        raise ScanMessageError(f"a scan must be an object, got {describe(value)}",
                               field="payload")
    check_keys(value, SCAN_KEYS, "scan", ScanMessageError)
    for key in ("t", "pose", *GEOMETRY_FIELDS, "ranges"):
        if key not in value:
            raise ScanMessageError(f"scan has no '{key}'", field=key)
    t = _finite(value["t"], "t")
    pose = value["pose"]
    if not isinstance(pose, list | tuple) or len(pose) != 3:
        raise ScanMessageError(f"pose must be [x, y, yaw], got {describe(pose)}", field="pose")
    xyz = tuple(_finite(p, f"pose[{k}]") for k, p in enumerate(pose))
    for key in ("robot", "frame_id"):
        name = value.get(key, "")
        if not isinstance(name, str) or len(name) > MAX_NAME_LENGTH:
            raise ScanMessageError(f"{key} must be a string of at most {MAX_NAME_LENGTH} "
                                   f"characters, got {describe(name)}", field=key)
    seq = value.get("seq")
    if seq is not None and (isinstance(seq, bool) or not isinstance(seq, int)):
        raise ScanMessageError(f"seq must be an integer, got {describe(seq)}", field="seq")
    geometry = ScanGeometry.of(value)
    ranges = _ranges(value["ranges"])
    geometry.check(len(ranges))
    return Scan(t, xyz, geometry, ranges, value.get("frame_id", "base_scan"),
                value.get("robot"), seq)


def _ranges(raw: Any) -> np.ndarray:
    if isinstance(raw, bytes | bytearray | memoryview):
        b = bytes(raw)
        if len(b) % RANGES_DTYPE.itemsize:
            raise ScanMessageError(f"ranges: packed array of {len(b)} bytes is not a whole "
                                   "number of float32", field="ranges")
        return np.frombuffer(b, dtype=RANGES_DTYPE)
    if not isinstance(raw, list):
        raise ScanMessageError(f"ranges must be packed float32 bytes or a list of numbers, "
                               f"got {describe(raw)}", field="ranges")
    if len(raw) > MAX_BEAMS:
        raise ScanMessageError(f"ranges has {len(raw)} beams; a scan has 1 to {MAX_BEAMS}",
                               field="ranges")
    bad = next((k for k, v in enumerate(raw)
                if isinstance(v, bool) or not isinstance(v, int | float)), None)
    if bad is not None:
        raise ScanMessageError(f"ranges[{bad}] must be a number, got {describe(raw[bad])}",
                               field="ranges")
    try:
        return np.asarray(raw, dtype=RANGES_DTYPE)
    except OverflowError as exc:  # an integer beyond any float
        raise ScanMessageError(f"ranges: {exc}", field="ranges") from exc
