"""Navigation through the wire, with real processes: N seeded worlds (planner/worlds.py:
clutter, corridors, a closed door, exploration without a prior), each driven by a fresh
stack (router, planner, simulator with the world's true map, navigator) from its start to
its goal (services/tools/navigate.py).

Per world: whether the goal was reached (the navigator's ``navigation_reached``, and the
final distance), the collisions (the simulator's counter in the states, and its
``collision`` events), the routes sent, the time to the goal (sim seconds from the goal to
the end) beside a robot that stops and turns in place at every way-point of the same routes
(the planner's timing of each leg from rest to rest, ``stop_and_turn_time``), the
navigator's routing time per route and the planner's planning time per plan.

    python bench/navigate_bench.py [--worlds 30] [--kinds clutter,corridors,door,explore]
        [--seed 0] [--time-scale 3] [--timeout 120] [--plots out/navigate]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

from twr.planner.robot import load_robot
from twr.planner.timing_laws import MODES
from twr.planner.worlds import KINDS, make_world
from twr.services.tools.navigate import (
    WorldRun,
    drive_world,
    executed_waypoints,
    plot_run,
    stop_and_turn_time,
)

TOLERANCE = 0.1  # [m] the navigator's default


def _p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def row(run: WorldRun, robot, mode: str | None = None) -> dict:
    pts = executed_waypoints(run)
    base = stop_and_turn_time(pts, robot, mode=mode) if len(pts) >= 2 else math.nan
    route_ms = [float(r["routing_ms"]) for r in run.routes]
    plan_ms = [float(e["planning_time_ms"]) for e in run.of("plan_accepted", "planner")
               if e.get("planning_time_ms") is not None]
    t = run.duration if run.reached else None
    return {"world": run.world.name, "reached": run.reached and run.final_distance <= TOLERANCE,
            "dist": run.final_distance, "collisions": run.collisions, "routes": len(run.routes),
            "t_nav": t, "t_base": base, "route_ms": route_ms, "plan_ms": plan_ms,
            "error": (run.end or {}).get("error", {}).get("code") if run.end else "timeout",
            "wall": run.wall_s}


def _f(x: float | None, nd: int = 1) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{nd}f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=30)
    ap.add_argument("--kinds", default=",".join(KINDS), metavar="LIST")
    ap.add_argument("--seed", type=int, default=0, help="seed of the first world")
    ap.add_argument("--time-scale", type=float, default=3.0)
    ap.add_argument("--timeout", type=float, default=120.0, help="wall seconds per world")
    ap.add_argument("--plots", default=None, metavar="DIR", help="a PNG per world here")
    ap.add_argument("--mode", choices=MODES, default=None,
                    help="timing law of the navigator's routes (default: the planner's, paper)")
    a = ap.parse_args(argv)
    kinds = [k.strip() for k in a.kinds.split(",") if k.strip()]
    robot = load_robot()
    logs = Path(tempfile.mkdtemp(prefix="twr-navigate-bench-"))
    rows = []
    print(f"{'world':14s} {'reached':>7s} {'dist [m]':>8s} {'coll':>4s} {'routes':>6s} "
          f"{'T nav [s]':>9s} {'T stop-turn [s]':>15s} {'saved':>6s} {'route ms p50':>12s} "
          f"{'route ms max':>12s} {'plan ms p50':>11s} {'plan ms max':>11s}", flush=True)
    for k in range(a.worlds):
        world = make_world(kinds[k % len(kinds)], a.seed + k // len(kinds))
        run = drive_world(world, time_scale=a.time_scale, timeout=a.timeout,
                          log_dir=logs / world.name, mode=a.mode)
        r = row(run, robot, a.mode)
        rows.append(r)
        if a.plots:
            plot_run(run, Path(a.plots) / f"{world.name}.png")
        saved = (1.0 - r["t_nav"] / r["t_base"]) * 100 if r["t_nav"] else None
        print(f"{r['world']:14s} {'yes' if r['reached'] else 'NO':>7s} {_f(r['dist'], 3):>8s} "
              f"{r['collisions']:4d} {r['routes']:6d} {_f(r['t_nav']):>9s} "
              f"{_f(r['t_base']):>15s} {_f(saved):>5s}% {_f(_p(r['route_ms'], 50)):>12s} "
              f"{_f(max(r['route_ms'], default=math.nan)):>12s} "
              f"{_f(_p(r['plan_ms'], 50)):>11s} {_f(max(r['plan_ms'], default=math.nan)):>11s}"
              + ("" if r["reached"] else f"  ({r['error']}; logs {logs / world.name})"),
              flush=True)
    reached = [r for r in rows if r["reached"]]
    ratios = [r["t_nav"] / r["t_base"] for r in reached if r["t_base"] and r["t_nav"]]
    route_ms = [x for r in rows for x in r["route_ms"]]
    plan_ms = [x for r in rows for x in r["plan_ms"]]
    print(f"\nreached {len(reached)}/{len(rows)}, collisions {sum(r['collisions'] for r in rows)}"
          f", routes {sum(r['routes'] for r in rows)} "
          f"({sum(1 for r in rows if r['routes'] > 1)} worlds rerouted)")
    if ratios:
        print(f"time to goal / stop-and-turn: median {statistics.median(ratios):.3f}, "
              f"min {min(ratios):.3f}, max {max(ratios):.3f}")
    print(f"routing per route: p50 {_f(_p(route_ms, 50))} ms, p99 {_f(_p(route_ms, 99))} ms "
          f"({len(route_ms)} routes); planning per plan: p50 {_f(_p(plan_ms, 50))} ms, "
          f"p99 {_f(_p(plan_ms, 99))} ms ({len(plan_ms)} plans)")
    return 0 if len(reached) == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
