"""twr planner core: online near-time-optimal trajectories for differential-drive robots.

A pure library (no I/O, no Zenoh, no plotting) implementing J. Kim, "Trajectory Generation of
a Two-Wheeled Mobile Robot in an Uncertain Environment", IEEE TIE 67(7), 2020.
"""

from .api import Planner, plan, planner_for, replan, stop
from .errors import (
    FieldError,
    InfeasibleError,
    ModeError,
    PathParameterError,
    PlannerError,
    RobotParamsError,
    ScheduleError,
    UnknownKeyError,
    WaypointError,
)
from .model import DiffDriveModel
from .options import MODES, PlanOptions, StartState
from .robot import Geometry, RobotParams, default_robot_path, load_robot
from .saturation import Metrics
from .timed_segment import TimedSegment
from .trajectory import Samples, Trajectory

__all__ = [
    "MODES",
    "DiffDriveModel",
    "FieldError",
    "Geometry",
    "InfeasibleError",
    "Metrics",
    "ModeError",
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
    "load_robot",
    "plan",
    "planner_for",
    "replan",
    "stop",
]
