"""Geometry of the concatenated Bezier curve (eq. 5-11, 14-17) against independent checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import Delaunay

from twr.planner import Planner, PlanOptions, StartState, WaypointError, load_robot
from twr.planner.path import Bezier5, Line, Rotation
from twr.planner.waypoints import (
    lane_change,
    point_to_point,
    polyline_from_turns,
    simplify,
    turn_angle,
)

ROBOT = load_robot()
PLANNER = Planner(ROBOT)


def corner_curve(turn_deg: float, r: float, m: int = 3) -> Bezier5:
    p = np.array([0.3, -0.2])
    u = np.array([1.0, 0.0])
    v = np.array([math.cos(math.radians(turn_deg)), math.sin(math.radians(turn_deg))])
    return Bezier5.corner(p - r * u, p, p + r * v, m)


@pytest.mark.parametrize("turn,r,m", [(30, 0.1, 3), (90, 0.05, 3), (150, 0.2, 4), (170, 0.1, 5)])
def test_derivatives_match_finite_differences(turn: float, r: float, m: int) -> None:
    c = corner_curve(turn, r, m)
    s = np.linspace(0.05, 0.95, 19)
    h = 1e-5
    f, d1, d2, d3 = c.derivatives(s, 3)
    fp, d1p, d2p, _ = c.derivatives(s + h, 3)
    fm, d1m, d2m, _ = c.derivatives(s - h, 3)
    scale = np.max(np.abs(d1))
    np.testing.assert_allclose(d1, (fp - fm) / (2 * h), atol=1e-6 * scale)
    np.testing.assert_allclose(d2, (d1p - d1m) / (2 * h), atol=1e-5 * np.max(np.abs(d2)))
    np.testing.assert_allclose(d3, (d2p - d2m) / (2 * h), atol=1e-5 * np.max(np.abs(d3)))
    # zeta' = [|f'|, d(heading)/ds] from positions alone (an independent route to eq. 16).
    z1, z2 = c.zeta(s)
    speed_fd = np.hypot(*((fp - fm) / (2 * h)).T)
    yaw_rate_fd = (np.unwrap([c.heading(s + h), c.heading(s - h)], axis=0)[0] - c.heading(s - h))
    np.testing.assert_allclose(z1[:, 0], speed_fd, rtol=1e-7)
    np.testing.assert_allclose(z1[:, 1], yaw_rate_fd / (2 * h), rtol=1e-5, atol=1e-6)
    z1p, _ = c.zeta(s + h)
    z1m, _ = c.zeta(s - h)
    np.testing.assert_allclose(z2, (z1p - z1m) / (2 * h), rtol=1e-4, atol=1e-5 * np.max(np.abs(z2)))
    # kappa' from the closed form against finite differences of kappa.
    kap, dkap = c.curvature_and_derivative(s)
    np.testing.assert_allclose(dkap, (c.curvature(s + h) - c.curvature(s - h)) / (2 * h),
                               rtol=1e-4, atol=1e-4 * np.max(np.abs(dkap)))


@settings(max_examples=60, deadline=None)
@given(turn=st.floats(5, 175), r=st.floats(0.01, 1.0), m=st.integers(3, 8))
def test_curve_ends_have_zero_curvature_and_stay_in_polygon(turn: float, r: float, m: int) -> None:
    c = corner_curve(turn, r, m)
    kappa_ends = c.curvature(np.array([0.0, 1.0]))
    kmax = np.max(np.abs(c.curvature(np.linspace(0, 1, 201))))
    assert np.all(np.abs(kappa_ends) <= 1e-9 * max(kmax, 1.0))
    # End tangents are along the two lines with |f'| = (5/m) r (eq. 9).
    _, d1 = c.derivatives(np.array([0.0, 1.0]), 1)
    np.testing.assert_allclose(np.hypot(*d1.T), 5.0 / m * r, rtol=1e-12)
    # The curve lies inside the convex hull of its control points (Fig. 3).
    hull = Delaunay(c.control_points)
    pts = c.position(np.linspace(0.001, 0.999, 400))
    centre = c.control_points.mean(axis=0)
    shrunk = centre + (pts - centre) * (1 - 1e-9)
    assert np.all(hull.find_simplex(shrunk) >= 0)


def test_arc_length_matches_dense_polyline() -> None:
    c = corner_curve(120, 0.3, 3)
    pts = c.position(np.linspace(0, 1, 200001))
    assert c.length == pytest.approx(np.sum(np.hypot(*np.diff(pts, axis=0).T)), rel=1e-8)
    line = Line((0.0, 0.0), (3.0, 4.0))
    assert line.length == 5.0
    assert np.all(line.curvature(np.linspace(0, 1, 5)) == 0.0)


def test_rotation_in_place_twist() -> None:
    rot = Rotation((1.0, 2.0), 0.5, -1.2)
    z1, z2 = rot.zeta(np.linspace(0, 1, 5))
    assert np.all(z1[:, 0] == 0.0) and np.all(z1[:, 1] == -1.2) and np.all(z2 == 0.0)
    assert rot.heading(np.array([1.0]))[0] == pytest.approx(-0.7)


chains = st.integers(2, 5).flatmap(
    lambda n: st.tuples(
        st.lists(st.floats(5, 175).map(lambda a: a * (1 if a > 90 else -1)), min_size=n - 1,
                 max_size=n - 1),
        st.lists(st.floats(0.05, 3.0), min_size=n, max_size=n),
    )
)


@settings(max_examples=40, deadline=None)
@given(chain=chains)
def test_planned_chain_is_curvature_continuous(chain) -> None:
    turns, lengths = chain
    pts = polyline_from_turns(turns, lengths)
    traj = PLANNER.plan(StartState(tuple(pts[0]), 0.0, 0.0), pts[1:], PlanOptions())
    for a, b in zip(traj.segments[:-1], traj.segments[1:], strict=True):
        if "rotation" in (a.geometry.kind, b.geometry.kind):
            continue  # a pivot: the robot is at rest, heading changes in place
        ka = a.geometry.curvature(np.array([a.profile.s_end]))[0]
        kb = b.geometry.curvature(np.array([b.profile.s[0]]))[0]
        assert abs(ka - kb) < 1e-6
        pa = a.geometry.position(np.array([a.profile.s_end]))[0]
        pb = b.geometry.position(np.array([b.profile.s[0]]))[0]
        assert np.hypot(*(pa - pb)) < 1e-9
        ya = a.geometry.heading(np.array([a.profile.s_end]))[0]
        yb = b.geometry.heading(np.array([b.profile.s[0]]))[0]
        assert abs(math.remainder(ya - yb, 2 * math.pi)) < 1e-9


def test_lane_change_and_point_to_point_helpers() -> None:
    pts = lane_change((0.0, 0.0), 0.0, 0.3, 1.2)
    assert pts.shape == (3, 2)
    assert pts[-1] == pytest.approx([1.2, 0.3])
    assert turn_angle(np.zeros(2), pts[0], pts[1]) > 0 > turn_angle(pts[0], pts[1], pts[2])
    p2p = point_to_point((0.0, 0.0), 0.0, (1.0, 1.0), math.pi / 2, 0.2)
    assert p2p[0] == pytest.approx([0.2, 0.0])  # p1 fixes the start heading
    assert p2p[-2] == pytest.approx([1.0, 0.8])  # p3 fixes the final heading
    assert p2p[-1] == pytest.approx([1.0, 1.0])
    square = point_to_point((0.0, 0.0), 0.0, (0.0, 0.1), math.pi, 0.2)
    assert len(square) == 3  # two right angles: no p2
    behind = point_to_point((0.0, 0.0), 0.0, (0.1, 0.05), 0.0, 0.2)
    assert len(behind) == 4  # p2 inserted against the near-reversals at p1 and p3
    turns = [abs(turn_angle(a, b, c)) for a, b, c in
             zip(np.vstack(([0.0, 0.0], behind))[:-2], behind[:-1], behind[1:], strict=True)]
    assert max(turns) < math.radians(170)


def test_polyline_from_turns() -> None:
    pts = polyline_from_turns([90.0, -45.0], [1.0, 1.0, math.sqrt(2.0)], start=(1.0, 2.0))
    np.testing.assert_allclose(pts, [[1, 2], [2, 2], [2, 3], [3, 4]], atol=1e-12)
    with pytest.raises(ValueError, match="one turn fewer"):
        polyline_from_turns([10.0], [1.0])


def test_pose_agrees_with_the_vectorised_evaluation() -> None:
    """The scalar pose (replanning's start state) against position, heading and zeta'."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        s = float(rng.uniform(0.0, 1.0))
        for g in (
            Line(tuple(rng.normal(size=2)), tuple(rng.normal(size=2))),
            Rotation((1.0, 2.0), float(rng.uniform(-4, 4)), float(rng.uniform(-7, 7))),
            Bezier5(rng.normal(size=(6, 2))),
        ):
            ss = np.array([s])
            want = (*g.position(ss)[0], float(g.heading(ss)[0]), float(g.zeta(ss)[0][0, 0]))
            np.testing.assert_allclose(g.pose(s), want, rtol=1e-13, atol=1e-13)


def _distance_to_polyline(p: np.ndarray, poly: np.ndarray) -> float:
    """Brute force: the smallest distance from p to any segment of poly."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab),
                                                               1e-300), 0.0, 1.0)
    return float(np.min(np.hypot(*(a + t[:, None] * ab - p).T)))


@pytest.mark.parametrize("tol", [0.005, 0.02, 0.1])
def test_simplify_keeps_a_dense_path_within_its_tolerance(tol: float) -> None:
    rng = np.random.default_rng(5)
    s = np.arange(0.0, 10.0, 0.025)  # a pose every 2.5 cm, as Nav2's planners give
    dense = np.column_stack((s, 0.4 * np.sin(0.8 * s) + 0.001 * rng.standard_normal(len(s))))
    out = simplify(dense, tol)
    assert len(out) < len(dense) / 5
    assert np.array_equal(out[0], dense[0]) and np.array_equal(out[-1], dense[-1])
    assert max(_distance_to_polyline(p, out) for p in dense) <= tol * (1 + 1e-9)
    assert len(simplify(dense, 0.0)) == len(dense)


def test_simplify_refuses_a_bad_tolerance() -> None:
    for bad in (-0.1, float("nan"), "0.1"):
        with pytest.raises(WaypointError, match="simplify tolerance"):
            simplify(np.zeros((3, 2)) + [[0, 0], [1, 0], [2, 1]], bad)
