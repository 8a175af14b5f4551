"""URDF text of a differential-drive robot, generated from a :class:`RobotParams`.

The robot file is the single source of truth: masses, inertias, the centre-of-mass offset
``d``, the wheel radius and the track come from it; only shapes come from ``[geometry]``.

Frames: the base link's origin is the axle centre (COC), x forward, z up, at height R above
the ground.  Wheel joints turn about +y so that a positive wheel speed drives forward.
Link 0 is the right wheel (at y = -L), link 1 the left wheel (y = +L).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

from twr.planner.robot import RobotParams

RIGHT_WHEEL_LINK = 0
LEFT_WHEEL_LINK = 1


@dataclass(frozen=True)
class UrdfOptions:
    """Shape choices that are not in the robot file."""

    caster_radius: float = 0.005
    front_caster_clearance: float = 0.002  # the front sphere must not touch (PYBULLET-NOTES)
    chassis_clearance: float = 0.01  # gap between the chassis box and the ground


@dataclass(frozen=True)
class InertiaSplit:
    """Inertias actually written to the URDF (triangle-inequality workaround)."""

    wheel_axle: float  # I_w, about the wheel's axle
    wheel_diameter: float  # written for the two other wheel axes
    chassis_yaw: float  # I_c minus what the wheels' raised diameter inertia added


def inertia_split(robot: RobotParams) -> InertiaSplit:
    """Make the wheel inertia a valid tensor without changing the planar dynamics.

    A wheel tensor (I_m, I_w, I_m) with I_w > 2 I_m breaks the triangle inequality and the
    importer zeroes it.  Raising the two diameter axes to I_w / 2 adds (I_w/2 - I_m) of yaw
    inertia per wheel; taking 2 (I_w/2 - I_m) off the chassis yaw inertia keeps the total yaw
    inertia I of eq. 3, which is all that planar motion sees.
    """
    i_w = robot.wheel_inertia
    i_d = max(robot.wheel_diameter_inertia, 0.5 * i_w)
    yaw = robot.chassis_inertia - 2.0 * (i_d - robot.wheel_diameter_inertia)
    if yaw <= 0.0:
        raise ValueError(
            "chassis_inertia too small to absorb the wheel inertia workaround "
            f"(would be {yaw:.3g} kg m^2)"
        )
    return InertiaSplit(wheel_axle=i_w, wheel_diameter=i_d, chassis_yaw=yaw)


def _f(x: float) -> str:
    return repr(float(x))


def robot_urdf(robot: RobotParams, options: UrdfOptions | None = None) -> str:
    """URDF text of ``robot``: chassis, two sphere-collision wheels, two caster spheres."""
    o = options or UrdfOptions()
    g = robot.geometry
    R, L, d, h = robot.wheel_radius, robot.half_track, robot.com_offset, g.com_height
    split = inertia_split(robot)
    # The chassis's roll/pitch inertias do not enter the planar model; equal to the yaw
    # inertia they always satisfy the triangle inequality.
    i_c = split.chassis_yaw
    box_bottom = -R + o.chassis_clearance
    box_height = max(g.chassis_height, 1e-3)
    box_z = box_bottom + 0.5 * box_height
    rc = o.caster_radius
    rear_z = -R + rc
    front_x = max(0.5 * g.chassis_length - rc, 0.02)
    front_z = -R + rc + o.front_caster_clearance
    fv = robot.viscous_friction

    def wheel(name: str, y: float, damping: float) -> str:
        return f"""
  <link name="{name}">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="{_f(robot.wheel_mass)}"/>
      <inertia ixx="{_f(split.wheel_diameter)}" ixy="0" ixz="0"
               iyy="{_f(split.wheel_axle)}" iyz="0" izz="{_f(split.wheel_diameter)}"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="{_f(R)}" length="{_f(g.wheel_width)}"/></geometry>
      <material name="black"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="{_f(R)}"/></geometry>
    </collision>
  </link>
  <joint name="{name}_joint" type="continuous">
    <parent link="chassis"/>
    <child link="{name}"/>
    <origin xyz="0 {_f(y)} 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <dynamics damping="{_f(damping)}" friction="0"/>
  </joint>"""

    # Joint order in the file fixes the link indices: right wheel first (index 0).
    return f"""<?xml version="1.0"?>
<robot name="{robot.name}">
  <link name="chassis">
    <inertial>
      <origin xyz="{_f(d)} 0 {_f(h)}" rpy="0 0 0"/>
      <mass value="{_f(robot.chassis_mass)}"/>
      <inertia ixx="{_f(i_c)}" ixy="0" ixz="0" iyy="{_f(i_c)}" iyz="0" izz="{_f(i_c)}"/>
    </inertial>
    <visual>
      <origin xyz="0 0 {_f(box_z)}" rpy="0 0 0"/>
      <geometry>
        <box size="{_f(g.chassis_length)} {_f(g.chassis_width - 2 * g.wheel_width)} \
{_f(box_height)}"/>
      </geometry>
      <material name="grey"><color rgba="0.6 0.6 0.65 1"/></material>
    </visual>
    <collision>
      <origin xyz="{_f(g.caster_offset)} 0 {_f(rear_z)}" rpy="0 0 0"/>
      <geometry><sphere radius="{_f(rc)}"/></geometry>
    </collision>
    <collision>
      <origin xyz="{_f(front_x)} 0 {_f(front_z)}" rpy="0 0 0"/>
      <geometry><sphere radius="{_f(rc)}"/></geometry>
    </collision>
  </link>{wheel("right_wheel", -L, fv[0])}{wheel("left_wheel", L, fv[1])}
</robot>
"""


def write_urdf(
    robot: RobotParams, directory: str | Path | None = None, options: UrdfOptions | None = None
) -> Path:
    """Write :func:`robot_urdf` to a new temporary file (for ``loadURDF``); returns its path."""
    with tempfile.NamedTemporaryFile(
        "w", suffix=".urdf", prefix=f"twr-{robot.name}-", dir=directory, delete=False,
        encoding="utf-8",
    ) as fh:
        fh.write(robot_urdf(robot, options))
        return Path(fh.name)
