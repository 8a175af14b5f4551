"""Seeded random worlds for navigation: the true map (the simulator's ``--map``), the prior
map a navigator is given (or none), the start and the goal.

Every world is a walled room (walls 0.1 m thick) whose frame puts the robot's start at
(0, 0), facing +x (the simulator starts its robots there), and the goal at the far end:

* ``clutter``: 8 to 14 random boxes (0.2 to 0.6 m a side) between start and goal; the prior
  is the floor plan (the room's walls, the inside free): the furniture is discovered.
* ``corridors``: two to three walls across the room, each with a 0.8 m gap at a random
  height, alternating sides (an S-shaped corridor); the prior is the true map.
* ``door``: a 7 m room, a wall across it 3.7 to 4.2 m from the start (beyond the laser's
  reach from there) with two doors (0.8 m): the one near the straight line from start to
  goal is closed in the world and drawn open in the prior (a door the map says is open),
  the other open in both; the robot finds the closed one with its laser on the way and goes
  round.
* ``explore``: ``clutter`` without a prior (the navigator maps a square about its start).

Worlds are made until the goal can be reached from the start in the true map with a disc of
``clearance`` radius (scipy's distance transform and connected components), so that every
world has an answer.  Pure: no files (:func:`planner.map_file.save_map` writes one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .occupancy import OccupancyGrid

KINDS = ("clutter", "corridors", "door", "explore")
RES = 0.05
WALL = 2  # cells: 0.1 m
DOOR = 0.8  # [m]

__all__ = ["KINDS", "World", "make_world", "reachable"]


@dataclass(frozen=True, eq=False)
class World:
    """One world: ``truth`` for the simulator, ``prior`` for the navigator (None: none)."""

    name: str
    kind: str
    seed: int
    truth: OccupancyGrid
    prior: OccupancyGrid | None
    start: tuple[float, float]
    goal: tuple[float, float]


def _room(width: float, height: float) -> tuple[np.ndarray, tuple[float, float, float]]:
    """An empty walled room, the start (0, 0) 0.5 m from its left wall, mid-height."""
    w, h = round(width / RES), round(height / RES)
    d = np.zeros((h, w), np.int8)
    d[:WALL, :] = d[-WALL:, :] = d[:, :WALL] = d[:, -WALL:] = 100
    return d, (-0.5, -height / 2.0, 0.0)


def _cells(origin: tuple[float, float, float], x: float, y: float) -> tuple[int, int]:
    """(row, column) of the point (x, y)."""
    return int(math.floor((y - origin[1]) / RES)), int(math.floor((x - origin[0]) / RES))


def reachable(grid: OccupancyGrid, start: tuple[float, float], goal: tuple[float, float],
              clearance: float) -> bool:
    """Whether a disc of radius ``clearance`` can go from start to goal among the free
    cells (unknown cells count as free)."""
    dist = ndimage.distance_transform_edt(~grid.occupied) * grid.resolution
    labels, _ = ndimage.label(dist >= clearance, structure=np.ones((3, 3)))
    a = _cells(grid.origin, *start)
    b = _cells(grid.origin, *goal)
    return bool(labels[a] and labels[a] == labels[b])


def _clear(d: np.ndarray, origin: tuple[float, float, float], x: float, y: float,
           radius: float) -> None:
    j, i = _cells(origin, x, y)
    r = int(math.ceil(radius / RES))
    h, w = d.shape
    d[max(WALL, j - r):min(h - WALL, j + r + 1), max(WALL, i - r):min(w - WALL, i + r + 1)] = 0


def _clutter(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, tuple, tuple]:
    d, origin = _room(6.0, 4.0)
    prior = d.copy()
    goal = (5.0, float(rng.uniform(-1.2, 1.2)))
    for _ in range(int(rng.integers(8, 15))):
        sx, sy = rng.uniform(0.2, 0.6, 2)
        x, y = rng.uniform(0.7, 4.5), rng.uniform(-1.8, 1.8)
        j0, i0 = _cells(origin, x, y)
        d[j0:j0 + max(1, round(sy / RES)), i0:i0 + max(1, round(sx / RES))] = 100
    d[:WALL, :] = d[-WALL:, :] = d[:, :WALL] = d[:, -WALL:] = 100
    for p in ((0.0, 0.0), goal):
        _clear(d, origin, *p, 0.45)
    return d, prior, origin, goal


def _corridors(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, tuple, tuple]:
    d, origin = _room(6.0, 4.0)
    n = int(rng.integers(2, 4))
    xs = np.linspace(1.0, 4.4, n) + rng.uniform(-0.2, 0.2, n)
    top = bool(rng.integers(2))
    for x in xs:
        _, i = _cells(origin, x, 0.0)
        d[:, i:i + WALL] = 100
        gap = rng.uniform(0.9, 1.6) * (1 if top else -1)  # the gap's centre, near a side
        j0, _ = _cells(origin, 0.0, gap - DOOR / 2)
        d[j0:j0 + round(DOOR / RES), i:i + WALL] = 0
        top = not top
    goal = (5.0, float(rng.uniform(-1.0, 1.0)))
    return d, d.copy(), origin, goal


def _door(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, tuple, tuple]:
    # 7 m long, the wall beyond the laser's 3.5 m from the start: the closed door is seen
    # on the way, not from the start
    d, origin = _room(7.0, 4.0)
    x = float(rng.uniform(3.7, 4.2))
    _, i = _cells(origin, x, 0.0)
    d[:, i:i + WALL] = 100
    goal = (6.0, float(rng.uniform(-0.4, 0.4)))
    near = float(rng.uniform(-0.3, 0.3))  # the door on the way
    far = float(rng.choice([-1, 1]) * rng.uniform(1.2, 1.5))
    prior = d.copy()
    for y, in_world in ((near, False), (far, True)):
        j0, _ = _cells(origin, 0.0, y - DOOR / 2)
        prior[j0:j0 + round(DOOR / RES), i:i + WALL] = 0
        if in_world:
            d[j0:j0 + round(DOOR / RES), i:i + WALL] = 0
    return d, prior, origin, goal


def make_world(kind: str, seed: int, clearance: float = 0.2) -> World:
    """The world of ``kind`` (:data:`KINDS`) and ``seed``: the same pair, the same world."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    make = {"clutter": _clutter, "explore": _clutter, "corridors": _corridors,
            "door": _door}[kind]
    rng = np.random.default_rng([seed, KINDS.index(kind)])
    for _ in range(100):
        d, prior, origin, goal = make(rng)
        truth = OccupancyGrid(RES, origin, d)
        if reachable(truth, (0.0, 0.0), goal, clearance):
            break
    else:  # pragma: no cover - the generators leave room
        raise RuntimeError(f"no reachable {kind} world for seed {seed}")
    prior_grid = None if kind == "explore" else OccupancyGrid(RES, origin, prior)
    return World(f"{kind}-{seed}", kind, seed, truth, prior_grid, (0.0, 0.0), goal)
