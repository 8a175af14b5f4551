"""The monitor's metrics of one plan from the simulator's measured states (MATH.md eq. 25):
pure functions of the samples, no store and no Zenoh.

Measured metrics of a plan come from the state samples that carry its ``plan_id``:

* R_v, R_tau, R_p of each sample (:func:`ratios`: ``planner.saturation.wheel_ratios``, the
  planner's own formula) against the robot file's limits; a state without torques (a ROS 2
  robot that publishes no joint efforts, ``tau`` null) has R_tau unknown (NaN) and R_p = R_v;
* measured Rbar_p = the time average (sim time, ``planner.saturation.time_average``) of R_p
  over the samples inside the plan's window [t0, t0 + duration] (all samples when t0 or
  duration is unknown);
* max R_v, max R_tau (None when no sample had torques) and the violation count (a sample
  with R_p > 1 + LIMIT_TOL: a wheel speed or torque more than 0.1 % beyond its limit) over
  all the plan's samples;
* tracking error: distance between the measured axle centre and the planned pose at the same
  sim time (linear interpolation of the trajectory's ``samples``, clamped at its ends); max and
  final position error and final heading error (``planner.path.wrap_angle``: (-pi, pi]).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from twr.planner.path import wrap_angle
from twr.planner.robot import RobotParams
from twr.planner.saturation import time_average, wheel_ratios
from twr.services import wire

LIMIT_TOL = 1e-3


@dataclass(frozen=True)
class Limits:
    qd_max: tuple[float, float]
    tau_max: tuple[float, float]

    @classmethod
    def from_robot(cls, robot: RobotParams) -> Limits:
        qd, tau = robot.wheel_speed_max, robot.wheel_torque_max
        return cls((float(qd[0]), float(qd[1])), (float(tau[0]), float(tau[1])))


def ratios(
    qd: Sequence[float], tau: Sequence[float] | None, limits: Limits, tol: float = LIMIT_TOL
) -> tuple[float, float, bool]:
    """(R_v, R_tau, violated) of one sample; violated: R_p > 1 + ``tol``.  Without torques
    (``tau`` None) R_tau is NaN (unknown) and R_p is R_v."""
    if tau is None:
        r_v = wheel_ratios(qd, (0.0, 0.0), limits.qd_max, limits.tau_max)[0]
        return float(r_v), math.nan, bool(r_v > 1.0 + tol)
    r_v, r_tau, r_p = wheel_ratios(qd, tau, limits.qd_max, limits.tau_max)
    return float(r_v), float(r_tau), bool(r_p > 1.0 + tol)


@dataclass(frozen=True)
class PlannedPath:
    """Planned pose samples, time relative to the plan start."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray  # unwrapped

    @classmethod
    def from_samples(cls, samples: Any) -> PlannedPath:
        if not isinstance(samples, dict):
            raise ValueError("trajectory samples must be a table {t, x, y, yaw}")
        arrays = []
        for name in ("t", "x", "y", "yaw"):
            value = samples.get(name)
            if isinstance(value, bytes | bytearray | memoryview):  # packed (docs/WIRE.md)
                if not value or len(value) % 8:
                    raise ValueError(f"trajectory samples.{name}: a packed array must hold a "
                                     f"whole, non-zero number of float64, got {len(value)} bytes")
                arr = np.frombuffer(value, dtype=wire.PACKED_DTYPE).astype(float)
            elif not isinstance(value, list | tuple) or not value:
                raise ValueError(f"trajectory samples.{name} must be a non-empty list or a "
                                 "packed float64 array")
            else:
                arr = np.asarray(value, dtype=float)
            if arr.ndim != 1 or not np.all(np.isfinite(arr)):
                raise ValueError(f"trajectory samples.{name} must be finite numbers")
            arrays.append(arr)
        n = len(arrays[0])
        if any(len(a) != n for a in arrays):
            raise ValueError("trajectory samples t, x, y, yaw must have the same length")
        if n > 1 and np.any(np.diff(arrays[0]) < 0.0):
            raise ValueError("trajectory samples.t must be non-decreasing")
        return cls(arrays[0], arrays[1], arrays[2], np.unwrap(arrays[3]))

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def pose_at(self, t_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linear interpolation, clamped to the first/last sample."""
        return (
            np.interp(t_rel, self.t, self.x),
            np.interp(t_rel, self.t, self.y),
            np.interp(t_rel, self.t, self.yaw),
        )


def measured_metrics(
    t: Sequence[float],
    r_v: Sequence[float],
    r_tau: Sequence[float],
    x: Sequence[float],
    y: Sequence[float],
    yaw: Sequence[float],
    *,
    t0: float | None,
    duration: float | None,
    path: PlannedPath | None,
) -> dict[str, Any]:
    """Measured metrics of one plan from its state samples (see the module docstring)."""
    out: dict[str, Any] = {"samples": len(t)}
    if len(t) == 0:
        return out
    ta = np.asarray(t, dtype=float)
    rv = np.asarray(r_v, dtype=float)
    rt = np.asarray(r_tau, dtype=float)
    rp = np.fmax(rv, rt)  # R_p = R_v where R_tau is unknown (NaN)
    mask = np.ones(len(ta), dtype=bool)
    if t0 is not None and duration is not None:
        eps = 1e-9
        mask = (ta >= t0 - eps) & (ta <= t0 + duration + eps)
    tw = ta[mask]
    out["rbar_p_measured"] = time_average(tw, rp[mask])
    out["measured_span"] = float(tw[-1] - tw[0]) if len(tw) else None
    out["R_v_max"] = float(rv.max())
    known = rt[~np.isnan(rt)]
    out["R_tau_max"] = float(known.max()) if len(known) else None
    out["R_p_max"] = float(rp.max())
    if path is not None and t0 is not None:
        px, py, pyaw = path.pose_at(ta - t0)
        err = np.hypot(np.asarray(x, dtype=float) - px, np.asarray(y, dtype=float) - py)
        out["max_pos_error_m"] = float(err.max())
        out["final_pos_error_m"] = float(err[-1])
        out["final_heading_error_rad"] = float(wrap_angle(float(yaw[-1]) - float(pyaw[-1])))
    return out

