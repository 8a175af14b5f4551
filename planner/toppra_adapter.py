"""TOPP-RA (PyPI ``toppra``) on the wheel-space path of a planar path, with this model's
constraints: the comparison baseline of ``bench/optimal_bench.py`` and
``bench/reference_convergence.py``.

The wheel angles are q(s) with q'(s) = J^-1 zeta'(s) and q''(s) = J^-1 zeta''(s), and the
torque constraint uses the model's inverse dynamics M qdd + Coriolis(qd) (+ fv qd): toppra
then turns the friction term fv q' sd into a term in sd^2, which is why it exceeds the
torque limit under the real model (MATH.md, pitfalls).

toppra is an optional dependency (extras ``test`` and ``bench``), imported at the first call;
``twr.planner`` does not import this module.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .model import DiffDriveModel

Twist = Callable[[np.ndarray], np.ndarray]


def toppra_profile(
    model: DiffDriveModel,
    zeta1: Twist,
    zeta2: Twist,
    length: float,
    grid_points: int,
    sd0: float = 0.0,
    sd1: float = 0.0,
    *,
    friction: bool = True,
    q: Twist | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(grid, sd, sdd per interval) of TOPP-RA on [0, length], or None if it fails.

    ``q`` gives the wheel angles themselves; without it they are zeros (nothing in the
    model depends on them)."""
    import toppra
    from toppra import constraint as tc
    from toppra.interpolator import AbstractGeometricPath

    jinv = model.J_inv

    class WheelPath(AbstractGeometricPath):
        def __call__(self, ss, order=0):
            ss = np.asarray(ss, dtype=float)
            scalar = ss.ndim == 0
            ss = np.atleast_1d(ss)
            if order == 0:
                out = np.zeros((ss.size, 2)) if q is None else q(ss)
            elif order in (1, 2):
                out = (zeta1 if order == 1 else zeta2)(ss) @ jinv.T
            else:
                raise ValueError(order)
            return out[0] if scalar else out

        @property
        def dof(self):
            return 2

        @property
        def path_interval(self):
            return np.array([0.0, length])

    def inv_dyn(q_, qd, qdd):
        tau = model.M @ qdd + model.coriolis(qd)
        return tau + model.fv * qd if friction else tau

    tau_max = model.tau_max
    cons = [
        tc.JointVelocityConstraint(model.qd_max),
        tc.JointTorqueConstraint(
            inv_dyn,
            np.stack((-tau_max, tau_max), axis=1),
            np.zeros(2),
            discretization_scheme=tc.DiscretizationType.Interpolation,
        ),
    ]
    grid = np.linspace(0.0, length, grid_points)
    algo = toppra.algorithm.TOPPRA(cons, WheelPath(), gridpoints=grid, solver_wrapper="seidel")
    sdd, sd, _ = algo.compute_parameterization(sd0, sd1)
    if sd is None:
        return None
    sd = np.maximum(np.asarray(sd, dtype=float), 0.0)
    return grid, sd, np.asarray(sdd, dtype=float)[: grid_points - 1]


def duration(grid: np.ndarray, sd: np.ndarray) -> float:
    """T = sum 2 h / (sd_k + sd_k+1): exact for a constant sdd per interval."""
    return float(np.sum(2.0 * np.diff(grid) / (sd[:-1] + sd[1:])))
