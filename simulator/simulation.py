"""The simulation: PyBullet worlds and one drive per robot, stepped in sim time; no I/O.

A robot's drive turns its measured wheel speeds into motor torques every physics step: the
wheel controller that follows ``wheels/ref`` (:mod:`.controller`), or, for a robot that
takes ROS ``cmd_vel`` (``SimOptions.cmd_vel``), its base's firmware (:mod:`.firmware`).
Both have ``step(t, qd) -> Command``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from twr.planner.robot import RobotParams

from .controller import Command, ControllerParams, WheelController
from .firmware import Firmware, VelocityLoop
from .world import SimRobot, World, WorldParams


class Drive(Protocol):
    def step(self, t: float, qd: tuple[float, float]) -> Command: ...


@dataclass(frozen=True)
class SimOptions:
    """Everything the simulation loop needs besides Zenoh."""

    robot_ids: tuple[str, ...] = ("r1",)
    physics_rate: float = 240.0
    state_rate: float = 60.0  # every 4th step at 240 Hz physics (docs/WIRE.md)
    time_scale: float = 1.0  # sim s per wall s; 0 = as fast as possible
    layout: str = "separate"  # one physics client per robot, or "shared" (one world)
    gui: bool = False
    controller: ControllerParams = field(default_factory=ControllerParams)
    # The robots take velocity commands through their firmware instead of wheel references.
    cmd_vel: bool = False
    velocity_loop: VelocityLoop = field(default_factory=VelocityLoop)


class Simulation:
    """The worlds and one drive per robot; no I/O.  Sim time is ``steps * dt``.

    ``controllers`` (wheel references) or ``firmwares`` (``cmd_vel``) holds the robots'
    drives, the other list is empty."""

    def __init__(self, robot: RobotParams, opts: SimOptions) -> None:
        self.opts = opts
        self.dt = 1.0 / opts.physics_rate
        n = len(opts.robot_ids)
        self.controllers: list[WheelController] = []
        self.firmwares: list[Firmware] = []
        if opts.cmd_vel:  # before the worlds: a robot without [cmd_vel] fails fast
            self.firmwares = [Firmware(robot, self.dt, opts.velocity_loop) for _ in range(n)]
        else:
            self.controllers = [
                WheelController(robot.wheel_torque_max, opts.controller, robot.viscous_friction)
                for _ in range(n)
            ]
        self.drives: list[Drive] = [*self.controllers, *self.firmwares]
        wp = WorldParams(physics_rate=opts.physics_rate, gui=opts.gui)
        self.worlds: list[World] = []
        try:
            if opts.layout == "shared" or opts.gui:
                self.worlds.append(World(robot, n, wp))
            else:
                for _ in range(n):
                    self.worlds.append(World(robot, 1, wp))
        except BaseException:
            self.close()
            raise
        self.bodies: list[SimRobot] = [r for w in self.worlds for r in w.robots]
        self.commands: list[Command | None] = [None] * n
        self.measured: list[tuple[float, float]] = [(0.0, 0.0)] * n  # qd at t, per robot
        self.steps = 0

    @property
    def t(self) -> float:
        return self.steps * self.dt

    def control(self) -> None:
        """Compute and apply every robot's torque for the step starting at ``t``."""
        t = self.t
        for i, (body, drive) in enumerate(zip(self.bodies, self.drives, strict=True)):
            qd = body.wheel_speeds()
            cmd = drive.step(t, qd)
            body.set_torques(cmd.tau[0], cmd.tau[1])
            self.commands[i] = cmd
            self.measured[i] = qd

    def advance(self) -> None:
        """Step every world by ``dt``."""
        for w in self.worlds:
            w.step()
        self.steps += 1

    def close(self) -> None:
        for w in self.worlds:
            w.close()
