"""A map's occupied cells as static collision geometry in a PyBullet world.

The simulator's world is the ground truth: it is built from a map file
(``twr-simulator --map FILE.yaml``, read by :func:`twr.planner.map_file.load_map`) and never
from ``twr/<robot>/map``.  That key carries what the *planner* believes (``twr map``, or a
navigator's map of what it has discovered so far); a world that followed it would lose every
obstacle the navigator has not seen yet, and a navigator could never be surprised by one.

Geometry: the occupied cells (``OccupancyGrid.occupied``: map_server's thresholds) are merged
into axis-aligned boxes of cells (:func:`merge_boxes`: runs along each row, then runs of equal
column span in consecutive rows stacked into one box), each box a prism from the floor to
``ObstacleParams.height``.  All boxes of a map are one static triangle mesh (12 triangles a
box) and one body per robot: a ray test or a contact query then touches one BVH instead of
thousands of bodies, and PyBullet builds it in one call.  The body sits at the map's origin
(its yaw honoured) shifted by the robot's spawn point, so that the map is in the frame of the
robot's ``state`` (the robot starts at (0, 0) facing +x of that frame).

Unknown cells are free space here: the world has no "unknown"; a map file that marks space
unknown (grey) says nothing is there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from twr.planner.errors import MapError
from twr.planner.occupancy import OccupancyGrid

# The collision filter group of obstacle bodies: static (Bullet's StaticFilter, 2, so that
# they still collide with everything dynamic and not with the floor) plus a bit of their own,
# which the laser's rays are masked to (simulator/laser.py): rays see obstacles only, never
# the robot's own body or the floor.
STATIC_GROUP = 2
OBSTACLE_GROUP = 4
ALL_GROUPS = -1

BOXES_PER_BODY = 4096  # 32 768 vertices, 122 880 indices: within PyBullet's mesh caps

# Corners of a unit box, bottom face then top face, and the triangles of its four sides and
# its top (the floor hides the bottom).
_CORNERS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                     [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float)
_TRIANGLES = np.array([[4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                       [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]],
                      dtype=np.int64)


@dataclass(frozen=True)
class ObstacleParams:
    """How a map becomes obstacles."""

    height: float = 0.5  # [m] above the floor: above any chassis and the laser's plane
    friction: float = 0.5  # lateral friction of the obstacles' surfaces

    def check(self) -> None:
        if not (math.isfinite(self.height) and self.height > 0.0):
            raise MapError(f"obstacle height must be > 0 m, got {self.height!r}",
                           field="obstacle_height")
        if not (math.isfinite(self.friction) and self.friction >= 0.0):
            raise MapError(f"obstacle friction must be >= 0, got {self.friction!r}",
                           field="obstacle_friction")


def merge_boxes(occupied: np.ndarray) -> np.ndarray:
    """Cover the true cells of ``occupied`` (rows x columns) by disjoint boxes of cells.

    Returns a (K, 4) int array of ``(i0, j0, i1, j1)``: columns ``i0 <= i < i1``, rows
    ``j0 <= j < j1``.  Every true cell is in exactly one box and no false cell in any: the
    boxes are the maximal runs of each row, with runs of the same column span in consecutive
    rows stacked into one box.  Vectorised: no Python loop over cells or runs.
    """
    occ = np.asarray(occupied, dtype=bool)
    if occ.ndim != 2:
        raise ValueError(f"occupied must be 2-D, got {occ.ndim} dimensions")
    if not occ.any():
        return np.zeros((0, 4), dtype=np.int64)
    rows, cols = occ.shape
    padded = np.zeros((rows, cols + 2), dtype=np.int8)
    padded[:, 1:-1] = occ
    step = np.diff(padded, axis=1)
    # Row-major order: the starts and ends of each row come in the same order, paired.
    js, i0 = np.nonzero(step == 1)
    _, i1 = np.nonzero(step == -1)
    # Stack the runs: sort by span then row; a run continues the previous box when it has
    # the same span and lies on the next row.
    order = np.lexsort((js, i1, i0))
    js, i0, i1 = js[order], i0[order], i1[order]
    new = np.ones(len(js), dtype=bool)
    new[1:] = (i0[1:] != i0[:-1]) | (i1[1:] != i1[:-1]) | (js[1:] != js[:-1] + 1)
    first = np.flatnonzero(new)
    last = np.append(first[1:], len(js)) - 1
    return np.stack((i0[first], js[first], i1[first], js[last] + 1), axis=1).astype(np.int64)


def box_mesh(boxes: np.ndarray, resolution: float, height: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8K, 3) in the map's frame [m] and triangle indices (10K * 3,) of the boxes
    (:func:`merge_boxes`'s cells), each from the floor to ``height``."""
    b = np.asarray(boxes, dtype=float).reshape(-1, 4)
    lo = np.column_stack((b[:, 0] * resolution, b[:, 1] * resolution, np.zeros(len(b))))
    size = np.column_stack(((b[:, 2] - b[:, 0]) * resolution, (b[:, 3] - b[:, 1]) * resolution,
                            np.full(len(b), height)))
    vertices = (lo[:, None, :] + size[:, None, :] * _CORNERS[None, :, :]).reshape(-1, 3)
    indices = (_TRIANGLES[None, :, :] + 8 * np.arange(len(b))[:, None, None]).ravel()
    return vertices, indices


@dataclass(frozen=True)
class ObstacleMap:
    """A map's obstacles, ready to be put in worlds: the merged boxes and their meshes (one
    per :data:`BOXES_PER_BODY` boxes, as the lists PyBullet takes, made once for every
    world)."""

    grid: OccupancyGrid
    params: ObstacleParams
    boxes: np.ndarray
    meshes: tuple[tuple[list[list[float]], list[int]], ...]

    @classmethod
    def of(cls, grid: OccupancyGrid, params: ObstacleParams | None = None) -> ObstacleMap:
        p = params or ObstacleParams()
        p.check()
        boxes = merge_boxes(grid.occupied)
        meshes = []
        for k in range(0, len(boxes), BOXES_PER_BODY):
            vertices, indices = box_mesh(boxes[k:k + BOXES_PER_BODY], grid.resolution, p.height)
            meshes.append((vertices.tolist(), indices.tolist()))
        return cls(grid, p, boxes, tuple(meshes))

    def extent(self) -> float:
        """[m] the largest distance of a map corner from the frame's origin (how far a
        shared world's copies of the map reach)."""
        g = self.grid
        corners = g.to_world([[0, 0], [g.width, 0], [0, g.height], [g.width, g.height]])
        return float(np.hypot(corners[:, 0], corners[:, 1]).max())

    def add_to(self, client: int, offset: tuple[float, float]) -> list[int]:
        """Create the obstacle bodies in a world, the map's frame at ``offset`` (a robot's
        spawn point); their ids (none for a map without occupied cells)."""
        x, y, yaw = self.grid.origin
        gui = pb.getConnectionInfo(client)["connectionMethod"] == pb.GUI
        bodies = []
        for vertices, indices in self.meshes:
            shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=vertices, indices=indices,
                                            physicsClientId=client)
            if shape < 0:
                raise RuntimeError("PyBullet refused the obstacle mesh")
            visual = -1
            if gui:
                visual = pb.createVisualShape(pb.GEOM_MESH, vertices=vertices, indices=indices,
                                              rgbaColor=[0.55, 0.45, 0.35, 1.0],
                                              physicsClientId=client)
            body = pb.createMultiBody(
                0.0, shape, visual, [offset[0] + x, offset[1] + y, 0.0],
                [0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)], physicsClientId=client)
            pb.changeDynamics(body, -1, lateralFriction=self.params.friction,
                              rollingFriction=0.0, spinningFriction=0.0, physicsClientId=client)
            pb.setCollisionFilterGroupMask(body, -1, STATIC_GROUP | OBSTACLE_GROUP,
                                           ALL_GROUPS ^ STATIC_GROUP, physicsClientId=client)
            bodies.append(body)
        return bodies

    def blocked_spawn(self, radius: float) -> tuple[float, float] | None:
        """The centre of an occupied cell within ``radius`` of the spawn point (0, 0) (the
        nearest one), None when the robot fits there."""
        centres = self.grid.cell_centres(self.grid.occupied)
        if not len(centres):
            return None
        # A cell is within reach when its nearest point is: centre distance less half a
        # diagonal, conservatively.
        d = np.hypot(centres[:, 0], centres[:, 1]) - self.grid.resolution / math.sqrt(2.0)
        k = int(np.argmin(d))
        return (float(centres[k, 0]), float(centres[k, 1])) if d[k] < radius else None
