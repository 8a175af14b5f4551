"""Timing laws along one segment: piecewise-constant pseudo-acceleration phases.

A phase starts at time t_k (relative to the segment start) at (s_k, sd_k) and has a constant
sdd_k, so s(t) = s_k + sd_k tau + sdd_k tau^2 / 2 with tau = t - t_k.  A trapezoidal
velocity profile (eq. 21-23) has up to three phases; a constant pseudovelocity (eq. 24) one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, eq=False)
class PhaseProfile:
    """Phases of constant pseudo-acceleration; times are relative to the segment start."""

    t: np.ndarray  # (P+1,) phase boundaries, t[0] = 0
    s: np.ndarray  # (P,) s at each phase start
    sd: np.ndarray  # (P,) sd at each phase start
    sdd: np.ndarray  # (P,) constant sdd of each phase

    def __post_init__(self) -> None:
        for name in ("t", "s", "sd", "sdd"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "t_list", self.t.tolist())

    @classmethod
    def from_phases(cls, s0: float, sd0: float, phases: list[tuple[float, float]]) -> PhaseProfile:
        """Build from (duration, sdd) pairs, dropping empty ones."""
        t, s, sd, sdd = [0.0], [], [], []
        cur_s, cur_sd = s0, sd0
        for duration, acc in phases:
            if duration <= 0.0:
                continue
            s.append(cur_s)
            sd.append(cur_sd)
            sdd.append(acc)
            cur_s += cur_sd * duration + 0.5 * acc * duration * duration
            cur_sd += acc * duration
            t.append(t[-1] + duration)
        if not s:  # a zero-duration profile: keep one empty phase
            s, sd, sdd = [s0], [sd0], [0.0]
            t.append(0.0)
        return cls(np.array(t), np.array(s), np.array(sd), np.array(sdd))

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    @property
    def s_end(self) -> float:
        tau = self.t[-1] - self.t[-2]
        return float(self.s[-1] + self.sd[-1] * tau + 0.5 * self.sdd[-1] * tau * tau)

    @property
    def sd_end(self) -> float:
        return float(self.sd[-1] + self.sdd[-1] * (self.t[-1] - self.t[-2]))

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, sd, sdd) at times t (relative to the segment start, clipped to it)."""
        # np.minimum/np.maximum: np.clip costs several times more on small arrays.
        t = np.minimum(np.maximum(np.asarray(t, dtype=float), 0.0), self.t[-1])
        k = np.minimum(np.maximum(np.searchsorted(self.t, t, side="right") - 1, 0), len(self.s) - 1)
        tau = t - self.t[k]
        sdd = self.sdd[k]
        sd = self.sd[k] + sdd * tau
        s = self.s[k] + self.sd[k] * tau + 0.5 * sdd * tau * tau
        return s, sd, sdd

    def truncated(self, t_from: float) -> PhaseProfile:
        """The same motion from time t_from on, re-based to start at 0."""
        t_from = min(max(float(t_from), 0.0), self.duration)
        s0, sd0, _ = self.evaluate(np.array([t_from]))
        phases = []
        for k in range(len(self.s)):
            lo, hi = max(self.t[k], t_from), self.t[k + 1]
            if hi > lo:
                phases.append((hi - lo, float(self.sdd[k])))
        return PhaseProfile.from_phases(float(s0[0]), float(sd0[0]), phases)

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": "phases",
            "t": self.t.tolist(),
            "s": self.s.tolist(),
            "sd": self.sd.tolist(),
            "sdd": self.sdd.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PhaseProfile:
        return cls(
            np.asarray(data["t"], dtype=float),
            np.asarray(data["s"], dtype=float),
            np.asarray(data["sd"], dtype=float),
            np.asarray(data["sdd"], dtype=float),
        )
