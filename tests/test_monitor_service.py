"""System tests of the monitor: a real `python -m twr.services.monitor` process behind an
in-process Zenoh router on 127.0.0.1 (no multicast), fed with synthetic messages."""

from __future__ import annotations

import csv
import io
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from tests.procs import NO_MULTICAST, endpoint, free_port, proc_group, router_config, wait_for
from twr.services import wire
from twr.services.monitor.store import MetricsStore

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]

ZENOH_CLI = str(Path(sys.executable).parent / "zenoh")  # zenoh-cli of the tests' venv
QD_MAX = 6.67
TAU_MAX = 0.022
T0 = 5.0
DURATION = 2.0
DT = 0.01
Y_OFFSET = 0.02
YAW_OFFSET = 0.01
PLAN = "r1-000001"


# ---------------------------------------------------------------------- the known profile
def r_v_profile(tr: float) -> float:
    """0 -> 1 on [0, 1], 1 -> 0.5 on [1, 2]."""
    return tr if tr <= 1.0 else 1.0 - 0.5 * (tr - 1.0)


R_TAU = 0.3
# Independent closed form of Rbar_p = (1/T) int max(R_v, R_tau) dt over [0, 2]:
# [0, 0.3]: 0.3 -> 0.09; [0.3, 1]: (0.3 + 1)/2 * 0.7 = 0.455; [1, 2]: 0.75.
RBAR_CLOSED_FORM = (0.09 + 0.455 + 0.75) / DURATION


def planned_x(tr: float) -> float:
    return 0.2 * min(max(tr, 0.0), DURATION)


def monitor_argv(db: Path, ep: str) -> list[str]:
    return ["--db", str(db), "--mode", "client", "--connect", ep, *NO_MULTICAST,
            "--flush-interval", "0.2", "--log-level", "INFO"]


def open_router() -> tuple[zenoh.Session, str]:
    ep = endpoint(free_port())
    return zenoh.open(router_config(ep)), ep


def wait_monitor(session: zenoh.Session, timeout: float = 15.0) -> None:
    def alive() -> bool:
        replies = list(session.liveliness().get("twr/_monitor/alive/monitor", timeout=1.0))
        return any(r.ok is not None for r in replies)

    wait_for(alive, timeout, "the monitor's liveliness token", poll=0.1)


def get_all(session: zenoh.Session, selector: str, payload: bytes | None = None,
            timeout: float = 5.0) -> list[tuple[str, bytes, str, bool]]:
    """[(key, payload, encoding, ok)] of every reply."""
    out = []
    kw: dict[str, Any] = {"timeout": timeout}
    if payload is not None:
        kw["payload"] = payload
    for reply in session.get(selector, **kw):
        if reply.ok is not None:
            s = reply.ok
            out.append((str(s.key_expr), s.payload.to_bytes(), str(s.encoding), True))
        else:
            e = reply.err
            out.append(("", e.payload.to_bytes(), str(e.encoding), False))
    return out


def get_one(session: zenoh.Session, selector: str, payload: bytes | None = None) -> Any:
    replies = get_all(session, selector, payload)
    assert len(replies) == 1, replies
    key, body, _enc, ok = replies[0]
    assert ok, body
    return wire.decode(body)[0]


def publish_scenario(session: zenoh.Session) -> dict[str, float]:
    """Trajectory + plan_accepted + first reference + 100 Hz state + goal_reached for r1."""
    now = time.time()
    timing = {"wall_received": now - 0.010, "wall_accepted": now - 0.006,
              "wall_first_ref": now - 0.005}
    t_rel = np.round(np.arange(0.0, DURATION + 1e-9, 0.1), 10)
    traj = {
        "plan_id": PLAN, "robot": "r1", "t0": T0, "duration": DURATION, "mode": "paper",
        "timing": timing,
        "metrics": {"rbar_p": 0.66, "R_v_max": 1.0, "R_tau_max": 0.9},
        "samples": {"t": t_rel.tolist(), "x": [planned_x(t) for t in t_rel],
                    "y": [0.0] * len(t_rel), "yaw": [0.0] * len(t_rel)},
    }
    block = zenoh.CongestionControl.BLOCK
    state_pub = session.declare_publisher("twr/r1/state", congestion_control=block)
    session.put("twr/r1/trajectory", wire.encode(traj), encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=block)
    session.put("twr/r1/events", wire.encode({
        "robot": "r1", "source": "planner", "type": "plan_accepted", "t": T0, "wall": now,
        "plan_id": PLAN, "mode": "paper", "t0": T0, "duration": DURATION, "rbar_p": 0.66,
        "planning_time_ms": 3.5, "segments": 1, "goal": [0.4, 0.0, 0.0]}),
        congestion_control=block)
    session.put("twr/r1/wheels/ref", msgpack.packb({"robot": "r1", "plan_id": PLAN, "seq": 0,
                                                    "t0": T0, "dt": 0.005, "qd": [[0, 0]]}),
                congestion_control=block)
    # A malformed state must be counted and survived.
    session.put("twr/r1/state", b"\xc1\xc1 not msgpack", congestion_control=block)
    n = int(round(DURATION / DT))
    for k in range(n + 1):
        tr = k * DT
        qd = r_v_profile(tr) * QD_MAX
        state_pub.put(msgpack.packb({
            "robot": "r1", "t": T0 + tr, "seq": k,
            "pose": [planned_x(tr), Y_OFFSET, YAW_OFFSET], "qd": [qd, -0.5 * qd],
            "tau": [R_TAU * TAU_MAX, -0.1 * TAU_MAX], "plan_id": PLAN, "status": "tracking",
            "wall": time.time(), "time_scale": 1.0}))
    # A held sample after the planned end with an over-limit torque: counted as a violation
    # and in max R_tau, outside the Rbar_p window.
    state_pub.put(msgpack.packb({
        "robot": "r1", "t": T0 + DURATION + 0.05, "seq": n + 1,
        "pose": [planned_x(DURATION), Y_OFFSET, YAW_OFFSET], "qd": [0.0, 0.0],
        "tau": [1.01 * TAU_MAX, 0.0], "plan_id": PLAN, "status": "holding"}))
    session.put("twr/r1/events", wire.encode({
        "robot": "r1", "source": "planner", "type": "goal_reached", "t": T0 + DURATION + 0.06,
        "wall": time.time(), "plan_id": PLAN}), congestion_control=block)
    # r2: one rejected request and one idle state.
    session.put("twr/r2/events", wire.encode({
        "robot": "r2", "source": "planner", "type": "plan_rejected", "wall": time.time(),
        "error": {"code": "invalid_waypoints", "message": "NaN in points", "field": "points"}}),
        congestion_control=block)
    session.put("twr/r2/state", msgpack.packb({
        "robot": "r2", "t": 1.0, "pose": [0, 0, 0], "qd": [0, 0], "tau": [0, 0],
        "plan_id": None, "status": "idle"}), congestion_control=block)
    state_pub.undeclare()
    return timing


def wait_reached(session: zenoh.Session, timeout: float = 10.0) -> dict[str, Any]:
    box: dict[str, Any] = {}

    def done() -> bool:
        try:
            s = get_one(session, "twr/r1/metrics")
        except AssertionError:
            return False
        box["s"] = s
        if (s.get("last_goal") or {}).get("outcome") != "reached":
            return False
        # State and events travel on different channels: wait for the last samples too.
        rec = get_one(session, f"twr/r1/metrics/plans/{PLAN}")
        return rec.get("samples") == int(round(DURATION / DT)) + 2

    wait_for(done, timeout, "plan outcome 'reached' in the summary", poll=0.1)
    return get_one(session, "twr/r1/metrics")


def test_monitor_end_to_end(tmp_path: Path) -> None:
    db = tmp_path / "metrics.db"
    router, ep = open_router()
    try:
        with proc_group() as group:
            proc = group.python("monitor", "twr.services.monitor", *monitor_argv(db, ep),
                                "--watch-refs")
            try:
                wait_monitor(router)
                timing = publish_scenario(router)
                summary = wait_reached(router)
            except Exception:
                print(group.logs())
                raise
            # ---- summary
            assert summary["robot"] == "r1" and summary["status"] == "reached"
            assert summary["plans"] == 1 and summary["rejected"] == 0
            planning_ms = (timing["wall_accepted"] - timing["wall_received"]) * 1e3
            assert summary["planning_time_ms"]["p50"] == pytest.approx(planning_ms, abs=1e-6)
            assert summary["planning_time_ms"]["max"] == pytest.approx(planning_ms, abs=1e-6)
            assert summary["rbar_p_measured_mean"] == pytest.approx(RBAR_CLOSED_FORM, abs=1e-9)
            assert summary["max_R_tau"] == pytest.approx(1.01)
            assert summary["max_tracking_error_m"] == pytest.approx(Y_OFFSET, abs=1e-9)
            assert summary["violations"] == 1
            assert summary["malformed_messages"] >= 1
            assert summary["last_goal"]["plan_id"] == PLAN
            # ---- plans list
            plans = get_one(router, "twr/r1/metrics/plans")
            assert isinstance(plans, list) and [p["plan_id"] for p in plans] == [PLAN]
            # ---- one plan in detail
            rec = get_one(router, f"twr/r1/metrics/plans/{PLAN}")
            assert rec["outcome"] == "reached"
            assert rec["rbar_p_planned"] == 0.66 and rec["duration"] == DURATION
            first_ref_ms = (timing["wall_first_ref"] - timing["wall_accepted"]) * 1e3
            assert rec["first_ref_ms"] == pytest.approx(first_ref_ms, abs=1e-6)
            assert rec["total_latency_ms"] == pytest.approx(planning_ms + first_ref_ms, abs=1e-6)
            assert rec["wall_first_ref_seen"] is not None
            assert rec["samples"] == int(round(DURATION / DT)) + 2
            assert rec["final_pos_error_m"] == pytest.approx(Y_OFFSET, abs=1e-9)
            assert rec["final_heading_error_rad"] == pytest.approx(YAW_OFFSET, abs=1e-12)
            series = rec["series"]
            assert len(series["t"]) == rec["samples"]
            # Independent check of the measured Rbar_p from the stored series.
            ts, rp = np.array(series["t"]), np.array(series["R_p"])
            win = ts <= T0 + DURATION + 1e-9
            indep = np.trapezoid(rp[win], ts[win]) / (ts[win][-1] - ts[win][0])
            assert rec["rbar_p_measured"] == pytest.approx(indep, abs=1e-12)
            # ---- errors
            replies = get_all(router, "twr/r1/metrics/plans/nope")
            assert len(replies) == 1 and not replies[0][3]
            assert json.loads(replies[0][1])["error"]["code"] == "unknown_plan"
            replies = get_all(router, "twr/zz/metrics")
            assert len(replies) == 1 and not replies[0][3]
            assert json.loads(replies[0][1])["error"]["code"] == "unknown_robot"
            # ---- wildcard: one reply per robot on its concrete key
            replies = get_all(router, "twr/*/metrics")
            assert sorted(r[0] for r in replies) == ["twr/r1/metrics", "twr/r2/metrics"]
            by_key = {r[0]: json.loads(r[1]) for r in replies}
            r2 = by_key["twr/r2/metrics"]
            assert r2["rejected"] == 1 and r2["plans"] == 0 and r2["status"] == "idle"
            assert r2["last_goal"]["outcome"] == "rejected"
            assert r2["last_goal"]["code"] == "invalid_waypoints"
            replies = get_all(router, "twr/r1/metrics/plans/*")
            assert [r[0] for r in replies] == [f"twr/r1/metrics/plans/{PLAN}"]
            # ---- msgpack in, msgpack out; CSV on request
            replies = get_all(router, "twr/r1/metrics", msgpack.packb({}))
            assert replies[0][2].startswith("application/msgpack")
            assert msgpack.unpackb(replies[0][1])["plans"] == 1
            replies = get_all(router, "twr/r1/metrics/plans", wire.encode({"format": "csv"}))
            assert replies[0][2].startswith("text/csv")
            rows = list(csv.DictReader(io.StringIO(replies[0][1].decode())))
            assert [r["plan_id"] for r in rows] == [PLAN]
            assert float(rows[0]["rbar_p_measured"]) == pytest.approx(RBAR_CLOSED_FORM)
            # ---- reply latency (the handler reads SQLite under a lock)
            lat = []
            for _ in range(30):
                t = time.perf_counter()
                get_one(router, "twr/r1/metrics")
                lat.append((time.perf_counter() - t) * 1e3)
            print(f"summary get round trip: p50 {np.median(lat):.2f} ms, max {max(lat):.2f} ms")
            assert np.median(lat) < 50.0
            # ---- zenoh-cli, as a user types it
            cli = [ZENOH_CLI, "--mode", "client", "--connect", ep,
                   "--cfg", "scouting/multicast/enabled:false",
                   "--cfg", "queries_default_timeout:3000"]
            out = subprocess.run(cli + ["get", "-s", "twr/r1/metrics", "--decoder", "json"],
                                 capture_output=True, text=True, timeout=20)
            assert out.returncode == 0, out.stderr
            lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
            assert len(lines) == 1, out.stdout
            cli_summary = json.loads(lines[0])
            if isinstance(cli_summary, dict) and "value" in cli_summary:  # tolerate a wrapper
                cli_summary = cli_summary["value"]
            assert cli_summary["plans"] == 1 and cli_summary["robot"] == "r1"
            out = subprocess.run(cli + ["get", "-s", "twr/zz/metrics", "--decoder", "json"],
                                 capture_output=True, text=True, timeout=20)
            assert out.returncode == 0 and "unknown_robot" in out.stderr, out
            # ---- clean exit on SIGTERM
            assert proc.alive()
            assert proc.stop(signal.SIGTERM) == 0, group.logs()
            assert "Traceback" not in proc.log(), proc.log()
    finally:
        router.close()


def test_monitor_restart_is_idempotent(tmp_path: Path) -> None:
    db = tmp_path / "metrics.db"
    router, ep = open_router()
    try:
        with proc_group() as group:
            try:
                first = group.python("monitor", "twr.services.monitor", *monitor_argv(db, ep))
                wait_monitor(router)
                publish_scenario(router)
                before = wait_reached(router)
                time.sleep(0.5)  # > --flush-interval: the late samples are committed too
                first.kill9()  # the plan record was committed: it survives a kill -9
                with MetricsStore(db) as store:
                    stored = store.get_plan(PLAN)
                    assert store.count_plans() == 1 and stored["outcome"] == "reached"
                    assert stored["rbar_p_measured"] == pytest.approx(RBAR_CLOSED_FORM)
                group.python("monitor", "twr.services.monitor", *monitor_argv(db, ep))
                wait_monitor(router)
                after = get_one(router, "twr/r1/metrics")
                assert after["plans"] == 1 and after["last_goal"]["outcome"] == "reached"
                assert after["rbar_p_measured_mean"] == pytest.approx(
                    before["rbar_p_measured_mean"])
                # The same messages again (a replay): no second record, nothing changed.
                publish_scenario(router)
                time.sleep(0.5)
                again = get_one(router, "twr/r1/metrics")
                assert again["plans"] == 1
                rec = get_one(router, f"twr/r1/metrics/plans/{PLAN}")
                assert rec["outcome"] == "reached"
                assert rec["rbar_p_measured"] == pytest.approx(RBAR_CLOSED_FORM, abs=1e-9)
                # The per-robot liveliness token of r1 is declared.
                toks = list(router.liveliness().get("twr/r1/alive/monitor", timeout=2.0))
                assert any(t.ok is not None for t in toks)
                assert group.procs[-1].stop(signal.SIGINT) == 0
            except Exception:
                print(group.logs())
                raise
    finally:
        router.close()


def test_cli_help_and_export(tmp_path: Path) -> None:
    db = tmp_path / "m.db"
    with MetricsStore(db) as store:
        store.upsert_plan({"plan_id": "a-1", "robot": "a", "outcome": "reached"})
    out = tmp_path / "x.csv"
    res = subprocess.run([sys.executable, "-m", "twr.services.monitor", "export", "--db", str(db),
                          "--out", str(out)], capture_output=True, text=True, timeout=20)
    assert res.returncode == 0, res.stderr
    assert out.read_text().splitlines()[1].startswith("a-1,a,")
    res = subprocess.run([sys.executable, "-m", "twr.services.monitor", "--help"],
                         capture_output=True, text=True, timeout=20)
    assert res.returncode == 0 and "--db" in res.stdout and "--connect" in res.stdout
    assert math.isfinite(RBAR_CLOSED_FORM)


def test_sigterm_while_waiting_for_the_router(tmp_path: Path) -> None:
    # No router on this port: the monitor waits for it (retry_connect) and must still stop.
    ep = endpoint(free_port())
    with proc_group() as group:
        proc = group.python("monitor", "twr.services.monitor", *monitor_argv(tmp_path / "m.db", ep))
        time.sleep(1.5)
        assert proc.alive(), proc.log()
        t = time.monotonic()
        assert proc.stop(signal.SIGTERM, timeout=5.0) == 0, proc.log()
        assert time.monotonic() - t < 3.0
