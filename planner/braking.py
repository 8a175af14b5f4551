"""Stopping along the current path as fast as the limits allow, at a constant rate per segment.

On each remaining segment the braking pseudo-deceleration is the worst case of the torque
bounds (eq. 19, 13) over the rest of the segment and the speeds below the current one:
    sdd_i(s, sd) >= (-|tau_max_i| - b_i sd^2 - c_i sd) / m_i       (m_i > 0; reversed if m_i < 0)
so that one constant sdd < 0 is feasible everywhere it is used.  A wheel whose effective
inertia m_i(s) vanishes bounds sd only, which braking never raises, so it is skipped there.
On a line this is eq. 23-2 with sd_f = 0.  Where a curve's torque is already at its limit
(its constant speed sits on the velocity limit curve of the phase plane) no constant braking
rate is feasible; the curve is then finished at its speed, as a replan would, and the robot
brakes on the line after it.
"""

from __future__ import annotations

import math

import numpy as np

from .model import DiffDriveModel
from .path import Bezier5
from .profile import PhaseProfile
from .segment_limits import segment_limits
from .timed_segment import TimedSegment, chain_segments
from .trajectory import Trajectory

_GRID = 33


def braking_rate(model: DiffDriveModel, segment, s0: float, sd0: float) -> float:
    """Constant deceleration magnitude (in the segment's sdd) valid on [s0, 1], sd in [0, sd0]."""
    if not isinstance(segment, Bezier5):
        return segment_limits(model, segment, 0.0).decel
    s = np.linspace(s0, 1.0, _GRID)
    z1, z2 = segment.zeta(s)
    m, b, c = model.path_coefficients(z1, z2)
    worst = 0.0
    for sd in (0.0, 0.5 * sd0, sd0):
        q = b * sd * sd + c * sd
        with np.errstate(divide="ignore", invalid="ignore"):
            lo = np.where(m > 0.0, (-model.tau_max - q) / m, (model.tau_max - q) / m)
        big = np.abs(m) > 1e-9 * np.max(np.abs(m))
        lo = np.where(big, lo, -np.inf)
        worst = max(worst, float(np.max(lo)))
    if worst >= 0.0:
        raise ValueError("no braking is possible on this segment")
    return -worst


def brake(traj: Trajectory, t: float, model: DiffDriveModel | None = None) -> Trajectory:
    """A trajectory starting at traj's time t that stops along traj's path, within the
    limits of ``model`` (default: traj's robot)."""
    model = model or traj.model
    t = min(max(float(t), 0.0), traj.duration)
    k = int(traj.locate(np.array([t]))[0])
    seg = traj.segments[k]
    s, sd, _ = (float(x[0]) for x in seg.profile.evaluate(np.array([t - seg.t_start])))
    out: list[TimedSegment] = []
    while True:
        geo = seg.geometry
        if sd <= 1e-12:
            out.append(TimedSegment(geo, PhaseProfile.from_phases(s, 0.0, []), 0.0, seg.target))
            break
        try:
            rate = braking_rate(model, geo, s, sd)
        except ValueError:
            rate = 0.0
        if rate <= 1e-12 and k < len(traj.segments) - 1:
            rest = seg.profile.truncated(t - seg.t_start) if not out else seg.profile
            out.append(TimedSegment(geo, rest, 0.0, seg.target, seg.corner_r))
            v_exit = rest.sd_end * float(geo.zeta(np.ones(1))[0][0, 0])
            k += 1
            seg = traj.segments[k]
            s = 0.0
            sd = v_exit / float(seg.geometry.zeta(np.zeros(1))[0][0, 0])
            continue
        need = sd * sd / (2.0 * rate)
        if need <= 1.0 - s or k == len(traj.segments) - 1:
            duration = sd / rate
            out.append(
                TimedSegment(
                    geo, PhaseProfile.from_phases(s, sd, [(duration, -rate)]), 0.0, seg.target
                )
            )
            break
        sd_exit = math.sqrt(max(sd * sd - 2.0 * rate * (1.0 - s), 0.0))
        duration = (sd - sd_exit) / rate
        out.append(
            TimedSegment(geo, PhaseProfile.from_phases(s, sd, [(duration, -rate)]), 0.0, seg.target)
        )
        v_exit = sd_exit * float(geo.zeta(np.ones(1))[0][0, 0])
        k += 1
        seg = traj.segments[k]
        v_unit = float(seg.geometry.zeta(np.zeros(1))[0][0, 0])
        s = 0.0
        sd = v_exit / v_unit if v_unit > 0.0 else 0.0
    return Trajectory(
        traj.robot,
        chain_segments(out),
        traj.waypoints,
        traj.mode,
        0.0,
        {"stopped_from": t, "route": traj.info.get("route")},
    )
