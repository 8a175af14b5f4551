"""Path segments: line, fifth-order Bezier (eq. 5-11) and rotation in place (eq. 17).

Every segment is parametrised by s in [0, 1] and gives, vectorised over s:
    position f(s), heading, zeta'(s) = |f'| [1, kappa] and
    zeta''(s) = (f'.f''/|f'|) [1, kappa] + |f'| [0, kappa']          (eq. 16, MATH.md)
with kappa = (f' x f'')/|f'|^3 and
    kappa' = (f' x f''')/|f'|^3 - 3 (f' x f'')(f'.f'')/|f'|^5.
A rotation in place by theta has zeta' = [0, theta], zeta'' = 0 (eq. 17).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Bernstein -> power basis for degree 5: f(s) = sum_j a_j s^j with a = _B5 @ b.
_B5 = np.array(
    [
        [1, 0, 0, 0, 0, 0],
        [-5, 5, 0, 0, 0, 0],
        [10, -20, 10, 0, 0, 0],
        [-10, 30, -30, 10, 0, 0],
        [5, -20, 30, -20, 5, 0],
        [-1, 5, -10, 10, -5, 1],
    ],
    dtype=float,
)
_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)
_POW = np.arange(6, dtype=float)


def _derivative_rows() -> np.ndarray:
    """(24, 6): rows 6 k .. 6 k + 5 map the control points to the power-basis coefficients
    of the k-th derivative (k = 0..3; zero rows beyond its degree)."""
    out = np.zeros((24, 6))
    coeffs = _B5.copy()
    for order in range(4):
        out[6 * order : 6 * order + coeffs.shape[0]] = coeffs
        coeffs = coeffs[1:] * np.arange(1, coeffs.shape[0], dtype=float)[:, None]
    return out


_D5 = _derivative_rows()


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def wrap_angle(angle: float | np.ndarray) -> Any:
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)


def wrap_scalar(angle: float) -> float:
    """:func:`wrap_angle` of one float, with Python's float modulo (the sign of the divisor,
    as np.mod: the same double), without numpy's per-call cost."""
    return math.pi - (math.pi - angle) % (2.0 * math.pi)


@dataclass(frozen=True, init=False)
class Line:
    """Straight line f(s) = p0 + s (p1 - p0), s in [0, 1] (a first-order Bezier)."""

    p0: tuple[float, float]
    p1: tuple[float, float]
    kind: str = field(default="line", init=False)

    def __init__(self, p0: tuple[float, float], p1: tuple[float, float]) -> None:
        # Plain floats, the fields at once: lines are built on the planning hot path, where
        # numpy's per-call overhead on 2-vectors costs more than the arithmetic.
        x0, y0, x1, y1 = float(p0[0]), float(p0[1]), float(p1[0]), float(p1[1])
        self.__dict__.update(p0=(x0, y0), p1=(x1, y1), kind="line", _dx=x1 - x0,
                             _dy=y1 - y0)

    @property
    def delta(self) -> np.ndarray:
        return np.array((self._dx, self._dy))

    @property
    def length(self) -> float:
        return math.hypot(self._dx, self._dy)

    @property
    def yaw(self) -> float:
        return math.atan2(self._dy, self._dx)

    def position(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        return np.asarray(self.p0, dtype=float) + s[..., None] * self.delta

    def heading(self, s: np.ndarray) -> np.ndarray:
        return np.full(np.shape(s), self.yaw)

    def curvature(self, s: np.ndarray) -> np.ndarray:
        return np.zeros(np.shape(s))

    def zeta(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shape = np.shape(s) + (2,)
        z1 = np.zeros(shape)
        z1[..., 0] = self.length
        return z1, np.zeros(shape)

    def pose(self, s: float) -> tuple[float, float, float, float]:
        """(x, y, heading, |f'(s)|) at one s (the replanning hot path: no numpy)."""
        return self.p0[0] + s * self._dx, self.p0[1] + s * self._dy, self.yaw, self.length

    def to_dict(self) -> dict[str, Any]:
        return {"type": "line", "p0": list(self.p0), "p1": list(self.p1)}


@dataclass(frozen=True)
class Rotation:
    """Rotation in place at ``position`` from ``yaw0`` by ``angle`` (signed, rad), eq. 17."""

    position_xy: tuple[float, float]
    yaw0: float
    angle: float
    kind: str = field(default="rotation", init=False)

    @property
    def length(self) -> float:
        return 0.0

    def position(self, s: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.position_xy, dtype=float), np.shape(s) + (2,))

    def heading(self, s: np.ndarray) -> np.ndarray:
        return wrap_angle(self.yaw0 + self.angle * np.asarray(s, dtype=float))

    def curvature(self, s: np.ndarray) -> np.ndarray:
        return np.full(np.shape(s), np.inf)

    def zeta(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shape = np.shape(s) + (2,)
        z1 = np.zeros(shape)
        z1[..., 1] = self.angle
        return z1, np.zeros(shape)

    def pose(self, s: float) -> tuple[float, float, float, float]:
        """(x, y, heading, |f'(s)| = 0) at one s."""
        yaw = wrap_scalar(self.yaw0 + self.angle * s)
        return self.position_xy[0], self.position_xy[1], yaw, 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": "rotation",
            "position": list(self.position_xy),
            "yaw0": self.yaw0,
            "angle": self.angle,
        }


@dataclass(frozen=True, eq=False)
class Bezier5:
    """Fifth-order Bezier curve f_c(s) = sum_k C(5,k) (1-s)^(5-k) s^k b_k (eq. 5)."""

    control_points: np.ndarray  # (6, 2)
    kind: str = field(default="bezier5", init=False)
    _a: np.ndarray = field(init=False, repr=False)  # power-basis coefficients (6, 8)

    def __post_init__(self) -> None:
        cp = np.array(self.control_points, dtype=float).reshape(6, 2)
        cp.setflags(write=False)
        object.__setattr__(self, "control_points", cp)

    def __getattr__(self, name: str) -> Any:
        # Power-basis coefficients of f and its first three derivatives, side by side in one
        # (6, 8) matrix, so that all four come out of a single product with the powers of s;
        # made at the first use (the fold makes curves whose shape is looked up in a cache
        # and which are evaluated only when sampled).
        if name != "_a":
            raise AttributeError(name)
        stacked = (_D5 @ self.control_points).reshape(4, 6, 2).transpose(1, 0, 2).reshape(6, 8)
        stacked.setflags(write=False)
        object.__setattr__(self, "_a", stacked)
        return stacked

    def __getstate__(self) -> dict[str, Any]:
        # What the curve is; not what its first uses left on it (the power basis, a
        # planner's cache key and entry: planner.optimal.RetimeCache.curve).
        return {"control_points": self.control_points, "kind": self.kind}

    @classmethod
    def corner(cls, start: np.ndarray, corner: np.ndarray, end: np.ndarray, m: int = 3) -> Bezier5:
        """Control points of eq. 8: b_k = (k/m)(p_n - f_n(s_i)) + f_n(s_i), k = 0, 1, 2 and
        b_k = ((5-k)/m)(p_n - f_{n+1}(s_j)) + f_{n+1}(s_j), k = 3, 4, 5."""
        sx, sy, cx, cy = float(start[0]), float(start[1]), float(corner[0]), float(corner[1])
        ex, ey = float(end[0]), float(end[1])
        # (k / m for k = 0, 1, 2 and (5 - k) / m for k = 3, 4, 5, written out: the fold makes
        # one curve per corner)
        w0, w1, w2 = 0 / m, 1 / m, 2 / m
        dsx, dsy, dex, dey = cx - sx, cy - sy, cx - ex, cy - ey
        return cls.adopt(np.array((sx + w0 * dsx, sy + w0 * dsy, sx + w1 * dsx, sy + w1 * dsy,
                                   sx + w2 * dsx, sy + w2 * dsy, ex + w2 * dex, ey + w2 * dey,
                                   ex + w1 * dex, ey + w1 * dey, ex + w0 * dex,
                                   ey + w0 * dey)).reshape(6, 2))

    @classmethod
    def adopt(cls, cp: np.ndarray, shape: np.ndarray | None = None) -> Bezier5:
        """The curve of the new (6, 2) float array ``cp``, taken as it is (made read-only,
        not copied or checked); ``shape``: its key in a retiming cache when already known
        (:func:`planner.optimal_kernels.shape_key`, read by
        :meth:`planner.optimal.RetimeCache.curve`)."""
        cp.setflags(write=False)
        out = object.__new__(cls)
        object.__setattr__(out, "control_points", cp)
        object.__setattr__(out, "kind", "bezier5")
        if shape is not None:
            object.__setattr__(out, "_shape", shape)
        return out

    @property
    def power_basis(self) -> np.ndarray:
        """(6, 8), read-only: row k multiplies s**k; column pairs (x, y) of f and its first
        three derivatives."""
        return self._a

    # -------------------------------------------------------------- evaluation
    def derivatives(self, s: np.ndarray, order: int = 3) -> list[np.ndarray]:
        """[f, f', f'', f'''][: order + 1] at s, each (..., 2)."""
        powers = np.asarray(s, dtype=float)[..., None] ** _POW
        out = powers @ self._a[:, : 2 * order + 2]
        return [out[..., 2 * k : 2 * k + 2] for k in range(order + 1)]

    def position(self, s: np.ndarray) -> np.ndarray:
        return self.derivatives(s, 0)[0]

    def heading(self, s: np.ndarray) -> np.ndarray:
        d1 = self.derivatives(s, 1)[1]
        return np.arctan2(d1[..., 1], d1[..., 0])

    def curvature(self, s: np.ndarray) -> np.ndarray:
        _, d1, d2 = self.derivatives(s, 2)
        return _cross(d1, d2) / np.hypot(d1[..., 0], d1[..., 1]) ** 3

    def curvature_and_derivative(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """kappa = (f' x f'') / |f'|^3 and dkappa/ds = (f' x f''') / |f'|^3
        - 3 (f' x f'') (f' . f'') / |f'|^5, component-wise (optimal mode's curve grid,
        planner.optimal_kernels.curve_grid, evaluates the same at its samples)."""
        out = (np.asarray(s, dtype=float)[..., None] ** _POW) @ self._a
        x1, y1, x2, y2, x3, y3 = (out[..., k] for k in range(2, 8))
        speed2 = x1 * x1 + y1 * y1
        inv3 = 1.0 / (speed2 * np.sqrt(speed2))
        c12 = x1 * y2 - y1 * x2
        kappa = c12 * inv3
        dkappa = ((x1 * y3 - y1 * x3) - 3.0 * c12 * (x1 * x2 + y1 * y2) / speed2) * inv3
        return kappa, dkappa

    def zeta(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """zeta'(s) = |f'| [1, kappa];  zeta''(s) = (f'.f''/|f'|)[1, kappa] + |f'| [0, kappa']."""
        s = np.asarray(s, dtype=float)
        out = (s[..., None] ** _POW) @ self._a
        x1, y1, x2, y2, x3, y3 = (out[..., k] for k in range(2, 8))
        speed2 = x1 * x1 + y1 * y1
        speed = np.sqrt(speed2)
        c12 = x1 * y2 - y1 * x2
        dot12 = x1 * x2 + y1 * y2
        inv3 = 1.0 / (speed2 * speed)
        kappa = c12 * inv3
        dkappa = ((x1 * y3 - y1 * x3) - 3.0 * c12 * dot12 / speed2) * inv3
        dspeed = dot12 / speed
        z1 = np.empty(s.shape + (2,))
        z2 = np.empty(s.shape + (2,))
        z1[..., 0] = speed
        z1[..., 1] = speed * kappa
        z2[..., 0] = dspeed
        z2[..., 1] = dspeed * kappa + speed * dkappa
        return z1, z2

    def pose(self, s: float) -> tuple[float, float, float, float]:
        """(x, y, heading, |f'(s)|) at one s."""
        x, y, x1, y1 = (np.array([[s]]) ** _POW @ self._a[:, :4])[0].tolist()
        return x, y, math.atan2(y1, x1), math.sqrt(x1 * x1 + y1 * y1)

    @property
    def length(self) -> float:
        """Arc length by 24-point Gauss-Legendre quadrature of |f'|."""
        s = 0.5 * (_GL_X + 1.0)
        d1 = self.derivatives(s, 1)[1]
        return float(0.5 * np.sum(_GL_W * np.hypot(d1[:, 0], d1[:, 1])))

    def to_dict(self) -> dict[str, Any]:
        return {"type": "bezier5", "control_points": self.control_points.tolist()}


Segment = Line | Bezier5 | Rotation


def segment_from_dict(data: dict[str, Any]) -> Segment:
    kind = data.get("type")
    if kind == "line":
        return Line(tuple(data["p0"]), tuple(data["p1"]))
    if kind == "bezier5":
        return Bezier5(np.asarray(data["control_points"], dtype=float))
    if kind == "rotation":
        return Rotation(tuple(data["position"]), float(data["yaw0"]), float(data["angle"]))
    raise ValueError(f"unknown segment type {kind!r}")
