"""How much of the robot's capability a motion uses: the ratios of eq. 25 and their averages.

Per sample, with wheel speeds qd_i and torques tau_i (i = right, left):

    R_v   = max_i |qd_i  / qd_max_i|
    R_tau = max_i |tau_i / tau_max_i|
    R_p   = max(R_v, R_tau)

and over a motion of duration T the time averages Rbar = (1/T) integral R dt, by the
trapezoid rule on the samples.  A planned trajectory (:meth:`Trajectory.metrics`), the
monitor (from the simulator's measured wheel speeds and applied torques) and the demo all
use these two functions, so planned and measured figures are the same formula.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

MAX_SAMPLES = 200_000  # metrics and exports never sample more points than this
METRICS_RATE = 2000.0  # [Hz] default grid of the eq. 25 averages (Trajectory.metrics)


@dataclass(frozen=True)
class Metrics:
    """Saturation metrics of eq. 25 (time averages over the whole trajectory)."""

    duration: float
    rbar_p: float
    rbar_v: float
    rbar_tau: float
    R_v_max: float
    R_tau_max: float

    def to_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


def wheel_ratios(qd: Any, tau: Any, qd_max: Any, tau_max: Any
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R_v, R_tau, R_p) of samples ``qd``, ``tau`` of shape (..., 2) (one sample: (2,))
    against the per-wheel limits ``qd_max``, ``tau_max`` (2,)."""
    rv = np.abs(qd) / qd_max
    rt = np.abs(tau) / tau_max
    # np.maximum of the two columns: a reduction along an axis of length 2 is slow.
    r_v = np.maximum(rv[..., 0], rv[..., 1])
    r_tau = np.maximum(rt[..., 0], rt[..., 1])
    return r_v, r_tau, np.maximum(r_v, r_tau)


def time_average(t: Any, y: Any, span: float | None = None) -> float | None:
    """(1/span) integral y dt by the trapezoid rule over the samples ``(t, y)``; ``span``
    defaults to t[-1] - t[0].  The value itself for a single sample (or a zero span), None
    for none."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if len(t) == 0:
        return None
    if span is None:
        span = float(t[-1] - t[0])
    if len(t) == 1:
        return float(y[0])
    if span <= 0.0:
        return float(np.mean(y))
    return float(np.trapezoid(y, t) / span)
