"""A plan streamed to its robot as wheels/ref preview windows (docs/WIRE.md).

The plan's samples lie on the reference grid (``dt`` of :class:`Settings`, index k at the
plan's time k*dt); a window holds at most ``Settings.window`` of them, packed, and the one
that holds the plan's last sample ends the stream (``hold``).  The Zenoh side (publishing,
sequence numbers, the message itself: ``wire.references.build_reference``) is the service's.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from twr.services.wire import pack_f8

from .settings import Settings

REF_BLOCK = 1.0  # [s] of plan sampled at once for the streamed windows (ActivePlan._samples)
PAIR_BYTES = 16  # one packed sample of a wheel pair: two little-endian float64
POSE_BYTES = 24  # one packed planned pose: x, y, yaw as little-endian float64
# [s] a streamed window starts this far before the estimated sim time: when a simulator
# falls behind real time the estimate runs ahead of it for a while, and windows that
# started at the estimate skipped samples it still needed (state ``ref_gaps``).
WINDOW_BACK = 0.05


def last_index(duration: float, dt: float) -> int:
    """Index of a plan's last sample on the reference grid (its end, or just after it)."""
    return max(0, math.ceil(duration / dt - 1e-9))


@dataclass(frozen=True)
class Window:
    """Samples ``k0..k1`` of a plan, packed pairs (``pose``: packed x, y, yaw triples);
    ``t0`` the sim time of sample k0."""

    k0: int
    k1: int
    t0: float
    qd: bytes
    qdd: bytes
    tau: bytes
    pose: bytes
    hold: bool  # it holds the plan's last sample


@dataclass
class ActivePlan:
    """A plan of one robot (the one streamed to it, or a dry run's) and its stream's
    progress."""

    plan_id: str
    traj: Any  # planner.Trajectory
    t0: float  # sim time of the trajectory's time 0
    n_last: int  # index of the last sample on the dt grid
    kind: str  # "goal" or "stop"
    summary: dict[str, Any]
    next_k: int = 0  # first index the next window may start at
    hold_sent: bool = False
    last_segment: int = -1
    seg_starts: list[float] | None = None
    announced: bool = False  # plan_accepted (or stopped) is out: later events may follow
    # (k0, qd, qdd, tau, pose) sampled ahead, packed (PAIR_BYTES, POSE_BYTES per sample)
    ref_cache: tuple[int, bytes, bytes, bytes, bytes] | None = None

    def window(self, k0: int, s: Settings, k_end: int | None = None) -> Window:
        """The window from sample ``k0`` (clamped to the plan): at most one preview window,
        and at most up to sample ``k_end``."""
        k0 = min(max(k0, 0), self.n_last)
        k1 = min(k0 + s.window - 1, self.n_last, self.n_last if k_end is None else k_end)
        qd, qdd, tau, pose = self._samples(k0, k1, s)
        return Window(k0, k1, self.t0 + k0 * s.dt, qd, qdd, tau, pose, k1 >= self.n_last)

    def sent(self, win: Window) -> None:
        """``win`` is on its way: the next window starts at its start or later."""
        self.next_k = win.k0
        self.hold_sent = win.hold

    def stream_start(self, t_rel: float, dt: float) -> int:
        """Where the stream's window starts at the plan's time ``t_rel``: WINDOW_BACK before
        it on the grid, never before the last window's start."""
        return max(self.next_k, math.floor((t_rel - WINDOW_BACK) / dt + 1e-9))

    def last_before(self, t_switch: float, dt: float) -> int:
        """Index of the last sample before sim time ``t_switch`` (where a plan that replaces
        this one starts)."""
        return math.ceil((t_switch - self.t0) / dt - 1e-9) - 1

    def segment_at(self, t_rel: float) -> int:
        """Index of the trajectory segment at the plan's time ``t_rel``."""
        if self.seg_starts is None:
            try:
                self.seg_starts = [float(seg.t_start) for seg in self.traj.segments]
            except (AttributeError, TypeError, ValueError):
                self.seg_starts = []
        if self.seg_starts:
            return max(0, bisect.bisect_right(self.seg_starts, t_rel + 1e-12) - 1)
        return int(np.asarray(self.traj.sample(t_rel).segment).reshape(-1)[0])

    def _samples(self, k0: int, k1: int, s: Settings) -> tuple[bytes, bytes, bytes, bytes]:
        """(qd, qdd, tau, pose) of samples ``k0..k1`` on the dt grid, packed (docs/WIRE.md:
        pairs of little-endian float64; the planned poses as x, y, yaw triples).

        The stream asks for overlapping windows ``--publish-rate`` times a second; one
        sampling call (``Trajectory.wheel_references``, a compiled loop) costs little more
        for 200 samples than for 50, so the plan is sampled and packed REF_BLOCK seconds at
        a time and the windows are byte slices of that block.  The first window of a plan
        (on the way to the robot, the cache still empty) is sampled alone."""
        c = self.ref_cache
        if c is None or k0 < c[0] or k1 >= c[0] + len(c[1]) // PAIR_BYTES:
            n = s.window if c is None else max(s.window, round(REF_BLOCK * s.ref_rate))
            kb = max(k1, min(k0 + n - 1, self.n_last))
            ref = self.traj.wheel_references(np.arange(k0, kb + 1, dtype=float) * s.dt)
            c = (k0, pack_f8(ref.qd), pack_f8(ref.qdd), pack_f8(ref.tau), pack_f8(ref.pose))
            self.ref_cache = c
        i, j = (k0 - c[0]) * PAIR_BYTES, (k1 - c[0] + 1) * PAIR_BYTES
        pi, pj = (k0 - c[0]) * POSE_BYTES, (k1 - c[0] + 1) * POSE_BYTES
        return c[1][i:j], c[2][i:j], c[3][i:j], c[4][pi:pj]
