"""Timing laws along one segment: phases of constant pseudo-jerk.

A phase starts at time t_k (relative to the segment start) at (s_k, sd_k, sdd_k) and has a
constant jerk j_k (zero unless a jerk limit is asked for), so with tau = t - t_k
    s(t) = s_k + sd_k tau + sdd_k tau^2 / 2 + j_k tau^3 / 6.
A trapezoidal velocity profile (eq. 21-23) has up to three phases of constant sdd; a
constant pseudovelocity (eq. 24) one; a jerk-limited ramp three.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


def _read_only(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


_ZEROS = _read_only(np.zeros(4096))


@dataclass(frozen=True, eq=False)
class PhaseProfile:
    """Phases of constant jerk; times are relative to the segment start."""

    t: np.ndarray  # (P+1,) phase boundaries, t[0] = 0
    s: np.ndarray  # (P,) s at each phase start
    sd: np.ndarray  # (P,) sd at each phase start
    sdd: np.ndarray  # (P,) sdd at each phase start
    sddd: np.ndarray | None = None  # (P,) constant jerk of each phase; None: all zero

    def __post_init__(self) -> None:
        if self.sddd is None:
            object.__setattr__(self, "sddd", np.zeros(len(np.atleast_1d(self.s))))
        for name in ("t", "s", "sd", "sdd", "sddd"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def adopt(cls, t: np.ndarray, s: np.ndarray, sd: np.ndarray, sdd: np.ndarray,
              sddd: np.ndarray | None = None) -> PhaseProfile:
        """A profile that takes ownership of the given float arrays (made read-only, not
        copied): for callers that have just built them.  ``sddd`` None: all zero."""
        out = object.__new__(cls)
        if sddd is None:
            # A view of one read-only zero array (most profiles have a few hundred phases
            # at most): no allocation per profile.
            n = s.shape[0]
            sddd = _ZEROS[:n] if n <= _ZEROS.size else np.zeros(n)
        else:
            sddd.setflags(write=False)
        t.setflags(write=False)
        s.setflags(write=False)
        sd.setflags(write=False)
        sdd.setflags(write=False)
        # (the fields at once, as the frozen dataclass's own __init__ would set them)
        out.__dict__.update(t=t, s=s, sd=sd, sdd=sdd, sddd=sddd)
        return out

    @classmethod
    def from_phases(cls, s0: float, sd0: float, phases: list[tuple[float, ...]]) -> PhaseProfile:
        """Build from (duration, sdd) or (duration, sdd_start, jerk) tuples, dropping empty
        ones."""
        t, s, sd, sdd, jerk = [0.0], [], [], [], []
        cur_s, cur_sd = s0, sd0
        for phase in phases:
            duration, acc = phase[0], phase[1]
            j = phase[2] if len(phase) > 2 else 0.0
            if duration <= 0.0:
                continue
            s.append(cur_s)
            sd.append(cur_sd)
            sdd.append(acc)
            jerk.append(j)
            d2 = duration * duration
            cur_s += cur_sd * duration + 0.5 * acc * d2 + j * d2 * duration / 6.0
            cur_sd += acc * duration + 0.5 * j * d2
            t.append(t[-1] + duration)
        if not s:  # a zero-duration profile: keep one empty phase
            s, sd, sdd, jerk = [s0], [sd0], [0.0], [0.0]
            t.append(0.0)
        arr = np.array  # one fresh float array each, owned by the profile (no second copy)
        return cls.adopt(
            arr(t, dtype=float),
            arr(s, dtype=float),
            arr(sd, dtype=float),
            arr(sdd, dtype=float),
            arr(jerk, dtype=float),
        )

    @property
    def has_jerk(self) -> bool:
        return bool(np.any(self.sddd != 0.0))

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def _end(self) -> tuple[float, float, float]:
        tau = self.t[-1] - self.t[-2]
        s0, v0, a0, j = self.s[-1], self.sd[-1], self.sdd[-1], self.sddd[-1]
        return (
            float(s0 + v0 * tau + 0.5 * a0 * tau * tau + j * tau**3 / 6.0),
            float(v0 + a0 * tau + 0.5 * j * tau * tau),
            float(a0 + j * tau),
        )

    @property
    def s_end(self) -> float:
        return self._end()[0]

    @property
    def sd_end(self) -> float:
        return self._end()[1]

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, sd, sdd) at times t (relative to the segment start, clipped to it)."""
        # np.minimum/np.maximum: np.clip costs several times more on small arrays.
        t = np.minimum(np.maximum(np.asarray(t, dtype=float), 0.0), self.t[-1])
        k = np.minimum(np.maximum(np.searchsorted(self.t, t, side="right") - 1, 0), len(self.s) - 1)
        tau = t - self.t[k]
        j = self.sddd[k]
        a0 = self.sdd[k]
        sdd = a0 + j * tau
        sd = self.sd[k] + (a0 + 0.5 * j * tau) * tau
        s = self.s[k] + (self.sd[k] + (0.5 * a0 + j * tau / 6.0) * tau) * tau
        return s, sd, sdd

    def scalar(self, tau: float) -> tuple[float, float, float]:
        """(s, sd, sdd) at one time (the replanning hot path: one numpy call at most)."""
        p = len(self.s) - 1
        if p > 0 and float(self.t[p]) > tau:
            p = min(p, max(0, int(np.searchsorted(self.t, tau, side="right")) - 1))
        dt = tau - float(self.t[p])
        a0, j = float(self.sdd[p]), float(self.sddd[p])
        s = float(self.s[p]) + (float(self.sd[p]) + (0.5 * a0 + j * dt / 6.0) * dt) * dt
        return s, float(self.sd[p]) + (a0 + 0.5 * j * dt) * dt, a0 + j * dt

    def _pieces(self, lo_t: float, hi_t: float) -> list[tuple[float, float, float]]:
        """(duration, sdd at its start, jerk) of the phases cut to [lo_t, hi_t]."""
        out = []
        for k in range(len(self.s)):
            lo, hi = max(self.t[k], lo_t), min(self.t[k + 1], hi_t)
            if hi > lo:
                a0 = float(self.sdd[k] + self.sddd[k] * (lo - self.t[k]))
                out.append((hi - lo, a0, float(self.sddd[k])))
        return out

    def _cut(self, t_from: float) -> tuple[int, float, float, float]:
        """(k, s, sd, sdd) at t_from inside phase k (t[k] <= t_from < t[k+1])."""
        k = min(max(int(np.searchsorted(self.t, t_from, side="right")) - 1, 0), len(self.s) - 1)
        s, sd, sdd = self.scalar(t_from)
        return k, s, sd, sdd

    def truncated(self, t_from: float) -> PhaseProfile:
        """The same motion from time t_from on, re-based to start at 0 (the phases after the
        cut are kept as they are: a committed curve of optimal mode has about 60)."""
        t_from = min(max(float(t_from), 0.0), self.duration)
        if t_from >= self.duration:
            s0, sd0, _ = self._end()
            return PhaseProfile.from_phases(s0, sd0, [])
        k, s0, sd0, a0 = self._cut(t_from)
        return PhaseProfile(
            np.concatenate(([0.0], self.t[k + 1 :] - t_from)),
            np.concatenate(([s0], self.s[k + 1 :])),
            np.concatenate(([sd0], self.sd[k + 1 :])),
            np.concatenate(([a0], self.sdd[k + 1 :])),
            self.sddd[k:],
        )

    def until(self, t_cut: float) -> PhaseProfile:
        """The same motion up to time t_cut."""
        return PhaseProfile.from_phases(
            float(self.s[0]), float(self.sd[0]), self._pieces(0.0, float(t_cut))
        )

    def to_dict(self) -> dict[str, Any]:
        doc = {
            "type": "phases",
            "t": self.t.tolist(),
            "s": self.s.tolist(),
            "sd": self.sd.tolist(),
            "sdd": self.sdd.tolist(),
        }
        if self.has_jerk:
            doc["sddd"] = self.sddd.tolist()
        return doc

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PhaseProfile:
        jerk = data.get("sddd")
        return cls(
            np.asarray(data["t"], dtype=float),
            np.asarray(data["s"], dtype=float),
            np.asarray(data["sd"], dtype=float),
            np.asarray(data["sdd"], dtype=float),
            None if jerk is None else np.asarray(jerk, dtype=float),
        )


class LazyProfile(PhaseProfile):
    """A profile made by ``make(*args)`` at the first use of its phases, with its
    ``duration`` known before (optimal mode's fold: its paper-mode TVPs decide the corners by
    their durations, and their phases are needed only if the retiming falls back to them).
    It pickles as the plain profile."""

    def __init__(self, make: Any, args: tuple, duration: float) -> None:
        # (no dataclass __init__; a function and its arguments rather than a closure: one
        # per segment of an optimal fold, and a closure is several objects for the GC)
        self.__dict__.update(_make=make, _args=args, _duration=float(duration))

    def _real(self) -> PhaseProfile:
        real = self.__dict__.get("_done")
        if real is None:
            real = self._make(*self._args)
            object.__setattr__(self, "_done", real)
        return real

    t = property(lambda self: self._real().t)  # type: ignore[assignment]
    s = property(lambda self: self._real().s)  # type: ignore[assignment]
    sd = property(lambda self: self._real().sd)  # type: ignore[assignment]
    sdd = property(lambda self: self._real().sdd)  # type: ignore[assignment]
    sddd = property(lambda self: self._real().sddd)  # type: ignore[assignment]

    @property
    def duration(self) -> float:
        return self._duration

    def __reduce__(self):
        real = self._real()
        return (PhaseProfile.adopt, (real.t, real.s, real.sd, real.sdd, real.sddd))


class _PhaseView:
    """One of a :class:`PackedProfile`'s arrays, made as a view of its buffer at the first
    read and then kept on the instance (a non-data descriptor: the instance's own entry
    wins from then on; two threads reading it at once make the same view twice)."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        if obj is None:
            return self
        view = obj._view(self.name)
        obj.__dict__[self.name] = view
        return view


class PackedProfile(PhaseProfile):
    """Phases without jerk laid end to end in one read-only array ``buf`` = [t (P+1) | s (P)
    | sd (P) | sdd (P)] (optimal mode's compiled profiles), its arrays made as views of it
    when first read: most of a plan's profiles are replaced by a replan before the robot
    gets there, and a profile's duration is ``buf[P]``.  It pickles as the plain profile."""

    def __init__(self, buf: np.ndarray, p: int) -> None:
        # (no dataclass __init__, no views yet: one per segment of an optimal retiming)
        self.__dict__.update(_buf=buf, _p=p)

    def _view(self, name: str) -> np.ndarray:
        buf, p = self._buf, self._p
        if name == "sddd":
            return _ZEROS[:p] if p <= _ZEROS.size else _read_only(np.zeros(p))
        start = {"t": 0, "s": p + 1, "sd": 2 * p + 1, "sdd": 3 * p + 1}[name]
        return buf[start:start + (p + 1 if name == "t" else p)]

    t = _PhaseView()  # type: ignore[assignment]
    s = _PhaseView()  # type: ignore[assignment]
    sd = _PhaseView()  # type: ignore[assignment]
    sdd = _PhaseView()  # type: ignore[assignment]
    sddd = _PhaseView()  # type: ignore[assignment]

    @property
    def duration(self) -> float:
        return float(self._buf[self._p])

    def __reduce__(self):
        return (PhaseProfile.adopt, (self.t, self.s, self.sd, self.sdd, self.sddd))
