"""The planned path for RViz: the poses of a ``trajectory`` document (docs/WIRE.md), thinned.

The document samples the plan at 100 Hz: a pose every 2 mm at the TurtleBot3's speed, and
none of them needed to draw it.  A pose is kept when it is ``spacing`` metres from the last
kept one, or has turned ``ANGLE_SPACING`` since (rotations in place), with the first and the
last always kept, and at most ``max_poses`` in all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from twr.services.wire import PACKED_DTYPE

from .tracking import wrap

ANGLE_SPACING = 0.1  # [rad]


@dataclass(frozen=True)
class PlanPoses:
    plan_id: str | None
    t0: float  # robot time of the plan's start
    t: np.ndarray  # [s] from t0
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray


def _array(samples: dict[str, Any], name: str) -> np.ndarray:
    value = samples.get(name)
    if isinstance(value, bytes | bytearray | memoryview):  # packed (docs/WIRE.md)
        if len(value) % 8:
            raise ValueError(f"samples.{name}: packed array of {len(value)} bytes is not a "
                             "whole number of float64")
        arr = np.frombuffer(value, dtype=PACKED_DTYPE).astype(float)
    elif isinstance(value, list | tuple):
        arr = np.asarray(value, dtype=float)
    else:
        raise ValueError(f"samples.{name} must be a list or a packed float64 array")
    if arr.ndim != 1 or not len(arr) or not np.all(np.isfinite(arr)):
        raise ValueError(f"samples.{name} must be a non-empty array of finite numbers")
    return arr


def plan_poses(doc: Any, spacing: float, max_poses: int) -> PlanPoses:
    """The thinned poses of a decoded trajectory document; ValueError when it has none."""
    if not isinstance(doc, dict) or not isinstance(doc.get("samples"), dict):
        raise ValueError("trajectory document without samples")
    t0 = doc.get("t0")
    if isinstance(t0, bool) or not isinstance(t0, int | float) or not math.isfinite(t0):
        raise ValueError("trajectory document without a finite t0")
    t, x, y, yaw = (_array(doc["samples"], k) for k in ("t", "x", "y", "yaw"))
    if not len(t) == len(x) == len(y) == len(yaw):
        raise ValueError("samples t, x, y, yaw differ in length")
    keep = [0]
    kx, ky, kyaw = x[0], y[0], yaw[0]
    for i in range(1, len(t) - 1):
        if (math.hypot(x[i] - kx, y[i] - ky) >= spacing
                or abs(wrap(yaw[i] - kyaw)) >= ANGLE_SPACING):
            keep.append(i)
            kx, ky, kyaw = x[i], y[i], yaw[i]
    if len(t) > 1:
        keep.append(len(t) - 1)
    idx = np.asarray(keep)
    if len(idx) > max_poses:
        idx = idx[np.unique(np.linspace(0, len(idx) - 1, max_poses).round().astype(int))]
    plan_id = doc.get("plan_id")
    return PlanPoses(plan_id if isinstance(plan_id, str) else None, float(t0), t[idx], x[idx],
                     y[idx], yaw[idx])
