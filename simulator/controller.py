"""Per-robot wheel controller: reference timeline, feed-forward + feedback, clipping, watchdog.

It knows only wire messages (docs/WIRE.md ``wheels/ref``, sample pairs as lists or packed
float64) and the robot's limits; no planner algorithm.  Everything on the per-step path is
plain Python floats (numpy per step is ~4x slower, PYBULLET-NOTES "Speed").
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Any

from services.wire import DecodeError, all_finite, unpack_f8

Pair = tuple[float, float]


class BadReferenceError(ValueError):
    """A wheels/ref message is malformed; ``field`` names the offending field."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class ControllerParams:
    """Gains and timeouts of the wheel controller."""

    kv: float = 0.05  # N m s/rad on the wheel speed error (PYBULLET-NOTES)
    watchdog_timeout: float = 0.2  # s of sim time without a covering reference
    brake_gain: float = 0.05  # N m s/rad; braking torque clip(-K qd, +-tau_max)
    stopped_speed: float = 0.02  # rad/s: both wheels below this count as stopped


@dataclass
class Segment:
    """The samples of one wheels/ref message, possibly cut short by a later message."""

    t0: float
    dt: float
    qd: list[Pair]
    tau_ff: list[Pair]
    hold: bool
    plan_id: str | None
    end: float = field(init=False)  # sim time up to which this segment is valid

    def __post_init__(self) -> None:
        # The last sample stays valid for one more dt so that back-to-back messages
        # (t0' = t_last + dt) leave no gap.
        self.end = self.t0 + len(self.qd) * self.dt

    @property
    def last_time(self) -> float:
        return self.t0 + (len(self.qd) - 1) * self.dt


def _pairs(msg: dict[str, Any], key: str, n: int | None) -> list[Pair]:
    raw = msg.get(key)
    if isinstance(raw, bytes | bytearray | memoryview):
        return _packed_pairs(raw, key, n)
    if not isinstance(raw, list) or not raw:
        raise BadReferenceError(f"{key} must be a non-empty list of [right, left] or packed "
                                "float64 pairs", key)
    if n is not None and len(raw) != n:
        raise BadReferenceError(f"{key} has {len(raw)} samples, qd has {n}", key)
    out: list[Pair] = []
    for row in raw:
        if not isinstance(row, list | tuple) or len(row) != 2:
            raise BadReferenceError(f"{key} samples must be pairs [right, left]", key)
        try:
            a, b = float(row[0]), float(row[1])
        except (TypeError, ValueError) as exc:
            raise BadReferenceError(f"{key} samples must be numbers", key) from exc
        if not (math.isfinite(a) and math.isfinite(b)):
            raise BadReferenceError(f"{key} holds a non-finite value", key)
        out.append((a, b))
    return out


def _packed_pairs(raw: bytes | bytearray | memoryview, key: str, n: int | None) -> list[Pair]:
    """Pairs from a packed array (docs/WIRE.md: little-endian float64, right, left, ...)."""
    try:
        values = unpack_f8(raw, key, width=2)
    except DecodeError as exc:
        raise BadReferenceError(str(exc), key) from exc
    if n is not None and len(values) != 2 * n:
        raise BadReferenceError(f"{key} has {len(values) // 2} samples, qd has {n}", key)
    if not all_finite(values):
        raise BadReferenceError(f"{key} holds a non-finite value", key)
    return list(zip(values[0::2], values[1::2], strict=True))


def parse_reference(msg: Any) -> Segment:
    """Validate a decoded wheels/ref message and turn it into a :class:`Segment`."""
    if not isinstance(msg, dict):
        raise BadReferenceError("wheels/ref must be a map", "payload")
    try:
        t0 = float(msg["t0"])
        dt = float(msg["dt"])
    except (KeyError, TypeError, ValueError) as exc:
        raise BadReferenceError("t0 and dt must be numbers", "t0") from exc
    if not math.isfinite(t0):
        raise BadReferenceError("t0 must be finite", "t0")
    if not (math.isfinite(dt) and dt > 0.0):
        raise BadReferenceError("dt must be > 0", "dt")
    qd = _pairs(msg, "qd", None)
    tau = _pairs(msg, "tau_ff", len(qd)) if msg.get("tau_ff") is not None else [(0.0, 0.0)] * len(
        qd
    )
    plan_id = msg.get("plan_id")
    return Segment(t0, dt, qd, tau, bool(msg.get("hold", False)),
                   None if plan_id is None else str(plan_id))


class Timeline:
    """The references of one robot in sim time; a new segment replaces all from its t0 on."""

    def __init__(self) -> None:
        self.segments: list[Segment] = []
        self._starts: list[float] = []

    def insert(self, seg: Segment) -> None:
        """Add ``seg``, dropping or cutting everything at or after ``seg.t0``."""
        i = bisect_right(self._starts, seg.t0 - 1e-12)
        del self.segments[i:]
        del self._starts[i:]
        if self.segments and self.segments[-1].end > seg.t0:
            self.segments[-1].end = seg.t0
            # A cut segment no longer ends with its plan's last sample.
            self.segments[-1].hold = False
        self.segments.append(seg)
        self._starts.append(seg.t0)

    def prune(self, t: float) -> None:
        """Forget segments wholly before ``t`` (keep the last one for holding)."""
        n = 0
        while n < len(self.segments) - 1 and self.segments[n].end <= t:
            n += 1
        if n:
            del self.segments[:n]
            del self._starts[:n]

    def sample(self, t: float) -> tuple[Pair, Pair, Segment] | None:
        """Interpolated (qd, tau_ff, segment) at ``t``; None if no segment covers ``t``."""
        segs = self.segments
        i = bisect_right(self._starts, t) - 1
        if i < 0:
            return None
        seg = segs[i]
        if t >= seg.end:
            return None
        x = (t - seg.t0) / seg.dt
        j = int(x)
        qd, tf = seg.qd, seg.tau_ff
        if j >= len(qd) - 1:
            return qd[-1], tf[-1], seg
        a = x - j
        q0, q1 = qd[j], qd[j + 1]
        f0, f1 = tf[j], tf[j + 1]
        return (
            (q0[0] + a * (q1[0] - q0[0]), q0[1] + a * (q1[1] - q0[1])),
            (f0[0] + a * (f1[0] - f0[0]), f0[1] + a * (f1[1] - f0[1])),
            seg,
        )

    def held(self, t: float) -> Segment | None:
        """The segment in force at ``t`` (the last one starting at or before ``t``) if it is
        a ``hold`` segment that ended before ``t``.  Not only the last segment: a plan that
        ended holds its last sample until the next plan's ``t0``, which the planner puts a
        little ahead of the time it sends it (docs/WIRE.md)."""
        i = bisect_right(self._starts, t) - 1
        if i >= 0:
            seg = self.segments[i]
            if seg.hold and t >= seg.end:
                return seg
        return None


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
