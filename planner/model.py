"""Kinematic and dynamic model of the differential-drive robot (paper eq. 2-4, 14-20).

Everything is vectorised over a leading axis: a wheel quantity has shape ``(..., 2)``
(index 0 right wheel, 1 left wheel), a body twist ``(..., 2)`` as ``[v, omega]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .robot import RobotParams


@dataclass(frozen=True, eq=False)
class DiffDriveModel:
    """Constant matrices of the model, computed once from a :class:`RobotParams`.

    J      = (R/2) [[1, 1], [1/L, -1/L]]                       (eq. 2)
    M11    = M22 = R^2/(4 L^2) (m L^2 + I) + I_w                (eq. 3)
    M12    = M21 = R^2/(4 L^2) (m L^2 - I)
    Coriolis(qd) = k [qd2 (qd1 - qd2), -qd1 (qd1 - qd2)],  k = m_c d R^3/(4 L^2)   (eq. 3-4)
    """

    robot: RobotParams

    def __post_init__(self) -> None:
        p = self.robot
        R, L = p.wheel_radius, p.half_track
        g = R * R / (4.0 * L * L)
        m, inertia = p.total_mass, p.total_inertia
        set_ = object.__setattr__
        set_(self, "J", np.array([[R / 2.0, R / 2.0], [R / (2.0 * L), -R / (2.0 * L)]]))
        set_(self, "J_inv", np.array([[1.0 / R, L / R], [1.0 / R, -L / R]]))
        m11 = g * (m * L * L + inertia) + p.wheel_inertia
        m12 = g * (m * L * L - inertia)
        set_(self, "M", np.array([[m11, m12], [m12, m11]]))
        k = p.chassis_mass * p.com_offset * R**3 / (4.0 * L * L)
        set_(self, "k", k)
        set_(self, "C1", k * np.array([[0.0, 0.5], [0.5, -1.0]]))
        set_(self, "C2", k * np.array([[-1.0, 0.5], [0.5, 0.0]]))
        set_(self, "fv", np.array(p.viscous_friction, dtype=float))
        set_(self, "qd_max", np.array(p.wheel_speed_max, dtype=float))
        set_(self, "tau_max", np.array(p.wheel_torque_max, dtype=float))

    # Type declarations for the attributes set in __post_init__.
    J: np.ndarray = field(init=False, repr=False)
    J_inv: np.ndarray = field(init=False, repr=False)
    M: np.ndarray = field(init=False, repr=False)
    k: float = field(init=False, repr=False)
    C1: np.ndarray = field(init=False, repr=False)
    C2: np.ndarray = field(init=False, repr=False)
    fv: np.ndarray = field(init=False, repr=False)
    qd_max: np.ndarray = field(init=False, repr=False)
    tau_max: np.ndarray = field(init=False, repr=False)

    # ------------------------------------------------------------------ kinematics
    def wheel_speeds(self, twist: np.ndarray) -> np.ndarray:
        """qd = J^-1 [v, omega] (eq. 2)."""
        return np.asarray(twist, dtype=float) @ self.J_inv.T

    def twist(self, qd: np.ndarray) -> np.ndarray:
        """[v, omega] = J qd (eq. 2)."""
        return np.asarray(qd, dtype=float) @ self.J.T

    # ------------------------------------------------------------------ dynamics
    def coriolis(self, qd: np.ndarray) -> np.ndarray:
        """[qd^T C1 qd, qd^T C2 qd] = k [qd2 (qd1 - qd2), -qd1 (qd1 - qd2)] (eq. 4)."""
        qd = np.asarray(qd, dtype=float)
        q1, q2 = qd[..., 0], qd[..., 1]
        diff = q1 - q2
        out = np.empty(qd.shape)  # (np.stack's wrapper costs more than the arithmetic)
        out[..., 0] = q2 * diff
        out[..., 1] = -q1 * diff
        out *= self.k
        return out

    def inverse_dynamics(self, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """tau = M qdd + [qd^T C1 qd, qd^T C2 qd] + fv qd (eq. 3-4)."""
        qd = np.asarray(qd, dtype=float)
        qdd = np.asarray(qdd, dtype=float)
        return qdd @ self.M.T + self.coriolis(qd) + self.fv * qd

    def forward_dynamics(self, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """qdd = M^-1 (tau - Coriolis(qd) - fv qd)."""
        rhs = np.asarray(tau, dtype=float) - self.coriolis(qd) - self.fv * np.asarray(qd)
        return np.linalg.solve(self.M, rhs[..., None])[..., 0]

    # ------------------------------------------------------------------ along a path
    def path_coefficients(
        self, zeta1: np.ndarray, zeta2: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Coefficients of tau = m(s) sdd + b(s) sd^2 + c(s) sd (eq. 19).

        ``zeta1`` = zeta'(s), ``zeta2`` = zeta''(s), both of shape (..., 2):
            w = J^-1 zeta',  m = M w,  b = M J^-1 zeta'' + [w^T C1 w, w^T C2 w],  c = fv w.
        """
        return self.path_terms(zeta1, zeta2)[1:]

    def path_terms(
        self, zeta1: np.ndarray, zeta2: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(w, m, b, c) of :meth:`path_coefficients`, with the wheel-speed factor w = J^-1
        zeta' (qd = w sd)."""
        w = np.asarray(zeta1, dtype=float) @ self.J_inv.T
        w2 = np.asarray(zeta2, dtype=float) @ self.J_inv.T
        return w, w @ self.M.T, w2 @ self.M.T + self.coriolis(w), self.fv * w

    def speed_limit(self, zeta1: np.ndarray) -> np.ndarray:
        """sd_max(s) = min_i |qd_max_i / (J^-1 zeta'(s))_i| (eq. 20); inf where w = 0."""
        w = np.abs(np.asarray(zeta1, dtype=float) @ self.J_inv.T)
        with np.errstate(divide="ignore"):
            return np.min(np.where(w > 0.0, self.qd_max / np.where(w > 0, w, 1.0), np.inf), axis=-1)
