"""End to end: the very commands of docker/compose.yaml (router replaced by a Python router
on 127.0.0.1), driven through Zenoh and zenoh-cli.  Real processes, real PyBullet.

The tests share one stack and run in file order: the last one kills the planner.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from tests.procs import (
    ProcGroup,
    WireRecorder,
    alive_tokens,
    client_config,
    endpoint,
    free_port,
    get_json,
    wait_for,
)
from tests.test_compose import as_argv, compose_binary
from twr.planner import load_robot

pytestmark = pytest.mark.system

REPO = Path(__file__).resolve().parents[1]
ROBOT = load_robot()
TAU_MAX = np.array(ROBOT.wheel_torque_max)
QD_MAX = np.array(ROBOT.wheel_speed_max)
TIME_SCALE = 2.0
BIN = Path(sys.executable).parent


def compose_commands(ep: str, db: Path) -> dict[str, list[str]]:
    """The services' commands as compose.yaml runs them, pointed at our router."""
    env = {**os.environ, "TWR_ROBOTS": "3", "TWR_TIME_SCALE": str(TIME_SCALE)}
    out = subprocess.run(
        [str(compose_binary()), "-f", str(REPO / "docker" / "compose.yaml"), "config",
         "--format", "json"], capture_output=True, text=True, timeout=60, env=env, check=True,
    )
    services = json.loads(out.stdout)["services"]
    cmds = {}
    for name in ("monitor", "planner", "simulator"):
        argv = [a.replace("tcp/router:7447", ep) for a in as_argv(services[name]["command"])]
        argv = [str(db) if a.startswith("/data/") else a for a in argv]
        script = BIN / argv[0]
        assert script.is_file(), f"compose runs {argv[0]!r}, which is not installed in {BIN}"
        cmds[name] = [str(script), *argv[1:]]
    return cmds




@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("e2e")
    ep = endpoint(free_port())
    group = ProcGroup(tmp)
    rec = WireRecorder()
    try:
        group.python("router", "twr.services.router", "--listen", ep, "--no-multicast-scouting")
        cmds = compose_commands(ep, tmp / "twr-metrics.db")
        with zenoh.open(client_config_retry(ep)) as session:
            session.declare_subscriber("twr/*/state", rec.on_state)
            session.declare_subscriber("twr/*/events", rec.on_event)
            procs = {name: group.start(name, argv) for name, argv in cmds.items()}

            def up() -> bool:
                # The planner's robot token, not only its instance's: it is declared once
                # the planner has r1's state, and a goal that comes before is refused
                # (unknown_robot).
                return {"twr/_planner/alive/planner", "twr/r1/alive/planner",
                        "twr/_monitor/alive/monitor",
                        "twr/r3/alive/simulator"} <= alive_tokens(session)

            wait_for(up, 30.0, "planner, monitor and simulator liveliness")
            wait_for(lambda: rec.last_state("r1") is not None, 10.0, "states of r1")
            yield {"session": session, "rec": rec, "ep": ep, "group": group, "procs": procs,
                   "cmds": cmds}
    finally:
        group.stop_all()


def client_config_retry(ep: str) -> zenoh.Config:
    conf = client_config(ep)
    conf.insert_json5("connect/timeout_ms", "10000")
    return conf


def get_json_list(session: zenoh.Session, key: str) -> list[dict[str, Any]]:
    value = get_json(session, key)
    assert isinstance(value, list), value
    return value


def test_case_one_through_the_wire(stack) -> None:
    session, rec = stack["session"], stack["rec"]
    first = get_json(session, "twr/r1/plan", {"points": [[0.3, 0.0]]})
    assert "plan_id" in first, first
    # The second way-point arrives 0.3 s (sim) after the first, while the robot moves.
    wait_for(lambda: rec.last_state("r1")["t"] >= first["t0"] + 0.3, 10.0, "t0 + 0.3 s")
    moving = rec.last_state("r1")
    assert moving["v"] > 0.005, moving
    second = get_json(session, "twr/r1/plan", {"points": [[0.5, 0.2]], "append": True})
    assert "plan_id" in second, second
    wait_for(lambda: rec.find_event(type="goal_reached", plan_id=second["plan_id"]), 30.0,
             "goal_reached of the second plan")
    time.sleep(0.3)
    final = rec.last_state("r1")
    x, y, yaw = final["pose"]
    assert math.hypot(x - 0.5, y - 0.2) < 0.02
    assert abs(math.remainder(yaw - math.atan2(0.2, 0.2), 2 * math.pi)) < math.radians(3)
    with rec.lock:
        states = [s for s in rec.states["r1"] if s["t"] >= first["t0"]]
    tau = np.array([s["tau"] for s in states])
    assert np.all(np.abs(tau) <= TAU_MAX * (1 + 1e-9)), np.max(np.abs(tau) / TAU_MAX)
    # No jump in the wheel-speed reference at the replan (Case I): bounded by what the
    # torque limits allow (|qdd| <= tau_max / M11 ~ 19 rad/s^2), with margin.
    t = np.array([s["t"] for s in states])
    qd_ref = np.array([s["qd_ref"] for s in states])
    rate = np.abs(np.diff(qd_ref, axis=0)) / np.diff(t)[:, None]
    assert np.max(rate) < 40.0, np.max(rate)
    # The monitor has both plans with planning time and Rbar_p.
    plans = get_json_list(session, "twr/r1/metrics/plans")
    assert {first["plan_id"], second["plan_id"]} <= {p["plan_id"] for p in plans}
    record = get_json(session, f"twr/r1/metrics/plans/{second['plan_id']}")
    assert 0.0 < record["planning_time_ms"] < 100.0
    assert 0.3 < record["rbar_p_measured"] <= 1.0
    assert abs(record["rbar_p_planned"] - second["rbar_p"]) < 1e-9
    summary = get_json(session, "twr/r1/metrics")
    assert summary["last_goal"]["plan_id"] == second["plan_id"]
    assert summary["last_goal"]["outcome"] == "reached"
    # Torques are clipped by the simulator; the wheel speeds track the reference, which
    # cruises exactly at qd_max, within 1 %.
    assert record["R_tau_max"] <= 1.0 + 1e-9
    assert record["R_v_max"] < 1.01


def zenoh_cli(ep: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / "zenoh"), "--mode", "client", "--connect", ep,
         "--cfg", "scouting/multicast/enabled:false", *args],
        capture_output=True, text=True, timeout=30,
    )


def test_zenoh_cli_goal_metrics_and_bad_goal(stack) -> None:
    ep, rec = stack["ep"], stack["rec"]
    put = zenoh_cli(ep, "put", "-k", "twr/r2/waypoints", "-v", '{"points": [[0.2, 0.0]]}')
    assert put.returncode == 0, put.stderr
    wait_for(lambda: rec.find_event(robot="r2", type="plan_accepted"), 10.0, "plan_accepted")
    accepted = rec.find_event(robot="r2", type="plan_accepted")
    wait_for(lambda: rec.find_event(type="goal_reached", plan_id=accepted["plan_id"]), 20.0,
             "goal reached")
    time.sleep(1.5)
    got = zenoh_cli(ep, "--cfg", "queries_default_timeout:5000", "get", "-s", "twr/r2/metrics",
                    "--decoder", "json")
    assert got.returncode == 0, got.stderr
    summary = json.loads(got.stdout.strip().splitlines()[-1])
    summary = summary.get("value", summary) if isinstance(summary, dict) else summary
    text = json.dumps(summary)
    assert accepted["plan_id"] in text and "reached" in text
    # A malformed goal: an error event naming the field, and the service stays up.
    bad = zenoh_cli(ep, "put", "-k", "twr/r2/waypoints", "-v", '{"points": [[0.5, "x"]]}')
    assert bad.returncode == 0
    wait_for(lambda: rec.find_event(robot="r2", type="error"), 10.0, "error event")
    err = rec.find_event(robot="r2", type="error")["error"]
    assert err["code"] and "points[0][1]" in err["message"]
    refused = zenoh_cli(ep, "get", "-s", "twr/r2/plan", "-v", '{"points": [[1, 0]], "m": 2}')
    assert "m" in refused.stderr and "2" in refused.stderr, refused.stderr
    again = get_json(stack["session"], "twr/r2/plan", {"points": [[0.0, 0.0]], "execute": False})
    assert "plan_id" in again, again


def test_killing_the_planner_mid_motion_trips_the_watchdog(stack) -> None:
    session, rec, procs = stack["session"], stack["rec"], stack["procs"]
    plan = get_json(session, "twr/r3/plan", {"points": [[2.0, 0.0]]})
    assert "plan_id" in plan, plan
    wait_for(lambda: rec.last_state("r3")["v"] > 0.15, 20.0, "r3 at speed")
    procs["planner"].kill9()
    wait_for(lambda: rec.find_event(robot="r3", type="watchdog"), 5.0, "watchdog event")
    wait_for(lambda: abs(rec.last_state("r3")["v"]) < 1e-3, 10.0, "r3 stopped")
    with rec.lock:
        states = [s for s in rec.states["r3"] if s["t"] >= plan["t0"]]
    tau = np.array([s["tau"] for s in states])
    assert np.all(np.abs(tau) <= TAU_MAX * (1 + 1e-9))
    assert rec.last_state("r3")["status"] in ("idle", "watchdog")
    # A restarted planner rediscovers the robot and plans again.
    stack["group"].start("planner2", stack["cmds"]["planner"])

    def answers() -> bool:
        reply = get_json(session, "twr/r3/plan", {"points": [[0.0, 0.5]], "execute": False})
        return "plan_id" in reply  # {"no_reply": ...} until the planner's queryable is up

    wait_for(answers, 20.0, "restarted planner answering")
