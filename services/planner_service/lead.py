"""The lead of a new plan: how far ahead of the estimated sim clock it starts, so that its
first references reach the robot before their time on a loaded machine too (docs/WIRE.md,
"Start times")."""

from __future__ import annotations

MAX_LEAD = 0.2  # [s] the adaptive lead of a new plan stays below this
LEAD_MARGIN = 1.5  # the adaptive lead is this times the recent slowest transit (+ planning)
LATE_HALF_LIFE = 30.0  # [s] of the allowance for late starts reported by the simulators
SLOW_DECAY = 0.9  # per plan, of the recent slowest planning time
TRANSIT_HALF_LIFE = 2.0  # [s] of the recent slowest state age


class LeadEstimator:
    """How far ahead of the estimated sim time a new plan starts, so that its first samples
    are still ahead of the robot when they arrive (docs/WIRE.md ``late_refs``).  Times in s;
    ``now`` is a monotonic clock.

    It keeps three decaying maxima: planning wall times (SLOW_DECAY per plan), ages of the
    states as they reach the planner (how long a message takes through the router, plus up
    to a state period and a drain period; half-life TRANSIT_HALF_LIFE) and the late starts
    that the simulators report (LATE_HALF_LIFE).
    """

    def __init__(self, floor: float) -> None:
        self.floor = floor  # --lead
        self.slow_planning = 0.0
        self.slow_transit = 0.0
        self.late_allowance = 0.0
        self._transit_mark = 0.0
        self._late_mark = 0.0

    @staticmethod
    def _decayed(value: float, since: float, half_life: float) -> float:
        return value * 0.5 ** (max(since, 0.0) / half_life)

    def planned_in(self, seconds: float) -> None:
        """A plan took ``seconds`` of wall time (waits for the CPU and the GIL included)."""
        self.slow_planning = max(seconds, SLOW_DECAY * self.slow_planning)

    def transited(self, age: float, now: float) -> None:
        """The oldest of the newest states taken in one drain was ``age`` old."""
        kept = self._decayed(self.slow_transit, now - self._transit_mark, TRANSIT_HALF_LIFE)
        self.slow_transit = max(min(max(age, 0.0), MAX_LEAD), kept)
        self._transit_mark = now

    def late_seen(self, late: float, now: float) -> float:
        """A simulator reports that a plan started ``late`` after its t0: the references took
        longer to reach it than the lead allowed for (the router or the simulator waited for
        the CPU).  The lead grows by that much; returns the allowance."""
        kept = self._decayed(self.late_allowance, now - self._late_mark, LATE_HALF_LIFE)
        self.late_allowance = max(min(max(late, 0.0), MAX_LEAD), kept)
        self._late_mark = now
        return self.late_allowance

    def lead(self, now: float, planning: bool = True, urgent: bool = False) -> float:
        """``planning`` (a replan: its switch time is chosen before planning): ``floor``, or
        LEAD_MARGIN times (the slowest state age + the slowest planning time) when that is
        more.  Otherwise (the start is chosen once the plan is ready, or a replan is checked
        after planning): ``floor``, or LEAD_MARGIN times that age.  States and references are
        slow alike when the router or the simulator wait for the CPU.  Both grow by the
        allowance for late starts, up to MAX_LEAD (or ``floor`` if that is more).
        ``urgent`` (a stop): half ``floor`` at least."""
        late = self._decayed(self.late_allowance, now - self._late_mark, LATE_HALF_LIFE)
        load = LEAD_MARGIN * (self.slow_transit + (self.slow_planning if planning else 0.0))
        floor = self.floor * (0.5 if urgent else 1.0)
        return max(floor, min(MAX_LEAD, max(floor, load) + late))


