"""Maps in the planner core: map_server files, the occupancy grid, clearance against
brute-force distances, the r back-off, refused routes and the speed cap near unknown space.

Brute force: the distance of every point to every occupied (or not free) cell centre, with
numpy, independently of scipy's distance transform."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from twr.planner import Planner, PlanOptions, StartState, load_robot
from twr.planner.clearance import Clearance, sample_segment
from twr.planner.errors import CollisionError, MapError, OutsideMapError, PlannerError
from twr.planner.goal_fields import parse_goal_fields
from twr.planner.map_file import load_map
from twr.planner.occupancy import MAX_CELLS, OccupancyGrid
from twr.planner.path import Bezier5, Line

ROBOT = load_robot()
CORE = Planner(ROBOT)


# ---------------------------------------------------------------------- helpers
def brute(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Distance of each point to the nearest centre (inf without centres)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(centres) == 0:
        return np.full(len(points), np.inf)
    d = points[:, None, :] - centres[None, :, :]
    return np.sqrt(np.min(d[..., 0] ** 2 + d[..., 1] ** 2, axis=1))


def not_free_centres(grid: OccupancyGrid) -> np.ndarray:
    """Centres of the cells that are not free, the ring of cells around the grid included
    (outside the map is not known free)."""
    pad = np.ones((grid.height + 2, grid.width + 2), dtype=bool)
    pad[1:-1, 1:-1] = ~grid.free
    j, i = np.nonzero(pad)
    return grid.to_world(np.stack((i - 0.5, j - 0.5), axis=1))


def write_pgm(path: Path, pixels: np.ndarray) -> None:
    h, w = pixels.shape
    path.write_bytes(f"P5\n{w} {h}\n255\n".encode() + pixels.astype(np.uint8).tobytes())


def write_yaml(path: Path, image: str, **keys: object) -> Path:
    doc = {"image": image, "resolution": 0.05, "origin": [0.0, 0.0, 0.0], **keys}
    path.write_text("".join(f"{k}: {v}\n" for k, v in doc.items()))
    return path


def grid_of(cells: np.ndarray, res: float = 0.05, origin=(0.0, 0.0, 0.0)) -> OccupancyGrid:
    return OccupancyGrid(res, origin, np.asarray(cells, dtype=np.int8))


def room(res: float = 0.02, size: float = 3.0, origin=(-0.5, -1.0, 0.0)) -> OccupancyGrid:
    n = round(size / res)
    return grid_of(np.zeros((n, n)), res, origin)


def mark(grid: OccupancyGrid, value: int, x0: float, x1: float, y0: float, y1: float
         ) -> OccupancyGrid:
    """A copy with the cells whose centres lie in [x0, x1] x [y0, y1] set to ``value``."""
    data = grid.data.copy()
    j, i = np.indices(data.shape)
    c = grid.to_world(np.stack((i.ravel() + 0.5, j.ravel() + 0.5), axis=1))
    inside = (c[:, 0] >= x0) & (c[:, 0] <= x1) & (c[:, 1] >= y0) & (c[:, 1] <= y1)
    data[inside.reshape(data.shape)] = value
    return OccupancyGrid(grid.resolution, grid.origin, data)


# ---------------------------------------------------------------------- map files
def test_map_server_files_pgm_and_png(tmp_path: Path) -> None:
    from PIL import Image

    px = np.full((4, 6), 254, dtype=np.uint8)  # 6 wide, 4 high; row 0 is the top
    px[0, 0] = 0  # black: occupied, at the top-left
    px[3, 5] = 180  # grey (p = 0.29): unknown, at the bottom-right
    px[1, 2] = 100  # p = 0.61: unknown between 0.25 and 0.65
    write_pgm(tmp_path / "m.pgm", px)
    grid = load_map(write_yaml(tmp_path / "m.yaml", "m.pgm", origin=[1.0, -2.0, 0.0]))
    assert (grid.width, grid.height, grid.resolution) == (6, 4, 0.05)
    assert grid.data[3, 0] == 100  # image row 0 -> the grid's top row
    assert grid.data[0, 5] == -1 and grid.data[2, 2] == -1
    assert grid.counts() == {"free": 21, "occupied": 1, "unknown": 2}
    # origin: the lower-left corner of cell (0, 0); the occupied cell's centre
    assert np.allclose(grid.cell_centres(grid.occupied), [[1.025, -2.0 + 3.5 * 0.05]])
    # negate and thresholds
    neg = load_map(write_yaml(tmp_path / "n.yaml", "m.pgm", negate=1))
    assert neg.data[3, 0] == 0 and neg.data[0, 0] == 100
    loose = load_map(write_yaml(tmp_path / "t.yaml", "m.pgm", occupied_thresh=0.5))
    assert loose.data[2, 2] == 100
    # PNG (RGBA), scale mode: a transparent pixel is unknown, a grey one scaled
    rgba = np.zeros((2, 3, 4), dtype=np.uint8)
    rgba[..., :3] = 255
    rgba[..., 3] = 255
    rgba[0, 1, 3] = 0
    rgba[1, 2, :3] = 140  # p = 0.45: between the thresholds
    Image.fromarray(rgba, "RGBA").save(tmp_path / "s.png")
    scaled = load_map(write_yaml(tmp_path / "s.yaml", "s.png", mode="scale"))
    assert scaled.data[1, 1] == -1  # the top row, second pixel
    assert scaled.data[0, 2] == round(100 * (115 / 255 - 0.25) / 0.4)
    assert load_map(write_yaml(tmp_path / "r.yaml", "s.png")).data[0, 2] == -1  # trinary


# map_saver's output as ROBOTIS ships it (turtlebot3_navigation2/map/turtlebot3_world.yaml
# and map.yaml): six-digit numbers, negate 0, thresholds 0.65 / 0.196, and in map.yaml the
# image path map_saver was given, ~/map.pgm.
ROBOTIS_YAML = """image: {image}
resolution: 0.050000
origin: [-10.000000, -10.000000, 0.000000]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196

"""


def test_map_saver_files_as_robotis_ships_them(tmp_path: Path) -> None:
    px = np.full((8, 8), 254, dtype=np.uint8)
    px[0, 7] = 0  # occupied, top-right
    px[7, 0] = 205  # map_saver's unknown grey (p = 0.196: neither free nor occupied)
    write_pgm(tmp_path / "turtlebot3_world.pgm", px)
    (tmp_path / "turtlebot3_world.yaml").write_text(ROBOTIS_YAML.format(
        image="turtlebot3_world.pgm"))
    grid = load_map(tmp_path / "turtlebot3_world.yaml")
    assert grid.resolution == 0.05 and grid.origin == (-10.0, -10.0, 0.0)
    assert grid.data[7, 7] == 100 and grid.data[0, 0] == -1
    assert grid.counts() == {"free": 62, "occupied": 1, "unknown": 1}
    # map.yaml's image is read from the YAML file's folder, as map_server reads it
    (tmp_path / "map.yaml").write_text(ROBOTIS_YAML.format(image="~/map.pgm"))
    with pytest.raises(MapError) as err:
        load_map(tmp_path / "map.yaml")
    assert err.value.field == "image"
    assert "'~' is not expanded" in str(err.value) and str(tmp_path) in str(err.value)


@pytest.mark.parametrize(("keys", "field"), [
    ({"occupied_thresh": 1.5}, "occupied_thresh"),
    ({"free_thresh": -0.1}, "free_thresh"),
    ({"occupied_thresh": 0.3, "free_thresh": 0.3}, "occupied_thresh"),
    ({"resolution": ".nan"}, "resolution"),
    ({"resolution": 1e9}, "resolution"),
    ({"resolution": 0}, "resolution"),
    ({"origin": "[1e300, 0, 0]"}, "origin"),
    ({"origin": "[0, .inf, 0]"}, "origin"),
    ({"origin": "[0, 0]"}, "origin"),
    ({"negate": 2}, "negate"),
    ({"mode": "fancy"}, "mode"),
    ({"image": "missing.pgm"}, "image"),
    ({"image": "not_an_image.pgm"}, "image"),
])
def test_bad_map_files_name_the_field(tmp_path: Path, keys: dict, field: str) -> None:
    write_pgm(tmp_path / "m.pgm", np.full((3, 3), 254))
    (tmp_path / "not_an_image.pgm").write_text("hello, I am not a picture\n")
    doc = {"image": "m.pgm", **keys}
    with pytest.raises(MapError) as err:
        load_map(write_yaml(tmp_path / "bad.yaml", **doc))
    assert err.value.field == field and field in str(err.value), str(err.value)


def test_map_files_that_are_not_maps(tmp_path: Path) -> None:
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    (tmp_path / "junk.yaml").write_text("image: [unclosed\n")
    (tmp_path / "empty.yaml").write_text("")
    for name in ("list.yaml", "junk.yaml", "empty.yaml", "absent.yaml"):
        with pytest.raises(MapError) as err:
            load_map(tmp_path / name)
        assert err.value.field == "yaml" and err.value.code == "invalid_map"
    # an image header that claims more cells than the cap: refused before it is decoded
    (tmp_path / "huge.pgm").write_bytes(b"P5\n5000 5000\n255\n" + bytes(100))
    with pytest.raises(MapError) as err:
        load_map(write_yaml(tmp_path / "huge.yaml", "huge.pgm"))
    assert err.value.field == "image width" and str(MAX_CELLS) in str(err.value)


def test_grid_transforms_honour_the_yaw_and_check_sizes() -> None:
    grid = grid_of(np.zeros((5, 7)), 0.1, (1.0, 2.0, math.pi / 2))
    # cell (0, 0)'s centre is 0.05 along the map's x (world +y) and 0.05 along its y (-x)
    assert np.allclose(grid.cell_centres(np.eye(5, 7, dtype=bool)[:1] & True)[0],
                       [0.95, 2.05])
    p = np.random.default_rng(1).uniform(-3, 3, (50, 2))
    assert np.allclose(grid.to_world(grid.to_cells(p)), p)
    assert grid.contains([[0.95, 2.05], [1.05, 2.05]]).tolist() == [True, False]
    with pytest.raises(MapError, match="data has 6 cells") as err:
        OccupancyGrid.from_cells(0.1, [0, 0, 0], 2, 2, [0] * 6)
    assert err.value.field == "data"
    with pytest.raises(MapError) as err:
        OccupancyGrid.from_cells(0.1, [0, 0, 0], 5000, 5000, [0])
    assert err.value.field == "width" and "4096 x 4096" in str(err.value)
    with pytest.raises(MapError) as err:
        grid_of(np.full((2, 2), 101))
    assert err.value.field == "data"


# ---------------------------------------------------------------------- clearance
@pytest.mark.parametrize("seed", range(6))
def test_clearance_bounds_against_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    h, w = rng.integers(8, 30, 2)
    cells = np.where(rng.random((h, w)) < 0.08, 100, 0)
    cells[rng.random((h, w)) < 0.05] = -1
    res = float(rng.choice([0.02, 0.05, 0.1]))
    grid = grid_of(cells, res, (float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)),
                                float(rng.uniform(-math.pi, math.pi))))
    cl = Clearance.of(grid, footprint=float(rng.uniform(0.02, 0.2)), inflation=0.01)
    occ = grid.cell_centres(grid.occupied)
    pts = grid.to_world(np.column_stack((rng.uniform(0, w, 400), rng.uniform(0, h, 400))))
    low, true = cl.to_occupied(pts), brute(pts, occ)
    assert np.all(low <= true + 1e-5) and np.all(true - low <= math.sqrt(2) * res + 1e-5)
    low_nf, true_nf = cl.to_not_free(pts), brute(pts, not_free_centres(grid))
    assert np.all(low_nf <= true_nf + 1e-5)
    assert np.all(true_nf - low_nf <= math.sqrt(2) * res + 1e-5)
    # segments: a clear verdict is never wrong, and a path farther than the bound is clear
    slack = (math.sqrt(2) + 0.25) * res
    for _ in range(40):
        a, b = grid.to_world(np.column_stack((rng.uniform(0, w, 2), rng.uniform(0, h, 2))))
        line = Line(tuple(a), tuple(b))
        dense = line.position(np.linspace(0, 1, 2000))
        d = brute(dense, occ).min()
        if cl.segment_clear(line):
            assert d >= cl.radius - 1e-9
        elif d >= cl.radius + slack + 1e-6:
            assert not grid.contains(dense).all()  # then only leaving the map refuses it
    # samples are at most half a cell apart, on lines and on curves
    curve = Bezier5.corner(a, (a + b) / 2 + 0.3, b)
    for seg in (line, curve):
        p, x = sample_segment(seg, cl.step)
        assert np.max(np.hypot(*np.diff(p, axis=0).T)) <= cl.step + 1e-12
        assert x[-1] <= (seg.length + 1e-9)


def small_robot():
    return replace(ROBOT, footprint_radius=0.02)


def corner_map() -> OccupancyGrid:
    # The route (0, 0) -> (1, 0) -> (1, 1) turns left at (1, 0); an obstacle on the inside
    # of the corner, 0.0325 m from both lines (the default r's curve passes 0.013 m from it).
    return mark(room(0.005), 100, 0.966, 0.969, 0.031, 0.034)


def test_r_backs_off_until_the_curve_keeps_clearance() -> None:
    grid, robot = corner_map(), small_robot()
    core = Planner(robot)
    cl = Clearance.of(grid, robot.footprint, 0.0)
    occ = grid.cell_centres(grid.occupied)
    default = Bezier5.corner((0.9, 0.0), (1.0, 0.0), (1.0, 0.1))  # the default r = 0.1
    assert brute(default.position(np.linspace(0, 1, 500)), occ).min() < cl.radius
    assert not cl.segment_clear(default)
    for mode in ("paper", "optimal"):
        traj = core.plan(StartState((0.0, 0.0), 0.0), [[1, 0], [1, 1]], PlanOptions(mode=mode),
                         occupancy=grid)
        corner = traj.info["corners"][0]
        assert corner["type"] == "curve" and corner["r"] < 0.1
        assert corner["clearance_backoffs"] >= 1
        assert math.isclose(corner["r"], 0.1 * 0.7 ** corner["clearance_backoffs"])
        smp = traj.sample_uniform(500.0)
        assert brute(np.column_stack((smp.x, smp.y)), occ).min() >= cl.radius
    # without the map the default r is kept
    assert core.plan(StartState((0.0, 0.0), 0.0), [[1, 0], [1, 1]]).info["corners"][0]["r"] \
        == 0.1


def test_colliding_routes_are_refused_with_the_segment_and_the_point() -> None:
    grid = mark(room(), 100, 0.6, 0.7, -0.3, 0.3)  # a post on the way to (1, 0)
    start = StartState((0.0, 0.0), 0.0)
    with pytest.raises(CollisionError) as err:
        CORE.plan(start, [[1.0, 0.0], [1.0, 1.0]], occupancy=grid)
    exc = err.value
    assert exc.code == "collision" and exc.field == "points"
    assert exc.details["segment"] == 0 and exc.details["waypoint"] == 0
    x, y = exc.details["point"]
    assert f"({x:.3f}, {y:.3f})" in str(exc) and "segment 0" in str(exc)
    assert 0.4 < x < 0.6 and y == 0.0  # where the footprint first reaches the post
    occ = grid.cell_centres(grid.occupied)
    assert brute([[x, y]], occ)[0] <= ROBOT.footprint + grid.resolution * 2
    # the second leg, and a way-point inside the obstacle, and one outside the map
    with pytest.raises(CollisionError) as err:
        CORE.plan(start, [[0.0, 0.9], [1.2, 0.9], [0.65, 0.0]], occupancy=grid)
    assert err.value.details["segment"] == 2 and "points[2]" in str(err.value)
    with pytest.raises(OutsideMapError) as err:
        CORE.plan(start, [[0.3, 0.9], [0.3, 5.0]], occupancy=grid)
    assert err.value.code == "outside_map" and err.value.details["segment"] == 1
    # an inflation that the start itself does not keep
    with pytest.raises(CollisionError, match="the start"):
        CORE.plan(StartState((0.35, 0.0), 0.0), [[0.0, 0.8]], PlanOptions(inflation=0.2),
                  occupancy=grid)


# ---------------------------------------------------------------------- the speed cap
def free_distance_ahead(pts: np.ndarray, grid: OccupancyGrid, rho: float) -> np.ndarray:
    """d(t): the distance along the sampled path from each sample to the first one whose
    footprint (radius rho) reaches a cell that is not free (brute force)."""
    bad = brute(pts, not_free_centres(grid)) < rho
    step = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))))
    out = np.full(len(pts), np.inf)
    nxt = np.inf
    for k in range(len(pts) - 1, -1, -1):
        if bad[k]:
            nxt = step[k]
        out[k] = max(nxt - step[k], 0.0)
    return out


@pytest.mark.parametrize(("mode", "jerk"), [("paper", None), ("optimal", None),
                                             ("paper", 40.0), ("optimal", 40.0)])
def test_the_speed_cap_holds_near_unknown_space(mode: str, jerk: float | None) -> None:
    grid = mark(room(), -1, 0.8, 1.3, 0.55, 0.75)  # unknown cells across the second leg
    grid = mark(grid, -1, -0.5, 0.25, 1.5, 2.0)  # and near the third
    opts = PlanOptions(mode=mode, wheel_jerk_max=jerk, creep_speed=0.05)
    traj = CORE.plan(StartState((0.0, 0.0), 0.0), [[1.0, 0.0], [1.0, 1.2], [0.0, 1.2]],
                     opts, occupancy=grid)
    assert traj.info["mode_used"] == mode and traj.info["map"]["limited_segments"] > 0
    smp = traj.sample_uniform(400.0)
    pts = np.column_stack((smp.x, smp.y))
    a = CORE.line_limits.decel(0.0)
    d = free_distance_ahead(pts, grid, ROBOT.footprint)
    v2 = smp.v ** 2
    assert np.all(v2 <= 0.05 ** 2 + 2.0 * a * d + 1e-9), float(np.max(v2 - 2 * a * d))
    crossing = d == 0.0
    assert crossing.any() and np.max(np.abs(smp.v[crossing])) <= 0.05 + 1e-9
    # within the robot's limits, and slower than without the map
    assert traj.metrics().R_tau_max <= 1.0 + 1e-6 and traj.metrics().R_v_max <= 1.0 + 1e-6
    free = CORE.plan(StartState((0.0, 0.0), 0.0), [[1.0, 0.0], [1.0, 1.2], [0.0, 1.2]], opts)
    assert traj.duration > free.duration + 5.0


def test_no_unknown_space_near_the_path_changes_nothing() -> None:
    grid = mark(room(), -1, 1.9, 2.5, 1.4, 2.0)  # far away
    for mode in ("paper", "optimal"):
        opts = PlanOptions(mode=mode)
        with_map = CORE.plan(StartState((0.0, 0.0), 0.0), [[1, 0], [1, 1]], opts,
                             occupancy=grid)
        without = CORE.plan(StartState((0.0, 0.0), 0.0), [[1, 0], [1, 1]], opts)
        assert with_map.info["map"]["limited_segments"] == 0
        assert [s.profile.t.tolist() for s in with_map.segments] == \
            [s.profile.t.tolist() for s in without.segments]


def test_a_start_in_unknown_space_creeps_out() -> None:
    grid = mark(room(), -1, -0.5, 0.3, -1.0, 0.3)
    traj = CORE.plan(StartState((0.0, 0.0), 0.0), [[1.5, 0.0]], occupancy=grid)
    smp = traj.sample_uniform(200.0)
    assert np.max(np.abs(smp.v[smp.x < 0.3])) <= 0.05 + 1e-9
    assert np.max(smp.v) > 0.2
    # a replan from a moving robot near unknown space
    later = CORE.replan(traj, 0.7 * traj.duration, [[1.5, 1.0]], occupancy=grid)
    assert later.duration > 0.0


# ---------------------------------------------------------------------- goal field, wire
def test_inflation_is_a_goal_field() -> None:
    assert parse_goal_fields({"inflation": 0.1}) == {"inflation": 0.1}
    with pytest.raises(PlannerError, match="inflation must be in"):
        parse_goal_fields({"inflation": -1})
    grid = mark(room(), 100, 0.6, 0.7, 0.3, 0.5)
    route = [[1.0, 0.0]]
    CORE.plan(StartState((0.0, 0.0), 0.0), route, occupancy=grid)
    with pytest.raises(CollisionError, match="inflation 0.2 m"):
        CORE.plan(StartState((0.0, 0.0), 0.0), route, PlanOptions(inflation=0.2),
                  occupancy=grid)


def test_twr_plan_with_a_map(tmp_path: Path, capsys) -> None:
    from twr.services.tools import cli

    px = np.full((40, 60), 254, dtype=np.uint8)  # 3 x 2 m at 0.05 m, origin (-0.5, -1)
    px[0:30, 30] = 0  # a wall at x = 1.0 from the top down to y = -0.5
    write_pgm(tmp_path / "m.pgm", px)
    yaml = str(write_yaml(tmp_path / "m.yaml", "m.pgm", origin=[-0.5, -1.0, 0.0]))
    out = tmp_path / "t.json"
    assert cli.main(["plan", "--waypoints", "[[0, 0], [0.5, -0.75], [1.5, -0.75]]",
                     "--map", yaml, "--out", str(out), "--rate", "50"]) == 0
    text = capsys.readouterr().out
    assert "Map " in text and "60 x 40 cells" in text
    doc = json.loads(out.read_text())
    assert doc["info"]["map"]["inflation"] == 0.0
    assert cli.main(["plan", "--waypoints", "[[0, 0], [1.5, 0]]", "--map", yaml]) == 3
    assert "error: collision: " in capsys.readouterr().err
    assert cli.main(["plan", "--waypoints", "[[0, 0], [0.5, -0.75], [1.5, -0.75]]",
                     "--map", yaml, "--inflation", "0.2"]) == 3
    assert "inflation 0.2 m" in capsys.readouterr().err
    assert cli.main(["plan", "--case", "I", "--map", yaml]) == 2
    assert cli.main(["plan", "--waypoints", "[[0, 0], [1, 0]]", "--map",
                     str(tmp_path / "none.yaml")]) == 2
    assert "invalid_map" in capsys.readouterr().err
