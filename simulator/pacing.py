"""Pacing a step loop to its time scale, and the wall-clock time of a sim instant.

Sim time ``t`` is due at monotonic time ``wall0 + t / scale``.  A loop that falls more than
``MAX_LAG`` behind drops the backlog (``wall0`` moves on) instead of racing to catch up: a
catch-up runs sim time faster than the planner's estimate of it (t + elapsed wall time), so
that new plans start late and preview windows run out (docs/WIRE.md ``late_refs``,
``ref_gaps``).  As fast as possible (scale 0), the pacer measures the scale it achieves, so
that receivers can still extrapolate the sim clock.
"""

from __future__ import annotations

import time

# [s] of wall time the loop may fall behind its time scale before it drops the backlog:
# short catch-ups only.
MAX_LAG = 0.01


class Pacer:
    """Sleeps a loop of ``dt`` sim steps into ``scale`` sim seconds per wall second."""

    def __init__(self, dt: float, scale: float) -> None:
        self.dt = dt
        self.scale = scale
        self.wall0 = time.monotonic()
        # Unix time minus monotonic time, at the start: the offset of the wall clock.
        self._unix_offset = time.time() - self.wall0
        self.shown_scale = scale or 1.0  # the scale that state messages report
        self._rate_mark = (self.wall0, 0)
        self._scale_known = False

    def lag(self, t: float) -> float:
        """How far (wall s) the loop is behind its schedule for sim time ``t``: it catches
        up, so the sim clock will run that much ahead of a plain extrapolation (docs/WIRE.md)
        -- at most MAX_LAG: a larger backlog is dropped, not caught up."""
        if self.scale <= 0.0:
            return 0.0
        return min(max(0.0, time.monotonic() - (self.wall0 + t / self.scale)), MAX_LAG)

    def unix_time(self, t: float) -> float:
        """The Unix time at which sim time ``t`` is (was) due; ``t`` plus the wall clock at the
        start, moved on by every backlog dropped since (a time scale > 0 only)."""
        return self._unix_offset + self.wall0 + t / self.scale

    def wait(self, steps: int) -> None:
        """After the step that brought the sim to ``steps * dt``: sleep until it is due."""
        now = time.monotonic()
        if self.scale > 0.0:
            delay = self.wall0 + steps * self.dt / self.scale - now
            if delay > 0.0:
                time.sleep(delay)
            elif delay < -MAX_LAG:
                # Too slow for the requested scale: drop the backlog instead of racing.
                self.wall0 -= delay + MAX_LAG
        elif now - self._rate_mark[0] >= (0.2 if self._scale_known else 0.02):
            # As fast as possible: a first estimate of the scale after 20 ms, then every 0.2 s.
            self.shown_scale = (steps - self._rate_mark[1]) * self.dt / (now - self._rate_mark[0])
            self._rate_mark = (now, steps)
            self._scale_known = True
