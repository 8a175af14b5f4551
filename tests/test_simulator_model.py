"""The PyBullet robot against the analytic model (planner.model, RK4), without Zenoh."""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from collections.abc import Callable

import numpy as np
import pybullet as pb
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twr.planner.model import DiffDriveModel
from twr.planner.robot import load_robot
from twr.services.wire.references import BadReferenceError, Segment, Timeline, parse_reference
from twr.simulator.controller import ControllerParams, WheelController
from twr.simulator.urdf import inertia_split, robot_urdf, write_urdf
from twr.simulator.world import World, WorldParams

ROBOT = load_robot()
MODEL = DiffDriveModel(ROBOT)
TMAX = ROBOT.wheel_torque_max[0]


def rk4_step(model: DiffDriveModel, s: np.ndarray, tau: np.ndarray, dt: float) -> np.ndarray:
    """One RK4 step of [x, y, yaw, qd1, qd2] under forward dynamics + unicycle kinematics."""

    def f(s: np.ndarray) -> np.ndarray:
        qd = s[3:]
        v, w = model.twist(qd)
        a = model.forward_dynamics(qd, tau)
        return np.array([v * math.cos(s[2]), v * math.sin(s[2]), w, a[0], a[1]])

    k1 = f(s)
    k2 = f(s + 0.5 * dt * k1)
    k3 = f(s + 0.5 * dt * k2)
    k4 = f(s + dt * k3)
    return s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


Profile = Callable[[float], tuple[float, float]]

# Each profile has a second phase that starts from the moving state the first one left.
PROFILES: dict[str, Profile] = {
    "straight": lambda t: (TMAX, TMAX) if t < 1.0 else (-TMAX, -TMAX),
    "turn": lambda t: (TMAX, 0.3 * TMAX) if t < 1.0 else (-0.4 * TMAX, TMAX),
    "spin": lambda t: (TMAX, -TMAX) if t < 1.0 else (0.5 * TMAX, 0.8 * TMAX),
    "brake_from_cruise": lambda t: (0.6 * TMAX, 0.6 * TMAX) if t < 1.2 else (-TMAX, -TMAX),
}


@pytest.mark.parametrize("name", list(PROFILES))
def test_pybullet_matches_rk4_model(name: str) -> None:
    profile = PROFILES[name]
    with World(ROBOT, 1, WorldParams(physics_rate=240.0)) as world:
        rb, dt = world.robots[0], world.dt
        s = np.zeros(5)
        err_qd = err_v = err_w = turned = dist = 0.0
        max_qd = max_v = max_w = 1e-9
        for k in range(int(2.0 / dt)):
            tau = profile(k * dt)
            rb.set_torques(*tau)
            world.step()
            s = rk4_step(MODEL, s, np.array(tau), dt)
            qd = rb.wheel_speeds()
            _, _, _, v, w = rb.pose_twist()
            v_m, w_m = MODEL.twist(s[3:])
            err_qd = max(err_qd, abs(qd[0] - s[3]), abs(qd[1] - s[4]))
            err_v, err_w = max(err_v, abs(v - v_m)), max(err_w, abs(w - w_m))
            max_qd = max(max_qd, abs(s[3]), abs(s[4]))
            max_v, max_w = max(max_v, abs(v_m)), max(max_w, abs(w_m))
            turned += abs(w_m) * dt
            dist += abs(v_m) * dt
        x, y, yaw, _, _ = rb.pose_twist()
    # PYBULLET-NOTES: < 0.6 % at 240 Hz in speeds; the error is first order in dt.
    assert err_qd / max_qd < 0.01
    assert err_v / max_v < 0.01 or err_v < 1e-4
    assert err_w / max_w < 0.01 or err_w < 1e-3
    # Pose integrates the speed error: allow 1 % of the distance / angle turned + 1 mm.
    assert math.hypot(x - s[0], y - s[1]) < 0.01 * dist + 1e-3
    dyaw = math.remainder(yaw - s[2], 2 * math.pi)
    assert abs(dyaw) < 0.01 * turned + 1e-3


def test_urdf_carries_robot_file_parameters() -> None:
    def parse(robot) -> dict[str, float]:
        root = ET.fromstring(robot_urdf(robot))
        links = {link.get("name"): link for link in root.findall("link")}
        joints = {j.get("name"): j for j in root.findall("joint")}
        ch = links["chassis"].find("inertial")
        wh = links["right_wheel"].find("inertial")
        return {
            "m_c": float(ch.find("mass").get("value")),
            "d": float(ch.find("origin").get("xyz").split()[0]),
            "h": float(ch.find("origin").get("xyz").split()[2]),
            "izz": float(ch.find("inertia").get("izz")),
            "m_w": float(wh.find("mass").get("value")),
            "i_w": float(wh.find("inertia").get("iyy")),
            "i_d": float(wh.find("inertia").get("izz")),
            "fv": float(joints["right_wheel_joint"].find("dynamics").get("damping")),
            "y_left": float(joints["left_wheel_joint"].find("origin").get("xyz").split()[1]),
        }

    base = parse(ROBOT)
    assert base["m_c"] == ROBOT.chassis_mass
    assert base["d"] == ROBOT.com_offset
    assert base["h"] == ROBOT.geometry.com_height
    assert base["m_w"] == ROBOT.wheel_mass
    assert base["i_w"] == ROBOT.wheel_inertia
    assert base["fv"] == ROBOT.viscous_friction[0]
    assert base["y_left"] == ROBOT.half_track
    # Workaround: total yaw inertia unchanged (izz_chassis + 2 izz_wheel = I_c + 2 I_m).
    assert base["izz"] + 2 * base["i_d"] == pytest.approx(
        ROBOT.chassis_inertia + 2 * ROBOT.wheel_diameter_inertia, rel=1e-12
    )
    changed = dataclasses.replace(ROBOT, chassis_mass=2.5, wheel_inertia=6e-4, com_offset=0.02,
                                  half_track=0.1)
    new = parse(changed)
    assert new["m_c"] == 2.5 and new["i_w"] == 6e-4 and new["d"] == 0.02
    assert new["y_left"] == 0.1
    assert new["izz"] == pytest.approx(inertia_split(changed).chassis_yaw)

    # And PyBullet loads what the file says (no "Bad inertia tensor", inertia from file).
    client = pb.connect(pb.DIRECT)
    try:
        path = write_urdf(changed)
        body = pb.loadURDF(str(path), flags=pb.URDF_USE_INERTIA_FROM_FILE,
                           physicsClientId=client)
        path.unlink()
        info_c = pb.getDynamicsInfo(body, -1, physicsClientId=client)
        info_w = pb.getDynamicsInfo(body, 0, physicsClientId=client)
        assert info_c[0] == pytest.approx(2.5)
        assert info_c[3] == pytest.approx((0.02, 0.0, ROBOT.geometry.com_height))
        assert info_w[2][1] == pytest.approx(6e-4)
    finally:
        pb.disconnect(client)


def test_applied_torques_are_clipped() -> None:
    ctl = WheelController(ROBOT.wheel_torque_max, ControllerParams(kv=0.05))
    n = 50
    ctl.add_reference(Segment(0.0, 0.01, [(100.0, -100.0)] * n, [(1.0, -1.0)] * n, False, "p"))
    cmd = ctl.step(0.1, (0.0, 0.0))
    assert cmd.status == "tracking"
    assert cmd.tau == (TMAX, -TMAX)
    # Braking after the watchdog stays within the limits too, from any speed.
    t = 0.5
    for _ in range(200):
        cmd = ctl.step(t, (50.0, -80.0))
        assert abs(cmd.tau[0]) <= TMAX and abs(cmd.tau[1]) <= TMAX
        t += 0.01
    assert cmd.status == "watchdog"
    assert cmd.tau == (-TMAX, TMAX)


def test_timeline_replace_interpolate_hold_and_watchdog() -> None:
    ctl = WheelController(ROBOT.wheel_torque_max, ControllerParams(watchdog_timeout=0.2))
    seg = parse_reference({"t0": 1.0, "dt": 0.1, "qd": [[0, 0], [1, 2], [2, 4]],
                           "tau_ff": [[0, 0], [0.01, 0.01], [0.01, 0.01]], "plan_id": "a"})
    ctl.add_reference(seg)
    assert ctl.step(0.5, (0.0, 0.0)).status == "idle"  # before t0, at rest: idle
    cmd = ctl.step(1.05, (0.5, 1.0))
    assert cmd.qd_ref == pytest.approx((0.5, 1.0)) and cmd.status == "tracking"
    # A new message replaces everything from its t0 on.
    ctl.add_reference(parse_reference({"t0": 1.1, "dt": 0.1, "qd": [[7, 7], [7, 7]],
                                       "plan_id": "b"}))
    cmd = ctl.step(1.15, (7.0, 7.0))
    assert cmd.qd_ref == (7.0, 7.0) and cmd.plan_id == "b"
    # After the end (1.3): grace period holding the last sample, then the watchdog.
    assert ctl.step(1.35, (7.0, 7.0)).status == "tracking"
    assert not ctl.watchdog_fired
    cmd = ctl.step(1.6, (7.0, 7.0))
    assert cmd.status == "watchdog" and ctl.watchdog_fired and cmd.qd_ref == (0.0, 0.0)
    assert ctl.step(1.6, (0.0, 0.0)).status == "idle"
    # hold: true keeps the last sample without a watchdog.
    ctl.watchdog_fired = False
    ctl.add_reference(parse_reference({"t0": 2.0, "dt": 0.1, "qd": [[1, 1], [0, 0]],
                                       "hold": True, "plan_id": "c"}))
    for t in (2.05, 2.5, 5.0, 50.0):
        cmd = ctl.step(t, (0.0, 0.0) if t > 2.1 else (1.0, 1.0))
    assert cmd.status == "holding" and cmd.plan_id == "c" and not ctl.watchdog_fired


def test_bad_reference_is_refused() -> None:

    for msg, field in [({"dt": 0.1, "qd": [[0, 0]]}, "t0"),
                       ({"t0": 0, "dt": 0, "qd": [[0, 0]]}, "dt"),
                       ({"t0": 0, "dt": 0.1, "qd": [[0]]}, "qd"),
                       ({"t0": 0, "dt": 0.1, "qd": [["fast", 0]]}, "qd"),
                       ({"t0": 0, "dt": 0.1, "qd": [[float("nan"), 0]]}, "qd"),
                       ({"t0": 0, "dt": 0.1, "qd": [[0, 0]], "tau_ff": [[0, 0], [0, 0]]},
                        "tau_ff")]:
        with pytest.raises(BadReferenceError) as info:
            parse_reference(msg)
        assert info.value.field == field


def packed(pairs: list[list[float]]) -> bytes:
    return np.asarray(pairs, dtype="<f8").tobytes()


def test_packed_reference_equals_the_list_form() -> None:
    qd = [[0.0, 0.5], [1.0, 2.0], [2.5, -4.0]]
    tau = [[0.01, 0.0], [0.02, -0.01], [0.0, 0.03]]
    as_lists = parse_reference({"t0": 1.0, "dt": 0.1, "qd": qd, "tau_ff": tau, "plan_id": "a"})
    as_bytes = parse_reference({"t0": 1.0, "dt": 0.1, "qd": packed(qd), "tau_ff": packed(tau),
                                "qdd": packed(qd), "plan_id": "a"})
    assert as_bytes.qd == as_lists.qd and as_bytes.tau_ff == as_lists.tau_ff
    assert all(type(v) is float for pair in as_bytes.qd for v in pair)


def test_bad_packed_reference_is_refused_naming_the_field() -> None:

    good = packed([[0.0, 0.0], [1.0, 1.0]])
    for msg, field, words in [
        ({"t0": 0, "dt": 0.1, "qd": b""}, "qd", "empty"),
        ({"t0": 0, "dt": 0.1, "qd": good[:-8]}, "qd", "pairs of float64"),
        ({"t0": 0, "dt": 0.1, "qd": packed([[0.0, math.nan]])}, "qd", "non-finite"),
        ({"t0": 0, "dt": 0.1, "qd": packed([[0.0, math.inf]])}, "qd", "non-finite"),
        ({"t0": 0, "dt": 0.1, "qd": good, "tau_ff": packed([[0.0, 0.0]])}, "tau_ff",
         "1 samples"),
        ({"t0": 0, "dt": 0.1, "qd": good, "tau_ff": good[:-1]}, "tau_ff", "bytes"),
    ]:
        with pytest.raises(BadReferenceError) as info:
            parse_reference(msg)
        assert info.value.field == field and field in str(info.value)
        assert words in str(info.value), str(info.value)


def test_a_finished_plan_holds_until_the_next_plan_starts() -> None:
    """A plan that ended (hold) and a new plan sent ahead of its t0: holding in between,
    no uncovered step (ref_gaps)."""
    ctl = WheelController(ROBOT.wheel_torque_max, ControllerParams(watchdog_timeout=0.2))
    ctl.add_reference(parse_reference({"t0": 1.0, "dt": 0.1, "qd": [[1, 1], [0, 0]],
                                       "hold": True, "plan_id": "a"}), 1.0)
    assert ctl.step(1.05, (1.0, 1.0)).status == "tracking"
    assert ctl.step(1.5, (0.0, 0.0)).status == "holding"
    ctl.add_reference(parse_reference({"t0": 1.6, "dt": 0.1, "qd": [[0, 0], [1, 1]],
                                       "plan_id": "b"}), 1.52)
    cmd = ctl.step(1.55, (0.0, 0.0))
    assert cmd.status == "holding" and cmd.plan_id == "a"
    cmd = ctl.step(1.65, (0.0, 0.0))
    assert cmd.status == "tracking" and cmd.plan_id == "b"
    assert ctl.ref_gaps == 0 and ctl.late_refs == 0


def test_a_plan_arriving_after_its_start_counts_as_late() -> None:
    """late_refs counts the first message of a plan whose t0 had passed, late_max keeps the
    largest lateness; later messages of the same plan and plans on time are not counted."""
    ctl = WheelController(ROBOT.wheel_torque_max, ControllerParams(watchdog_timeout=0.2))
    late = ctl.add_reference(parse_reference({"t0": 1.0, "dt": 0.1, "qd": [[1, 1], [1, 1]],
                                              "plan_id": "a"}), 1.03)
    assert late == pytest.approx(0.03)
    late = ctl.add_reference(parse_reference({"t0": 1.0, "dt": 0.1,
                                              "qd": [[1, 1], [1, 1], [1, 1]],
                                              "plan_id": "a"}), 1.08)  # the same plan: not new
    assert late is None
    assert ctl.late_refs == 1 and ctl.late_max == pytest.approx(0.03)
    late = ctl.add_reference(parse_reference({"t0": 1.2, "dt": 0.1, "qd": [[1, 1], [1, 1]],
                                              "plan_id": "b"}), 1.1)  # ahead of its t0
    assert late is None
    late = ctl.add_reference(parse_reference({"t0": 1.25, "dt": 0.1, "qd": [[1, 1], [1, 1]],
                                              "plan_id": "c"}), 1.26)
    assert late == pytest.approx(0.01)
    assert ctl.late_refs == 2 and ctl.late_max == pytest.approx(0.03)
    assert ctl.late_last == pytest.approx(0.01)


def trapezoid(qd_top: tuple[float, float], accel: float, t_cruise: float, dt: float):
    """Wheel-speed trapezoid (qd, qdd, tau_ff from the model) sampled every ``dt``."""
    scale = np.array(qd_top) / max(abs(qd_top[0]), abs(qd_top[1]))
    t_ramp = 1.0 / accel * max(abs(qd_top[0]), abs(qd_top[1]))
    total = 2 * t_ramp + t_cruise
    t = np.arange(0.0, total + dt / 2, dt)
    top = max(abs(qd_top[0]), abs(qd_top[1]))
    speed = np.clip(np.minimum(accel * t, accel * (total - t)), 0.0, top)
    acc = np.where(t < t_ramp, accel, np.where(t > t_ramp + t_cruise, -accel, 0.0))
    acc[-1] = 0.0  # the last sample is at rest
    qd = speed[:, None] * scale
    qdd = acc[:, None] * scale
    return qd, qdd, MODEL.inverse_dynamics(qd, qdd)


@pytest.mark.parametrize("top", [(5.0, 5.0), (5.0, 3.0)])
def test_controller_tracks_trapezoid_in_pybullet(top: tuple[float, float]) -> None:
    qd, qdd, tau = trapezoid(top, 8.0, 0.5, 0.005)
    assert np.abs(tau).max() <= TMAX
    ctl = WheelController(ROBOT.wheel_torque_max, viscous_friction=ROBOT.viscous_friction)
    ctl.add_reference(parse_reference({"t0": 0.0, "dt": 0.005, "qd": qd.tolist(),
                                       "tau_ff": tau.tolist(), "hold": True}))
    with World(ROBOT, 1) as world:
        rb, dt = world.robots[0], world.dt
        err = 0.0
        for k in range(int(2.0 / dt)):
            meas = rb.wheel_speeds()
            cmd = ctl.step(k * dt, meas)
            err = max(err, abs(meas[0] - cmd.qd_ref[0]), abs(meas[1] - cmd.qd_ref[1]))
            assert abs(cmd.tau[0]) <= TMAX and abs(cmd.tau[1]) <= TMAX
            rb.set_torques(*cmd.tau)
            world.step()
        assert cmd.status == "holding"
    # PYBULLET-NOTES: within 0.1 % speed error with feed-forward + Kv.
    assert err < 0.01 * max(top)


@settings(max_examples=200, deadline=None)
@given(
    msgs=st.lists(st.tuples(st.integers(0, 40), st.integers(1, 15)), min_size=1, max_size=12),
    probes=st.lists(st.integers(-2, 60), min_size=1, max_size=20),
)
def test_timeline_latest_message_from_its_t0_wins(
    msgs: list[tuple[int, int]], probes: list[int]
) -> None:
    """Oracle: at t, the latest message with t0 <= t applies if it still covers t, else none."""
    dt = 0.01
    tl = Timeline()
    for idx, (start, k) in enumerate(msgs):
        tl.insert(Segment(start * dt, dt, [(float(idx), 0.0)] * k, [(0.0, 0.0)] * k, False, None))
    for p in probes:
        t = (p + 0.5) * dt  # between grid points: no ties at the boundaries
        earlier = [i for i, (start, _) in enumerate(msgs) if start * dt <= t]
        got = tl.sample(t)
        if not earlier or t >= (msgs[earlier[-1]][0] + msgs[earlier[-1]][1]) * dt:
            assert got is None
        else:
            assert got is not None and got[0][0] == float(earlier[-1])


def test_rear_caster_stays_down_front_caster_never_touches() -> None:
    """Full torque forward, full braking, then a spin: the chassis must stay level."""
    with World(ROBOT, 1) as world:
        rb = world.robots[0]
        for k in range(720):
            tau = (TMAX, TMAX) if k < 240 else (-TMAX, -TMAX) if k < 480 else (TMAX, -TMAX)
            rb.set_torques(*tau)
            world.step()
            x, y, yaw, _, _ = rb.pose_twist()
            contacts = pb.getContactPoints(rb.body, physicsClientId=world.client)
            # Contact positions of the chassis link (the casters) along the robot's x axis.
            along = [(c[5][0] - x) * math.cos(yaw) + (c[5][1] - y) * math.sin(yaw)
                     for c in contacts if c[3] == -1]
            assert any(a < 0 for a in along), f"rear caster lifted at step {k}"
            assert all(a < 0 for a in along), f"front caster touched at step {k}"
