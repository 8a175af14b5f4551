"""Time cost of a wheel jerk limit (PlanOptions.wheel_jerk_max) on the paper's cases.

    python bench/jerk_bench.py
"""

from __future__ import annotations

import json
from dataclasses import replace
from importlib import resources

from planner import PlanOptions, load_robot
from planner.scenario import run_scenario

JERKS = (None, 300.0, 100.0, 30.0)  # rad/s^3


def main() -> int:
    robot = load_robot()
    head = "".join(f"{'T, j=' + ('none' if j is None else f'{j:g}'):>14}" for j in JERKS)
    print(f"{'case':<9}{head}   (cost vs no limit)")
    for case in ("I", "II", "III"):
        doc = json.loads(
            (resources.files("services") / "scenarios" / f"case_{case}.json").read_text()
        )
        base = PlanOptions(m=doc.get("options", {}).get("m", 3))
        times = [run_scenario(robot, doc, replace(base, wheel_jerk_max=j)).duration
                 for j in JERKS]
        cells = "".join(f"{t:>9.3f} s{100 * (t / times[0] - 1):>+4.0f}%" for t in times)
        print(f"Case {case:<4}{cells}")
    print("wheel accelerations are continuous on lines and rotations under a jerk limit; at")
    print("line-curve junctions they still jump (eq. 8's curves have kappa' != 0 at their ends).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
