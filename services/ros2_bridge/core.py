"""One robot of the bridge, without Zenoh: what comes in, what the robot is told, what the
planner hears (docs/ROS2.md).  The service feeds it and publishes what it returns.

Time base: the robot's clock.  An odometry sample's stamp is the robot's time ``t`` (epoch
seconds on a real robot); the robot's time now is extrapolated from the newest good sample,
``t + (wall_now - wall)``, as the planner extrapolates the ``state`` messages built from the
same samples (docs/WIRE.md), so that both read the references at the same times.

Each tick (``cmd_rate``) the command is, in order:

* **watchdog** (zero twist, sent at every tick while it lasts, one ``watchdog`` event per
  episode): the odometry is stale (none for ``odom_timeout``: missing, or refused as
  inconsistent), or the plan's references ran out (no sample covers the robot's time) for
  longer than ``ref_timeout``; a reference gap ends when the robot is at rest;
* **tracking**: a reference covers the robot's time: the feed-forward (v_r, omega_r) of the
  reference wheel speeds with the pose-tracking correction (:mod:`.tracking`) towards the
  planned pose, from the odometry pose advanced to the robot's time with the measured twist,
  then within the robot's limits and on its firmware's grid (:mod:`.limits`); during a
  gap shorter than ``ref_timeout`` the last command again;
* **holding** (the plan ended: its last message had ``hold``) and **idle**: zero twist, sent
  for ``zero_hold`` after the robot was last driven (and after start, stop, cancel and the
  end of a plan), then nothing, so that other nodes (teleoperation) may drive the robot.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

from twr.planner.occupancy import OccupancyGrid
from twr.planner.robot import RobotParams
from twr.services.ros2.messages import JointState, LaserScan, MessageError, Odometry
from twr.services.wire import WireError, decode
from twr.services.wire.maps import map_message
from twr.services.wire.references import BadReferenceError, Segment, Timeline, parse_reference
from twr.services.wire.scans import scan_message

from .limits import CommandLimits
from .odometry import OdomSample, OdomTracker
from .poses import PoseHistory
from .reports import Reporter
from .settings import Settings
from .tracking import advance, track

SOURCE = "bridge"
AT_REST_V = 0.005  # [m/s] the robot is at rest below this speed ...
AT_REST_OMEGA = 0.02  # [rad/s] ... and this rotation speed (a reference gap then ends)
REFUSED_KEEP = 64  # plan ids kept of the plans dropped at an odometry rebase
RETIRED_KEEP = 64  # planner epochs kept as retired
POSE_KEEP = 2.0  # [s] of odometry kept to place scans (a scan is a fraction of that late)
_MAP_IDS = itertools.count(1)


@dataclass(frozen=True)
class Command:
    """One tick's command: ``publish`` says whether it goes out."""

    v: float
    omega: float
    publish: bool
    status: str  # tracking, holding, idle, watchdog
    plan_id: str | None
    t: float | None  # the robot's time it is for (None before any odometry)


class RobotCore:
    """One robot: call the ``on_*`` methods with what comes in and :meth:`tick` at the
    command rate; take the events to publish from :meth:`take_events`.  Not thread-safe:
    the service serialises the calls."""

    def __init__(self, robot_id: str, robot: RobotParams, settings: Settings, wall: float
                 ) -> None:
        self.id = robot_id
        self.settings = settings
        self.frame = settings.frame_of(robot_id)
        self.R, self.L = robot.wheel_radius, robot.half_track
        self.limits = CommandLimits.from_robot(robot)
        top = robot.wheel_radius * max(robot.wheel_speed_max)
        self.odometry = OdomTracker(settings.odom, top, top / robot.half_track)
        # Scans are placed at the odometry's pose at their stamp; ahead of the newest sample
        # no further than the odometry is trusted at all.
        self.poses = PoseHistory(POSE_KEEP, settings.odom_timeout)
        self.scan_seq = 0
        self.reporter = Reporter(settings.error_rate)
        self.timeline = Timeline()
        self.status = "idle"
        self.plan_id: str | None = None
        self.seq = 0
        self.tau: tuple[float, ...] | None = None  # wheel efforts from joint_states ...
        self.tau_t = -math.inf  # ... and their stamp
        self.endpoint_reset = False  # set at an odometry rebase; the service acts on it
        self._events: list[dict[str, Any]] = []
        self._last_cmd = (0.0, 0.0)
        self._zero_until = wall + settings.zero_hold  # a crashed bridge's last command holds
        self._tracking = False  # a plan was being tracked: uncovered time is a gap
        self._gap_since: float | None = None  # robot time the current gap began
        self._unsafe: str | None = None  # code of the current watchdog episode
        self._refused: list[str] = []  # plans dropped at an odometry rebase
        self._epoch: Any = None  # the planner instance whose references are followed
        self._last_seq: int | None = None
        self._retired: list[Any] = []  # planner epochs superseded by a newer one
        self._plan_in: str | None = None  # plan id of the last reference message
        self._ticks = 0
        self._no_pose = False  # references without poses were reported
        # Deadline misses, as the simulator counts them (docs/WIRE.md ``state``).
        self.late_refs = 0
        self.late_max = 0.0
        self.late_last = 0.0
        self.ref_gaps = 0

    # ------------------------------------------------------------------ helpers
    def robot_now(self, wall: float) -> float | None:
        last = self.odometry.last
        return None if last is None else last.t + (wall - last.wall)

    def emit(self, body: dict[str, Any], wall: float) -> None:
        self._events.append({"robot": self.id, "source": SOURCE, "t": self.robot_now(wall),
                             "wall": wall, **body})

    def take_events(self) -> list[dict[str, Any]]:
        out, self._events = self._events, []
        return out

    def bad_input(self, topic: str, exc: MessageError | WireError, wall: float) -> bool:
        """Count and (rate-limited) report a refused sample; whether an event went out."""
        code = getattr(exc, "code", None) or "bad_message"
        message = getattr(exc, "message", None) or str(exc)
        body = self.reporter.report(topic, code, message, getattr(exc, "field", None), wall)
        if body is not None:
            self.emit(body, wall)
        return body is not None

    def flush_reports(self, wall: float) -> None:
        for body in self.reporter.flush(wall):
            self.emit(body, wall)

    def wheel_speeds(self, v: float, omega: float) -> tuple[float, float]:
        """qd = J^-1 [v, omega] (right, left)."""
        return (v + self.L * omega) / self.R, (v - self.L * omega) / self.R

    def twist(self, qd: tuple[float, float]) -> tuple[float, float]:
        """[v, omega] = J qd."""
        return 0.5 * self.R * (qd[0] + qd[1]), 0.5 * self.R * (qd[0] - qd[1]) / self.L

    # ------------------------------------------------------------------ odometry
    def on_odometry(self, odom: Odometry, wall: float, topic: str) -> dict[str, Any] | None:
        """Take one decoded odometry sample; the ``state`` message when it is good."""
        if odom.frame not in ("", self.frame):
            self.bad_input(topic, MessageError(
                f"odometry in frame {odom.frame!r}: the planner's frame is {self.frame!r} "
                "(--frame)", "header.frame_id", "unknown_frame"), wall)
            return None
        sample = OdomSample(odom.t, wall, odom.x, odom.y, odom.yaw, odom.v, odom.omega,
                            odom.child_frame)
        verdict = self.odometry.take(sample)
        if not verdict.accepted:
            assert verdict.error is not None
            self.bad_input(topic, verdict.error, wall)
            return None
        if verdict.rebased:
            self._rebased(verdict.error, wall)
            self.poses.clear()
        self.poses.add(sample)
        return self.state_message(sample)

    def _rebased(self, cause: MessageError | None, wall: float) -> None:
        """The odometry is somewhere else now (reset, or the robot's clock jumped): the plan
        being followed is in the old frame or time base.  Its references are dropped (and
        refused if more come), and the service withdraws and renews the bridge's liveliness
        token, which makes the planner cancel the plan and wait for new states."""
        dropped = {seg.plan_id for seg in self.timeline.segments if seg.plan_id is not None}
        if self._plan_in is not None:
            dropped.add(self._plan_in)
        self._refused = (self._refused + sorted(dropped))[-REFUSED_KEEP:]
        self._stop_following(wall)
        self.endpoint_reset = True
        self.emit({"type": "odometry_rebased", "plans_dropped": sorted(dropped),
                    "reason": cause.message if cause is not None else None,
                    "code": cause.code if cause is not None else None}, wall)

    def _stop_following(self, wall: float) -> None:
        self.timeline.clear()
        self._tracking = False
        self._gap_since = None
        self._zero_until = wall + self.settings.zero_hold

    def on_joint_state(self, js: JointState, wall: float, topic: str) -> None:
        try:
            efforts = js.efforts(self.settings.wheel_joints)
        except MessageError as exc:
            self.bad_input(topic, exc, wall)
            return
        if efforts is not None:
            self.tau, self.tau_t = efforts, js.t

    def state_message(self, s: OdomSample) -> dict[str, Any]:
        """The ``state`` message of docs/WIRE.md for a good odometry sample."""
        qd = self.wheel_speeds(s.v, s.omega)
        ref = self.timeline.sample(s.t)
        tau = (list(self.tau) if self.tau is not None
               and abs(self.tau_t - s.t) <= self.settings.odom_timeout else None)
        self.seq += 1
        return {
            "robot": self.id, "t": s.t, "seq": self.seq, "pose": [s.x, s.y, s.yaw],
            "v": s.v, "omega": s.omega, "qd": [qd[0], qd[1]], "tau": tau,
            "qd_ref": [ref[0][0], ref[0][1]] if ref is not None else [0.0, 0.0],
            "plan_id": self.plan_id, "status": self.status, "wall": s.wall,
            "time_scale": 1.0, "lag": 0.0, "late_refs": self.late_refs,
            "late_max": self.late_max, "late_last": self.late_last, "ref_gaps": self.ref_gaps,
        }

    # ------------------------------------------------------------------ the world
    def on_scan(self, scan: LaserScan, wall: float, topic: str) -> dict[str, Any] | None:
        """A checked LaserScan -> the ``twr/<robot>/scan`` message, at the odometry's pose at
        the scan's stamp (None when that pose is not known: refused and reported)."""
        try:
            pose = self.poses.pose_at(scan.t)
        except MessageError as exc:
            self.bad_input(topic, exc, wall)
            return None
        msg = scan_message(self.id, scan.t, self.scan_seq, pose, scan.geometry, scan.ranges,
                           scan.frame)
        self.scan_seq += 1
        return msg

    def on_map(self, grid: OccupancyGrid, wall: float, topic: str) -> dict[str, Any] | None:
        """A checked OccupancyGrid -> the planner's ``twr/<robot>/map`` message (packed); a
        map in another frame than the planner's is refused (the bridge has no TF)."""
        if grid.frame_id not in ("", self.frame):
            self.bad_input(topic, MessageError(
                f"header.frame_id is {grid.frame_id!r}: the planner's frame is "
                f"{self.frame!r} (--frame; the bridge does not transform)", "header.frame_id",
                "unknown_frame"), wall)
            return None
        out = map_message(grid, ident=f"ros2-map-{next(_MAP_IDS)}")
        out["frame_id"] = self.frame
        return out

    # ------------------------------------------------------------------ references
    def on_reference(self, payload: bytes, wall: float) -> None:
        """Take one wheels/ref payload (as the simulator does: a newer planner instance
        retires the older one's references, repeated sequence numbers are dropped)."""
        topic = "wheels/ref"
        try:
            msg, _ = decode(payload)
            if isinstance(msg, dict) and msg.get("robot") not in (None, self.id):
                raise BadReferenceError(f"message for robot {msg.get('robot')!r} on "
                                        f"{self.id}'s key", "robot")
            seg = parse_reference(msg)
        except (ValueError, TypeError, OverflowError) as exc:  # DecodeError, BadReference...
            self.bad_input(topic, BadReferenceError(getattr(exc, "message", None) or str(exc),
                                                    getattr(exc, "field", None) or "payload"),
                           wall)
            return
        epoch, seq = msg.get("epoch"), msg.get("seq")
        if epoch is not None:
            if epoch in self._retired:
                return
            if self._epoch is not None and epoch != self._epoch:
                self._retired = (self._retired + [self._epoch])[-RETIRED_KEEP:]
                self._last_seq = None
            self._epoch = epoch
        if isinstance(seq, int) and not isinstance(seq, bool):
            if self._last_seq is not None and seq <= self._last_seq:
                return  # a duplicate must not cut the timeline
            self._last_seq = seq
        if seg.plan_id is not None and seg.plan_id in self._refused:
            return
        self.add_segment(seg, wall)

    def add_segment(self, seg: Segment, wall: float) -> None:
        now = self.robot_now(wall)
        if seg.plan_id != self._plan_in:
            if now is not None and seg.t0 < now - 1e-9:
                late = now - seg.t0
                self.late_refs += 1
                self.late_max = max(self.late_max, late)
                self.late_last = late
                self.emit({"type": "late_start", "plan_id": seg.plan_id, "t0": seg.t0,
                            "late_s": late}, wall)
            if seg.pose is None and not self._no_pose:
                self._no_pose = True
                self.emit({"type": "error", "topic": "wheels/ref", "plan_id": seg.plan_id,
                            "error": {"code": "no_pose", "field": "pose", "message":
                                      "pose: wheels/ref without planned poses (an older "
                                      "planner?): the robot is driven by the feed-forward "
                                      "alone, without pose tracking"}}, wall)
        self._plan_in = seg.plan_id
        self.timeline.insert(seg)

    # ------------------------------------------------------------------ planner events
    def on_event(self, msg: Any, wall: float) -> None:
        """The planner's events of this robot: a cancelled plan is dropped at once; the end
        of a plan and a stop of an idle robot bring zero twists."""
        if not isinstance(msg, dict) or msg.get("source") == SOURCE:
            return
        etype = msg.get("type")
        if etype == "plan_cancelled":
            self._stop_following(wall)
        elif etype == "goal_reached" or (etype == "stopped" and msg.get("reason") in (
                "idle", "already_ending")):
            self._zero_until = wall + self.settings.zero_hold
        # A requested stop is a plan of its own (a deceleration along the path): it comes on
        # wheels/ref and is followed to its end.

    # ------------------------------------------------------------------ the command
    def tick(self, wall: float) -> Command:
        s = self.settings
        self._ticks += 1
        last = self.odometry.last
        now = self.robot_now(wall)
        status, plan_id = "idle", None
        drive: tuple[float, float] | None = None
        unsafe: str | None = None
        reason = ""
        if last is not None and now is not None:
            if self._ticks % 64 == 0:
                self.timeline.prune(now - 1.0)
            ref = self.timeline.sample(now)
            held = None if ref is not None else self.timeline.held(now)
            if ref is not None:
                qd, _, seg = ref
                status, plan_id = "tracking", seg.plan_id
                self._tracking, self._gap_since = True, None
                drive = self._track(now, qd, seg, last)
            elif held is not None:
                status, plan_id = "holding", held.plan_id
                self._tracking, self._gap_since = False, None
            elif self._tracking:
                self.ref_gaps += 1
                status, plan_id = "tracking", self.plan_id
                if self._gap_since is None:
                    self._gap_since = now
                if now - self._gap_since < s.ref_timeout:
                    drive = self._last_cmd
                else:
                    unsafe = "refs_stale"
                    reason = (f"no reference covers the robot's time since {self._gap_since:.3f}"
                              f" (for {now - self._gap_since:.3f} s)")
                    if abs(last.v) < AT_REST_V and abs(last.omega) < AT_REST_OMEGA:
                        self._tracking, self._gap_since = False, None  # at rest: over
            age = wall - last.wall
            if age > s.odom_timeout:
                unsafe = "odom_stale"
                reason = (f"no good odometry for {age:.3f} s" + (
                    " (samples refused as inconsistent)" if self.odometry.jumped else ""))
        if unsafe is not None:
            if unsafe != self._unsafe:
                self.emit({"type": "watchdog", "code": unsafe, "reason": reason,
                            "plan_id": plan_id}, wall)
            self._unsafe = unsafe
            status = "watchdog"
            v, omega = 0.0, 0.0
            publish = True
            self._zero_until = wall + s.zero_hold
        else:
            if self._unsafe is not None:
                self.emit({"type": "watchdog_cleared", "code": self._unsafe}, wall)
                self._unsafe = None
            if drive is not None:
                v, omega = drive
                publish = True
                if v or omega:
                    self._zero_until = wall + s.zero_hold
            else:
                v, omega = 0.0, 0.0
                publish = wall < self._zero_until
        self._last_cmd = (v, omega)
        self.status, self.plan_id = status, plan_id
        return Command(v, omega, publish, status, plan_id, now)

    def _track(self, now: float, qd: tuple[float, float], seg: Segment, last: OdomSample
               ) -> tuple[float, float]:
        """The tracking law's command at the robot's time ``now``, within the limits."""
        v_r, omega_r = self.twist(qd)
        ref_pose = seg.pose_at(now)
        if ref_pose is None:
            return self.limits.command(v_r, omega_r)
        # The odometry is up to a period old: the pose now, advanced with its own twist.
        dt = min(max(0.0, now - last.t), self.settings.odom_timeout)
        pose = advance((last.x, last.y, last.yaw), last.v, last.omega, dt)
        v, omega = track(ref_pose, v_r, omega_r, pose, self.settings.gains)
        return self.limits.command(v, omega)

    # ------------------------------------------------------------------ goals
    def robot_xy(self) -> tuple[float, float] | None:
        last = self.odometry.last
        return None if last is None else (last.x, last.y)
