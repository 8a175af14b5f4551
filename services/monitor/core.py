"""The monitor's pure core: per-plan accumulation (:class:`PlanTracker`) and the handlers of
states, events, trajectories and references that turn them into records of the store, and
the answers to metrics queries (:class:`MonitorCore`).  No Zenoh: the service feeds it.
"""

from __future__ import annotations

import array
import logging
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from twr.services import wire

from .metrics import Limits, PlannedPath, measured_metrics, ratios
from .store import ACTIVE, FINAL_OUTCOMES, PLAN_COLUMNS, MetricsStore, summarize

LOG = logging.getLogger("twr.monitor")

MAX_SAMPLES_PER_PLAN = 360_000  # one hour at 100 Hz; 8 bytes per value (array 'd')

EVENT_OUTCOME = {
    "goal_reached": "reached",
    "stopped": "stopped",
    "watchdog": "watchdog",
    "plan_cancelled": "cancelled",
}
EVENT_STATUS = {
    "plan_accepted": "moving",
    "goal_reached": "reached",
    "stopped": "stopped",
    "watchdog": "watchdog",
    "plan_cancelled": "idle",
}


@dataclass
class PlanTracker:
    """In-memory accumulation for one plan; :meth:`record` is its row of the store."""

    plan_id: str
    robot: str
    series_dt: float = 0.01
    info: dict[str, Any] = field(default_factory=dict)
    path: PlannedPath | None = None
    t: array.array = field(default_factory=lambda: array.array("d"))
    r_v: array.array = field(default_factory=lambda: array.array("d"))
    r_tau: array.array = field(default_factory=lambda: array.array("d"))
    x: array.array = field(default_factory=lambda: array.array("d"))
    y: array.array = field(default_factory=lambda: array.array("d"))
    yaw: array.array = field(default_factory=lambda: array.array("d"))
    violations: int = 0
    # Collision events attributed to the plan; known once the robot's endpoint says it counts
    # them (a state with ``collisions``, or a collision event).
    collisions: int = 0
    collisions_known: bool = False
    series: list[tuple[float, float, float, float]] = field(default_factory=list)
    series_written: int = 0
    outcome: str = ACTIVE
    dirty: bool = True
    ended_mono: float | None = None
    # Measured metrics committed by a previous monitor process (restart in mid-plan): the
    # samples behind them are gone, so new samples are merged with them, never replace them.
    base: dict[str, Any] = field(default_factory=dict)

    def merge_info(self, values: dict[str, Any]) -> None:
        for key, value in values.items():
            if value is not None:
                self.info[key] = value
        self.dirty = True

    @property
    def t0(self) -> float | None:
        return self.info.get("t0")

    @property
    def duration(self) -> float | None:
        d = self.info.get("duration")
        if d is None and self.path is not None:
            return self.path.duration
        return d

    def accepts(self, t: float) -> bool:
        if self.t and t <= self.t[-1]:
            return False  # duplicate or out of order
        if len(self.t) >= MAX_SAMPLES_PER_PLAN:
            return False
        if self.outcome != ACTIVE:
            # Late samples of an ended plan (state and events travel on different channels)
            # still count up to the end of its planned window or the sim time of its end.
            limits = [self.info.get("t_ended")]
            if self.t0 is not None and self.duration is not None:
                limits.append(self.t0 + self.duration)
            known = [x for x in limits if x is not None]
            return bool(known) and t <= max(known) + 1e-9
        return True

    def add(self, t: float, r_v: float, r_tau: float, violated: bool, pose: Sequence[float]):
        self.t.append(t)
        self.r_v.append(r_v)
        self.r_tau.append(r_tau)
        self.x.append(float(pose[0]))
        self.y.append(float(pose[1]))
        self.yaw.append(float(pose[2]))
        if violated:
            self.violations += 1
        if not self.series or t - self.series[-1][0] >= self.series_dt - 1e-12:
            # R_tau NaN: unknown (a state without torques), R_p is R_v.
            self.series.append((t, r_v, r_tau, r_v if math.isnan(r_tau) else max(r_v, r_tau)))
        self.dirty = True

    def end(self, outcome: str, t: float | None = None) -> bool:
        if self.outcome != ACTIVE:
            return False
        self.outcome = outcome
        self.info["wall_ended"] = time.time()
        if t is not None:
            self.info["t_ended"] = t
        self.ended_mono = time.monotonic()
        self.dirty = True
        return True

    def record(self) -> dict[str, Any]:
        rec = dict(self.info)
        rec["plan_id"] = self.plan_id
        rec["robot"] = self.robot
        rec["outcome"] = self.outcome
        if rec.get("duration") is None and self.path is not None:
            rec["duration"] = self.path.duration
        _timing_split(rec)
        if self.t:
            rec.update(
                measured_metrics(
                    self.t, self.r_v, self.r_tau, self.x, self.y, self.yaw,
                    t0=self.t0, duration=self.duration, path=self.path,
                )
            )
            rec["violations"] = self.violations
            if self.base:
                _merge_base(rec, self.base)
        if self.collisions_known or self.base.get("collisions") is not None:
            rec["collisions"] = int(self.base.get("collisions") or 0) + self.collisions
        return rec


RESUMED_KEYS = ("samples", "violations", "R_v_max", "R_tau_max", "R_p_max", "max_pos_error_m",
                "rbar_p_measured", "measured_span", "collisions")


def _merge_base(rec: dict[str, Any], base: dict[str, Any]) -> None:
    """Combine the measured metrics of the samples seen now with those committed before a
    restart: counts add up, maxima take the max, Rbar_p is the span-weighted mean."""
    for key in ("samples", "violations"):
        if base.get(key) is not None:
            rec[key] = int(base[key]) + int(rec.get(key) or 0)
    for key in ("R_v_max", "R_tau_max", "R_p_max", "max_pos_error_m"):
        known = [v for v in (base.get(key), rec.get(key)) if v is not None]
        if known:
            rec[key] = max(known)
    b_mean, b_span = base.get("rbar_p_measured"), base.get("measured_span")
    n_mean, n_span = rec.get("rbar_p_measured"), rec.get("measured_span")
    if b_mean is not None and b_span:
        if n_mean is not None and n_span:
            rec["rbar_p_measured"] = (b_mean * b_span + n_mean * n_span) / (b_span + n_span)
            rec["measured_span"] = b_span + n_span
        else:
            rec["rbar_p_measured"], rec["measured_span"] = b_mean, b_span


def _timing_split(rec: dict[str, Any]) -> None:
    received, accepted = rec.get("wall_received"), rec.get("wall_accepted")
    first_ref = rec.get("wall_first_ref") or rec.get("wall_first_ref_seen")
    if received is not None and accepted is not None:
        rec["planning_time_ms"] = (accepted - received) * 1e3
    elif rec.get("planner_planning_time_ms") is not None:
        rec["planning_time_ms"] = rec["planner_planning_time_ms"]
    if accepted is not None and first_ref is not None:
        rec["first_ref_ms"] = (first_ref - accepted) * 1e3
    if received is not None and first_ref is not None:
        rec["total_latency_ms"] = (first_ref - received) * 1e3


def _num(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _opt_num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _pair(value: Any, name: str) -> tuple[float, float]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise ValueError(f"{name} must be a pair, got {value!r}")
    return _num(value[0], name), _num(value[1], name)


def _opt_str(value: Any) -> str | None:
    return value if isinstance(value, str) and value else None


# ---------------------------------------------------------------------- the core
@dataclass
class RobotInfo:
    name: str
    status: str = "idle"
    active_plan: str | None = None
    last_t: float | None = None
    last_pose: list[float] | None = None
    last_state_wall: float | None = None
    last_plan_id: str | None = None


class MonitorCore:
    """Everything but Zenoh: message handlers (thread-safe) and query answers."""

    def __init__(
        self,
        store: MetricsStore,
        limits: Limits,
        *,
        series_hz: float = 100.0,
        keep_ended_s: float = 30.0,
    ) -> None:
        self.store = store
        self.limits = limits
        self.series_dt = 1.0 / series_hz if series_hz > 0 else 0.0
        self.keep_ended_s = keep_ended_s
        self._lock = threading.RLock()
        self._robots: dict[str, RobotInfo] = {}
        self._trackers: dict[str, PlanTracker] = {}
        self._closed: set[str] = set()
        self._seen_refs: set[str] = set()
        self.malformed: dict[str, int] = {}
        self.new_robots: list[str] = []

    # ------------------------------------------------------------ bookkeeping
    def bad_message(self, channel: str, key: str, exc: Exception) -> None:
        with self._lock:
            n = self.malformed.get(channel, 0) + 1
            self.malformed[channel] = n
        if n <= 10 or n % 1000 == 0:
            LOG.warning("malformed %s message on %s (#%d): %s", channel, key, n, exc)

    def _robot(self, name: str) -> RobotInfo:
        info = self._robots.get(name)
        if info is None:
            info = RobotInfo(name)
            self._robots[name] = info
            self.new_robots.append(name)
        return info

    def _tracker(self, plan_id: str, robot: str) -> PlanTracker | None:
        tr = self._trackers.get(plan_id)
        if tr is not None:
            return tr
        if plan_id in self._closed:
            return None
        stored = self.store.get_plan(plan_id)
        if stored is not None and stored.get("outcome") in FINAL_OUTCOMES:
            self._closed.add(plan_id)
            return None
        tr = PlanTracker(plan_id, robot, series_dt=self.series_dt)
        if stored is not None:  # restart: keep what was stored about the plan
            tr.merge_info(
                {k: stored[k] for k in ("mode", "mode_used", "fallback", "client_id", "t0",
                                        "duration", "segments",
                                        "goal", "wall_received", "wall_accepted",
                                        "wall_first_ref", "wall_first_ref_seen",
                                        "rbar_p_planned", "R_v_max_planned",
                                        "R_tau_max_planned") if stored.get(k) is not None}
            )
            tr.base = {k: stored[k] for k in RESUMED_KEYS if stored.get(k) is not None}
        self._trackers[plan_id] = tr
        return tr

    def _activate(self, robot: RobotInfo, plan_id: str, t: float | None) -> None:
        """A new plan is accepted: the previous active one of the robot is replaced."""
        previous = robot.active_plan
        if previous is not None and previous != plan_id:
            old = self._trackers.get(previous)
            if old is not None and old.end("replaced", t):
                self._write(old)
        robot.active_plan = plan_id
        robot.last_plan_id = plan_id

    def _write(self, tr: PlanTracker) -> None:
        rec = tr.record()
        new_series = tr.series[tr.series_written:]
        self.store.upsert_plan(rec, new_series)
        tr.series_written = len(tr.series)
        tr.dirty = False

    # ------------------------------------------------------------ handlers
    def on_state(self, robot_name: str, msg: Any) -> None:
        if not isinstance(msg, dict):
            raise ValueError(f"state must be a table, got {type(msg).__name__}")
        t = _num(msg.get("t"), "t")
        qd = _pair(msg.get("qd"), "qd")
        # A robot that measures no torques (a ROS 2 robot without joint efforts, through the
        # bridge) sends tau null: R_tau is unknown for the sample (docs/WIRE.md).
        tau = None if msg.get("tau") is None else _pair(msg.get("tau"), "tau")
        pose = msg.get("pose")
        if not isinstance(pose, list | tuple) or len(pose) != 3:
            raise ValueError(f"pose must be [x, y, yaw], got {pose!r}")
        pose = [_num(p, "pose") for p in pose]
        plan_id = _opt_str(msg.get("plan_id"))
        status = msg.get("status")
        r_v, r_tau, violated = ratios(qd, tau, self.limits)
        with self._lock:
            robot = self._robot(robot_name)
            robot.last_t, robot.last_pose, robot.last_state_wall = t, pose, time.time()
            ended = self._trackers.get(plan_id) if plan_id else None
            if plan_id is not None and (
                plan_id in self._closed or (ended is not None and ended.outcome != ACTIVE)
            ):
                pass  # a late sample of an ended plan says nothing new about the status
            elif status == "tracking":
                robot.status = "moving"
            elif status == "watchdog":
                robot.status = "watchdog"
            elif status == "holding" and robot.status not in ("reached", "stopped"):
                robot.status = "reached"
            elif status == "idle" and robot.status not in ("reached", "stopped", "watchdog"):
                robot.status = "idle"
            if plan_id is None:
                return
            tr = self._tracker(plan_id, robot_name)
            if tr is None:
                return
            if tr.accepts(t):
                tr.add(t, r_v, r_tau, violated, pose)
                if "collisions" in msg and not tr.collisions_known:
                    tr.collisions_known = True  # the simulator counts them: 0 is a count
            if status == "watchdog" and tr.end("watchdog", t):
                self._write(tr)

    def on_wheels_ref(self, robot_name: str, msg: Any) -> None:
        if not isinstance(msg, dict):
            raise ValueError("wheels/ref must be a table")
        plan_id = _opt_str(msg.get("plan_id"))
        if plan_id is None:
            return
        with self._lock:
            if plan_id in self._seen_refs:
                return
            self._seen_refs.add(plan_id)
            if len(self._seen_refs) > 10_000:
                self._seen_refs = {plan_id}
            tr = self._tracker(plan_id, robot_name)
            if tr is not None and "wall_first_ref_seen" not in tr.info:
                tr.merge_info({"wall_first_ref_seen": time.time()})
                self._write(tr)

    def on_trajectory(self, robot_name: str, msg: Any) -> None:
        if not isinstance(msg, dict):
            raise ValueError("trajectory must be a table")
        plan_id = _opt_str(msg.get("plan_id"))
        if plan_id is None:
            raise ValueError("trajectory without plan_id")
        path = None
        if msg.get("samples") is not None:
            path = PlannedPath.from_samples(msg["samples"])
        timing = msg.get("timing") if isinstance(msg.get("timing"), dict) else {}
        metrics = msg.get("metrics") if isinstance(msg.get("metrics"), dict) else {}
        planned = msg.get("info") if isinstance(msg.get("info"), dict) else {}
        info = {
            "mode": _opt_str(msg.get("mode")),
            "mode_used": _opt_str(planned.get("mode_used")),
            "fallback": _opt_str(planned.get("fallback")),
            "t0": _opt_num(msg.get("t0")),
            "duration": _opt_num(msg.get("duration")),
            "wall_received": _opt_num(timing.get("wall_received")),
            "wall_accepted": _opt_num(timing.get("wall_accepted")),
            "wall_first_ref": _opt_num(timing.get("wall_first_ref")),
            "rbar_p_planned": _opt_num(metrics.get("rbar_p")),
            "R_v_max_planned": _opt_num(metrics.get("R_v_max")),
            "R_tau_max_planned": _opt_num(metrics.get("R_tau_max")),
        }
        if info["duration"] is None and path is not None:
            info["duration"] = path.duration
        with self._lock:
            robot = self._robot(robot_name)
            tr = self._tracker(plan_id, robot_name)
            if tr is None:
                return
            tr.merge_info(info)
            if path is not None:
                tr.path = path
            if tr.outcome == ACTIVE:
                self._activate(robot, plan_id, info["t0"])
            self._write(tr)

    def on_event(self, robot_name: str, msg: Any) -> None:
        if not isinstance(msg, dict):
            raise ValueError("event must be a table")
        etype = msg.get("type")
        if not isinstance(etype, str):
            raise ValueError("event without a type")
        plan_id = _opt_str(msg.get("plan_id"))
        t = _opt_num(msg.get("t"))
        with self._lock:
            if etype in ("plan_rejected", "error"):
                # Not a robot entry (nor a liveliness token): rejections also come for robot
                # ids that nobody serves (any key a client puts to), an unbounded set.
                err = msg.get("error") if isinstance(msg.get("error"), dict) else {}
                self.store.add_rejection(
                    {
                        "robot": robot_name,
                        "wall": _opt_num(msg.get("wall")) or time.time(),
                        "type": etype,
                        "code": _opt_str(err.get("code")) or "unknown",
                        "message": str(err.get("message") or ""),
                        "field": _opt_str(err.get("field")),
                        "plan_id": plan_id,
                        "client_id": _opt_str(msg.get("id")),
                    }
                )
                return
            robot = self._robot(robot_name)
            if etype == "plan_accepted":
                if plan_id is None:
                    raise ValueError("plan_accepted without plan_id")
                tr = self._tracker(plan_id, robot_name)
                if tr is None:
                    return
                goal = msg.get("goal")
                tr.merge_info(
                    {
                        "mode": _opt_str(msg.get("mode")),
                        "mode_used": _opt_str(msg.get("mode_used")),
                        "fallback": _opt_str(msg.get("fallback")),
                        "client_id": _opt_str(msg.get("id")),
                        "t0": _opt_num(msg.get("t0")),
                        "duration": _opt_num(msg.get("duration")),
                        "segments": msg.get("segments")
                        if isinstance(msg.get("segments"), int)
                        else None,
                        "goal": goal if isinstance(goal, list | tuple) else None,
                        "rbar_p_planned": _opt_num(msg.get("rbar_p")),
                        "planner_planning_time_ms": _opt_num(msg.get("planning_time_ms")),
                    }
                )
                if "wall_accepted" not in tr.info:
                    tr.info["wall_accepted"] = _opt_num(msg.get("wall")) or time.time()
                robot.status = "moving"
                replaced = _opt_str(msg.get("replaces"))
                if replaced is not None and replaced != plan_id:
                    old = self._trackers.get(replaced)
                    if old is not None and old.end("replaced", t):
                        self._write(old)
                if tr.outcome == ACTIVE:
                    self._activate(robot, plan_id, t)
                self._write(tr)
                return
            if etype == "first_reference":
                target = plan_id or robot.active_plan
                tr = self._tracker(target, robot_name) if target else None
                if tr is not None:
                    tr.merge_info({k: _opt_num(msg.get(k)) for k in (
                        "wall_first_ref", "wall_received", "wall_accepted")})
                    self._write(tr)
                return
            if etype == "collision":
                # The simulator's contact episode: the plan it names (twr mode), else the
                # robot's active plan (a ROS 2 robot's simulator does not know the plan).
                target = plan_id or robot.active_plan
                tr = self._tracker(target, robot_name) if target else None
                if tr is not None:
                    tr.collisions += 1
                    tr.collisions_known = True
                    tr.dirty = True
                    self._write(tr)
                return
            if etype in EVENT_STATUS:
                robot.status = EVENT_STATUS[etype]
            outcome = EVENT_OUTCOME.get(etype)
            if outcome is None:
                return
            target = plan_id or robot.active_plan
            if target is None:
                return
            # A stop is a plan of its own that replaces the goal it stops: both end "stopped".
            replaced = _opt_str(msg.get("replaces"))
            for pid in (target, replaced) if replaced not in (None, target) else (target,):
                tr = self._tracker(pid, robot_name)
                if tr is not None and tr.end(outcome, t):
                    self._write(tr)
                if robot.active_plan == pid:
                    robot.active_plan = None

    # ------------------------------------------------------------ maintenance
    def flush(self, *, force: bool = False) -> int:
        """Write dirty plans; forget ended plans after ``keep_ended_s``. Returns rows written."""
        written = 0
        now = time.monotonic()
        with self._lock:
            for plan_id, tr in list(self._trackers.items()):
                if tr.dirty or force:
                    self._write(tr)
                    written += 1
                if tr.ended_mono is not None and now - tr.ended_mono > self.keep_ended_s:
                    del self._trackers[plan_id]
                    self._closed.add(plan_id)
            if len(self._closed) > 100_000:
                self._closed.clear()
        return written

    def take_new_robots(self) -> list[str]:
        with self._lock:
            out, self.new_robots = self.new_robots, []
        return out

    # ------------------------------------------------------------ queries
    def known_robots(self) -> list[str]:
        with self._lock:
            names = set(self._robots)
        names.update(self.store.robots())
        return sorted(names)

    def _plans(self, robot: str) -> list[dict[str, Any]]:
        stored = {p["plan_id"]: p for p in self.store.plans(robot)}
        with self._lock:
            live = [tr.record() for tr in self._trackers.values() if tr.robot == robot]
        for rec in live:  # in-memory values are the newest
            base = stored.get(rec["plan_id"], {})
            merged = dict(base)
            merged.update({k: v for k, v in rec.items() if v is not None})
            stored[rec["plan_id"]] = merged
        plans = [{k: p.get(k) for k in PLAN_COLUMNS} for p in stored.values()]
        plans.sort(key=lambda p: (p.get("wall_accepted") or 0.0, p["plan_id"]))
        return plans

    def summary(self, robot: str) -> dict[str, Any]:
        out = summarize(robot, self._plans(robot), self.store.rejections(robot))
        with self._lock:
            info = self._robots.get(robot)
            out["status"] = info.status if info else "idle"
            out["active_plan"] = info.active_plan if info else None
            out["last_state"] = (
                {"t": info.last_t, "pose": info.last_pose, "wall": info.last_state_wall}
                if info and info.last_t is not None
                else None
            )
            out["malformed_messages"] = sum(self.malformed.values())
        return out

    def plans(self, robot: str) -> list[dict[str, Any]]:
        return self._plans(robot)

    def plan(self, robot: str, plan_id: str) -> dict[str, Any] | None:
        with self._lock:  # the stored row and the tracker of one moment (handlers hold it)
            rec = self.store.get_plan(plan_id, with_series=True)
            tr = self._trackers.get(plan_id)
            if tr is not None:
                live = tr.record()
                # Every column, known or not yet (null), whether the plan is stored already
                # or only tracked: a record's fields do not depend on when it is asked for.
                rec = {**dict.fromkeys(PLAN_COLUMNS), **(rec or {})}
                rec.update({k: v for k, v in live.items() if v is not None})
                rec["series"] = {
                    "t": [s[0] for s in tr.series],
                    "R_v": [s[1] for s in tr.series],
                    "R_tau": [s[2] for s in tr.series],
                    "R_p": [s[3] for s in tr.series],
                }
        if rec is None or rec.get("robot") != robot:
            return None
        rec.pop("planner_planning_time_ms", None)
        return rec

    def plans_csv(self, robot: str) -> str:
        self.flush()
        return self.store.plans_csv(robot)

    def answer(self, key: str, prefix: str) -> tuple[str, Any] | tuple[None, dict[str, Any]]:
        """Answer one concrete metrics key: ``(key, body)`` or ``(None, error_body)``."""
        rest = key[len(prefix) + 1:].split("/") if key.startswith(prefix + "/") else []
        if len(rest) < 2 or rest[1] != "metrics":
            return None, wire.error_body("unknown_key", f"not a metrics key: {key}", "key")
        robot, tail = rest[0], rest[2:]
        if robot not in self.known_robots():
            return None, wire.error_body("unknown_robot", f"no data about robot {robot!r}", "robot")
        if not tail:
            return key, self.summary(robot)
        if tail == ["plans"]:
            return key, self.plans(robot)
        if len(tail) == 2 and tail[0] == "plans":
            rec = self.plan(robot, tail[1])
            if rec is None:
                return None, wire.error_body(
                    "unknown_plan", f"no plan {tail[1]!r} for robot {robot!r}", "plan_id"
                )
            return key, rec
        return None, wire.error_body("unknown_key", f"not a metrics key: {key}", "key")


