"""Constant coefficients (m, b, c) and TVP limits of lines and rotations (eq. 19, 21-23).

On a line of length l, zeta' = [l, 0]; in linear speed v = l sd the limits do not depend on
l, so they are computed once per robot for a unit line (:func:`line_limits`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import DiffDriveModel
from .path import Line, Rotation
from .tvp import AccelLimits, accel_limits


def constant_coefficients(
    model: DiffDriveModel, segment: Line | Rotation
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(m, b, c, sd_max) of a segment whose zeta' is constant and zeta'' = 0."""
    z1, z2 = segment.zeta(np.zeros(1))
    m, b, c = model.path_coefficients(z1, z2)
    sd_max = float(model.speed_limit(z1)[0])
    return m[0], b[0], c[0], sd_max


@dataclass(frozen=True)
class LineLimits:
    """TVP limits of a straight line in linear units: v [m/s], a [m/s^2].

    On a unit line tau = m sdd + c sd with m > 0, c >= 0 (eq. 21), so eq. 23 reads
        accel = min_i (tau_max_i - c_i v_max) / m_i,
        decel(v_f) = min_i (tau_max_i + c_i v_f) / m_i.
    """

    v_max: float
    accel: float
    m: tuple[float, float]
    c: tuple[float, float]
    tau_max: tuple[float, float]

    def decel(self, v_final: float) -> float:
        """eq. 23-2: deceleration magnitude [m/s^2] of a ramp-down ending at v_final."""
        (t0, t1), (c0, c1), (m0, m1) = self.tau_max, self.c, self.m  # (two wheels)
        a, b = (t0 + c0 * v_final) / m0, (t1 + c1 * v_final) / m1
        return b if b < a else a  # (min(a, b): the fold asks a few times per corner)

    def stopping_distance(self, v: float) -> float:
        return v * v / (2.0 * self.decel(0.0))


_UNIT_LINE = Line((0.0, 0.0), (1.0, 0.0))


def line_limits(model: DiffDriveModel) -> LineLimits:
    m, b, c, sd_max = constant_coefficients(model, _UNIT_LINE)
    lim = accel_limits(m, b, c, model.tau_max, sd_max, 0.0)
    return LineLimits(
        v_max=lim.sd_max,
        accel=lim.accel,
        m=tuple(map(float, m)),
        c=tuple(map(float, c)),
        tau_max=tuple(map(float, model.tau_max)),
    )


def segment_limits(model: DiffDriveModel, segment: Line | Rotation, sd_final: float) -> AccelLimits:
    """eq. 23 for this segment's own parametrisation (s in [0, 1])."""
    m, b, c, sd_max = constant_coefficients(model, segment)
    return accel_limits(m, b, c, model.tau_max, sd_max, sd_final)
