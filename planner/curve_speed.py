"""Constant pseudovelocity on a fifth-order Bezier curve (Section IV-B, eq. 24).

With sdd = 0 the torque along the curve is tau_i(s) = b_i(s) sd^2 + c_i(s) sd, so the
largest constant sd satisfies
    -|tau_max_i| <= b_i(s) sd^2 + c_i(s) sd <= |tau_max_i|   and   sd <= sd_max(s)   for all s.
The paper's steps (Algorithm 1, steps 6-7):
  1. knots spaced by curvature (Fig. 7-8); cubic splines of sd_max(s), b(s), c(s);
  2. sd_kin = global minimum of the sd_max spline (Fig. 10);
  3. sd_boundary = the solution of (24) at s = 0 and s = 1; sd_dyn_0 = min(sd_kin, sd_boundary);
  4. the approximated dynamic limit curve (ADLC): the torque spline at sd_dyn_0; at each local
     maximum where the torque is exceeded, solve (24) there for sd_dyn_k (Fig. 11);
  5. sd_dyn = min_k sd_dyn_k.
Then, beyond the paper, the result is checked against the true functions on a dense grid
(with a zoom on the worst point) and lowered where the splines were optimistic, so that
the limits hold exactly; :attr:`CurveSpeed.spline_correction` reports by how much.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import DiffDriveModel
from .path import Bezier5
from .spline import CubicSpline, KnotRule, curvature_knots

DENSE_POINTS = 129
_DENSE = np.linspace(0.0, 1.0, DENSE_POINTS)


def first_violation_speed(b: np.ndarray, c: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Smallest sd > 0 with |b sd^2 + c sd| = tau (inf if none): the end of the feasible
    interval [0, sd] of eq. 24 at one point and wheel.  Roots of b x^2 + c x - sigma tau = 0,
    sigma = +-1, by the cancellation-free pair x1 = q/b, x2 = -sigma tau/q."""
    b, c = np.broadcast_arrays(np.asarray(b, dtype=float), np.asarray(c, dtype=float))
    tau_b = np.broadcast_to(tau, b.shape)
    st = np.stack((tau_b, -tau_b))  # sigma * tau
    disc = c * c + 4.0 * b * st
    bad = disc < 0.0
    root = np.sqrt(np.abs(disc))
    q = -0.5 * (c + np.copysign(root, c))
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.concatenate((q / b, -st / q))
    bad2 = np.concatenate((bad, bad))
    x[bad2 | ~(x > 0.0)] = np.inf
    return np.min(x, axis=0)


@dataclass(frozen=True, eq=False)
class CurveSpeed:
    """Result of eq. 24 on one curve."""

    sd: float  # the constant pseudovelocity to use
    sd_kin: float  # global minimum of the sd_max spline (step 6)
    sd_boundary: float  # eq. 24 at s = 0 and s = 1
    sd_dyn: float  # after the ADLC peaks (step 7); inf if no torque limit binds
    sd_paper: float  # min(sd_kin, sd_boundary, sd_dyn): the paper's value
    spline_correction: float  # sd / sd_paper <= 1 (1.0: the splines were exact enough)
    knots: np.ndarray
    adlc_peaks: tuple[tuple[float, int, float], ...]  # (s, wheel, torque at sd_dyn_0)


def _sd_max_from_w(model: DiffDriveModel, w: np.ndarray) -> np.ndarray:
    return np.min(model.qd_max / np.maximum(w, 1e-300), axis=-1)


def solve_eq24(b: np.ndarray, c: np.ndarray, tau: np.ndarray) -> float:
    """Largest constant sd that keeps all given points and wheels within the torque limit."""
    return float(np.min(first_violation_speed(b, c, tau)))


def curve_speed(model: DiffDriveModel, curve: Bezier5, rule: KnotRule | None = None) -> CurveSpeed:
    """Largest constant pseudovelocity on ``curve`` (eq. 24), the paper's way plus a check."""
    rule = rule or KnotRule()
    tau = model.tau_max
    dense = _DENSE
    z1_d, z2_d = curve.zeta(dense)
    kappa = z1_d[:, 1] / z1_d[:, 0]
    knots = curvature_knots(kappa, rule)

    # Steps 1-2: splines of sd_max, b, c on the knots; global minimum of the sd_max spline.
    z1_k, z2_k = curve.zeta(knots)
    _, b_k, c_k = model.path_coefficients(z1_k, z2_k)
    sdmax_k = _sd_max_from_w(model, np.abs(z1_k @ model.J_inv.T))
    spl = CubicSpline.fit(knots, np.column_stack((sdmax_k, b_k, c_k)))
    _, crit_vals = spl.critical_points()
    sd_kin = float(np.min(crit_vals[:, 0]))

    # Step 3: eq. 24 at the boundaries.
    ends = [0, -1]
    sd_boundary = solve_eq24(b_k[ends], c_k[ends], tau)
    sd0 = min(sd_kin, sd_boundary)

    # Step 4: ADLC = torque spline at sd0; solve eq. 24 at every violated local maximum.
    weights = np.zeros((5, 2))
    weights[1, 0] = weights[2, 1] = sd0 * sd0
    weights[3, 0] = weights[4, 1] = sd0
    s_pts, vals = spl.combine(weights).critical_points()
    over = np.abs(vals) > tau * (1.0 + 1e-9)
    peaks: list[tuple[float, int, float]] = []
    sd_dyn = np.inf
    if np.any(over):
        rows, wheels = np.nonzero(over)
        s_over = s_pts[rows, wheels]
        coeff = spl(s_over)
        sd_k = first_violation_speed(
            coeff[np.arange(len(rows)), 1 + wheels],
            coeff[np.arange(len(rows)), 3 + wheels],
            tau[wheels],
        )
        sd_dyn = float(np.min(sd_k))
        peaks = [
            (float(s), int(w), float(v))
            for s, w, v in zip(s_over, wheels, vals[rows, wheels], strict=True)
        ]
    sd_paper = min(sd0, sd_dyn)

    # Check against the true functions (dense grid, zoom on the worst point of each limit).
    w_d = np.abs(z1_d @ model.J_inv.T)
    _, b_d, c_d = model.path_coefficients(z1_d, z2_d)
    sd_true_kin = _zoom_min(
        lambda s: _sd_max_from_w(model, np.abs(curve.zeta(s)[0] @ model.J_inv.T)),
        dense,
        _sd_max_from_w(model, w_d),
        rounds=1,
    ) * (1.0 - 1e-9)  # a hair below, so that rounding never lifts a wheel above qd_max
    sd_true_dyn = _zoom_min(
        lambda s: _dyn_limit(model, curve, s),
        dense,
        np.min(first_violation_speed(b_d, c_d, tau), axis=-1),
        rounds=1,
    )
    sd = min(sd_paper, sd_true_kin, sd_true_dyn)
    return CurveSpeed(
        sd=sd,
        sd_kin=sd_kin,
        sd_boundary=sd_boundary,
        sd_dyn=float(sd_dyn),
        sd_paper=sd_paper,
        spline_correction=sd / sd_paper,
        knots=knots,
        adlc_peaks=tuple(peaks),
    )


def _dyn_limit(model: DiffDriveModel, curve: Bezier5, s: np.ndarray) -> np.ndarray:
    z1, z2 = curve.zeta(s)
    _, b, c = model.path_coefficients(z1, z2)
    return np.min(first_violation_speed(b, c, model.tau_max), axis=-1)


def _zoom_min(
    fun, grid: np.ndarray, values: np.ndarray, rounds: int = 2, points: int = 17
) -> float:
    """Minimum of a smooth function on [0, 1] from its values on a grid: zooms around the
    best point, then a parabola through the last three points."""
    for _ in range(rounds):
        k = int(np.argmin(values))
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
        grid = np.linspace(lo, hi, points)
        values = fun(grid)
    k = int(np.argmin(values))
    best = float(values[k])
    if 0 < k < len(grid) - 1:
        y0, y1, y2 = values[k - 1], values[k], values[k + 1]
        denom = y0 - 2.0 * y1 + y2
        if denom > 0.0:
            best = min(best, float(y1 - 0.125 * (y0 - y2) ** 2 / denom))
    return best
