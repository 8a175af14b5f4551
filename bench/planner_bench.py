"""Benchmark of the planner core: one Algorithm 1 replan for Case I (warm, in-process),
sampling a 5 s trajectory at 1 kHz and a streamed window's 80 samples (``sample`` and the
compiled ``wheel_references``).  Prints medians and p99 beside the paper's figure (the
window's: the ratio of the two).

    python bench/planner_bench.py [--runs 2000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from twr.planner import Planner, PlanOptions, StartState, load_robot
from twr.planner.scenario import load_case

PAPER_MS = 6.0  # Algorithm 1 for Case I, MATLAB R2016a, i7-6700 3.4 GHz (5 runs, std 0.45 ms)


def percentiles(samples: list[float]) -> tuple[float, float]:
    arr = np.asarray(samples) * 1e3
    return float(np.percentile(arr, 50)), float(np.percentile(arr, 99))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2000)
    args = parser.parse_args(argv)
    case = load_case("I")
    robot = load_robot()
    planner = Planner(robot)
    opts = PlanOptions(m=case["options"]["m"])
    first_pts = case["waypoints"][0]["points"]
    t_new = case["waypoints"][1]["t"]
    route = first_pts + case["waypoints"][1]["points"]
    current = planner.plan(StartState((0.0, 0.0), 0.0, 0.0), first_pts, opts)

    def replan() -> None:
        planner.replan(current, t_new, route, opts)

    def replan_new_corner() -> None:
        planner.curve_cache.clear()  # as if the corner had never been seen
        planner.replan(current, t_new, route, opts)

    def plan_from_rest() -> None:
        planner.curve_cache.clear()
        planner.plan(StartState((0.0, 0.0), 0.0, 0.0), route, opts)

    rows = []
    cases = (
        ("Algorithm 1 replan, Case I", replan),
        ("  same, corner not cached", replan_new_corner),
        ("plan from rest, Case I, not cached", plan_from_rest),
    )
    for name, fn in cases:
        for _ in range(50):
            fn()
        times = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        rows.append((name, *percentiles(times)))

    long = planner.plan(StartState(), [[0.6, 0.0], [0.6, 0.5], [0.1, 0.5]], opts)
    scale = 5.0 / long.duration
    t = np.arange(0.0, 5.0, 1e-3) / scale
    for _ in range(20):
        long.sample(t)
    times = []
    for _ in range(max(args.runs // 10, 50)):
        t0 = time.perf_counter()
        long.sample(t)
        times.append(time.perf_counter() - t0)
    rows.append((f"sample {len(t)} points ({long.duration:.1f} s traj.)", *percentiles(times)))
    # A streamed window (the service's default: 80 samples at 200 Hz) from mid-plan: what a
    # goal's first reference waits for, by sample() and by the compiled wheel_references().
    window = 0.4 * long.duration + np.arange(80) * 0.005
    for name, fn in (("window of 80 samples: sample()", long.sample),
                     ("  same: wheel_references()", long.wheel_references)):
        for _ in range(50):
            fn(window)
        times = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            fn(window)
            times.append(time.perf_counter() - t0)
        rows.append((name, *percentiles(times)))

    print(f"{'what':<42} {'p50 [ms]':>9} {'p99 [ms]':>9} {'paper/p50':>10}")
    for i, (name, p50, p99) in enumerate(rows):
        ratio = f"{PAPER_MS / p50:9.1f}x" if "Case I" in name or "corner" in name else ""
        if name.startswith("  same: wheel"):
            ratio = f"{rows[i - 1][1] / p50:9.1f}x"  # (against sample() of the same window)
        print(f"{name:<42} {p50:9.3f} {p99:9.3f} {ratio:>10}")
    print(f"paper: Algorithm 1 for Case I {PAPER_MS:.1f} ms (MATLAB R2016a, i7-6700 3.4 GHz)")
    print("goal: replan p50 <= 0.5 ms, p99 <= 2 ms.  'Cached': the corner's constant")
    print("pseudovelocity depends on (turn, r, m) only and is kept per Planner (replans of the")
    print("corner being approached hit it); 'not cached' computes eq. 24 from scratch.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
