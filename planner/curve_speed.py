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

import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .model import DiffDriveModel
from .path import Bezier5
from .spline import CubicSpline, KnotRule, curvature_knots

DENSE_POINTS = 129
_DENSE = np.linspace(0.0, 1.0, DENSE_POINTS)
_UNIT = np.linspace(0.0, 1.0, 33)  # zoom grid


def first_violation_speed(b: np.ndarray, c: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Smallest sd > 0 with |b sd^2 + c sd| = tau (inf if none): the end of the feasible
    interval [0, sd] of eq. 24 at one point and wheel.

    q(sd) = b sd^2 + c sd leaves 0 with the sign of c; mirrored to c' = |c| >= 0,
    b' = b sign(c), it reaches +tau first where c'^2 + 4 b' tau >= 0, at
    sd = 2 tau / (c' + sqrt(c'^2 + 4 b' tau)) (the cancellation-free root); otherwise it
    turns back (b' < 0) and reaches -tau at sd = (c' + sqrt(c'^2 - 4 b' tau)) / (2 |b'|).
    """
    b = np.asarray(b, dtype=float)
    c = np.asarray(c, dtype=float)
    cp = np.abs(c)
    bp = np.where(c < 0.0, -b, b)
    tb = 4.0 * tau * bp
    cc = cp * cp
    disc = cc + tb
    up = disc >= 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        x_up = 2.0 * tau / (cp + np.sqrt(np.where(up, disc, 0.0)))
        x_down = (cp + np.sqrt(np.where(up, 0.0, cc - tb))) / (2.0 * np.abs(bp))
    return np.where(up, x_up, x_down)


@dataclass(frozen=True, eq=False, init=False)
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

    def __init__(self, sd: float, sd_kin: float, sd_boundary: float, sd_dyn: float,
                 sd_paper: float, spline_correction: float, knots: np.ndarray,
                 adlc_peaks: tuple[tuple[float, int, float], ...]) -> None:
        # (the fields at once: optimal mode makes one per new corner)
        self.__dict__.update(sd=sd, sd_kin=sd_kin, sd_boundary=sd_boundary, sd_dyn=sd_dyn,
                             sd_paper=sd_paper, spline_correction=spline_correction,
                             knots=knots, adlc_peaks=adlc_peaks)


def curve_speed(model: DiffDriveModel, curve: Bezier5, rule: KnotRule | None = None) -> CurveSpeed:
    """Largest constant pseudovelocity on ``curve`` (eq. 24), the paper's way plus a check."""
    rule = rule or KnotRule()
    tau = model.tau_max
    consts = _constants(model)
    dense = _DENSE
    z1_d, z2_d = curve.zeta(dense)
    knots = curvature_knots(z1_d[:, 1] / z1_d[:, 0], rule)
    kin_d, dyn_d, _, _ = _limits(consts, z1_d, z2_d)
    # The true functions near their dense-grid minima are evaluated in the same call as the
    # knots (one evaluation of the curve instead of three).
    zoom_kin = _brackets(dense, kin_d)
    zoom_dyn = _brackets(dense, dyn_d)
    nk = len(knots)
    z1_a, z2_a = curve.zeta(np.concatenate((knots, zoom_kin, zoom_dyn)))
    kin_a, dyn_a, b_a, c_a = _limits(consts, z1_a, z2_a)

    # Steps 1-2: splines of sd_max, b, c on the knots; global minimum of the sd_max spline.
    b_k, c_k = b_a[:nk], c_a[:nk]
    spl = CubicSpline.fit(knots, np.column_stack((kin_a[:nk], b_k, c_k)))
    _, crit_vals = spl.critical_points()
    sd_kin = float(np.min(crit_vals[:, 0]))

    # Step 3: eq. 24 at the boundaries.
    sd_boundary = min(float(dyn_d[0]), float(dyn_d[-1]))  # the dense grid holds s = 0 and 1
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

    # Check against the true functions: the zoomed minima, refined by a parabola.
    nz = len(zoom_kin)
    sd_true_kin = min(float(kin_d.min()), _zoomed_min(kin_a[nk : nk + nz]))
    sd_true_dyn = min(float(dyn_d.min()), _zoomed_min(dyn_a[nk + nz :]))
    # A hair below the kinematic minimum, so that rounding never lifts a wheel above qd_max.
    sd = min(sd_paper, sd_true_kin * (1.0 - 1e-9), sd_true_dyn)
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


def _limits(
    consts: np.ndarray, z1: np.ndarray, z2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(sd_max(s) of eq. 20, the largest constant sd of eq. 24 at s, b(s), c(s)).

    eq. 19 written out per wheel (the hot path of paper mode: compiled, one point at a
    time, :func:`planner.optimal_kernels.curve_limits`; ``consts``: :func:`_constants`):
        w = J^-1 zeta',  b = M J^-1 zeta'' + k [w2 (w1 - w2), -w1 (w1 - w2)],  c = fv w,
        sd_max = min_i qd_max_i / |w_i|,  sd_eq24 = min_i first_violation_speed(b_i, c_i).
    """
    from .optimal_kernels import curve_limits  # (numba: loaded by the first Planner)

    return curve_limits(z1, z2, consts)


def _constants(model: DiffDriveModel) -> np.ndarray:
    """What :func:`_limits` needs of the model: R, L, M11, M12, k, fv, qd_max, tau_max."""
    (m11, m12), _ = model.M
    return np.array((model.robot.wheel_radius, model.robot.half_track, m11, m12, model.k,
                     *model.fv, *model.qd_max, *model.tau_max), dtype=float)


def _brackets(grid: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Finer grids over the four grid intervals around the smallest value and around the
    smallest one away from it (a narrow dip can hide next to a node that is not the
    smallest, and the two ends of a curve often tie)."""
    k1 = int(np.argmin(values))
    rest = values.copy()
    rest[max(k1 - 4, 0) : k1 + 5] = np.inf
    k2 = int(np.argmin(rest))
    best = np.array([k1, k2])
    lo = grid[np.maximum(best - 2, 0)]
    hi = grid[np.minimum(best + 2, len(grid) - 1)]
    return (lo[:, None] + (hi - lo)[:, None] * _UNIT[None, :]).ravel()


def _zoomed_min(values: np.ndarray) -> float:
    """Smallest value over the zoom grids of :func:`_brackets`, each parabola-refined."""
    return min(_parabola_min(part) for part in values.reshape(-1, len(_UNIT)))


def _parabola_min(values: np.ndarray) -> float:
    """Smallest value, refined by the parabola through it and its two neighbours."""
    k = int(np.argmin(values))
    best = float(values[k])
    if 0 < k < len(values) - 1:
        y0, y1, y2 = values[k - 1], values[k], values[k + 1]
        denom = y0 - 2.0 * y1 + y2
        if denom > 0.0:
            best = min(best, float(y1 - 0.125 * (y0 - y2) ** 2 / denom))
    return best


class CurveSpeedCache:
    """:func:`curve_speed` results by corner shape, for one robot.

    The curve of eq. 8 is fixed up to a rigid motion by the signed turn angle, r and m, and
    so are |f'|, kappa and kappa' along it (they are invariant under rotations and
    translations): online replanning meets the same corner again and again (each new
    way-point replans the corner it is heading for), and its speed is looked up instead of
    recomputed.  Bounded (least recently used out) and thread-safe.
    """

    def __init__(self, model: DiffDriveModel, size: int = 1024) -> None:
        self.model = model
        self.size = size
        self._items: OrderedDict[tuple, CurveSpeed] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(
        self, curve: Bezier5, turn: float, r: float, m: int, rule: KnotRule | None = None
    ) -> CurveSpeed:
        key = (round(turn, 12), round(r, 12), m, rule)
        with self._lock:
            found = self._items.get(key)
            if found is not None:
                self._items.move_to_end(key)
                self.hits += 1
                return found
        result = curve_speed(self.model, curve, rule)
        with self._lock:
            self.misses += 1
            self._items[key] = result
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return result

    def clear(self) -> None:
        with self._lock:
            self._items.clear()

    def warm(self) -> None:
        """Load the compiled limits now (compile them, the first time on a machine): one
        corner's speed, not kept, so that no plan waits for them."""
        curve_speed(self.model, Bezier5.corner((-0.1, 0.0), (0.0, 0.0), (0.0, 0.1), 3))
