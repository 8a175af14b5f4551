"""Faults with real processes: kill -9 of the planner, the simulator and the monitor in
mid-motion, and a router restart.  One stack (router, planner, simulator with two robots,
monitor; 127.0.0.1, no multicast, sim at ``TIME_SCALE`` x real time), tests in file order.

* planner kill -9 while r1 moves: the simulator's watchdog brakes within the torque limits;
  a restarted planner rediscovers r1 and drives a new goal; a reference of the old planner
  instance (epoch) replayed afterwards is ignored (``stale_epoch``) and no state after the
  restart carries an old plan id.
* simulator kill -9 while r2 moves: the planner sees the liveliness token go and publishes
  ``plan_cancelled`` (reason ``simulator_gone``); a restarted simulator is driven again.
* monitor kill -9 while r1 moves: every row committed before the kill is still in the SQLite
  file afterwards, unchanged for ended plans, never duplicated; the in-flight plan's
  measured metrics are merged with what the restarted monitor sees.
* router kill -9 and restart on the same port: every service reconnects by itself and a
  goal is planned and driven.
"""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from tests.procs import (
    NO_MULTICAST,
    Proc,
    ProcGroup,
    WireRecorder,
    alive_tokens,
    client_config,
    endpoint,
    free_port,
    get_json,
    wait_for,
)
from twr.planner import load_robot

pytestmark = pytest.mark.system

ROBOT = load_robot()
TAU_MAX = np.array(ROBOT.wheel_torque_max)
TIME_SCALE = 3.0
FINAL = ("reached", "stopped", "watchdog", "replaced", "cancelled")




class FaultStack:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.ep = endpoint(free_port())
        self.db = tmp / "metrics.db"
        self.group = ProcGroup(tmp)
        self.procs: dict[str, Proc] = {}

    def client(self) -> list[str]:
        return ["--connect", self.ep, *NO_MULTICAST]

    def start(self, name: str) -> Proc:
        if name == "router":
            argv = ["twr.services.router", "--listen", self.ep, *NO_MULTICAST]
        elif name == "planner":
            argv = ["twr.services.planner_service", *self.client()]
        elif name == "simulator":
            argv = ["twr.simulator", "--robots", "2", "--time-scale", str(TIME_SCALE),
                    *self.client()]
        else:
            argv = ["twr.services.monitor", "--db", str(self.db), "--flush-interval", "0.2",
                    *self.client()]
        self.procs[name] = self.group.python(name, argv[0], *argv[1:])
        return self.procs[name]


@pytest.fixture(scope="module")
def fs(tmp_path_factory) -> Iterator[dict[str, Any]]:
    stack = FaultStack(tmp_path_factory.mktemp("faults"))
    wire = WireRecorder()
    try:
        stack.start("router")
        conf = client_config(stack.ep)
        conf.insert_json5("connect/timeout_ms", "10000")
        with zenoh.open(conf) as session:
            session.declare_subscriber("twr/*/state", wire.on_state)
            session.declare_subscriber("twr/*/events", wire.on_event)
            session.declare_subscriber("twr/*/wheels/ref", wire.on_ref)
            for name in ("monitor", "simulator", "planner"):
                stack.start(name)
            wait_for(lambda: alive_tokens(session) >= {
                "twr/_planner/alive/planner", "twr/_monitor/alive/monitor",
                "twr/r1/alive/simulator", "twr/r2/alive/simulator"}, 30.0, "services up")
            wait_for(lambda: answers(session, "r1") and answers(session, "r2"), 20.0,
                     "planner knows r1 and r2")
            yield {"stack": stack, "session": session, "wire": wire}
    except Exception:
        print(stack.group.logs())
        raise
    finally:
        stack.group.stop_all()


def answers(session: zenoh.Session, robot: str) -> bool:
    reply = get_json(session, f"twr/{robot}/plan", {"points": [[0.1, 0.1]], "execute": False})
    return "plan_id" in reply


def drive(fs: dict[str, Any], robot: str, dx: float, dy: float, timeout: float = 30.0
          ) -> dict[str, Any]:
    """A goal relative to the robot's pose, planned and driven to goal_reached."""
    session, wire = fs["session"], fs["wire"]
    x, y, _ = wire.last_state(robot)["pose"]
    plan = get_json(session, f"twr/{robot}/plan", {"points": [[x + dx, y + dy]]})
    assert "plan_id" in plan, plan
    wait_for(lambda: wire.first(lambda e: e.get("type") == "goal_reached"
                                and e.get("plan_id") == plan["plan_id"]), timeout,
             f"goal_reached of {plan['plan_id']}")
    return plan


def test_planner_kill9_watchdog_restart_and_stale_epoch(fs) -> None:
    session, wire, stack = fs["session"], fs["wire"], fs["stack"]
    x, y, _ = wire.last_state("r1")["pose"]
    plan = get_json(session, "twr/r1/plan", {"points": [[x + 2.0, y]]})
    assert "plan_id" in plan, plan
    old_epoch = plan["plan_id"].split("-")[1]
    wait_for(lambda: wire.last_state("r1")["v"] > 0.15, 20.0, "r1 at speed")
    with wire.lock:
        old_ref = wire.refs["r1"][-1]
    t_kill = time.monotonic()
    stack.procs["planner"].kill9()
    wait_for(lambda: wire.first(lambda e: e.get("type") == "watchdog" and e["robot"] == "r1"),
             5.0, "watchdog event")
    wait_for(lambda: abs(wire.last_state("r1")["v"]) < 1e-3, 10.0, "r1 braked to rest")
    braking = wire.states_since("r1", t_kill)
    tau = np.array([s["tau"] for s in braking])
    assert np.all(np.abs(tau) <= TAU_MAX * (1 + 1e-9)), np.max(np.abs(tau) / TAU_MAX)
    assert wire.last_state("r1")["status"] in ("idle", "watchdog")

    stack.start("planner")
    t_restart = time.monotonic()
    wait_for(lambda: "twr/r1/alive/planner" in alive_tokens(session), 20.0, "planner token of r1")
    wait_for(lambda: answers(session, "r1"), 20.0, "restarted planner answering for r1")
    new = drive(fs, "r1", 0.0, 0.3)
    new_epoch = new["plan_id"].split("-")[1]
    assert new_epoch != old_epoch
    # An old-epoch reference (a frozen old planner waking up) must not be applied now.
    msg = msgpack.unpackb(old_ref)
    now = wire.last_state("r1")["t"]
    msg.update(t0=now + 0.05, seq=msg["seq"] + 10_000)
    t_replay = time.monotonic()
    session.put("twr/r1/wheels/ref", msgpack.packb(msg))
    wait_for(lambda: wire.first(lambda e: e.get("robot") == "r1" and e.get("type") == "error"
                                and e["error"]["code"] == "stale_epoch"), 5.0,
             "stale_epoch error")
    time.sleep(0.5)
    late = wire.states_since("r1", t_replay)
    assert late, "no state after the replay"
    applied = [s for s in late
               if s["plan_id"] != new["plan_id"] or max(map(abs, s["qd_ref"])) > 1e-6]
    assert not applied, f"the old reference was applied: {applied[:2]}"
    after = wire.states_since("r1", t_restart)
    ids = {s["plan_id"] for s in after if s["plan_id"] is not None}
    assert ids and all(i.split("-")[1] == new_epoch for i in ids), ids


def test_simulator_kill9_cancels_the_plan(fs) -> None:
    session, wire, stack = fs["session"], fs["wire"], fs["stack"]
    x, y, _ = wire.last_state("r2")["pose"]
    plan = get_json(session, "twr/r2/plan", {"points": [[x + 2.0, y]]})
    assert "plan_id" in plan, plan
    wait_for(lambda: wire.last_state("r2")["v"] > 0.1, 20.0, "r2 moving")
    stack.procs["simulator"].kill9()
    wait_for(lambda: wire.first(lambda e: e.get("type") == "plan_cancelled"
                                and e.get("plan_id") == plan["plan_id"]), 5.0,
             "plan_cancelled of r2's plan")
    ev = wire.first(lambda e: e.get("type") == "plan_cancelled"
                    and e.get("plan_id") == plan["plan_id"])
    assert ev["reason"] == "simulator_gone" and ev["source"] == "planner"
    # Goals are refused while the robot has no simulator.
    refused = get_json(session, "twr/r2/plan", {"points": [[0.5, 0.5]]})
    assert refused.get("reply_err", {}).get("error", {}).get("code") == "unknown_robot", refused
    stack.start("simulator")
    wait_for(lambda: answers(session, "r2"), 30.0, "r2 known again")
    drive(fs, "r2", 0.3, 0.0)
    # The monitor recorded the cancelled plan as such.
    wait_for(lambda: get_json(session, f"twr/r2/metrics/plans/{plan['plan_id']}")
             .get("outcome") == "cancelled", 5.0, "outcome cancelled in the monitor")


def _rows(db: Path) -> dict[str, dict[str, Any]]:
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=10.0)
    conn.row_factory = sqlite3.Row
    try:
        return {r["plan_id"]: dict(r) for r in conn.execute("SELECT * FROM plans")}
    finally:
        conn.close()


def _series_dupes(db: Path) -> int:
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=10.0)
    try:
        return conn.execute("SELECT COUNT(*) FROM (SELECT plan_id, t FROM rp_series "
                            "GROUP BY plan_id, t HAVING COUNT(*) > 1)").fetchone()[0]
    finally:
        conn.close()


def test_monitor_kill9_keeps_committed_metrics(fs) -> None:
    session, wire, stack = fs["session"], fs["wire"], fs["stack"]
    done = drive(fs, "r1", 0.3, 0.0)
    time.sleep(1.0)  # late samples of the ended plan committed (flush interval 0.2 s)
    x, y, _ = wire.last_state("r1")["pose"]
    moving = get_json(session, "twr/r1/plan", {"points": [[x - 0.6, y]]})
    assert "plan_id" in moving, moving
    def moving_r1() -> bool:
        st = wire.last_state("r1")
        return st["status"] == "tracking" and (abs(st["v"]) > 0.05 or abs(st["omega"]) > 0.2)

    wait_for(moving_r1, 20.0, "r1 moving")
    time.sleep(0.6)
    stack.procs["monitor"].kill9()
    committed = _rows(stack.db)  # what the killed process had committed
    assert done["plan_id"] in committed and moving["plan_id"] in committed
    ended = {k: v for k, v in committed.items() if v["outcome"] in FINAL}
    assert committed[moving["plan_id"]]["outcome"] == "active"
    assert (committed[moving["plan_id"]]["samples"] or 0) > 0
    stack.start("monitor")
    wait_for(lambda: "twr/_monitor/alive/monitor" in alive_tokens(session), 20.0, "monitor back")
    wait_for(lambda: wire.first(lambda e: e.get("type") == "goal_reached"
                                and e.get("plan_id") == moving["plan_id"]), 30.0,
             "goal_reached of the in-flight plan")
    drive(fs, "r1", 0.0, -0.2)
    time.sleep(1.0)
    after = _rows(stack.db)
    for plan_id, row in ended.items():  # ended plans: every committed value is unchanged
        changed = {k: (v, after[plan_id][k]) for k, v in row.items()
                   if k != "wall_updated" and v is not None and after[plan_id][k] != v}
        assert not changed, (plan_id, changed)
    resumed = after[moving["plan_id"]]
    before = committed[moving["plan_id"]]
    assert resumed["outcome"] == "reached"
    assert resumed["samples"] > before["samples"]
    for key in ("R_v_max", "R_tau_max", "R_p_max"):
        assert resumed[key] >= before[key] - 1e-12, key
    assert 0.0 < resumed["rbar_p_measured"] <= 1.0
    assert _series_dupes(stack.db) == 0
    print(f"monitor kill -9: {len(committed)} rows committed before ({len(ended)} ended, "
          f"unchanged after the restart); in-flight plan samples {before['samples']} -> "
          f"{resumed['samples']}; {len(after)} rows after, one per plan_id")
    record = get_json(session, f"twr/r1/metrics/plans/{done['plan_id']}")
    assert record["outcome"] == "reached"


def test_router_restart_services_reconnect(fs) -> None:
    session, stack = fs["session"], fs["stack"]
    stack.procs["router"].kill9()
    time.sleep(0.5)
    stack.start("router")
    wait_for(lambda: alive_tokens(session) >= {
        "twr/_planner/alive/planner", "twr/_monitor/alive/monitor",
        "twr/r1/alive/simulator", "twr/r2/alive/simulator"}, 30.0, "tokens after restart")
    wait_for(lambda: answers(session, "r1"), 20.0, "planner answering through the new router")
    plan = drive(fs, "r1", 0.25, 0.0)
    wait_for(lambda: get_json(session, f"twr/r1/metrics/plans/{plan['plan_id']}")
             .get("outcome") == "reached", 5.0, "monitor recorded the plan")
    for name, proc in stack.procs.items():
        assert proc.alive(), f"{name} died:\n{proc.log()[-2000:]}"
