"""``wheels/ref``: the wheel references of a plan, and the timeline a consumer keeps of them.

A message (docs/WIRE.md) holds ``qd``, ``qdd`` and ``tau_ff`` samples (pairs ``[right, left]``,
as lists or packed float64) on a ``dt`` grid from sim time ``t0``, and optionally the planned
``pose`` at each sample (``x, y, yaw`` triples, for a controller that tracks the pose, such as
the ROS 2 bridge's); a later message replaces everything from its own ``t0`` on.
:func:`build_reference` makes a message (the planner's), :func:`parse_reference` validates a
decoded one, :class:`Timeline` keeps the references of one robot in sim time.  Plain Python
floats: the simulator samples the timeline at every physics step.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Any

from .codec import DecodeError, WireError, all_finite, unpack_f8

Pair = tuple[float, float]
Pose = tuple[float, float, float]


class BadReferenceError(WireError):
    """A wheels/ref message is malformed; ``field`` names the offending field."""

    code = "bad_reference"

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message, field=field)


@dataclass
class Segment:
    """The samples of one wheels/ref message, possibly cut short by a later message."""

    t0: float
    dt: float
    qd: list[Pair]
    tau_ff: list[Pair]
    hold: bool
    plan_id: str | None
    # The planned poses, flat (x0, y0, yaw0, x1, ...), or None: only a pose-tracking
    # controller reads them (Segment.pose_at), the simulator never does.
    pose: Any = None
    end: float = field(init=False)  # sim time up to which this segment is valid

    def __post_init__(self) -> None:
        # The last sample stays valid for one more dt so that back-to-back messages
        # (t0' = t_last + dt) leave no gap.
        self.end = self.t0 + len(self.qd) * self.dt

    @property
    def last_time(self) -> float:
        return self.t0 + (len(self.qd) - 1) * self.dt

    def pose_at(self, t: float) -> Pose | None:
        """The planned pose at ``t`` (linear between samples, the heading along the shorter
        arc; the last sample's after it), None when the message had no ``pose``."""
        p = self.pose
        if p is None:
            return None
        x = max(0.0, (t - self.t0) / self.dt)
        j = int(x)
        if j >= len(self.qd) - 1:
            i = 3 * (len(self.qd) - 1)
            return p[i], p[i + 1], p[i + 2]
        a = x - j
        i = 3 * j
        d_yaw = math.remainder(p[i + 5] - p[i + 2], 2.0 * math.pi)
        return (p[i] + a * (p[i + 3] - p[i]), p[i + 1] + a * (p[i + 4] - p[i + 1]),
                p[i + 2] + a * d_yaw)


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


def _poses(msg: dict[str, Any], n: int) -> Any:
    """The flat (x, y, yaw) values of the optional ``pose`` field (K triples, packed float64
    or lists ``[x, y, yaw]``), None when it is absent."""
    raw = msg.get("pose")
    if raw is None:
        return None
    if isinstance(raw, bytes | bytearray | memoryview):
        try:
            values = unpack_f8(raw, "pose", width=3)
        except DecodeError as exc:
            raise BadReferenceError(str(exc), "pose") from exc
    elif isinstance(raw, list):
        if any(not isinstance(row, list | tuple) or len(row) != 3 for row in raw):
            raise BadReferenceError("pose samples must be triples [x, y, yaw]", "pose")
        try:
            values = [float(v) for row in raw for v in row]
        except (TypeError, ValueError) as exc:
            raise BadReferenceError("pose samples must be triples [x, y, yaw] of numbers",
                                    "pose") from exc
    else:
        raise BadReferenceError("pose must be packed float64 triples or a list of "
                                "[x, y, yaw]", "pose")
    if len(values) != 3 * n:
        raise BadReferenceError(f"pose has {len(values) // 3} samples, qd has {n}", "pose")
    if not all_finite(values):
        raise BadReferenceError("pose holds a non-finite value", "pose")
    return values


def build_reference(*, robot: str, plan_id: str, epoch: str, seq: int, t0: float, dt: float,
                    qd: Any, qdd: Any, tau_ff: Any, hold: bool, pose: Any = None
                    ) -> dict[str, Any]:
    """A wheels/ref message: ``qd``, ``qdd``, ``tau_ff`` the same K samples as packed float64
    pairs (``pack_f8``) or lists of ``[right, left]``, sample j at sim time ``t0 + j*dt``;
    ``hold`` on the message that holds the plan's last sample; ``seq`` counts the messages
    of the planner instance ``epoch`` for the robot.  ``pose``, optional (left out when
    None), the K planned poses as packed float64 triples ``x, y, yaw`` (or lists)."""
    msg = {
        "robot": robot,
        "plan_id": plan_id,
        "epoch": epoch,
        "seq": seq,
        "t0": t0,
        "dt": dt,
        "qd": qd,
        "qdd": qdd,
        "tau_ff": tau_ff,
        "hold": hold,
    }
    if pose is not None:
        msg["pose"] = pose
    return msg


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
                   None if plan_id is None else str(plan_id), _poses(msg, len(qd)))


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

    def clear(self) -> None:
        """Forget every segment (the plan was cancelled)."""
        self.segments.clear()
        self._starts.clear()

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


