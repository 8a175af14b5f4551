"""Driving one navigation world through the wire with real processes (``twr demo
--navigate``, bench/navigate_bench.py): the router, the planner, the simulator with the
world's true map (``--map``) and the navigator; the world's prior map put on
``twr/<robot>/map`` (the planner and the navigator take it), then the goal on
``twr/<robot>/goal``; the states, the events and the navigator's map view recorded until
the navigation ends (and written to ``events.json`` and ``states.json``, every sixth
state, in the log folder).

Also here: the baseline of the bench, a robot that stops and turns in place at every
way-point of the same routes (:func:`stop_and_turn_time`: the planner's own timing of each
line from rest to rest, and of each rotation in place, with the same robot), and the plot
(:func:`plot_run`: the true map, the cells the navigator discovered, its routes and the path
the robot drove).
"""

from __future__ import annotations

import contextlib
import json
import math
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from twr.planner.api import Planner
from twr.planner.map_file import save_map
from twr.planner.occupancy import OccupancyGrid
from twr.planner.options import PlanOptions, StartState
from twr.planner.robot import RobotParams
from twr.planner.waypoints import merge_repeated
from twr.planner.worlds import World
from twr.services.tools.launcher import Stack, StackOptions
from twr.services.tools.loopback import client_config, endpoint, file_sink, free_port, wait_for
from twr.services.wire import MSGPACK, Keys, decode, encode
from twr.services.wire.maps import decode_map, map_message

__all__ = ["WorldRun", "drive_world", "executed_waypoints", "plot_run", "stop_and_turn_time"]

END_EVENTS = ("navigation_reached", "navigation_failed")


@dataclass
class WorldRun:
    """What one world's navigation did on the wire."""

    world: World
    states: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    seen: OccupancyGrid | None = None  # the navigator's last map view
    wall_s: float = 0.0  # wall seconds from the goal to the end
    log_dir: str = ""

    def of(self, etype: str, source: str | None = None) -> list[dict[str, Any]]:
        return [e for e in self.events if e.get("type") == etype
                and (source is None or e.get("source") == source)]

    @property
    def end(self) -> dict[str, Any] | None:
        ends = [e for e in self.events if e.get("type") in END_EVENTS]
        return ends[0] if ends else None

    @property
    def reached(self) -> bool:
        end = self.end
        return end is not None and end["type"] == "navigation_reached"

    @property
    def routes(self) -> list[dict[str, Any]]:
        return self.of("route_planned", "navigator")

    @property
    def collisions(self) -> int:
        counted = max((int(s.get("collisions") or 0) for s in self.states), default=0)
        return max(counted, len(self.of("collision")))

    @property
    def final_distance(self) -> float:
        if not self.states:
            return math.inf
        x, y = self.states[-1]["pose"][:2]
        return math.hypot(x - self.world.goal[0], y - self.world.goal[1])

    @property
    def duration(self) -> float | None:
        """Sim seconds from the goal to the end of the navigation."""
        started = self.of("navigation_started")
        end = self.end
        if not started or end is None or end.get("t") is None or started[0].get("t") is None:
            return None
        return float(end["t"]) - float(started[0]["t"])


def drive_world(world: World, *, time_scale: float = 3.0, timeout: float = 120.0,
                log_dir: str | Path | None = None, extent: float = 12.0,
                robot_file: str | None = None, mode: str | None = None) -> WorldRun:
    """Start the stack on the world, navigate to its goal, return the record (module doc)."""
    folder = Path(log_dir or tempfile.mkdtemp(prefix=f"twr-nav-{world.name}-"))
    folder.mkdir(parents=True, exist_ok=True)
    ep = endpoint(free_port())
    opts = StackOptions(listen=[ep], multicast=False, robots=1, time_scale=time_scale,
                        services=("planner", "simulator", "navigator"),
                        map_file=str(save_map(world.truth, folder / f"{world.name}.yaml")),
                        robot_file=robot_file, ready_timeout=90.0,
                        extra_args={"navigator": ["--publish-map", "0.5",
                                                  "--extent", repr(extent),
                                                  *(["--timing-law", mode] if mode else [])]})
    run = WorldRun(world, log_dir=str(folder))
    lock = threading.Lock()
    keys = Keys("r1")

    def on_state(sample: zenoh.Sample) -> None:
        msg, _ = decode(sample.payload.to_bytes())
        with lock:
            run.states.append({k: msg.get(k) for k in ("t", "pose", "v", "collisions",
                                                       "status")})

    def on_event(sample: zenoh.Sample) -> None:
        msg, _ = decode(sample.payload.to_bytes())
        if isinstance(msg, dict):
            with lock:
                run.events.append(msg)

    def on_map(sample: zenoh.Sample) -> None:
        grid, _, _ = decode_map(sample.payload.to_bytes())
        with lock:
            run.seen = grid

    def has(etype: str, source: str | None = None) -> bool:
        with lock:
            return bool(run.of(etype, source))

    with Stack(opts, file_sink(folder)), zenoh.open(client_config(ep)) as session:
        subs = [session.declare_subscriber(keys.state, on_state),
                session.declare_subscriber(keys.events, on_event),
                session.declare_subscriber(keys.navigator_map, on_map)]
        wait_for(lambda: bool(run.states), 60.0, "a state of r1")
        if world.prior is not None:
            session.put(keys.map, encode(map_message(world.prior), MSGPACK))
            wait_for(lambda: has("navigator_map", "navigator"), 30.0, "the navigator's map")
            wait_for(lambda: has("map_accepted"), 30.0, "the planner's map")
        start = time.monotonic()
        session.put(keys.goal, encode({"x": world.goal[0], "y": world.goal[1],
                                       "id": world.name}))
        with contextlib.suppress(TimeoutError):  # the record says it did not end
            wait_for(lambda: any(has(e) for e in END_EVENTS), timeout, "the navigation's end")
        run.wall_s = time.monotonic() - start
        time.sleep(0.6)  # the last map view
        for sub in subs:
            sub.undeclare()
    with lock:  # the record beside the processes' logs, for a look afterwards
        (folder / "events.json").write_text(json.dumps(run.events, default=str))
        (folder / "states.json").write_text(json.dumps(run.states[::6], default=str))
    return run


def executed_waypoints(run: WorldRun) -> np.ndarray:
    """The way-points the robot followed: each route up to where the next one started (the
    robot's position then), the last one whole."""
    routes = run.routes
    chain: list[np.ndarray] = []
    for k, r in enumerate(routes):
        poly = np.array([r["start"], *r["points"]], dtype=float)
        if k + 1 < len(routes):
            nxt = np.array(routes[k + 1]["start"], dtype=float)
            d = [_distance_to_segment(nxt, poly[i], poly[i + 1]) for i in range(len(poly) - 1)]
            poly = poly[:int(np.argmin(d)) + 1]
        chain.append(poly)
    if not chain:
        return np.zeros((0, 2))
    return merge_repeated(np.vstack(chain))


def _distance_to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    den = float(ab @ ab)
    s = 0.0 if den == 0.0 else min(1.0, max(0.0, float((p - a) @ ab) / den))
    return float(np.hypot(*(a + s * ab - p)))


def stop_and_turn_time(points: np.ndarray, robot: RobotParams, heading: float = 0.0,
                       mode: str | None = None) -> float:
    """Seconds to drive ``points`` stopping at every way-point and turning there in place
    (from rest facing ``heading`` at the first point): each leg planned by the planner from
    rest, facing the leg before's heading (it rotates in place first), to rest, with the
    timing law ``mode`` (None: PlanOptions' default)."""
    planner = Planner(robot)
    opts = PlanOptions(mode=mode) if mode else PlanOptions()
    total = 0.0
    for a, b in zip(points[:-1], points[1:], strict=True):
        if math.hypot(*(b - a)) < 1e-3:
            continue
        traj = planner.plan(StartState((float(a[0]), float(a[1])), heading, 0.0),
                            [[float(b[0]), float(b[1])]], opts)
        total += float(traj.duration)
        heading = math.atan2(b[1] - a[1], b[0] - a[0])
    return total


def plot_run(run: WorldRun, path: str | Path) -> Path:
    """A PNG of the world: the true map (grey), the cells the navigator saw (tinted), its
    routes (thin, the last one bold) and the robot's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    world = run.world
    truth = world.truth
    x0, y0, _ = truth.origin
    ext = (x0, x0 + truth.width * truth.resolution, y0, y0 + truth.height * truth.resolution)
    fig, ax = plt.subplots(figsize=(9, 5.5))
    ax.imshow(np.where(truth.occupied, 0.55, 1.0), origin="lower", extent=ext, cmap="gray",
              vmin=0.0, vmax=1.0)
    if run.seen is not None:
        g = run.seen
        sx, sy, _ = g.origin
        sext = (sx, sx + g.width * g.resolution, sy, sy + g.height * g.resolution)
        rgba = np.zeros((g.height, g.width, 4))
        rgba[g.free] = (0.3, 0.6, 1.0, 0.18)
        rgba[g.occupied] = (0.8, 0.1, 0.1, 0.8)
        ax.imshow(rgba, origin="lower", extent=sext)
    routes = run.routes
    for k, r in enumerate(routes):
        poly = np.array([r["start"], *r["points"]])
        last = k == len(routes) - 1
        ax.plot(poly[:, 0], poly[:, 1], "-o" if last else "--", ms=3,
                lw=1.8 if last else 0.9, color="tab:orange" if last else "tab:purple",
                alpha=1.0 if last else 0.6,
                label="last route" if last else ("earlier routes" if k == 0 else None))
    if run.states:
        xy = np.array([s["pose"][:2] for s in run.states])
        ax.plot(xy[:, 0], xy[:, 1], color="tab:green", lw=1.5, label="driven")
    ax.plot(*world.start, "go", label="start")
    ax.plot(*world.goal, "r*", ms=12, label="goal")
    end = run.end
    ax.set_title(f"{world.name}: {end['type'] if end else 'no end'}, {len(routes)} routes, "
                 f"{run.collisions} collisions")
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper left", fontsize=7)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
