"""twr planner core: online near-time-optimal trajectories for differential-drive robots.

A pure library (no I/O, no Zenoh, no plotting) implementing J. Kim, "Trajectory Generation of
a Two-Wheeled Mobile Robot in an Uncertain Environment", IEEE TIE 67(7), 2020.
"""

from .api import Planner, plan, planner_for, replan, stop
from .errors import (
    CollisionError,
    FieldError,
    InfeasibleError,
    MapError,
    ModeError,
    OutsideMapError,
    PathParameterError,
    PlannerError,
    RobotParamsError,
    ScheduleError,
    UnknownKeyError,
    WaypointError,
)
from .map_file import load_map
from .model import DiffDriveModel
from .occupancy import OccupancyGrid
from .options import MODES, PlanOptions, StartState
from .robot import Geometry, RobotParams, default_robot_path, load_robot
from .saturation import Metrics
from .timed_segment import TimedSegment
from .trajectory import Samples, Trajectory

__all__ = [
    "MODES",
    "CollisionError",
    "DiffDriveModel",
    "FieldError",
    "Geometry",
    "InfeasibleError",
    "MapError",
    "Metrics",
    "ModeError",
    "OccupancyGrid",
    "OutsideMapError",
    "PathParameterError",
    "PlanOptions",
    "Planner",
    "PlannerError",
    "RobotParams",
    "RobotParamsError",
    "Samples",
    "ScheduleError",
    "StartState",
    "TimedSegment",
    "Trajectory",
    "UnknownKeyError",
    "WaypointError",
    "default_robot_path",
    "load_map",
    "load_robot",
    "plan",
    "planner_for",
    "replan",
    "stop",
]
