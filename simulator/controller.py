"""Per-robot wheel controller: feed-forward + feedback, clipping, watchdog.

It follows the reference timeline of :mod:`twr.services.wire.references` (the ``wheels/ref``
messages in sim time) and knows the robot's limits; no planner algorithm.  Everything on the
per-step path is plain Python floats (numpy per step is ~4x slower, PYBULLET-NOTES "Speed").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from twr.services.wire.references import Pair, Segment, Timeline


@dataclass(frozen=True)
class ControllerParams:
    """Gains and timeouts of the wheel controller."""

    kv: float = 0.05  # N m s/rad on the wheel speed error (PYBULLET-NOTES)
    watchdog_timeout: float = 0.2  # s of sim time without a covering reference
    brake_gain: float = 0.05  # N m s/rad; braking torque clip(-K qd, +-tau_max)
    stopped_speed: float = 0.02  # rad/s: both wheels below this count as stopped


@dataclass
class Command:
    """Output of one control step (also what the state message reports)."""

    tau: Pair
    qd_ref: Pair
    status: str
    plan_id: str | None


class WheelController:
    """tau = tau_ff + Kv (qd_ref - qd), clipped to +-tau_max; watchdog braking.

    Status: ``tracking`` (a reference covers t), ``holding`` (after a hold message's end),
    ``watchdog`` (braking after no reference for ``watchdog_timeout``), ``idle``.
    ``watchdog_fired`` is set on the step the watchdog triggers (the caller publishes the
    event and clears it).
    """

    def __init__(
        self, tau_max: Pair, params: ControllerParams | None = None,
        viscous_friction: Pair = (0.0, 0.0),
    ) -> None:
        self.params = params or ControllerParams()
        self.tau_max = (float(tau_max[0]), float(tau_max[1]))
        self.fv = (float(viscous_friction[0]), float(viscous_friction[1]))
        self.timeline = Timeline()
        self.status = "idle"
        self.plan_id: str | None = None
        self._uncovered_since: float | None = None
        self._last_ref: tuple[Pair, Pair] | None = None  # last sample, held during the grace
        self.watchdog_fired = False
        self._steps = 0
        # Deadline misses (docs/WIRE.md, state ``late_refs`` / ``ref_gaps``).
        self.late_refs = 0  # first messages of a plan whose t0 had passed when they came in
        self.ref_gaps = 0  # steps with a plan active but no sample of it covering t
        self.late_max = 0.0  # [s] the largest lateness of a late_refs message
        self.late_last = 0.0  # [s] the lateness of the latest late_refs message
        self.gap_started: dict[str, Any] | None = None  # set where a ref gap begins
        self._plan_in: str | None = None  # plan_id of the last inserted message

    def add_reference(self, seg: Segment, now: float | None = None) -> float | None:
        """Insert a parsed wheels/ref message; ``now`` is the sim time of the first step
        that can use it (counts a new plan starting before ``now`` in ``late_refs``).
        Returns how late [s] the first message of a new plan came, None if it was not."""
        late = None
        if now is not None and seg.plan_id != self._plan_in and seg.t0 < now - 1e-9:
            late = now - seg.t0
            self.late_refs += 1
            self.late_max = max(self.late_max, late)
            self.late_last = late
        self._plan_in = seg.plan_id
        self.timeline.insert(seg)
        return late

    def _clip(self, tr: float, tl: float) -> Pair:
        mr, ml = self.tau_max
        return (mr if tr > mr else -mr if tr < -mr else tr,
                ml if tl > ml else -ml if tl < -ml else tl)

    def _brake(self, qd: Pair) -> Pair:
        k = self.params.brake_gain
        return self._clip(-k * qd[0], -k * qd[1])

    def step(self, t: float, qd: Pair) -> Command:
        """Torque to apply from sim time ``t`` on, given the measured wheel speeds ``qd``."""
        p = self.params
        self._steps += 1
        if self._steps % 256 == 0:
            self.timeline.prune(t - 1.0)
        s = self.timeline.sample(t)
        if s is not None:
            ref, ff, seg = s
            self._uncovered_since = None
            # Kept for the grace period: the speed, with only the friction part of tau_ff
            # (holding an acceleration for 0.2 s would overshoot the speed).
            self._last_ref = (ref, (self.fv[0] * ref[0], self.fv[1] * ref[1]))
            self.status = "tracking"
            self.plan_id = seg.plan_id
        else:
            seg = self.timeline.held(t)
            if seg is not None:
                # Holding means constant speed (at rest, normally): the last sample's
                # acceleration part of tau_ff must not be held, only the friction part.
                ref = seg.qd[-1]
                ff = (self.fv[0] * ref[0], self.fv[1] * ref[1])
                self._uncovered_since = None
                self._last_ref = (ref, ff)
                self.status = "holding"
                self.plan_id = seg.plan_id
            else:
                return self._uncovered(t, qd)
        kv = p.kv
        tau = self._clip(ff[0] + kv * (ref[0] - qd[0]), ff[1] + kv * (ref[1] - qd[1]))
        return Command(tau, ref, self.status, self.plan_id)

    def _uncovered(self, t: float, qd: Pair) -> Command:
        p = self.params
        moving = abs(qd[0]) > p.stopped_speed or abs(qd[1]) > p.stopped_speed
        if self.status in ("tracking", "holding") or (self.status == "idle" and moving):
            if self.status != "idle":
                self.ref_gaps += 1
            if self._uncovered_since is None:
                self._uncovered_since = t
                if self.status != "idle":  # the first step of a gap: say where it starts
                    last = self.timeline.segments[-1] if self.timeline.segments else None
                    self.gap_started = {"plan_id": self.plan_id, "t": t,
                                        "covered_until": None if last is None else last.end,
                                        "last_plan_id": None if last is None else last.plan_id}
            if t - self._uncovered_since < p.watchdog_timeout:
                if self._last_ref is None:
                    return Command(self._brake(qd), (0.0, 0.0), self.status, self.plan_id)
                # Grace period: a late reference is not yet an emergency, so the last
                # sample is held and the status stays what it was.
                ref, ff = self._last_ref
                tau = self._clip(ff[0] + p.kv * (ref[0] - qd[0]), ff[1] + p.kv * (ref[1] - qd[1]))
                return Command(tau, ref, self.status, self.plan_id)
            self.status = "watchdog"
            self.watchdog_fired = True
            self._last_ref = None
        if self.status == "watchdog" and not moving:
            self.status = "idle"
            self.plan_id = None
            self._uncovered_since = None
        return Command(self._brake(qd), (0.0, 0.0), self.status, self.plan_id)
