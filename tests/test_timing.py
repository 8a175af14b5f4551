"""Paper-mode timing law: limits, end state, Algorithm 1's pieces, replanning, bad input.

Torques are recomputed from the model with finite-difference wheel accelerations of the
sampled wheel speeds, never read from the planner.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from twr.planner import (
    DiffDriveModel,
    InfeasibleError,
    ModeError,
    PathParameterError,
    Planner,
    PlanOptions,
    StartState,
    Trajectory,
    WaypointError,
    load_robot,
)
from twr.planner.curve_speed import curve_speed, first_violation_speed
from twr.planner.options import DEFAULT_R
from twr.planner.path import Bezier5
from twr.planner.robot import Reserve
from twr.planner.spline import KnotRule
from twr.planner.tvp import AccelLimits, TVPInfeasibleError, plan_tvp, tvp_time
from twr.planner.waypoints import polyline_from_turns

# The algorithms at the robot's own limits: the reserve only scales the limits plans see
# (RobotParams.for_planning), which tests/test_reserve.py checks.
ROBOT = dataclasses.replace(load_robot(), reserve=Reserve(0.0, 0.0))
MODEL = DiffDriveModel(ROBOT)
PLANNER = Planner(ROBOT)
RATE = 4000.0


def check_limits(traj: Trajectory, rate: float = RATE) -> None:
    smp = traj.sample_uniform(rate)
    qd = smp.qd
    assert np.all(np.abs(qd) <= MODEL.qd_max * (1 + 1e-6)), np.max(np.abs(qd) / MODEL.qd_max)
    t = smp.t
    qdd = np.gradient(qd, t, axis=0)
    tau = MODEL.inverse_dynamics(qd, qdd)
    ratio = np.max(np.abs(tau) / MODEL.tau_max)
    assert ratio <= 1 + 1e-3, ratio


def integrate_unicycle(traj: Trajectory, rate: float = RATE) -> tuple[np.ndarray, float, float]:
    """Pose at the end from the sampled wheel speeds alone (trapezoid on v, omega)."""
    smp = traj.sample_uniform(rate)
    twist = MODEL.twist(smp.qd)
    dt = np.diff(smp.t)
    yaw0 = smp.yaw[0]
    omega_mid = 0.5 * (twist[1:, 1] + twist[:-1, 1])
    yaw = yaw0 + np.concatenate(([0.0], np.cumsum(omega_mid * dt)))
    v_mid = 0.5 * (twist[1:, 0] + twist[:-1, 0])
    yaw_mid = 0.5 * (yaw[1:] + yaw[:-1])
    x = smp.x[0] + np.sum(v_mid * np.cos(yaw_mid) * dt)
    y = smp.y[0] + np.sum(v_mid * np.sin(yaw_mid) * dt)
    travelled = float(np.sum(np.abs(v_mid) * dt))
    return np.array([x, y]), float(yaw[-1]), travelled


def chain_points(turns: list[float], lengths: list[float], start_yaw: float = 0.0) -> np.ndarray:
    return polyline_from_turns(turns, lengths, start_yaw=start_yaw)


turn_lists = st.lists(
    st.tuples(st.floats(5, 175), st.booleans()).map(lambda t: t[0] if t[1] else -t[0]),
    min_size=0, max_size=3,
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    turns=turn_lists,
    data=st.data(),
    moving=st.booleans(),
    start_yaw=st.floats(-math.pi, math.pi),
)
def test_random_chains_obey_limits_and_reach_the_goal(turns, data, moving, start_yaw) -> None:
    lengths = data.draw(st.lists(st.floats(0.05, 3.0), min_size=len(turns) + 1,
                                 max_size=len(turns) + 1))
    pts = chain_points(turns, lengths, start_yaw)
    if moving:
        speed = data.draw(st.floats(0.01, ROBOT.linear_speed_max))
        # Moving along the first line: the first point must be far enough to stop for it.
        stop = speed**2 / (2 * PLANNER.line_limits.decel(0.0))
        if lengths[0] < stop + 0.01:
            pts[1:] += (stop + 0.01 - lengths[0]) * np.array([math.cos(start_yaw),
                                                               math.sin(start_yaw)])
        start = StartState((0.0, 0.0), start_yaw, speed)
    else:
        start = StartState((0.0, 0.0), data.draw(st.floats(-math.pi, math.pi)), 0.0)
    traj = PLANNER.plan(start, pts[1:])
    check_limits(traj)
    end, yaw_end, travelled = integrate_unicycle(traj)
    assert np.hypot(*(end - pts[-1])) <= 1e-3 * max(travelled, 1.0)
    smp = traj.sample(traj.duration)
    assert abs(smp.v[0]) < 1e-9 and abs(smp.omega[0]) < 1e-9


@pytest.mark.parametrize("v_final", [0.0, 0.05, 0.2])
@pytest.mark.parametrize("final_heading", [None, 0.0, math.pi / 2, -2.5])
def test_final_speed_and_heading(v_final: float, final_heading: float | None) -> None:
    pts = [[1.0, 0.0], [1.5, 1.0]]
    opts = PlanOptions(v_final=v_final, final_heading=final_heading)
    traj = PLANNER.plan(StartState((0.0, 0.0), 0.0, 0.0), pts, opts)
    check_limits(traj)
    end, yaw_end, travelled = integrate_unicycle(traj)
    assert np.hypot(*(end - [1.5, 1.0])) <= 1e-3 * travelled
    last = traj.sample(traj.duration)
    assert last.v[0] == pytest.approx(v_final, abs=1e-9)
    if final_heading is not None:
        assert abs(math.remainder(yaw_end - final_heading, 2 * math.pi)) < 1e-3
        assert abs(math.remainder(last.yaw[0] - final_heading, 2 * math.pi)) < 1e-9


def test_rest_start_rotates_in_place_first() -> None:
    traj = PLANNER.plan(StartState((0.0, 0.0), math.pi, 0.0), [[1.0, 0.0]])
    assert traj.segment_kinds() == ["rotation", "line"]
    smp = traj.sample(np.linspace(0, traj.segments[0].t_end, 50))
    assert np.allclose(smp.x, 0.0) and np.allclose(smp.y, 0.0)
    check_limits(traj)
    ahead = PLANNER.plan(StartState((0.0, 0.0), 0.0, 0.0), [[1.0, 0.0]])
    assert ahead.segment_kinds() == ["line"]


def test_collinear_points_need_no_curve_and_reversal_pivots() -> None:
    straight = PLANNER.plan(StartState(), [[0.5, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert straight.segment_kinds() == ["line"]
    back = PLANNER.plan(StartState(), [[1.0, 0.0], [0.0, 0.01]])
    assert "rotation" in back.segment_kinds()
    check_limits(back)
    end, _, travelled = integrate_unicycle(back)
    assert np.hypot(*(end - [0.0, 0.01])) <= 1e-3 * travelled
    exact = PLANNER.plan(StartState(), [[1.0, 0.0], [0.0, 0.0]])
    assert "rotation" in exact.segment_kinds()


def test_first_line_is_the_paper_tvp() -> None:
    """eq. 21-23 on a straight line: ramp at (tau - c sd_max)/m, brake at tau/m (sd_f = 0)."""
    traj = PLANNER.plan(StartState(), [[1.0, 0.0]])
    prof = traj.segments[0].profile
    m, c = MODEL.path_coefficients(np.array([[1.0, 0.0]]), np.zeros((1, 2)))[::2]
    v_max = ROBOT.wheel_radius * ROBOT.wheel_speed_max[0]
    a = np.min((MODEL.tau_max - c[0] * v_max) / m[0])
    d = np.min(MODEL.tau_max / m[0])
    np.testing.assert_allclose(prof.sdd, [a, 0.0, -d], rtol=1e-12)
    assert prof.sd[1] == pytest.approx(v_max)
    t_expected = v_max / a + v_max / d + (1.0 - v_max**2 / (2 * a) - v_max**2 / (2 * d)) / v_max
    assert traj.duration == pytest.approx(t_expected, rel=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(1e-3, 5.0), st.floats(0.0, 3.0), st.floats(0.0, 3.0), st.floats(0.05, 20.0),
    st.floats(0.05, 20.0), st.floats(0.05, 3.0),
)
def test_tvp_time_is_the_duration_of_the_tvp(length: float, sd0: float, sdf: float,
                                             accel: float, decel: float, top: float) -> None:
    """The fold decides corners by TVP durations without building the profiles
    (planner.tvp.tvp_time): the same double as the built profile's last phase boundary,
    and the same infeasibility."""
    limits = AccelLimits(accel, decel, top)
    try:
        prof = plan_tvp(length, sd0, sdf, limits)
    except TVPInfeasibleError as exc:
        with pytest.raises(TVPInfeasibleError) as again:
            tvp_time(length, sd0, sdf, accel, decel, top)
        assert again.value.needs_decel == exc.needs_decel
        return
    assert tvp_time(length, sd0, sdf, accel, decel, top) == float(prof.t[-1])
    # and it is a TVP: the phases cover the length
    end = prof.evaluate(np.array([prof.duration]))[0]
    assert float(end[0]) == pytest.approx(length, rel=1e-9, abs=1e-6)  # (tvp.py: tol)


def brute_force_sd(curve: Bezier5, n: int = 200_001) -> float:
    s = np.linspace(0.0, 1.0, n)
    z1, z2 = curve.zeta(s)
    _, b, c = MODEL.path_coefficients(z1, z2)
    return float(min(np.min(MODEL.speed_limit(z1)),
                     np.min(first_violation_speed(b, c, MODEL.tau_max))))


def corner(turn_deg: float, r: float, m: int) -> Bezier5:
    p = np.zeros(2)
    q = r * np.array([math.cos(math.radians(turn_deg)), math.sin(math.radians(turn_deg))])
    return Bezier5.corner(p - [r, 0.0], p, q, m)


@settings(max_examples=40, deadline=None)
@given(turn=st.floats(5, 170), r=st.floats(0.02, 0.5), m=st.integers(3, 5))
def test_constant_sd_matches_brute_force(turn: float, r: float, m: int) -> None:
    """Steps 6-7 (splines + ADLC + check) against eq. 24 solved on a dense grid, for the
    turns that get a curve (sharper ones pivot by default)."""
    c = corner(turn, r, m)
    cs = curve_speed(MODEL, c)
    brute = brute_force_sd(c)
    assert cs.sd <= brute * (1 + 5e-4)  # never faster than the limits allow
    assert cs.sd >= brute * (1 - 5e-3)  # and close to the true largest constant sd
    assert abs(cs.sd_paper / brute - 1) < 2e-2  # the paper's spline value itself


def test_spline_error_is_bounded_on_paper_curves() -> None:
    """With m = 3 (the paper's) the sd_max spline is within 5 % of the true function and
    the torque splines within 15 % of tau_max; its minimum (sd_kin) within 1 %."""
    s = np.linspace(0, 1, 20001)
    for turn in (10, 45, 90, 135, 170):
        for r in (0.03, 0.1, 0.3):
            c = corner(turn, r, 3)
            cs = curve_speed(MODEL, c)
            z1k, z2k = c.zeta(cs.knots)
            z1, z2 = c.zeta(s)
            true = MODEL.speed_limit(z1)
            spl = CubicSpline(cs.knots, MODEL.speed_limit(z1k), bc_type="natural")
            assert np.max(np.abs(spl(s) - true) / true) < 0.05
            assert abs(cs.sd_kin / np.min(true) - 1) < 0.01
            _, bk, ck = MODEL.path_coefficients(z1k, z2k)
            _, b, cc = MODEL.path_coefficients(z1, z2)
            sd = cs.sd
            sb = CubicSpline(cs.knots, np.column_stack((bk, ck)), bc_type="natural")(s)
            approx = sb[:, :2] * sd**2 + sb[:, 2:] * sd
            assert np.max(np.abs(approx - (b * sd**2 + cc * sd))) < 0.15 * MODEL.tau_max[0]


def _spline_extrema(spl: CubicSpline) -> tuple[np.ndarray, np.ndarray]:
    """Knots and interior stationary points of a scipy spline (one column): (s, value)."""
    roots = spl.derivative().roots(extrapolate=False)
    s = np.unique(np.concatenate((spl.x, roots[np.isfinite(roots)])))
    return s, spl(s)


@settings(max_examples=60, deadline=None)
@given(turn=st.floats(5, 170), r=st.floats(0.005, 0.8), m=st.integers(3, 5),
       sign=st.sampled_from([-1.0, 1.0]))
def test_curve_speed_steps_match_scipy_splines(turn: float, r: float, m: int,
                                               sign: float) -> None:
    """Steps 6-7 recomputed with scipy's natural cubic splines on the planner's knots (an
    implementation nobody here wrote): sd_kin is the sd_max spline's global minimum,
    sd_boundary eq. 24 at the ends, and the ADLC's violated local maxima and sd_dyn the
    torque splines' at sd_dyn_0 = min(sd_kin, sd_boundary)."""
    c = corner(sign * turn, r, m)
    cs = curve_speed(MODEL, c)
    z1k, z2k = c.zeta(cs.knots)
    _, bk, ck = MODEL.path_coefficients(z1k, z2k)
    s_kin, v_kin = _spline_extrema(CubicSpline(cs.knots, MODEL.speed_limit(z1k),
                                               bc_type="natural"))
    assert cs.sd_kin == pytest.approx(np.min(v_kin), rel=1e-9)
    z1e, z2e = c.zeta(np.array([0.0, 1.0]))
    _, be, ce = MODEL.path_coefficients(z1e, z2e)
    assert cs.sd_boundary == pytest.approx(
        np.min(first_violation_speed(be, ce, MODEL.tau_max)), rel=1e-12)
    sd0 = min(cs.sd_kin, cs.sd_boundary)

    def near_limit(torque: float, w: int) -> bool:
        # (a peak within 1e-7 of the limit may fall either side: neither counted nor missed)
        return abs(abs(torque) / MODEL.tau_max[w] - (1 + 1e-9)) < 1e-7

    sd_dyn, peaks, ambiguous = math.inf, [], False
    for w in range(2):
        b_spl = CubicSpline(cs.knots, bk[:, w], bc_type="natural")
        c_spl = CubicSpline(cs.knots, ck[:, w], bc_type="natural")
        tau_spl = CubicSpline(cs.knots, bk[:, w] * sd0**2 + ck[:, w] * sd0, bc_type="natural")
        for s_, v in zip(*_spline_extrema(tau_spl), strict=True):
            if near_limit(v, w):
                ambiguous = True
            elif abs(v) > MODEL.tau_max[w] * (1 + 1e-9):
                peaks.append((float(s_), w))
                sd_dyn = min(sd_dyn, float(first_violation_speed(b_spl(s_), c_spl(s_),
                                                                 MODEL.tau_max[w])))

    def among(s_: float, w: int, others) -> bool:
        return any(w == w2 and abs(s_ - s2) < 1e-7 for s2, w2 in others)

    found = [(s_, w) for s_, w, v in cs.adlc_peaks if not near_limit(v, w)]
    assert all(among(s_, w, [(a, b) for a, b, _ in cs.adlc_peaks]) for s_, w in peaks)
    assert all(among(s_, w, peaks) for s_, w in found)  # (no peak scipy's spline lacks)
    if not ambiguous:
        assert cs.sd_dyn == pytest.approx(sd_dyn, rel=1e-9)
    assert cs.sd_paper == min(cs.sd_kin, cs.sd_boundary, cs.sd_dyn)
    assert cs.sd <= cs.sd_paper and cs.spline_correction == cs.sd / cs.sd_paper


@settings(max_examples=40, deadline=None)
@given(turn=st.floats(5, 170), r=st.floats(0.005, 0.8), m=st.integers(3, 5),
       ds_min=st.floats(0.005, 0.05), ds_max=st.floats(0.05, 0.25),
       kappa_max=st.floats(2.0, 200.0))
def test_knots_follow_the_step_law(turn: float, r: float, m: int, ds_min: float,
                                   ds_max: float, kappa_max: float) -> None:
    """Fig. 7-8: knots from 0 to 1, each step at most the law's step at the curvature where
    it starts (the march reads kappa on a 129-point grid: within 1 % of the curvature), at
    least ds_min (the last one at least half of it), and never past the largest curvature
    inside it."""
    rule = KnotRule(ds_max=ds_max, ds_min=ds_min, kappa_max=kappa_max)
    c = corner(turn, r, m)
    knots = curve_speed(MODEL, c, rule).knots
    assert knots[0] == 0.0 and knots[-1] == 1.0
    ds = np.diff(knots)
    assert np.all(ds[:-1] >= ds_min * (1 - 1e-12)) and ds[-1] >= 0.5 * ds_min * (1 - 1e-12)

    def law(kappa: np.ndarray) -> np.ndarray:
        u = np.clip(np.abs(kappa) / kappa_max, 0.0, 1.0)
        return ds_min + (ds_max - ds_min) * (1.0 - u) ** 2

    kappa_at = np.abs(c.curvature(knots[:-1]))
    slack = 0.01 * (ds_max - ds_min) + 1e-12
    assert np.all(ds[:-1] <= law(kappa_at[:-1]) + slack)
    for a, b in zip(knots[:-2], knots[1:-1], strict=True):
        inside = np.abs(c.curvature(np.linspace(a, b, 50)))
        assert b - a <= law(np.max(inside)) + slack


@pytest.mark.parametrize("start, end", [((-0.1, 0.0), (-0.1, 0.0)), ((-0.1, 0.0), (0.0, 0.0)),
                                        ((0.0, 0.0), (0.0, 0.0))])
def test_degenerate_curve_keeps_the_knot_march_finite(start, end) -> None:
    """A curve with f' = 0 somewhere (an exact reversal; an end on the corner; all three
    points one) has no curvature there (NaN): the compiled march steps over it as over a
    straight piece and ends, with knots from 0 to 1, instead of indexing its grid with a NaN
    (a crash).  The fold never builds such a curve (r >= r_min, reversals pivot)."""
    rule = KnotRule()
    cs = curve_speed(MODEL, Bezier5.corner(start, (0.0, 0.0), end, 3), rule)
    assert cs.knots[0] == 0.0 and cs.knots[-1] == 1.0
    assert np.all(np.diff(cs.knots) > 0.0)
    assert len(cs.knots) <= math.ceil(1.0 / rule.ds_min) + 2


def test_exact_reversal_with_pivot_angle_pi_stops_and_turns() -> None:
    """pivot_angle = pi lets a reversal reach the curve code: no curve has speed there, so
    the corner stops and turns in place, within the limits."""
    traj = PLANNER.plan(StartState(), [[1.0, 0.0], [0.0, 0.0]],
                        PlanOptions(pivot_angle=math.pi))
    assert [s.geometry.kind for s in traj.segments] == ["line", "rotation", "line"]
    check_limits(traj)


@pytest.mark.parametrize("rule, words", [
    (KnotRule(ds_min=0.0), "ds_min"), (KnotRule(ds_min=0.2, ds_max=0.1), "ds_max"),
    (KnotRule(ds_max=2.0), "ds_max"), (KnotRule(kappa_max=0.0), "kappa_max"),
    (KnotRule(kappa_max=math.inf), "kappa_max"), (KnotRule(ds_min=math.nan), "ds_min"),
])
def test_bad_knot_rule_is_refused(rule: KnotRule, words: str) -> None:
    with pytest.raises(PathParameterError, match=words) as err:
        PLANNER.plan(StartState(), [[1.0, 0.0], [1.0, 1.0]], PlanOptions(knots=rule))
    assert err.value.field == "knots"


def test_r_backoff_terminates_and_stays_feasible() -> None:
    """Moving at full speed 0.12 m before the corner: r = 0.1 cannot be slowed down for."""
    v = ROBOT.linear_speed_max
    start = StartState((0.0, 0.0), 0.0, v)
    traj = PLANNER.plan(start, [[0.12, 0.0], [0.12, 0.5]], PlanOptions(r=0.1))
    info = traj.info["corners"][0]
    assert info["backoffs"] >= 1 and info["r"] < 0.1
    check_limits(traj)
    assert traj.sample(0.0).v[0] == pytest.approx(v)
    with pytest.raises(InfeasibleError, match="cannot slow down"):
        PLANNER.plan(StartState((0.0, 0.0), 0.0, v), [[0.01, 0.0], [0.01, 0.5]])


def test_case_one_replan_keeps_wheel_speeds_continuous() -> None:
    first = PLANNER.plan(StartState(), [[0.5, 0.0]])
    t = 0.3
    second = PLANNER.replan(first, t, [[0.5, 0.0], [0.8, 0.4]])
    a, b = first.sample(t), second.sample(0.0)
    np.testing.assert_allclose(b.qd, a.qd, atol=1e-9)
    assert (b.x[0], b.y[0]) == pytest.approx((a.x[0], a.y[0]), abs=1e-12)
    assert second.segment_kinds() == ["line", "bezier5", "line"]
    check_limits(second)


def test_way_point_mid_curve_finishes_the_curve() -> None:
    traj = PLANNER.plan(StartState(), [[0.5, 0.0], [0.8, 0.4]])
    curve = traj.segments[1]
    t = 0.5 * (curve.t_start + curve.t_end)
    new = PLANNER.replan(traj, t, [[0.2, 0.9]])
    assert new.segments[0].geometry is curve.geometry  # the rest of the committed curve
    a, b = traj.sample(t), new.sample(0.0)
    np.testing.assert_allclose(b.qd, a.qd, atol=1e-9)
    check_limits(new)
    end, _, travelled = integrate_unicycle(new)
    assert np.hypot(*(end - [0.2, 0.9])) <= 1e-3 * travelled
    for x, y in zip(new.segments[:-1], new.segments[1:], strict=True):
        if "rotation" in (x.geometry.kind, y.geometry.kind):
            continue
        kx = x.geometry.curvature(np.array([x.profile.s_end]))[0]
        ky = y.geometry.curvature(np.array([y.profile.s[0]]))[0]
        assert abs(kx - ky) < 1e-6


def test_stop_brakes_along_the_path_within_limits() -> None:
    traj = PLANNER.plan(StartState(), [[1.0, 0.0], [1.0, 1.0]])
    for t in (1.0, 0.5 * (traj.segments[1].t_start + traj.segments[1].t_end)):
        halt = PLANNER.stop(traj, t)
        a, b = traj.sample(t), halt.sample(0.0)
        np.testing.assert_allclose(b.qd, a.qd, atol=1e-9)
        assert halt.sample(halt.duration).v[0] == pytest.approx(0.0, abs=1e-12)
        assert halt.duration < traj.duration - t
        check_limits(halt)


@pytest.mark.parametrize(
    "points,options,error,match",
    [
        ([[float("nan"), 0.0]], PlanOptions(), WaypointError, r"points\[0\]\[0\] must be finite"),
        ([[1.0, float("inf")]], PlanOptions(), WaypointError, "must be finite"),
        ([[0.0, 0.0]], PlanOptions(), WaypointError, "fewer than two distinct points"),
        ([[0.0, 0.0], [0.0, 0.0]], PlanOptions(), WaypointError, "distinct"),
        ([], PlanOptions(), WaypointError, "empty"),
        ([["a", 1]], PlanOptions(), WaypointError, "must be a number"),
        ([[1.0, 0.0], [1.0, 1.0]], PlanOptions(r=0.8), PathParameterError, "r = 0.8 m is too"),
        ([[1.0, 0.0], [1.0, 1.0]], PlanOptions(m=2), PathParameterError, "integer > 2"),
        ([[1.0, 0.0]], PlanOptions(mode="fast"), ModeError, "unknown mode 'fast'"),
        ([[0.1, 0.0]], PlanOptions(v_final=0.2), InfeasibleError, "v_final"),
        ([[1.0, 0.0]], PlanOptions(v_final=-1.0), PathParameterError, "v_final"),
        ([[1.0, 0.0]], PlanOptions(v_final=0.5), PathParameterError, "top speed"),
        ([[1.0, 0.0]], PlanOptions(v_final=1e300, final_heading=0.5), PathParameterError,
         "v_final"),
        ([[1e12, 0.0]], PlanOptions(), WaypointError, "workspace"),
    ],
)
def test_bad_input_raises_specific_errors(points, options, error, match) -> None:
    with pytest.raises(error, match=match) as info:
        PLANNER.plan(StartState(), points, options)
    assert info.value.code and info.value.field


def test_repeated_points_are_merged() -> None:
    once = PLANNER.plan(StartState(), [[1.0, 0.0], [1.0, 1.0]])
    twice = PLANNER.plan(StartState(), [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 1.0]])
    assert twice.duration == pytest.approx(once.duration, rel=1e-12)
    assert twice.segment_kinds() == once.segment_kinds()


def test_schema_round_trip_json_and_msgpack() -> None:
    traj = PLANNER.plan(StartState((0.0, 0.0), 1.0, 0.0), [[1.0, 0.0], [1.0, 1.0]])
    doc = traj.to_dict(sample_rate=50.0)
    assert {"robot", "segments", "samples", "metrics", "planning_time_s"} <= set(doc)
    kinds = [s["geometry"]["type"] for s in doc["segments"]]
    assert kinds == ["rotation", "line", "bezier5", "line"]
    assert len(doc["segments"][2]["geometry"]["control_points"]) == 6
    t = np.linspace(0, traj.duration, 77)
    for back in (Trajectory.from_json(traj.to_json()), Trajectory.from_msgpack(traj.to_msgpack())):
        assert back.duration == traj.duration
        np.testing.assert_array_equal(back.sample(t).qd, traj.sample(t).qd)
        assert back.robot == traj.robot
    assert doc["metrics"]["rbar_p"] == pytest.approx(traj.metrics().rbar_p)


def test_metrics_match_an_independent_integral() -> None:
    traj = PLANNER.plan(StartState(), [[0.6, 0.0], [0.9, 0.5]])
    smp = traj.sample(np.linspace(0, traj.duration, 200001))
    r_v = np.max(np.abs(smp.qd) / MODEL.qd_max, axis=1)
    tau = MODEL.inverse_dynamics(smp.qd, smp.qdd)
    r_tau = np.max(np.abs(tau) / MODEL.tau_max, axis=1)
    rbar = np.trapezoid(np.maximum(r_v, r_tau), smp.t) / traj.duration
    assert traj.metrics().rbar_p == pytest.approx(rbar, abs=2e-4)
    # The planner service's documents use a coarser grid (DOC_METRICS_RATE, 500 Hz).
    coarse = traj.to_dict(sample_rate=None, metrics_rate=500.0)["metrics"]
    assert coarse == traj.metrics(500.0).to_dict() != traj.metrics().to_dict()
    assert coarse["rbar_p"] == pytest.approx(rbar, abs=3e-4)
    assert coarse["R_tau_max"] == pytest.approx(np.max(r_tau), abs=3e-4)


@settings(max_examples=25, deadline=None)
@given(turn=st.floats(5, 170), r=st.floats(0.02, 0.5), m=st.integers(3, 5),
       yaw=st.floats(-math.pi, math.pi), dx=st.floats(-5, 5), dy=st.floats(-5, 5))
def test_curve_speed_depends_on_the_shape_only(turn, r, m, yaw, dx, dy) -> None:
    """(turn, r, m) fix a corner's speed: what the planner's canonical pose and its curve
    cache rely on.  The knot march is not continuous in kappa, so the paper's spline value
    may move by rounding; the checked speed stays within the true limits of the shape."""
    base = corner(turn, r, m)
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    moved = Bezier5(base.control_points @ rot.T + [dx, dy])
    a, b = curve_speed(MODEL, base), curve_speed(MODEL, moved)
    brute = brute_force_sd(base, 20_001)
    assert b.sd == pytest.approx(a.sd, rel=5e-3)
    assert max(a.sd, b.sd) <= brute * (1 + 5e-4)


def test_curve_cache_gives_the_uncached_plan() -> None:
    fresh = Planner(ROBOT)
    a = fresh.plan(StartState(), [[0.5, 0.0], [0.8, 0.4], [0.2, 0.9]])
    b = fresh.plan(StartState((3.0, -1.0), 0.4, 0.0),
                   (np.array([[0.5, 0.0], [0.8, 0.4], [0.2, 0.9]]) @ np.array(
                       [[math.cos(0.4), math.sin(0.4)], [-math.sin(0.4), math.cos(0.4)]]))
                   + [3.0, -1.0])
    assert fresh.curve_cache.hits >= 2
    assert b.duration == pytest.approx(a.duration, rel=1e-9)
    t = np.linspace(0, a.duration, 50)
    np.testing.assert_allclose(b.sample(t).qd, a.sample(t).qd, atol=1e-9)


def test_long_trajectories_keep_metrics_and_exports_bounded() -> None:
    from twr.planner.saturation import MAX_SAMPLES

    traj = PLANNER.plan(StartState(), [[2e4, 0.0]])
    assert traj.duration > 9e4
    assert 0.9 < traj.metrics().rbar_p <= 1.0  # cruising at the speed limit nearly always
    doc = traj.to_dict(sample_rate=100.0)
    assert len(doc["samples"]["t"]) <= MAX_SAMPLES + 2
    assert doc["samples"]["rate"] < 100.0


@pytest.mark.parametrize("turn_deg", [100.0, 140.0, 160.0, 168.0])
def test_sharp_turns_take_the_faster_of_curve_and_pivot(turn_deg: float) -> None:
    a = math.radians(180.0 - turn_deg)
    pts = [[1.0, 0.0], [1.0 - math.cos(a), math.sin(a)]]
    auto = PLANNER.plan(StartState(), pts)
    pivot = PLANNER.plan(StartState(), pts, PlanOptions(pivot_angle=math.radians(95.0)))
    assert "rotation" in pivot.segment_kinds()
    assert auto.duration <= pivot.duration + 1e-9
    check_limits(auto)
    if turn_deg <= 120.0:
        assert auto.segment_kinds() == ["line", "bezier5", "line"]


@pytest.mark.parametrize("mode", ["paper", "optimal"])
@pytest.mark.parametrize("pts", [[[1.0, 0.0], [1.0, 1.0]], [[0.6, 0.8], [0.0, 1.5]],
                                 [[-1.0, 0.2]]])
def test_start_without_heading_faces_the_first_waypoint(mode: str, pts: list) -> None:
    """StartState(heading=None) is the heading towards the first way-point, moving or not."""
    facing = math.atan2(pts[0][1], pts[0][0])
    opts = PlanOptions(mode=mode)
    moving = PLANNER.plan(StartState((0.0, 0.0), None, 0.15), pts, opts)
    given = PLANNER.plan(StartState((0.0, 0.0), facing, 0.15), pts, opts)
    assert moving.segment_kinds() == given.segment_kinds()
    assert moving.duration == given.duration
    first = moving.sample(0.0)
    assert first.v[0] == pytest.approx(0.15) and first.yaw[0] == pytest.approx(facing)
    check_limits(moving)
    # At rest: no rotation in place without a heading, one with another heading.
    assert PLANNER.plan(StartState((0.0, 0.0), None, 0.0), pts, opts).segment_kinds()[0] \
        == "line"
    assert PLANNER.plan(StartState((0.0, 0.0), facing + 1.0, 0.0), pts,
                        opts).segment_kinds()[0] == "rotation"


def test_absurd_speeds_are_refused_not_overflowed() -> None:
    """Found by tests/test_fuzz.py: a start speed of 1e300 m/s overflowed v**2."""
    with pytest.raises(PathParameterError, match="start speed") as info:
        PLANNER.plan(StartState((0.0, 0.0), 0.0, 1e300), [[1.0, 0.0], [1.0, 1.0]])
    assert info.value.field == "start.speed"


def test_module_functions_reuse_one_planner_per_robot() -> None:
    from twr import planner as core

    robot = dataclasses.replace(load_robot(), reserve=Reserve(0.0, 0.0))  # = ROBOT, another object
    shared = core.planner_for(robot)
    assert shared is core.planner_for(ROBOT)
    assert core.planner_for(dataclasses.replace(ROBOT, name="other")) is not shared
    start, pts = StartState((0.0, 0.0), 0.0, 0.0), [[0.5, 0.0], [0.8, 0.4]]
    first = core.plan(robot, start, pts)
    hits = shared.curve_cache.hits
    again = core.plan(robot, start, pts)  # the corner comes from the shared Planner's cache
    assert shared.curve_cache.hits > hits
    mine = PLANNER.plan(start, pts)
    for traj in (first, again):
        np.testing.assert_array_equal(traj.sample_uniform(100.0).qd,
                                      mine.sample_uniform(100.0).qd)
    later = core.replan(first, 0.3, [[0.2, 0.6]], append=True)
    np.testing.assert_array_equal(
        later.sample_uniform(100.0).qd,
        PLANNER.replan(mine, 0.3, [[0.2, 0.6]], append=True).sample_uniform(100.0).qd)
    halt = core.stop(first, 0.5)
    np.testing.assert_array_equal(halt.sample_uniform(100.0).qd,
                                  PLANNER.stop(mine, 0.5).sample_uniform(100.0).qd)


@pytest.mark.parametrize("mode", ["paper", "optimal"])
def test_waypoints_a_hair_apart_are_planned_within_limits(mode: str) -> None:
    """Way-points micrometres to a millimetre apart (a route that begins where the robot is,
    a global planner's near-duplicate poses): no r fits a curve there, so the robot stops at
    the way-point and turns in place (corner type pivot, reason no_curve), or the way-point
    is the start itself; every limit holds (finite differences), the goal is reached and
    every turn in place is at a way-point.  (Optimal mode raised an internal error here,
    paper mode refused.)"""
    rng = np.random.default_rng(7)
    opts = PlanOptions(mode=mode)
    fallbacks = 0
    for _ in range(12):
        base = rng.uniform(-1.5, 1.5, size=(3, 2))
        k = int(rng.integers(0, 3))
        gap = float(rng.choice([1e-7, 1e-6, 1e-5, 3e-4, 1e-3]))
        near = base[k] + gap * np.array([math.cos(a := rng.uniform(0, 6.3)), math.sin(a)])
        pts = np.insert(base, k + 1, near, axis=0)
        traj = PLANNER.plan(StartState((0.0, 0.0), float(rng.uniform(-3, 3)), 0.0), pts, opts)
        check_limits(traj, rate=2000.0)
        end = traj.sample([traj.duration])
        assert math.hypot(end.x[0] - pts[-1][0], end.y[0] - pts[-1][1]) < 1e-6
        # Each turn in place is at the start or at a way-point (a pivot passes it exactly).
        stops = np.vstack(([[0.0, 0.0]], pts))
        for seg in traj.segments:
            if seg.geometry.kind == "rotation":
                at = np.array(seg.geometry.position_xy)
                assert np.min(np.hypot(*(stops - at).T)) < 1e-9, (at, gap)
        fallbacks += sum(c.get("reason") == "no_curve" for c in traj.info["corners"])
    assert fallbacks > 0  # (the fallback was exercised, not only merged points)


@pytest.mark.parametrize("mode", ["paper", "optimal"])
def test_replan_mid_rotation_to_a_route_from_the_robot(mode: str) -> None:
    """A navigator's new route while the robot turns in place: its first way-point within a
    millimetre of the robot.  Planned (not refused), within the limits."""
    rng = np.random.default_rng(3)
    opts = PlanOptions(mode=mode)
    first = PLANNER.plan(StartState((0.0, 0.0), math.pi, 0.0), [[1.0, 0.3], [2.0, 1.0]], opts)
    assert first.segment_kinds()[0] == "rotation"
    spin = first.segments[0].duration
    for frac in (0.2, 0.5, 0.8):
        near = rng.normal(0.0, 1e-3, 2)
        traj = PLANNER.replan(first, frac * spin, [near.tolist(), [1.0, -0.5], [2.0, 0.5]],
                              opts)
        check_limits(traj, rate=2000.0)
        end = traj.sample([traj.duration])
        assert math.hypot(end.x[0] - 2.0, end.y[0] - 0.5) < 1e-6


@pytest.mark.parametrize("mode", ["paper", "optimal"])
@pytest.mark.parametrize("period", [0.1, 0.25, 0.5])
def test_a_goal_behind_a_moving_robot_resent_often_turns_it_round(mode: str,
                                                                  period: float) -> None:
    """A navigator resending a goal behind a robot at full speed, every ``period`` s: each
    replan keeps the turn point the previous one chose on the robot's line (while it lies
    within a braking distance and r ahead), so the robot brakes, turns and gets there.  (A
    turn point put a braking distance and r ahead anew at each replan ran ahead of the
    robot: it never braked, and drove away from the goal for as long as the goal came.)"""
    opts = PlanOptions(mode=mode)
    traj = PLANNER.plan(StartState(), [[6.0, 0.0]], opts)
    t = next(float(t) for t in np.arange(0.0, traj.duration, 0.01)
             if traj.sample(t).v[0] >= 0.999 * PLANNER.line_limits.v_max)
    x_top = float(traj.sample(t).x[0])
    goal = [[x_top - 0.5, 0.3]]
    lim = PLANNER.line_limits
    # (optimal mode brakes harder than the fold's ramps, whose braking distance then puts
    # the turn point up to a centimetre further: 2 cm allowed)
    reach = x_top + lim.stopping_distance(lim.v_max) + DEFAULT_R + 0.02
    elapsed = 0.0
    # Resent until the robot is on its last line, facing the goal (from there on a resent
    # goal keeps the plan: the next test).
    while elapsed < 20.0:
        traj = PLANNER.replan(traj, t, goal, opts)
        assert float(np.max(traj.sample(np.linspace(0.0, traj.duration, 400)).x)) <= reach
        check_limits(traj)
        t, elapsed = period, elapsed + period
        if traj.segment_index(period) == len(traj.segments) - 1:
            break
    end = traj.sample(traj.duration)
    assert math.hypot(end.x[0] - goal[0][0], end.y[0] - goal[0][1]) < 1e-6
    assert elapsed < 10.0  # (the robot at top speed, 0.5 m past the goal: a few seconds)


@pytest.mark.parametrize("on_map", [False, True])
@pytest.mark.parametrize("mode", ["paper", "optimal"])
def test_the_same_goal_resent_during_the_final_braking_is_kept(mode: str, on_map: bool
                                                               ) -> None:
    """A goal resent while the robot brakes for it: each replan ends where and when the
    plan it replaces does (the braking it started is already the quickest stop), within the
    torque limits by finite differences.  (Optimal mode brakes with the model's torque,
    harder than the fold's TVP, whose braking distance it overtakes in its last 0.3 s: such
    replans were refused.)  A goal a robot at speed cannot stop at is still refused."""
    from twr.planner.occupancy import OccupancyGrid

    opts = PlanOptions(mode=mode)
    goal = [[1.5, 0.4]]
    cells = np.zeros((80, 80), dtype=np.int8)
    cells[:, 70:] = -1  # (unknown beyond x = 2.5 m: the goal's line is not capped)
    grid = OccupancyGrid(0.05, (-1.0, -2.0, 0.0), cells) if on_map else None
    traj = PLANNER.plan(StartState(), goal, opts, occupancy=grid)
    for t in np.linspace(traj.duration - 0.6, traj.duration - 1e-3, 30):
        again = PLANNER.replan(traj, float(t), goal, opts, occupancy=grid)
        assert again.info["mode_used"] == mode
        assert again.duration + t == pytest.approx(traj.duration, abs=1e-9)
        end = again.sample(again.duration)
        assert math.hypot(end.x[0] - 1.5, end.y[0] - 0.4) < 1e-9
        check_limits(again)
    top = next(float(t) for t in np.arange(0.0, traj.duration, 0.01)
               if traj.sample(t).v[0] >= 0.99 * PLANNER.line_limits.v_max)
    at = traj.sample(top)
    near = [[float(at.x[0]) + 0.01 * math.cos(at.yaw[0]),
             float(at.y[0]) + 0.01 * math.sin(at.yaw[0])]]
    with pytest.raises(InfeasibleError, match="cannot stop at the goal") as err:
        PLANNER.replan(traj, top, near, opts, occupancy=grid)
    assert err.value.field == "points"


def test_a_final_braking_line_is_never_left_to_the_paper_timing(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Where optimal mode's retiming falls back to the paper's timing law (forced here: no
    such case was found), a replan in the final braking whose line brakes harder than its
    TVP could (the fold's constant deceleration to the goal) is refused, field ``points``;
    earlier in the braking the fallback is the paper's plan, within the limits."""
    from twr.planner import timing_laws

    opts = PlanOptions(mode="optimal")
    goal = [[1.5, 0.4]]
    traj = PLANNER.plan(StartState(), goal, opts)
    monkeypatch.setattr(timing_laws, "retime_traced",
                        lambda model, segs, *a, **k: (list(segs), "forced", None))
    refused = fallen = 0
    for t in np.linspace(traj.duration - 0.6, traj.duration - 1e-3, 30):
        try:
            again = PLANNER.replan(traj, float(t), goal, opts)
        except InfeasibleError as err:
            assert err.field == "points"
            refused += 1
            continue
        assert again.info["mode_used"] == "paper" and "forced" in again.info["fallback"]
        end = again.sample(again.duration)
        assert math.hypot(end.x[0] - 1.5, end.y[0] - 0.4) < 1e-9
        check_limits(again)
        fallen += 1
    assert refused > 0 and fallen > 0


@pytest.mark.parametrize("mode", ["paper", "optimal"])
def test_a_replan_holds_only_the_turn_point_it_put_ahead_itself(mode: str) -> None:
    """A robot braking for a way-point of its route turns toward a new goal where a first
    replan puts the turn (its stopping distance plus r ahead), past that way-point; the
    next replan on the line to that turn point keeps it, to the bit."""
    opts = PlanOptions(mode=mode)
    traj = PLANNER.plan(StartState(), [[1.0, 0.0], [1.0, 1.0]], opts)
    lim = PLANNER.line_limits
    t = next(float(t) for t in np.arange(0.0, traj.duration, 0.005)
             if (smp := traj.sample(t)).segment[0] == 0 and smp.v[0] > 0.05
             and 1.0 - smp.x[0] < lim.stopping_distance(smp.v[0]) + DEFAULT_R)
    at = traj.sample(t)
    goal = [[0.3, -0.8]]
    first = PLANNER.replan(traj, t, goal, opts)
    turn = np.asarray(first.info["route"][1])
    ahead = lim.stopping_distance(float(at.v[0])) + DEFAULT_R
    assert turn == pytest.approx([float(at.x[0]) + ahead, 0.0], abs=1e-9)
    assert turn[0] > 1.0  # (past the way-point the replaced route turned at)
    assert first.info["turn_point"] == turn.tolist()
    again = PLANNER.replan(first, 0.05, goal, opts)
    assert np.array_equal(np.asarray(again.info["route"][1]), turn)
    check_limits(again)
