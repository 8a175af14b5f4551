"""Optimal mode's fallback to the paper's timing, reported along the wire: the planner's
reply and ``plan_accepted`` event (``mode_used``, ``fallback``), the monitor's plan record
and ``twr send``'s summary line.

The system test runs the real router, planner, simulator and monitor (``Stack``, 127.0.0.1,
multicast off) with two robots at rest at the origin, as the simulator starts them; the goal
that falls back is tests/test_optimal.py's (a rest start at (0, 0) heading 0).
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from tests.procs import REPO, WireRecorder, client_config, endpoint, free_port, wait_for
from tests.test_optimal import FALLBACK_POINTS
from twr.services.monitor.core import MonitorCore
from twr.services.monitor.metrics import Limits
from twr.services.monitor.store import PLAN_COLUMNS, SCHEMA_VERSION, MetricsStore
from twr.services.tools.cli import plan_summary_text
from twr.services.tools.launcher import Stack, StackOptions
from twr.services.wire import decode, encode

REASON = "no feasible optimal retiming"  # the start of the planner core's reason
FALLBACK_GOAL = {"points": FALLBACK_POINTS, "mode": "optimal", "m": 7}
OPTIMAL_GOAL = {"points": [[0.5, 0.0], [0.8, 0.4]], "mode": "optimal", "m": 7}
NEW_COLUMNS = ("mode_used", "fallback")


# ---------------------------------------------------------------------- no processes
def test_summary_line_says_what_the_plan_fell_back_to() -> None:
    summary = {"plan_id": "r1-1", "robot": "r1", "mode": "optimal", "mode_used": "paper",
               "fallback": f"{REASON} (the profile stalls): the paper's timing law is used",
               "duration": 24.5, "segments": 9}
    assert plan_summary_text(summary).endswith(
        f"; fell back to paper: {REASON} (the profile stalls): the paper's timing law is used")
    summary.update(mode_used="optimal", fallback=None)
    assert "fell back" not in plan_summary_text(summary)


def test_core_records_the_timing_law_used(tmp_path: Path) -> None:
    core = MonitorCore(MetricsStore(tmp_path / "m.db"), Limits((6.67, 6.67), (0.022, 0.022)))
    core.on_event("r1", {"type": "plan_accepted", "plan_id": "r1-1", "t0": 0.0, "mode": "optimal",
                         "mode_used": "paper", "fallback": "why"})
    core.on_trajectory("r1", {"plan_id": "r1-2", "t0": 1.0, "duration": 1.0, "mode": "optimal",
                              "info": {"mode_used": "optimal", "fallback": None}})
    core.flush()
    one, two = core.store.get_plan("r1-1"), core.store.get_plan("r1-2")
    assert (one["mode"], one["mode_used"], one["fallback"]) == ("optimal", "paper", "why")
    assert (two["mode_used"], two["fallback"]) == ("optimal", None)
    assert {"mode_used", "fallback"} <= set(core.plans("r1")[0])


def test_a_record_has_every_column_before_it_is_stored(tmp_path: Path) -> None:
    """The record of a plan the monitor tracks but has not written yet (the answer to
    ``metrics/plans/<id>`` right after plan_accepted) has every column, null where unknown,
    as a stored one has: a plan without fallback says ``fallback: null`` either way."""
    core = MonitorCore(MetricsStore(tmp_path / "m.db"), Limits((6.67, 6.67), (0.022, 0.022)))
    # A handler between its tracker's update and its write (another thread asks meanwhile).
    tracker = core._tracker("r1-1", "r1")
    assert tracker is not None and core.store.get_plan("r1-1") is None
    tracker.merge_info({"mode": "optimal", "mode_used": "optimal", "fallback": None, "t0": 0.0})
    live = core.plan("r1", "r1-1")
    assert live is not None and set(PLAN_COLUMNS) - {"planner_planning_time_ms"} <= set(live)
    assert (live["mode_used"], live["fallback"]) == ("optimal", None)
    core.flush()
    stored = core.plan("r1", "r1-1")
    assert core.store.get_plan("r1-1") is not None and set(live) == set(stored)


def test_a_database_of_the_first_schema_gets_the_new_columns(tmp_path: Path) -> None:
    db = tmp_path / "v1.db"
    old_columns = [c for c in PLAN_COLUMNS if c not in NEW_COLUMNS]
    with sqlite3.connect(db) as conn:  # the plans table as a version-1 monitor wrote it
        cols = ", ".join(f"{c} {PLAN_COLUMNS[c]}" for c in old_columns)
        conn.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT)")
        conn.execute("INSERT INTO meta VALUES ('schema_version', '1')")
        conn.execute(f"CREATE TABLE plans ({cols}, PRIMARY KEY (plan_id))")
        conn.execute("INSERT INTO plans (plan_id, robot, mode, duration, outcome) "
                     "VALUES ('r1-old', 'r1', 'optimal', 2.5, 'reached')")
    for _ in range(2):  # and a second open finds nothing to add
        with MetricsStore(db) as store:
            assert store.schema_version() == SCHEMA_VERSION
            old = store.get_plan("r1-old")
            assert old["duration"] == 2.5 and old["outcome"] == "reached"
            assert old["mode_used"] is None and old["fallback"] is None
            store.upsert_plan({"plan_id": "r1-new", "robot": "r1", "mode": "optimal",
                               "mode_used": "paper", "fallback": "why"})
            assert store.get_plan("r1-new")["fallback"] == "why"
            header = store.plans_csv("r1").splitlines()[0].split(",")
            assert header == list(PLAN_COLUMNS)
    with sqlite3.connect(db) as conn:
        names = [row[1] for row in conn.execute("PRAGMA table_info(plans)")]
    assert sorted(names) == sorted(PLAN_COLUMNS)


# ---------------------------------------------------------------------- real processes
@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("fallback")
    ep = endpoint(free_port())
    lines: list[str] = []
    opts = StackOptions(listen=[ep], multicast=False, robots=2, db=str(tmp / "metrics.db"),
                        ready_timeout=60.0)
    with Stack(opts, sink=lambda name, line: lines.append(f"{name}| {line}")) as st_, \
            zenoh.open(client_config(ep)) as session:
        rec = WireRecorder()
        session.declare_subscriber("twr/*/events", rec.on_event)
        session.declare_subscriber("twr/*/state", rec.on_state)
        wait_for(lambda: {"r1", "r2"} <= set(rec.latest), 20.0, "states of r1 and r2")
        yield {"stack": st_, "session": session, "rec": rec, "ep": ep, "lines": lines}


def get(session: zenoh.Session, key: str, payload: Any) -> Any:
    for reply in session.get(key, payload=encode(payload), timeout=10.0):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes())[0]
        return {"reply_err": decode(reply.err.payload.to_bytes())[0]}
    raise AssertionError(f"no reply on {key}")


def monitor_record(session: zenoh.Session, robot: str, plan_id: str) -> dict[str, Any]:
    """The monitor's record of ``plan_id`` once it has the plan_accepted event's fields."""
    found: dict[str, Any] = {}

    def recorded() -> bool:
        rec = get(session, f"twr/{robot}/metrics/plans/{plan_id}", {})
        if isinstance(rec, dict) and rec.get("mode_used") is not None:
            found.update(rec)
            return True
        return False

    wait_for(recorded, 10.0, f"the monitor's record of {plan_id}")
    return found


def check_fallback(body: dict[str, Any]) -> None:
    assert body["mode"] == "optimal" and body["mode_used"] == "paper", body
    assert body["fallback"].startswith(REASON), body


@pytest.mark.system
def test_a_fallback_is_reported_by_reply_event_monitor_and_cli(stack) -> None:
    session, rec, ep = stack["session"], stack["rec"], stack["ep"]
    start = rec.last_state("r1")
    assert start["status"] == "idle" and max(abs(v) for v in start["pose"]) < 1e-3, start
    dry = get(session, "twr/r1/plan", {**FALLBACK_GOAL, "execute": False})
    assert dry.get("execute") is False, dry
    check_fallback(dry)
    send = subprocess.run(
        [sys.executable, "-m", "twr.services.tools.cli", "send", "--robot", "r1", "--connect",
         ep, "--no-multicast-scouting", "--points", json.dumps(FALLBACK_POINTS),
         "--mode", "optimal", "--m", "7", "--dry-run"],
        capture_output=True, text=True, timeout=60, cwd=REPO,
    )
    assert send.returncode == 0, send.stderr
    assert f"fell back to paper: {REASON}" in send.stdout, send.stdout
    summary = get(session, "twr/r1/plan", FALLBACK_GOAL)
    check_fallback(summary)
    wait_for(lambda: rec.find_event(type="plan_accepted", plan_id=summary["plan_id"]), 10.0,
             "plan_accepted")
    accepted = rec.find_event(type="plan_accepted", plan_id=summary["plan_id"])
    check_fallback(accepted)
    assert accepted["fallback"] == summary["fallback"] == dry["fallback"]
    record = monitor_record(session, "r1", summary["plan_id"])
    check_fallback(record)
    assert record["fallback"] == summary["fallback"]


@pytest.mark.system
def test_a_plan_without_fallback_says_so(stack) -> None:
    session, rec = stack["session"], stack["rec"]
    summary = get(session, "twr/r2/plan", OPTIMAL_GOAL)
    assert (summary["mode"], summary["mode_used"]) == ("optimal", "optimal"), summary
    assert "fallback" in summary and summary["fallback"] is None
    wait_for(lambda: rec.find_event(type="plan_accepted", plan_id=summary["plan_id"]), 10.0,
             "plan_accepted")
    accepted = rec.find_event(type="plan_accepted", plan_id=summary["plan_id"])
    assert accepted["mode_used"] == "optimal" and accepted["fallback"] is None
    record = monitor_record(session, "r2", summary["plan_id"])
    assert record["mode_used"] == "optimal" and record["fallback"] is None
