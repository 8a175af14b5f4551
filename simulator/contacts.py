"""Collisions of a robot with the obstacles: PyBullet's contact points, one report per episode.

After a physics step, :func:`first_contact` asks PyBullet for the contact points between the
robot's body and the obstacle bodies (``getContactPoints`` with both bodies given: about
1.5 us when there are none, so the simulation asks every ``ContactParams.every`` steps, by
default every step).  A point counts when its distance is at most ``ContactParams.distance``
(Bullet keeps manifold points a little before and after the surfaces touch).

A robot pushed against a wall touches it for many steps, and one that bounces off touches it
again a few steps later: :class:`Episodes` turns the touching/not touching samples into
episodes, which start at the first touching sample and end after ``release`` seconds of sim
time without one; each episode is one ``collision`` (docs/WIRE.md).

What touches: the robot's collision shapes are the physics' (simulator/urdf.py: the wheels
as spheres, the two caster spheres at the front and the rear of the chassis; the chassis box
is visual only).  Against a wall from the floor up they span the chassis outline at the front
(the front caster), the rear (the rear caster) and the sides (the wheels stand out of the
chassis); an obstacle's corner can reach into the chassis between them, by up to about 2 cm
on the default robot, before it is felt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pybullet as pb

from .urdf import LEFT_WHEEL_LINK, RIGHT_WHEEL_LINK

LINK_NAMES = {-1: "chassis", RIGHT_WHEEL_LINK: "right_wheel", LEFT_WHEEL_LINK: "left_wheel"}


@dataclass(frozen=True)
class ContactParams:
    """When a contact is one, and when an episode of them ends."""

    distance: float = 1e-3  # [m] a contact point at most this far apart counts
    release: float = 0.2  # [s] of sim time without contact that ends an episode
    every: int = 1  # physics steps between two checks

    def check(self) -> None:
        if not (math.isfinite(self.distance) and self.distance >= 0.0):
            raise ValueError(f"contact distance must be >= 0 m, got {self.distance!r}")
        if not (math.isfinite(self.release) and self.release >= 0.0):
            raise ValueError(f"contact release must be >= 0 s, got {self.release!r}")
        if self.every < 1:
            raise ValueError(f"contacts must be checked every >= 1 steps, got {self.every}")


@dataclass(frozen=True)
class Contact:
    """One contact point: where on the obstacle (world frame of PyBullet) and which link of
    the robot."""

    x: float
    y: float
    link: str


def first_contact(client: int, body: int, obstacles: list[int], distance: float
                  ) -> Contact | None:
    """The deepest contact point between ``body`` and the ``obstacles`` bodies after the last
    step, None when they do not touch."""
    best = None
    for ob in obstacles:
        for cp in pb.getContactPoints(bodyA=body, bodyB=ob, physicsClientId=client):
            # (flag, bodyA, bodyB, linkA, linkB, posOnA, posOnB, normalOnB, distance, ...)
            if cp[8] <= distance and (best is None or cp[8] < best[8]):
                best = cp
    if best is None:
        return None
    return Contact(best[6][0], best[6][1], LINK_NAMES.get(best[3], f"link{best[3]}"))


class Episodes:
    """Touching samples -> contact episodes of one robot.  ``count`` is the number of
    episodes so far (the state's ``collisions``)."""

    def __init__(self, release: float) -> None:
        self.release = release
        self.count = 0
        self.last_touch: float | None = None  # sim time of the episode's latest contact

    @property
    def active(self) -> bool:
        return self.last_touch is not None

    def update(self, t: float, touching: bool) -> bool:
        """Take the sample at sim time ``t``; True when it starts a new episode."""
        if touching:
            started = self.last_touch is None
            self.last_touch = t
            if started:
                self.count += 1
            return started
        if self.last_touch is not None and t - self.last_touch >= self.release:
            self.last_touch = None
        return False
