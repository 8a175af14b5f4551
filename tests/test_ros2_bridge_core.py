"""The bridge's per-robot core without Zenoh (services/ros2_bridge/core.py and the pure
modules around it): every zero-twist case, the odometry checks, the state message, the
goals, the plan path, the rate-limited reports, the settings; and the whole loop closed on a
unicycle that a TurtleBot3 plan drives from an offset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twr import planner
from twr.planner.robot import load_robot
from twr.services.ros2 import names
from twr.services.ros2.messages import (
    PATH,
    TWIST,
    TWIST_STAMPED,
    MessageError,
    Odometry,
    codec,
    joint_state_of,
)
from twr.services.ros2_bridge.core import RobotCore
from twr.services.ros2_bridge.goals import drop_passed, goal_of_path, goal_of_pose
from twr.services.ros2_bridge.plan_path import plan_poses
from twr.services.ros2_bridge.reports import Reporter
from twr.services.ros2_bridge.settings import Settings, build_parser, parse_args
from twr.services.ros2_bridge.tracking import advance
from twr.services.wire import MSGPACK, encode, pack_f8
from twr.services.wire.references import build_reference, parse_reference

TB3 = load_robot("turtlebot3_burger")
C = codec("jazzy")
T0 = 1_765_500_000.0  # the robot's clock: epoch seconds
DT = 0.005


def make_core(**kw: object) -> RobotCore:
    return RobotCore("r1", TB3, Settings(**kw), T0)


def odom(t: float, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, v: float = 0.0,
         omega: float = 0.0, frame: str = "odom") -> Odometry:
    return Odometry(t, frame, "base_footprint", x, y, yaw, v, omega)


def line_segment(t0: float, n: int, v: float, hold: bool = False, plan_id: str = "p1",
                 seq: int = 1, epoch: str = "e1") -> bytes:
    """A wheels/ref payload: n samples of a straight line at speed v along +x from 0."""
    qd = np.full((n, 2), v / TB3.wheel_radius)
    k = np.arange(n)
    pose = np.column_stack((v * k * DT, np.zeros(n), np.zeros(n)))
    return encode(build_reference(robot="r1", plan_id=plan_id, epoch=epoch, seq=seq, t0=t0,
                                  dt=DT, qd=pack_f8(qd), qdd=pack_f8(np.zeros((n, 2))),
                                  tau_ff=pack_f8(np.zeros((n, 2))), hold=hold,
                                  pose=pack_f8(pose)), MSGPACK)


def types(core: RobotCore) -> list[str]:
    return [e["type"] for e in core.take_events()]


# ---------------------------------------------------------------------- zero twists
def test_zeros_after_start_then_quiet() -> None:
    """A bridge that crashed left its last command on the robot (the TurtleBot3 holds it):
    a new one sends zeros first, then nothing while idle."""
    core = make_core(zero_hold=0.5)
    cmd = core.tick(T0 + 0.05)
    assert cmd.publish and (cmd.v, cmd.omega) == (0.0, 0.0) and cmd.status == "idle"
    assert not core.tick(T0 + 0.6).publish


def test_tracking_then_holding_gives_zeros_then_quiet() -> None:
    core = make_core()
    assert core.on_odometry(odom(T0), T0, "/r1/odom") is not None
    core.on_reference(line_segment(T0 + 0.1, 40, 0.1, hold=True), T0)
    cmd = core.tick(T0 + 0.15)
    assert cmd.publish and cmd.status == "tracking" and cmd.plan_id == "p1"
    assert cmd.v == pytest.approx(0.1 + 0.0, abs=0.011) and cmd.v > 0.0
    core.on_odometry(odom(T0 + 0.3, x=0.02, v=0.1), T0 + 0.3, "/r1/odom")
    cmd = core.tick(T0 + 0.31)  # after the plan's last sample (t0 + 40 dt = T0 + 0.3)
    assert (cmd.v, cmd.omega, cmd.status, cmd.publish) == (0.0, 0.0, "holding", True)
    core.on_odometry(odom(T0 + 1.0, x=0.02), T0 + 1.0, "/r1/odom")
    cmd = core.tick(T0 + 1.0)
    assert cmd.status == "holding" and not cmd.publish  # zero_hold (0.5 s) is over
    assert "watchdog" not in types(core)


def test_stale_odometry_is_a_watchdog_episode() -> None:
    core = make_core(odom_timeout=0.3)
    core.on_odometry(odom(T0), T0, "/r1/odom")
    core.on_reference(line_segment(T0, 400, 0.15), T0)
    assert core.tick(T0 + 0.1).v > 0.0
    core.take_events()
    cmds = [core.tick(T0 + 0.35 + 0.05 * k) for k in range(10)]
    assert all((c.v, c.omega, c.status, c.publish) == (0.0, 0.0, "watchdog", True)
               for c in cmds)
    evs = core.take_events()
    assert [e["type"] for e in evs] == ["watchdog"]  # once per episode
    assert evs[0]["code"] == "odom_stale" and evs[0]["source"] == "bridge"
    # Fresh odometry again: tracking resumes, the episode is over.
    core.on_odometry(odom(T0 + 0.9, x=0.13, v=0.15), T0 + 0.9, "/r1/odom")
    cmd = core.tick(T0 + 0.92)
    assert cmd.status == "tracking" and cmd.v > 0.0
    assert types(core) == ["watchdog_cleared"]


def test_no_odometry_at_all_drives_nothing() -> None:
    core = make_core()
    core.on_reference(line_segment(T0, 400, 0.15), T0)
    cmd = core.tick(T0 + 0.1)
    assert (cmd.v, cmd.omega, cmd.status) == (0.0, 0.0, "idle")


def test_reference_gap_is_coasted_then_a_watchdog_until_at_rest() -> None:
    core = make_core(ref_timeout=0.2)
    core.on_odometry(odom(T0), T0, "/r1/odom")
    core.on_reference(line_segment(T0, 20, 0.15), T0)  # 0.1 s of references, no hold
    last = core.tick(T0 + 0.05)
    assert last.v > 0.0
    t = T0 + 0.05
    seen = []
    for k in range(1, 9):  # the gap: from T0 + 0.1
        t = T0 + 0.05 + 0.05 * k
        core.on_odometry(odom(t, x=0.15 * (t - T0), v=0.15), t, "/r1/odom")
        seen.append(core.tick(t))
    coasting = [c for c in seen if c.t < T0 + 0.1 + 0.2 - 1e-9]
    assert all((c.v, c.omega, c.status) == (last.v, last.omega, "tracking") for c in coasting)
    after = [c for c in seen if c.t >= T0 + 0.3 + 1e-9]
    assert after and all((c.v, c.omega, c.status) == (0.0, 0.0, "watchdog") for c in after)
    evs = core.take_events()
    assert [(e["type"], e.get("code")) for e in evs] == [("watchdog", "refs_stale")]
    assert core.ref_gaps >= len(seen) - 1
    # At rest: the episode ends, the robot is idle (zeros for zero_hold, then quiet).
    core.on_odometry(odom(t + 0.05, x=0.05), t + 0.05, "/r1/odom")
    assert core.tick(t + 0.05).status == "watchdog"
    cmd = core.tick(t + 0.1)
    assert (cmd.status, cmd.publish) == ("idle", True)
    assert types(core) == ["watchdog_cleared"]


@pytest.mark.parametrize("event", [
    {"type": "plan_cancelled", "plan_id": "p1", "reason": "simulator_gone"},
])
def test_a_cancelled_plan_is_dropped_at_once(event: dict) -> None:
    core = make_core()
    core.on_odometry(odom(T0), T0, "/r1/odom")
    core.on_reference(line_segment(T0, 400, 0.15), T0)
    assert core.tick(T0 + 0.1).v > 0.0
    core.on_event({"robot": "r1", "source": "planner", **event}, T0 + 0.12)
    cmd = core.tick(T0 + 0.15)
    assert (cmd.v, cmd.omega, cmd.status, cmd.publish) == (0.0, 0.0, "idle", True)
    assert "watchdog" not in types(core)


@pytest.mark.parametrize("event", [
    {"type": "goal_reached", "plan_id": "p1"},
    {"type": "stopped", "plan_id": None, "reason": "idle"},
    {"type": "stopped", "plan_id": "p1", "reason": "already_ending"},
])
def test_end_of_plan_and_stop_events_send_zeros(event: dict) -> None:
    core = make_core(zero_hold=0.5)
    core.on_odometry(odom(T0 + 1.0), T0 + 1.0, "/r1/odom")
    assert not core.tick(T0 + 1.0).publish  # idle, the start's zeros are over
    core.on_event({"robot": "r1", "source": "planner", **event}, T0 + 1.0)
    cmd = core.tick(T0 + 1.05)
    assert (cmd.v, cmd.omega, cmd.publish) == (0.0, 0.0, True)
    # The bridge's own events on the same key change nothing.
    core.on_event({"type": "plan_cancelled", "source": "bridge"}, T0 + 1.0)


def test_a_requested_stop_is_followed_as_its_own_plan() -> None:
    core = make_core()
    core.on_odometry(odom(T0), T0, "/r1/odom")
    core.on_reference(line_segment(T0, 400, 0.15), T0)
    core.on_event({"type": "stopped", "source": "planner", "reason": "requested",
                   "plan_id": "p2", "replaces": "p1", "t0": T0 + 0.2}, T0 + 0.1)
    core.on_reference(line_segment(T0 + 0.2, 30, 0.05, hold=True, plan_id="p2", seq=2),
                      T0 + 0.1)
    cmd = core.tick(T0 + 0.25)
    assert cmd.plan_id == "p2" and cmd.status == "tracking"
    core.on_odometry(odom(T0 + 0.4, x=0.03), T0 + 0.4, "/r1/odom")
    assert core.tick(T0 + 0.4).status == "holding"


# ---------------------------------------------------------------------- odometry
def test_a_single_jump_is_refused_and_changes_nothing() -> None:
    core = make_core()
    core.on_odometry(odom(T0), T0, "/r1/odom")
    assert core.on_odometry(odom(T0 + 0.05, x=5.0), T0 + 0.05, "/r1/odom") is None
    evs = core.take_events()
    assert evs[0]["type"] == "error" and evs[0]["error"]["code"] == "odom_jump"
    assert evs[0]["error"]["field"] == "pose.pose.position"
    assert core.on_odometry(odom(T0 + 0.1, x=0.01), T0 + 0.1, "/r1/odom") is not None
    assert core.robot_xy() == (0.01, 0.0)
    assert not core.odometry.jumped and not core.endpoint_reset


@pytest.mark.parametrize("bad, code, field", [
    (odom(T0 + 0.05, yaw=2.0), "odom_jump", "pose.pose.orientation"),
    (odom(T0 + 3.0), "odom_clock_jump", "header.stamp"),
    (odom(T0 - 1.0), "odom_out_of_order", "header.stamp"),
    (odom(T0), "odom_out_of_order", "header.stamp"),
    (odom(T0 + 0.05, frame="map"), "unknown_frame", "header.frame_id"),
])
def test_inconsistent_odometry_is_refused_naming_the_field(bad: Odometry, code: str,
                                                           field: str) -> None:
    core = make_core()
    core.on_odometry(odom(T0), T0, "/r1/odom")
    assert core.on_odometry(bad, T0 + 0.05, "/r1/odom") is None
    err = core.take_events()[0]["error"]
    assert (err["code"], err["field"]) == (code, field) and field in err["message"]


def test_odometry_reset_is_stale_then_rebased_and_the_plan_dropped() -> None:
    """The odometry jumps and stays (it was reset): refused and stale (the watchdog stops
    the robot) until rebase_samples samples agree; then the plan of the old frame is
    dropped, its further references refused, and the endpoint renewed."""
    core = make_core(odom_timeout=0.12)
    core.on_odometry(odom(T0, x=2.0), T0, "/r1/odom")
    core.on_reference(line_segment(T0, 400, 0.15, plan_id="p1"), T0)
    assert core.tick(T0 + 0.02).status == "tracking"
    core.take_events()
    statuses = []
    for k in range(1, 6):  # the reset odometry: at the origin, 5 samples
        t = T0 + 0.05 * k
        core.on_odometry(odom(t, x=0.0), t, "/r1/odom")
        statuses.append(core.tick(t + 0.01).status)
    assert statuses[-1] != "watchdog" and "watchdog" in statuses
    assert core.endpoint_reset
    evs = core.take_events()
    assert [e["type"] for e in evs].count("odometry_rebased") == 1
    rebased = next(e for e in evs if e["type"] == "odometry_rebased")
    assert rebased["plans_dropped"] == ["p1"] and rebased["code"] == "odom_jump"
    core.on_reference(line_segment(T0 + 0.3, 40, 0.15, plan_id="p1", seq=2), T0 + 0.3)
    assert core.tick(T0 + 0.31).status == "idle"  # p1 is refused
    core.on_reference(line_segment(T0 + 0.3, 40, 0.15, plan_id="p2", seq=3), T0 + 0.3)
    assert core.tick(T0 + 0.32).plan_id == "p2"  # a new plan is followed


def test_state_message() -> None:
    core = make_core()
    core.on_reference(line_segment(T0, 40, 0.1), T0)
    msg = core.on_odometry(odom(T0 + 0.01, 1.0, 2.0, 0.5, 0.1, 0.5), T0 + 0.02, "/r1/odom")
    R, L = TB3.wheel_radius, TB3.half_track
    assert msg["t"] == T0 + 0.01 and msg["wall"] == T0 + 0.02 and msg["time_scale"] == 1.0
    assert msg["pose"] == [1.0, 2.0, 0.5] and (msg["v"], msg["omega"]) == (0.1, 0.5)
    assert msg["qd"] == pytest.approx([(0.1 + L * 0.5) / R, (0.1 - L * 0.5) / R])
    assert msg["qd_ref"] == pytest.approx([0.1 / R, 0.1 / R])
    assert msg["tau"] is None  # no joint efforts (a TurtleBot3 publishes none)
    assert {"late_refs", "ref_gaps", "status", "plan_id", "seq", "robot"} <= set(msg)
    js = C.joint_state(["wheel_left_joint", "wheel_right_joint"], [], [], [0.01, -0.02],
                       T0 + 0.03)
    core.on_joint_state(joint_state_of(js), T0 + 0.03, "/r1/joint_states")
    msg = core.on_odometry(odom(T0 + 0.06, 1.0, 2.0, 0.5), T0 + 0.07, "/r1/odom")
    assert msg["tau"] == [-0.02, 0.01]  # right, left


def test_late_plan_start_is_counted() -> None:
    core = make_core()
    core.on_odometry(odom(T0), T0, "/r1/odom")
    core.on_reference(line_segment(T0 - 0.1, 40, 0.1), T0)
    assert core.late_refs == 1 and core.late_last == pytest.approx(0.1)
    assert "late_start" in types(core)


def test_references_of_a_retired_planner_and_duplicates_are_ignored() -> None:
    core = make_core()
    core.on_odometry(odom(T0), T0, "/r1/odom")
    core.on_reference(line_segment(T0, 400, 0.1, plan_id="a", seq=5, epoch="old"), T0)
    core.on_reference(line_segment(T0, 400, 0.15, plan_id="b", seq=1, epoch="new"), T0)
    core.on_reference(line_segment(T0, 400, 0.05, plan_id="c", seq=6, epoch="old"), T0)
    core.on_reference(line_segment(T0, 400, 0.05, plan_id="d", seq=1, epoch="new"), T0)
    assert core.tick(T0 + 0.1).plan_id == "b"
    core.on_reference(b"\xc1 not msgpack", T0)
    err = core.take_events()[-1]
    assert err["type"] == "error" and err["error"]["code"] == "bad_reference"


# ---------------------------------------------------------------------- reports
def test_reports_are_rate_limited_and_every_sample_counted() -> None:
    rep = Reporter(rate=5)
    bodies = [rep.report("/r1/odom", "bad_message", "x", "payload", T0 + 0.001 * k)
              for k in range(100)]
    sent = [b for b in bodies if b is not None]
    assert len(sent) == 5 and rep.counts[("/r1/odom", "bad_message")] == 100
    assert rep.flush(T0 + 0.5) == []  # the first suppressed report is < 1 s old
    summary = rep.flush(T0 + 1.2)
    assert summary == [{"type": "errors_suppressed", "topic": "/r1/odom", "suppressed": 95,
                        "suppressed_codes": {"bad_message": 95}}]
    again = rep.report("/r1/odom", "bad_message", "y", "payload", T0 + 1.3)
    assert again is not None and "suppressed" not in again


# ---------------------------------------------------------------------- goals
def test_goal_of_a_pose() -> None:
    for frame in ("odom", ""):
        goal = goal_of_pose(C.pose_stamped(1.0, -0.5, 1.2, 0.0, frame), "odom")
        assert goal["points"] == [[1.0, -0.5]] and goal["heading"] == pytest.approx(1.2)
    with pytest.raises(MessageError) as err:
        goal_of_pose(C.pose_stamped(1.0, -0.5, 1.2, 0.0, "map"), "odom")
    assert (err.value.code, err.value.field) == ("unknown_frame", "header.frame_id")
    nan = C.pose_stamped(1.0, -0.5, 1.2, 0.0, "odom")
    nan.pose.position.y = math.inf
    with pytest.raises(MessageError) as err:
        goal_of_pose(nan, "odom")
    assert (err.value.code, err.value.field) == ("non_finite", "pose.position.y")


def nav2_path(n: int = 200) -> object:
    """A global planner's path: a pose every 1 cm, 1 m along +x then 1 m along +y."""
    s = np.linspace(0.0, 2.0, n)
    xs, ys = np.minimum(s, 1.0), np.maximum(s - 1.0, 0.0)
    yaws = np.where(s < 1.0, 0.0, math.pi / 2)
    return C.path(xs, ys, yaws, 0.0, "odom")


def test_goal_of_a_dense_path_is_its_corners_from_the_robot() -> None:
    goal = goal_of_path(nav2_path(), "odom", (0.003, 0.001), 0.02, 10_000)
    assert np.allclose(goal["points"], [[1.0, 0.0], [1.0, 1.0]], atol=0.02)
    assert goal["heading"] == pytest.approx(math.pi / 2)
    # A robot half way along: the poses it has passed are dropped.
    goal = goal_of_path(nav2_path(), "odom", (0.5, 0.0), 0.02, 10_000)
    assert np.allclose(goal["points"], [[1.0, 0.0], [1.0, 1.0]], atol=0.02)
    assert goal["points"][0][0] > 0.5


def test_drop_passed() -> None:
    pts = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.2, 1.0]])
    assert drop_passed(pts, (0.15, 0.01), 0.02).tolist() == [[0.2, 0.0], [0.2, 1.0]]
    assert drop_passed(pts, (-1.0, 0.0), 0.02).tolist() == pts.tolist()  # not reached yet
    assert drop_passed(pts, (5.0, 5.0), 0.02).tolist() == [[0.2, 1.0]]  # the goal stays


def test_bad_paths_are_refused_naming_the_field() -> None:
    with pytest.raises(MessageError, match="no poses"):
        goal_of_path(C.path([], [], [], 0.0, "odom"), "odom", (0.0, 0.0), 0.02, 10)
    with pytest.raises(MessageError) as err:
        goal_of_path(nav2_path(20), "odom", (0.0, 0.0), 0.02, 10)
    assert err.value.code == "too_many_points"
    with pytest.raises(MessageError) as err:
        goal_of_path(nav2_path(20), "odom", None, 0.02, 100)
    assert err.value.code == "no_odometry"
    with pytest.raises(MessageError) as err:
        goal_of_path(nav2_path(20), "base_link", (0.0, 0.0), 0.02, 100)
    assert err.value.code == "unknown_frame"
    other = nav2_path(20)
    other.poses[3].header = C.header(0.0, "map")
    with pytest.raises(MessageError) as err:
        goal_of_path(other, "odom", (0.0, 0.0), 0.02, 100)
    assert (err.value.code, err.value.field) == ("unknown_frame", "poses[3].header.frame_id")
    zig = C.path(np.arange(3000) * 0.01, (np.arange(3000) % 2) * 0.5, np.zeros(3000), 0.0,
                 "odom")
    with pytest.raises(MessageError, match="at most 1000") as err:
        goal_of_path(zig, "odom", (0.0, 0.0), 0.02, 10_000)
    assert err.value.code == "too_many_points"


# ---------------------------------------------------------------------- plan path
def test_plan_path_is_thinned() -> None:
    traj = planner.plan(TB3, planner.StartState((0.0, 0.0), math.pi / 2, 0.0),
                        [[1.0, 0.0], [1.0, 1.0]], planner.PlanOptions())
    doc = traj.to_dict(100.0, packed=True)
    doc.update({"plan_id": "r1-x-000001", "t0": T0})
    poses = plan_poses(doc, 0.02, 2000)
    n = len(np.frombuffer(doc["samples"]["t"], "<f8"))
    assert poses.plan_id == "r1-x-000001" and poses.t0 == T0
    assert 50 < len(poses.x) < n / 4
    steps = np.hypot(np.diff(poses.x), np.diff(poses.y))
    turns = np.abs(np.diff(np.unwrap(poses.yaw)))
    assert np.all((steps < 0.03) | (turns > 0.09))  # every 2 cm or 0.1 rad, not sparser
    assert (poses.x[-1], poses.y[-1]) == pytest.approx((1.0, 1.0), abs=1e-6)
    assert len(plan_poses(doc, 0.02, 10).x) == 10
    with pytest.raises(ValueError):
        plan_poses({"t0": T0, "samples": {"t": b"123"}}, 0.02, 10)


# ---------------------------------------------------------------------- settings, keys
def test_parser_defaults_are_the_settings() -> None:
    args, s = parse_args([])
    assert s == Settings()
    assert build_parser().get_default("cmd_rate") == Settings.cmd_rate
    _, s = parse_args(["--robot-id", "a", "--robot-id", "b", "--cmd-vel-type", "stamped",
                       "--ros-distro", "humble", "--kx", "1.5", "--frame", "{robot}/odom"])
    assert s.robot_ids == ("a", "b") and s.gains.k_x == 1.5 and s.frame_of("a") == "a/odom"
    for bad in (["--robot-id", "a", "--robot-id", "b", "--ros-namespace", "/robot"],
                ["--ros-namespace", "no_slash"], ["--ros-domain", "300"], ["--robot-id", "r*"],
                ["--node-name", "9bad"], ["--cmd-rate", "0"], ["--cmd-vel-type", "pose"]):
        with pytest.raises(SystemExit):
            parse_args(bad)


def test_humble_and_stamped_keys() -> None:
    """Humble has no type hashes in its keys; TwistStamped is its own type and hash."""
    for ros_type in (TWIST, TWIST_STAMPED, PATH):
        key = names.data_key(0, "/r1/cmd_vel", ros_type, codec("humble").type_hash(ros_type))
        assert key.endswith("/TypeHashNotSupported")
    jazzy = names.data_key(0, "/r1/cmd_vel", TWIST_STAMPED, C.type_hash(TWIST_STAMPED))
    assert jazzy == ("0/r1/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/RIHS01_5f0fcd4f81"
                     "d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64")


# ---------------------------------------------------------------------- the loop, closed
def test_the_loop_brings_a_unicycle_onto_a_turtlebot3_plan() -> None:
    """References of a real TurtleBot3 plan (1 m, a corner, 0.6 m), odometry at 20 Hz and
    20 ms old, commands at 20 Hz that a firmware truncates to 0.01: from 5 cm and 0.15 rad
    off the start the robot ends within 1 cm of the goal, and the firmware never cuts a
    command."""
    traj = planner.Planner(TB3).plan(planner.StartState((0.0, 0.0), 0.0, 0.0),
                                     [[1.0, 0.0], [1.0, 0.6]], planner.PlanOptions())
    core = make_core()
    n = math.ceil(traj.duration / DT) + 1
    smp = traj.sample(np.arange(n) * DT)
    poses = np.column_stack((smp.x, smp.y, smp.yaw))
    for k0 in range(0, n, 80):
        k1 = min(k0 + 80, n)
        core.add_segment(parse_reference(build_reference(
            robot="r1", plan_id="p1", epoch="e", seq=k0 + 1, t0=T0 + k0 * DT, dt=DT,
            qd=pack_f8(smp.qd[k0:k1]), qdd=pack_f8(smp.qdd[k0:k1]),
            tau_ff=pack_f8(smp.tau[k0:k1]), hold=k1 == n, pose=pack_f8(poses[k0:k1]))), T0)
    pose, cmd_v, cmd_w = (-0.03, 0.04, 0.15), 0.0, 0.0
    step, delay = 0.002, 0.02
    for i in range(round((traj.duration + 1.0) / step)):
        t = T0 + i * step
        if i % 25 == 0:  # 20 Hz odometry, received `delay` later
            sample = odom(t, *pose, cmd_v, cmd_w)
            core.on_odometry(sample, t + delay, "/r1/odom")
            cmd = core.tick(t + delay)
            if cmd.publish:
                assert math.trunc(cmd.v * 100) / 100 == pytest.approx(cmd.v, abs=1e-15)
                assert math.trunc(cmd.omega * 100) / 100 == pytest.approx(cmd.omega,
                                                                          abs=1e-15)
                cmd_v, cmd_w = cmd.v, cmd.omega
        pose = advance(pose, cmd_v, cmd_w, step)
    goal = traj.end_pose
    assert math.hypot(pose[0] - goal[0], pose[1] - goal[1]) < 0.01
    assert abs(math.remainder(pose[2] - goal[2], 2 * math.pi)) < 0.03
    assert core.status == "holding" and (cmd_v, cmd_w) == (0.0, 0.0)


# ---------------------------------------------------------------------- scans and maps
def test_a_scan_is_placed_at_the_odometry_pose_of_its_stamp() -> None:
    from twr.services.ros2.messages import LASER_SCAN, laser_scan_of
    from twr.services.wire.scans import ScanGeometry, decode_scan

    core = make_core()
    geo = ScanGeometry(0.0, 2 * math.pi * 359 / 360, 2 * math.pi / 360, 0.0, 0.2, 0.12, 3.5)
    ranges = np.linspace(0.2, 3.0, 360).astype(np.float32)

    def scan_at(t: float):
        raw = C.serialize(C.laser_scan(geo, ranges, t, "base_scan"), LASER_SCAN)
        return laser_scan_of(C.deserialize(raw, LASER_SCAN))

    assert core.on_scan(scan_at(T0), T0, "/r1/scan") is None  # no odometry yet
    (err,) = core.take_events()
    assert err["error"]["code"] == "no_odometry" and err["error"]["field"] == "header.stamp"
    # Odometry along a quarter circle: 0.2 m/s, 1 rad/s, samples 50 ms apart.
    for k in range(6):
        th = 0.05 * k
        core.on_odometry(odom(T0 + 0.05 * k, 0.2 * math.sin(th), 0.2 * (1 - math.cos(th)), th,
                              0.2, 1.0), T0 + 0.05 * k, "/r1/odom")
    msg = core.on_scan(scan_at(T0 + 0.125), T0 + 0.13, "/r1/scan")  # between two samples
    scan = decode_scan(encode(msg, MSGPACK))
    th = 0.125
    assert scan.pose == pytest.approx((0.2 * math.sin(th), 0.2 * (1 - math.cos(th)), th),
                                      abs=2e-4)
    assert scan.t == pytest.approx(T0 + 0.125) and scan.frame_id == "base_scan"
    assert scan.geometry.angle_increment == pytest.approx(geo.angle_increment)
    np.testing.assert_array_equal(scan.ranges, ranges)
    ahead = decode_scan(encode(core.on_scan(scan_at(T0 + 0.3), T0 + 0.3, "/r1/scan"), MSGPACK))
    th = 0.3  # after the newest sample: advanced along its arc (stamps in ns of epoch time)
    assert ahead.pose == pytest.approx((0.2 * math.sin(th), 0.2 * (1 - math.cos(th)), th),
                                       abs=1e-6)
    for t in (T0 - 1.0, T0 + 0.25 + 0.31):  # before the history, too far beyond it
        assert core.on_scan(scan_at(t), t, "/r1/scan") is None
    assert [e["error"]["code"] for e in core.take_events()] == ["no_odometry"] * 2


def test_a_map_goes_to_the_planner_in_the_planner_frame_only() -> None:
    from twr.planner.occupancy import OccupancyGrid
    from twr.services.ros2.messages import OCCUPANCY_GRID, occupancy_grid_of
    from twr.services.wire.maps import decode_map

    core = make_core()
    grid = OccupancyGrid(0.05, (-1.0, -2.0, 0.25), np.array([[0, 100], [-1, 0]], np.int8),
                         "odom")
    raw = C.serialize(C.occupancy_grid(grid, T0), OCCUPANCY_GRID)
    msg = core.on_map(occupancy_grid_of(C.deserialize(raw, OCCUPANCY_GRID)), T0, "/r1/map")
    back, ident, _ = decode_map(encode(msg, MSGPACK))
    assert (back.data == grid.data).all() and back.origin == pytest.approx(grid.origin)
    assert back.frame_id == "odom" and ident.startswith("ros2-map-")
    elsewhere = OccupancyGrid(0.05, (0.0, 0.0, 0.0), grid.data, "map")
    assert core.on_map(elsewhere, T0, "/r1/map") is None
    (err,) = core.take_events()
    assert err["error"]["code"] == "unknown_frame" and err["topic"] == "/r1/map"
