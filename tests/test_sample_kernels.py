"""The compiled wheel references (planner/sample_kernels.py, ``Trajectory.wheel_references``:
what the planner service streams) against ``Trajectory.sample``'s numpy evaluation of the
same plans, and their wheel accelerations against finite differences of their own speeds."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

from twr.planner import Planner, PlanOptions, StartState, load_robot
from twr.planner.errors import PlannerError
from twr.planner.waypoints import polyline_from_turns


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner(load_robot())


def _plans(planner: Planner, seed: int) -> list:
    """A plan from rest of a random chain (sharp turns: rotations in place too), in both modes,
    with and without a jerk limit, and a replan of each (a shared segment chain)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 9))
    turns = list(rng.uniform(10.0, 178.0, n) * rng.choice([-1.0, 1.0], n))
    pts = polyline_from_turns(turns, list(rng.uniform(0.1, 1.5, n + 1)))[1:]
    out = []
    for mode in ("paper", "optimal"):
        for jerk in (None, 40.0):
            opts = PlanOptions(mode=mode, wheel_jerk_max=jerk)
            traj = planner.plan(StartState(heading=float(rng.uniform(-3, 3))), pts, opts)
            out.append(traj)
            with contextlib.suppress(PlannerError):  # (at speed too close to a sharp corner)
                out.append(planner.replan(traj, 0.3 * traj.duration, pts[-2:], opts))
    return out


@pytest.mark.parametrize("seed", range(8))
def test_wheel_references_are_the_samples(planner: Planner, seed: int) -> None:
    kinds = set()
    for traj in _plans(planner, seed):
        kinds.update(seg.geometry.kind for seg in traj.segments)
        # Times before the start and after the end are clipped, as sample() clips them.
        t = np.concatenate(([-0.5], np.arange(0.0, traj.duration + 0.05, 0.005), [1e3]))
        smp = traj.sample(t)
        ref = traj.wheel_references(t)
        for got, want in ((ref.qd, smp.qd), (ref.qdd, smp.qdd), (ref.tau, smp.tau),
                          (ref.pose, np.column_stack((smp.x, smp.y, smp.yaw)))):
            assert got.shape == want.shape and got.flags.c_contiguous
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        # A window from mid-plan (the segments packed for the kernel start after the first).
        k = len(traj.segments) // 2
        w = traj.segments[k].t_start + np.arange(40) * 0.005
        np.testing.assert_allclose(traj.wheel_references(w).qd, traj.sample(w).qd,
                                   rtol=1e-12, atol=1e-12)
    assert kinds >= {"line", "bezier5"}


def test_rotations_are_covered(planner: Planner) -> None:
    traj = planner.plan(StartState(), polyline_from_turns([170.0, -175.0], [0.5, 0.6, 0.4])[1:],
                        PlanOptions())
    assert "rotation" in {seg.geometry.kind for seg in traj.segments}
    t = np.arange(0.0, traj.duration, 0.005)
    ref, smp = traj.wheel_references(t), traj.sample(t)
    np.testing.assert_allclose(ref.pose[:, 2], smp.yaw, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref.tau, smp.tau, rtol=1e-12, atol=1e-12)


def test_accelerations_are_the_speeds_derivative(planner: Planner) -> None:
    traj = _plans(planner, 3)[0]
    dt = 1e-5
    t = np.linspace(0.01, traj.duration - 0.01, 400)
    ref = traj.wheel_references(t)
    fd = (traj.wheel_references(t + dt).qd - traj.wheel_references(t - dt).qd) / (2 * dt)
    # (a phase boundary inside +-dt: the one-sided accelerations differ there)
    ok = np.all(np.abs(fd - ref.qdd) <= 1e-4 * (1.0 + np.abs(ref.qdd)), axis=1)
    assert ok.mean() > 0.95


def test_scalar_empty_and_bad_times(planner: Planner) -> None:
    traj = _plans(planner, 0)[0]
    one = traj.wheel_references(0.25)
    assert one.qd.shape == (1, 2) and one.pose.shape == (1, 3)
    np.testing.assert_allclose(one.qd, traj.sample(0.25).qd, rtol=1e-12, atol=1e-12)
    empty = traj.wheel_references(np.zeros(0))
    assert empty.qd.shape == (0, 2) and empty.pose.shape == (0, 3)
    with pytest.raises(ValueError, match="times must be finite"):
        traj.wheel_references([0.1, float("nan")])
