"""Unit tests of the SQLite metrics store and of the monitor's metric computations."""

from __future__ import annotations

import csv
import io
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twr.planner.robot import load_robot
from twr.planner.saturation import time_average
from twr.services.monitor import main as monitor_main
from twr.services.monitor import metrics as mon
from twr.services.monitor.core import MonitorCore
from twr.services.monitor.store import MetricsStore, percentile, summarize

REPO = Path(__file__).resolve().parents[1]
LIMITS = mon.Limits((6.67, 6.67), (0.022, 0.022))


# ---------------------------------------------------------------------- pure metrics
def test_ratios_and_violation_tolerance() -> None:
    r_v, r_tau, bad = mon.ratios((3.335, -6.67), (0.011, -0.0055), LIMITS)
    assert r_v == pytest.approx(1.0)
    assert r_tau == pytest.approx(0.5)
    assert not bad  # exactly at the limit is not a violation
    assert not mon.ratios((6.67 * 1.0009, 0.0), (0.0, 0.0), LIMITS)[2]
    assert mon.ratios((6.67 * 1.0011, 0.0), (0.0, 0.0), LIMITS)[2]
    assert mon.ratios((0.0, 0.0), (0.0, -0.022 * 1.002), LIMITS)[2]


def test_limits_from_robot_file() -> None:
    robot = load_robot()
    limits = mon.Limits.from_robot(robot)
    assert limits.qd_max == tuple(robot.wheel_speed_max)
    assert limits.tau_max == tuple(robot.wheel_torque_max)


def test_constant_rp_gives_exactly_that_value() -> None:
    t = np.linspace(0.0, 3.7, 371)
    for value in (0.0, 0.25, 0.6660000001, 1.0):
        assert time_average(t, np.full_like(t, value)) == pytest.approx(value, abs=1e-15)


def test_piecewise_linear_profile_matches_closed_form() -> None:
    # R_p ramps 0 -> 1 over [0, 1], stays 1 over [1, 3], ramps 1 -> 0.2 over [3, 4]:
    # integral = 0.5 + 2 + (1 + 0.2) / 2 = 3.1, mean = 3.1 / 4 = 0.775.
    t = np.linspace(0.0, 4.0, 401)  # the breakpoints are samples: the trapezoid is exact
    y = np.interp(t, [0, 1, 3, 4], [0.0, 1.0, 1.0, 0.2])
    assert time_average(t, y) == pytest.approx(0.775, rel=1e-12)


def test_smooth_profile_converges_to_closed_form() -> None:
    # R_p = 0.5 + 0.4 sin(pi t / T) on [0, T]: mean = 0.5 + 0.8 / pi.
    T = 2.0
    t = np.linspace(0.0, T, 2001)
    y = 0.5 + 0.4 * np.sin(np.pi * t / T)
    assert time_average(t, y) == pytest.approx(0.5 + 0.8 / math.pi, abs=1e-6)


def test_trapezoid_non_uniform_sampling() -> None:
    t = np.array([0.0, 0.1, 0.15, 0.9, 1.0])
    y = 2.0 * t  # mean of 2t on [0, 1] is 1
    assert time_average(t, y) == pytest.approx(1.0, rel=1e-12)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(0.0, 2.0), min_size=2, max_size=40),
    st.lists(st.floats(1e-3, 0.5), min_size=1, max_size=40),
)
def test_time_average_is_bounded_by_extremes(values: list[float], dts: list[float]) -> None:
    n = min(len(values), len(dts) + 1)
    y = np.asarray(values[:n])
    t = np.concatenate([[0.0], np.cumsum(dts[: n - 1])])
    m = time_average(t, y)
    assert y.min() - 1e-12 <= m <= y.max() + 1e-12


def test_measured_metrics_window_tracking_and_heading() -> None:
    # Planned: straight line along x at 0.2 m/s for 2 s starting at sim time t0 = 10.
    t0 = 10.0
    path = mon.PlannedPath.from_samples(
        {"t": [0.0, 2.0], "x": [0.0, 0.4], "y": [0.0, 0.0], "yaw": [0.0, 0.0]}
    )
    ts = t0 + np.arange(0, 251) * 0.01  # 0.5 s past the planned end (held samples)
    x = 0.2 * np.clip(ts - t0, 0, 2.0) + 0.01  # 1 cm ahead ...
    y = np.full_like(ts, 0.03)  # ... and 3 cm to the left: error 0.0316 m
    yaw = np.full_like(ts, 0.05)
    r_v = np.where(ts <= t0 + 2.0 + 1e-9, 0.8, 0.0)  # at rest after the end
    r_tau = np.full_like(ts, 0.3)
    out = mon.measured_metrics(
        list(ts), list(r_v), list(r_tau), list(x), list(y), list(yaw),
        t0=t0, duration=2.0, path=path,
    )
    assert out["samples"] == 251
    assert out["rbar_p_measured"] == pytest.approx(0.8, abs=1e-12)  # window [t0, t0 + 2]
    assert out["measured_span"] == pytest.approx(2.0)
    assert out["R_v_max"] == pytest.approx(0.8)
    assert out["R_tau_max"] == pytest.approx(0.3)
    assert out["max_pos_error_m"] == pytest.approx(math.hypot(0.01, 0.03), abs=1e-9)
    assert out["final_pos_error_m"] == pytest.approx(math.hypot(0.01, 0.03), abs=1e-9)
    assert out["final_heading_error_rad"] == pytest.approx(0.05, abs=1e-12)


def test_heading_error_wraps_around_pi() -> None:
    path = mon.PlannedPath.from_samples(
        {"t": [0.0, 1.0], "x": [0.0, 0.0], "y": [0.0, 0.0], "yaw": [3.1, -3.1]}
    )  # unwrapped: 3.1 -> 3.183
    px, py, pyaw = path.pose_at(np.array([1.0]))
    assert float(pyaw[0]) == pytest.approx(2 * math.pi - 3.1)
    out = mon.measured_metrics(
        [5.0], [0.1], [0.1], [0.0], [0.0], [-3.1 + 0.02], t0=4.0, duration=1.0, path=path
    )
    assert out["final_heading_error_rad"] == pytest.approx(0.02, abs=1e-9)


def test_planned_path_rejects_bad_samples() -> None:
    with pytest.raises(ValueError):
        mon.PlannedPath.from_samples({"t": [0, 1], "x": [0], "y": [0, 0], "yaw": [0, 0]})
    with pytest.raises(ValueError):
        mon.PlannedPath.from_samples({"t": [0, 1], "x": [0, float("nan")], "y": [0, 0],
                                      "yaw": [0, 0]})
    with pytest.raises(ValueError):
        mon.PlannedPath.from_samples({"t": [1, 0], "x": [0, 0], "y": [0, 0], "yaw": [0, 0]})


def test_percentile_matches_numpy() -> None:
    data = [5.0, 1.0, 3.0, 2.0, 9.0, 7.5]
    for q in (0, 50, 90, 99, 100):
        assert percentile(data, q) == pytest.approx(float(np.percentile(data, q)))
    assert percentile([], 50) is None


# ---------------------------------------------------------------------- store
def _record(plan_id: str, robot: str = "r1", **kw: object) -> dict[str, object]:
    rec: dict[str, object] = {"plan_id": plan_id, "robot": robot, "outcome": "active"}
    rec.update(kw)
    return rec


def test_store_is_wal_and_full(tmp_path: Path) -> None:
    with MetricsStore(tmp_path / "m.db") as store:
        assert store.pragma("journal_mode") == "wal"
        assert store.pragma("synchronous") == 2  # FULL


def test_upsert_is_idempotent_and_merges(tmp_path: Path) -> None:
    db = tmp_path / "m.db"
    with MetricsStore(db) as store:
        store.upsert_plan(_record("r1-1", duration=2.0, wall_accepted=100.0),
                          [(0.0, 0.1, 0.2, 0.2), (0.01, 0.2, 0.1, 0.2)])
        store.upsert_plan(_record("r1-1", duration=2.0, wall_accepted=100.0),
                          [(0.0, 0.1, 0.2, 0.2), (0.01, 0.2, 0.1, 0.2)])
        # A partial update keeps the stored values (None never erases).
        store.upsert_plan({"plan_id": "r1-1", "robot": "r1", "outcome": "reached",
                           "duration": None, "rbar_p_measured": 0.5})
        assert store.count_plans() == 1
        rec = store.get_plan("r1-1", with_series=True)
        assert rec is not None
        assert rec["duration"] == 2.0 and rec["outcome"] == "reached"
        assert rec["rbar_p_measured"] == 0.5
        assert rec["series"]["t"] == [0.0, 0.01]
    with MetricsStore(db) as store:  # after a "restart"
        store.upsert_plan(_record("r1-1", duration=2.0))
        assert store.count_plans() == 1
        assert store.get_plan("r1-1")["outcome"] == "active"  # the record says so explicitly
        assert store.get_plan("nope") is None


def test_rejections_deduplicated_and_summary(tmp_path: Path) -> None:
    with MetricsStore(tmp_path / "m.db") as store:
        rej = {"robot": "r1", "wall": 50.0, "type": "plan_rejected", "code": "invalid_waypoints",
               "message": "NaN"}
        assert store.add_rejection(rej)
        assert not store.add_rejection(rej)
        store.upsert_plan(_record("r1-1", wall_accepted=10.0, planning_time_ms=2.0,
                                  rbar_p_measured=0.6, R_tau_max=0.9, max_pos_error_m=0.01,
                                  violations=1))
        store.upsert_plan(_record("r1-2", wall_accepted=20.0, planning_time_ms=4.0,
                                  rbar_p_measured=0.8, R_tau_max=1.0, max_pos_error_m=0.03,
                                  violations=2, outcome="reached"))
        store.upsert_plan(_record("r2-1", robot="r2", wall_accepted=30.0))
        s = store.summary("r1")
        assert s["plans"] == 2 and s["rejected"] == 1
        assert s["planning_time_ms"]["p50"] == pytest.approx(3.0)
        assert s["planning_time_ms"]["max"] == 4.0
        assert s["rbar_p_measured_mean"] == pytest.approx(0.7)
        assert s["max_R_tau"] == 1.0 and s["max_tracking_error_m"] == 0.03
        assert s["violations"] == 3
        assert s["last_goal"]["outcome"] == "rejected"  # the rejection (wall 50) is newer
        assert s["last_goal"]["code"] == "invalid_waypoints"
        assert store.robots() == ["r1", "r2"]
        assert summarize("r9", [], [])["last_goal"] is None


def test_csv_export(tmp_path: Path) -> None:
    db = tmp_path / "m.db"
    with MetricsStore(db) as store:
        store.upsert_plan(_record("r1-1", goal=[1.0, 2.0, 0.5], duration=3.0))
        store.upsert_plan(_record("r1-2", duration=1.5))
    out = tmp_path / "plans.csv"
    rc = monitor_main(["export", "--db", str(db), "--out", str(out)])
    assert rc == 0
    rows = list(csv.DictReader(io.StringIO(out.read_text())))
    assert [r["plan_id"] for r in rows] == ["r1-1", "r1-2"]
    assert rows[0]["goal"] == "[1.0,2.0,0.5]" and float(rows[1]["duration"]) == 1.5


WRITER = r"""
import sys, time
from twr.services.monitor.store import MetricsStore
store = MetricsStore(sys.argv[1])
i = 0
while True:
    store.upsert_plan({"plan_id": f"p-{i:06d}", "robot": "r1", "duration": float(i),
                       "outcome": "reached"}, [(0.0, 0.1, 0.2, 0.2)])
    print(i, flush=True)   # reported only after the commit returned
    i += 1
    if i >= int(sys.argv[2]):
        time.sleep(60)
"""


def test_kill9_keeps_all_committed_plans(tmp_path: Path) -> None:
    db = tmp_path / "k.db"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(db), "1000000"], stdout=subprocess.PIPE, text=True,
        cwd=REPO, start_new_session=True,
    )
    try:
        committed = -1
        deadline = time.monotonic() + 15.0
        assert proc.stdout is not None
        while committed < 40 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            committed = int(line)
        assert committed >= 40, "writer did not commit in time"
        os.kill(proc.pid, signal.SIGKILL)  # mid-stream: it keeps writing until killed
        proc.wait(5)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(5)
    assert proc.returncode == -signal.SIGKILL
    with MetricsStore(db) as store:
        n = store.count_plans()
        assert n >= committed + 1  # every reported commit survived
        ids = {p["plan_id"] for p in store.plans()}
        assert all(f"p-{i:06d}" in ids for i in range(committed + 1))
        assert store.get_plan(f"p-{committed:06d}", with_series=True)["series"]["t"] == [0.0]


# ---------------------------------------------------------------------- the core, no Zenoh
def _core(tmp_path: Path) -> MonitorCore:
    return MonitorCore(MetricsStore(tmp_path / "core.db"), LIMITS)


def _traj(plan_id: str, t0: float, duration: float = 1.0) -> dict[str, object]:
    return {
        "plan_id": plan_id, "t0": t0, "duration": duration,
        "timing": {"wall_received": 1000.0, "wall_accepted": 1000.004, "wall_first_ref": None},
        "metrics": {"rbar_p": 0.7, "R_v_max": 1.0, "R_tau_max": 0.9},
        "samples": {"t": [0.0, duration], "x": [0.0, 0.2 * duration], "y": [0.0, 0.0],
                    "yaw": [0.0, 0.0]},
    }


def _state(t: float, plan_id: str | None, qd: float, tau: float, x: float,
           status: str = "tracking") -> dict[str, object]:
    return {"robot": "r1", "t": t, "pose": [x, 0.0, 0.0], "qd": [qd, qd], "tau": [tau, -tau],
            "plan_id": plan_id, "status": status}


def test_core_plan_lifecycle_replaced_and_reached(tmp_path: Path) -> None:
    core = _core(tmp_path)
    core.on_trajectory("r1", _traj("r1-1", 0.0))
    core.on_event("r1", {"type": "plan_accepted", "plan_id": "r1-1", "t0": 0.0,
                         "duration": 1.0, "rbar_p": 0.7, "planning_time_ms": 3.9})
    core.on_wheels_ref("r1", {"plan_id": "r1-1", "t0": 0.0})
    for k in range(51):
        core.on_state("r1", _state(k * 0.01, "r1-1", 3.335, 0.011, 0.2 * k * 0.01))
    core.on_trajectory("r1", _traj("r1-2", 0.5))  # replaces r1-1
    core.on_event("r1", {"type": "plan_accepted", "plan_id": "r1-2", "t0": 0.5})
    for k in range(50, 151):
        core.on_state("r1", _state(k * 0.01, "r1-2", 6.67, 0.0, 0.2 * (k * 0.01 - 0.5)))
    core.on_event("r1", {"type": "goal_reached", "plan_id": "r1-2", "t": 1.5})
    core.on_state("r1", _state(1.52, "r1-2", 0.0, 0.0, 0.2, status="holding"))
    core.flush()
    p1 = core.store.get_plan("r1-1")
    p2 = core.store.get_plan("r1-2")
    assert p1["outcome"] == "replaced" and p2["outcome"] == "reached"
    assert p1["rbar_p_measured"] == pytest.approx(0.5)
    assert p1["planning_time_ms"] == pytest.approx(4.0)
    assert p1["wall_first_ref_seen"] is not None and p1["first_ref_ms"] is not None
    assert p2["rbar_p_measured"] == pytest.approx(1.0)
    assert p2["samples"] == 101  # the held sample after the end is outside the window
    assert p2["max_pos_error_m"] == pytest.approx(0.0, abs=1e-12)
    s = core.summary("r1")
    assert s["status"] == "reached" and s["plans"] == 2
    assert s["last_goal"]["plan_id"] == "r1-2" and s["last_goal"]["outcome"] == "reached"
    assert core.answer("twr/r9/metrics", "twr")[1]["error"]["code"] == "unknown_robot"
    assert core.answer("twr/r1/metrics/plans/zz", "twr")[1]["error"]["code"] == "unknown_plan"
    key, detail = core.answer("twr/r1/metrics/plans/r1-2", "twr")
    assert key == "twr/r1/metrics/plans/r1-2" and len(detail["series"]["t"]) == 101
    # A duplicate trajectory after the end creates nothing and changes nothing.
    core.on_trajectory("r1", _traj("r1-2", 0.5))
    core.flush(force=True)
    assert core.store.count_plans("r1") == 2
    assert core.store.get_plan("r1-2")["outcome"] == "reached"


def test_core_malformed_messages_are_counted_not_fatal(tmp_path: Path) -> None:
    core = _core(tmp_path)
    for bad in (None, [], {"t": "x"}, {"t": 1.0, "qd": [1], "tau": [0, 0], "pose": [0, 0, 0]},
                {"t": float("nan"), "qd": [0, 0], "tau": [0, 0], "pose": [0, 0, 0]}):
        with pytest.raises(ValueError):
            core.on_state("r1", bad)
    with pytest.raises(ValueError):
        core.on_trajectory("r1", {"plan_id": "x", "samples": {"t": "bad"}})
    core.bad_message("state", "twr/r1/state", ValueError("x"))
    assert core.summary("r1")["malformed_messages"] == 1


def test_state_without_torques_has_r_tau_unknown_and_r_p_from_speeds(tmp_path: Path) -> None:
    """A ROS 2 robot through the bridge may measure no torques (``tau`` null, docs/WIRE.md):
    R_tau is unknown for those samples, R_p is R_v; samples with torques still count."""
    r_v, r_tau, bad = mon.ratios((3.335, 0.0), None, LIMITS)
    assert r_v == pytest.approx(0.5) and math.isnan(r_tau) and not bad
    assert mon.ratios((6.67 * 1.0011, 0.0), None, LIMITS)[2]
    core = _core(tmp_path)
    core.on_trajectory("r1", _traj("r1-1", 0.0))
    core.on_event("r1", {"type": "plan_accepted", "plan_id": "r1-1", "t0": 0.0,
                         "duration": 1.0})
    for k in range(101):
        msg = _state(k * 0.01, "r1-1", 3.335, 0.0, 0.2 * k * 0.01)
        msg["tau"] = None
        core.on_state("r1", msg)
    rec = core.plans("r1")[0]
    assert rec["rbar_p_measured"] == pytest.approx(0.5)
    assert rec["R_v_max"] == pytest.approx(0.5) and rec["R_tau_max"] is None
    assert rec["violations"] == 0
    core.flush(force=True)
    detail = core.store.get_plan("r1-1", with_series=True)
    assert detail["R_tau_max"] is None and detail["series"]["R_p"][0] == pytest.approx(0.5)
    assert detail["series"]["R_tau"][0] is None  # unknown: NULL in the database
    # With torques in some samples, R_tau_max is theirs.
    core.on_state("r1", _state(1.005, "r1-1", 3.335, 0.011, 0.2))
    core.flush(force=True)
    assert core.plans("r1")[0]["R_tau_max"] == pytest.approx(0.5)


def test_core_counts_collisions_per_plan(tmp_path: Path) -> None:
    core = _core(tmp_path)
    for pid, t0 in (("r1-1", 0.0), ("r1-2", 2.0)):
        core.on_event("r1", {"type": "plan_accepted", "plan_id": pid, "t0": t0,
                             "duration": 1.0})
    # A simulator's state says it counts collisions: a plan without any has 0, not null.
    core.on_state("r1", {**_state(2.1, "r1-2", 1.0, 0.01, 0.1), "collisions": 0})
    core.on_event("r1", {"type": "collision", "plan_id": "r1-2", "t": 2.2, "count": 1})
    core.on_event("r1", {"type": "collision", "plan_id": None, "t": 2.4, "count": 2})  # active
    core.on_event("r1", {"type": "collision", "plan_id": None, "t": 2.5, "count": 3})
    core.flush()
    one, two = core.store.get_plan("r1-1"), core.store.get_plan("r1-2")
    assert one["collisions"] is None and two["collisions"] == 3
    assert core.summary("r1")["collisions"] == 3
    # After a restart the count goes on from what was committed.
    again = MonitorCore(MetricsStore(tmp_path / "core.db"), LIMITS)
    again.on_event("r1", {"type": "collision", "plan_id": "r1-2", "t": 2.7, "count": 4})
    again.flush()
    assert again.store.get_plan("r1-2")["collisions"] == 4
    # A state without the counter (a ROS 2 robot through the bridge) leaves it unknown.
    core.on_event("r1", {"type": "plan_accepted", "plan_id": "r1-3", "t0": 3.0, "duration": 1.0})
    core.on_state("r1", _state(3.1, "r1-3", 1.0, 0.01, 0.2))
    core.flush()
    assert core.store.get_plan("r1-3")["collisions"] is None
