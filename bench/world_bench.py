"""The simulated world's costs, in process (PyBullet, no Zenoh): how long a 200 x 200-cell map
takes to become obstacles, what a laser scan costs, and the simulation's real-time factor
with 1 and 5 robots without a map, with the map, and with the map and 5 Hz scans.

Two maps of 200 x 200 cells at 5 cm (10 x 10 m): a flat with rooms (walls, doors, furniture:
what a map_server map of a home looks like) and random noise (30 % of the cells occupied:
the worst case of the box merging).  The real-time factor is sim seconds per wall second of
the step loop as the simulator's service runs it (every robot's controller, every world's
step, the contact checks, the scans spread over the scan period), idle robots, without the
Zenoh publishing (bench/sim_rate.py --map measures the service with it).

    python bench/world_bench.py [--seconds 3] [--robots 1,5] [--scans 200]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import pybullet as pb

from twr.planner.occupancy import OccupancyGrid
from twr.planner.robot import load_robot
from twr.simulator.laser import Laser, LaserParams
from twr.simulator.obstacles import ObstacleMap
from twr.simulator.simulation import SimOptions, Simulation

RES = 0.05
N = 200
ORIGIN = (-5.0, -5.0, 0.0)  # the robots start in the middle


def flat() -> OccupancyGrid:
    """Outer walls, two inner walls with doors, furniture; the start (0, 0) is free."""
    d = np.zeros((N, N), dtype=np.int8)
    d[:3, :] = d[-3:, :] = d[:, :3] = d[:, -3:] = 100
    d[130:133, :] = 100
    d[130:133, 40:60] = d[130:133, 150:170] = 0  # doors
    d[:130, 60:63] = 100
    d[40:60, 60:63] = 0
    rng = np.random.default_rng(4)
    for _ in range(25):  # tables, shelves, a sofa
        i, j = rng.integers(5, N - 25, 2)
        if abs(i - 100) > 12 or abs(j - 100) > 12:
            d[j:j + rng.integers(4, 20), i:i + rng.integers(4, 20)] = 100
    return OccupancyGrid(RES, ORIGIN, d)


def noise() -> OccupancyGrid:
    rng = np.random.default_rng(1)
    d = np.where(rng.random((N, N)) < 0.3, 100, 0).astype(np.int8)
    d[90:110, 90:110] = 0
    return OccupancyGrid(RES, ORIGIN, d)


def load_time(grid: OccupancyGrid, runs: int = 3) -> tuple[int, int, float, float]:
    """(boxes, meshes, merge ms, PyBullet ms), the best of ``runs``."""
    merge, build = math.inf, math.inf
    for _ in range(runs):
        t0 = time.perf_counter()
        om = ObstacleMap.of(grid)
        t1 = time.perf_counter()
        client = pb.connect(pb.DIRECT)
        try:
            t2 = time.perf_counter()
            om.add_to(client, (0.0, 0.0))
            t3 = time.perf_counter()
        finally:
            pb.disconnect(client)
        merge, build = min(merge, t1 - t0), min(build, t3 - t2)
    return len(om.boxes), len(om.meshes), merge * 1e3, build * 1e3


def scan_cost(grid: OccupancyGrid, scans: int) -> tuple[float, float]:
    """(p50, p99) microseconds of one 360-beam scan from random free poses near the start."""
    om = ObstacleMap.of(grid)
    client = pb.connect(pb.DIRECT)
    try:
        om.add_to(client, (0.0, 0.0))
        laser = Laser(LaserParams(), client)
        rng = np.random.default_rng(2)
        cost = []
        for _ in range(scans):
            x, y, yaw = rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(-3, 3)
            t = time.perf_counter()
            laser.scan(x, y, yaw)
            cost.append(time.perf_counter() - t)
    finally:
        pb.disconnect(client)
    return float(np.percentile(cost, 50)) * 1e6, float(np.percentile(cost, 99)) * 1e6


def real_time_factor(n: int, grid: OccupancyGrid | None, scans: bool, seconds: float) -> float:
    """Sim seconds per wall second of the service's step loop for ``seconds`` of wall time."""
    opts = SimOptions(robot_ids=tuple(f"r{i + 1}" for i in range(n)),
                      laser=LaserParams() if scans else None)
    sim = Simulation(load_robot(), opts, grid)
    try:
        start = time.perf_counter()
        steps = 0
        while True:
            sim.control()
            for i in sim.scans_due():
                sim.scan(i)
            sim.advance()
            sim.take_collisions()
            steps += 1
            if steps % 240 == 0 and time.perf_counter() - start >= seconds:
                break
        return steps * sim.dt / (time.perf_counter() - start)
    finally:
        sim.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="wall seconds per run")
    ap.add_argument("--robots", default="1,5", metavar="LIST")
    ap.add_argument("--scans", type=int, default=200, help="scans timed per map")
    a = ap.parse_args(argv)
    maps = {"flat": flat(), "noise": noise()}
    print(f"{'map (200 x 200 cells)':24s} {'boxes':>6s} {'meshes':>6s} {'merge [ms]':>10s} "
          f"{'pybullet [ms]':>13s} {'scan p50 [us]':>13s} {'scan p99 [us]':>13s}")
    for name, grid in maps.items():
        boxes, meshes, merge, build = load_time(grid)
        p50, p99 = scan_cost(grid, a.scans)
        print(f"{name:24s} {boxes:6d} {meshes:6d} {merge:10.1f} {build:13.1f} {p50:13.1f} "
              f"{p99:13.1f}")
    print(f"\n{'robots':>6s} {'world':20s} {'real-time factor':>16s}")
    for n in (int(x) for x in a.robots.split(",")):
        for label, grid, scans in (("no map", None, False), ("flat", maps["flat"], False),
                                   ("flat + 5 Hz scans", maps["flat"], True)):
            rtf = real_time_factor(n, grid, scans, a.seconds)
            print(f"{n:6d} {label:20s} {rtf:16.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
