"""Robot parameter set (MATH.md "Default robot"; the paper's Table I is unreadable).

A :class:`RobotParams` is read from a TOML file (``planner/robots/burger.toml`` is the
default) and validated: every value finite, positive where it is physical, with an error
that names the field.  It is the one source of truth for the planner, the simulator's URDF
and the monitor.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import RobotParamsError

DEFAULT_ROBOT_FILE = "burger.toml"
MAX_RESERVE = 0.5  # a plan keeps at least half of every limit
MAX_FOOTPRINT = 10.0  # [m] largest footprint radius (a robot, not a building)


@dataclass(frozen=True)
class Geometry:
    """Shapes for the simulator and the plots; they do not enter the dynamic model."""

    chassis_length: float = 0.138
    chassis_width: float = 0.178
    chassis_height: float = 0.12
    com_height: float = -0.02
    caster_offset: float = -0.081
    wheel_width: float = 0.018


@dataclass(frozen=True)
class Reserve:
    """Share of each limit that plans leave unused, for the feedback that tracks them.

    A controller that follows a plan (the simulator's wheel controller, the ROS 2 bridge's
    tracking law) corrects errors with more speed and torque than the plan asks for; a plan at
    100 % of a limit leaves it none, and the correction is clipped (or the limit exceeded).
    Plans use ``(1 - share)`` of each limit; controllers clip at the full limit.
    """

    wheel_speed: float = 0.03
    wheel_torque: float = 0.05


@dataclass(frozen=True)
class CmdVel:
    """How the robot's base takes velocity commands (ROS ``cmd_vel``), where it has a
    firmware of its own between the command and the wheels (a TurtleBot3's OpenCR board):
    commands are cut to ``resolution`` (towards zero), clamped to ``linear_max`` [m/s] and
    ``angular_max`` [rad/s], then each wheel's rim speed to ``wheel_linear_max`` [m/s] on its
    own (which bends the path when one wheel is clamped).  A plan must never ask for more."""

    linear_max: float
    angular_max: float
    wheel_linear_max: float
    resolution: float = 0.0


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of a differential-drive robot (SI units).

    Wheel index 0 is the right wheel (paper's wheel 1), index 1 the left wheel.
    """

    name: str = "burger"
    wheel_radius: float = 0.033  # R
    half_track: float = 0.080  # L, half the track width
    com_offset: float = -0.010  # d, may be negative (COM behind the axle)
    chassis_mass: float = 1.0  # m_c
    wheel_mass: float = 0.1  # m_w
    chassis_inertia: float = 0.0085  # I_c
    wheel_inertia: float = 4.0e-4  # I_w
    wheel_diameter_inertia: float = 2.7e-5  # I_m
    viscous_friction: tuple[float, float] = (0.0025, 0.0025)  # fv
    wheel_speed_max: tuple[float, float] = (6.67, 6.67)  # qd_max
    wheel_torque_max: tuple[float, float] = (0.022, 0.022)  # tau_max
    geometry: Geometry = field(default_factory=Geometry)
    reserve: Reserve = field(default_factory=Reserve)
    cmd_vel: CmdVel | None = None  # None: the controller drives the wheels itself
    # [m] radius of the disc about the axle centre that the robot fits in, for the clearance
    # of plans on a map (planner/clearance.py); None: from the geometry (:attr:`footprint`)
    footprint_radius: float | None = None

    def __post_init__(self) -> None:
        self.validate()

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Raise :class:`RobotParamsError` naming the first invalid field."""
        positive = (
            "wheel_radius",
            "half_track",
            "chassis_mass",
            "chassis_inertia",
            "wheel_inertia",
        )
        non_negative = ("wheel_mass", "wheel_diameter_inertia")
        if not isinstance(self.name, str) or not self.name:
            raise RobotParamsError("robot name must be a non-empty string", field="name")
        for name in positive + non_negative + ("com_offset",):
            value = getattr(self, name)
            _check_number(name, value)
            if name in positive and value <= 0.0:
                raise RobotParamsError(f"{name} must be > 0, got {value!r}", field=name)
            if name in non_negative and value < 0.0:
                raise RobotParamsError(f"{name} must be >= 0, got {value!r}", field=name)
        for name, strict in (
            ("viscous_friction", False),
            ("wheel_speed_max", True),
            ("wheel_torque_max", True),
        ):
            pair = getattr(self, name)
            if not isinstance(pair, tuple) or len(pair) != 2:
                raise RobotParamsError(
                    f"{name} must be a pair [right, left], got {pair!r}", field=name
                )
            for i, value in enumerate(pair):
                wheel = "right" if i == 0 else "left"
                _check_number(f"{name}[{i}] ({wheel} wheel)", value, field=name)
                if strict and value <= 0.0:
                    raise RobotParamsError(
                        f"{name}[{i}] ({wheel} wheel) must be > 0, got {value!r}", field=name
                    )
                if not strict and value < 0.0:
                    raise RobotParamsError(
                        f"{name}[{i}] ({wheel} wheel) must be >= 0, got {value!r}", field=name
                    )
        for f in fields(Geometry):
            _check_number(f"geometry.{f.name}", getattr(self.geometry, f.name))
        for f in fields(Reserve):
            name = f"reserve.{f.name}"
            value = getattr(self.reserve, f.name)
            _check_number(name, value)
            if not 0.0 <= value <= MAX_RESERVE:
                raise RobotParamsError(f"{name} must be in [0, {MAX_RESERVE:g}] (a share of the "
                                       f"limit), got {value!r}", field=name)
        if self.footprint_radius is not None:
            _check_number("footprint_radius", self.footprint_radius)
            if not 0.0 < self.footprint_radius <= MAX_FOOTPRINT:
                raise RobotParamsError(
                    f"footprint_radius must be in (0, {MAX_FOOTPRINT:g}] m, got "
                    f"{self.footprint_radius!r}", field="footprint_radius")
        if self.cmd_vel is not None:
            for f in fields(CmdVel):
                name = f"cmd_vel.{f.name}"
                value = getattr(self.cmd_vel, f.name)
                _check_number(name, value)
                if f.name == "resolution" and value < 0.0:
                    raise RobotParamsError(f"{name} must be >= 0, got {value!r}", field=name)
                if f.name != "resolution" and value <= 0.0:
                    raise RobotParamsError(f"{name} must be > 0, got {value!r}", field=name)

    # ------------------------------------------------------------------ derived
    @property
    def total_mass(self) -> float:
        """m = m_c + 2 m_w (eq. 3)."""
        return self.chassis_mass + 2.0 * self.wheel_mass

    @property
    def total_inertia(self) -> float:
        """I = m_c d^2 + 2 m_w L^2 + I_c + 2 I_m (eq. 3)."""
        return (
            self.chassis_mass * self.com_offset**2
            + 2.0 * self.wheel_mass * self.half_track**2
            + self.chassis_inertia
            + 2.0 * self.wheel_diameter_inertia
        )

    @property
    def linear_speed_max(self) -> float:
        """Top straight-line speed R min(qd_max) [m/s]."""
        return self.wheel_radius * min(self.wheel_speed_max)

    @property
    def footprint(self) -> float:
        """Radius [m] of the disc about the axle centre (the pose's point) that holds the
        robot: ``footprint_radius`` when the robot file gives it, else the smallest one that
        holds the chassis box (centred on the axle, as the simulator builds it), both wheels
        (2R x wheel_width at +-L) and the rear caster's contact point.  A rotation in place
        sweeps exactly this disc."""
        if self.footprint_radius is not None:
            return float(self.footprint_radius)
        g = self.geometry
        chassis = math.hypot(0.5 * g.chassis_length, 0.5 * g.chassis_width)
        wheels = math.hypot(self.wheel_radius, self.half_track + 0.5 * g.wheel_width)
        return max(chassis, wheels, abs(g.caster_offset))

    def for_planning(self) -> RobotParams:
        """The robot as plans see it: each limit less its reserve (and no reserve left)."""
        kv, kt = 1.0 - self.reserve.wheel_speed, 1.0 - self.reserve.wheel_torque
        return replace(
            self,
            wheel_speed_max=tuple(kv * v for v in self.wheel_speed_max),
            wheel_torque_max=tuple(kt * v for v in self.wheel_torque_max),
            reserve=Reserve(0.0, 0.0),
        )

    # ------------------------------------------------------------------ I/O helpers
    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (lists, floats) used by the trajectory schema."""
        data = asdict(self)
        for key in ("viscous_friction", "wheel_speed_max", "wheel_torque_max"):
            data[key] = list(data[key])
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RobotParams:
        """Inverse of :meth:`to_dict`; also accepts the sectioned TOML layout."""
        if not isinstance(data, dict):
            raise RobotParamsError(f"robot parameters must be a table, got {type(data).__name__}")
        flat: dict[str, Any] = {}
        for key, value in data.items():
            if key in ("kinematics", "dynamics", "limits") and isinstance(value, dict):
                flat.update(value)
            else:
                flat[key] = value
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(flat) - known)
        if unknown:
            raise RobotParamsError(
                f"unknown robot parameter(s): {', '.join(unknown)}", field=unknown[0]
            )
        tables = {name: _table(kind, flat.pop(name, {}), name)
                  for name, kind in (("geometry", Geometry), ("reserve", Reserve))}
        cmd_vel = flat.pop("cmd_vel", None)
        tables["cmd_vel"] = None if cmd_vel is None else _table(CmdVel, cmd_vel, "cmd_vel")
        for key in ("viscous_friction", "wheel_speed_max", "wheel_torque_max"):
            if key in flat and isinstance(flat[key], list | tuple):
                flat[key] = tuple(flat[key])
        return cls(**flat, **tables)


def _table(kind: type, value: Any, name: str) -> Any:
    """A sub-table of the robot file (``[geometry]``, ``[reserve]``, ``[cmd_vel]``) as its
    dataclass."""
    if isinstance(value, kind):
        return value
    if not isinstance(value, dict):
        raise RobotParamsError(f"{name} must be a table", field=name)
    known = {f.name for f in fields(kind)}
    unknown = sorted(set(value) - known)
    if unknown:
        raise RobotParamsError(f"unknown {name} parameter(s): {', '.join(unknown)}",
                               field=f"{name}.{unknown[0]}")
    try:
        return kind(**value)
    except TypeError as exc:  # a required field missing
        raise RobotParamsError(f"{name}: {exc}", field=name) from exc


def _check_number(name: str, value: Any, field: str | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RobotParamsError(
            f"{name} must be a number, got {type(value).__name__}", field=field or name
        )
    if not math.isfinite(value):
        raise RobotParamsError(f"{name} must be finite, got {value!r}", field=field or name)


def default_robot_path() -> Path:
    """Path of the shipped default robot file."""
    return Path(str(resources.files(__package__) / "robots" / DEFAULT_ROBOT_FILE))


def shipped_robots() -> list[str]:
    """Names of the robot files shipped with the planner (``robots/<name>.toml``)."""
    return sorted(p.stem for p in default_robot_path().parent.glob("*.toml"))


def robot_path(name_or_path: str | Path | None = None) -> Path:
    """The file of a shipped robot by name (``turtlebot3_burger``), or a path as it is; the
    default robot's file for None."""
    if name_or_path is None:
        return default_robot_path()
    text = str(name_or_path)
    if text in shipped_robots():
        return default_robot_path().parent / f"{text}.toml"
    return Path(name_or_path)


def load_robot(path: str | Path | None = None) -> RobotParams:
    """Read and validate a robot TOML file, or a shipped robot by name (:func:`shipped_robots`;
    the default robot when ``path`` is None)."""
    file = robot_path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as exc:
        raise RobotParamsError(f"cannot read robot file {file}: {exc.strerror}") from exc
    except ValueError as exc:  # a NUL byte in the path, or a file that is not UTF-8 text
        raise RobotParamsError(f"cannot read robot file {str(file)!r}: {exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RobotParamsError(f"robot file {file} is not valid TOML: {exc}") from exc
    return RobotParams.from_dict(data)
