"""The timing laws, looked up by :attr:`PlanOptions.mode <planner.options.PlanOptions>`.

Both laws share the path and its corner decisions (Algorithm 1's fold, :mod:`planner.algorithm1`);
they differ in where the fold takes a corner's constant pseudovelocity from and in what happens
to the fold's segments afterwards:

- ``paper``: the paper's law.  Corner speeds from the curvature-spaced splines
  (:class:`planner.curve_speed.CurveSpeedCache`, eq. 24 with the ADLC); the fold's TVPs and
  constant curve speeds are the result.
- ``optimal``: the same path, retimed near time-optimally (:mod:`planner.optimal`), corner
  decisions taken with the retiming's own curve tables.  With a wheel jerk limit the curves
  keep the paper's constant speed and the lines get jerk-limited ramps along their
  speed-dependent torque bound (:mod:`planner.jerk_ramps`).

A law reports where it fell back to the paper's timing (``Retimed.fallback``); the planner
records it in the trajectory's ``info``, so that no result is labelled with a law it did not
get.  A new law is one more entry in :data:`TIMING_LAWS`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .jerk_ramps import retime_lines_or_keep
from .optimal import retime_traced

if TYPE_CHECKING:
    from .algorithm1 import CurveSpeeds
    from .api import Planner
    from .options import PlanOptions
    from .reuse import Aligned, RetimeTrace
    from .timed_segment import TimedSegment


@dataclass(frozen=True)
class Retimed:
    """The segments a timing law produced, the law actually used and why it fell back."""

    segments: Sequence[TimedSegment]
    mode_used: str
    fallback: str | None = None
    trace: RetimeTrace | None = None  # what a replan may reuse (planner.reuse)


@dataclass(frozen=True)
class TimingLaw:
    """``corner_speeds(planner, options)``: where the fold takes its corner speeds;
    ``retime(planner, segments, start_speed, options, previous, aligned)``: the final
    segments (``previous``: the retiming trace of the plan being replaced, ``aligned``: where
    ``segments`` are its segments; a law may use them or not, its result is the same)."""

    name: str
    corner_speeds: Callable[[Planner, PlanOptions], CurveSpeeds]
    retime: Callable[..., Retimed]


def _paper_speeds(planner: Planner, options: PlanOptions) -> CurveSpeeds:
    return planner.curve_cache


def _paper(planner: Planner, segs: Sequence[TimedSegment], v0: float, options: PlanOptions,
           previous: RetimeTrace | None = None, aligned: Aligned | None = None) -> Retimed:
    return Retimed(segs, "paper")


def _optimal_speeds(planner: Planner, options: PlanOptions) -> CurveSpeeds:
    # With a jerk limit the curves keep the paper's constant speed (eq. 24).
    return planner.curve_cache if options.wheel_jerk_max is not None else planner.retime_cache


def _optimal(planner: Planner, segs: Sequence[TimedSegment], v0: float, options: PlanOptions,
             previous: RetimeTrace | None = None, aligned: Aligned | None = None) -> Retimed:
    if options.wheel_jerk_max is not None:
        linear_jerk = options.wheel_jerk_max * planner.robot.wheel_radius
        out, why = retime_lines_or_keep(list(segs), planner.line_bounds, linear_jerk)
        # Lines that kept the paper's profile: the plan is still optimal mode's elsewhere.
        return Retimed(out, "optimal", why)
    out, why, trace = retime_traced(planner.model, segs, v0, options.v_final,
                                    cache=planner.retime_cache, previous=previous,
                                    aligned=aligned)
    if why is not None:
        return Retimed(out, "paper", f"no feasible optimal retiming ({why}): the paper's "
                       "timing law is used")
    return Retimed(out, "optimal", trace=trace)


TIMING_LAWS: dict[str, TimingLaw] = {
    "paper": TimingLaw("paper", _paper_speeds, _paper),
    "optimal": TimingLaw("optimal", _optimal_speeds, _optimal),
}
MODES = tuple(TIMING_LAWS)
