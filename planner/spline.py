"""Curvature-spaced knots for the paper's cubic splines (Section IV-B, Fig. 7-8).

The paper approximates sd_max(s), b(s) and c(s) along a curve by cubic splines whose knots
are spaced by curvature: the step ds shrinks as |kappa| grows, by a quadratic law between
(kappa_min, ds_max) and (kappa_max, ds_min).  The splines are then searched in closed form
for their global minimum (sd_kin) and their local maxima (the ADLC torque peaks).  The march,
the natural splines and the search run compiled, with the rest of a new corner's curve speed
(:func:`planner.optimal_kernels.curve_speed`: ``_knots``, ``_natural_spline``,
``_stationary``); this module holds the law's parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import PathParameterError


@dataclass(frozen=True)
class KnotRule:
    """Quadratic step-size law of Fig. 8 (s is the curve parameter in [0, 1]):
        ds = ds_min + (ds_max - ds_min) (1 - u)^2,
        u = (|kappa| - kappa_min) / (kappa_max - kappa_min), clipped to [0, 1]."""

    ds_max: float = 0.1
    ds_min: float = 0.02
    kappa_min: float = 0.0
    kappa_max: float = 20.0  # [1/m]

    def validate(self) -> None:
        if not 1e-4 <= self.ds_min <= self.ds_max <= 1.0:
            raise PathParameterError(
                f"knots: need 1e-4 <= ds_min <= ds_max <= 1, got ds_min={self.ds_min!r}, "
                f"ds_max={self.ds_max!r}", field="knots")
        if not 0.0 <= self.kappa_min < self.kappa_max < float("inf"):
            raise PathParameterError(
                f"knots: need 0 <= kappa_min < kappa_max (finite), got kappa_min="
                f"{self.kappa_min!r}, kappa_max={self.kappa_max!r}", field="knots")
