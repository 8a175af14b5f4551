"""The simulated world with real processes on 127.0.0.1 (multicast off): the simulator loads
a map_server map file (``--map``, as ``twr up --map`` passes it), its laser scans arrive on
``twr/r1/scan`` at the scan rate and see the map's walls; a plan through a wall (the planner
has no map: it plans blind) drives the robot into it, which the event stream reports once,
the state counts and the monitor records with the plan, and ``twr metrics`` shows.  In ROS
mode the same world's scans are ``sensor_msgs/LaserScan`` on ``/r1/scan``, which the bridge
forwards to ``twr/r1/scan`` at the odometry's pose."""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from tests.procs import (
    NO_MULTICAST,
    REPO,
    WireRecorder,
    client_config,
    endpoint,
    free_port,
    get_json,
    wait_for,
)
from tests.test_maps import write_pgm, write_yaml
from twr.services.ros2.messages import LASER_SCAN, laser_scan_of
from twr.services.ros2.node import RosNode
from twr.services.tools.launcher import ROS2_ROBOT, Stack, StackOptions
from twr.services.tools.loopback import file_sink
from twr.services.wire.scans import Scan, decode_scan

pytestmark = pytest.mark.system

RES = 0.05
WALL_X = 1.0  # the face of the wall across the robot's way, 1 m ahead of its start
TIME_SCALE = 2.0


def room_file(tmp: Path) -> Path:
    """A 4 x 4 m room at 5 cm, the robot's start (0, 0) in its middle; a wall 10 cm thick
    across y in [-1, 1] with its face at x = 1.0; the room's walls 0.1 m thick at +-2 m."""
    px = np.full((80, 80), 254, dtype=np.uint8)  # white: free; row 0 is the top (y = 2)
    px[:2, :] = px[-2:, :] = px[:, :2] = px[:, -2:] = 0
    px[20:60, 60:62] = 0  # columns 60-61: x = -2 + 60 * 0.05 = 1.0 .. 1.1
    write_pgm(tmp / "room.pgm", px)
    return write_yaml(tmp / "room.yaml", "room.pgm", resolution=RES, origin=[-2.0, -2.0, 0.0])


class Scans:
    """The scans of a key, decoded, with their arrival (monotonic)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[float, Scan]] = []
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        scan = decode_scan(sample.payload.to_bytes())
        with self.lock:
            self.items.append((time.monotonic(), scan))

    def since(self, mono: float) -> list[tuple[float, Scan]]:
        with self.lock:
            return [x for x in self.items if x[0] >= mono]


def check_walls(scan: Scan) -> None:
    """The scan from the start (0, 0, 0) sees the wall ahead and the room's sides."""
    ranges = scan.ranges.astype(float)
    angles = scan.geometry.angles(len(ranges))
    ahead = ranges[np.argmin(np.abs(angles))]
    left = ranges[np.argmin(np.abs(angles - math.pi / 2))]
    assert abs(ahead - WALL_X) <= 2 * RES, ahead
    assert abs(left - 1.9) <= 2 * RES, left  # the room's inner face at y = 1.9
    assert np.isfinite(ranges).mean() > 0.95  # a closed room: almost every beam returns


def test_scans_see_the_walls_and_a_plan_through_a_wall_is_a_collision(tmp_path: Path) -> None:
    ep = endpoint(free_port())
    opts = StackOptions(listen=[ep], multicast=False, robots=1, time_scale=TIME_SCALE,
                        map_file=str(room_file(tmp_path)), db=str(tmp_path / "m.db"),
                        ready_timeout=60.0)
    with Stack(opts, file_sink(tmp_path)) as stack, zenoh.open(client_config(ep)) as session:
        rec = WireRecorder()
        rec.subscribe(session)
        scans = Scans(session, "twr/r1/scan")
        wait_for(lambda: rec.last_state("r1") is not None, 30.0, "a state of r1")
        start = time.monotonic()
        time.sleep(1.6)
        got = [s for _, s in scans.since(start)]
        wall = time.monotonic() - start
        assert "twr/r1/alive/simulator" in stack.alive_tokens()
        # 5 Hz of sim time, every scan 0.2 s after the one before; as many as the wall time
        # allows at this time scale (give or take one at each end).
        t = np.array([s.t for s in got])
        assert np.diff(t) == pytest.approx(0.2, abs=1e-9)
        assert abs(len(got) - 5.0 * TIME_SCALE * wall) <= 2.5, (len(got), wall)
        assert [s.seq for s in got] == list(range(got[0].seq, got[0].seq + len(got)))
        for s in got:
            assert s.pose == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
            check_walls(s)
        assert rec.last_state("r1")["collisions"] == 0

        # The planner has no map: it plans 2 m straight through the wall.
        mark = rec.mark()
        reply = get_json(session, "twr/r1/plan", {"points": [[2.0, 0.0]], "id": "blind"})
        assert "reply_err" not in reply, reply
        plan_id = reply["plan_id"]
        done = lambda: rec.first(lambda e: e.get("type") == "goal_reached"  # noqa: E731
                                 and e.get("plan_id") == plan_id)
        wait_for(done, 30.0, "the plan's end")
        hits = [e for e in rec.since(mark) if e.get("type") == "collision"]
        assert len(hits) == 1, hits  # pushed against the wall to the plan's end: one episode
        hit = hits[0]
        assert hit["source"] == "simulator" and hit["plan_id"] == plan_id and hit["count"] == 1
        assert hit["point"][0] == pytest.approx(WALL_X, abs=5e-3) and abs(hit["point"][1]) < 0.02
        assert WALL_X - 0.12 < hit["pose"][0] < WALL_X
        # Driven into it at speed: the states just before the contact (the event's own speed
        # is measured after the physics step of the impact, anywhere below that).
        before = [st["v"] for st in rec.states_since("r1", 0.0)
                  if hit["t"] - 0.2 <= st["t"] < hit["t"]]
        assert before and max(before) > 0.15, (before, hit["v"])
        assert 4.0 < hit["t"] - reply["t0"] < 7.0  # about 1 m into a 2 m plan
        end = rec.last_state("r1")
        assert end["collisions"] == 1 and end["pose"][0] < WALL_X  # stopped by the wall

        def record() -> dict[str, Any]:
            return get_json(session, f"twr/r1/metrics/plans/{plan_id}")

        wait_for(lambda: record().get("outcome") == "reached", 10.0, "the monitor's record")
        wait_for(lambda: record().get("collisions") == 1, 5.0, "the collision in the record")
        assert record()["final_pos_error_m"] > 0.8  # it never got there
        out = subprocess.run([sys.executable, "-m", "twr.services.tools.cli", "metrics",
                              "--robot", "r1", "--plans", "--connect", ep, *NO_MULTICAST],
                             cwd=REPO, capture_output=True, text=True, timeout=30)
        assert out.returncode == 0, out.stderr
        header, row = (line for line in out.stdout.splitlines()
                       if "collisions" in line or plan_id in line)
        cells = dict(zip(header.split(), row.split(), strict=False))
        assert cells["collisions"] == "1", out.stdout


def test_ros2_scans_through_the_bridge(tmp_path: Path) -> None:
    ep = endpoint(free_port())
    opts = StackOptions(listen=[ep], multicast=False, robots=1, ros2=True,
                        services=("bridge", "simulator"), robot_file=ROS2_ROBOT,
                        map_file=str(room_file(tmp_path)), db=str(tmp_path / "m.db"),
                        ready_timeout=60.0)
    with Stack(opts, file_sink(tmp_path)), zenoh.open(client_config(ep)) as session:
        ros: list[Any] = []
        with RosNode(session, "listener", "/r1") as node:
            node.subscription("scan", LASER_SCAN, lambda msg, _info: ros.append(msg),
                              lambda exc, key: ros.append(exc))
            scans = Scans(session, "twr/r1/scan")
            wait_for(lambda: len(scans.since(0.0)) >= 4, 30.0, "scans through the bridge")
            start = time.monotonic()
            time.sleep(1.2)
            got = [s for _, s in scans.since(start)]
            wall = time.monotonic() - start
        assert abs(len(got) - 5.0 * wall) <= 2.5, (len(got), wall)  # real time in ROS mode
        for s in got:
            assert s.frame_id == "base_scan" and s.robot == "r1"
            assert s.pose == pytest.approx((0.0, 0.0, 0.0), abs=2e-3)  # the odometry's
            check_walls(s)
        first = laser_scan_of(ros[0])  # the simulator's own LaserScan, as the bridge took it
        assert first.frame == "base_scan" and len(first.ranges) == 360
        assert abs(first.t - time.time()) < 30.0  # ROS time: the wall clock's
