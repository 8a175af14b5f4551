"""Optimal timing mode (planner/optimal.py): limits, end state, nearness to the exact
reference solver, T_opt <= T_paper, replanning, the r back-off and the paper's Fig. 18 line.

Limits are checked as for paper mode (tests/test_timing.py: check_limits recomputes the torques
from finite-difference wheel accelerations of the sampled wheel speeds).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_timing import MODEL, PLANNER, ROBOT, chain_points, check_limits, integrate_unicycle

from twr.planner import Planner, PlanOptions, StartState, Trajectory
from twr.planner.algorithm1 import COMPARE_PIVOT
from twr.planner.optimal import RetimeCache, reference_time, retime
from twr.planner.path import Bezier5, Line
from twr.planner.profile import PhaseProfile
from twr.planner.scenario import load_case, run_scenario
from twr.planner.timed_segment import TimedSegment, chain_segments

OPT = PlanOptions(mode="optimal")
RATIO = 1.01  # goal: T_opt / T_ref <= 1.01




def t_ref(traj: Trajectory) -> float:
    v0 = float(traj.sample(0.0).v[0])
    v1 = float(traj.sample(traj.duration).v[0])
    return reference_time(traj.model, traj.segments, v0, v1)


def geometry(segments) -> list[dict]:
    return [s.geometry.to_dict() for s in segments]


def same_path(traj: Trajectory, paper: Trajectory) -> None:
    """The optimal plan's path is the paper fold's: the same corners, the same geometry.
    One exception, by design: a turn sharper than 90 degrees takes the faster of its curve
    and a stop-and-turn, each mode timing the curve at its own constant speed (eq. 24 on the
    paper's splines, or on the retiming's sub-samples: they differ in the fourth digit), so
    at a near tie the two modes can choose differently; the paths agree up to that corner."""
    ours, theirs = traj.info["corners"], paper.info["corners"]
    kinds = [(c["index"], c["type"]) for c in ours]
    if kinds == [(c["index"], c["type"]) for c in theirs]:
        assert geometry(traj.segments) == geometry(paper.segments)
        return
    a, b = next((a, b) for a, b in zip(ours, theirs, strict=True) if a["type"] != b["type"])
    k = a["index"]
    assert b["index"] == k
    assert abs(a["turn"] if a["type"] == "pivot" else b["turn"]) > COMPARE_PIVOT
    before = [s for s in traj.segments if s.target < k]
    assert geometry(before) == geometry([s for s in paper.segments if s.target < k])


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
    same_path(traj, paper)


def test_a_sharp_turn_at_a_near_tie_goes_each_modes_faster_way() -> None:
    """A 148-degree corner between two 1 m lines, from rest (found by the test above): the
    curve and the stop-and-turn take 12.85 s to the goal either way, within 1 ms.  Paper
    mode times the curve at its spline speed and keeps the curve; optimal mode's fold, at its
    own (0.03 % lower) speed, stops and turns.  Both plans hold the limits and reach the goal,
    and the optimal one is the faster."""
    pts = chain_points([-147.71875], [1.0, 1.0])
    start = StartState((0.0, 0.0), 0.0, 0.0)
    paper = PLANNER.plan(start, pts[1:])
    traj = PLANNER.plan(start, pts[1:], OPT)
    assert [c["type"] for c in paper.info["corners"]] == ["curve"]
    assert [c["type"] for c in traj.info["corners"]] == ["pivot"]
    same_path(traj, paper)
    check_limits(traj)
    end, _, _ = integrate_unicycle(traj)
    assert np.hypot(*(end - pts[-1])) <= 1e-3
    assert traj.duration < paper.duration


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
    import twr.planner.timing_laws

    def boom(*args, **kwargs):
        raise AssertionError("retime called in paper mode")

    monkeypatch.setattr(twr.planner.timing_laws, "retime_traced", boom)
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


# ---------------------------------------------------------------------- pass internals
def _step(row: list[float], x2: float, h: float, forward: bool) -> float:
    """One pass step from q = x2 at the interval's known node, written out from the
    _Tables docstring: explicit bounds at the known node, quadratics at the unknown one."""
    T0, B0, C0, T1, B1, C1, a0, a1, b0, b1, k0, k1, t0, t1 = row
    x = math.sqrt(x2)
    if forward:
        out = x2 + 2.0 * h * min(T0 - B0 * x2 - C0 * x, T1 - B1 * x2 - C1 * x)
    else:
        out = x2 - 2.0 * h * max(-T0 - B0 * x2 - C0 * x, -T1 - B1 * x2 - C1 * x)
    for a, b, k, t in ((a0, b0, k0, t0), (a1, b1, k1, t1)):
        cc = t + k * x2
        d = b * b + 4.0 * a * cc
        if d >= 0.0 and b + math.sqrt(d) > 0.0:
            out = min(out, (2.0 * cc / (b + math.sqrt(d))) ** 2)
    return out


def _corner(turn_deg: float, r: float) -> Bezier5:
    turn = math.radians(turn_deg)
    return Bezier5.corner((-r, 0.0), (0.0, 0.0), (r * math.cos(turn), r * math.sin(turn)), 3)


@pytest.mark.parametrize("turn_deg, r", [(30.0, 0.1), (90.0, 0.1), (150.0, 0.03), (-120.0, 0.05)])
def test_passes_agree_with_plain_steps(turn_deg: float, r: float) -> None:
    """The passes, which keep the steps from the cap in the (cached) tables and reuse them,
    give what a plain step-by-step pass gives, the first time and again (150 deg, r = 3 cm
    crosses zero effective inertia)."""
    from twr.planner import optimal as po

    st = po.DEFAULT_SETTINGS
    tau = MODEL.tau_max * (1.0 - st.torque_margin)
    from twr.planner import optimal_kernels as kernels

    cv, tb = RetimeCache(MODEL).curve(_corner(turn_deg, r), tau, st)
    cap, h = cv.cap.tolist(), cv.h.tolist()
    n = len(cap)
    fwd, bwd = kernels.table_rows(cv.m, cv.b, cv.c, cv.sing, cv.h, tb.tau, np.arange(n - 1))
    for q_end, q0 in ((0.0, 0.0), (0.3 * cap[-1], 0.5 * cap[0]), (cap[-1], cap[0])):
        plain_b = [0.0] * n
        plain_b[-1] = min(q_end, cap[-1])
        for k in range(n - 2, -1, -1):
            plain_b[k] = max(0.0, min(cap[k], _step(bwd[k], plain_b[k + 1], h[k], False)))
        plain_f = [min(q0, plain_b[0])] + [0.0] * (n - 1)
        for k in range(n - 1):
            plain_f[k + 1] = max(0.0, min(plain_b[k + 1],
                                          _step(fwd[k], plain_f[k], h[k], True)))
        for _ in range(2):  # the second time from the kept steps
            qb = po._backward(cv, tb, q_end, cv.cap.copy())
            np.testing.assert_allclose(qb, plain_b, rtol=1e-13, atol=0.0)
            np.testing.assert_allclose(po._forward(cv, tb, plain_f[0], qb, cv.cap.copy()),
                                       plain_f, rtol=1e-13, atol=0.0)
    kept = [k for k in range(n - 1) if not math.isnan(tb.bcap[k])]
    assert len(kept) > n // 2  # most backward steps start on the cap
    for k in kept:
        assert tb.bcap[k] == pytest.approx(_step(bwd[k], cap[k + 1], h[k], False), rel=1e-14)
    for k in range(n - 1):
        if not math.isnan(tb.fcap[k]):
            assert tb.fcap[k] == pytest.approx(_step(fwd[k], cap[k], h[k], True), rel=1e-14)


def test_curve_grid_halves_the_end_intervals() -> None:
    from twr.planner import optimal as po

    curve = _corner(70.0, 0.1)
    plain = po._curve_grid(curve, dataclasses.replace(po.DEFAULT_SETTINGS, end_splits=0))
    s = po._curve_grid(curve, po.DEFAULT_SETTINGS)
    assert s.size == plain.size + 4 and s[0] == 0.0 and s[-1] == 1.0
    assert np.all(np.diff(s) > 0.0)
    np.testing.assert_allclose(s[[2, 4, -5, -3]], plain[[1, 2, -3, -2]])
    np.testing.assert_allclose(np.diff(s)[:4], np.repeat(np.diff(plain)[:2] / 2, 2))


@pytest.mark.parametrize("turn_deg", [30.0, 68.0, 100.0, -45.0])
def test_plain_corners_need_no_repair_round(turn_deg: float, monkeypatch) -> None:
    """With the curve's end intervals halved, the interior torque check passes at the first
    try on corners of moderate turn (the repair loop remains for sharp ones)."""
    from twr.planner import optimal as po

    rounds = []
    real = po._forward_chain
    monkeypatch.setattr(po, "_forward_chain", lambda *a: rounds.append(1) or real(*a))
    pts = chain_points([turn_deg], [1.0, 0.8])
    traj = Planner(ROBOT).plan(StartState(), pts[1:], OPT)
    assert traj.segment_kinds().count("bezier5") == 1 and len(rounds) == 1
    check_limits(traj)


@pytest.mark.parametrize("angle", [2.1, -0.4, math.pi])
def test_rotation_in_angular_units_matches_its_own_parametrisation(angle: float) -> None:
    """The cached unit rotation over |angle| rad gives the rotation's own profile."""
    from twr.planner import optimal as po
    from twr.planner.path import Rotation

    st = po.DEFAULT_SETTINGS
    tau = MODEL.tau_max * (1.0 - st.torque_margin)
    rot = Rotation((0.3, -0.2), 0.5, angle)
    own = po._const_segment(MODEL, rot, tau, st)
    unit = RetimeCache(MODEL).rotation(rot, tau, st)
    a, _ = po._const_profile(own, 0.0, 0.0)  # (rest to rest)
    b, _ = po._const_profile(unit, 0.0, 0.0)
    assert b.duration == pytest.approx(a.duration, rel=1e-12)
    ts = np.linspace(0.0, a.duration, 50)
    for got, want in zip(b.evaluate(ts), a.evaluate(ts), strict=True):  # s, sd, sdd
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("length", [0.02, 0.05, 0.1, 0.6])
def test_line_ramps_meet_where_searchsorted_finds_it(length: float) -> None:
    """Where a line's acceleration and braking staircases meet, its profile's last
    acceleration node and first braking node (found by bisection, the difference of the
    ramps evaluated at the probed nodes only) are np.searchsorted's over the whole arrays of
    differences (np.interp); and the profile runs along the acceleration ramp up to there."""
    from twr.planner import optimal as po
    from twr.planner import optimal_kernels as kernels

    st_ = po.DEFAULT_SETTINGS
    tau = MODEL.tau_max * (1.0 - st_.torque_margin)
    seg = RetimeCache(MODEL).line(Line((0.0, 0.0), (length, 0.0)), tau, st_)
    up, down, qtop = seg.up, seg.down, seg.top**2
    crossed = 0
    for v0, v_b in np.random.default_rng(7).uniform(0.0, seg.top, (25, 2)).tolist():
        bd, bq = kernels._ramp(down.v, down.g, down.q, down.dist, seg.k, seg.top, v_b, False)
        sa, qa = kernels._ramp(up.v, up.g, up.q, up.dist, seg.k, seg.top, v0, True)
        sb, qb = length - bd[::-1], bq[::-1].copy()
        diff_a = qa - np.interp(sa, sb, qb, left=qtop, right=qb[-1])
        diff_b = np.interp(sb, sa, qa, left=qa[0], right=qtop) - qb
        ia = kernels._leading(sa, qa, sb, qb, qtop, qb[-1], False)
        jb = kernels._leading(sb, qb, sa, qa, qa[0], qtop, True)
        assert ia == np.searchsorted(diff_a, 0.0, "right")
        assert jb == np.searchsorted(diff_b, 0.0, "left")
        if sa[-1] <= sb[0] or not (1 < ia < sa.size and 0 < jb < sb.size):
            continue  # (both ramps reach the top speed, or they meet at a ramp's end)
        crossed += 1
        prof, _ = po._const_profile(seg, v0, v_b)
        np.testing.assert_allclose(prof.s[:ia] * length, sa[:ia], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(prof.sd[:ia] ** 2 * length**2, qa[:ia], rtol=1e-9)
    assert crossed or length > 0.5  # (a short line's ramps meet: lines of 0.6 m cruise)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.one_of(st.just(0.0), st.floats(1e-6, 1.0)), st.floats(-2.0, 2.0),
                       st.floats(-5.0, 5.0)), min_size=1, max_size=8),
    st.floats(0.0, 1.0),
)
def test_truncated_profile_is_the_rest_of_the_motion(phases, frac) -> None:
    """A profile cut at t_from moves as the original from t_from on (s, sd, sdd), also when
    the cut is on a phase boundary or at the end."""
    prof = PhaseProfile.from_phases(0.2, 0.4, phases)
    cuts = [frac * prof.duration, prof.duration, *prof.t[1:-1].tolist()]
    for t_from in cuts:
        rest = prof.truncated(t_from)
        assert rest.duration == pytest.approx(prof.duration - t_from, abs=1e-12)
        ts = np.linspace(0.0, rest.duration, 25)
        for a, b in list(zip(rest.evaluate(ts), prof.evaluate(ts + t_from), strict=True))[:2]:
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)  # s, sd
        if rest.duration > 0.0:  # (an empty rest, cut at the end, has no acceleration)
            mid = 0.5 * (rest.t[1:] + rest.t[:-1])  # sdd steps at phase boundaries
            np.testing.assert_allclose(rest.evaluate(mid)[2], prof.evaluate(mid + t_from)[2],
                                       rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("turn_deg, r", [(140.0, 0.1), (120.0, 0.02)])
def test_caps_where_effective_inertia_changes_sign(turn_deg: float, r: float,
                                                   monkeypatch) -> None:
    """Across an interval where a wheel's m_i(s) changes sign, both node caps are at most
    that wheel's sdd = 0 limit (eq. 24 at the interval's sub-samples, the MVC at m_i = 0),
    which spares the repair round that found the conflict before; limits still hold."""
    from twr.planner import optimal as po
    from twr.planner.curve_speed import first_violation_speed

    st = po.DEFAULT_SETTINGS
    tau = MODEL.tau_max * (1.0 - st.torque_margin)
    turn = math.radians(turn_deg)
    p = np.array([0.6, 0.0])
    q = p + 0.6 * np.array([math.cos(turn), math.sin(turn)])
    ji, jj = p - [r, 0.0], p + r * (q - p) / np.hypot(*(q - p))
    curve = Bezier5.corner(ji, p, jj, 3)
    cv = po._curve(MODEL, curve, tau, st)
    k, i = np.nonzero(cv.m[:-1] * cv.m[1:] < 0.0)
    assert k.size >= 1  # the corner crosses zero effective inertia
    # fine_*: (sub-sample, interval, wheel)
    static = first_violation_speed(cv.fine_b, cv.fine_c, tau)[:, k, i].min(axis=0)
    assert np.all(cv.cap[k] <= static**2 * (1 + 1e-12))
    assert np.all(cv.cap[k + 1] <= static**2 * (1 + 1e-12))
    rounds = []
    real = po._forward_chain
    monkeypatch.setattr(po, "_forward_chain", lambda *a: rounds.append(1) or real(*a))
    empty = PhaseProfile.from_phases(0.0, 0.0, [])
    geos = [Line((0.0, 0.0), tuple(ji)), curve, Line(tuple(jj), tuple(q))]
    new = retime(MODEL, [TimedSegment(g, empty, 0.0, n) for n, g in enumerate(geos)], 0.0, 0.0)
    assert len(rounds) == 1 and all(s.profile is not empty for s in new)
    traj = Trajectory(ROBOT, chain_segments(new), np.array([p, q]), "optimal", model=MODEL)
    check_limits(traj)
    assert traj.duration / t_ref(traj) <= RATIO


# ---------------------------------------------------------------------- compiled kernels
@pytest.mark.parametrize("turn_deg, r", [(35.0, 0.1), (120.0, 0.02), (-150.0, 0.05)])
def test_compiled_curve_terms_match_the_vectorised_model(turn_deg: float, r: float) -> None:
    """planner/optimal_kernels.py's loops against the model's vectorised functions
    (Bezier5.zeta, DiffDriveModel.path_terms, first_violation_speed, torque_mvc)."""
    from twr.planner import optimal as po
    from twr.planner.curve_speed import first_violation_speed
    from twr.planner.reference import speed_mvc, torque_mvc

    st = po.DEFAULT_SETTINGS
    tau = MODEL.tau_max * (1.0 - st.torque_margin)
    curve = _corner(turn_deg, r)
    cv = po._curve(MODEL, curve, tau, st)
    f = st.fine
    sf = np.append((cv.s[:-1, None] + cv.h[:, None] * (np.arange(f) / f)).ravel(), 1.0)
    z1, z2 = curve.zeta(sf)
    w, m, b, c = MODEL.path_terms(z1, z2)
    for got, want in ((cv.m, m[::f]), (cv.b, b[::f]), (cv.c, c[::f])):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    idx = np.arange(0, sf.size - 1, f)[None, :] + np.arange(f + 1)[:, None]  # (f+1, N-1)
    np.testing.assert_allclose(cv.fine_b, b[idx], rtol=1e-12, atol=1e-12 * np.abs(b).max())
    assert cv.scale0 == pytest.approx(z1[0, 0], rel=1e-12)
    assert cv.scale1 == pytest.approx(z1[-1, 0], rel=1e-12)
    # caps: below the torque MVC (lowered by mvc_margin) and the speed limit at the nodes
    mvc = ((1.0 - st.mvc_margin) * torque_mvc(cv.m, cv.b, cv.c, tau)) ** 2
    assert np.all(cv.cap <= mvc * (1 + 1e-12))
    assert np.all(cv.cap <= speed_mvc(w[::f], MODEL.qd_max) ** 2 * (1 + 1e-12))
    assert cv.cap.min() > 0.0
    fv = first_violation_speed(b, c, tau).min(axis=1)
    assert cv.speed.sd_dyn == pytest.approx(fv.min(), rel=1e-12)
    assert cv.speed.sd_boundary == pytest.approx(min(fv[0], fv[-1]), rel=1e-12)
    assert cv.speed.sd <= math.sqrt(cv.cap.min()) * (1 + 1e-12)


def test_kernels_are_compiled_once() -> None:
    """Every call site passes the kernels the same argument types: a second signature would
    be compiled in the middle of a plan (seconds, the first time)."""
    from twr.planner import fold_kernels
    from twr.planner import optimal_kernels as kernels

    planner = Planner(ROBOT)
    for pts in ([[0.5, 0.0], [0.5, 0.5]], [[0.6, 0.0], [0.1, 0.05], [0.3, 0.6]],
                [[0.4, 0.0], [0.4, -0.4], [-0.2, -0.4]]):
        traj = planner.plan(StartState(), pts, OPT)
        planner.replan(traj, 0.4 * traj.duration, [[1.0, 1.0]], OPT, append=True)
        planner.plan(StartState(), pts)  # (paper mode: its curve speeds' limits)
    # (curve_terms, curve_grid and power_basis are compiled inside curve_entry, a new curve's
    # one call; forward_pass, grid_profile and torque_ratio inside curve_forward,
    # backward_pass inside curve_backward; the line staircases and line_profile inside
    # line_brake and const_profile; paper mode's knots, splines and check inside curve_speed;
    # entry_views and block_views where a repair or a singular curve reads a curve's
    # coefficients or limits; the fold's corner_at in every mode.)
    names = ("curve_backward", "curve_entry", "curve_forward", "curve_shape", "line_brake",
             "const_profile", "curve_speed", "entry_views", "block_views")
    kernel = [getattr(kernels, name) for name in names] + [fold_kernels.corner_at]
    names += ("corner_at",)
    if not hasattr(kernel[0], "signatures"):
        pytest.skip("numba is not installed: the kernels run as plain Python")
    assert {n: len(k.signatures) for n, k in zip(names, kernel, strict=True)} == dict.fromkeys(
        names, 1
    )


# A rest start whose optimal retiming stalls (found by a random search: about 0.5 % of
# random optimal plans); the fold's own timing is kept and the plan must say so.
FALLBACK_POINTS = [[-0.49, -0.08], [-1.31, 0.42], [-0.58, 1.01], [-1.46, 0.67]]
FALLBACK_OPTIONS = PlanOptions(mode="optimal", m=7)


def test_optimal_fallback_is_reported_in_the_trajectory() -> None:
    traj = PLANNER.plan(StartState((0.0, 0.0), 0.0, 0.0), FALLBACK_POINTS, FALLBACK_OPTIONS)
    assert traj.mode == "optimal"  # what was asked for ...
    assert traj.info["mode_used"] == "paper"  # ... and what it got
    assert "no feasible optimal retiming" in traj.info["fallback"]
    check_limits(traj)  # the fold's timing is feasible
    doc = traj.to_dict(sample_rate=None)
    assert doc["info"]["mode_used"] == "paper" and doc["info"]["fallback"]
    assert Trajectory.from_json(traj.to_json()).info["fallback"] == traj.info["fallback"]
    # Every segment kept the fold's profile: constant speed on the curves.
    for seg in traj.segments:
        if seg.geometry.kind == "bezier5":
            assert np.all(seg.profile.sdd == 0.0)


def test_no_fallback_is_reported_where_there_is_none() -> None:
    for options in (OPT, PlanOptions(mode="paper"), PlanOptions(mode="optimal", m=7)):
        traj = PLANNER.plan(StartState(), [[0.5, 0.0], [0.8, 0.4]], options)
        assert traj.info["mode_used"] == options.mode and traj.info["fallback"] is None


def test_optimal_plans_pickle_without_the_planners_caches() -> None:
    """The planner service builds trajectory documents in worker processes (a pickled
    trajectory): its curves travel as what they are, not with the cache entries that
    planning left on them."""
    import pickle

    planner = Planner(ROBOT)
    traj = planner.plan(StartState(), [[0.6, 0.0], [0.6, 0.5], [1.2, 0.4]], OPT)
    curves = [s.geometry for s in traj.segments if isinstance(s.geometry, Bezier5)]
    assert curves and all("_entry" in c.__dict__ for c in curves)  # (what is left behind)
    back = pickle.loads(pickle.dumps(traj))
    t = np.linspace(0.0, traj.duration, 200)
    np.testing.assert_array_equal(back.sample(t).tau, traj.sample(t).tau)
    assert not any("_entry" in s.geometry.__dict__ for s in back.segments)


def test_packed_profiles_read_as_the_arrays_of_their_buffer() -> None:
    """Optimal mode's profiles keep the compiled profile's one array and make their views
    when read: the same phases as a profile of those arrays, read-only, the same duration,
    and pickled as a plain profile that samples the same."""
    import pickle

    from twr.planner.profile import PackedProfile

    traj = Planner(ROBOT).plan(StartState(), [[0.6, 0.0], [0.6, 0.5], [1.2, 0.4]], OPT)
    packed = [s.profile for s in traj.segments if isinstance(s.profile, PackedProfile)]
    assert len(packed) >= 3  # (lines and curves)
    for prof in packed:
        duration = prof.duration  # (from the buffer, before any view is made)
        assert "t" not in prof.__dict__
        buf, p = prof._buf, prof._p
        plain = PhaseProfile.adopt(buf[:p + 1].copy(), buf[p + 1:2 * p + 1].copy(),
                                   buf[2 * p + 1:3 * p + 1].copy(), buf[3 * p + 1:].copy())
        assert duration == plain.duration
        for name in ("t", "s", "sd", "sdd", "sddd"):
            view = getattr(prof, name)
            np.testing.assert_array_equal(view, getattr(plain, name))
            assert not view.flags.writeable
            assert getattr(prof, name) is view  # (made once)
        tau = np.linspace(-0.1, duration + 0.1, 57)
        for a, b in zip(prof.evaluate(tau), plain.evaluate(tau), strict=True):
            np.testing.assert_array_equal(a, b)
        back = pickle.loads(pickle.dumps(prof))
        assert type(back) is PhaseProfile and back.duration == duration
        for a, b in zip(back.evaluate(tau), prof.evaluate(tau), strict=True):
            np.testing.assert_array_equal(a, b)


def test_a_trajectory_does_not_keep_its_planners_cache_alive() -> None:
    """The curve cache entries left on a plan's curves name their cache by a token, not the
    cache itself: a trajectory kept after its Planner is gone holds its own curves only."""
    import gc
    import weakref

    planner = Planner(ROBOT)
    traj = planner.plan(StartState(), [[0.6, 0.0], [0.6, 0.5], [1.2, 0.4]], OPT)
    cache = weakref.ref(planner.retime_cache)
    del planner
    gc.collect()
    assert cache() is None
    assert traj.duration > 0.0
