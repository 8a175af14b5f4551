"""Constant pseudovelocity on a fifth-order Bezier curve (Section IV-B, eq. 24).

With sdd = 0 the torque along the curve is tau_i(s) = b_i(s) sd^2 + c_i(s) sd, so the
largest constant sd satisfies
    -|tau_max_i| <= b_i(s) sd^2 + c_i(s) sd <= |tau_max_i|   and   sd <= sd_max(s)   for all s.
The paper's steps (Algorithm 1, steps 6-7):
  1. knots spaced by curvature (Fig. 7-8); cubic splines of sd_max(s), b(s), c(s);
  2. sd_kin = global minimum of the sd_max spline (Fig. 10);
  3. sd_boundary = the solution of (24) at s = 0 and s = 1; sd_dyn_0 = min(sd_kin, sd_boundary);
  4. the approximated dynamic limit curve (ADLC): the torque spline at sd_dyn_0; at each local
     maximum where the torque is exceeded, solve (24) there for sd_dyn_k (Fig. 11);
  5. sd_dyn = min_k sd_dyn_k.
Then, beyond the paper, the result is checked against the true functions on a dense grid
of 129 points (with a zoom of 33 points over the four intervals around its smallest value and
around the smallest one away from it, refined by a parabola) and lowered where the splines
were optimistic, so that the limits hold exactly; :attr:`CurveSpeed.spline_correction`
reports by how much.

Splines: natural cubic splines through the knots (spaced by :class:`planner.spline.KnotRule`),
all columns at once; their global minimum and local maxima are searched in closed form over
each interval's stationary points.  A new corner's steps run compiled, as one call
(:func:`planner.optimal_kernels.curve_speed`): as numpy code they are some sixty small array
operations, about 0.3 ms a corner, most of a paper-mode plan.
"""

from __future__ import annotations

import functools
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .model import DiffDriveModel
from .path import Bezier5
from .spline import KnotRule


def first_violation_speed(b: np.ndarray, c: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Smallest sd > 0 with |b sd^2 + c sd| = tau (inf if none): the end of the feasible
    interval [0, sd] of eq. 24 at one point and wheel.

    q(sd) = b sd^2 + c sd leaves 0 with the sign of c; mirrored to c' = |c| >= 0,
    b' = b sign(c), it reaches +tau first where c'^2 + 4 b' tau >= 0, at
    sd = 2 tau / (c' + sqrt(c'^2 + 4 b' tau)) (the cancellation-free root); otherwise it
    turns back (b' < 0) and reaches -tau at sd = (c' + sqrt(c'^2 - 4 b' tau)) / (2 |b'|).
    """
    b = np.asarray(b, dtype=float)
    c = np.asarray(c, dtype=float)
    cp = np.abs(c)
    bp = np.where(c < 0.0, -b, b)
    tb = 4.0 * tau * bp
    cc = cp * cp
    disc = cc + tb
    up = disc >= 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        x_up = 2.0 * tau / (cp + np.sqrt(np.where(up, disc, 0.0)))
        x_down = (cp + np.sqrt(np.where(up, 0.0, cc - tb))) / (2.0 * np.abs(bp))
    return np.where(up, x_up, x_down)


@dataclass(frozen=True, eq=False, init=False)
class CurveSpeed:
    """Result of eq. 24 on one curve."""

    sd: float  # the constant pseudovelocity to use
    sd_kin: float  # global minimum of the sd_max spline (step 6)
    sd_boundary: float  # eq. 24 at s = 0 and s = 1
    sd_dyn: float  # after the ADLC peaks (step 7); inf if no torque limit binds
    sd_paper: float  # min(sd_kin, sd_boundary, sd_dyn): the paper's value
    spline_correction: float  # sd / sd_paper <= 1 (1.0: the splines were exact enough)
    knots: np.ndarray
    adlc_peaks: tuple[tuple[float, int, float], ...]  # (s, wheel, torque at sd_dyn_0)

    def __init__(self, sd: float, sd_kin: float, sd_boundary: float, sd_dyn: float,
                 sd_paper: float, spline_correction: float, knots: np.ndarray,
                 adlc_peaks: tuple[tuple[float, int, float], ...]) -> None:
        # (the fields at once: optimal mode makes one per new corner)
        self.__dict__.update(sd=sd, sd_kin=sd_kin, sd_boundary=sd_boundary, sd_dyn=sd_dyn,
                             sd_paper=sd_paper, spline_correction=spline_correction,
                             knots=knots, adlc_peaks=adlc_peaks)


def curve_speed(model: DiffDriveModel, curve: Bezier5, rule: KnotRule | None = None) -> CurveSpeed:
    """Largest constant pseudovelocity on ``curve`` (eq. 24), the paper's way plus a check."""
    return _curve_speed(_constants(model), curve, rule or KnotRule())


def _curve_speed(consts: np.ndarray, curve: Bezier5, rule: KnotRule) -> CurveSpeed:
    from .optimal_kernels import curve_speed as compiled  # (numba: loaded by the first Planner)

    out = compiled(curve.power_basis, consts, _rule_array(rule))
    sd, sd_kin, sd_boundary, sd_dyn, sd_paper, nk, npk = out[:7].tolist()
    knots = out[7 : 7 + int(nk)]
    knots.setflags(write=False)  # (kept in the cache, shared by every plan with the corner)
    peaks = out[7 + int(nk) :].reshape(int(npk), 3).tolist()
    return CurveSpeed(
        sd=sd,
        sd_kin=sd_kin,
        sd_boundary=sd_boundary,
        sd_dyn=sd_dyn,
        sd_paper=sd_paper,
        spline_correction=sd / sd_paper,
        knots=knots,
        adlc_peaks=tuple((s, int(w), v) for s, w, v in peaks),
    )


@functools.lru_cache(maxsize=16)
def _rule_array(rule: KnotRule) -> np.ndarray:
    """What the compiled knot march needs of ``rule``: ds_max, ds_min, kappa_min, kappa_max."""
    return np.array((rule.ds_max, rule.ds_min, rule.kappa_min, rule.kappa_max), dtype=float)


def _constants(model: DiffDriveModel) -> np.ndarray:
    """What the compiled limits need of the model: R, L, M11, M12, k, fv, qd_max, tau_max."""
    (m11, m12), _ = model.M
    return np.array((model.robot.wheel_radius, model.robot.half_track, m11, m12, model.k,
                     *model.fv, *model.qd_max, *model.tau_max), dtype=float)


class CurveSpeedCache:
    """:func:`curve_speed` results by corner shape, for one robot.

    The curve of eq. 8 is fixed up to a rigid motion by the signed turn angle, r and m, and
    so are |f'|, kappa and kappa' along it (they are invariant under rotations and
    translations): online replanning meets the same corner again and again (each new
    way-point replans the corner it is heading for), and its speed is looked up instead of
    recomputed.  Bounded (least recently used out) and thread-safe.
    """

    def __init__(self, model: DiffDriveModel, size: int = 1024) -> None:
        self.model = model
        self.size = size
        self._consts = _constants(model)
        self._items: OrderedDict[tuple, CurveSpeed] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(
        self, curve: Bezier5, turn: float, r: float, m: int, rule: KnotRule | None = None
    ) -> CurveSpeed:
        key = (round(turn, 12), round(r, 12), m, rule)
        with self._lock:
            found = self._items.get(key)
            if found is not None:
                self._items.move_to_end(key)
                self.hits += 1
                return found
        result = _curve_speed(self._consts, curve, rule or KnotRule())
        with self._lock:
            self.misses += 1
            self._items[key] = result
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return result

    def clear(self) -> None:
        with self._lock:
            self._items.clear()

    def warm(self) -> None:
        """Load the compiled limits now (compile them, the first time on a machine): one
        corner's speed, not kept, so that no plan waits for them."""
        _curve_speed(self._consts, Bezier5.corner((-0.1, 0.0), (0.0, 0.0), (0.0, 0.1), 3),
                     KnotRule())
