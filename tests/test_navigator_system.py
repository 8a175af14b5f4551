"""The navigator with real processes on 127.0.0.1 (multicast off): the simulator's world has
a wall whose door on the way is closed; the navigator's prior map (put on ``twr/r1/map``, as
``twr map`` does; the planner takes it too) draws it open.  The navigator routes through
it, its laser shows the door closed, it routes round through the other door, and the robot
reaches the goal without touching anything."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from tests.procs import WireRecorder, client_config, endpoint, free_port, wait_for
from twr.planner.map_file import save_map
from twr.planner.worlds import make_world
from twr.services.tools.launcher import Stack, StackOptions
from twr.services.tools.loopback import file_sink
from twr.services.wire import MSGPACK, encode
from twr.services.wire.maps import map_message

pytestmark = pytest.mark.system

TIME_SCALE = 3.0


def test_a_closed_door_is_discovered_and_the_robot_goes_round(tmp_path: Path) -> None:
    world = make_world("door", 1)
    ep = endpoint(free_port())
    opts = StackOptions(listen=[ep], multicast=False, robots=1, time_scale=TIME_SCALE,
                        services=("planner", "simulator", "navigator"),
                        map_file=str(save_map(world.truth, tmp_path / "world.yaml")),
                        ready_timeout=60.0)
    with Stack(opts, file_sink(tmp_path)) as stack, zenoh.open(client_config(ep)) as session:
        rec = WireRecorder()
        rec.subscribe(session)
        assert "twr/r1/alive/navigator" in stack.alive_tokens()
        wait_for(lambda: rec.last_state("r1") is not None, 30.0, "a state of r1")
        session.put("twr/r1/map", encode(map_message(world.prior), MSGPACK))
        wait_for(lambda: rec.find_event(type="navigator_map", source="navigator"), 20.0,
                 "the navigator's map")
        wait_for(lambda: rec.find_event(type="map_accepted"), 20.0, "the planner's map")
        start = time.monotonic()
        gx, gy = world.goal
        session.put("twr/r1/goal", encode({"x": gx, "y": gy, "id": "door"}))
        done = lambda: rec.first(lambda e: e.get("type") in (  # noqa: E731
            "navigation_reached", "navigation_failed"))
        wait_for(done, 45.0, "the navigation's end")
        end = done()
        assert end["type"] == "navigation_reached", (end, stack_logs(tmp_path))
        took = time.monotonic() - start
        states = rec.states_since("r1", start)
        last = states[-1]
        assert math.hypot(last["pose"][0] - gx, last["pose"][1] - gy) <= 0.1
        assert last["collisions"] == 0 and not rec.find_events(type="collision")
        routes = rec.find_events(type="route_planned")
        reasons = [r["reason"] for r in routes]
        assert reasons[0] == "new" and "blocked" in reasons, reasons
        assert all(r["routing_ms"] > 0.0 for r in routes)
        # The first route goes through the closed door (near y = 0), the robot through the
        # open one: where its path crosses the wall, |y| > 1.
        wall_x = world.truth.to_world([[float(np.argmax(world.truth.occupied[40, 5:]) + 5),
                                        40.0]])[0][0]
        first = np.array([routes[0]["start"], *routes[0]["points"]])
        assert abs(np.interp(wall_x, first[:, 0], first[:, 1])) < 0.8
        xy = np.array([s["pose"][:2] for s in states])
        k = int(np.argmax(xy[:, 0] >= wall_x))
        assert abs(xy[k, 1]) > 1.0, xy[k]
        assert took < 45.0


def stack_logs(tmp: Path) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(tmp.glob("*.log")))


def test_demo_navigate_writes_a_plot(tmp_path: Path) -> None:
    """``twr demo --navigate --mode optimal``: one world (clutter, seed 1) driven through the
    wire with optimal-mode routes (the flag reaches the planner through the navigator), a
    line of results and a PNG."""
    import subprocess
    import sys

    from tests.procs import REPO

    # At 1.5x real time, not the demo's 3x: in a slow spell of a shared 2-core machine (one
    # CI run: routing and planning 7-15x slower than usual) a 3x world outran the stack, its
    # plans late by tenths of a simulated second, and the robot hit a box.
    out = subprocess.run([sys.executable, "-m", "twr.services.tools.cli", "demo", "--navigate",
                          "--world", "clutter", "--seed", "1", "--mode", "optimal",
                          "--time-scale", "1.5", "--out", str(tmp_path)],
                         cwd=REPO, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, (out.stdout[-3000:], out.stderr[-3000:])
    assert "navigation_reached; final distance" in out.stdout and "collisions 0" in out.stdout
    assert "timing law optimal\n" in out.stdout, out.stdout[-2000:]
    png = tmp_path / "navigate-clutter-1.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
