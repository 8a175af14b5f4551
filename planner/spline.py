"""Cubic splines on curvature-spaced knots (Section IV-B, Fig. 7-8).

The paper approximates sd_max(s), b(s) and c(s) along a curve by cubic splines whose knots
are spaced by curvature: the step ds shrinks as |kappa| grows, by a quadratic law between
(kappa_min, ds_max) and (kappa_max, ds_min).  The splines are then searched in closed form
for their global minimum (sd_kin) and their local maxima (the ADLC torque peaks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class KnotRule:
    """Quadratic step-size law of Fig. 8 (s is the curve parameter in [0, 1])."""

    ds_max: float = 0.1
    ds_min: float = 0.02
    kappa_min: float = 0.0
    kappa_max: float = 20.0  # [1/m]

    def step(self, kappa: float) -> float:
        """ds = ds_min + (ds_max - ds_min) (1 - u)^2, u = (|k| - k_min)/(k_max - k_min), clipped."""
        u = (abs(kappa) - self.kappa_min) / (self.kappa_max - self.kappa_min)
        u = min(max(u, 0.0), 1.0)
        return self.ds_min + (self.ds_max - self.ds_min) * (1.0 - u) ** 2


def curvature_knots(kappa_grid: np.ndarray, rule: KnotRule) -> np.ndarray:
    """March s_h = s_{h-1} + ds from 0 to 1 (Fig. 7), ds from the curvature at s_{h-1} and,
    so that a step does not jump over a curvature peak, no larger than the step that the
    largest |kappa| inside the step would ask for.  kappa is given on a uniform grid."""
    n = len(kappa_grid) - 1
    kap = np.abs(kappa_grid).tolist()
    ds_min, span = rule.ds_min, rule.ds_max - rule.ds_min
    k_min, inv = rule.kappa_min, 1.0 / (rule.kappa_max - rule.kappa_min)

    def step(kappa: float) -> float:  # KnotRule.step, inlined for the hot loop
        u = min(max((kappa - k_min) * inv, 0.0), 1.0)
        return ds_min + span * (1.0 - u) * (1.0 - u)

    knots = [0.0]
    s = 0.0
    while True:
        i = min(int(s * n), n - 1)
        ds = step(kap[i] + (kap[i + 1] - kap[i]) * (s * n - i))
        j = min(int((s + ds) * n) + 1, n)
        ds = min(ds, step(max(kap[i : j + 1])))
        s += ds
        if s >= 1.0 - 0.5 * ds_min:
            break
        knots.append(s)
    knots.append(1.0)
    return np.array(knots)


@dataclass(frozen=True, eq=False)
class CubicSpline:
    """Natural cubic spline through (x_j, y_j), several value columns at once.

    On [x_j, x_{j+1}], with t = x - x_j: S(t) = y_j + B_j t + C_j t^2 + D_j t^3.
    """

    x: np.ndarray  # (n,)
    y: np.ndarray  # (n, k)
    B: np.ndarray  # (n-1, k)
    C: np.ndarray
    D: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray, y: np.ndarray) -> CubicSpline:
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if y.ndim == 1:
            y = y[:, None]
        n = len(x)
        h = x[1:] - x[:-1]
        dy = (y[1:] - y[:-1]) / h[:, None]
        moments = np.zeros_like(y)
        if n > 2:
            # Tridiagonal system of the natural spline for the interior second derivatives.
            A = np.zeros((n - 2, n - 2))
            idx = np.arange(n - 2)
            A[idx, idx] = 2.0 * (h[:-1] + h[1:])
            A[idx[1:], idx[:-1]] = h[1:-1]
            A[idx[:-1], idx[1:]] = h[1:-1]
            rhs = 6.0 * (dy[1:] - dy[:-1])
            moments[1:-1] = np.linalg.solve(A, rhs)
        m0, m1 = moments[:-1], moments[1:]
        hh = h[:, None]
        B = dy - hh * (2.0 * m0 + m1) / 6.0
        C = 0.5 * m0
        D = (m1 - m0) / (6.0 * hh)
        return cls(x, y, B, C, D)

    def __call__(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        j = np.minimum(np.maximum(np.searchsorted(self.x, s, side="right") - 1, 0), len(self.x) - 2)
        t = (s - self.x[j])[..., None]
        return self.y[j] + t * (self.B[j] + t * (self.C[j] + t * self.D[j]))

    def combine(self, weights: np.ndarray) -> CubicSpline:
        """The spline of a fixed linear combination of the columns: y @ weights."""
        w = np.asarray(weights, dtype=float)
        return CubicSpline(self.x, self.y @ w, self.B @ w, self.C @ w, self.D @ w)

    def critical_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Knots and interior stationary points of every column: (s (p, k), value (p, k)).

        S'(t) = a t^2 + b t + c with a = 3D, b = 2C, c = B; its roots by the
        cancellation-free pair t1 = q/a, t2 = c/q, q = -(b + sign(b) sqrt(b^2 - 4ac))/2
        (t2 is the root of the linear case a = 0).  Roots outside (0, h) are replaced by
        t = 0, which only repeats a knot.
        """
        h = (self.x[1:] - self.x[:-1])[:, None]
        a, b, c = 3.0 * self.D, 2.0 * self.C, self.B
        disc = b * b - 4.0 * a * c
        with np.errstate(divide="ignore", invalid="ignore"):
            q = -0.5 * (b + np.copysign(np.sqrt(disc), b))
            t1 = q / a
            t2 = c / q
        t1 = np.where((t1 > 0.0) & (t1 < h), t1, 0.0)  # NaN (disc < 0) compares False
        t2 = np.where((t2 > 0.0) & (t2 < h), t2, 0.0)
        x0 = self.x[:-1, None]
        s_pts = np.concatenate((np.broadcast_to(self.x[:, None], self.y.shape), x0 + t1, x0 + t2))
        values = np.concatenate((self.y, self._eval_local(t1), self._eval_local(t2)))
        return s_pts, values

    def _eval_local(self, t: np.ndarray) -> np.ndarray:
        return self.y[:-1] + t * (self.B + t * (self.C + t * self.D))
