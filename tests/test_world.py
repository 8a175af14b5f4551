"""The simulated world in process (PyBullet, no Zenoh): a map's occupied cells as boxes and
obstacle meshes, contact episodes of a robot driven into a wall, the laser against an
independent ray-cast on the occupancy grid in numpy."""

from __future__ import annotations

import math
import time

import numpy as np
import pybullet as pb
import pytest

from twr.planner.occupancy import OccupancyGrid
from twr.planner.robot import load_robot
from twr.services.wire.scans import decode_scan, scan_message
from twr.simulator.contacts import Episodes
from twr.simulator.events import collision_event
from twr.simulator.laser import LaserError, LaserParams
from twr.simulator.obstacles import BOXES_PER_BODY, ObstacleMap, box_mesh, merge_boxes
from twr.simulator.simulation import SimOptions, Simulation
from twr.simulator.world import WorldError

ROBOT = load_robot()


def painted(boxes: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """How many boxes cover each cell."""
    count = np.zeros(shape, dtype=int)
    for i0, j0, i1, j1 in boxes:
        count[j0:j1, i0:i1] += 1
    return count


@pytest.mark.parametrize("seed", range(6))
def test_boxes_cover_every_occupied_cell_once_and_no_free_cell(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rows, cols = rng.integers(1, 60, 2)
    occ = rng.random((rows, cols)) < rng.choice([0.05, 0.3, 0.7, 0.97])
    for _ in range(3):  # rectangles, which should merge into few boxes
        j, i = rng.integers(0, rows), rng.integers(0, cols)
        occ[j:j + rng.integers(1, 20), i:i + rng.integers(1, 20)] = True
    boxes = merge_boxes(occ)
    assert boxes.dtype.kind == "i" and boxes.shape[1] == 4
    assert (boxes[:, 0] < boxes[:, 2]).all() and (boxes[:, 1] < boxes[:, 3]).all()
    np.testing.assert_array_equal(painted(boxes, occ.shape), occ.astype(int))


def test_box_merging_of_simple_shapes() -> None:
    assert merge_boxes(np.zeros((5, 7), bool)).shape == (0, 4)
    full = np.ones((5, 7), bool)
    assert merge_boxes(full).tolist() == [[0, 0, 7, 5]]
    room = np.zeros((50, 40), bool)
    room[[0, -1], :] = room[:, [0, -1]] = True
    assert len(merge_boxes(room)) == 4  # two rows, two columns between them
    # The mesh of a box: its corners at the cells' edges, from the floor to the height.
    v, idx = box_mesh(np.array([[2, 1, 5, 3]]), 0.1, 0.5)
    assert v.min(axis=0).tolist() == pytest.approx([0.2, 0.1, 0.0])
    assert v.max(axis=0).tolist() == pytest.approx([0.5, 0.3, 0.5])
    assert len(idx) == 30 and idx.max() == 7


def room(res: float = 0.05, origin=(-2.0, -2.0, 0.0), size: int = 80) -> OccupancyGrid:
    """A room of ``size`` cells square with 2-cell walls, a wall across it 1 m ahead of the
    robot (cells 60-61: x = 1.0 .. 1.1 from the origin), a post and an unknown patch."""
    d = np.zeros((size, size), dtype=np.int8)
    d[:2, :] = d[-2:, :] = d[:, :2] = d[:, -2:] = 100
    d[10:50, 60:62] = 100
    d[55:60, 30:33] = 100
    d[20:30, 20:30] = -1  # unknown: free space in the world
    return OccupancyGrid(res, origin, d)


def numpy_ranges(grid: OccupancyGrid, x: float, y: float, angles: np.ndarray,
                 range_max: float, step: float) -> np.ndarray:
    """Distance to the first occupied cell along each ray, marched in ``step``; inf within
    ``range_max`` of none."""
    s = np.arange(0.0, range_max + step, step)
    px = x + np.cos(angles)[:, None] * s[None, :]
    py = y + np.sin(angles)[:, None] * s[None, :]
    u = grid.to_cells(np.column_stack((px.ravel(), py.ravel())))
    i, j = np.floor(u[:, 0]).astype(int), np.floor(u[:, 1]).astype(int)
    inside = (i >= 0) & (i < grid.width) & (j >= 0) & (j < grid.height)
    hit = np.zeros(len(i), bool)
    hit[inside] = grid.occupied[j[inside], i[inside]]
    hit = hit.reshape(px.shape)
    first = np.argmax(hit, axis=1)
    return np.where(hit.any(axis=1), s[first], np.inf)


def on_occupied(grid: OccupancyGrid, points: np.ndarray, tol: float) -> np.ndarray:
    """Whether each point is within ``tol`` of an occupied cell (on its surface)."""
    u = grid.to_cells(points)
    d = tol / grid.resolution
    out = np.zeros(len(u), bool)
    for du in (-d, d):
        for dv in (-d, d):
            i = np.floor(u[:, 0] + du).astype(int)
            j = np.floor(u[:, 1] + dv).astype(int)
            ok = (i >= 0) & (i < grid.width) & (j >= 0) & (j < grid.height)
            out[ok] |= grid.occupied[j[ok], i[ok]]
    return out


@pytest.mark.parametrize("origin", [(-2.0, -2.0, 0.0), (-1.5, -2.6, 0.4)])
def test_scans_agree_with_a_ray_cast_on_the_grid(origin: tuple[float, float, float]) -> None:
    grid = room(origin=origin)
    params = LaserParams(beams=360)
    sim = Simulation(ROBOT, SimOptions(laser=params), grid)
    try:
        laser = sim.lasers[0]
        rng = np.random.default_rng(3)
        poses = [(0.0, 0.0, 0.0)] + [(rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6),
                                      rng.uniform(-math.pi, math.pi)) for _ in range(4)]
        res = grid.resolution
        for x, y, yaw in poses:
            got = laser.scan(x, y, yaw).astype(float)
            ang = yaw + params.geometry().angles(params.beams)
            want = numpy_ranges(grid, x, y, ang, params.range_max, res / 10)
            want[want > params.range_max] = np.inf
            want[want < params.range_min] = -np.inf
            both = np.isfinite(got) & np.isfinite(want)
            err = np.abs(got[both] - want[both])
            # The march steps a tenth of a cell: it can step over a cell's corner that a ray
            # grazes (then it finds the next obstacle, a beam in a scan or none).
            assert both.sum() > 300, (x, y, yaw)
            assert np.mean(err <= res) >= 0.99, (x, y, yaw, np.sort(err)[-5:])
            assert (np.isinf(got) == np.isinf(want)).mean() >= 0.99
            # Every return ends on the surface of an occupied cell, grazing ones included.
            hits = np.isfinite(got)
            a = ang[hits]
            p = np.column_stack((x + got[hits] * np.cos(a), y + got[hits] * np.sin(a)))
            assert on_occupied(grid, p, 1e-3).all(), p[~on_occupied(grid, p, 1e-3)]
        # Simulation.scan: the robot's own pose, the same ranges.
        ranges, pose = sim.scan(0)
        np.testing.assert_allclose(ranges, laser.scan(*pose), atol=1e-4)
        ahead = ranges[0]  # the wall across the room, 1 m ahead less the origin's shift
        assert np.isfinite(ahead)
    finally:
        sim.close()


def test_the_laser_sees_neither_the_robot_nor_the_floor_and_adds_seeded_noise() -> None:
    empty = OccupancyGrid(0.05, (-2.0, -2.0, 0.0), np.zeros((80, 80), dtype=np.int8))
    sim = Simulation(ROBOT, SimOptions(laser=LaserParams(beams=90)), empty)
    try:
        assert np.isposinf(sim.scan(0)[0]).all()  # no obstacle: no return at all
    finally:
        sim.close()
    grid = room()
    noisy = LaserParams(noise=0.01, seed=7)
    a, b = (Simulation(ROBOT, SimOptions(laser=noisy), grid) for _ in range(2))
    exact = Simulation(ROBOT, SimOptions(laser=LaserParams()), grid)
    try:
        ra, rb, r0 = a.scan(0)[0], b.scan(0)[0], exact.scan(0)[0]
        np.testing.assert_array_equal(ra, rb)  # the same seed, the same noise
        ok = np.isfinite(r0) & np.isfinite(ra)
        assert 0.005 < float(np.std(ra[ok] - r0[ok])) < 0.015
    finally:
        for s in (a, b, exact):
            s.close()
    with pytest.raises(LaserError) as err:
        LaserParams(height=0.6).check(0.5)
    assert err.value.field == "height" and err.value.code == "invalid_laser"


def test_a_scan_message_round_trips() -> None:
    params = LaserParams()
    ranges = np.array([1.0, np.inf, -np.inf, np.nan] * 90, dtype=np.float32)
    msg = scan_message("r1", 1.25, 7, (0.5, -0.25, 0.1), params.geometry(), ranges)
    from twr.services.wire import MSGPACK, encode

    raw = encode(msg, MSGPACK)
    assert len(raw) < 1700  # 360 float32 and the fields
    scan = decode_scan(raw)
    assert scan.t == 1.25 and scan.pose == (0.5, -0.25, 0.1) and scan.frame_id == "base_scan"
    np.testing.assert_array_equal(scan.ranges, ranges)
    assert scan.geometry == params.geometry()


def drive(sim: Simulation, tau: float, seconds: float) -> None:
    body = sim.bodies[0]
    for _ in range(int(seconds / sim.dt)):
        body.set_torques(tau, tau)
        sim.advance()


def test_driving_into_a_wall_is_one_collision_per_episode() -> None:
    sim = Simulation(ROBOT, SimOptions(), room())
    try:
        tau = 0.8 * ROBOT.wheel_torque_max[0]
        drive(sim, tau, 6.0)  # reaches the wall at x = 1.0 after about 4 s and pushes on
        first = sim.take_collisions()
        assert len(first) == 1, first
        c = first[0]
        assert c.count == 1 and sim.collision_count(0) == 1 and c.v > 0.02
        assert c.point[0] == pytest.approx(1.0, abs=2e-3) and abs(c.point[1]) < 0.02
        x, y, yaw = c.pose
        assert 0.85 < x < 1.0 and abs(y) < 0.02  # the axle behind the front caster
        drive(sim, -tau, 1.0)  # back off ...
        drive(sim, 0.0, 1.0)
        assert sim.take_collisions() == [] and not sim.episodes[0].active
        drive(sim, tau, 3.0)  # ... and into it again: a second episode
        again = sim.take_collisions()
        assert [c.count for c in again] == [2]
        ev = collision_event(again[0], "r1-x-000001")
        assert ev["type"] == "collision" and ev["count"] == 2 and len(ev["point"]) == 2
    finally:
        sim.close()


def test_episodes_end_after_the_release_time() -> None:
    ep = Episodes(release=0.2)
    samples = [(0.0, True), (0.1, False), (0.15, True),  # a bounce: the same episode
               (0.3, False), (0.36, False),  # 0.21 s without contact: over
               (0.4, True), (0.5, True), (0.9, False), (1.0, True)]
    starts = [t for t, touching in samples if ep.update(t, touching)]
    assert starts == [0.0, 0.4, 1.0] and ep.count == 3 and ep.active


def test_maps_the_robots_do_not_fit_are_refused() -> None:
    grid = room()
    blocked = OccupancyGrid(grid.resolution, (-0.05, -0.05, 0.0), grid.data)  # a wall at 0
    with pytest.raises(WorldError) as err:
        Simulation(ROBOT, SimOptions(), blocked)
    assert err.value.code == "spawn_in_obstacle" and err.value.field == "map"
    big = OccupancyGrid(1.0, (-40.0, -40.0, 0.0), np.zeros((80, 80), dtype=np.int8))
    with pytest.raises(WorldError) as err:
        Simulation(ROBOT, SimOptions(robot_ids=("r1", "r2"), layout="shared"), big)
    assert err.value.code == "map_too_large"
    # Shared and separate worlds: each robot has its copy at its own spawn point.
    sim = Simulation(ROBOT, SimOptions(robot_ids=("r1", "r2"), layout="shared",
                                       laser=LaserParams()), grid)
    try:
        (r1, _), (r2, _) = sim.scan(0), sim.scan(1)
        np.testing.assert_allclose(r1, r2, atol=1e-4)
        assert sim.obstacles[0] != sim.obstacles[1]
    finally:
        sim.close()


def test_a_large_map_loads_fast_in_a_few_meshes() -> None:
    rng = np.random.default_rng(1)
    cells = np.where(rng.random((200, 200)) < 0.3, 100, 0).astype(np.int8)
    cells[90:110, 90:110] = 0
    grid = OccupancyGrid(0.05, (-5.0, -5.0, 0.0), cells)
    start = time.perf_counter()
    om = ObstacleMap.of(grid)
    client = pb.connect(pb.DIRECT)
    try:
        bodies = om.add_to(client, (0.0, 0.0))
        elapsed = time.perf_counter() - start
        assert len(bodies) == math.ceil(len(om.boxes) / BOXES_PER_BODY) == 2
        # Measured 0.15-0.3 s on 2 cores for its 7400 boxes; a room map takes 1 ms.
        assert elapsed < 1.0, elapsed
    finally:
        pb.disconnect(client)


def test_the_simulator_refuses_a_bad_world_with_code_and_field(tmp_path) -> None:
    """``twr-simulator --map`` exits 2 with the code and the field before it connects."""
    import subprocess
    import sys

    from tests.procs import REPO
    from tests.test_maps import write_pgm, write_yaml

    px = np.full((40, 40), 254, dtype=np.uint8)
    px[18:22, 18:22] = 0  # an obstacle on the start
    write_pgm(tmp_path / "blocked.pgm", px)
    cases = {
        "blocked": (write_yaml(tmp_path / "blocked.yaml", "blocked.pgm",
                               origin=[-1.0, -1.0, 0.0]), "spawn_in_obstacle (field map)"),
        "missing": (tmp_path / "nowhere.yaml", "invalid_map (field yaml)"),
        "no image": (write_yaml(tmp_path / "gone.yaml", "gone.pgm"), "invalid_map (field image)"),
    }
    for name, (path, said) in cases.items():
        out = subprocess.run([sys.executable, "-m", "twr.simulator", "--map", str(path),
                              "--connect", "tcp/127.0.0.1:9", "--no-multicast-scouting"],
                             cwd=REPO, capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and said in out.stderr, (name, out.stderr[-2000:])
    out = subprocess.run([sys.executable, "-m", "twr.simulator", "--scan-rate", "-1"],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--scan-rate" in out.stderr
