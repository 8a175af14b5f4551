"""ROS 2 goals as the planner's goals (docs/WIRE.md ``plan``).

* ``geometry_msgs/PoseStamped`` (RViz's "2D Goal Pose", ``goal_pose``): one way-point with a
  final heading, ``{"points": [[x, y]], "heading": yaw}``.
* ``nav_msgs/Path`` (a global planner's plan, ``goal_path``): a pose every few centimetres.
  A corner per pose would make the robot crawl, so the chain is reduced to its corners within
  a tolerance (``planner.waypoints.simplify``), from where the robot is: leading poses the
  robot has already passed are dropped (as the planner drops way-points at an idle robot's
  position); the final heading is the last pose's.

Both must be in the planner's frame (an empty ``frame_id`` means that frame); anything else
is refused with a :class:`MessageError` naming the field (code ``unknown_frame``), never
transformed: the bridge has no TF.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from twr.planner.errors import WaypointError
from twr.planner.waypoints import simplify
from twr.services.ros2.messages import MessageError, path_of, pose_of, stamp_of
from twr.services.wire.goals import MAX_POINTS

_IDS = itertools.count(1)


def check_header(header: object, frame: str, field: str = "header") -> None:
    """A goal's header: a valid stamp (its value is not used) and the planner's frame."""
    stamp_of(header, f"{field}.stamp")
    check_frame(header.frame_id, frame, f"{field}.frame_id")


def check_frame(frame_id: str, frame: str, field: str) -> None:
    if frame_id not in ("", frame):
        raise MessageError(f"{field} is {frame_id!r}: the bridge takes goals in the planner's "
                           f"frame {frame!r} only (it does not transform)", field,
                           "unknown_frame")


def goal_of_pose(msg: Any, frame: str) -> dict[str, Any]:
    """The planner's goal of a PoseStamped in ``frame``."""
    check_header(msg.header, frame)
    x, y, yaw = pose_of(msg.pose, "pose")
    return {"points": [[x, y]], "heading": yaw, "id": f"ros2-goal_pose-{next(_IDS)}"}


def drop_passed(points: np.ndarray, robot: tuple[float, float], near: float) -> np.ndarray:
    """``points`` without the leading ones the robot has passed: within ``near`` of it, or
    with the robot beyond them along the path (past the line through the point that bisects
    its corner, the normal of the path's direction at the first point).  The last point is
    always kept."""
    r = np.asarray(robot, dtype=float)
    i = 0
    while i < len(points) - 1:
        p = points[i]
        normal = _unit(points[i + 1] - p)
        if i > 0:
            normal = normal + _unit(p - points[i - 1])
        if not (float(np.dot(r - p, normal)) > 0.0 or float(np.hypot(*(r - p))) <= near):
            break
        i += 1
    return points[i:]


def _unit(d: np.ndarray) -> np.ndarray:
    n = float(np.hypot(*d))
    return d / n if n > 0.0 else d


def goal_of_path(msg: Any, frame: str, robot: tuple[float, float] | None, tolerance: float,
                 max_poses: int) -> dict[str, Any]:
    """The planner's goal of a Path in ``frame`` for a robot at ``robot`` (None: no
    odometry yet, refused)."""
    check_header(msg.header, frame)
    _, pts, yaws = path_of(msg, max_poses)
    if robot is None:
        raise MessageError("no odometry yet: a path is followed from where the robot is",
                           "odom", "no_odometry")
    rest = drop_passed(pts, robot, tolerance)
    try:
        chain = simplify(np.vstack((np.asarray(robot, dtype=float), rest)), tolerance)[1:]
    except WaypointError as exc:  # only for a bad tolerance: a setting, checked at start
        raise MessageError(str(exc), "simplify", "invalid_field") from exc
    if len(chain) == 0:  # the path ends where the robot is
        chain = rest[-1:]
    if len(chain) > MAX_POINTS:
        raise MessageError(f"poses: {len(chain)} way-points remain after simplification "
                           f"within {tolerance:g} m, at most {MAX_POINTS} are accepted (a "
                           "larger --simplify)", "poses", "too_many_points")
    return {"points": chain.tolist(), "heading": float(yaws[-1]),
            "id": f"ros2-goal_path-{next(_IDS)}"}
