"""Exact reference time-optimal timing law along a given path (numerical-integration TOPP).

Used by tests and benchmarks, not on the hot path.  The problem (MATH.md eq. 12-13, 19-20),
for a path parameter ``s`` in ``[s_0, S]`` and wheels ``i = 1, 2``::

    tau_i = m_i(s) sdd + b_i(s) sd^2 + c_i(s) sd,      |tau_i| <= tau_max_i
    |w_i(s) sd| <= qd_max_i,                            sd >= 0
    sd(s_0) = sd_start,  sd(S) = sd_end,                minimise T = int ds / sd

The friction term ``c_i sd`` is linear in ``sd``, so the constraints are not linear in
``x = sd^2 / 2`` and the usual TOPP-RA discretisation does not apply.  Instead the classic
phase-plane method is used in its "capped forward-backward" form:

1. Maximum velocity curve (MVC) at every grid point, in closed form (:func:`torque_mvc`,
   :func:`speed_mvc`).  The feasible ``sdd`` of wheel ``i`` (``m_i != 0``) is the interval
   centred on ``-p_i/m_i`` of half-width ``tau_max_i/|m_i|`` with ``p_i = b_i sd^2 + c_i sd``.
   Two such intervals intersect iff ``|p_1/m_1 - p_2/m_2| <= tau_1/|m_1| + tau_2/|m_2|``;
   multiplied by ``|m_1 m_2|`` this is division free and stays valid at a zero-effective-inertia
   point (``m_i = 0``, a "dynamic singularity", where it reduces to ``|p_i| <= tau_max_i``)::

       |(b_1 m_2 - b_2 m_1) sd^2 + (c_1 m_2 - c_2 m_1) sd| <= tau_1 |m_2| + tau_2 |m_1|

   The torque MVC is the smallest positive root of the two quadratics (left side = +-right
   side); it is > 0 because the left side vanishes at ``sd = 0``.  Only the connected part of
   the feasible set that contains ``sd = 0`` is used (with strong friction an isolated
   feasible island above it is possible in principle; it is ignored).
2. Backward pass: ``x = sd^2/2`` obeys ``dx/ds = sdd``.  From ``(S, sd_end)`` integrate
   ``dx/ds = sdd_min(s, sd)`` backwards with classical RK4 in ``s``, capping ``x`` by the MVC at
   every node.  The result ``sd_back(s)`` is the largest speed from which the end state can
   still be reached.
3. Forward pass: from ``(s_0, sd_start)`` integrate ``dx/ds = sdd_max(s, sd)`` with RK4,
   capping by ``min(MVC, sd_back)`` at every node.  The capped profile is the time-optimal one
   (bang-bang between maximum acceleration, maximum deceleration and sliding along the MVC).

Why ``x`` and RK4: ``dx/ds = sdd`` is bounded at ``sd = 0`` (``d sd/ds = sdd/sd`` is not), so
starting from or stopping at rest needs no special step; the right-hand side is smooth except
through ``sqrt(2 x)`` at ``x = 0`` (one step of reduced order).  The caps make the profile a
minimum of exact arcs, which converges as the grid is refined; RK4 keeps the per-arc error at
O(h^4), the coefficients being evaluated exactly at nodes and interval midpoints.

Zero-effective-inertia points: a wheel with ``|m_i| <= eps`` (``eps = 1e-12 max |m|``) gives no
``sdd`` bound (it bounds ``sd`` only, through the MVC); nothing is divided by ``m_i`` there.

Time: ``dt = 2 h / (sd_k + sd_{k+1})`` per interval, exact for constant ``sdd`` and finite at
rest (a trapezoid on ``1/sd`` is not).  On an interval that starts or ends at rest the friction
makes ``sdd`` vary like ``sqrt(sigma)`` (``sigma`` the distance from the rest point), which
would leave an O(h) error; there ``x = a sigma + beta sigma^(3/2)`` is integrated exactly,
``dt = 4 h / (sd_other + sqrt(2 |a| h))`` with ``a`` the node acceleration.  On intervals
lying on one acceleration or deceleration arc, where the slopes of ``x`` at both nodes are the
known bounds, ``int ds / sqrt(2 x)`` of the cubic Hermite ``x(s)`` is taken by 3-point
Gauss-Legendre instead.

Accelerations returned at the nodes are the bound of the arc the node lies on (maximum
acceleration, maximum deceleration), or, sliding along the MVC, the slope of ``x`` (central
difference) clipped into the feasible interval at that node; so every node sample satisfies the
torque limits exactly (up to rounding) and the speed limit by the cap.

Accuracy (measured, see the report in ``bench/reference_convergence.py``): O(h^1.5) in T when a
boundary is at rest, about O(h^2) otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .model import DiffDriveModel

__all__ = [
    "ReferenceSolution",
    "coefficients_from_twist",
    "sdd_bounds",
    "solve_time_optimal",
    "solve_time_optimal_path",
    "speed_mvc",
    "torque_mvc",
]

#: Relative threshold below which an effective inertia m_i counts as zero.
SINGULAR_RTOL = 1e-12

CoefficientFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


@dataclass(frozen=True, eq=False)
class ReferenceSolution:
    """Time-optimal phase-plane profile on a grid.

    Attributes (``N`` grid points):
        s:             grid (N,), increasing.
        sd:            pseudo-velocity at the nodes (N,).
        sdd:           pseudo-acceleration at the nodes (N,), inside the feasible interval.
        sdd_interval:  constant acceleration of each interval (N-1,),
                       ``(sd_{k+1}^2 - sd_k^2) / (2 h_k)`` (``t`` uses it only on intervals
                       that are not on a single acceleration or deceleration arc).
        t:             time at the nodes (N,), ``t[0] = 0``.
        duration:      ``t[-1]`` (``inf`` when infeasible).
        feasible:      whether a profile joining the boundary speeds exists.
        status:        ``"ok"`` or the reason of infeasibility.
        sd_mvc:        maximum velocity curve (torque and speed limits) at the nodes (N,).
        sd_mvc_torque: torque part of the MVC (N,).
        sd_back:       backward-reachable limit (N,): the largest speed at ``s_k`` from which
                       ``sd_end`` can still be reached.
    """

    s: np.ndarray
    sd: np.ndarray
    sdd: np.ndarray
    sdd_interval: np.ndarray
    t: np.ndarray
    duration: float
    feasible: bool
    status: str
    sd_mvc: np.ndarray
    sd_mvc_torque: np.ndarray
    sd_back: np.ndarray

    def __post_init__(self) -> None:
        for f in ("s", "sd", "sdd", "sdd_interval", "t", "sd_mvc", "sd_mvc_torque", "sd_back"):
            arr = np.array(getattr(self, f), dtype=float)  # private copy, read-only
            arr.flags.writeable = False
            object.__setattr__(self, f, arr)

    def sample(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, sd, sdd) at times ``t`` (clipped to ``[0, T]``).

        Within interval k (``tau = t - t_k``, ``dt_k = t_{k+1} - t_k``), constant acceleration
        ``a = (sd_{k+1} - sd_k) / dt_k`` in time:
            sd = sd_k + a tau,   s = s_k + h_k (sd_k tau + a tau^2/2) / ((sd_k + sd_{k+1}) dt_k/2)
        which meets every node at its time exactly (``t`` uses higher-order quadrature on
        acceleration and deceleration arcs, so ``a`` differs from ``sdd_interval`` by O(h^2)).
        ``sdd`` is the node acceleration interpolated linearly in time (feasible at the nodes;
        near rest ``sd`` grows like ``sqrt(s)`` and so does the friction term, which is linear
        in time but not in ``s``).
        """
        if not self.feasible:
            raise ValueError(f"no feasible profile: {self.status}")
        tt = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        k = np.clip(np.searchsorted(self.t, tt, side="right") - 1, 0, self.s.size - 2)
        dt = self.t[k + 1] - self.t[k]
        tau = np.clip(tt - self.t[k], 0.0, dt)
        sd0, sd1 = self.sd[k], self.sd[k + 1]
        a = (sd1 - sd0) / dt
        h = self.s[k + 1] - self.s[k]
        frac = (sd0 * tau + 0.5 * a * tau * tau) / (0.5 * (sd0 + sd1) * dt)
        frac = np.clip(frac, 0.0, 1.0)
        s = self.s[k] + h * frac
        sd = np.maximum(sd0 + a * tau, 0.0)
        sdd = self.sdd[k] + (self.sdd[k + 1] - self.sdd[k]) * (tau / dt)
        return s, sd, sdd


# ---------------------------------------------------------------------- limits
def _min_positive_root(A: np.ndarray, B: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Smallest positive root of ``A x^2 + B x - R = 0`` (inf if none), elementwise.

    Stable form: ``q = -(B + sgn(B) sqrt(B^2 + 4 A R)) / 2``, roots ``q / A`` and ``-R / q``
    (the latter stays exact when ``A = 0``: ``x = R / B``).
    """
    disc = B * B + 4.0 * A * R
    ok = disc >= 0.0
    sq = np.sqrt(np.where(ok, disc, 0.0))
    sgn = np.where(B >= 0.0, 1.0, -1.0)
    q = -0.5 * (B + sgn * sq)
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = np.where(q != 0.0, -R / np.where(q != 0.0, q, 1.0), np.inf)
        r2 = np.where(A != 0.0, q / np.where(A != 0.0, A, 1.0), np.inf)
    r1 = np.where(ok & np.isfinite(r1) & (r1 > 0.0), r1, np.inf)
    r2 = np.where(ok & np.isfinite(r2) & (r2 > 0.0), r2, np.inf)
    return np.minimum(r1, r2)


def _first_crossing(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Smallest ``x > 0`` with ``|A x^2 + B x| = K`` (K > 0); inf if ``|.| < K`` for all x."""
    return np.minimum(_min_positive_root(A, B, K), _min_positive_root(A, B, -K))


def _singular_mask(m: np.ndarray) -> np.ndarray:
    scale = float(np.max(np.abs(m))) if m.size else 0.0
    return np.abs(m) <= SINGULAR_RTOL * scale


def torque_mvc(m: np.ndarray, b: np.ndarray, c: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """Torque part of the maximum velocity curve, exact, shape (N,).

    Largest ``sd`` (first boundary above 0) for which the feasible ``sdd`` intervals of both
    wheels intersect::

        |(b1 m2 - b2 m1) sd^2 + (c1 m2 - c2 m1) sd| <= tau1 |m2| + tau2 |m1|

    and, for a wheel with ``m_i = 0`` (within ``SINGULAR_RTOL``), ``|b_i sd^2 + c_i sd| <= tau_i``.
    """
    m = np.asarray(m, dtype=float)
    b = np.asarray(b, dtype=float)
    c = np.asarray(c, dtype=float)
    tau = np.asarray(tau_max, dtype=float)
    sing = _singular_mask(m)
    A = b[:, 0] * m[:, 1] - b[:, 1] * m[:, 0]
    B = c[:, 0] * m[:, 1] - c[:, 1] * m[:, 0]
    K = tau[0] * np.abs(m[:, 1]) + tau[1] * np.abs(m[:, 0])
    both = sing[:, 0] & sing[:, 1]
    out = np.where(both, np.inf, _first_crossing(A, B, np.where(both, 1.0, K)))
    for i in range(2):
        single = _first_crossing(b[:, i], c[:, i], np.full(m.shape[0], tau[i]))
        out = np.where(sing[:, i], np.minimum(out, single), out)
    return out


def speed_mvc(w: np.ndarray, qd_max: np.ndarray) -> np.ndarray:
    """Speed part of the MVC: ``min_i qd_max_i / |w_i(s)|`` (inf where ``w = 0``), shape (N,)."""
    aw = np.abs(np.asarray(w, dtype=float))
    qd = np.asarray(qd_max, dtype=float)
    with np.errstate(divide="ignore"):
        lim = np.where(aw > 0.0, qd / np.where(aw > 0.0, aw, 1.0), np.inf)
    return np.min(lim, axis=-1)


def sdd_bounds(
    m: np.ndarray, b: np.ndarray, c: np.ndarray, tau_max: np.ndarray, sd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Feasible pseudo-acceleration interval ``[L, U]`` at the nodes for speeds ``sd`` (N,).

    For wheel i with ``m_i != 0``: ``sdd in ((-tau_i - p_i)/m_i, (tau_i - p_i)/m_i)`` ordered by
    the sign of ``m_i``, ``p_i = b_i sd^2 + c_i sd``.  Singular wheels (``m_i = 0``) are skipped
    (they bound ``sd`` only).  ``L > U`` means ``sd`` is above the torque MVC.
    """
    m = np.asarray(m, dtype=float)
    sd = np.asarray(sd, dtype=float)[:, None]
    tau = np.asarray(tau_max, dtype=float)
    sing = _singular_mask(m)
    p = np.asarray(b, dtype=float) * sd * sd + np.asarray(c, dtype=float) * sd
    mm = np.where(sing, 1.0, m)
    a1 = (-tau - p) / mm
    a2 = (tau - p) / mm
    lo = np.where(m > 0.0, a1, a2)
    hi = np.where(m > 0.0, a2, a1)
    lo = np.where(sing, -np.inf, lo)
    hi = np.where(sing, np.inf, hi)
    return np.max(lo, axis=1), np.min(hi, axis=1)


# ---------------------------------------------------------------------- integration
def _point_tables(
    m: np.ndarray, b: np.ndarray, c: np.ndarray, tau: np.ndarray, sing: np.ndarray
) -> list[tuple[tuple[float, float, float], ...]]:
    """Per point, per non-singular wheel: (b/m, c/m, tau/|m|) as Python floats.

    With these, the wheel's sdd interval is ``-(b/m) sd^2 - (c/m) sd +- tau/|m|``.
    """
    rows: list[tuple[tuple[float, float, float], ...]] = []
    for k in range(m.shape[0]):
        wheels = []
        for i in range(2):
            if not sing[k, i]:
                mi = float(m[k, i])
                wheels.append((float(b[k, i]) / mi, float(c[k, i]) / mi, float(tau[i]) / abs(mi)))
        rows.append(tuple(wheels))
    return rows


def _upper(row: tuple[tuple[float, float, float], ...], x: float) -> float:
    """Maximum sdd at state ``x = sd^2/2`` (min over wheels of the upper bound)."""
    sd = math.sqrt(2.0 * x) if x > 0.0 else 0.0
    u = math.inf
    for bm, cm, half in row:
        v = half - bm * sd * sd - cm * sd
        if v < u:
            u = v
    return u


def _lower(row: tuple[tuple[float, float, float], ...], x: float) -> float:
    """Minimum sdd at state ``x = sd^2/2`` (max over wheels of the lower bound)."""
    sd = math.sqrt(2.0 * x) if x > 0.0 else 0.0
    u = -math.inf
    for bm, cm, half in row:
        v = -half - bm * sd * sd - cm * sd
        if v > u:
            u = v
    return u


def _row_at(
    coef: tuple[np.ndarray, np.ndarray, np.ndarray],
    sigma: float,
    h: float,
    tau: np.ndarray,
    eps: float,
) -> tuple[tuple[float, float, float], ...]:
    """Row of :func:`_point_tables` at ``sigma`` in ``[0, h]``, the coefficients being the
    quadratic through their values at ``0, h/2, h`` (``coef`` entries of shape (3, 2))."""
    u = sigma / h
    lag = np.array([2.0 * (u - 0.5) * (u - 1.0), -4.0 * u * (u - 1.0), 2.0 * u * (u - 0.5)])
    m, b, c = (lag @ a for a in coef)
    sing = np.abs(m) <= eps
    return _point_tables(m[None, :], b[None, :], c[None, :], tau, sing[None, :])[0]


def _from_rest(
    coef: tuple[np.ndarray, np.ndarray, np.ndarray],
    caps: tuple[float, float, float],
    x0: float,
    h: float,
    tau: np.ndarray,
    eps: float,
    forward: bool,
    substeps: int = 24,
) -> float:
    """One grid step starting at (or near) rest, with graded RK4 sub-steps.

    At ``x = 0`` the right-hand side ``sdd(sqrt(2 x))`` is not Lipschitz (friction and the
    ``b sd^2`` term enter through ``sqrt(x)``), so a plain RK4 step loses accuracy (O(h^1.5) in
    ``x``, an O(h) time shift of the whole arc).  Sub-steps at ``sigma_j = h (j/J)^3`` shrink the
    first one to ``h / J^3``.  ``forward``: maximum acceleration from ``sigma = 0`` (node k);
    else maximum deceleration integrated backwards from node k+1 (``coef`` then ordered from
    k+1).  Returns ``x`` at ``sigma = h`` (capped by the MVC there).
    """
    bound = _upper if forward else _lower
    sgn = 1.0 if forward else -1.0
    cap0, capm, cap1 = caps

    def cap_at(sig: float) -> float:
        u = sig / h
        return (
            2.0 * (u - 0.5) * (u - 1.0) * cap0
            - 4.0 * u * (u - 1.0) * capm
            + 2.0 * u * (u - 0.5) * cap1
        )

    def f(sig: float, x: float) -> float:
        xc = min(max(x, 0.0), max(cap_at(sig), 0.0))
        return sgn * bound(_row_at(coef, sig, h, tau, eps), xc)

    x = x0
    grid = [h * (j / substeps) ** 3 for j in range(substeps + 1)]
    for a, b_ in zip(grid[:-1], grid[1:], strict=True):
        d = b_ - a
        k1 = f(a, x)
        k2 = f(a + 0.5 * d, x + 0.5 * d * k1)
        k3 = f(a + 0.5 * d, x + 0.5 * d * k2)
        k4 = f(b_, x + d * k3)
        x = max(x + d * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0, 0.0)
    return x


_GL_U = np.array([0.5 - math.sqrt(15.0) / 10.0, 0.5, 0.5 + math.sqrt(15.0) / 10.0])
_GL_W = np.array([5.0, 8.0, 5.0]) / 18.0


def _hermite_time(
    x0: np.ndarray,
    x1: np.ndarray,
    f0: np.ndarray,
    f1: np.ndarray,
    h: np.ndarray,
    fallback: np.ndarray,
) -> np.ndarray:
    """Per interval ``int_0^h ds / sqrt(2 x(s))`` with ``x`` the cubic Hermite of (x0, f0),
    (x1, f1), by 3-point Gauss-Legendre; ``fallback`` where ``x`` is not positive."""
    u = _GL_U[:, None]
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2
    xq = h00 * x0 + h10 * h * f0 + h01 * x1 + h11 * h * f1
    ok = np.all(xq > 0.0, axis=0) & np.isfinite(f0) & np.isfinite(f1)
    with np.errstate(divide="ignore", invalid="ignore"):
        val = h * np.sum(_GL_W[:, None] / np.sqrt(2.0 * np.where(xq > 0.0, xq, 1.0)), axis=0)
    return np.where(ok, val, fallback)


def _solve(
    s: np.ndarray,
    node: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    mid: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    tau_max: np.ndarray,
    qd_max: np.ndarray,
    sd_start: float,
    sd_end: float,
) -> ReferenceSolution:
    """Core solver: coefficients (m, b, c, w) at the N nodes and the N-1 interval midpoints."""
    n = s.size
    m_n, b_n, c_n, w_n = node
    m_m, b_m, c_m, w_m = mid
    all_m = np.concatenate((m_n, m_m))
    scale = float(np.max(np.abs(all_m)))
    eps = SINGULAR_RTOL * scale
    sing_n = np.abs(m_n) <= eps
    sing_m = np.abs(m_m) <= eps

    mvc_tq_n = torque_mvc(m_n, b_n, c_n, tau_max)
    mvc_n = np.minimum(mvc_tq_n, speed_mvc(w_n, qd_max))
    mvc_m = np.minimum(torque_mvc(m_m, b_m, c_m, tau_max), speed_mvc(w_m, qd_max))
    if not (np.all(np.isfinite(mvc_n)) and np.all(np.isfinite(mvc_m))):
        raise ValueError("the maximum velocity curve is unbounded (w = 0 on the path?)")
    xmax_n = [0.5 * v * v for v in mvc_n.tolist()]
    xmax_m = [0.5 * v * v for v in mvc_m.tolist()]
    rows_n = _point_tables(m_n, b_n, c_n, tau_max, sing_n)
    rows_m = _point_tables(m_m, b_m, c_m, tau_max, sing_m)
    hs = np.diff(s).tolist()

    def clamp(x: float, cap: float) -> float:
        return 0.0 if x < 0.0 else (cap if x > cap else x)

    x_end = 0.5 * sd_end * sd_end
    x_start = 0.5 * sd_start * sd_start
    nan = np.full(n, np.nan)

    def fail(status: str, sd_back: np.ndarray) -> ReferenceSolution:
        return ReferenceSolution(
            s=s,
            sd=nan,
            sdd=nan,
            sdd_interval=nan[:-1],
            t=nan,
            duration=math.inf,
            feasible=False,
            status=status,
            sd_mvc=mvc_n,
            sd_mvc_torque=mvc_tq_n,
            sd_back=sd_back,
        )

    tol = 1e-9
    if sd_start > mvc_n[0] * (1.0 + tol) or sd_end > mvc_n[-1] * (1.0 + tol):
        return fail("a boundary speed is above the maximum velocity curve", nan)
    x_end = min(x_end, xmax_n[-1])

    # Backward pass: maximum deceleration, integrated from the end, capped by the MVC.
    xb = [0.0] * n
    back_free = [False] * n  # node k reached from k+1 at maximum deceleration, not capped
    xb[-1] = x_end
    for k in range(n - 2, -1, -1):
        h = hs[k]
        x1 = xb[k + 1]
        rn1, rm, rn0 = rows_n[k + 1], rows_m[k], rows_n[k]
        cm, c0 = xmax_m[k], xmax_n[k]
        k1 = _lower(rn1, x1)
        k2 = _lower(rm, clamp(x1 - 0.5 * h * k1, cm))
        k3 = _lower(rm, clamp(x1 - 0.5 * h * k2, cm))
        k4 = _lower(rn0, clamp(x1 - h * k3, c0))
        xb_free = x1 - h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
        if k == n - 2 and x1 < abs(k1) * h:
            coef = tuple(
                np.stack((a_n[k + 1], a_m[k], a_n[k]))
                for a_n, a_m in ((m_n, m_m), (b_n, b_m), (c_n, c_m))
            )
            xb_free = _from_rest(coef, (xmax_n[k + 1], cm, c0), x1, h, tau_max, eps, False)
        back_free[k] = xb_free < c0
        xb[k] = clamp(xb_free, c0)
    sd_back = np.sqrt(2.0 * np.asarray(xb))
    if x_start > xb[0] * (1.0 + 2.0 * tol) + 1e-300:
        return fail("sd_start too high: the end speed cannot be reached decelerating", sd_back)

    # Forward pass: maximum acceleration, capped by min(MVC, backward limit).
    xf = [0.0] * n
    fwd_free = [False] * n  # node k reached from k-1 at maximum acceleration, not capped
    xf[0] = min(x_start, xb[0])
    for k in range(n - 1):
        h = hs[k]
        x0 = xf[k]
        rn0, rm, rn1 = rows_n[k], rows_m[k], rows_n[k + 1]
        cm, c1 = xmax_m[k], xmax_n[k + 1]
        k1 = _upper(rn0, x0)
        k2 = _upper(rm, clamp(x0 + 0.5 * h * k1, cm))
        k3 = _upper(rm, clamp(x0 + 0.5 * h * k2, cm))
        k4 = _upper(rn1, clamp(x0 + h * k3, c1))
        xf_free = x0 + h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
        if k == 0 and x0 < abs(k1) * h:
            coef = tuple(
                np.stack((a_n[0], a_m[0], a_n[1]))
                for a_n, a_m in ((m_n, m_m), (b_n, b_m), (c_n, c_m))
            )
            xf_free = _from_rest(coef, (xmax_n[0], cm, c1), x0, h, tau_max, eps, True)
        cap = min(c1, xb[k + 1])
        fwd_free[k + 1] = xf_free < cap
        xf[k + 1] = clamp(xf_free, cap)
    if xf[-1] < x_end * (1.0 - 2.0 * tol):
        return fail("sd_end too high: it cannot be reached accelerating", sd_back)
    xf[-1] = x_end

    x = np.asarray(xf)
    sd = np.sqrt(2.0 * x)
    h_arr = np.diff(s)
    sdd_interval = np.diff(x) / h_arr
    vsum = sd[:-1] + sd[1:]
    if np.any(vsum <= 0.0):
        return fail("the profile stalls (sd = 0 on a whole interval)", sd_back)
    dt = 2.0 * h_arr / vsum
    # Node accelerations: the bound of the arc the node lies on (maximum acceleration if the
    # next node is reached uncapped, maximum deceleration on the backward arc), else (sliding
    # on the MVC) the slope of x, clipped into the feasible interval.
    est = np.gradient(x, s) if n > 2 else np.full(n, sdd_interval[0])
    lo, hi = sdd_bounds(m_n, b_n, c_n, tau_max, sd)
    on_back = x == np.asarray(xb)
    free_in = np.asarray(fwd_free)
    free_in[0] = not on_back[0]
    free_out = np.append(free_in[1:], False)
    acc = free_out | (free_in & ~on_back)
    dec = on_back & np.asarray(back_free) & ~acc
    dec[-1] = not acc[-1]
    est = np.where(acc, hi, np.where(dec, lo, est))
    sdd = np.minimum(np.maximum(est, lo), hi)
    # On intervals lying on one arc (maximum acceleration or maximum deceleration) the slopes
    # of x at both ends are known: integrate 1/sqrt(2 x) of the cubic Hermite x(s) by 3-point
    # Gauss-Legendre (O(h^4) per arc instead of the O(h^2) of the constant-acceleration rule).
    free_arr = np.asarray(fwd_free)
    on_acc = free_arr[1:]
    on_dec = on_back[:-1] & on_back[1:] & np.asarray(back_free)[:-1] & ~on_acc
    f0 = np.where(on_acc, hi[:-1], lo[:-1])
    f1 = np.where(on_acc, hi[1:], lo[1:])
    use = on_acc | on_dec
    if np.any(use):
        dt = np.where(use, _hermite_time(x[:-1], x[1:], f0, f1, h_arr, dt), dt)
    # Intervals touching rest: x(sigma) = a sigma + beta sigma^(3/2) + O(sigma^2) (friction makes
    # sdd vary like sqrt(sigma)), integrated exactly: dt = 4 h / (sd_other + sqrt(2 |a| h)).
    if sd[0] == 0.0 and sdd[0] > 0.0:
        dt[0] = 4.0 * h_arr[0] / (sd[1] + math.sqrt(2.0 * sdd[0] * h_arr[0]))
    if sd[-1] == 0.0 and sdd[-1] < 0.0:
        dt[-1] = 4.0 * h_arr[-1] / (sd[-2] + math.sqrt(-2.0 * sdd[-1] * h_arr[-1]))
    t = np.concatenate(([0.0], np.cumsum(dt)))
    return ReferenceSolution(
        s=s,
        sd=sd,
        sdd=sdd,
        sdd_interval=sdd_interval,
        t=t,
        duration=float(t[-1]),
        feasible=True,
        status="ok",
        sd_mvc=mvc_n,
        sd_mvc_torque=mvc_tq_n,
        sd_back=sd_back,
    )


# ---------------------------------------------------------------------- public API
def _check_inputs(
    s: np.ndarray, tau_max: np.ndarray, qd_max: np.ndarray, sd_start: float, sd_end: float
) -> None:
    if s.ndim != 1 or s.size < 2:
        raise ValueError("s must be a 1-D grid of at least 2 points")
    if not np.all(np.isfinite(s)) or np.any(np.diff(s) <= 0.0):
        raise ValueError("s must be finite and strictly increasing")
    for name, arr in (("tau_max", tau_max), ("qd_max", qd_max)):
        if arr.shape != (2,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
            raise ValueError(f"{name} must be two finite positive numbers")
    for name, v in (("sd_start", sd_start), ("sd_end", sd_end)):
        if not math.isfinite(v) or v < 0.0:
            raise ValueError(f"{name} must be finite and >= 0, got {v!r}")


def _as_coeffs(n: int, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    out = []
    for a in arrays:
        arr = np.asarray(a, dtype=float)
        if arr.shape != (n, 2) or not np.all(np.isfinite(arr)):
            raise ValueError(f"coefficient arrays must be finite with shape ({n}, 2)")
        out.append(arr)
    return tuple(out)


def solve_time_optimal(
    s: np.ndarray,
    m: np.ndarray,
    b: np.ndarray,
    c: np.ndarray,
    w: np.ndarray,
    tau_max: np.ndarray,
    qd_max: np.ndarray,
    sd_start: float,
    sd_end: float,
) -> ReferenceSolution:
    """Time-optimal profile for coefficients sampled at the grid ``s`` (N,).

    ``m, b, c, w``: shape (N, 2), ``tau = m sdd + b sd^2 + c sd``, ``qd = w sd``.  Between nodes
    the coefficients are taken as linear in ``s`` (the RK4 midpoint stages use the average of
    the two nodes), so the result converges at O(h^2) to the smooth problem; use
    :func:`solve_time_optimal_path` (exact midpoints) for the O(h^4) integration.
    """
    s = np.asarray(s, dtype=float)
    tau = np.asarray(tau_max, dtype=float)
    qd = np.asarray(qd_max, dtype=float)
    _check_inputs(s, tau, qd, float(sd_start), float(sd_end))
    node = _as_coeffs(s.size, m, b, c, w)
    mid = tuple(0.5 * (a[:-1] + a[1:]) for a in node)
    return _solve(s, node, mid, tau, qd, float(sd_start), float(sd_end))  # type: ignore[arg-type]


def solve_time_optimal_path(
    coeffs: CoefficientFunction,
    s: np.ndarray,
    tau_max: np.ndarray,
    qd_max: np.ndarray,
    sd_start: float,
    sd_end: float,
) -> ReferenceSolution:
    """Time-optimal profile for a path given by ``coeffs(s) -> (m, b, c, w)`` (each (P, 2)).

    ``s`` is the grid (N,), uniform or refined by the caller (e.g. ``np.linspace(0, S, N)``).
    ``coeffs`` is evaluated once, vectorised, on the nodes and the interval midpoints, which
    the RK4 stages use exactly.
    """
    s = np.asarray(s, dtype=float)
    tau = np.asarray(tau_max, dtype=float)
    qd = np.asarray(qd_max, dtype=float)
    _check_inputs(s, tau, qd, float(sd_start), float(sd_end))
    n = s.size
    pts = np.concatenate((s, 0.5 * (s[:-1] + s[1:])))
    values = _as_coeffs(2 * n - 1, *coeffs(pts))
    node = tuple(v[:n] for v in values)
    mid = tuple(v[n:] for v in values)
    return _solve(s, node, mid, tau, qd, float(sd_start), float(sd_end))  # type: ignore[arg-type]


def coefficients_from_twist(
    model: DiffDriveModel,
    zeta1: Callable[[np.ndarray], np.ndarray],
    zeta2: Callable[[np.ndarray], np.ndarray],
) -> CoefficientFunction:
    """Coefficient function for :func:`solve_time_optimal_path` from ``zeta'(s)``, ``zeta''(s)``.

    ``zeta1(s)``, ``zeta2(s)`` return shape (P, 2); the result maps ``s`` to
    ``(m, b, c, w)`` of eq. 19 with ``w = J^-1 zeta'``.
    """

    def coeffs(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        z1 = np.asarray(zeta1(s), dtype=float)
        z2 = np.asarray(zeta2(s), dtype=float)
        m, b, c = model.path_coefficients(z1, z2)
        return m, b, c, z1 @ model.J_inv.T

    return coeffs
