"""Jerk-limited ramps (PlanOptions.wheel_jerk_max): the limit holds on lines and rotations,
the torque and speed limits still hold, and the ramps join what the TVP joins."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.test_timing import check_limits, integrate_unicycle
from twr.planner import Planner, PlanOptions, StartState, load_robot
from twr.planner.jerk_ramps import LineBounds, jerk_limited_line
from twr.planner.profile import PhaseProfile
from twr.planner.tvp import AccelLimits, TVPInfeasibleError, plan_scurve
from twr.planner.waypoints import polyline_from_turns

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


# ---------------------------------------------------------------- optimal mode
OPT = PlanOptions(mode="optimal")
LINE = PLANNER.line_limits
BOUNDS = LineBounds.of(LINE)


def _line_profile(length: float, v0: float, v1: float, jerk: float,
                  bounds: LineBounds = BOUNDS) -> PhaseProfile:
    return PhaseProfile.from_phases(0.0, v0, jerk_limited_line(bounds, length, v0, v1, jerk))


@pytest.mark.parametrize(
    "length,v0,v1,jerk",
    [(1.0, 0.0, 0.0, 10.0), (0.3, 0.1, 0.05, 3.0), (2.0, 0.2, 0.0, 1.0), (0.05, 0.0, 0.0, 10.0),
     (0.8, 0.0, 0.15, 0.5)],
)
def test_torque_ramps_join_the_end_states_within_every_bound(
    length: float, v0: float, v1: float, jerk: float
) -> None:
    prof = _line_profile(length, v0, v1, jerk)
    assert prof.s_end == pytest.approx(length, abs=1e-9)
    assert prof.sd_end == pytest.approx(v1, abs=1e-9)
    t = np.linspace(0.0, prof.duration, 40001)
    _, v, a = prof.evaluate(t)
    assert abs(a[0]) < 1e-12 and abs(prof.evaluate(np.array([prof.duration]))[2][0]) < 1e-9
    # The speed-dependent torque bounds themselves (not the TVP's constants), tau = m a + c v.
    m, c, tau = np.array(LINE.m), np.array(LINE.c), np.array(LINE.tau_max)
    torque = m * a[:, None] + c * v[:, None]
    assert np.max(np.abs(torque) / tau) <= 1.0 + 1e-9
    assert np.max(v) <= LINE.v_max * (1 + 1e-12) and np.min(v) >= -1e-12
    assert np.max(np.abs(np.diff(a))) <= jerk * (t[1] - t[0]) * (1 + 1e-6)
    # Faster than paper mode's jerk-limited TVP with the worst-case constant accelerations.
    paper = plan_scurve(length, v0, v1, AccelLimits(LINE.accel, LINE.decel(v1), LINE.v_max),
                        jerk)
    assert prof.duration <= paper.duration * (1 + 1e-9)


def test_torque_ramps_without_friction_are_the_classic_s_curve() -> None:
    """With c = 0 the bounds are constant: the ramps must be plan_scurve's (an independent
    construction) to rounding."""
    flat = LineBounds(BOUNDS.alpha, (0.0, 0.0), (0.0, 0.0), LINE.v_max)
    lim = AccelLimits(min(BOUNDS.alpha), min(BOUNDS.alpha), LINE.v_max)
    for length, v0, v1, jerk in ((1.0, 0.0, 0.0, 5.0), (0.4, 0.1, 0.0, 2.0), (0.02, 0, 0, 50.0)):
        ours = _line_profile(length, v0, v1, jerk, flat)
        ref = plan_scurve(length, v0, v1, lim, jerk)
        assert ours.duration == pytest.approx(ref.duration, rel=1e-7)


def test_torque_ramps_tend_to_the_optimal_line_as_the_jerk_limit_grows() -> None:
    opt = PLANNER.plan(StartState(), [[0.7, 0.0]], OPT).duration
    times = [_line_profile(0.7, 0.0, 0.0, j).duration for j in (1.0, 10.0, 100.0, 1e4)]
    assert times == sorted(times, reverse=True)
    assert times[-1] == pytest.approx(opt, rel=5e-3)  # the staircase is ~0.2 % slow
    with pytest.raises(TVPInfeasibleError):
        _line_profile(0.01, LINE.v_max, 0.0, 1.0)


@pytest.mark.parametrize("jerk", [300.0, 60.0, 15.0])
def test_optimal_mode_with_a_jerk_limit(jerk: float) -> None:
    pts = [[0.8, 0.0], [1.1, 0.6], [0.4, 1.0]]
    start = StartState((0.0, 0.0), 2.0, 0.0)
    opts = PlanOptions(mode="optimal", wheel_jerk_max=jerk)
    traj = PLANNER.plan(start, pts, opts)
    check_limits(traj)
    end, _, travelled = integrate_unicycle(traj)
    assert np.hypot(*(end - pts[-1])) <= 1e-3 * travelled
    smp = traj.sample_uniform(4000.0)
    wheel_jerk = np.gradient(smp.qdd, smp.t, axis=0)
    bounds = np.append(traj.segment_start_times, traj.duration)
    near = np.min(np.abs(smp.t[:, None] - bounds[None, :]), axis=1) < 2e-3
    kinds = np.array([traj.segments[k].geometry.kind for k in smp.segment])
    assert np.max(np.abs(wheel_jerk[~near & (kinds != "bezier5")])) <= jerk * 1.01
    # Wheel accelerations continuous on the curves too (constant speed there).
    on_curve = ~near & (kinds == "bezier5")
    pairs = on_curve[1:] & on_curve[:-1] & (smp.segment[1:] == smp.segment[:-1])
    step = np.max(np.abs(np.diff(smp.qdd, axis=0))[pairs])
    assert step < 0.01 * np.max(np.abs(smp.qdd))
    paper = PLANNER.plan(start, pts, PlanOptions(wheel_jerk_max=jerk))
    free = PLANNER.plan(start, pts, OPT)
    assert free.duration < traj.duration < paper.duration
    # Replanning from a moving state keeps position and speed.
    t = 0.4 * traj.duration
    new = PLANNER.replan(traj, t, [[0.0, 1.2]], opts, append=True)
    check_limits(new)
    a, b = traj.sample(t), new.sample(0.0)
    assert np.hypot(a.x[0] - b.x[0], a.y[0] - b.y[0]) < 1e-9
    np.testing.assert_allclose(a.qd, b.qd, atol=1e-9)


def test_optimal_mode_with_a_jerk_limit_beats_paper_mode_with_it() -> None:
    """Same geometry and curve speeds as paper mode with the limit; every line's ramps follow
    the speed-dependent bounds instead of their worst case, so never slower."""
    for seed in range(6):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(1, 4))
        turns = list(rng.uniform(10.0, 170.0, n) * rng.choice([-1.0, 1.0], n))
        pts = polyline_from_turns(turns, list(rng.uniform(0.2, 2.0, n + 1)))
        for jerk in (200.0, 40.0):
            paper = PLANNER.plan(StartState(), pts[1:], PlanOptions(wheel_jerk_max=jerk))
            opt = PLANNER.plan(StartState(), pts[1:],
                               PlanOptions(mode="optimal", wheel_jerk_max=jerk))
            assert [s.geometry.to_dict() for s in opt.segments] == [
                s.geometry.to_dict() for s in paper.segments]
            assert opt.duration < paper.duration
            check_limits(opt)
