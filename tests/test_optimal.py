"""Optimal timing mode (planner/optimal.py): limits, end state, nearness to the exact
reference solver, T_opt <= T_paper, replanning, the r back-off and the paper's Fig. 18 line.

Limits are checked as for paper mode (tests/test_timing.py: check_limits recomputes the torques
from finite-difference wheel accelerations of the sampled wheel speeds).
"""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import resources

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_timing import MODEL, PLANNER, ROBOT, chain_points, check_limits, integrate_unicycle

from planner import Planner, PlanOptions, StartState, Trajectory
from planner.optimal import RetimeCache, reference_time, retime
from planner.path import Bezier5, Line
from planner.profile import PhaseProfile
from planner.scenario import run_scenario
from planner.trajectory import TimedSegment, chain_segments

OPT = PlanOptions(mode="optimal")
RATIO = 1.01  # goal: T_opt / T_ref <= 1.01


def load_case(name: str) -> dict:
    text = (resources.files("services") / "scenarios" / f"case_{name}.json").read_text("utf-8")
    return json.loads(text)


def t_ref(traj: Trajectory) -> float:
    v0 = float(traj.sample(0.0).v[0])
    v1 = float(traj.sample(traj.duration).v[0])
    return reference_time(traj.model, traj.segments, v0, v1)


def geometry(segments) -> list[dict]:
    return [s.geometry.to_dict() for s in segments]


def seeded_chain(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 4))
    turns = list(rng.uniform(10.0, 170.0, n) * rng.choice([-1.0, 1.0], n))
    lengths = list(rng.uniform(0.2, 2.0, n + 1))
    return chain_points(turns, lengths)


turn_lists = st.lists(
    st.tuples(st.floats(5, 175), st.booleans()).map(lambda t: t[0] if t[1] else -t[0]),
    min_size=0,
    max_size=3,
)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(turns=turn_lists, data=st.data(), moving=st.booleans(), start_yaw=st.floats(-3.1, 3.1))
def test_random_chains_obey_limits_reach_the_goal_and_beat_paper(
    turns, data, moving, start_yaw
) -> None:
    lengths = data.draw(
        st.lists(st.floats(0.05, 3.0), min_size=len(turns) + 1, max_size=len(turns) + 1)
    )
    pts = chain_points(turns, lengths, start_yaw)
    if moving:
        speed = data.draw(st.floats(0.01, ROBOT.linear_speed_max))
        stop = speed**2 / (2 * PLANNER.line_limits.decel(0.0))
        if lengths[0] < stop + 0.01:
            pts[1:] += (stop + 0.01 - lengths[0]) * np.array(
                [math.cos(start_yaw), math.sin(start_yaw)]
            )
        start = StartState((0.0, 0.0), start_yaw, speed)
    else:
        start = StartState((0.0, 0.0), data.draw(st.floats(-3.1, 3.1)), 0.0)
    paper = PLANNER.plan(start, pts[1:])
    traj = PLANNER.plan(start, pts[1:], OPT)
    assert traj.mode == "optimal"
    check_limits(traj)
    end, _, travelled = integrate_unicycle(traj)
    assert np.hypot(*(end - pts[-1])) <= 1e-3 * max(travelled, 1.0)
    last = traj.sample(traj.duration)
    assert abs(last.v[0]) < 1e-9 and abs(last.omega[0]) < 1e-9
    assert traj.sample(0.0).v[0] == pytest.approx(start.speed, abs=1e-9)
    assert traj.duration <= paper.duration * (1 + 1e-9)
    # same path: the geometry is the paper fold's
    assert geometry(traj.segments) == geometry(paper.segments)


@pytest.mark.parametrize("name", ["I", "II", "III"])
def test_cases_within_one_percent_of_the_reference(name: str) -> None:
    doc = load_case(name)
    opt = run_scenario(ROBOT, doc, PlanOptions(mode="optimal", m=3))
    paper = run_scenario(ROBOT, doc, PlanOptions(mode="paper", m=3))
    check_limits(opt)
    ratio = opt.duration / t_ref(opt)
    assert 1.0 - 1e-4 <= ratio <= RATIO, ratio
    assert opt.duration < paper.duration
    assert opt.metrics().rbar_p >= 0.95
    end, _, travelled = integrate_unicycle(opt)
    goal = doc["waypoints"][-1]["points"][-1]
    assert np.hypot(*(end - goal)) <= 1e-3 * travelled


@pytest.mark.parametrize("seed", [0, 3, 7, 11, 19])
def test_seeded_chains_within_one_percent_of_the_reference(seed: int) -> None:
    pts = seeded_chain(seed)
    opt = PLANNER.plan(StartState(), pts[1:], OPT)
    paper = PLANNER.plan(StartState(), pts[1:])
    ratio = opt.duration / t_ref(opt)
    assert 1.0 - 1e-4 <= ratio <= RATIO, ratio
    assert opt.duration <= paper.duration
    assert opt.metrics().rbar_p >= 0.95
    check_limits(opt)


def test_replan_from_a_moving_state_is_continuous() -> None:
    first = PLANNER.plan(StartState(), [[0.5, 0.0]], OPT)
    t = 0.3
    second = PLANNER.replan(first, t, [[0.5, 0.0], [0.8, 0.4]], OPT)
    a, b = first.sample(t), second.sample(0.0)
    np.testing.assert_allclose(b.qd, a.qd, atol=1e-9)
    assert (b.x[0], b.y[0]) == pytest.approx((a.x[0], a.y[0]), abs=1e-12)
    assert second.segment_kinds() == ["line", "bezier5", "line"]
    check_limits(second)
    # a way-point arriving mid-curve: the committed curve is finished on its own profile
    curve = second.segments[1]
    tc = 0.5 * (curve.t_start + curve.t_end)
    third = PLANNER.replan(second, tc, [[0.2, 0.9]], OPT)
    assert third.segments[0].geometry is curve.geometry
    np.testing.assert_allclose(third.sample(0.0).qd, second.sample(tc).qd, atol=1e-9)
    check_limits(third)
    end, _, travelled = integrate_unicycle(third)
    assert np.hypot(*(end - [0.2, 0.9])) <= 1e-3 * travelled


def test_moving_start_and_r_backoff_in_optimal_mode() -> None:
    v = ROBOT.linear_speed_max
    start = StartState((0.0, 0.0), 0.0, v)
    opts = PlanOptions(mode="optimal", r=0.1)
    traj = PLANNER.plan(start, [[0.12, 0.0], [0.12, 0.5]], opts)
    paper = PLANNER.plan(start, [[0.12, 0.0], [0.12, 0.5]], PlanOptions(r=0.1))
    info = traj.info["corners"][0]
    assert info["backoffs"] >= 1 and info["r"] < 0.1
    assert traj.sample(0.0).v[0] == pytest.approx(v)
    assert traj.duration <= paper.duration
    check_limits(traj)


@pytest.mark.parametrize("v_final", [0.0, 0.05, 0.2])
@pytest.mark.parametrize("final_heading", [None, math.pi / 2])
def test_final_speed_and_heading(v_final: float, final_heading: float | None) -> None:
    opts = PlanOptions(mode="optimal", v_final=v_final, final_heading=final_heading)
    traj = PLANNER.plan(StartState((0.0, 0.0), 0.0, 0.0), [[1.0, 0.0], [1.5, 1.0]], opts)
    check_limits(traj)
    last = traj.sample(traj.duration)
    assert last.v[0] == pytest.approx(v_final, abs=1e-9)
    end, yaw_end, travelled = integrate_unicycle(traj)
    assert np.hypot(*(end - [1.5, 1.0])) <= 1e-3 * travelled
    if final_heading is not None:
        assert abs(math.remainder(yaw_end - final_heading, 2 * math.pi)) < 1e-3


def test_pivot_and_rest_rotation_are_retimed() -> None:
    traj = PLANNER.plan(StartState((0.0, 0.0), math.pi, 0.0), [[1.0, 0.0], [0.0, 0.01]], OPT)
    paper = PLANNER.plan(StartState((0.0, 0.0), math.pi, 0.0), [[1.0, 0.0], [0.0, 0.01]])
    assert traj.segment_kinds().count("rotation") == 2
    assert traj.duration < paper.duration
    check_limits(traj)


def test_tight_corner_through_zero_effective_inertia() -> None:
    """A 150 deg corner with r = 0.03 m: kappa passes 10.6 1/m, where m_1(s) = 0.  Built by
    hand (the fold may prefer stop-and-rotate for it) and retimed from rest to rest."""
    turn = math.radians(150.0)
    p = np.array([0.5, 0.0])
    q = p + 0.5 * np.array([math.cos(turn), math.sin(turn)])
    r = 0.03
    ji, jj = p - [r, 0.0], p + r * (q - p) / np.hypot(*(q - p))
    curve = Bezier5.corner(ji, p, jj, 3)
    kappa = np.abs(curve.curvature(np.linspace(0, 1, 2001)))
    assert kappa.min() < 10.6 < kappa.max()
    empty = PhaseProfile.from_phases(0.0, 0.0, [])
    geos = [Line((0.0, 0.0), tuple(ji)), curve, Line(tuple(jj), tuple(q))]
    segs = [TimedSegment(g, empty, 0.0, k) for k, g in enumerate(geos)]
    new = retime(MODEL, segs, 0.0, 0.0)
    assert all(s.profile is not empty and s.duration > 0.0 for s in new)  # no fallback
    traj = Trajectory(ROBOT, chain_segments(new), np.array([p, q]), "optimal", model=MODEL)
    check_limits(traj)
    assert traj.duration / t_ref(traj) <= RATIO
    end, _, travelled = integrate_unicycle(traj)
    assert np.hypot(*(end - q)) <= 1e-3 * travelled


def test_fig18_tvp_versus_optimum_on_a_line() -> None:
    """Paper Fig. 18: on a ~0.7 m line the TVP is 13.7 % slower than the optimum.  With the
    default robot (speed and torque limits, friction taking 3/4 of the torque at top speed)
    this gives T_TVP / T_opt - 1 = 12.9 % here; torque-saturated ramps are exponential."""
    tvp = PLANNER.plan(StartState(), [[0.7, 0.0]])
    opt = PLANNER.plan(StartState(), [[0.7, 0.0]], OPT)
    gain = tvp.duration / opt.duration - 1.0
    assert 0.11 < gain < 0.15, gain
    assert opt.duration / t_ref(opt) <= 1.002
    # torque-limited only (qd_max huge): the optimum saturates the torque all the time
    fast = dataclasses.replace(ROBOT, wheel_speed_max=(1e3, 1e3))
    line = Planner(fast).plan(StartState(), [[0.7, 0.0]], OPT)
    assert line.metrics().rbar_tau >= 0.99
    assert line.duration / t_ref(line) <= 1.005
    smp = line.sample_uniform(4000.0)
    tau = line.model.inverse_dynamics(smp.qd, np.gradient(smp.qd, smp.t, axis=0))
    assert np.max(np.abs(tau) / line.model.tau_max) <= 1 + 1e-3


def test_retime_keeps_geometry_and_falls_back_to_paper() -> None:
    paper = PLANNER.plan(StartState(), [[0.5, 0.0], [0.8, 0.4]])
    segs = list(paper.segments)
    new = retime(MODEL, segs, 0.0, 0.0)
    assert all(a.geometry is b.geometry for a, b in zip(new, segs, strict=True))
    assert [s.target for s in new] == [s.target for s in segs]
    assert sum(s.duration for s in new) < paper.duration
    for s in new:
        assert s.profile.s[0] == pytest.approx(0.0, abs=1e-12)
        assert s.profile.s_end == pytest.approx(1.0, abs=1e-9)
    # an impossible start speed (cannot brake for the corner): the paper's segments come back
    assert retime(MODEL, segs, 10.0, 0.0) == segs


def test_paper_mode_does_not_call_the_retiming(monkeypatch: pytest.MonkeyPatch) -> None:
    import planner.api

    def boom(*args, **kwargs):
        raise AssertionError("retime called in paper mode")

    monkeypatch.setattr(planner.api, "retime", boom)
    traj = PLANNER.plan(StartState(), [[0.5, 0.0], [0.8, 0.4]])
    assert traj.mode == "paper"
    with pytest.raises(AssertionError, match="paper mode"):
        PLANNER.plan(StartState(), [[0.5, 0.0], [0.8, 0.4]], OPT)


def test_schema_round_trip_and_stop() -> None:
    traj = PLANNER.plan(StartState((0.0, 0.0), 1.0, 0.0), [[1.0, 0.0], [1.0, 1.0]], OPT)
    back = Trajectory.from_json(traj.to_json())
    assert back.mode == "optimal"
    t = np.linspace(0, traj.duration, 77)
    np.testing.assert_array_equal(back.sample(t).qd, traj.sample(t).qd)
    curve = traj.segments[2]
    for ts in (1.0, 0.5 * (curve.t_start + curve.t_end)):
        halt = PLANNER.stop(traj, ts)
        np.testing.assert_allclose(halt.sample(0.0).qd, traj.sample(ts).qd, atol=1e-9)
        assert halt.sample(halt.duration).v[0] == pytest.approx(0.0, abs=1e-12)
        check_limits(halt)


def test_caches_do_not_change_the_result() -> None:
    """The curve cache is keyed by the curve's shape: a rotated and shifted copy of a route
    gets the same timing, and so does a cold start."""
    pts = np.array([[0.0, 0.0], [0.6, 0.0], [0.9, 0.5], [0.4, 1.0]])
    a = PLANNER.plan(StartState(), pts[1:], OPT)
    ang = 0.7
    rot = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
    moved = pts @ rot.T + [3.0, -2.0]
    b = PLANNER.plan(StartState(tuple(moved[0]), ang, 0.0), moved[1:], OPT)
    PLANNER.retime_cache.clear()
    c = PLANNER.plan(StartState(), pts[1:], OPT)
    fresh = Planner(PLANNER.robot).plan(StartState(), pts[1:], OPT)
    assert b.duration == pytest.approx(a.duration, rel=1e-9)
    assert c.duration == a.duration
    assert fresh.duration == a.duration


def test_cache_of_another_robot_is_refused() -> None:
    other = Planner(dataclasses.replace(ROBOT, chassis_mass=2.0 * ROBOT.chassis_mass))
    traj = PLANNER.plan(StartState(), [[0.5, 0.0]])
    with pytest.raises(ValueError, match="another robot"):
        retime(PLANNER.model, traj.segments, 0.0, 0.0, cache=RetimeCache(other.model))
