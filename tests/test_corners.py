"""Per-corner r search (planner.corners): deviation bound, never slower, feasible."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_timing import check_limits
from twr.planner import Planner, StartState, load_robot
from twr.planner.corners import plan_fastest_corners

PLANNER = Planner(load_robot())
POINTS = [[1.0, 0.0], [1.0, 1.0], [0.0, 1.2], [0.5, 1.6]]


def polyline_distance(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point to the polyline (an independent computation)."""
    best = np.full(len(pts), np.inf)
    for a, b in zip(poly[:-1], poly[1:], strict=True):
        d = b - a
        t = np.clip(((pts - a) @ d) / (d @ d), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(pts - (a + t[:, None] * d)).T))
    return best


@pytest.mark.parametrize("max_dev", [0.01, 0.04, 0.12])
def test_corner_search_respects_the_deviation_and_saves_time(max_dev: float) -> None:
    choice = plan_fastest_corners(PLANNER, StartState(), POINTS, max_deviation=max_dev)
    traj = choice.trajectory
    smp = traj.sample_uniform(500.0)
    poly = np.vstack(([0.0, 0.0], POINTS))
    dev = polyline_distance(np.column_stack((smp.x, smp.y)), poly)
    assert np.max(dev) <= max_dev * (1 + 1e-3)
    assert traj.duration <= choice.baseline.duration + 1e-12
    assert choice.time_saved == pytest.approx(choice.baseline.duration - traj.duration)
    check_limits(traj)
    base = choice.baseline.sample_uniform(500.0)
    base_dev = polyline_distance(np.column_stack((base.x, base.y)), poly)
    assert np.max(base_dev) <= max_dev * (1 + 1e-3)


def test_wider_bound_is_not_slower() -> None:
    tight = plan_fastest_corners(PLANNER, StartState(), POINTS, max_deviation=0.02)
    loose = plan_fastest_corners(PLANNER, StartState(), POINTS, max_deviation=0.1)
    assert loose.trajectory.duration < tight.trajectory.duration
