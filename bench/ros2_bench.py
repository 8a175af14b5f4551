"""The ROS 2 path: goal_pose -> first cmd_vel latency, cmd_vel period jitter, and the tracking
of Cases I-III on the TurtleBot3-like simulator beside the torque-mode simulator, in one run.

1. Latency and jitter: ``twr up --ros2``'s stack (router, planner, bridge, TurtleBot3-like
   simulator, monitor); a ROS 2 node of ours publishes a ``goal_pose`` 0.25 m ahead of the
   robot at rest (then back), and times its publication to the first non-zero ``cmd_vel`` it
   receives; the gaps between the ``cmd_vel`` samples while the robot drives give the jitter
   of the bridge's 20 Hz command loop.
2. Tracking: ``twr demo``'s drive of Cases I-III on the same robot file (turtlebot3_burger),
   through the bridge (ROS 2, the firmware's velocity loop) and in the torque-mode simulator
   (the planner's references, torque feed-forward); the monitor's tracking and final errors.

    python bench/ros2_bench.py [--goals 20] [--cases I II III] [--no-cases]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from twr.services.ros2.messages import ODOMETRY as ODOM
from twr.services.ros2.messages import POSE_STAMPED, TWIST, odometry_of, twist_of
from twr.services.ros2.node import RosNode
from twr.services.runtime.flags import make_config
from twr.services.tools.demo import DemoOptions, run_cases
from twr.services.tools.launcher import ROS2_ROBOT, ROS2_SERVICES, Stack, StackOptions
from twr.services.tools.loopback import endpoint, file_sink, free_port
from twr.services.wire import Keys, decode

PERIOD = 1.0 / 20.0  # [s] the bridge's cmd_vel period (its default --cmd-rate)


def latency_and_jitter(goals: int, folder: Path) -> tuple[list[float], list[float]]:
    """(goal_pose -> first non-zero cmd_vel [s] per goal, gaps between cmd_vel [s])."""
    opts = StackOptions(listen=[endpoint(free_port())], robots=1, multicast=False, ros2=True,
                        services=ROS2_SERVICES, robot_file=ROS2_ROBOT,
                        db=str(folder / "m.db"), ready_timeout=90.0)
    latencies: list[float] = []
    gaps: list[float] = []
    with Stack(opts, file_sink(folder / "logs")) as stack:
        conf = make_config(mode="client", connect=stack.endpoints, multicast=False)
        with zenoh.open(conf) as session, RosNode(session, "twr_bench", "/r1") as node:
            lock = threading.Lock()
            box: dict = {"sent": None, "first": None, "last": None, "pose": None, "moving": []}
            reached = threading.Event()

            def on_cmd(msg: object, info: object) -> None:
                v, w = twist_of(msg, TWIST)
                now = time.perf_counter()
                with lock:
                    if box["last"] is not None and (v or w or box["moving"]):
                        gaps.append(now - box["last"])
                    box["last"] = now
                    box["moving"] = [v, w] if (v or w) else []
                    if (v or w) and box["sent"] is not None and box["first"] is None:
                        box["first"] = now

            def on_odom(msg: object, info: object) -> None:
                o = odometry_of(msg)
                with lock:
                    box["pose"] = (o.x, o.y, o.yaw)

            def on_event(sample: zenoh.Sample) -> None:
                msg, _ = decode(sample.payload.to_bytes())
                if isinstance(msg, dict) and msg.get("type") == "goal_reached":
                    reached.set()

            node.subscription("cmd_vel", TWIST, on_cmd, lambda *a: None)
            node.subscription("odom", ODOM, on_odom, lambda *a: None)
            sub = session.declare_subscriber(Keys("r1").events, on_event)
            goal = node.publisher("goal_pose", POSE_STAMPED)
            deadline = time.monotonic() + 30.0
            while box["pose"] is None and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(1.0)
            for i in range(goals):
                with lock:
                    x, y, yaw = box["pose"]
                    box.update(sent=time.perf_counter(), first=None)
                    gaps_before = len(gaps)
                reached.clear()
                sign = 1.0 if i % 2 == 0 else -1.0  # there and back, facing the way
                heading = yaw if i % 2 == 0 else math.remainder(yaw + math.pi, 2 * math.pi)
                gx, gy = x + sign * 0.25 * math.cos(yaw), y + sign * 0.25 * math.sin(yaw)
                goal.publish(node.codec.pose_stamped(gx, gy, heading, time.time(), "odom"))
                if not reached.wait(30.0):
                    print(f"goal {i}: not reached", file=sys.stderr)
                time.sleep(0.8)  # the zero twists after the end, then at rest
                with lock:
                    if box["first"] is not None:
                        latencies.append(box["first"] - box["sent"])
                    del gaps[gaps_before:gaps_before + 1]  # the wait before the first one
            sub.undeclare()
    return latencies, gaps


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", type=int, default=20, help="goal_pose goals timed (default 20)")
    ap.add_argument("--cases", nargs="+", type=str.upper, default=["I", "II", "III"])
    ap.add_argument("--no-cases", action="store_true", help="skip the tracking comparison")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="twr-ros2-bench-") as tmp:
        folder = Path(tmp)
        lat, gaps = latency_and_jitter(args.goals, folder)
        rows = []
        if not args.no_cases:
            for ros2 in (True, False):
                result = run_cases(DemoOptions(
                    cases=tuple(args.cases), out=str(folder / f"cases_{ros2}"),
                    listen=endpoint(free_port()), robot_file=ROS2_ROBOT, ros2=ros2))
                for run in result.runs:
                    s = result.summaries.get(run.robot, {})
                    last = s.get("last_goal") or {}
                    rows.append(("TurtleBot3-like (ROS 2)" if ros2 else "torque mode",
                                 run.case, s.get("max_tracking_error_m"),
                                 last.get("final_pos_error_m"), s.get("violations"),
                                 last.get("outcome")))
    ms = [1e3 * v for v in lat]
    jit = [1e3 * (g - PERIOD) for g in gaps]
    print(f"{'what':<40}{'n':>6}{'p50':>10}{'p99':>10}{'max':>10}")
    print("-" * 76)
    print(f"{'goal_pose -> first cmd_vel [ms]':<40}{len(ms):>6}{pct(ms, 50):>10.2f}"
          f"{pct(ms, 99):>10.2f}{max(ms, default=math.nan):>10.2f}")
    print(f"{'cmd_vel period - 50 ms [ms]':<40}{len(jit):>6}{pct(jit, 50):>10.2f}"
          f"{pct(jit, 99):>10.2f}{max(jit, default=math.nan):>10.2f}")
    absj = [abs(v) for v in jit]
    print(f"{'|cmd_vel period - 50 ms| [ms]':<40}{len(absj):>6}{pct(absj, 50):>10.2f}"
          f"{pct(absj, 99):>10.2f}{max(absj, default=math.nan):>10.2f}")
    if rows:
        print()
        head = (f"{'simulator':<26}{'case':<6}{'max track [mm]':>15}{'final [mm]':>12}"
                f"{'violations':>12}{'outcome':>10}")
        print(head)
        print("-" * len(head))
        for sim, case, track, final, viol, outcome in rows:
            print(f"{sim:<26}{case:<6}{_mm(track):>15}{_mm(final):>12}"
                  f"{'-' if viol is None else viol:>12}{str(outcome):>10}")
    return 0


def _mm(x: float | None) -> str:
    return "-" if x is None else f"{1000 * x:.2f}"


if __name__ == "__main__":
    sys.exit(main())
