"""A PyBullet world hosting one or more differential-drive robots.

Settings follow shared/PYBULLET-NOTES.md; each of them was needed for PyBullet to agree with
the analytic model (planner.model) within a fraction of a percent.  The per-step path
(:meth:`SimRobot.wheel_speeds`, :meth:`SimRobot.set_torques`, :meth:`World.step`) is plain
Python on purpose: call overhead dominates the cost of a step.
"""

from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

import pybullet as pb

from twr.planner.robot import RobotParams

from .urdf import LEFT_WHEEL_LINK, RIGHT_WHEEL_LINK, UrdfOptions, write_urdf

WHEELS = [RIGHT_WHEEL_LINK, LEFT_WHEEL_LINK]


class WorldError(ValueError):
    """A world that cannot be built as asked (a map that does not fit the robots); ``code``
    and ``field`` as on the wire."""

    def __init__(self, message: str, *, code: str, field: str) -> None:
        super().__init__(message)
        self.code = code
        self.field = field


@dataclass(frozen=True)
class WorldParams:
    """Physics settings of one world."""

    physics_rate: float = 240.0  # steps per simulated second
    gravity: float = 9.81
    wheel_friction: float = 1.0  # no slip for mu >= 0.3 at tau_max (notes)
    settle_steps: int = 120  # contacts settle before the robots start
    spacing: float = 100.0  # distance between robots sharing a world [m]
    gui: bool = False


@dataclass
class SimRobot:
    """One robot body in a world; poses are relative to its spawn point (its own origin)."""

    body: int
    client: int
    origin: tuple[float, float]
    com_offset: tuple[float, float, float]  # (d, 0, h): axle centre -> COM in the body frame

    def wheel_speeds(self) -> tuple[float, float]:
        """(qd_right, qd_left) [rad/s]."""
        s = pb.getJointStates(self.body, WHEELS, physicsClientId=self.client)
        return s[0][1], s[1][1]

    def wheel_angles(self) -> tuple[float, float]:
        """(q_right, q_left) [rad]."""
        s = pb.getJointStates(self.body, WHEELS, physicsClientId=self.client)
        return s[0][0], s[1][0]

    def set_torques(self, tau_r: float, tau_l: float) -> None:
        """Motor torques for the next step (Bullet clears them after each step)."""
        pb.setJointMotorControlArray(
            self.body, WHEELS, pb.TORQUE_CONTROL, forces=[tau_r, tau_l],
            physicsClientId=self.client,
        )

    def pose_twist(self) -> tuple[float, float, float, float, float]:
        """(x, y, yaw, v, omega) of the AXLE CENTRE.

        Bullet reports the base's centre of mass; the axle centre is at -R(q) (d, 0, h) from
        it, and its velocity is v_com - w x R(q) (d, 0, h).
        """
        c = self.client
        (px, py, pz), (qx, qy, qz, qw) = pb.getBasePositionAndOrientation(self.body, c)
        (vx, vy, vz), (wx, wy, wz) = pb.getBaseVelocity(self.body, c)
        d, _, h = self.com_offset
        # Rotation matrix columns 0 (body x) and 2 (body z) from the quaternion.
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r10 = 2.0 * (qx * qy + qz * qw)
        r20 = 2.0 * (qx * qz - qy * qw)
        r02 = 2.0 * (qx * qz + qy * qw)
        r12 = 2.0 * (qy * qz - qx * qw)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        ox = r00 * d + r02 * h
        oy = r10 * d + r12 * h
        oz = r20 * d + r22 * h
        x = px - ox - self.origin[0]
        y = py - oy - self.origin[1]
        yaw = math.atan2(r10, r00)
        # v_axle = v_com - w x o
        ax = vx - (wy * oz - wz * oy)
        ay = vy - (wz * ox - wx * oz)
        v = ax * math.cos(yaw) + ay * math.sin(yaw)
        return x, y, yaw, v, wz


class World:
    """One physics client with ``n_robots`` copies of ``robot``, ``spacing`` apart on y."""

    def __init__(
        self,
        robot: RobotParams,
        n_robots: int = 1,
        params: WorldParams | None = None,
        urdf_options: UrdfOptions | None = None,
    ) -> None:
        self.params = p = params or WorldParams()
        self.robot_params = robot
        self.dt = 1.0 / p.physics_rate
        self.client = pb.connect(pb.GUI if p.gui else pb.DIRECT)
        if self.client < 0:
            raise RuntimeError("cannot connect to PyBullet")
        self.robots: list[SimRobot] = []
        path: Path | None = None
        try:
            c = self.client
            pb.setGravity(0.0, 0.0, -p.gravity, physicsClientId=c)
            pb.setTimeStep(self.dt, physicsClientId=c)
            plane_shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
            self.plane = pb.createMultiBody(0.0, plane_shape, physicsClientId=c)
            pb.changeDynamics(
                self.plane, -1, lateralFriction=1.0, rollingFriction=0.0,
                spinningFriction=0.0, physicsClientId=c,
            )
            path = write_urdf(robot, options=urdf_options)
            for i in range(n_robots):
                self.robots.append(self._load(path, (0.0, i * p.spacing)))
            for _ in range(p.settle_steps):
                pb.stepSimulation(physicsClientId=c)
        except BaseException:
            self.close()
            raise
        finally:
            if path is not None:
                with contextlib.suppress(OSError):
                    os.unlink(path)

    def _load(self, path: Path, origin: tuple[float, float]) -> SimRobot:
        c, p, r = self.client, self.params, self.robot_params
        body = pb.loadURDF(
            str(path), [origin[0], origin[1], r.wheel_radius], [0.0, 0.0, 0.0, 1.0],
            flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c,
        )
        # Damping is a property of the whole multibody in Bullet, set through the base.
        # Passed in the same call as a wheel's friction, it sends that friction to the base
        # link instead, so the two kinds of setting go in separate calls.
        pb.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        for link in (-1, RIGHT_WHEEL_LINK, LEFT_WHEEL_LINK):
            wheel = link >= 0
            # The chassis link carries only the casters: frictionless (notes).
            pb.changeDynamics(
                body, link, lateralFriction=p.wheel_friction if wheel else 0.0,
                rollingFriction=0.0, spinningFriction=0.0, physicsClientId=c,
            )
        # The default velocity motors would brake the wheels; switch them off once.
        pb.setJointMotorControlArray(
            body, WHEELS, pb.VELOCITY_CONTROL, forces=[0.0, 0.0], physicsClientId=c
        )
        g = r.geometry
        return SimRobot(body, c, origin, (r.com_offset, 0.0, g.com_height))

    def step(self) -> None:
        """Advance by one time step ``dt``."""
        pb.stepSimulation(physicsClientId=self.client)

    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        if self.client >= 0:
            with contextlib.suppress(pb.error):
                pb.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
