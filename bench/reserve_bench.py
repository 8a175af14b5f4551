"""The reserve's cost in time beside its effect on limit violations and tracking errors.

For each reserve (the share of the wheel speed and torque limits that plans leave to the
feedback, robot file ``[reserve]``) and each timing law, the paper's Cases I-III run through
the whole stack (router, planner, PyBullet simulator, monitor: ``twr demo``'s drive) and the
table gives the planned duration, its cost against no reserve, the monitor's limit violations
(samples over a full limit by more than 0.1 %), the largest tracking error and the final error.

    python bench/reserve_bench.py [--reserves 0:0,0.03:0.05,0.05:0.10] [--time-scale 1]
                                  [--modes paper,optimal] [--cases I II III]
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

from twr.planner import load_robot
from twr.planner.robot import default_robot_path
from twr.planner.scenario import CASES, run_scenario
from twr.services.tools.demo import DemoOptions, case_doc, run_cases
from twr.services.tools.loopback import endpoint, free_port


def robot_file_with(folder: Path, speed: float, torque: float) -> Path:
    """The default robot's file with another ``[reserve]``."""
    text = default_robot_path().read_text(encoding="utf-8")
    text = re.sub(r"(?m)^wheel_speed = .*$", f"wheel_speed = {speed!r}", text)
    text = re.sub(r"(?m)^wheel_torque = .*$", f"wheel_torque = {torque!r}", text)
    path = folder / f"burger_reserve_{speed:g}_{torque:g}.toml"
    path.write_text(text, encoding="utf-8")
    robot = load_robot(path)
    assert (robot.reserve.wheel_speed, robot.reserve.wheel_torque) == (speed, torque)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reserves", default="0:0,0.03:0.05,0.05:0.10", metavar="V:T,...",
                    help="reserves to compare, wheel speed : wheel torque shares (the first "
                    "is the baseline of the time cost)")
    ap.add_argument("--modes", default="paper,optimal")
    ap.add_argument("--cases", nargs="+", type=str.upper, choices=CASES, default=list(CASES))
    ap.add_argument("--time-scale", type=float, default=1.0)
    args = ap.parse_args(argv)
    reserves = [tuple(float(v) for v in item.split(":")) for item in args.reserves.split(",")]
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    rows = []
    with tempfile.TemporaryDirectory(prefix="twr-reserve-") as tmp:
        folder = Path(tmp)
        for speed, torque in reserves:
            path = robot_file_with(folder, speed, torque)
            robot = load_robot(path)
            for mode in modes:
                out = folder / f"run_{speed:g}_{torque:g}_{mode}"
                result = run_cases(DemoOptions(
                    cases=tuple(args.cases), out=str(out), listen=endpoint(free_port()),
                    time_scale=args.time_scale, mode=mode, robot_file=str(path)))
                for run in result.runs:
                    s = result.summaries.get(run.robot, {})
                    last = s.get("last_goal") or {}
                    planned = run_scenario(robot, case_doc(run.case, mode)).duration
                    rows.append({
                        "reserve": f"{100 * speed:g} / {100 * torque:g} %", "mode": mode,
                        "case": run.case, "T": planned, "violations": s.get("violations"),
                        "track": s.get("max_tracking_error_m"),
                        "final": last.get("final_pos_error_m"),
                        "outcome": last.get("outcome")})
    base = {(r["mode"], r["case"]): r["T"] for r in rows
            if r["reserve"] == rows[0]["reserve"]}
    head = (f"{'reserve v / tau':<16}{'mode':<9}{'case':<6}{'T plan [s]':>11}{'T / T(0)':>10}"
            f"{'violations':>11}{'max track [mm]':>15}{'final [mm]':>11}{'outcome':>9}")
    print(head)
    print("-" * len(head))
    for r in rows:
        ratio = r["T"] / base[(r["mode"], r["case"])]
        print(f"{r['reserve']:<16}{r['mode']:<9}{r['case']:<6}{r['T']:>11.3f}{ratio:>10.4f}"
              f"{_n(r['violations']):>11}{_mm(r['track']):>15}{_mm(r['final']):>11}"
              f"{str(r['outcome']):>9}")
    return 0


def _n(x: object) -> str:
    return "-" if x is None else str(x)


def _mm(x: float | None) -> str:
    return "-" if x is None else f"{1000 * x:.2f}"


if __name__ == "__main__":
    sys.exit(main())
