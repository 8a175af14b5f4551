"""Paths with known answers for the exact reference solver (``reference.py``): the twists of
a straight line and of a curvature bump, and the closed-form bang-bang time on the line.

``tests/test_reference.py`` checks the solver on them and ``bench/reference_convergence.py``
measures its convergence on them.  A path is given as its twist callables
``zeta'(s)``, ``zeta''(s)`` (arrays of shape (n, 2): linear and angular), as
``coefficients_from_twist`` takes them.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq


def line(length: float):
    """Straight line, s in [0, 1]: zeta' = [length, 0], zeta'' = 0."""

    def z1(s: np.ndarray) -> np.ndarray:
        return np.tile([length, 0.0], (np.size(s), 1))

    def z2(s: np.ndarray) -> np.ndarray:
        return np.zeros((np.size(s), 2))

    return z1, z2


def bump_curve(kappa0: float, length: float):
    """Arc-length path (|f'| = 1), curvature kappa(s) = kappa0 sin^2(pi s / length).

    Curvature and its derivative vanish at both ends (clothoid-like entry and exit):
        zeta' = [1, kappa],  zeta'' = [0, kappa'],  kappa' = kappa0 (pi/length) sin(2 pi s/length)
    heading theta(s) = kappa0 (s/2 - length sin(2 pi s/length) / (4 pi)).
    """
    k = math.pi / length

    def kappa(s):
        return kappa0 * np.sin(k * s) ** 2

    def z1(s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        return np.stack((np.ones_like(s), kappa(s)), axis=-1)

    def z2(s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        return np.stack((np.zeros_like(s), kappa0 * k * np.sin(2.0 * k * s)), axis=-1)

    def theta(s):
        return kappa0 * (s / 2.0 - np.sin(2.0 * k * s) / (4.0 * k))

    return z1, z2, theta


def line_closed_form(m: float, c: float, tau: float, sd0: float, sd1: float) -> float:
    """Bang-bang time on a line s in [0, 1], tau = m sdd + c sd, torque limit only.

    Accelerating at +tau: sdd = (tau - c sd)/m, V = tau/c; in the phase plane
        s_acc(v) = (m/c) (-v - V ln(1 - v/V)),   t_acc(v) = -(m/c) ln(1 - v/V)   (from rest).
    Decelerating at -tau from v down to sd1: sdd = -(tau + c sd)/m,
        D(v) = (m/c) ((v - sd1) - V ln((V + v)/(V + sd1))),  t_dec(v) = (m/c) ln((V + v)/(V + sd1)).
    Switch speed v*: s_acc(v*) - s_acc(sd0) + D(v*) = 1.
    """
    V = tau / c
    k = m / c

    def s_acc(v):
        return k * (-v - V * math.log1p(-v / V))

    def dist_dec(v):
        return k * ((v - sd1) - V * math.log((V + v) / (V + sd1)))

    vs = brentq(
        lambda v: s_acc(v) - s_acc(sd0) + dist_dec(v) - 1.0,
        max(sd0, sd1),
        V * (1.0 - 1e-15),
        xtol=1e-16,
        rtol=1e-15,
    )
    return -k * math.log1p(-vs / V) + k * math.log1p(-sd0 / V) + k * math.log((V + vs) / (V + sd1))
