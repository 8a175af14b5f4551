"""The ROS 2 dialect's bytes against software nobody here wrote: the ROS 2 Python packages
from PyPI (rclpy's serialiser and the type hashes their wheels ship) and zenoh-ext's
serialiser (which produces rmw_zenoh's attachment)."""

from __future__ import annotations

import importlib
import json
import math
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh.ext
from rclpy.serialization import deserialize_message, serialize_message

from twr.planner.occupancy import OccupancyGrid
from twr.services.ros2 import attachment, messages, names
from twr.services.ros2.messages import (
    JOINT_STATE,
    LASER_SCAN,
    OCCUPANCY_GRID,
    ODOMETRY,
    PATH,
    POSE_STAMPED,
    TWIST,
    TWIST_STAMPED,
    TYPES,
    MessageError,
    codec,
    laser_scan_of,
    occupancy_grid_of,
    odometry_of,
    path_of,
    pose_of,
    twist_of,
)
from twr.services.wire.scans import ScanGeometry

CODEC = codec("jazzy")


def ros_class(ros_type: str):
    pkg, _, name = ros_type.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def wheel_hash(ros_type: str) -> str:
    pkg, _, name = ros_type.split("/")
    doc = json.loads((Path(sys.prefix) / "share" / pkg / "msg" / f"{name}.json").read_text())
    return doc["type_hashes"][0]["hash_string"]


@pytest.mark.parametrize("ros_type", TYPES)
def test_type_hashes_equal_those_the_ros_wheels_ship(ros_type: str) -> None:
    assert CODEC.type_hash(ros_type) == wheel_hash(ros_type)
    assert codec("humble").type_hash(ros_type) == names.NO_HASH


def samples() -> dict[str, object]:
    """Non-trivial values: odd-length frames, non-zero stamps, several poses."""
    c = CODEC
    return {
        TWIST: c.twist(0.2, -1.25),
        TWIST_STAMPED: c.twist_stamped(-0.05, 2.5, 1734450000.125, "base_link"),
        POSE_STAMPED: c.pose_stamped(1.5, -2.25, 2.0, 17.5, "odom"),
        ODOMETRY: c.odometry(0.3, 0.4, -3.0, 0.21, -0.7, 42.000001, "odom", "base_footprint"),
        PATH: c.path([0.0, 0.5, 1.0], [0.0, 0.25, -0.5], [0.0, 1.0, -2.5], 3.25, "odom"),
        JOINT_STATE: c.joint_state(["wheel_left_joint", "wheel_right_joint"], [1.5, -2.0],
                                   [3.0, 3.5], [0.01, -0.02], 5.5),
        LASER_SCAN: c.laser_scan(GEOMETRY, [1.0, np.inf, -np.inf, 0.5, 3.25], 8.5, "base_scan"),
        OCCUPANCY_GRID: c.occupancy_grid(GRID, 9.25),
    }


# Five beams, a 3 x 2 map: values that float32 (LaserScan, MapMetaData) holds exactly.
GEOMETRY = ScanGeometry(-0.5, 1.5, 0.5, 0.0, 0.25, 0.125, 3.5)
GRID = OccupancyGrid(0.0625, (-1.5, 2.25, 0.5), np.array([[0, 100, -1], [50, 0, 100]], np.int8),
                     "odom")


def plain(msg: object) -> object:
    """Field values of a rosbags or rclpy message, for comparison."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {k: plain(getattr(msg, k)) for k in msg.get_fields_and_field_types()}
    if hasattr(msg, "__dataclass_fields__"):
        return {k: plain(getattr(msg, k)) for k in msg.__dataclass_fields__
                if not k.startswith("__")}
    if isinstance(msg, list | tuple | np.ndarray) or type(msg).__name__ == "array":
        return [plain(v) for v in msg]
    if isinstance(msg, np.generic):
        return msg.item()
    return msg


@pytest.mark.parametrize("ros_type", list(samples()))
def test_our_cdr_is_what_rclpy_reads_and_writes(ros_type: str) -> None:
    ours = samples()[ros_type]
    raw = CODEC.serialize(ours, ros_type)
    theirs = deserialize_message(raw, ros_class(ros_type))  # rclpy reads our bytes ...
    assert plain(theirs) == plain(ours)
    back = CODEC.deserialize(serialize_message(theirs), ros_type)  # ... and we read rclpy's
    assert plain(back) == plain(ours)
    # Byte for byte, except the CDR padding rclpy leaves uninitialised: rclpy's bytes,
    # re-serialised from what they decode to, are ours.
    assert CODEC.serialize(back, ros_type) == raw


def test_twist_bytes_as_rclpy_writes_them() -> None:
    raw = CODEC.serialize(CODEC.twist(0.2, 1.0), TWIST)
    assert raw == serialize_message(deserialize_message(raw, ros_class(TWIST)))
    assert raw[:4] == b"\x00\x01\x00\x00" and len(raw) == 52
    assert struct.unpack_from("<6d", raw, 4) == (0.2, 0.0, 0.0, 0.0, 0.0, 1.0)


def test_readers() -> None:
    s = samples()
    assert twist_of(s[TWIST], TWIST) == (0.2, -1.25)
    assert twist_of(s[TWIST_STAMPED], TWIST_STAMPED) == (-0.05, 2.5)
    x, y, yaw = pose_of(s[POSE_STAMPED].pose)
    assert (x, y) == (1.5, -2.25) and yaw == pytest.approx(2.0, abs=1e-12)
    odo = odometry_of(s[ODOMETRY])
    assert (odo.frame, odo.child_frame, odo.v, odo.omega) == ("odom", "base_footprint", 0.21,
                                                              -0.7)
    assert odo.t == pytest.approx(42.000001, abs=1e-9)
    assert odo.yaw == pytest.approx(-3.0, abs=1e-12)
    frame, pts, yaws = path_of(s[PATH], 10)
    assert frame == "odom" and pts.tolist() == [[0.0, 0.0], [0.5, 0.25], [1.0, -0.5]]
    assert yaws == pytest.approx([0.0, 1.0, -2.5], abs=1e-12)
    # An unnormalised quaternion has the same yaw.
    msg = CODEC.pose_stamped(0.0, 0.0, 0.7, 0.0, "odom")
    q = msg.pose.orientation
    q.z, q.w = 3.0 * q.z, 3.0 * q.w
    assert pose_of(msg.pose)[2] == pytest.approx(0.7, abs=1e-12)


def test_readers_name_what_is_wrong() -> None:
    msg = CODEC.odometry(0.0, 0.0, 0.0, 0.1, 0.0, 1.0, "odom", "base_footprint")
    msg.pose.pose.position.x = math.nan
    with pytest.raises(MessageError, match=r"pose\.pose\.position\.x must be finite") as err:
        odometry_of(msg)
    assert err.value.field == "pose.pose.position.x" and err.value.code == "non_finite"
    zero = CODEC.pose_stamped(0.0, 0.0, 0.0, 0.0, "odom")
    zero.pose.orientation.w = 0.0
    with pytest.raises(MessageError, match="zero quaternion"):
        pose_of(zero.pose)
    empty = CODEC.path([], [], [], 0.0, "odom")
    with pytest.raises(MessageError, match="no poses"):
        path_of(empty, 10)
    with pytest.raises(MessageError, match="at most 2") as err:
        path_of(samples()[PATH], 2)
    assert err.value.code == "too_many_points"
    raw = CODEC.serialize(samples()[ODOMETRY], ODOMETRY)
    with pytest.raises(MessageError, match="left over"):
        CODEC.deserialize(raw, TWIST)
    with pytest.raises(MessageError, match="malformed CDR"):
        CODEC.deserialize(raw[:40], ODOMETRY)
    with pytest.raises(MessageError, match="not CDR"):
        CODEC.deserialize(b"\x07\x07", ODOMETRY)


def test_scan_and_map_readers() -> None:
    scan = laser_scan_of(samples()[LASER_SCAN])
    assert scan.t == 8.5 and scan.frame == "base_scan" and scan.geometry == GEOMETRY
    assert scan.ranges.dtype == np.float32 and scan.ranges[1] == np.inf
    grid = occupancy_grid_of(samples()[OCCUPANCY_GRID])
    assert grid.origin == pytest.approx(GRID.origin, abs=1e-12) and grid.frame_id == "odom"
    assert grid.resolution == 0.0625 and (grid.data == GRID.data).all()


def bad_scan(**change: object) -> object:
    msg = samples()[LASER_SCAN]
    for k, v in change.items():
        setattr(msg, k, v)
    return msg


@pytest.mark.parametrize(("change", "field", "code"), [
    ({"angle_min": math.nan}, "angle_min", "non_finite"),
    ({"range_max": math.inf}, "range_max", "non_finite"),
    ({"angle_increment": 0.0}, "angle_increment", "bad_message"),
    ({"angle_increment": -0.5}, "angle_increment", "bad_message"),
    ({"range_max": 0.1}, "range_max", "bad_message"),
    ({"scan_time": -1.0}, "scan_time", "bad_message"),
    ({"ranges": np.ones(9, np.float32)}, "ranges", "bad_message"),
    ({"ranges": np.ones(0, np.float32)}, "ranges", "bad_message"),
    ({"intensities": np.ones(2, np.float32)}, "intensities", "bad_message"),
    ({"angle_max": 40.0, "angle_increment": 8.0}, "angle_max", "bad_message"),
])
def test_bad_scans_name_the_field(change: dict, field: str, code: str) -> None:
    with pytest.raises(MessageError) as err:
        laser_scan_of(bad_scan(**change))
    assert (err.value.field, err.value.code) == (field, code)
    assert field in err.value.message


def test_bad_maps_name_the_field() -> None:
    def bad(edit) -> MessageError:
        msg = samples()[OCCUPANCY_GRID]
        edit(msg)
        with pytest.raises(MessageError) as err:
            occupancy_grid_of(msg)
        assert err.value.field in err.value.message
        return err.value

    assert bad(lambda m: setattr(m.info, "resolution", math.nan)).field == "info.resolution"
    assert bad(lambda m: setattr(m.info, "resolution", 0.0)).field == "info.resolution"
    assert bad(lambda m: setattr(m.info, "width", 0)).field == "info.width"
    assert bad(lambda m: setattr(m.info, "height", 3)).field == "data"
    assert bad(lambda m: setattr(m, "data", np.array([0, 0, 0, 0, 0, -5], np.int8))
               ).field == "data"
    assert bad(lambda m: setattr(m.info.origin.position, "y", math.inf)
               ).code == "non_finite"
    assert bad(lambda m: setattr(m.info.origin.orientation, "x", 0.5)
               ).field == "info.origin.orientation"
    assert bad(lambda m: setattr(m.info.origin.position, "x", 1e7)).field == "info.origin"
    raw = CODEC.serialize(samples()[OCCUPANCY_GRID], OCCUPANCY_GRID)
    with pytest.raises(MessageError) as err:  # the limit of a topic, before decoding
        CODEC.deserialize(raw, OCCUPANCY_GRID, max_bytes=len(raw) - 1)
    assert err.value.code == "payload_too_large"


def test_attachment_is_zenoh_ext_serialisation() -> None:
    gid = bytes(range(16))
    ours = attachment.encode(7, 1_734_450_000_123_456_789, gid)
    theirs = zenoh.ext.z_serialize((zenoh.ext.Int64(7), zenoh.ext.Int64(1_734_450_000_123_456_789),
                                    gid)).to_bytes()
    assert ours == theirs and len(ours) == attachment.SIZE
    back = attachment.parse(theirs)
    assert (back.sequence, back.timestamp_ns, back.gid) == (7, 1_734_450_000_123_456_789, gid)
    legacy = attachment.encode(7, 11, gid, legacy=True)
    assert len(legacy) == attachment.LEGACY_SIZE and attachment.parse(legacy).sequence == 7
    for bad in (None, b"", ours[:-1], ours + b"x", b"\x00" * 33, legacy[:-3]):
        with pytest.raises(attachment.AttachmentError):
            attachment.parse(bad)


def test_graph_tokens() -> None:
    qos = names.QoS(depth=10)
    tok = names.entity_token("MP", 0, "1234567890abcdef", 0, 1, "/", "twr_bridge",
                             "/r1/cmd_vel", TWIST, CODEC.type_hash(TWIST), qos)
    assert tok == ("@ros2_lv/0/1234567890abcdef/0/1/MP/%/%/twr_bridge/%r1%cmd_vel/"
                   "geometry_msgs::msg::dds_::Twist_/" + CODEC.type_hash(TWIST)
                   + "/1:2:1,10:9223372036,854775807:9223372036,854775807:1,"
                   "9223372036,854775807")
    ent = names.parse_token(tok)
    assert (ent.kind, ent.topic, ent.ros_type, ent.node) == ("MP", "/r1/cmd_vel", TWIST,
                                                            "twr_bridge")
    assert names.data_key(0, "/r1/cmd_vel", TWIST, CODEC.type_hash(TWIST)) == (
        "0/r1/cmd_vel/geometry_msgs::msg::dds_::Twist_/" + CODEC.type_hash(TWIST))
    assert names.split_data_key("3/a/b/nav_msgs::msg::dds_::Path_/h") == (3, "/a/b", PATH, "h")
    assert names.resolve("/r1", "cmd_vel") == "/r1/cmd_vel"
    assert names.resolve("/", "cmd_vel") == "/cmd_vel"
    assert names.resolve("/r1", "/odom") == "/odom"
    for bad in ("r1", "/r1//x", "/1r", "/r-1", "/r1/"):
        with pytest.raises(ValueError):
            names.validate_name(bad, "namespace")


@pytest.mark.parametrize("frame", ["", "o", "odom", "map_frame_7"])
def test_path_size_is_read_before_decoding(frame: str) -> None:
    n = 7
    msg = CODEC.path(np.arange(n) * 0.1, np.zeros(n), np.zeros(n), 3.25, frame)
    raw = CODEC.serialize(msg, PATH)
    assert messages.path_size(raw) == n
    theirs = serialize_message(deserialize_message(raw, ros_class(PATH)))  # rclpy's bytes
    assert messages.path_size(theirs) == n
    messages.check_path_size(raw, n)
    with pytest.raises(MessageError, match="7 poses, at most 6") as err:
        messages.check_path_size(raw, 6)
    assert (err.value.code, err.value.field) == ("too_many_points", "poses")
    # A header that claims more than the bytes hold, and bytes that are not CDR.
    huge = bytearray(raw)
    huge[12:16] = struct.pack("<I", 1 << 30)
    for bad in (bytes(huge), raw[:10], b"\x07" * 40):
        with pytest.raises(MessageError):
            messages.check_path_size(bad, 10)


def test_joint_state_reader() -> None:
    msg = CODEC.joint_state(["ns/wheel_left_joint", "ns/wheel_right_joint"], [1.0, 2.0],
                            [0.1, 0.2], [0.03, -0.04], 5.5, "base_link")
    js = messages.joint_state_of(deserialize_message(CODEC.serialize(msg, JOINT_STATE),
                                                     ros_class(JOINT_STATE)))
    assert js.t == 5.5 and js.names == ("ns/wheel_left_joint", "ns/wheel_right_joint")
    assert js.efforts(("wheel_right_joint", "wheel_left_joint")) == (-0.04, 0.03)
    assert js.efforts(("wheel_right_joint", "caster_joint")) is None
    # A TurtleBot3 publishes no efforts.
    tb3 = CODEC.joint_state(["wheel_left_joint", "wheel_right_joint"], [1.0, 2.0], [0.1, 0.2],
                            [], 5.5)
    assert messages.joint_state_of(tb3).efforts(("wheel_right_joint",
                                                 "wheel_left_joint")) is None
    short = CODEC.joint_state(["a", "b"], [1.0], [], [], 0.0)
    with pytest.raises(MessageError, match="position has 1 values for 2 joints"):
        messages.joint_state_of(short)
    nan = CODEC.joint_state(["wheel_left_joint", "wheel_right_joint"], [], [],
                            [math.nan, 0.0], 0.0)
    with pytest.raises(MessageError, match=r"effort\[0\] must be finite") as err:
        messages.joint_state_of(nan).efforts(("wheel_right_joint", "wheel_left_joint"))
    assert err.value.code == "non_finite"
