"""The trajectory object: a chain of segments, each with its timing law, sampled at any time.

Sampling (vectorised over t) gives, per time, the pose, v, omega, s, sd, sdd, the wheel
speeds qd = J^-1 zeta' sd (eq. 18-1), accelerations qdd = J^-1 (zeta' sdd + zeta'' sd^2)
(eq. 18-2), the torques tau = M qdd + Coriolis(qd) + fv qd (eq. 3-4), and the ratios of
eq. 25: R_v = max_i |qd_i/qd_max_i|, R_tau = max_i |tau_i/tau_max_i|, R_p = max(R_v, R_tau).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from . import schema
from .model import DiffDriveModel
from .robot import RobotParams
from .saturation import MAX_SAMPLES, METRICS_RATE, Metrics, time_average, wheel_ratios
from .timed_segment import SegmentChain, TimedSegment


@dataclass(frozen=True, eq=False)
class Samples:
    """Sampled trajectory; wheel arrays are (N, 2) with index 0 the right wheel."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    s: np.ndarray
    sd: np.ndarray
    sdd: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    segment: np.ndarray
    R_v: np.ndarray
    R_tau: np.ndarray
    R_p: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def to_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name).tolist() for name in self.__dataclass_fields__}


class WheelReferences(NamedTuple):
    """What a robot is streamed per sample (docs/WIRE.md ``wheels/ref``): wheel speeds,
    accelerations and torques (N, 2; index 0 the right wheel) and the planned pose (N, 3:
    x, y, yaw)."""

    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    pose: np.ndarray


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Time-parametrised path; its own time runs from 0 to :attr:`duration`."""

    robot: RobotParams
    segments: tuple[TimedSegment, ...] | SegmentChain
    waypoints: np.ndarray  # (N, 2): the points passed, the last is the goal
    mode: str = "paper"
    planning_time: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)
    model: DiffDriveModel | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.model is None or (
            self.model.robot is not self.robot and self.model.robot != self.robot
        ):
            object.__setattr__(self, "model", DiffDriveModel(self.robot))
        wp = np.array(self.waypoints, dtype=float).reshape(-1, 2)
        wp.setflags(write=False)
        object.__setattr__(self, "waypoints", wp)
        if isinstance(self.segments, SegmentChain):  # (a replan's: shares its segments)
            starts_arr = self.segments.starts
        else:
            starts_arr = np.array([seg.t_start for seg in self.segments] + [self.duration])
        object.__setattr__(self, "_starts", starts_arr)

    @property
    def duration(self) -> float:
        if isinstance(self.segments, SegmentChain):
            return float(self.segments.starts[-1])
        return self.segments[-1].t_end if self.segments else 0.0

    @property
    def segment_start_times(self) -> np.ndarray:
        return self._starts[:-1].copy()

    # ------------------------------------------------------------------ sampling
    def locate(self, t: np.ndarray) -> np.ndarray:
        """Index of the segment that is active at each time (the last one after the end)."""
        t = np.asarray(t, dtype=float)
        idx = np.searchsorted(self._starts[1:-1], t, side="right")
        return np.minimum(idx, len(self.segments) - 1)

    def sample(self, t: float | np.ndarray) -> Samples:
        """All quantities at times ``t`` (clipped to [0, duration])."""
        t = np.minimum(np.maximum(np.atleast_1d(np.asarray(t, dtype=float)), 0.0), self.duration)
        n = len(t)
        idx = self.locate(t)
        pos = np.empty((n, 2))
        yaw = np.empty(n)
        s = np.empty(n)
        sd = np.empty(n)
        sdd = np.empty(n)
        z1 = np.empty((n, 2))
        z2 = np.empty((n, 2))
        if n > 1 and (idx[1:] >= idx[:-1]).all():  # (the method: np.all costs twice as much)
            # Sorted times (the usual case): each segment is a slice, no boolean masks; only
            # the segments the times fall in are visited (a streamed window of a long plan).
            k0, k1 = int(idx[0]), int(idx[-1])
            cuts = np.searchsorted(idx, np.arange(k0, k1 + 2)).tolist()
            groups = [
                (k0 + j, slice(cuts[j], cuts[j + 1]))
                for j in range(k1 - k0 + 1)
                if cuts[j + 1] > cuts[j]
            ]
        else:
            groups = [(int(k), idx == k) for k in np.unique(idx)]
        for k, sel in groups:
            seg = self.segments[k]
            sk, sdk, sddk = seg.profile.evaluate(t[sel] - seg.t_start)
            s[sel], sd[sel], sdd[sel] = sk, sdk, sddk
            pos[sel] = seg.geometry.position(sk)
            yaw[sel] = seg.geometry.heading(sk)
            z1[sel], z2[sel] = seg.geometry.zeta(sk)
        model = self.model
        twist = z1 * sd[:, None]
        qd = twist @ model.J_inv.T
        qdd = (z1 * sdd[:, None] + z2 * (sd * sd)[:, None]) @ model.J_inv.T
        tau = model.inverse_dynamics(qd, qdd)
        R_v, R_tau, R_p = wheel_ratios(qd, tau, model.qd_max, model.tau_max)
        return Samples(
            t=t,
            x=pos[:, 0],
            y=pos[:, 1],
            yaw=yaw,
            v=twist[:, 0],
            omega=twist[:, 1],
            s=s,
            sd=sd,
            sdd=sdd,
            qd=qd,
            qdd=qdd,
            tau=tau,
            segment=idx,
            R_v=R_v,
            R_tau=R_tau,
            R_p=R_p,
        )

    def wheel_references(self, t: float | np.ndarray) -> WheelReferences:
        """``qd``, ``qdd``, ``tau`` and the pose (x, y, yaw) at times ``t`` (clipped to [0,
        duration]), as :meth:`sample` gives them (to rounding), in one compiled call
        (:mod:`planner.sample_kernels`): a streamed window's samples, without the numpy
        calls per segment and the quantities a window does not carry."""
        from . import sample_kernels  # (numba: imported at the first call)

        t = np.ascontiguousarray(np.atleast_1d(np.asarray(t, dtype=float)).reshape(-1))
        if not np.isfinite(t).all():
            raise ValueError("wheel_references: times must be finite")
        n = t.shape[0]
        qd, qdd, tau, pose = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 3))
        if n:
            k0, k1 = self.locate(np.array((t.min(), t.max()))).tolist()
            model = self.model
            sample_kernels.references(
                t, self._starts, k0, *sample_kernels.pack(self.segments, k0, k1),
                model.J_inv, model.M, float(model.k), model.fv, qd, qdd, tau, pose)
        return WheelReferences(qd, qdd, tau, pose)

    def sample_uniform(self, rate: float) -> Samples:
        """Samples at ``rate`` Hz from 0 to the end, the end included."""
        if not rate > 0.0:
            raise ValueError("rate must be > 0")
        n = int(np.floor(self.duration * rate + 1e-9)) + 1
        t = np.arange(n) / rate
        if t[-1] < self.duration - 1e-12:
            t = np.append(t, self.duration)
        return self.sample(t)

    def segment_index(self, t: float) -> int:
        """:meth:`locate` at one time (a bisection of the start times: no list of them is
        made, a replan's trajectory shares its start times with the chain)."""
        starts = self._starts
        k = 1 + int(starts[1:-1].searchsorted(float(t), side="right"))
        return min(k, len(self.segments)) - 1 if self.segments else 0

    def state_at(self, t: float) -> tuple[np.ndarray, float, float]:
        """(position, heading, speed v) at time t (a scalar fast path of :meth:`sample`)."""
        t = min(max(float(t), 0.0), self.duration)
        seg = self.segments[self.segment_index(t)]
        s, sd, _ = seg.profile.scalar(t - seg.t_start)
        x, y, yaw, scale = seg.geometry.pose(s)
        return np.array((x, y)), yaw, scale * sd

    @property
    def end_pose(self) -> tuple[float, float, float]:
        smp = self.sample(self.duration)
        return float(smp.x[0]), float(smp.y[0]), float(smp.yaw[0])

    # ------------------------------------------------------------------ metrics
    def metrics(self, rate: float = METRICS_RATE) -> Metrics:
        """eq. 25 averages by the trapezoid rule on a uniform grid at ``rate`` Hz (lowered
        so that at most MAX_SAMPLES points are used on very long trajectories)."""
        smp = self.sample_uniform(min(rate, MAX_SAMPLES / max(self.duration, 1e-9)))
        T = self.duration
        if T <= 0.0:
            return Metrics(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

        def mean(x: np.ndarray) -> float:
            return time_average(smp.t, x, span=T)

        return Metrics(
            duration=T,
            rbar_p=mean(smp.R_p),
            rbar_v=mean(smp.R_v),
            rbar_tau=mean(smp.R_tau),
            R_v_max=float(np.max(smp.R_v)),
            R_tau_max=float(np.max(smp.R_tau)),
        )

    # ------------------------------------------------------------------ editing
    def truncated_at(self, t: float) -> tuple[TimedSegment, ...]:
        """The segments executed up to time t (the active one cut at t)."""
        t = float(np.clip(t, 0.0, self.duration))
        out: list[TimedSegment] = []
        for seg in self.segments:
            if seg.t_start >= t and out:
                break
            if seg.t_end <= t:
                out.append(seg)
                continue
            prof = seg.profile.until(t - seg.t_start)
            out.append(TimedSegment(seg.geometry, prof, seg.t_start, seg.target, seg.corner_r))
            break
        return tuple(out)

    def segment_kinds(self) -> list[str]:
        return [seg.geometry.kind for seg in self.segments]

    # ------------------------------------------------------------------ export
    def to_dict(
        self, sample_rate: float | None = 100.0, metrics_rate: float = METRICS_RATE,
        packed: bool = False,
    ) -> dict[str, Any]:
        """The trajectory document (see :mod:`planner.schema`)."""
        return schema.to_dict(self, sample_rate, metrics_rate, packed)

    def to_json(self, sample_rate: float | None = 100.0) -> str:
        return schema.dump_json(self.to_dict(sample_rate))

    def to_msgpack(self, sample_rate: float | None = 100.0) -> bytes:
        """The document as msgpack, its samples packed (:mod:`planner.schema`)."""
        return schema.dump_msgpack(self.to_dict(sample_rate, packed=True))

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> Trajectory:
        """Rebuild a trajectory from its document (raises ScheduleError)."""
        return cls(**schema.fields_of(doc))

    @classmethod
    def from_json(cls, text: str | bytes) -> Trajectory:
        return cls.from_dict(schema.load_json(text))

    @classmethod
    def from_msgpack(cls, data: bytes) -> Trajectory:
        return cls.from_dict(schema.load_msgpack(data))


__all__ = ["Metrics", "Samples", "TimedSegment", "Trajectory"]
