"""Jerk-limited ramps (PlanOptions.wheel_jerk_max): the limit holds on lines and rotations,
the torque and speed limits still hold, and the ramps join what the TVP joins."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import Planner, PlanOptions, StartState, load_robot
from planner.tvp import AccelLimits, TVPInfeasibleError, plan_scurve
from tests.test_timing import check_limits, integrate_unicycle

PLANNER = Planner(load_robot())


@pytest.mark.parametrize(
    "length,sd0,sdf", [(1.0, 0.0, 0.0), (0.3, 0.2, 0.05), (2.0, 0.5, 0.9), (0.05, 0.0, 0.0)]
)
def test_scurve_joins_the_end_states(length: float, sd0: float, sdf: float) -> None:
    lim = AccelLimits(accel=0.8, decel=1.5, sd_max=1.0)
    prof = plan_scurve(length, sd0, sdf, lim, jerk=4.0)
    assert prof.s_end == pytest.approx(length, abs=1e-9)
    assert prof.sd_end == pytest.approx(sdf, abs=1e-9)
    t = np.linspace(0.0, prof.duration, 20001)
    s, sd, sdd = prof.evaluate(t)
    assert np.all(sdd <= lim.accel + 1e-12) and np.all(sdd >= -lim.decel - 1e-12)
    assert np.all(sd <= lim.sd_max + 1e-12) and np.all(np.diff(s) >= -1e-15)
    # sdd is continuous: no step larger than jerk * dt between samples.
    assert np.max(np.abs(np.diff(sdd))) <= 4.0 * (t[1] - t[0]) * (1 + 1e-6)
    with pytest.raises(TVPInfeasibleError):
        plan_scurve(0.01, 1.0, 0.0, lim, jerk=4.0)


@pytest.mark.parametrize("jerk", [300.0, 60.0, 15.0])
def test_wheel_jerk_holds_away_from_curve_junctions(jerk: float) -> None:
    opts = PlanOptions(wheel_jerk_max=jerk)
    traj = PLANNER.plan(StartState((0.0, 0.0), 2.0, 0.0), [[0.8, 0.0], [1.1, 0.6]], opts)
    check_limits(traj)
    end, _, travelled = integrate_unicycle(traj)
    assert np.hypot(*(end - [1.1, 0.6])) <= 1e-3 * travelled
    smp = traj.sample_uniform(4000.0)
    wheel_jerk = np.gradient(smp.qdd, smp.t, axis=0)
    bounds = np.append(traj.segment_start_times, traj.duration)
    near = np.min(np.abs(smp.t[:, None] - bounds[None, :]), axis=1) < 2e-3
    kinds = np.array([traj.segments[k].geometry.kind for k in smp.segment])
    sel = ~near & (kinds != "bezier5")
    assert np.max(np.abs(wheel_jerk[sel])) <= jerk * 1.01
    # The rotation -> line junction is at rest with zero acceleration on both sides.
    t_rot = traj.segments[1].t_start
    before, after = traj.sample(t_rot - 1e-9), traj.sample(t_rot + 1e-9)
    assert np.max(np.abs(after.qdd - before.qdd)) < 1e-3


def test_jerk_limit_costs_time_monotonically() -> None:
    pts = [[0.8, 0.0], [1.1, 0.6], [0.4, 1.0]]
    times = [PLANNER.plan(StartState(), pts, PlanOptions(wheel_jerk_max=j)).duration
             for j in (None, 300.0, 60.0, 15.0)]
    assert times[0] < times[1] < times[2] < times[3]
    assert not math.isclose(times[0], times[3])


def test_jerk_limit_is_refused_in_optimal_mode() -> None:
    from planner import PathParameterError

    with pytest.raises(PathParameterError, match="paper mode only") as info:
        PLANNER.plan(StartState(), [[1.0, 0.0]], PlanOptions(mode="optimal", wheel_jerk_max=50.0))
    assert info.value.field == "wheel_jerk_max"
