"""ROS 2 messages as CDR bytes (rosbags' typestore: no hand-written CDR) and their meaning for
the planner: twists, poses, paths, odometry, joint states, occupancy grids, laser scans.

Type hashes are the typestore's (RIHS01, equal to those the ROS 2 packages ship; checked in
tests/test_ros2_messages.py against the ROS 2 Python wheels); Humble puts no hash on the wire.
Readers validate what they take (finite numbers, a known frame, a bounded size) and raise
:class:`MessageError` naming the field, so a bridge can report a bad sample and go on.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from twr.planner.errors import MapError
from twr.planner.occupancy import OccupancyGrid
from twr.services.wire.scans import GEOMETRY_FIELDS, RANGES_DTYPE, ScanGeometry, ScanMessageError

from .names import DEFAULT_DISTRO, DISTROS, NO_HASH

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
PATH = "nav_msgs/msg/Path"
JOINT_STATE = "sensor_msgs/msg/JointState"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
TYPES = (TWIST, TWIST_STAMPED, POSE_STAMPED, ODOMETRY, PATH, JOINT_STATE, OCCUPANCY_GRID,
         LASER_SCAN)

MAX_MESSAGE_BYTES = 8 << 20  # larger samples are refused before they are decoded
_STORES = {"jazzy": Stores.ROS2_JAZZY, "humble": Stores.ROS2_HUMBLE}


class MessageError(ValueError):
    """A ROS message is unusable; ``code`` and ``field`` as on the rest of the wire."""

    def __init__(self, message: str, field: str | None = None, code: str = "bad_message"
                 ) -> None:
        super().__init__(message)
        self.message = message
        self.field = field
        self.code = code


@dataclass(frozen=True)
class Stamp:
    sec: int
    nanosec: int

    @classmethod
    def of(cls, t: float) -> Stamp:
        sec = math.floor(t)
        return cls(int(sec), min(int(round((t - sec) * 1e9)), 999_999_999))

    @property
    def seconds(self) -> float:
        return self.sec + 1e-9 * self.nanosec


class Codec:
    """CDR for one ROS distribution: type hashes, (de)serialisation, message builders."""

    def __init__(self, distro: str = DEFAULT_DISTRO) -> None:
        if distro not in DISTROS:
            raise ValueError(f"unknown ROS distribution {distro!r}; expected one of "
                             f"{', '.join(DISTROS)}")
        self.distro = distro
        self.store = get_typestore(_STORES[distro])
        self.types = self.store.types
        self._hashes = {t: self.store.hash_rihs01(t) for t in TYPES}

    # ---------------------------------------------------------------- bytes
    def type_hash(self, ros_type: str) -> str:
        """The hash chunk of the type's data key (none before Iron)."""
        return NO_HASH if self.distro == "humble" else self._hashes[ros_type]

    def real_hash(self, ros_type: str) -> str:
        """The type's RIHS01 hash (whatever the distribution puts on the wire)."""
        return self._hashes[ros_type]

    def serialize(self, msg: Any, ros_type: str) -> bytes:
        return bytes(self.store.serialize_cdr(msg, ros_type))

    def deserialize(self, raw: bytes, ros_type: str, max_bytes: int = MAX_MESSAGE_BYTES) -> Any:
        """Decode CDR; tolerant of trailing bytes (rclpy pads its serialised size), strict
        on everything else.  Raises :class:`MessageError`."""
        if len(raw) > max_bytes:
            raise MessageError(f"{ros_type} sample of {len(raw)} bytes exceeds the limit of "
                               f"{max_bytes} bytes", "payload", "payload_too_large")
        if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
            raise MessageError(f"{ros_type} sample is not CDR (bad encapsulation header)",
                               "payload")
        md = self.store.get_msgdef(ros_type)
        decode = md.deserialize_cdr_le if raw[1] else md.deserialize_cdr_be
        try:
            msg, used = decode(memoryview(raw)[4:], 0, md.cls, self.store)
        except Exception as exc:  # the generated decoders raise struct.error, IndexError, ...
            raise MessageError(f"{ros_type} sample is malformed CDR: {type(exc).__name__}: "
                               f"{exc}", "payload") from exc
        if used + 4 > len(raw) or len(raw) - (used + 4) > 8:
            raise MessageError(f"{ros_type} sample has {len(raw) - 4 - used} bytes left over "
                               "after the message (not this type?)", "payload")
        return msg

    # ---------------------------------------------------------------- builders
    def header(self, t: float, frame: str) -> Any:
        s = Stamp.of(t)
        T = self.types
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=s.sec, nanosec=s.nanosec), frame_id=frame)

    def _vec(self, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
        return self.types["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def twist(self, v: float, omega: float) -> Any:
        return self.types[TWIST](linear=self._vec(v), angular=self._vec(0.0, 0.0, omega))

    def twist_stamped(self, v: float, omega: float, t: float, frame: str) -> Any:
        return self.types[TWIST_STAMPED](header=self.header(t, frame),
                                         twist=self.twist(v, omega))

    def pose(self, x: float, y: float, yaw: float) -> Any:
        T = self.types
        qz, qw = math.sin(0.5 * yaw), math.cos(0.5 * yaw)
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=qz, w=qw))

    def pose_stamped(self, x: float, y: float, yaw: float, t: float, frame: str) -> Any:
        return self.types[POSE_STAMPED](header=self.header(t, frame), pose=self.pose(x, y, yaw))

    def path(self, xs: Any, ys: Any, yaws: Any, t: float, frame: str) -> Any:
        hdr = self.header(t, frame)
        poses = [self.types[POSE_STAMPED](header=hdr, pose=self.pose(x, y, a))
                 for x, y, a in zip(xs, ys, yaws, strict=True)]
        return self.types[PATH](header=hdr, poses=poses)

    def odometry(self, x: float, y: float, yaw: float, v: float, omega: float, t: float,
                 frame: str, child_frame: str) -> Any:
        T = self.types
        zeros = np.zeros(36, dtype=np.float64)
        return T[ODOMETRY](
            header=self.header(t, frame), child_frame_id=child_frame,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(x, y, yaw),
                                                           covariance=zeros),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=self.twist(v, omega),
                                                             covariance=zeros.copy()))

    def joint_state(self, names: list[str], position: Any, velocity: Any, effort: Any,
                    t: float, frame: str = "") -> Any:
        return self.types[JOINT_STATE](
            header=self.header(t, frame), name=list(names),
            position=np.asarray(position, dtype=np.float64),
            velocity=np.asarray(velocity, dtype=np.float64),
            effort=np.asarray(effort, dtype=np.float64))

    def laser_scan(self, geometry: ScanGeometry, ranges: Any, t: float, frame: str) -> Any:
        """A sensor_msgs/LaserScan of ``ranges`` (no intensities)."""
        return self.types[LASER_SCAN](
            header=self.header(t, frame),
            **{f: float(getattr(geometry, f)) for f in GEOMETRY_FIELDS},
            ranges=np.asarray(ranges, dtype=np.float32),
            intensities=np.zeros(0, dtype=np.float32))

    def occupancy_grid(self, grid: OccupancyGrid, t: float) -> Any:
        """A nav_msgs/OccupancyGrid of ``grid`` (its frame, the origin's yaw as a rotation
        about z)."""
        T = self.types
        x, y, yaw = grid.origin
        hdr = self.header(t, grid.frame_id)
        info = T["nav_msgs/msg/MapMetaData"](
            map_load_time=hdr.stamp, resolution=float(grid.resolution), width=grid.width,
            height=grid.height, origin=self.pose(x, y, yaw))
        return T[OCCUPANCY_GRID](header=hdr, info=info, data=grid.data.ravel().copy())


@lru_cache(maxsize=4)
def codec(distro: str = DEFAULT_DISTRO) -> Codec:
    """The shared :class:`Codec` of a distribution (a typestore is built once)."""
    return Codec(distro)


# -------------------------------------------------------------------- readers
def _finite(value: Any, field: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise MessageError(f"{field} must be a number, got {value!r}", field) from exc
    if not math.isfinite(out):
        raise MessageError(f"{field} must be finite, got {out!r}", field, "non_finite")
    return out


def stamp_of(header: Any, field: str = "header.stamp") -> float:
    """Seconds of a header's stamp."""
    sec, nsec = header.stamp.sec, header.stamp.nanosec
    if not 0 <= nsec < 1_000_000_000:
        raise MessageError(f"{field}.nanosec must be in [0, 1e9), got {nsec}", field)
    return sec + 1e-9 * nsec


def yaw_of(q: Any, field: str) -> float:
    """Yaw of a quaternion (rotation about z of a planar pose); the quaternion need not be
    normalised, but it must not be zero."""
    x, y, z, w = (_finite(getattr(q, k), f"{field}.{k}") for k in ("x", "y", "z", "w"))
    n = x * x + y * y + z * z + w * w
    if n < 1e-12:
        raise MessageError(f"{field} is a zero quaternion (no orientation)", field)
    # Both arguments scale with |q|^2: no normalisation needed.
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def pose_of(pose: Any, field: str = "pose") -> tuple[float, float, float]:
    """(x, y, yaw) of a geometry_msgs/Pose."""
    return (_finite(pose.position.x, f"{field}.position.x"),
            _finite(pose.position.y, f"{field}.position.y"),
            yaw_of(pose.orientation, f"{field}.orientation"))


def twist_of(msg: Any, ros_type: str) -> tuple[float, float]:
    """(v, omega) of a Twist or TwistStamped."""
    tw = msg.twist if ros_type == TWIST_STAMPED else msg
    return (_finite(tw.linear.x, "twist.linear.x"), _finite(tw.angular.z, "twist.angular.z"))


@dataclass(frozen=True)
class Odometry:
    """What the planner takes from a nav_msgs/Odometry: the pose in its frame and the twist
    in the child frame (the robot's)."""

    t: float
    frame: str
    child_frame: str
    x: float
    y: float
    yaw: float
    v: float
    omega: float


def odometry_of(msg: Any) -> Odometry:
    x, y, yaw = pose_of(msg.pose.pose, "pose.pose")
    tw = msg.twist.twist
    return Odometry(stamp_of(msg.header), msg.header.frame_id, msg.child_frame_id, x, y, yaw,
                    _finite(tw.linear.x, "twist.twist.linear.x"),
                    _finite(tw.angular.z, "twist.twist.angular.z"))


def path_of(msg: Any, max_poses: int) -> tuple[str, np.ndarray, np.ndarray]:
    """(frame, points (N, 2), yaws (N,)) of a nav_msgs/Path; every pose in the path's frame
    (a pose stamped in another frame is an error)."""
    n = len(msg.poses)
    if n == 0:
        raise MessageError("path has no poses", "poses")
    if n > max_poses:
        raise MessageError(f"path has {n} poses, at most {max_poses} are accepted", "poses",
                           "too_many_points")
    frame = msg.header.frame_id
    pts = np.empty((n, 2))
    yaws = np.empty(n)
    for i, ps in enumerate(msg.poses):
        if ps.header.frame_id not in ("", frame):
            raise MessageError(f"poses[{i}] is in frame {ps.header.frame_id!r}, the path in "
                               f"{frame!r}", f"poses[{i}].header.frame_id", "unknown_frame")
        pts[i, 0], pts[i, 1], yaws[i] = pose_of(ps.pose, f"poses[{i}].pose")
    return frame, pts, yaws


def path_size(raw: bytes) -> int:
    """The number of poses a nav_msgs/Path sample declares, read from its CDR without
    decoding it (the sequence length after the header), so that a huge path is refused
    before it is decoded; raises :class:`MessageError` when the bytes are too short."""
    if len(raw) < 16 or raw[0] != 0 or raw[1] not in (0, 1):
        raise MessageError(f"{PATH} sample is not CDR (bad encapsulation header or too "
                           "short)", "payload")
    end = "<" if raw[1] else ">"
    # After the 4-byte encapsulation: stamp (int32, uint32), frame_id (uint32 length with its
    # NUL, the bytes), then the poses' uint32 count aligned to 4.
    (n_frame,) = struct.unpack_from(end + "I", raw, 12)
    at = 4 + ((12 + n_frame + 3) & ~3)
    if at + 4 > len(raw):
        raise MessageError(f"{PATH} sample ends inside its header (frame_id of {n_frame} "
                           "bytes)", "header.frame_id")
    return int(struct.unpack_from(end + "I", raw, at)[0])


def check_path_size(raw: bytes, max_poses: int) -> None:
    """Refuse a Path sample of more than ``max_poses`` poses before decoding it."""
    n = path_size(raw)
    if n > max_poses:
        raise MessageError(f"path has {n} poses, at most {max_poses} are accepted", "poses",
                           "too_many_points")


@dataclass(frozen=True)
class JointState:
    """A sensor_msgs/JointState: names and their position, velocity and effort (each empty
    or one value per name, as ROS defines it)."""

    t: float
    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def index(self, joint: str) -> int | None:
        """Where ``joint`` is, by its name or its name under a namespace (a TurtleBot3 with
        a namespace names its wheels ``<ns>/wheel_left_joint``)."""
        for i, name in enumerate(self.names):
            if name == joint or name.endswith("/" + joint):
                return i
        return None

    def efforts(self, joints: tuple[str, ...]) -> tuple[float, ...] | None:
        """The effort of each of ``joints``; None when the message carries no efforts or
        lacks one of them (a TurtleBot3 publishes none)."""
        if not len(self.effort):
            return None
        idx = [self.index(j) for j in joints]
        if any(i is None for i in idx):
            return None
        return tuple(_finite(self.effort[i], f"effort[{i}]") for i in idx)


def joint_state_of(msg: Any) -> JointState:
    names = tuple(str(n) for n in msg.name)
    arrays = {}
    for field in ("position", "velocity", "effort"):
        arr = np.asarray(getattr(msg, field), dtype=np.float64)
        if len(arr) not in (0, len(names)):
            raise MessageError(f"{field} has {len(arr)} values for {len(names)} joints "
                               "(none, or one per name)", field)
        arrays[field] = arr
    return JointState(stamp_of(msg.header), names, **arrays)


# ROS field of each field of planner.occupancy's checks (a MapError names the latter).
_GRID_FIELDS = {"resolution": "info.resolution", "origin": "info.origin",
                "width": "info.width", "height": "info.height", "data": "data",
                "frame_id": "header.frame_id"}


def occupancy_grid_of(msg: Any) -> OccupancyGrid:
    """The occupancy grid of a nav_msgs/OccupancyGrid: its cells, resolution and origin (the
    pose of cell (0, 0)'s corner, a rotation about z only) checked as the planner's map
    messages are (planner/occupancy.py), every problem a MessageError naming the ROS field."""
    stamp_of(msg.header)
    info = msg.info
    res = _finite(info.resolution, "info.resolution")
    pos, q = info.origin.position, info.origin.orientation
    x = _finite(pos.x, "info.origin.position.x")
    y = _finite(pos.y, "info.origin.position.y")
    yaw = yaw_of(q, "info.origin.orientation")
    n2 = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w
    if (q.x * q.x + q.y * q.y) > 1e-6 * n2:
        raise MessageError("info.origin.orientation is not a rotation about z (a map is "
                           "planar)", "info.origin.orientation")
    try:
        return OccupancyGrid.from_cells(res, (x, y, yaw), int(info.width), int(info.height),
                                        np.asarray(msg.data, dtype=np.int8), msg.header.frame_id)
    except MapError as exc:
        field = _GRID_FIELDS.get(exc.field or "", exc.field or "data")
        raise MessageError(f"{field}: {exc}", field) from exc


@dataclass(frozen=True)
class LaserScan:
    """What a sensor_msgs/LaserScan says: its stamp and frame, its beams and ranges."""

    t: float
    frame: str
    geometry: ScanGeometry
    ranges: np.ndarray  # float32, REP 117's +-inf and NaN included


def laser_scan_of(msg: Any) -> LaserScan:
    """A LaserScan, checked: finite angles, times and limits, a non-zero increment that goes
    from angle_min towards angle_max, range_min < range_max, as many ranges as the angles make
    (within one), intensities none or one per range (wire/scans.py's rules)."""
    t = stamp_of(msg.header)
    values = {f: _finite(getattr(msg, f), f) for f in GEOMETRY_FIELDS}
    ranges = np.asarray(msg.ranges, dtype=RANGES_DTYPE)
    try:
        geometry = ScanGeometry.of(values)
        geometry.check(len(ranges))
    except ScanMessageError as exc:
        raise MessageError(exc.message, exc.field) from exc
    if len(msg.intensities) not in (0, len(ranges)):
        raise MessageError(f"intensities has {len(msg.intensities)} values for {len(ranges)} "
                           "ranges (none, or one per range)", "intensities")
    return LaserScan(t, msg.header.frame_id, geometry, ranges)
