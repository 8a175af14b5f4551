"""Time cost of a wheel jerk limit (PlanOptions.wheel_jerk_max) on the paper's cases, in
both timing modes.

    python bench/jerk_bench.py [--runs 30]

Paper mode: the TVP's ramps become jerk-limited S-curves (planner/tvp.py plan_scurve).
Optimal mode: the curves keep a constant speed and the lines get jerk-limited ramps along the
speed-dependent torque bound (planner/jerk_ramps.py).  Each cell is the executed duration of
the scenario and its cost against the same mode without a limit; the last column block
compares optimal mode with paper mode at the same limit.  Also the p50 planning time of the
scenario (all its plan/replan calls) per mode and limit.
"""

from __future__ import annotations

import argparse
import statistics
from dataclasses import replace

from twr.planner import PlanOptions, load_robot
from twr.planner.scenario import load_case, run_scenario

JERKS = (None, 300.0, 100.0, 30.0)  # rad/s^3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=30,
                        help="timed runs of each scenario per mode and limit (default 30)")
    args = parser.parse_args(argv)
    robot = load_robot()
    head = "".join(f"{'j=' + ('none' if j is None else f'{j:g}'):>16}" for j in JERKS)
    print(f"{'case':<9}{'mode':<9}{head}")
    plan_ms: dict[tuple[str, float | None], list[float]] = {}
    for case in ("I", "II", "III"):
        doc = load_case(case)
        m = doc.get("options", {}).get("m", 3)
        rows = {}
        for mode in ("paper", "optimal"):
            base = PlanOptions(mode=mode, m=m)
            rows[mode] = []
            for j in JERKS:
                opts = replace(base, wheel_jerk_max=j)
                rows[mode].append(run_scenario(robot, doc, opts).duration)
                plan_ms.setdefault((mode, j), []).extend(
                    1e3 * run_scenario(robot, doc, opts).planning_time for _ in range(args.runs)
                )
            cells = "".join(f"{t:>9.3f} s{100 * (t / rows[mode][0] - 1):>+5.1f}%"
                            for t in rows[mode])
            print(f"Case {case:<4}{mode:<9}{cells}")
        ratio = "".join(f"{100 * (o / p - 1):>+15.1f}%"
                        for o, p in zip(rows["optimal"], rows["paper"], strict=True))
        print(f"{'':<9}{'opt/pap':<9}{ratio}")
    print()
    for mode in ("paper", "optimal"):
        cells = "".join(f"{statistics.median(plan_ms[(mode, j)]):>13.2f} ms" for j in JERKS)
        print(f"{'plan p50':<9}{mode:<9}{cells}")
    print("Wheel accelerations are continuous on lines and rotations under a jerk limit (and on")
    print("the constant-speed curves); at line-curve junctions they still jump (eq. 8's curves")
    print("have kappa' != 0 at their ends).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
