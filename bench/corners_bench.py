"""How much time the per-corner r search saves (planner.corners), paper mode.

For the routes of Cases I-III (all way-points known at once) and seeded random chains,
prints the baseline duration (default r, reduced to meet the bound), the searched one and
the saving, for several deviation bounds.

    python bench/corners_bench.py [--chains 10]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from twr.planner import Planner, StartState, load_robot
from twr.planner.corners import plan_fastest_corners
from twr.planner.scenario import load_case


def routes(n_chains: int) -> list[tuple[str, list[list[float]]]]:
    out = []
    for case in ("I", "II", "III"):
        doc = load_case(case)
        out.append((f"Case {case}", [p for w in doc["waypoints"] for p in w["points"]]))
    rng = np.random.default_rng(7)
    for i in range(n_chains):
        pts, yaw, cur = [], 0.0, np.zeros(2)
        for j in range(int(rng.integers(2, 5))):
            if j:
                yaw += math.radians(rng.uniform(10, 170)) * rng.choice([-1, 1])
            cur = cur + rng.uniform(0.2, 2.0) * np.array([math.cos(yaw), math.sin(yaw)])
            pts.append(cur.tolist())
        out.append((f"chain {i}", pts))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chains", type=int, default=10)
    args = parser.parse_args(argv)
    planner = Planner(load_robot())
    print(f"{'route':<10}{'bound [m]':>10}{'T base [s]':>11}{'T best [s]':>11}{'saved':>8}"
          f"{'plans':>7}{'search ms':>10}")
    savings: dict[float, list[float]] = {}
    for name, pts in routes(args.chains):
        for bound in (0.02, 0.05, 0.1):
            t0 = time.perf_counter()
            c = plan_fastest_corners(planner, StartState(), pts, max_deviation=bound)
            ms = (time.perf_counter() - t0) * 1e3
            saved = c.time_saved / c.baseline.duration
            savings.setdefault(bound, []).append(saved)
            print(f"{name:<10}{bound:>10.2f}{c.baseline.duration:>11.3f}"
                  f"{c.trajectory.duration:>11.3f}{100 * saved:>7.1f}%{c.plans_tried:>7}"
                  f"{ms:>10.1f}")
    for bound, vals in savings.items():
        print(f"bound {bound:.2f} m: median saving {100 * np.median(vals):.1f} %, "
              f"max {100 * np.max(vals):.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
