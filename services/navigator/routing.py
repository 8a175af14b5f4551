"""Routes on the navigator's grid: a cost grid, the cheapest 8-connected cell path, and its
reduction to way-points that keep clearance.

Cost grid.  With ``d`` the distance from a cell centre to the nearest occupied centre
(``scipy.ndimage.distance_transform_edt``), a cell is

* impassable where ``d < inflation`` (the robot's footprint radius plus a margin: the
  navigator's route keeps that far from what it knows to be occupied);
* otherwise it costs, per metre travelled through it,
  ``1 + clearance_weight * max(0, 1 - (d - inflation) / clearance)``, so routes keep away
  from walls where there is room (the planner's corners cut inside the way-points, and the
  map is only as good as the last scans), ``+ unknown_cost`` for a cell not yet known: the
  route is optimistic, it may go through unexplored space, at a price that prefers the known.

The robot's own cell and the goal's may lie inside the inflation (a robot that drifted next
to a wall, a goal by a wall): the impassable cells within ``inflation`` of them cost
``escape_cost`` instead, so that a route can leave them.

Search: :class:`skimage.graph.MCP_Geometric` (Dijkstra on the cell graph, edge cost the mean
of the two cells' costs times the step length, 1 or sqrt 2 cells).  networkx's A* (an
explicit ``grid_2d_graph`` with the same weights and the Euclidean lower bound as heuristic)
finds routes of the same cost but is far slower on these grids: building the graph is a
Python object per cell and per edge (and the map changes with every scan, so the graph
would have to be rebuilt or patched each time), and A*'s queue is a Python heap; its
heuristic does not make up for that.  Measured on a 200 x 200 grid of random boxes, 30 %
unknown, corner to corner (bench/routing_bench.py, 2 cores shared with other work):
MCP_Geometric 10 ms a route, networkx A* 390 ms (graph and search), 39 times as long, the
same costs.  Hence MCP_Geometric; networkx stays as the bench's (and the tests')
reference.

Way-points.  The cell path (a point per cell) staircases about the straight line it stands
for: it is first pulled straight (from each point, the farthest one whose line is clear and
costs no more than the cells it replaces: the clearance term keeps its say), then reduced by
Douglas-Peucker (:func:`planner.waypoints.simplify`); each shortcut that makes is checked
against the impassable cells (samples a quarter cell apart); one that crosses them gets back
the point farthest from it, recursively, until every line is clear (a line between two
neighbouring points of the path always is).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt
from skimage.graph import MCP_Geometric

from twr.planner.waypoints import simplify

__all__ = ["CostGrid", "RouteCosts", "cost_grid", "path_cost", "route_cells",
           "route_cells_networkx", "segment_clear", "waypoints_of"]


@dataclass(frozen=True)
class RouteCosts:
    """The cost terms (module docstring); lengths in metres."""

    inflation: float = 0.2
    clearance: float = 0.4
    clearance_weight: float = 3.0
    unknown_cost: float = 1.0
    escape_cost: float = 50.0
    simplify_tolerance: float = 0.05


@dataclass(frozen=True, eq=False)
class CostGrid:
    """Per-cell cost per metre (inf: impassable), the distance field [m] and the grid's
    geometry (resolution, origin of cell (0, 0)'s corner; yaw 0 is assumed by callers that
    pass world points: the navigator's grids are axis-aligned)."""

    cost: np.ndarray
    distance: np.ndarray
    blocked: np.ndarray
    resolution: float
    origin: tuple[float, float]
    params: RouteCosts

    def cell(self, x: float, y: float) -> tuple[int, int] | None:
        """(row, column) of the cell holding (x, y), None off the grid."""
        i = int(math.floor((x - self.origin[0]) / self.resolution))
        j = int(math.floor((y - self.origin[1]) / self.resolution))
        h, w = self.cost.shape
        return (j, i) if 0 <= i < w and 0 <= j < h else None

    def centre(self, cells: np.ndarray) -> np.ndarray:
        """World centres of (N, 2) (row, column) cells."""
        c = np.asarray(cells, dtype=float).reshape(-1, 2)
        return np.stack((self.origin[0] + (c[:, 1] + 0.5) * self.resolution,
                         self.origin[1] + (c[:, 0] + 0.5) * self.resolution), axis=1)

    def with_escape(self, *points: tuple[float, float]) -> CostGrid:
        """The same grid where the impassable cells within ``inflation`` of each point cost
        ``escape_cost`` (module docstring)."""
        cost = self.cost
        rows, cols = np.indices(cost.shape)
        changed = False
        for x, y in points:
            cx = self.origin[0] + (cols + 0.5) * self.resolution
            cy = self.origin[1] + (rows + 0.5) * self.resolution
            near = np.hypot(cx - x, cy - y) <= self.params.inflation + self.resolution
            near &= self.blocked & (self.distance > 0.0)
            if near.any():
                if not changed:
                    cost = cost.copy()
                    changed = True
                cost[near] = self.params.escape_cost
        if not changed:
            return self
        return CostGrid(cost, self.distance, self.blocked, self.resolution, self.origin,
                        self.params)


def cost_grid(occupied: np.ndarray, unknown: np.ndarray, resolution: float,
              origin: tuple[float, float], params: RouteCosts) -> CostGrid:
    """The cost grid of a map's occupied and unknown cells (module docstring)."""
    if occupied.any():
        distance = distance_transform_edt(~occupied) * resolution
    else:
        distance = np.full(occupied.shape, np.inf)
    blocked = distance < params.inflation
    near = np.clip(1.0 - (distance - params.inflation) / params.clearance, 0.0, 1.0)
    cost = 1.0 + params.clearance_weight * near + params.unknown_cost * unknown
    cost[blocked] = np.inf
    return CostGrid(cost, distance, blocked, float(resolution),
                    (float(origin[0]), float(origin[1])), params)


def route_cells(grid: CostGrid, start: tuple[int, int], goal: tuple[int, int]
                ) -> tuple[np.ndarray, float] | None:
    """The cheapest cell path start -> goal ((N, 2) rows and columns) and its cost [m of
    unit cost], or None when the goal cannot be reached."""
    mcp = MCP_Geometric(grid.cost, fully_connected=True)
    cumulative, _ = mcp.find_costs([start], [goal])
    total = float(cumulative[goal])
    if not math.isfinite(total):
        return None
    return np.asarray(mcp.traceback(goal), dtype=np.int64), total * grid.resolution


def route_cells_networkx(grid: CostGrid, start: tuple[int, int], goal: tuple[int, int]
                         ) -> tuple[np.ndarray, float] | None:
    """The same search with networkx's A* on an explicit graph (the reference of the bench
    and the tests; far slower, module docstring)."""
    import networkx as nx

    h, w = grid.cost.shape
    cost = grid.cost
    graph = nx.Graph()
    ok = np.isfinite(cost)
    for dj, di, step in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2)), (1, -1, math.sqrt(2))):
        j0, j1 = 0, h - dj
        i0, i1 = max(0, -di), w - max(0, di)
        a = ok[j0:j1, i0:i1] & ok[j0 + dj:j1 + dj, i0 + di:i1 + di]
        js, is_ = np.nonzero(a)
        js, is_ = js + j0, is_ + i0
        weights = 0.5 * (cost[js, is_] + cost[js + dj, is_ + di]) * step
        a_nodes = list(zip(js.tolist(), is_.tolist(), strict=True))
        b_nodes = list(zip((js + dj).tolist(), (is_ + di).tolist(), strict=True))
        graph.add_weighted_edges_from(zip(a_nodes, b_nodes, weights.tolist(), strict=True))
    if start not in graph or goal not in graph:
        return None

    def heuristic(a: tuple[int, int], b: tuple[int, int]) -> float:
        return math.hypot(a[0] - b[0], a[1] - b[1])  # every cell costs >= 1 per cell

    try:
        path = nx.astar_path(graph, start, goal, heuristic=heuristic, weight="weight")
    except nx.NetworkXNoPath:
        return None
    total = nx.path_weight(graph, path, weight="weight")
    return np.asarray(path, dtype=np.int64), float(total) * grid.resolution


def _samples(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    n = max(2, int(math.ceil(float(np.hypot(*(b - a))) / step)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return a[None, :] * (1.0 - t) + b[None, :] * t


def _cells_of(grid: CostGrid, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    i = np.floor((pts[:, 0] - grid.origin[0]) / grid.resolution).astype(np.int64)
    j = np.floor((pts[:, 1] - grid.origin[1]) / grid.resolution).astype(np.int64)
    h, w = grid.cost.shape
    inside = (i >= 0) & (i < w) & (j >= 0) & (j < h)
    return j, i, inside


def segment_clear(grid: CostGrid, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the line a -> b crosses no impassable cell and stays on the grid."""
    pts = _samples(np.asarray(a, float), np.asarray(b, float), 0.25 * grid.resolution)
    j, i, inside = _cells_of(grid, pts)
    if not inside.all():
        return False
    return bool(np.isfinite(grid.cost[j, i]).all())


def path_cost(grid: CostGrid, polyline: np.ndarray, skip: float = 0.0) -> float:
    """The cost of travelling ``polyline`` (inf when it crosses an impassable cell or leaves
    the grid), its first ``skip`` metres free of charge and of checks (the robot's own
    surroundings: it is already there)."""
    pts = np.asarray(polyline, dtype=float)
    total = 0.0
    walked = 0.0
    step = 0.25 * grid.resolution
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        s = _samples(a, b, step)
        seg = np.hypot(*(s[1] - s[0])) if len(s) > 1 else 0.0
        along = walked + seg * np.arange(len(s))
        keep = along[:-1] >= skip
        walked += float(np.hypot(*(b - a)))
        if not keep.any():
            continue
        j, i, inside = _cells_of(grid, s[:-1][keep])
        if not inside.all():
            return math.inf
        c = grid.cost[j, i]
        if not np.isfinite(c).all():
            return math.inf
        total += float(c.sum()) * seg
    return total


def waypoints_of(grid: CostGrid, cells: np.ndarray, start: tuple[float, float],
                 goal: tuple[float, float]) -> np.ndarray:
    """The way-points of a cell path from ``start`` to ``goal`` (world points; the first is
    ``start``, the last ``goal``): shortcut, simplified, every line clear (module
    docstring)."""
    dense = grid.centre(cells)
    dense[0] = start
    dense[-1] = goal
    if len(dense) <= 2:
        return dense
    pulled = dense[_shortcuts(grid, dense)]
    if len(pulled) <= 2:
        return pulled
    simple = simplify(pulled, grid.params.simplify_tolerance)
    # Douglas-Peucker keeps input vertices: find their indices along the pulled path.
    index = []
    k = 0
    for p in simple:
        while k < len(pulled) and not (pulled[k] == p).all():
            k += 1
        index.append(min(k, len(pulled) - 1))
    keep = [index[0]]
    for a, b in zip(index[:-1], index[1:], strict=True):
        keep.extend(_clear_run(grid, pulled, a, b))
    return pulled[keep]


def _shortcuts(grid: CostGrid, dense: np.ndarray) -> list[int]:
    """Indices of ``dense`` joined by straight lines: from each kept point the farthest
    point whose line is clear and costs no more than the cell path it replaces (an
    8-connected path staircases about the straight line; the cost keeps the clearance term
    from being shortcut away)."""
    step = np.hypot(*np.diff(dense, axis=0).T)
    j, i, _ = _cells_of(grid, dense)
    c = grid.cost[j, i]
    c = np.where(np.isfinite(c), c, grid.params.escape_cost)
    cum = np.concatenate(([0.0], np.cumsum(0.5 * (c[:-1] + c[1:]) * step)))
    keep = [0]
    a = 0
    n = len(dense)
    while a < n - 1:
        best = a + 1
        misses = 0
        for b in range(a + 2, n):
            ok = segment_clear(grid, dense[a], dense[b]) and \
                path_cost(grid, dense[[a, b]]) <= (cum[b] - cum[a]) * (1.0 + 1e-9)
            if ok:
                best, misses = b, 0
            else:
                misses += 1
                if misses > 8:
                    break
        keep.append(best)
        a = best
    return keep


def _clear_run(grid: CostGrid, dense: np.ndarray, a: int, b: int) -> list[int]:
    """Indices after ``a`` up to ``b`` whose lines a -> ... -> b are clear."""
    if b - a <= 1 or segment_clear(grid, dense[a], dense[b]):
        return [b]
    chord = dense[b] - dense[a]
    norm = float(np.hypot(*chord)) or 1.0
    mid = dense[a + 1:b]
    dev = np.abs(chord[0] * (mid[:, 1] - dense[a][1]) - chord[1] * (mid[:, 0] - dense[a][0]))
    k = a + 1 + int(np.argmax(dev / norm))
    return _clear_run(grid, dense, a, k) + _clear_run(grid, dense, k, b)
