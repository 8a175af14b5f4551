"""The simulation: PyBullet worlds and one drive per robot, stepped in sim time; no I/O.

A robot's drive turns its measured wheel speeds into motor torques every physics step: the
wheel controller that follows ``wheels/ref`` (:mod:`.controller`), or, for a robot that
takes ROS ``cmd_vel`` (``SimOptions.cmd_vel``), its base's firmware (:mod:`.firmware`).
Both have ``step(t, qd) -> Command``.

With a map (an :class:`~twr.planner.occupancy.OccupancyGrid`, which the service reads from
its file) every robot's world holds the map's obstacles (:mod:`.obstacles`) in the robot's
frame; after each step the robots' contacts with them are checked (:mod:`.contacts`) and a
new contact episode is queued as a :class:`Collision` for the service to report.  With
``SimOptions.laser`` every robot has a scanner (:mod:`.laser`): :meth:`Simulation.scans_due`
says whose scan falls on the current step (the robots' scans are spread over the scan
period, so that no step pays for all of them), :meth:`Simulation.scan` takes it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from twr.planner.occupancy import OccupancyGrid
from twr.planner.robot import RobotParams

from .contacts import ContactParams, Episodes, first_contact
from .controller import Command, ControllerParams, WheelController
from .firmware import Firmware, VelocityLoop
from .laser import Laser, LaserParams
from .obstacles import ObstacleMap, ObstacleParams
from .world import SimRobot, World, WorldError, WorldParams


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
    obstacles: ObstacleParams = field(default_factory=ObstacleParams)
    contacts: ContactParams = field(default_factory=ContactParams)
    laser: LaserParams | None = None  # None: no scanner


@dataclass(frozen=True)
class Collision:
    """The start of a contact episode of robot ``index`` with the obstacles: sim time, the
    robot's pose and speed, the contact point and the robot's link (robot frame of
    ``state``), and the robot's episode count with this one."""

    index: int
    t: float
    pose: tuple[float, float, float]
    v: float
    point: tuple[float, float]
    link: str
    count: int


class Simulation:
    """The worlds and one drive per robot; no I/O.  Sim time is ``steps * dt``.

    ``controllers`` (wheel references) or ``firmwares`` (``cmd_vel``) holds the robots'
    drives, the other list is empty.  ``grid``: the map whose occupied cells are obstacles
    in every robot's world (:class:`~.world.WorldError` when a robot's spawn point is in
    one, or a shared world's copies of the map would overlap)."""

    def __init__(self, robot: RobotParams, opts: SimOptions,
                 grid: OccupancyGrid | None = None) -> None:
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
        self.obstacle_map: ObstacleMap | None = None
        self.obstacles: list[list[int]] = [[] for _ in range(n)]  # obstacle bodies per robot
        self.load_time = 0.0  # [s] of wall time to merge the map and build its bodies
        self.episodes = [Episodes(opts.contacts.release) for _ in range(n)]
        self.collisions: list[Collision] = []  # new episodes, taken by the service
        self.lasers: list[Laser] = []
        self.scan_stride = 0
        self._scan_phase: list[int] = []
        try:
            opts.contacts.check()
            if grid is not None:
                self._add_map(robot, grid)
            if opts.laser is not None:
                opts.laser.check(opts.obstacles.height)
                self.lasers = [Laser(opts.laser, b.client, i) for i, b in enumerate(self.bodies)]
                self.scan_stride = max(1, round(opts.physics_rate / opts.laser.rate))
                # Robot i scans on the steps k with k % stride == phase_i, spread over a period.
                self._scan_phase = [(i * self.scan_stride) // n for i in range(n)]
        except BaseException:
            self.close()
            raise

    def _add_map(self, robot: RobotParams, grid: OccupancyGrid) -> None:
        start = time.perf_counter()
        om = ObstacleMap.of(grid, self.opts.obstacles)
        spot = om.blocked_spawn(robot.footprint)
        if spot is not None:
            raise WorldError(
                f"map: the robots start at (0, 0) of the map's frame, and an occupied cell "
                f"at ({spot[0]:.3f}, {spot[1]:.3f}) is within the robot's footprint "
                f"({robot.footprint:.3f} m)", code="spawn_in_obstacle", field="map")
        if len(self.worlds) == 1 and len(self.bodies) > 1:
            # Two neighbours' copies, and a laser's rays from the edge of one into the other.
            reach = 2.0 * om.extent() + (self.opts.laser.range_max if self.opts.laser else 0.0)
            spacing = self.worlds[0].params.spacing
            if reach >= spacing:
                raise WorldError(
                    f"map: in a shared world the robots are {spacing:g} m apart, each with "
                    f"its copy of the map, which reaches {om.extent():.1f} m from its robot: "
                    "the copies (or a laser's rays) would meet; use --layout separate",
                    code="map_too_large", field="map")
        for i, body in enumerate(self.bodies):
            self.obstacles[i] = om.add_to(body.client, body.origin)
        self.obstacle_map = om
        self.load_time = time.perf_counter() - start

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
        """Step every world by ``dt``; then, on the contact checks' steps, queue the
        collisions that began."""
        for w in self.worlds:
            w.step()
        self.steps += 1
        if self.obstacle_map is not None and self.steps % self.opts.contacts.every == 0:
            self._check_contacts()

    def _check_contacts(self) -> None:
        t = self.t
        distance = self.opts.contacts.distance
        for i, body in enumerate(self.bodies):
            contact = first_contact(body.client, body.body, self.obstacles[i], distance)
            if self.episodes[i].update(t, contact is not None) and contact is not None:
                x, y, yaw, v, _ = body.pose_twist()
                self.collisions.append(Collision(
                    i, t, (x, y, yaw), v, (contact.x - body.origin[0], contact.y - body.origin[1]),
                    contact.link, self.episodes[i].count))

    def take_collisions(self) -> list[Collision]:
        """The collisions queued since the last call."""
        out, self.collisions = self.collisions, []
        return out

    def collision_count(self, i: int) -> int:
        return self.episodes[i].count

    def scans_due(self) -> list[int]:
        """The robots whose scan falls on the current step (none without a laser)."""
        if not self.lasers:
            return []
        k = self.steps % self.scan_stride
        return [i for i, phase in enumerate(self._scan_phase) if phase == k]

    def scan(self, i: int) -> tuple[np.ndarray, tuple[float, float, float]]:
        """Robot ``i``'s ranges now and its pose (the frame of ``state``)."""
        body = self.bodies[i]
        x, y, yaw, _, _ = body.pose_twist()
        return self.lasers[i].scan(x + body.origin[0], y + body.origin[1], yaw), (x, y, yaw)

    def describe_world(self, map_file: str | None) -> str | None:
        """The log line of the world's obstacles and lasers (None: a bare world)."""
        parts = []
        om = self.obstacle_map
        if om is not None:
            g = om.grid
            parts.append(f"map {map_file}: {g.width} x {g.height} cells of {g.resolution:g} m, "
                         f"{int(g.occupied.sum())} occupied in {len(om.boxes)} boxes "
                         f"({len(om.meshes)} mesh(es) per robot), built in "
                         f"{self.load_time * 1e3:.0f} ms")
        laser = self.opts.laser
        if laser is not None:
            parts.append(f"laser {laser.beams} beams {laser.range_min:g}-{laser.range_max:g} "
                         f"m at {self.opts.physics_rate / self.scan_stride:g} Hz")
        return "twr-simulator: " + "; ".join(parts) if parts else None

    def close(self) -> None:
        for w in self.worlds:
            w.close()
