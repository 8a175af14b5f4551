"""The navigator's pure parts: the map from scans (against an independent geometric
computation of what the beams see), routes on it (clearance, against networkx's A* and
straight lines) and the core's decisions (a route, a reroute when a scan shows the way
closed, the errors of bad goals, the end)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twr.planner.occupancy import OccupancyGrid
from twr.services.navigator.core import (
    CoreSettings,
    Event,
    NavigatorCore,
    SendWaypoints,
    Stop,
)
from twr.services.navigator.mapping import Mapping
from twr.services.navigator.routing import (
    RouteCosts,
    cost_grid,
    route_cells,
    route_cells_networkx,
    segment_clear,
    waypoints_of,
)
from twr.services.wire.destinations import (
    DestinationError,
    decode_destination,
)
from twr.services.wire.scans import Scan, ScanGeometry

RES = 0.05
GEOMETRY = ScanGeometry(0.0, 2 * math.pi - math.radians(1), math.radians(1), 0.0, 0.2, 0.12,
                        3.5)
ANGLES = GEOMETRY.angles(360)


def cast(truth: OccupancyGrid, pose: tuple[float, float, float]) -> np.ndarray:
    """Ranges of 360 beams from ``pose`` on ``truth`` by marching 2 mm steps (an independent
    ray caster: the first point inside an occupied cell), +inf beyond 3.5 m."""
    x, y, yaw = pose
    steps = np.arange(0.12, 3.5, 0.002)
    out = np.full(len(ANGLES), np.inf)
    for k, a in enumerate(ANGLES + yaw):
        pts = np.stack((x + steps * math.cos(a), y + steps * math.sin(a)), axis=1)
        uv = np.floor(truth.to_cells(pts)).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < truth.width) & (uv[:, 1] >= 0) & \
            (uv[:, 1] < truth.height)
        hit = np.zeros(len(pts), bool)
        hit[ok] = truth.occupied[uv[ok, 1], uv[ok, 0]]
        if hit.any():
            out[k] = steps[int(np.argmax(hit))]
    return out


def scan_at(pose: tuple[float, float, float], ranges: np.ndarray, t: float = 0.0) -> Scan:
    return Scan(t, pose, GEOMETRY, np.asarray(ranges, dtype=np.float32))


# ---------------------------------------------------------------------- mapping
def test_a_scan_of_a_wall_marks_the_cells_the_geometry_says() -> None:
    """A wall x = 1.0 for |y| <= 1 seen from (0, 0): the occupied cells are exactly those
    holding the beams' intersections with the wall (computed here from the line equation),
    the cells along a beam before it free, behind it unknown."""
    m = Mapping.around((0.0, 0.0), 4.0, RES)
    ranges = np.full(360, np.inf)
    expected = set()
    for k, a in enumerate(ANGLES):
        if math.cos(a) > 1e-9:
            r = 1.0 / math.cos(a)
            yh = r * math.sin(a)
            if abs(yh) <= 1.0 and r <= 3.5:
                ranges[k] = r
                # just inside the wall's face: column of x = 1.0+, row of y_hit
                expected.add((int(math.floor((yh + 2.0) / RES)), int(math.floor(3.0 / RES))))
    changed = m.integrate(scan_at((0.0, 0.0, 0.0), ranges))
    assert changed and m.version == 1
    occupied = {(int(j), int(i)) for j, i in np.argwhere(m.occupied)}
    assert occupied == expected
    tri = m.trinary
    assert (tri[40, 40:60] == 0).all()  # beam 0: from the robot's cell to the wall's face
    assert tri[40, 70] == -1  # behind the wall
    assert tri[40, 10] == 0  # behind the robot: a beam with no return frees its length
    assert m.seen[40, 45] and not m.seen[40, 70]


def test_a_wrong_prior_is_overridden_by_a_few_scans() -> None:
    data = np.zeros((40, 40), np.int8)  # all free: a door drawn open
    prior = OccupancyGrid(RES, (-1.0, -1.0, 0.0), data)
    truth_data = data.copy()
    truth_data[:, 30] = 100  # a wall at x = 0.5 .. 0.55
    truth = OccupancyGrid(RES, (-1.0, -1.0, 0.0), truth_data)
    m = Mapping.from_prior(prior)
    assert not m.occupied.any()
    ranges = cast(truth, (0.0, 0.0, 0.0))
    m.integrate(scan_at((0.0, 0.0, 0.0), ranges))
    assert not m.occupied[20, 30]  # one scan: not yet
    m.integrate(scan_at((0.0, 0.0, 0.0), ranges))
    assert m.occupied[20, 30] and m.trinary[20, 25] == 0


# ---------------------------------------------------------------------- routing
def _room() -> tuple[np.ndarray, np.ndarray]:
    occ = np.zeros((60, 60), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    occ[10:60, 30] = True  # a wall from the top, a gap below y = 0.5
    return occ, np.zeros_like(occ)


def test_the_route_keeps_clearance_from_every_occupied_cell() -> None:
    occ, unk = _room()
    params = RouteCosts(inflation=0.2)
    grid = cost_grid(occ, unk, RES, (0.0, 0.0), params)
    start, goal = (0.5, 2.5), (2.5, 2.5)
    found = route_cells(grid, grid.cell(*start), grid.cell(*goal))
    assert found is not None
    pts = waypoints_of(grid, found[0], start, goal)
    assert np.allclose(pts[0], start) and np.allclose(pts[-1], goal)
    centres = grid.centre(np.argwhere(occ))
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        assert segment_clear(grid, a, b)
        s = np.linspace(0, 1, 200)[:, None]
        samples = a * (1 - s) + b * s
        d = np.min(np.hypot(samples[:, None, 0] - centres[None, :, 0],
                            samples[:, None, 1] - centres[None, :, 1]), axis=1)
        # brute force over every occupied centre; a cell's own extent is the slack
        assert d.min() >= 0.2 - RES * math.sqrt(0.5) - 1e-9, d.min()
    assert min(p[1] for p in pts) < 0.5  # through the gap below the wall


def test_route_cost_matches_networkx_astar_and_straight_lines() -> None:
    rng = np.random.default_rng(3)
    occ = rng.random((40, 40)) < 0.15
    occ[:4, :4] = occ[-4:, -4:] = False
    unk = rng.random((40, 40)) < 0.2
    grid = cost_grid(occ, unk, RES, (0.0, 0.0), RouteCosts(inflation=0.04))
    a = route_cells(grid, (1, 1), (38, 38))
    b = route_cells_networkx(grid, (1, 1), (38, 38))
    assert a is not None and b is not None
    assert a[1] == pytest.approx(b[1], rel=1e-9)
    free = np.zeros((40, 40), bool)
    flat = cost_grid(free, free, RES, (0.0, 0.0), RouteCosts(clearance_weight=0.0))
    found = route_cells(flat, (5, 5), (30, 20))
    # 25 rows and 15 columns apart: 15 diagonal steps and 10 straight ones (the octile
    # distance, the shortest 8-connected path on a uniform grid)
    assert found[1] == pytest.approx((15 * math.sqrt(2) + 10) * RES, rel=1e-12)
    pts = waypoints_of(flat, found[0], (0.275, 0.275), (1.025, 1.525))
    assert len(pts) == 2  # in free space a route is one line


def test_a_shortcut_that_collides_keeps_more_points() -> None:
    occ = np.zeros((60, 60), bool)
    occ[20:60, 20] = True
    occ[0:40, 40] = True  # an S through two walls
    grid = cost_grid(occ, np.zeros_like(occ), RES, (0.0, 0.0),
                     RouteCosts(inflation=0.15, simplify_tolerance=0.6))
    found = route_cells(grid, (55, 5), (5, 55))
    pts = waypoints_of(grid, found[0], grid.centre([(55, 5)])[0], grid.centre([(5, 55)])[0])
    assert len(pts) >= 4  # a tolerance of 0.6 m alone would cut both walls
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        assert segment_clear(grid, a, b)


# ---------------------------------------------------------------------- the core
def _two_doors() -> tuple[OccupancyGrid, OccupancyGrid]:
    """A 6 x 4 m room, a wall at x = 3 with a door near (y 1.8 .. 2.6) and one far (y 0.2 ..
    1.0) ... the prior shows both open, the truth has the near one closed."""
    d = np.zeros((80, 120), np.int8)
    d[:2, :] = d[-2:, :] = d[:, :2] = d[:, -2:] = 100
    d[:, 60:62] = 100
    d[36:52, 60:62] = 0  # the near door: y 1.8 .. 2.6
    d[4:20, 60:62] = 0  # the far door: y 0.2 .. 1.0
    prior = OccupancyGrid(RES, (0.0, 0.0, 0.0), d)
    t = d.copy()
    t[36:52, 60:62] = 100
    return prior, OccupancyGrid(RES, (0.0, 0.0, 0.0), t)


def _kinds(actions: list) -> list[str]:
    return [type(a).__name__ if not isinstance(a, Event) else a.type for a in actions]


def _state(x: float, y: float, t: float, v: float = 0.0, status: str = "idle") -> dict:
    return {"pose": [x, y, 0.0], "v": v, "t": t, "status": status}


def test_a_scan_that_shows_the_door_closed_reroutes_through_the_other() -> None:
    prior, truth = _two_doors()
    core = NavigatorCore("r1", CoreSettings(inflation=0.2))
    core.on_prior(prior)
    core.on_state(_state(1.0, 2.2, 0.0))
    dest = decode_destination(b'{"x": 5.0, "y": 2.2}')[0]
    out = core.on_goal(dest)
    send = [a for a in out if isinstance(a, SendWaypoints)]
    assert len(send) == 1 and "route_planned" in _kinds(out)
    first = np.array([[1.0, 2.2], *send[0].points])
    assert np.allclose(first[-1], (5.0, 2.2))
    assert all(abs(y - 2.2) < 0.5 for _, y in first)  # straight through the near door
    # The robot scans from where it is: the closed door appears; a new route goes round.
    actions = []
    for k in range(4):
        t = 0.6 + 0.2 * k
        actions += core.on_state(_state(1.2, 2.2, t, v=0.2, status="tracking"))
        actions += core.on_scan(scan_at((1.2, 2.2, 0.0), cast(truth, (1.2, 2.2, 0.0)), t))
    new = [a for a in actions if isinstance(a, SendWaypoints)]
    planned = [a for a in actions if isinstance(a, Event) and a.type == "route_planned"]
    assert new and planned[0].body["reason"] == "blocked"
    assert planned[0].body["routing_ms"] > 0.0
    route = np.array([[1.2, 2.2], *new[-1].points])
    costs = core.costs()
    for a, b in zip(route[:-1], route[1:], strict=True):
        assert segment_clear(costs, a, b)
    assert min(y for _, y in route) < 1.0  # through the far door
    # Arrived: at the goal and at rest.
    out = core.on_state(_state(5.0, 2.21, 30.0, status="holding"))
    assert _kinds(out) == ["navigation_reached"]
    assert core.nav is None


@pytest.mark.parametrize(("goal", "code", "field"), [
    (b'{"x": 3.01, "y": 3.0}', "goal_in_obstacle", "goal"),  # in the wall
    (b'{"x": 9.0, "y": 2.0}', "outside_map", "x"),
    (b'{"x": 2.0, "y": -1.0}', "outside_map", "y"),
])
def test_bad_goals_fail_with_the_field_and_stop(goal: bytes, code: str, field: str) -> None:
    prior, _ = _two_doors()
    core = NavigatorCore("r1", CoreSettings(inflation=0.2))
    core.on_prior(prior)
    core.on_state(_state(1.0, 2.2, 0.0))
    out = core.on_goal(decode_destination(goal)[0])
    assert _kinds(out) == ["navigation_started", "navigation_failed", "Stop"]
    err = out[1].body["error"]
    assert err["code"] == code and err["field"] == field and field in err["message"]
    assert isinstance(out[2], Stop)


def test_no_route_to_an_enclosed_goal() -> None:
    prior, _ = _two_doors()
    d = prior.data.copy()
    # a closed box x 4.8 .. 5.7, y 3.0 .. 3.9 (walls 0.1 m thick), the goal inside
    d[60:78, 96:98] = d[60:78, 112:114] = d[60:62, 96:114] = d[76:78, 96:114] = 100
    core = NavigatorCore("r1", CoreSettings(inflation=0.2))
    core.on_prior(OccupancyGrid(RES, (0.0, 0.0, 0.0), d))
    core.on_state(_state(1.0, 2.2, 0.0))
    out = core.on_goal(decode_destination(b'{"x": 5.25, "y": 3.45}')[0])
    assert out[1].body["error"]["code"] == "no_route"


def test_destination_messages_name_the_field() -> None:
    for raw, field in ((b'{"y": 1}', "x"), (b'{"x": "a", "y": 1}', "x"),
                       (b'{"x": 1, "y": 1, "theta": null, "speed": 2}', "speed"),
                       (b'{"x": 1, "y": 1e400}', "y"), (b'{"x": 1, "y": 1, "tolerance": 0}',
                                                        "tolerance"), (b"[1, 2]", "payload")):
        with pytest.raises(DestinationError) as info:
            decode_destination(raw)
        assert info.value.field == field, raw
    assert decode_destination(b"")[0] is None  # cancel
    d = decode_destination(b'{"x": 1, "y": 2, "theta": 1.5}')[0]
    assert (d.x, d.y, d.theta) == (1.0, 2.0, 1.5)


def test_a_door_seen_open_gives_a_shorter_route() -> None:
    """The prior has the near door closed; the world has it open: once the scans show it,
    the periodic search finds a cheaper route (here 20 %: a gain of 10 % is asked for) and
    sends it ("shorter")."""
    closed, open_ = _two_doors()[1], _two_doors()[0]
    core = NavigatorCore("r1", CoreSettings(inflation=0.2, improve_gain=0.1))
    core.on_prior(closed)
    core.on_state(_state(1.0, 2.2, 0.0))
    out = core.on_goal(decode_destination(b'{"x": 5.0, "y": 2.2}')[0])
    first = next(a for a in out if isinstance(a, SendWaypoints))
    assert min(y for _, y in first.points) < 1.0  # round through the far door
    actions = []
    for k in range(30):  # 6 s: the periodic search runs (every 2 s) after the door is seen
        t = 0.2 * (k + 1)
        actions += core.on_state(_state(1.0, 2.2 - 0.01 * k, t, v=0.2, status="tracking"))
        actions += core.on_scan(scan_at((1.0, 2.2 - 0.01 * k, 0.0),
                                        cast(open_, (1.0, 2.2 - 0.01 * k, 0.0)), t))
    planned = [a.body for a in actions if isinstance(a, Event) and a.type == "route_planned"]
    assert [p["reason"] for p in planned] == ["shorter"], planned
    assert all(abs(y - 2.2) < 0.5 for _, y in planned[0]["points"])


def test_refused_routes_are_routed_again_then_the_navigation_fails() -> None:
    prior, _ = _two_doors()
    core = NavigatorCore("r1", CoreSettings(inflation=0.2))
    core.on_prior(prior)
    core.on_state(_state(1.0, 2.2, 0.0))
    sent = next(a for a in core.on_goal(decode_destination(b'{"x": 5.0, "y": 2.2}')[0])
                if isinstance(a, SendWaypoints))
    refusal = {"error": {"code": "infeasible", "message": "points: no", "field": "points"}}
    assert core.on_plan_reply("someone-else-1", False, refusal) == []  # not ours
    for k in range(3):
        again = core.on_plan_reply(sent.id, False, refusal)
        sent = next(a for a in again if isinstance(a, SendWaypoints))
        reasons = [a.body["reason"] for a in again if isinstance(a, Event)]
        assert reasons == ["rejected"], (k, again)
    out = core.on_plan_reply(sent.id, False, refusal)
    assert _kinds(out) == ["navigation_failed", "Stop"]
    assert out[0].body["error"]["code"] == "plan_rejected" and "infeasible" in \
        out[0].body["error"]["message"]
    assert core.on_goal(None)[-1] == Stop("cancelled")


def test_a_rotated_prior_is_refused_naming_the_origin() -> None:
    core = NavigatorCore("r1")
    out = core.on_prior(OccupancyGrid(RES, (0.0, 0.0, 0.3), np.zeros((10, 10), np.int8)))
    assert _kinds(out) == ["error"]
    assert out[0].body["error"]["code"] == "invalid_map"
    assert out[0].body["error"]["field"] == "origin" and core.mapping is None
