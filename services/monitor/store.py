"""Durable SQLite store of the monitor's per-plan metrics (MATH.md eq. 25).

Tables:

* ``plans``       one row per ``plan_id`` (UNIQUE): timing split, planned and measured
                  metrics, tracking errors, outcome.  Written with an upsert whose columns
                  are merged with ``COALESCE`` so that a partial or duplicate update never
                  erases a value and never creates a second row.
* ``rp_series``   downsampled R_v / R_tau / R_p samples of a plan (sim time), for plots.
* ``rejections``  rejected requests (``plan_rejected`` / ``error`` events), deduplicated.

A file written by an older monitor gets the columns it lacks when it is opened.  The
database runs in WAL mode with ``synchronous=FULL``: every committed plan update
survives a ``kill -9`` of the writer (and a power cut).  Every public method takes the
store's lock, so a single connection can be shared by Zenoh callback threads.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import sqlite3
import threading
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 3  # 2: mode_used, fallback; 3: collisions

# Column name -> SQL type of the ``plans`` table, in CSV order.
PLAN_COLUMNS: dict[str, str] = {
    "plan_id": "TEXT NOT NULL",
    "robot": "TEXT NOT NULL",
    "mode": "TEXT",  # the mode asked for
    "mode_used": "TEXT",  # the timing law the plan got (optimal mode may fall back to paper)
    "fallback": "TEXT",  # why the plan is not all the mode's own timing (null: it is)
    "client_id": "TEXT",
    "t0": "REAL",
    "duration": "REAL",
    "segments": "INTEGER",
    "goal": "TEXT",  # JSON [x, y, yaw]
    "wall_received": "REAL",
    "wall_accepted": "REAL",
    "wall_first_ref": "REAL",
    "wall_first_ref_seen": "REAL",  # monitor's own receipt of the first wheels/ref
    "planning_time_ms": "REAL",  # received -> accepted
    "first_ref_ms": "REAL",  # accepted -> first reference
    "total_latency_ms": "REAL",  # received -> first reference
    "rbar_p_planned": "REAL",
    "R_v_max_planned": "REAL",
    "R_tau_max_planned": "REAL",
    "rbar_p_measured": "REAL",
    "R_v_max": "REAL",
    "R_tau_max": "REAL",
    "R_p_max": "REAL",
    "violations": "INTEGER",
    "samples": "INTEGER",
    "measured_span": "REAL",  # sim seconds covered by the Rbar_p integral
    "max_pos_error_m": "REAL",
    "final_pos_error_m": "REAL",
    "final_heading_error_rad": "REAL",
    # Contact episodes with obstacles during the plan (the simulator's collision events);
    # null: the robot's endpoint reports none (a ROS 2 robot without a simulator's world).
    "collisions": "INTEGER",
    "outcome": "TEXT",  # active / reached / stopped / watchdog / replaced / cancelled
    "wall_ended": "REAL",
    "t_ended": "REAL",
    "wall_updated": "REAL",
}

ACTIVE = "active"
FINAL_OUTCOMES = ("reached", "stopped", "watchdog", "replaced", "cancelled")


def _schema_sql() -> str:
    cols = ",\n  ".join(f"{name} {kind}" for name, kind in PLAN_COLUMNS.items())
    return f"""
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS plans (
  {cols},
  PRIMARY KEY (plan_id)
);
CREATE INDEX IF NOT EXISTS plans_robot ON plans (robot, wall_accepted);
CREATE TABLE IF NOT EXISTS rp_series (
  plan_id TEXT NOT NULL,
  t REAL NOT NULL,
  r_v REAL,
  r_tau REAL,
  r_p REAL,
  PRIMARY KEY (plan_id, t)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS rejections (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  robot TEXT NOT NULL,
  wall REAL NOT NULL,
  type TEXT,
  code TEXT,
  message TEXT,
  field TEXT,
  plan_id TEXT,
  client_id TEXT,
  UNIQUE (robot, wall, code, message)
);
CREATE INDEX IF NOT EXISTS rejections_robot ON rejections (robot, wall);
"""


class MetricsStore:
    """Thread-safe SQLite store; open with a path (``":memory:"`` for tests)."""

    def __init__(self, path: str | Path, *, synchronous: str = "FULL") -> None:
        if synchronous.upper() not in ("NORMAL", "FULL", "EXTRA"):
            raise ValueError(f"synchronous must be NORMAL, FULL or EXTRA, got {synchronous!r}")
        self.path = str(path)
        if self.path != ":memory:":
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        # Autocommit mode: transactions are opened explicitly with BEGIN IMMEDIATE.
        self._db = sqlite3.connect(
            self.path, check_same_thread=False, isolation_level=None, timeout=10.0
        )
        self._db.row_factory = sqlite3.Row
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute(f"PRAGMA synchronous={synchronous.upper()}")
            self._db.execute("PRAGMA busy_timeout=10000")
            self._db.executescript(_schema_sql())
            self._migrate()

    def _migrate(self) -> None:
        """Bring a file of an older schema up to this one: the PLAN_COLUMNS its ``plans``
        table lacks are added (at the end of the table, NULL in the rows it has; the CSV and
        the records name their columns, so the order does not matter).  One transaction:
        two monitors that open the same file at once add each column once."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            have = {row[1] for row in self._db.execute("PRAGMA table_info(plans)")}
            for name, kind in PLAN_COLUMNS.items():
                if name not in have:
                    self._db.execute(f"ALTER TABLE plans ADD COLUMN {name} {kind}")
            self._db.execute(
                "INSERT INTO meta (key, value) VALUES ('schema_version', :v) "
                "ON CONFLICT(key) DO UPDATE SET value = :v "
                "WHERE CAST(meta.value AS INTEGER) < CAST(:v AS INTEGER)",
                {"v": str(SCHEMA_VERSION)},
            )
            self._db.execute("COMMIT")
        except BaseException:
            self._db.execute("ROLLBACK")
            raise

    def schema_version(self) -> int:
        with self._lock:
            row = self._db.execute(
                "SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        return int(row[0])

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        with self._lock, contextlib.suppress(sqlite3.Error):
            self._db.close()

    def __enter__(self) -> MetricsStore:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def pragma(self, name: str) -> Any:
        with self._lock:
            return self._db.execute(f"PRAGMA {name}").fetchone()[0]

    # ------------------------------------------------------------------ writes
    def upsert_plan(
        self,
        record: dict[str, Any],
        series: Sequence[tuple[float, float, float, float]] | None = None,
        *,
        replace_series: bool = False,
    ) -> None:
        """Insert or merge one plan record (and optionally its R_p series) in ONE transaction.

        ``record`` must contain ``plan_id`` and ``robot``; unknown keys are ignored, ``None``
        values keep what is stored.  ``series`` rows are ``(t, r_v, r_tau, r_p)``; rows with
        an already stored ``t`` are ignored unless ``replace_series``.
        """
        row = {k: _sql_value(v) for k, v in record.items() if k in PLAN_COLUMNS}
        if not row.get("plan_id") or not row.get("robot"):
            raise ValueError("a plan record needs plan_id and robot")
        row["wall_updated"] = time.time()
        names = list(row)
        placeholders = ", ".join(f":{n}" for n in names)
        updates = ", ".join(
            f"{n} = COALESCE(excluded.{n}, plans.{n})" for n in names if n != "plan_id"
        )
        sql = (
            f"INSERT INTO plans ({', '.join(names)}) VALUES ({placeholders}) "
            f"ON CONFLICT(plan_id) DO UPDATE SET {updates}"
        )
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.execute(sql, row)
                if series:
                    if replace_series:
                        self._db.execute(
                            "DELETE FROM rp_series WHERE plan_id = ?", (row["plan_id"],)
                        )
                    self._db.executemany(
                        "INSERT OR IGNORE INTO rp_series (plan_id, t, r_v, r_tau, r_p) "
                        "VALUES (?, ?, ?, ?, ?)",
                        [
                            (row["plan_id"], *(_sql_value(float(x)) for x in s))
                            for s in series
                        ],
                    )
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise

    def add_rejection(self, rejection: dict[str, Any]) -> bool:
        """Store a rejected request; returns False when it was already stored."""
        fields = ("robot", "wall", "type", "code", "message", "field", "plan_id", "client_id")
        row = {k: _sql_value(rejection.get(k)) for k in fields}
        if not row["robot"]:
            raise ValueError("a rejection needs a robot")
        if row["wall"] is None:
            row["wall"] = time.time()
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                cur = self._db.execute(
                    f"INSERT OR IGNORE INTO rejections ({', '.join(fields)}) "
                    f"VALUES ({', '.join(':' + f for f in fields)})",
                    row,
                )
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        return cur.rowcount > 0

    # ------------------------------------------------------------------ reads
    def robots(self) -> list[str]:
        with self._lock:
            rows = self._db.execute(
                "SELECT robot FROM plans UNION SELECT robot FROM rejections ORDER BY robot"
            ).fetchall()
        return [r[0] for r in rows]

    def get_plan(self, plan_id: str, *, with_series: bool = False) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM plans WHERE plan_id = ?", (plan_id,)).fetchone()
            series = (
                self._db.execute(
                    "SELECT t, r_v, r_tau, r_p FROM rp_series WHERE plan_id = ? ORDER BY t",
                    (plan_id,),
                ).fetchall()
                if row is not None and with_series
                else None
            )
        if row is None:
            return None
        rec = _plan_dict(row)
        if with_series:
            rec["series"] = {
                "t": [s[0] for s in series or ()],
                "R_v": [s[1] for s in series or ()],
                "R_tau": [s[2] for s in series or ()],
                "R_p": [s[3] for s in series or ()],
            }
        return rec

    def plans(self, robot: str | None = None) -> list[dict[str, Any]]:
        with self._lock:
            if robot is None:
                rows = self._db.execute(
                    "SELECT * FROM plans ORDER BY robot, wall_accepted, plan_id"
                ).fetchall()
            else:
                rows = self._db.execute(
                    "SELECT * FROM plans WHERE robot = ? ORDER BY wall_accepted, plan_id",
                    (robot,),
                ).fetchall()
        return [_plan_dict(r) for r in rows]

    def rejections(self, robot: str | None = None) -> list[dict[str, Any]]:
        with self._lock:
            if robot is None:
                rows = self._db.execute("SELECT * FROM rejections ORDER BY wall, id").fetchall()
            else:
                rows = self._db.execute(
                    "SELECT * FROM rejections WHERE robot = ? ORDER BY wall, id", (robot,)
                ).fetchall()
        return [dict(r) for r in rows]

    def count_plans(self, robot: str | None = None) -> int:
        with self._lock:
            if robot is None:
                return int(self._db.execute("SELECT COUNT(*) FROM plans").fetchone()[0])
            return int(
                self._db.execute("SELECT COUNT(*) FROM plans WHERE robot = ?", (robot,)).fetchone()[
                    0
                ]
            )

    def summary(self, robot: str) -> dict[str, Any]:
        """Aggregates of one robot's stored plans and rejections."""
        return summarize(robot, self.plans(robot), self.rejections(robot))

    # ------------------------------------------------------------------ export
    def plans_csv(self, robot: str | None = None) -> str:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        names = list(PLAN_COLUMNS)
        writer.writerow(names)
        for rec in self.plans(robot):
            row = []
            for n in names:
                value = rec.get(n)
                if n == "goal" and value is not None:
                    value = json.dumps(value, separators=(",", ":"))
                row.append("" if value is None else value)
            writer.writerow(row)
        return buf.getvalue()

    def export_csv(self, out: str | Path, robot: str | None = None) -> int:
        """Write the plans table to ``out``; returns the number of plan rows."""
        text = self.plans_csv(robot)
        Path(out).write_text(text, encoding="utf-8")
        return text.count("\n") - 1


# ---------------------------------------------------------------------- helpers
def summarize(
    robot: str, plans: Sequence[dict[str, Any]], rejections: Sequence[dict[str, Any]]
) -> dict[str, Any]:
    """The aggregate part of the ``{prefix}/<robot>/metrics`` summary."""
    ptimes = [p["planning_time_ms"] for p in plans if _finite(p.get("planning_time_ms"))]
    rbar = [p["rbar_p_measured"] for p in plans if _finite(p.get("rbar_p_measured"))]
    taus = [p["R_tau_max"] for p in plans if _finite(p.get("R_tau_max"))]
    errs = [p["max_pos_error_m"] for p in plans if _finite(p.get("max_pos_error_m"))]
    # The latest accepted plan; ties (same wall time) go to the later one in the list.
    last_plan = max(
        enumerate(plans), key=lambda ip: (ip[1].get("wall_accepted") or 0.0, ip[0]),
        default=(0, None),
    )[1]
    last_rej = max(rejections, key=lambda r: (r.get("wall") or 0.0), default=None)
    last_goal: dict[str, Any] | None = None
    if last_plan is not None:
        last_goal = {
            "plan_id": last_plan["plan_id"],
            "outcome": last_plan.get("outcome"),
            "goal": last_plan.get("goal"),
            "duration": last_plan.get("duration"),
            "rbar_p_planned": last_plan.get("rbar_p_planned"),
            "rbar_p_measured": last_plan.get("rbar_p_measured"),
            "final_pos_error_m": last_plan.get("final_pos_error_m"),
            "wall": last_plan.get("wall_accepted"),
        }
    if last_rej is not None and (
        last_goal is None or (last_rej.get("wall") or 0.0) > (last_goal["wall"] or 0.0)
    ):
        last_goal = {
            "plan_id": last_rej.get("plan_id"),
            "outcome": "rejected",
            "code": last_rej.get("code"),
            "message": last_rej.get("message"),
            "wall": last_rej.get("wall"),
        }
    return {
        "robot": robot,
        "last_goal": last_goal,
        "plans": len(plans),
        "rejected": len(rejections),
        "planning_time_ms": {
            "p50": percentile(ptimes, 50.0),
            "p99": percentile(ptimes, 99.0),
            "max": max(ptimes) if ptimes else None,
        },
        "rbar_p_measured_mean": sum(rbar) / len(rbar) if rbar else None,
        "max_R_tau": max(taus) if taus else None,
        "max_tracking_error_m": max(errs) if errs else None,
        "violations": sum(int(p.get("violations") or 0) for p in plans),
        "collisions": sum(int(p.get("collisions") or 0) for p in plans),
        "outcomes": _count(p.get("outcome") for p in plans),
    }


def percentile(values: Iterable[float], q: float) -> float | None:
    """Linear-interpolation percentile (numpy's default method); None when empty."""
    data = sorted(values)
    if not data:
        return None
    if len(data) == 1:
        return float(data[0])
    pos = (len(data) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(data) - 1)
    return float(data[lo] + (data[hi] - data[lo]) * (pos - lo))


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def _count(items: Iterable[Any]) -> dict[str, int]:
    out: dict[str, int] = {}
    for item in items:
        key = str(item)
        out[key] = out.get(key, 0) + 1
    return out


def _sql_value(value: Any) -> Any:
    if value is None or isinstance(value, str | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list | tuple | dict):
        return json.dumps(value, separators=(",", ":"))
    if hasattr(value, "item"):  # numpy scalar
        return _sql_value(value.item())
    return str(value)


def _plan_dict(row: sqlite3.Row) -> dict[str, Any]:
    rec = {k: row[k] for k in row.keys()}  # noqa: SIM118 (sqlite3.Row is not a mapping)
    goal = rec.get("goal")
    if isinstance(goal, str):
        with contextlib.suppress(ValueError):
            rec["goal"] = json.loads(goal)
    return rec
