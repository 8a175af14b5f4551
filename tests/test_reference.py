"""Tests of the exact reference time-optimal solver (planner/reference.py)."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twr.planner.model import DiffDriveModel
from twr.planner.reference import (
    ReferenceSolution,
    coefficients_from_twist,
    sdd_bounds,
    solve_time_optimal,
    solve_time_optimal_path,
    torque_mvc,
)
from twr.planner.reference_paths import bump_curve, line, line_closed_form
from twr.planner.robot import load_robot
from twr.planner.toppra_adapter import duration, toppra_profile

HUGE = np.array([1e6, 1e6])


@pytest.fixture(scope="module")
def model() -> DiffDriveModel:
    return DiffDriveModel(load_robot())


@pytest.fixture(scope="module")
def model_nofriction() -> DiffDriveModel:
    return DiffDriveModel(dataclasses.replace(load_robot(), viscous_friction=(0.0, 0.0)))


def limits(model: DiffDriveModel) -> tuple[np.ndarray, np.ndarray]:
    return model.tau_max, model.qd_max


def check_limits(
    sol: ReferenceSolution,
    coeffs,
    tau_max: np.ndarray,
    qd_max: np.ndarray,
    s: np.ndarray,
    sd: np.ndarray,
    sdd: np.ndarray,
    rtol_tau: float,
    rtol_qd: float,
) -> tuple[float, float]:
    m, b, c, w = coeffs(s)
    tau = m * sdd[:, None] + b * (sd**2)[:, None] + c * sd[:, None]
    r_tau = float(np.max(np.abs(tau) / tau_max))
    r_qd = float(np.max(np.abs(w * sd[:, None]) / qd_max))
    assert np.all(np.isfinite(tau))
    assert r_tau <= 1.0 + rtol_tau, r_tau
    assert r_qd <= 1.0 + rtol_qd, r_qd
    return r_tau, r_qd


# ---------------------------------------------------------------------- 1. closed form
@pytest.mark.parametrize("sd0, sd1", [(0.0, 0.0), (0.1, 0.05), (0.0, 0.2)])
def test_straight_line_matches_closed_form(model: DiffDriveModel, sd0: float, sd1: float) -> None:
    z1, z2 = line(0.7)
    coeffs = coefficients_from_twist(model, z1, z2)
    m, b, c, _ = coeffs(np.zeros(1))
    assert np.allclose(b, 0.0) and np.allclose(m[0, 0], m[0, 1])
    tau = float(model.tau_max[0])
    T_closed = line_closed_form(float(m[0, 0]), float(c[0, 0]), tau, sd0, sd1)
    sol = solve_time_optimal_path(
        coeffs, np.linspace(0.0, 1.0, 2000), model.tau_max, HUGE, sd0, sd1
    )
    assert sol.feasible, sol.status
    assert abs(sol.duration / T_closed - 1.0) < 1e-5, (sol.duration, T_closed)
    # torque saturated everywhere (bang-bang), either +tau or -tau
    _, _, sdd_ = sol.s, sol.sd, sol.sdd
    tq = m[0, 0] * sdd_ + c[0, 0] * sol.sd
    assert np.all(np.abs(np.abs(tq) - tau) <= 1e-6 * tau)


def test_array_api_matches_callable_api(model: DiffDriveModel) -> None:
    z1, z2, _ = bump_curve(4.0, 1.0)
    coeffs = coefficients_from_twist(model, z1, z2)
    s = np.linspace(0.0, 1.0, 1500)
    m, b, c, w = coeffs(s)
    a = solve_time_optimal(s, m, b, c, w, model.tau_max, model.qd_max, 0.0, 0.0)
    p = solve_time_optimal_path(coeffs, s, model.tau_max, model.qd_max, 0.0, 0.0)
    assert a.feasible and p.feasible
    assert abs(a.duration / p.duration - 1.0) < 1e-4


# ---------------------------------------------------------------------- 2. convergence
def test_grid_convergence_on_curve(model: DiffDriveModel) -> None:
    z1, z2, _ = bump_curve(6.0, 1.2)
    coeffs = coefficients_from_twist(model, z1, z2)
    T = []
    for n in (1000, 2000, 4000):
        sol = solve_time_optimal_path(
            coeffs, np.linspace(0.0, 1.2, n), model.tau_max, model.qd_max, 0.0, 0.0
        )
        assert sol.feasible, sol.status
        T.append(sol.duration)
    assert abs(T[1] / T[0] - 1.0) < 1e-4
    assert abs(T[2] / T[1] - 1.0) < 1e-4
    assert abs(T[2] - T[1]) < abs(T[1] - T[0])  # converging


# ---------------------------------------------------------------------- 3. toppra, fv = 0
def test_agrees_with_toppra_without_friction(model_nofriction: DiffDriveModel) -> None:
    pytest.importorskip("toppra")
    mdl = model_nofriction
    length = 1.0
    tau = mdl.tau_max
    z1, z2, theta = bump_curve(6.0, length)
    out = toppra_profile(
        mdl, z1, z2, length, 400, friction=False,
        q=lambda ss: np.stack((ss, theta(ss)), axis=-1) @ mdl.J_inv.T,  # q = int J^-1 zeta'
    )
    assert out is not None
    T_toppra = duration(out[0], out[1])

    coeffs = coefficients_from_twist(mdl, z1, z2)
    sol = solve_time_optimal_path(coeffs, np.linspace(0.0, length, 4000), tau, mdl.qd_max, 0, 0)
    assert sol.feasible
    assert abs(T_toppra / sol.duration - 1.0) < 1e-3, (T_toppra, sol.duration)


def test_the_planner_package_loads_neither_toppra_nor_its_adapter() -> None:
    code = ("import sys, twr.planner; "
            "print(sorted(m for m in sys.modules if 'toppra' in m))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout


# ---------------------------------------------------------------------- 4. limits
@pytest.mark.parametrize("kappa0, length", [(6.0, 1.2), (0.0, 0.7), (30.0, 0.5)])
def test_solution_obeys_limits(model: DiffDriveModel, kappa0: float, length: float) -> None:
    z1, z2, _ = bump_curve(kappa0, length)
    coeffs = coefficients_from_twist(model, z1, z2)
    tau, qd = limits(model)
    sol = solve_time_optimal_path(coeffs, np.linspace(0.0, length, 1000), tau, qd, 0.0, 0.0)
    assert sol.feasible, sol.status
    # at the nodes: exact (up to rounding)
    check_limits(sol, coeffs, tau, qd, sol.s, sol.sd, sol.sdd, 1e-6, 1e-9)
    # interpolated samples (constant acceleration between nodes): O(h^2) tolerance
    s, sd, sdd = sol.sample(np.linspace(0.0, sol.duration, 3001))
    check_limits(sol, coeffs, tau, qd, s, sd, sdd, 1e-4, 1e-4)
    assert np.all(np.diff(sol.t) > 0.0)
    assert sol.sd[0] == 0.0 and sol.sd[-1] == 0.0
    assert np.all(sol.sd <= sol.sd_mvc * (1 + 1e-12))


def test_boundary_speeds_and_infeasible(model: DiffDriveModel) -> None:
    z1, z2 = line(0.7)
    coeffs = coefficients_from_twist(model, z1, z2)
    tau, qd = limits(model)
    s = np.linspace(0.0, 1.0, 500)
    sol = solve_time_optimal_path(coeffs, s, tau, qd, 0.2, 0.1)
    assert sol.feasible and abs(sol.sd[0] - 0.2) < 1e-12 and abs(sol.sd[-1] - 0.1) < 1e-12
    top = float(sol.sd_mvc[0])
    assert not solve_time_optimal_path(coeffs, s, tau, qd, 1.01 * top, 0.0).feasible
    # a short line cannot stop from top speed
    z1s, z2s = line(0.01)
    short = coefficients_from_twist(model, z1s, z2s)
    top_s = float(speed_limit_of(model, z1s))
    bad = solve_time_optimal_path(short, s, tau, qd, 0.99 * top_s, 0.0)
    assert not bad.feasible and "sd_start" in bad.status
    bad = solve_time_optimal_path(short, s, tau, qd, 0.0, 0.99 * top_s)
    assert not bad.feasible and "sd_end" in bad.status
    with pytest.raises(ValueError):
        bad.sample(0.0)


def speed_limit_of(model: DiffDriveModel, z1) -> float:
    return float(model.speed_limit(z1(np.zeros(1)))[0])


# ---------------------------------------------------------------------- 5. singular points
def test_through_zero_effective_inertia(model: DiffDriveModel) -> None:
    """Curvature sweeps 0 -> 20 -> 0 1/m: wheel 2's m_2(s) crosses zero at kappa ~ 10.6."""
    z1, z2, _ = bump_curve(20.0, 0.6)
    coeffs = coefficients_from_twist(model, z1, z2)
    tau, qd = limits(model)
    s = np.linspace(0.0, 0.6, 2000)
    m, _, _, _ = coeffs(s)
    assert np.any(np.diff(np.sign(m[:, 1])) != 0)  # the path does cross the singularity
    sol = solve_time_optimal_path(coeffs, s, tau, qd, 0.0, 0.0)
    assert sol.feasible, sol.status
    assert (
        np.isfinite(sol.duration) and np.all(np.isfinite(sol.sd)) and np.all(np.isfinite(sol.sdd))
    )
    check_limits(sol, coeffs, tau, qd, sol.s, sol.sd, sol.sdd, 1e-6, 1e-9)


def test_on_singular_arc(model: DiffDriveModel) -> None:
    """Constant curvature exactly at m_2 = 0: wheel 2 bounds sd only, |b2 sd^2 + c2 sd| <= tau."""
    M, L = model.M, model.robot.half_track
    kappa_s = (M[0, 0] + M[0, 1]) / (L * (M[0, 0] - M[0, 1]))
    assert 10.0 < kappa_s < 11.0
    z1 = lambda s: np.stack((np.ones_like(s), np.full_like(s, kappa_s)), axis=-1)  # noqa: E731
    z2 = lambda s: np.zeros((np.size(s), 2))  # noqa: E731
    coeffs = coefficients_from_twist(model, z1, z2)
    tau, qd = limits(model)
    s = np.linspace(0.0, 0.3, 600)
    m, b, c, _ = coeffs(s)
    assert np.max(np.abs(m[:, 1])) < 1e-15
    sol = solve_time_optimal_path(coeffs, s, tau, qd, 0.0, 0.0)
    assert sol.feasible and np.all(np.isfinite(sol.sd))
    check_limits(sol, coeffs, tau, qd, sol.s, sol.sd, sol.sdd, 1e-6, 1e-9)
    # wheel-2 speed bound: smallest positive root of |b2 x^2 + c2 x| = tau2
    b2, c2 = b[0, 1], c[0, 1]
    roots = [
        r
        for r in np.roots([b2, c2, -tau[1]]).tolist() + np.roots([b2, c2, tau[1]]).tolist()
        if abs(r.imag) < 1e-14 and r.real > 0
    ]
    expected = min(min(r.real for r in roots), float(model.speed_limit(z1(s[:1]))[0]))
    assert np.allclose(sol.sd_mvc, expected, rtol=1e-12)


# ---------------------------------------------------------------------- MVC property
@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.floats(-1.0, 1.0, allow_subnormal=False).map(lambda v: 0.0 if abs(v) < 1e-6 else v),
        min_size=6,
        max_size=6,
    ),
    st.floats(0.01, 1.0),
    st.floats(0.01, 1.0),
    st.sampled_from([None, 0, 1]),
)
def test_torque_mvc_is_the_feasibility_boundary(coef, t1, t2, zero) -> None:
    m = np.array([coef[0:2]])
    if zero is not None:
        m[0, zero] = 0.0
    b = np.array([coef[2:4]])
    c = np.array([coef[4:6]])
    tau = np.array([t1, t2])
    mvc = torque_mvc(m, b, c, tau)[0]
    assert mvc > 0.0

    def feasible(sd: float) -> bool:
        """Some sdd meets |m_i sdd + b_i sd^2 + c_i sd| <= tau_i for both wheels, decided in
        exact rational arithmetic (an independent computation: with a tiny m the sdd bounds
        are huge and nearly equal, and a float comparison of them cannot tell a point 1e-6
        above the boundary from one on it)."""
        x = Fraction(float(sd))
        lows, highs = [], []
        for mi, bi, ci, ti in zip(m[0].tolist(), b[0].tolist(), c[0].tolist(), tau.tolist(),
                                  strict=True):
            mi, ti = Fraction(mi), Fraction(ti)
            p = Fraction(bi) * x * x + Fraction(ci) * x
            if mi == 0:
                if abs(p) > ti:
                    return False
                continue
            a1, a2 = (-ti - p) / mi, (ti - p) / mi
            lows.append(min(a1, a2))
            highs.append(max(a1, a2))
        return not lows or max(lows) <= min(highs)

    if math.isinf(mvc):
        assert all(feasible(v) for v in (1.0, 10.0, 1e3))
        return
    # The float boundary is the exact one to 1e-6 (relative): feasible below it, not above.
    assert feasible(mvc * (1.0 - 1e-6))
    for f in np.linspace(0.0, 0.999, 20):
        assert feasible(f * mvc)
        lo, hi = sdd_bounds(m, b, c, tau, np.array([f * mvc]))  # the solver's own bounds agree
        assert lo[0] <= hi[0] + 1e-12 * max(1.0, abs(hi[0]))
    assert not feasible(mvc * (1.0 + 1e-6) + 1e-300)


def test_solution_is_immutable(model: DiffDriveModel) -> None:
    z1, z2 = line(0.7)
    sol = solve_time_optimal_path(
        coefficients_from_twist(model, z1, z2), np.linspace(0, 1, 50), *limits(model), 0, 0
    )
    with pytest.raises(ValueError):
        sol.sd[3] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        sol.duration = 1.0  # type: ignore[misc]
