"""The planner service: goals in, wheel references out (docs/WIRE.md).

Per robot (discovered from ``{prefix}/<robot>/state``) it keeps the latest measured state
and an estimate of the simulator's clock, plans with the planner core on every goal
(``plan`` from the measured pose when the robot is idle, ``replan`` from the current plan's
state a little ahead of now when it is moving, so that the wheel speeds do not jump) and
streams the accepted plan as ``wheels/ref`` preview windows.

Keys (``{prefix}`` defaults to ``twr``, ``<robots>`` to ``*``)::

    {prefix}/<robots>/state               sub   measured state (msgpack; ring channel)
    {prefix}/<robots>/waypoints           sub   a goal; errors -> error / plan_rejected event
    {prefix}/<robots>/plan                qbl   a goal; reply = plan summary, or reply_err
    {prefix}/<robots>/stop                sub   minimum-time stop along the current path
    {prefix}/<robots>/map                 sub   the robot's occupancy grid (maps.MapStore)
    {prefix}/<robots>/alive/simulator     liveliness sub: simulator gone -> plan cancelled
    {prefix}/<robots>/alive/bridge        the same for a bridge (a ROS 2 robot's endpoint)
    {prefix}/<robot>/wheels/ref           pub   msgpack preview windows (packed float64)
    {prefix}/<robot>/trajectory           pub   msgpack (packed samples) or JSON: the plan
    {prefix}/<robot>/events               pub   JSON (msgpack when the request was msgpack)
    {prefix}/_planner/alive/planner       liveliness token of this instance
    {prefix}/<robot>/alive/planner        liveliness token per served robot

Streaming: the first window of an accepted plan is published from the request's callback
as soon as the plan is ready; then one window every ``1/--publish-rate`` seconds from one
streaming thread.  A window starts 50 ms (``streaming.WINDOW_BACK``) before the estimated
sim time (on the plan's ``dt`` grid, never before the plan's start) and holds ``--preview``
seconds of samples; the message that holds the plan's last sample has ``hold: true`` and
ends the stream of that plan.  A stop request turns into a new plan (a new ``plan_id``)
whose samples decelerate along the path; it is announced by a ``stopped`` event.

Run: ``python -m twr.services.planner_service --connect tcp/127.0.0.1:7447`` (or ``twr-planner``).
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import secrets
import sys
import threading
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import zenoh

from twr import planner
from twr.planner import sample_kernels
from twr.planner.errors import PlannerError
from twr.services.runtime.daemon import Daemon
from twr.services.runtime.flags import EVENTS_CONGESTION, config_from_args
from twr.services.runtime.rings import STATE_DRAIN_PERIOD, STATE_RING
from twr.services.wire import (
    JSON,
    MSGPACK,
    DecodeError,
    Keys,
    WireError,
    decode,
    encode,
    error_body,
    is_one_robot,
    robot_of,
)
from twr.services.wire.goals import Goal, GoalError, decode_payload, goal_from_value
from twr.services.wire.references import build_reference
from twr.services.wire.stop import check_stop_payload

from .clock import MeasuredState, measured_state
from .documents import DOC_METRICS_RATE, DocResult, DocumentQueue, build_document, make_doc_pool
from .errors import RequestError, current_error
from .lead import LeadEstimator
from .maps import MapStore
from .planning import Planned, plan_goal
from .settings import Settings, parse_args
from .streaming import ActivePlan, last_index

SERVICE = "planner"
FOLLOWUP_DELAY = 0.002  # [s] after a first reference, see PlannerService._later
# The services that are a robot's endpoint (they drive it and publish its state): when one's
# liveliness token goes away, the robot's plan is cancelled (docs/WIRE.md ``alive``).
ENDPOINTS = ("simulator", "bridge")
# [s] a goal for a robot whose endpoint is alive but whose first state has not come yet waits
# this long for it (a robot publishes states at 20-60 Hz), polling every STATE_POLL
FIRST_STATE_WAIT = 0.25
STATE_POLL = 0.01


@dataclass
class RobotEntry:
    """One robot served: its publishers and token, newest state and streamed plan."""

    name: str
    keys: Keys
    pub_ref: Any
    pub_events: Any
    pub_traj: Any
    token: Any
    state: MeasuredState | None = None
    plan: ActivePlan | None = None
    seq: int = 0
    counter: int = 0
    installed: str | None = None  # plan_id of the last plan streamed to the robot


@dataclass
class Outcome:
    """What one goal request produced (for the reply and the events)."""

    summary: dict[str, Any]
    plan: ActivePlan | None = None
    traj: Any = None
    replaces: str | None = None
    timing: dict[str, float | None] = field(default_factory=dict)


# ============================================================================ service
class PlannerService:
    """All robots of one planner instance.  Thread-safe: Zenoh callbacks (one thread per
    declared entity) and the streaming thread share one lock."""

    def __init__(
        self,
        session: zenoh.Session,
        robot: planner.RobotParams,
        settings: Settings,
        log: logging.Logger | None = None,
        doc_pool: ProcessPoolExecutor | None = None,
    ) -> None:
        self._doc_pool = doc_pool  # made before the session by main() (make_doc_pool)
        self.session = session
        self.robot = robot
        # One core planner per service: it keeps the robot's constants and its corner cache.
        self.core = planner.Planner(robot)
        sample_kernels.warm()  # (every plan's windows are sampled by it: loaded now)
        self._state_sub: Any = None  # ring channel of measured states (see _drain_states)
        self._state_lock = threading.Lock()  # one drain at a time
        self._state_thread: threading.Thread | None = None
        self.settings = settings
        self.log = log or logging.getLogger("twr.planner")
        self.epoch = secrets.token_hex(4)
        self.lock = threading.RLock()
        self._plan_lock = threading.Lock()  # planning (the core), see _plan_goal
        self.robots: dict[str, RobotEntry] = {}
        self._declared: list[Any] = []
        self._endpoints: set[str] = set()  # liveliness keys of the robots' endpoints alive
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._followups: queue.Queue = queue.Queue()
        self._worker: threading.Thread | None = None
        self._docs: DocumentQueue | None = None
        self._leads = LeadEstimator(settings.lead)
        self.maps = MapStore()  # each robot's map: its plans keep clearance on it

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> PlannerService:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        s, z = self.settings, self.session
        # A ring channel, not a callback per state (runtime/rings.py); _state_loop drains it.
        self._state_sub = z.declare_subscriber(s.key("state"),
                                               zenoh.handlers.RingChannel(STATE_RING))
        self._declared.append(self._state_sub)
        self._declared.append(z.declare_subscriber(s.key("waypoints"), self._on_waypoints))
        self._declared.append(z.declare_subscriber(s.key("stop"), self._on_stop))
        self._declared.append(z.declare_subscriber(s.key("map"), self._on_map))
        self._declared.append(z.declare_queryable(s.key("plan"), self._on_plan_query))
        for endpoint in ENDPOINTS:
            self._declared.append(
                z.liveliness().declare_subscriber(
                    s.key(f"alive/{endpoint}"), self._on_endpoint_alive, history=True
                )
            )
        self._state_thread = threading.Thread(target=self._state_loop, name="twr-states",
                                              daemon=True)
        self._state_thread.start()
        self._thread = threading.Thread(target=self._stream_loop, name="twr-stream", daemon=True)
        self._thread.start()
        self._worker = threading.Thread(target=self._followup_loop, name="twr-followup",
                                        daemon=True)
        self._worker.start()
        if s.doc_workers > 0:
            self._docs = DocumentQueue(s.doc_workers, self._later, self._superseded, self.log,
                                       self._doc_pool, s.trajectory_format)
        # Last: the token says the planner is up, its subscriptions declared before it.
        self._declared.append(z.liveliness().declare_token(f"{s.prefix}/_planner/alive/planner"))
        self.log.info(
            "planner epoch %s serving %s (ref %.0f Hz, preview %.3f s, publish %.0f Hz, "
            "lead %.3f s)", self.epoch, s.key("*"), s.ref_rate, s.preview, s.publish_rate, s.lead,
        )

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._state_thread is not None:
            self._state_thread.join(timeout=2.0)
        if self._docs is not None:
            self._docs.close()
        if self._worker is not None:
            self._followups.put(None)
            self._worker.join(timeout=2.0)
        with self.lock:
            entries = list(self.robots.values())
            self.robots.clear()
        with self._state_lock:  # a liveliness callback may still drain: not a closed ring
            self._state_sub = None
        for obj in self._declared + [e.token for e in entries]:
            try:
                obj.undeclare()
            except Exception:  # already gone with the session
                self.log.debug("undeclare failed", exc_info=True)
        self._declared.clear()

    # ------------------------------------------------------------------ helpers
    def _robot_from_key(self, key: str) -> str | None:
        """Robot id from a concrete key; ``None`` when the robot chunk is a wildcard (then
        the instance's own ``--robots`` is used when it names one robot)."""
        try:
            chunk = robot_of(key, self.settings.prefix)
        except ValueError:
            chunk = None
        if chunk is not None and is_one_robot(chunk):
            return chunk
        own = self.settings.robots
        return own if is_one_robot(own) else None

    def _entry(self, name: str) -> RobotEntry:
        """Existing entry, or a new one (publishers and liveliness token declared)."""
        entry = self.robots.get(name)
        if entry is None:
            keys = Keys(name, self.settings.prefix)
            z = self.session
            entry = RobotEntry(
                name=name,
                keys=keys,
                # References first on every link (Zenoh keeps a queue per priority): a
                # trajectory document of hundreds of kB, fragmented on the same link, must
                # not hold back a plan's first window.
                pub_ref=z.declare_publisher(
                    keys.wheels_ref, encoding=zenoh.Encoding(MSGPACK), express=True,
                    priority=zenoh.Priority.REAL_TIME,
                ),
                pub_events=z.declare_publisher(keys.events,
                                               congestion_control=EVENTS_CONGESTION),
                pub_traj=z.declare_publisher(
                    keys.trajectory, encoding=_zenc(self.settings.trajectory_format),
                    priority=zenoh.Priority.DATA_LOW,
                ),
                token=z.liveliness().declare_token(keys.alive(SERVICE)),
            )
            self.robots[name] = entry
            self.log.info("robot %s discovered", name)
        return entry

    def _event(
        self,
        robot: str,
        etype: str,
        body: dict[str, Any] | None = None,
        *,
        encoding: str = JSON,
        sim_t: float | None = None,
    ) -> None:
        msg: dict[str, Any] = {
            "robot": robot, "source": SERVICE, "type": etype, "t": sim_t, "wall": time.time(),
        }
        if body:
            msg.update(body)
        payload = encode(msg, encoding)
        enc = zenoh.Encoding(MSGPACK) if encoding == MSGPACK else zenoh.Encoding.APPLICATION_JSON
        try:
            entry = self.robots.get(robot)
            if entry is not None:
                entry.pub_events.put(payload, encoding=enc)
            else:
                self.session.put(Keys(robot, self.settings.prefix).events, payload, encoding=enc,
                                 congestion_control=EVENTS_CONGESTION)
        except Exception:
            self.log.error("cannot publish %s event for %s:\n%s", etype, robot,
                           traceback.format_exc())

    def _sim_now(self, entry: RobotEntry, wall: float | None = None) -> float | None:
        if entry.state is None:
            return None
        return entry.state.sim_now(time.time() if wall is None else wall)

    def _bridge(self, entry: RobotEntry, prev: ActivePlan | None, t_switch: float) -> None:
        """Before a plan that replaces ``prev`` from sim time ``t_switch`` is installed:
        stream ``prev``'s samples up to the switch, when its last window ends before it (a
        switch chosen far ahead on a loaded machine, where the lead grows, would otherwise
        leave the robot without references in between: state ``ref_gaps``)."""
        if prev is None or prev.hold_sent:
            return  # nothing streamed, or it ended with a hold that covers the wait
        s = self.settings
        k_end = prev.last_before(t_switch, s.dt)
        # The last window streamed covers next_k .. next_k + window - 1: the windows after
        # it, up to the switch (one with the default preview, which is longer than MAX_LEAD;
        # more with a short --preview).
        k = prev.next_k + s.window
        while k <= k_end and not prev.hold_sent:
            self._publish_window(entry, prev, k, k_end)
            k += s.window

    def _publish_window(self, entry: RobotEntry, ap: ActivePlan, k0: int,
                        k_end: int | None = None) -> None:
        """Publish the active plan's window from sample ``k0`` (at most up to ``k_end``,
        :meth:`ActivePlan.window`)."""
        win = ap.window(k0, self.settings, k_end)
        entry.seq += 1
        msg = build_reference(robot=entry.name, plan_id=ap.plan_id, epoch=self.epoch,
                              seq=entry.seq, t0=win.t0, dt=self.settings.dt, qd=win.qd,
                              qdd=win.qdd, tau_ff=win.tau, hold=win.hold, pose=win.pose)
        entry.pub_ref.put(encode(msg, MSGPACK))
        ap.sent(win)

    def _transited(self, age: float) -> None:
        self._leads.transited(age, time.monotonic())

    def _late_seen(self, late: float) -> None:
        allowance = self._leads.late_seen(late, time.monotonic())
        self.log.info("a plan started %.1f ms late: lead allowance %.1f ms", late * 1e3,
                      allowance * 1e3)

    def _lead(self, planning: bool = True, urgent: bool = False) -> float:
        return self._leads.lead(time.monotonic(), planning, urgent)

    def _superseded(self, robot: str, plan_id: str) -> bool:
        """Whether another plan was streamed to ``robot`` after ``plan_id``."""
        with self.lock:
            entry = self.robots.get(robot)
            return entry is not None and entry.installed not in (None, plan_id)

    def _new_plan_id(self, entry: RobotEntry) -> str:
        # The epoch makes ids unique across planner restarts: a restarted planner's plans
        # never merge with the old ones (monitor records, the simulator's state plan_id).
        entry.counter += 1
        return f"{entry.name}-{self.epoch}-{entry.counter:06d}"

    def _summary(self, entry: RobotEntry, plan_id: str, traj: Any, t0: float,
                 goal: Goal | None, doc: DocResult | None = None) -> dict[str, Any]:
        rbar_p: float | None = None
        if doc is not None:  # built by the document worker (metrics None: skipped)
            if doc.metrics is not None and doc.metrics.get("rbar_p") is not None:
                rbar_p = float(doc.metrics["rbar_p"])
        else:
            try:
                rbar_p = float(traj.metrics(DOC_METRICS_RATE).rbar_p)
            except Exception:
                self.log.error("metrics() failed for %s:\n%s", plan_id, current_error())
        summary: dict[str, Any] = {
            "plan_id": plan_id,
            "robot": entry.name,
            "mode": traj.mode,
            # The timing law the plan got: optimal mode falls back to the paper's where its
            # retiming finds no feasible profile, and says why (planner/timing_laws.py).
            "mode_used": traj.info.get("mode_used", traj.mode),
            "fallback": traj.info.get("fallback"),
            "t0": t0,
            "duration": float(traj.duration),
            "rbar_p": rbar_p,
            "planning_time_ms": float(traj.planning_time) * 1e3,
            "segments": len(traj.segments),
            "goal": [float(v) for v in traj.end_pose],
        }
        if goal is not None and goal.id is not None:
            summary["id"] = goal.id
        return summary

    # ------------------------------------------------------------------ planning
    def _plan_goal(self, robot: str | None, goal: Goal, wall_received: float) -> Outcome:
        """Plan (and when ``goal.execute``, install and start streaming) one goal.

        The planning runs under ``_plan_lock`` (one plan at a time: the core and its corner
        cache), not under ``lock``: a plan of tens of ms must not hold back the streaming of
        every other robot's windows (docs/WIRE.md ``ref_gaps``).  The result is installed
        under ``lock`` if the robot's plan is still the one it started from; otherwise (the
        plan ended meanwhile) it is planned again from the new situation."""
        self._ensure_state(robot)
        with self._plan_lock:
            for _attempt in range(3):
                out = self._plan_once(robot, goal, wall_received)
                if out is not None:
                    return out
        raise RequestError("internal_error", "the robot's plan kept changing while planning",
                           None)

    def _ensure_state(self, robot: str | None) -> None:
        """Drain the state ring now when the robot has no state yet (its first states may
        still wait for the next drain), and when its endpoint is alive but its first state
        has not come (a goal right after the robot started), wait for it up to
        FIRST_STATE_WAIT; not under ``lock`` (the drain takes it)."""
        deadline = time.monotonic() + FIRST_STATE_WAIT
        while True:
            with self.lock:
                entry = self.robots.get(robot) if robot is not None else None
                if entry is not None and entry.state is not None:
                    return
                alive = robot is not None and any(
                    Keys(robot, self.settings.prefix).alive(e) in self._endpoints
                    for e in ENDPOINTS)
            self._drain_states()
            if not alive or time.monotonic() >= deadline:
                return
            time.sleep(STATE_POLL)

    def _robot_state(self, robot: str | None) -> tuple[RobotEntry, MeasuredState]:
        entry = self.robots.get(robot) if robot is not None else None
        if entry is None or entry.state is None:
            raise RequestError(
                "unknown_robot",
                f"robot {robot!r} is unknown to this planner (no state received)"
                if robot is not None else "a plan needs a concrete robot id in the key",
                "robot",
            )
        return entry, entry.state

    def _plan_once(self, robot: str | None, goal: Goal, wall_received: float
                   ) -> Outcome | None:
        """One try of :meth:`_plan_goal`; None when the robot's plan changed meanwhile."""
        with self.lock:
            entry, state = self._robot_state(robot)
            current = entry.plan
            now = state.sim_now(time.time())
        planned = plan_goal(self.core, goal, state, current, now, self.settings, self._leads,
                            self.log, self.maps.get(robot))
        return self._install(robot, goal, planned, current, wall_received)

    def _install(self, robot: str | None, goal: Goal, planned: Planned,
                 started_from: ActivePlan | None, wall_received: float) -> Outcome | None:
        """Install an executed plan (the plan it replaces streamed up to its start) and
        publish its first window; None when the robot's plan is no longer ``started_from``."""
        s = self.settings
        traj, t0 = planned.traj, planned.t0
        with self.lock:
            entry, state = self._robot_state(robot)
            if goal.execute and entry.plan is not started_from:
                return None  # the plan ended (or was cancelled) while planning: again
            if math.isnan(t0):
                t0 = state.sim_now(time.time()) + self._lead(planning=False) * state.time_scale
            plan_id = self._new_plan_id(entry)
            timing: dict[str, float | None] = {
                "wall_received": wall_received, "wall_accepted": time.time(),
                "wall_first_ref": None,
            }
            if not goal.execute:
                return Outcome(summary={}, traj=traj, timing=timing,
                               plan=ActivePlan(plan_id, traj, t0, 0, "goal", {}))
            ap = ActivePlan(plan_id, traj, t0, last_index(traj.duration, s.dt), "goal", {})
            self._bridge(entry, entry.plan, t0)
            entry.plan = ap
            entry.installed = plan_id
            self._publish_window(entry, ap, 0)
            timing["wall_first_ref"] = time.time()
        return Outcome(summary={}, plan=ap, traj=traj, replaces=planned.replaces, timing=timing)

    def _finish(self, robot: str, goal: Goal, out: Outcome, encoding: str,
                doc: DocResult | None = None) -> dict[str, Any]:
        """After the first reference: summary, trajectory message, events."""
        with self.lock:
            entry = self.robots.get(robot)
        assert out.plan is not None
        if entry is None:
            raise RequestError("unknown_robot", f"robot {robot!r} disappeared", "robot")
        summary = self._summary(entry, out.plan.plan_id, out.traj, out.plan.t0, goal, doc)
        out.plan.summary = summary
        if not goal.execute:
            summary["execute"] = False
            return summary
        body = dict(summary)
        if out.replaces:
            body["replaces"] = out.replaces
        self._event(robot, "plan_accepted", body, encoding=encoding, sim_t=self._sim_now(entry))
        self._event(
            robot, "first_reference",
            {"plan_id": out.plan.plan_id, "wall_first_ref": out.timing["wall_first_ref"],
             "wall_received": out.timing["wall_received"],
             "wall_accepted": out.timing["wall_accepted"]},
            encoding=encoding, sim_t=self._sim_now(entry),
        )
        return summary

    def _publish_trajectory(self, robot: str, plan_id: str, traj: Any, t0: float,
                            timing: dict[str, float | None], doc: DocResult | None = None
                            ) -> None:
        """The whole accepted plan on ``trajectory`` (the core's document + our fields);
        ``doc`` is the document worker's result (nothing is sent when it skipped the plan)."""
        if doc is not None and doc.payload is None:
            return
        with self.lock:
            entry = self.robots.get(robot)
        payload = (doc.payload if doc is not None
                   else build_document(traj, plan_id, t0, timing,
                                       self.settings.trajectory_format).payload)
        assert payload is not None
        if entry is not None:
            entry.pub_traj.put(payload)
        else:
            self.session.put(Keys(robot, self.settings.prefix).trajectory, payload,
                             encoding=_zenc(self.settings.trajectory_format))

    def handle_goal(self, robot: str | None, payload: bytes, wall_received: float
                    ) -> tuple[Goal, Outcome, str]:
        """Decode and plan; an executed plan is installed and its first window published
        before this returns.  Returns ``(goal, outcome, encoding)``; the summary, the
        trajectory message and the events are :meth:`_finish`'s job.  Raises RequestError
        (whose ``encoding`` is the request's, JSON when it could not be decoded)."""
        encoding = JSON
        try:
            value, encoding = decode_payload(payload)
            goal = goal_from_value(value)
        except GoalError as exc:
            raise RequestError(exc.code, exc.message, exc.field, encoding=encoding) from exc
        try:
            return goal, self._plan_goal(robot, goal, wall_received), encoding
        except RequestError as exc:
            exc.encoding = encoding
            raise

    def _later(self, job: Any, *args: Any) -> None:
        """Run ``job(*args)`` in the follow-up thread, FOLLOWUP_DELAY from now: the work
        after a first reference (metrics, trajectory document, events, the reply of a get)
        then does not compete for the CPU and the GIL with that reference's way out."""
        self._followups.put((time.monotonic() + FOLLOWUP_DELAY, job, args))

    def _followup_loop(self) -> None:
        while True:
            item = self._followups.get()
            if item is None:
                return
            not_before, job, args = item
            delay = not_before - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            try:
                job(*args)
            except Exception:
                self.log.error("follow-up failed:\n%s", traceback.format_exc())
            del item, job, args  # a Query is finalised when its last reference goes

    def _finish_put(self, robot: str, goal: Goal, out: Outcome, encoding: str,
                    doc: DocResult | None = None) -> None:
        if (doc is None and goal.execute and out.plan is not None and self._docs is not None
                and self._docs.add(robot, out.plan.plan_id, out.traj, out.plan.t0, out.timing,
                                   lambda d: (robot, goal, out, encoding, d), self._finish_put)):
            return  # back here with the document worker's result
        try:
            self._finish(robot, goal, out, encoding, doc)
            if goal.execute and out.plan is not None:
                self._publish_trajectory(robot, out.plan.plan_id, out.traj, out.plan.t0,
                                         out.timing, doc)
        except RequestError as exc:
            self._event(robot, exc.event_type, exc.body(), encoding=encoding)
        except Exception:
            self.log.error("goal follow-up failed:\n%s", traceback.format_exc())
            self._event(robot, "error", error_body(
                "internal_error", f"internal error: {current_error()}", None), encoding=encoding)
        finally:
            if out.plan is not None:
                out.plan.announced = True

    def _finish_query(self, query: zenoh.Query, robot: str, goal: Goal, out: Outcome,
                      encoding: str) -> None:
        try:
            summary = self._finish(robot, goal, out, encoding)
            key = Keys(robot, self.settings.prefix).plan
            query.reply(key, encode(summary, encoding), encoding=_zenc(encoding))
            query.drop()  # the reply is final: the querier need not wait for the document
            if goal.execute and out.plan is not None:
                self._publish_trajectory(robot, out.plan.plan_id, out.traj, out.plan.t0,
                                         out.timing)
        except RequestError as exc:
            self._reply_err(query, exc.body(), encoding)
        except Exception:
            self.log.error("plan query follow-up failed:\n%s", traceback.format_exc())
            self._reply_err(
                query, error_body("internal_error", f"internal error: {current_error()}"), encoding
            )
        finally:
            if out.plan is not None:
                out.plan.announced = True
            with contextlib.suppress(Exception):
                query.drop()

    # ------------------------------------------------------------------ callbacks
    def _state_loop(self) -> None:
        while not self._stop.wait(STATE_DRAIN_PERIOD):
            try:
                self._drain_states()
            except Exception:
                self.log.error("state intake failed:\n%s", traceback.format_exc())

    def _drain_states(self) -> None:
        """Take every state received since the last drain and decode the newest one of each
        robot: the sim clock is extrapolated and plans start from the plan's own state, so
        the newest state is all the planner needs (and, in a fleet, decoding every one
        would cost a large share of this process's CPU).  Also called before planning."""
        with self._state_lock:
            sub = self._state_sub
            if sub is None:
                return
            newest: dict[str, bytes] = {}
            sample = sub.try_recv()
            while sample is not None:
                if sample.kind == zenoh.SampleKind.PUT:
                    newest[str(sample.key_expr)] = sample.payload.to_bytes()
                sample = sub.try_recv()
            wall = time.time()
            oldest = 0.0
            for key, payload in newest.items():
                age = self._take_state(key, payload, wall)
                if age is not None:
                    oldest = max(oldest, age)
            if newest:
                self._transited(oldest)

    def _take_state(self, key: str, payload: bytes, wall_now: float) -> float | None:
        """Install one robot's newest state; returns its age (wall s since the simulator
        published it), None when it was ignored."""
        try:
            robot = self._robot_from_key(key)
            if robot is None or robot.startswith("_"):
                return None
            msg, _ = decode(payload)
            state = measured_state(msg)
            if state is None:
                return None
            with self.lock:
                entry = self._entry(robot)
                before = entry.state.late_refs if entry.state is not None else None
                entry.state = state
            if before is not None and state.late_refs is not None and state.late_refs > before:
                # (sim seconds late; the lead is wall time)
                self._late_seen(state.late_last / state.time_scale if state.time_scale > 0
                                else state.late_last)
            return wall_now - state.wall
        except (DecodeError, KeyError, TypeError, ValueError, IndexError, OverflowError):
            self.log.debug("ignored malformed state on %s", key, exc_info=True)
        except Exception:
            self.log.error("state intake failed on %s:\n%s", key, traceback.format_exc())
        return None

    def _on_waypoints(self, sample: zenoh.Sample) -> None:
        wall_received = time.time()
        robot = self._robot_from_key(str(sample.key_expr))
        try:
            goal, out, encoding = self.handle_goal(robot, sample.payload.to_bytes(),
                                                   wall_received)
            if goal.execute:
                self._later(self._finish_put, str(robot), goal, out, encoding)
            else:
                self._finish_put(str(robot), goal, out, encoding)
        except RequestError as exc:
            self.log.info("goal for %s refused: %s: %s", robot, exc.code, exc.message)
            if robot is not None:
                self._event(robot, exc.event_type, exc.body(),
                            encoding=exc.encoding)
        except Exception:
            self.log.error("waypoints callback failed:\n%s", traceback.format_exc())
            if robot is not None:
                self._event(robot, "error", error_body(
                    "internal_error", f"internal error: {current_error()}", None))

    def _on_plan_query(self, query: zenoh.Query) -> None:
        wall_received = time.time()
        robot = self._robot_from_key(str(query.key_expr))
        payload = query.payload.to_bytes() if query.payload is not None else b""
        encoding = JSON
        try:
            goal, out, encoding = self.handle_goal(robot, payload, wall_received)
            if goal.execute:
                self._later(self._finish_query, query, str(robot), goal, out, encoding)
            else:
                self._finish_query(query, str(robot), goal, out, encoding)
        except RequestError as exc:
            encoding = exc.encoding
            self.log.info("plan query for %s refused: %s: %s", robot, exc.code, exc.message)
            self._reply_err(query, exc.body(), encoding)
            if robot is not None and exc.event_type == "plan_rejected":
                self._event(robot, "plan_rejected", exc.body(), encoding=encoding)
        except Exception:
            self.log.error("plan query failed:\n%s", traceback.format_exc())
            self._reply_err(
                query, error_body("internal_error", f"internal error: {current_error()}"), encoding
            )

    def _reply_err(self, query: zenoh.Query, body: dict[str, Any], encoding: str) -> None:
        try:
            query.reply_err(encode(body, encoding), encoding=_zenc(encoding))
        except Exception:
            self.log.error("reply_err failed:\n%s", traceback.format_exc())

    def _on_stop(self, sample: zenoh.Sample) -> None:
        wall_received = time.time()
        robot = self._robot_from_key(str(sample.key_expr))
        encoding = JSON
        problem: RequestError | None = None
        try:
            raw = sample.payload.to_bytes()
            try:
                encoding = check_stop_payload(raw)
            except WireError as exc:
                # Reported, but a stop is never refused on its form.
                problem = RequestError(exc.code, exc.message, exc.field, encoding=exc.encoding)
                encoding = exc.encoding
            self.handle_stop(robot, wall_received, encoding)
        except RequestError as exc:  # unknown robot: that one error says it all
            problem = None
            if robot is not None:
                self._event(robot, exc.event_type, exc.body(), encoding=encoding)
        except Exception:
            problem = None
            self.log.error("stop callback failed:\n%s", traceback.format_exc())
            if robot is not None:
                self._event(robot, "error", error_body(
                    "internal_error", f"internal error: {current_error()}", None),
                    encoding=encoding)
        if problem is not None and robot is not None:
            body = problem.body()
            body["stop"] = "applied"
            self._event(robot, "error", body, encoding=encoding)

    def _on_map(self, sample: zenoh.Sample) -> None:
        """A robot's new map (or, for a delete, no map); a bad one is refused with a
        ``map_rejected`` event and the last good one is kept."""
        robot = self._robot_from_key(str(sample.key_expr))
        if robot is None:
            return
        try:
            if sample.kind == zenoh.SampleKind.DELETE:
                had = self.maps.clear(robot)
                self._event(robot, "map_cleared", {"had_map": had})
                return
            body, encoding = self.maps.put(robot, sample.payload.to_bytes())
            self.log.info("map for %s: %s", robot, body["map"])
            self._event(robot, "map_accepted", body, encoding=encoding)
        except RequestError as exc:
            self.log.info("map for %s refused: %s: %s", robot, exc.code, exc.message)
            self._event(robot, exc.event_type, exc.body(), encoding=exc.encoding)
        except Exception:
            self.log.error("map callback failed:\n%s", traceback.format_exc())
            self._event(robot, "map_rejected", error_body(
                "internal_error", f"internal error: {current_error()}", None))

    def handle_stop(self, robot: str | None, wall_received: float, encoding: str = JSON) -> None:
        s = self.settings
        self._ensure_state(robot)
        # After any plan in progress (it is installed first, then stopped: the stop came last).
        with self._plan_lock, self.lock:
            entry = self.robots.get(robot) if robot is not None else None
            if entry is None or entry.state is None:
                raise RequestError("unknown_robot",
                                   f"robot {robot!r} is unknown to this planner", "robot")
            now = entry.state.sim_now(time.time())
            current = entry.plan
            if current is None:
                body = {"plan_id": None, "reason": "idle"}
                halt = None
            else:
                lead = self._lead(planning=False, urgent=True) * entry.state.time_scale
                k_sw = max(0, math.ceil((now + lead - current.t0) / s.dt - 1e-9))
                t_rel = k_sw * s.dt
                if t_rel >= current.traj.duration:
                    body = {"plan_id": current.plan_id, "reason": "already_ending"}
                    halt = None
                else:
                    try:
                        halt = self.core.stop(current.traj, t_rel)
                    except PlannerError as exc:
                        raise RequestError(exc.code, str(exc), exc.field, "error") from exc
                    plan_id = self._new_plan_id(entry)
                    ap = ActivePlan(plan_id, halt, current.t0 + t_rel,
                                    last_index(halt.duration, s.dt), "stop", {}, announced=True)
                    self._bridge(entry, current, ap.t0)
                    entry.plan = ap
                    entry.installed = plan_id
                    self._publish_window(entry, ap, 0)
                    timing = {"wall_received": wall_received, "wall_accepted": time.time(),
                              "wall_first_ref": time.time()}
                    body = {"plan_id": plan_id, "replaces": current.plan_id,
                            "reason": "requested", "t0": ap.t0,
                            "duration": float(halt.duration), "t_end": ap.t0 + halt.duration}
        self._event(str(robot), "stopped", body, encoding=encoding, sim_t=now)
        if halt is not None:
            args = (str(robot), body["plan_id"], halt, body["t0"], timing)
            if self._docs is None or not self._docs.add(
                    *args, lambda d: (*args, d), self._publish_trajectory):
                self._later(self._publish_trajectory, *args)

    def _on_endpoint_alive(self, sample: zenoh.Sample) -> None:
        """A robot's endpoint (its simulator or its bridge) came or went."""
        try:
            key = str(sample.key_expr)
            robot = self._robot_from_key(key)
            if robot is None:
                return
            endpoint = key.rsplit("/", 1)[-1]
            if sample.kind != zenoh.SampleKind.DELETE:
                with self.lock:
                    self._endpoints.add(key)
                self.log.info("%s of %s is alive", endpoint, robot)
                return
            with self.lock:
                self._endpoints.discard(key)
            # States that came before the token went are in the ring: take them now, so
            # that a later drain cannot bring the gone simulator's last state back.
            self._drain_states()
            with self.lock:
                entry = self.robots.get(robot)
                if entry is None:
                    return
                cancelled = entry.plan
                sim_t = self._sim_now(entry)
                entry.plan = None
                entry.state = None  # stale now: goals are refused until a new state arrives
            self.log.info("%s of %s gone%s", endpoint, robot,
                          f", plan {cancelled.plan_id} cancelled" if cancelled else "")
            if cancelled is not None:
                self._event(robot, "plan_cancelled",
                            {"plan_id": cancelled.plan_id, "reason": f"{endpoint}_gone"},
                            sim_t=sim_t)
        except Exception:
            self.log.error("liveliness callback failed:\n%s", traceback.format_exc())

    # ------------------------------------------------------------------ streaming
    def _stream_loop(self) -> None:
        period = 1.0 / self.settings.publish_rate
        next_tick = time.monotonic()
        while not self._stop.is_set():
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay < -period:  # fell behind (suspended?): do not burst
                next_tick = time.monotonic()
                delay = 0.0
            if self._stop.wait(max(0.0, delay)):
                break
            with self.lock:
                names = list(self.robots)
            for name in names:
                try:
                    self.tick_robot(name)
                except Exception:
                    self.log.error("streaming for %s failed:\n%s", name, traceback.format_exc())

    def tick_robot(self, name: str) -> None:
        s = self.settings
        events: list[tuple[str, dict[str, Any], float]] = []
        with self.lock:
            entry = self.robots.get(name)
            if entry is None or entry.plan is None or entry.state is None:
                return
            ap = entry.plan
            now = entry.state.sim_now(time.time())
            t_rel = now - ap.t0
            if not ap.hold_sent:
                self._publish_window(entry, ap, ap.stream_start(t_rel, s.dt))
            if t_rel >= 0.0 and ap.announced:
                seg = ap.segment_at(min(t_rel, ap.traj.duration))
                if seg != ap.last_segment and t_rel < ap.traj.duration:
                    ap.last_segment = seg
                    events.append(("segment_started", {"plan_id": ap.plan_id, "segment": seg},
                                   now))
            if t_rel >= ap.traj.duration and ap.hold_sent and ap.announced:
                entry.plan = None
                if ap.kind == "goal":
                    events.append(("goal_reached", {
                        "plan_id": ap.plan_id, "goal": [float(v) for v in ap.traj.end_pose],
                        "t_end": ap.t0 + ap.traj.duration,
                        "pose": list(entry.state.pose)}, now))
        for etype, body, t in events:
            self._event(name, etype, body, sim_t=t)

    # ------------------------------------------------------------------ main loop
    def run(self, stop: threading.Event) -> None:
        while not stop.wait(0.5):
            if self._thread is not None and not self._thread.is_alive():
                self.log.error("streaming thread died; restarting it")
                self._thread = threading.Thread(target=self._stream_loop, name="twr-stream",
                                                daemon=True)
                self._thread.start()


def _zenc(encoding: str) -> zenoh.Encoding:
    return zenoh.Encoding(MSGPACK) if encoding == MSGPACK else zenoh.Encoding.APPLICATION_JSON


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    log = logging.getLogger("twr.planner")
    with Daemon(log, args.log_level) as daemon:
        try:
            robot = planner.load_robot(args.robot_file)
        except PlannerError as exc:
            log.error("bad robot file: %s", exc)
            return 2
        settings = Settings.from_args(args)
        conf = config_from_args(args, retry_connect=True)
        # Forked before any thread exists (the session's, and the one that opens it).
        pool = make_doc_pool(settings.doc_workers) if settings.doc_workers > 0 else None
        daemon.freeze()  # numpy, zenoh, the planner: most of the heap
        try:
            with (daemon.open_session(conf) as session,
                  PlannerService(session, robot, settings, log, pool) as service):
                daemon.freeze()  # and the service's own: its Planner, the compiled kernels
                service.run(daemon.stop)
        finally:
            if pool is not None:
                # wait=True: after a shutdown without waiting, the interpreter's exit
                # wakes the pool's closed pipe (an OSError traceback at every stop).
                pool.shutdown(wait=True, cancel_futures=True)
    log.info("planner stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
