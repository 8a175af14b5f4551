"""``twr demo``: the main job.  Starts the router and the three services locally, drives the
paper's Cases I, II and III through the wire (one robot per case, each way-point sent at
its arrival time), prints a metrics table and writes plots.

    twr demo [--out out/demo] [--time-scale 1.0] [--listen tcp/127.0.0.1:7447]
             [--mode paper|optimal] [--robot-file FILE|NAME] [--ros2]

With ``--navigate`` it drives one seeded world instead (``--world door|clutter|corridors|
explore``, ``--seed``): the navigator (``twr up --navigate``) routes to the world's goal on the
map it builds from the laser, and the plot shows the map, the cells it discovered, its
routes and the path driven.

With ``--ros2`` the robots are TurtleBot3-like ROS 2 robots (``twr up --ros2``: the bridge and
the simulator's ROS 2 mode) and the way-points go out as a ROS user sends them: a
``nav_msgs/Path`` on ``/<robot>/goal_path`` with the way-points known so far (the bridge drops
those the robot has passed); the states come from the bridge (odometry and joint efforts).

Way-points go out exactly as a user would send them: a Zenoh get on
``twr/<robot>/plan`` with ``{"points": [...], "append": true}`` for the later ones.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from twr.planner import MODES, load_robot
from twr.planner.robot import robot_path
from twr.planner.saturation import time_average, wheel_ratios
from twr.planner.scenario import CASES, load_case, parse_scenario, run_scenario
from twr.planner.worlds import KINDS as WORLD_KINDS
from twr.services.ros2.messages import PATH
from twr.services.ros2.node import RosNode
from twr.services.runtime.flags import make_config
from twr.services.tools.launcher import (
    ROS2_ROBOT,
    ROS2_SERVICES,
    SERVICES,
    Stack,
    StackOptions,
)
from twr.services.wire import Keys, decode, encode


@dataclass
class CaseRun:
    """What one case did on the wire."""

    case: str
    robot: str
    doc: dict[str, Any]
    replies: list[dict[str, Any]] = field(default_factory=list)
    states: list[dict[str, Any]] = field(default_factory=list)
    reached: threading.Event = field(default_factory=threading.Event)
    t_first: float | None = None  # sim time of the first state after the first goal


@dataclass(frozen=True)
class DemoOptions:
    """What one demo run drives; the defaults are those of ``twr demo``."""

    cases: tuple[str, ...] = CASES
    out: str = "out/demo"
    listen: str = "tcp/127.0.0.1:7447"
    time_scale: float = 1.0
    timeout: float = 60.0  # [s] to wait for the goals to be reached
    mode: str | None = None  # the timing law of every goal (None: each scenario's own)
    robot_file: str | None = None  # the robot of every service (None: the default robot)
    ros2: bool = False  # ROS 2 robots through the bridge (twr up --ros2)

    def robot_name(self) -> str | None:
        """The robot file of the run (--ros2 runs the TurtleBot3 unless told otherwise)."""
        return self.robot_file or (ROS2_ROBOT if self.ros2 else None)


@dataclass
class DemoResult:
    runs: list[CaseRun]
    summaries: dict[str, dict[str, Any]]  # the monitor's summary per robot
    robot: Any  # RobotParams


def build_parser() -> argparse.ArgumentParser:
    d = DemoOptions()
    p = argparse.ArgumentParser(prog="twr demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", default=d.out, help="folder for the database and the plots")
    p.add_argument("--listen", default=d.listen, help="router endpoint")
    p.add_argument("--time-scale", type=float, default=d.time_scale,
                   help="simulated seconds per wall second (default 1: real time)")
    p.add_argument("--cases", nargs="+", type=str.upper, choices=CASES, default=list(d.cases))
    p.add_argument("--timeout", type=float, default=d.timeout, help="seconds to wait per run")
    p.add_argument("--mode", choices=MODES, default=d.mode,
                   help="timing law of every goal (default: each case's own, paper)")
    p.add_argument("--robot-file", default=d.robot_file, metavar="FILE|NAME",
                   help="robot of the planner, the simulator and the monitor (default: the "
                   "shipped burger)")
    p.add_argument("--ros2", action="store_true",
                   help="TurtleBot3-like ROS 2 robots through the bridge; goals as "
                   "nav_msgs/Path on /<robot>/goal_path (real time only)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    nav = p.add_argument_group("navigation (docs/NAVIGATOR.md)")
    nav.add_argument("--navigate", action="store_true",
                     help="instead of the cases: drive one seeded world (planner/worlds.py) "
                     "with the navigator and write <out>/navigate-<world>.png (the map, the "
                     "cells discovered, the routes, the path driven)")
    nav.add_argument("--world", default="door", choices=WORLD_KINDS,
                     help="the kind of world of --navigate (default door: a closed door)")
    nav.add_argument("--seed", type=int, default=0, help="the world's seed (default 0)")
    return p


def run_navigate(args: argparse.Namespace) -> int:
    """``twr demo --navigate``: one world through the wire, a line of results and a plot."""
    from twr.planner.worlds import make_world
    from twr.services.tools.navigate import drive_world, plot_run

    world = make_world(args.world, args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scale = args.time_scale if args.time_scale != DemoOptions.time_scale else 3.0
    print(f"world {world.name}: start {world.start}, goal ({world.goal[0]:.2f}, "
          f"{world.goal[1]:.2f}), prior map: {'yes' if world.prior is not None else 'none'}; "
          f"time scale {scale:g}", flush=True)
    run = drive_world(world, time_scale=scale, timeout=max(args.timeout, 120.0),
                      log_dir=out / f"navigate-{world.name}-logs",
                      robot_file=args.robot_file, mode=args.mode)
    for r in run.routes:
        print(f"  t={r['t']:6.2f} s route {r['route']} ({r['reason']}): {len(r['points'])} "
              f"way-points, {r['length']:.2f} m, routed in {r['routing_ms']:.1f} ms")
    end = run.end
    what = end["type"] if end else "no end (timed out)"
    if end and end["type"] == "navigation_failed":
        what += f": {end['error']['code']}: {end['error']['message']}"
    laws = sorted({str(e.get("mode_used")) for e in run.of("plan_accepted", "planner")})
    print(f"{what}; final distance {run.final_distance:.3f} m, collisions {run.collisions}, "
          f"time to goal {run.duration if run.duration is not None else float('nan'):.1f} s "
          f"(sim); timing law {', '.join(laws) or '-'}")
    if not args.no_plots:
        print(f"plot: {plot_run(run, out / f'navigate-{world.name}.png')}")
    return 0 if run.reached and run.collisions == 0 else 1


def options_from_args(args: argparse.Namespace) -> DemoOptions:
    return DemoOptions(cases=tuple(args.cases), out=args.out, listen=args.listen,
                       time_scale=args.time_scale, timeout=args.timeout, mode=args.mode,
                       robot_file=args.robot_file, ros2=args.ros2)


def case_doc(case: str, mode: str | None) -> dict[str, Any]:
    """A case's scenario, with every goal's timing law set to ``mode`` when one is given."""
    doc = load_case(case)
    if mode is not None:
        doc["options"] = {**(doc.get("options") or {}), "mode": mode}
    return doc


def _send(session: zenoh.Session, key: str, goal: dict[str, Any]) -> dict[str, Any]:
    for reply in session.get(key, payload=encode(goal), timeout=5.0):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes())[0]
        return {"error": decode(reply.err.payload.to_bytes())[0]}
    return {"error": {"code": "no_reply", "message": f"no planner answered on {key}"}}


def _drive(session: zenoh.Session, run: CaseRun, time_scale: float) -> None:
    """Send the case's way-points at their arrival times (scenario time = sim time)."""
    _, events, _ = parse_scenario(run.doc)
    options = run.doc.get("options") or {}  # goal fields, as the wire names them
    keys = Keys(run.robot)
    t_wall0 = time.monotonic()
    for i, (t_k, points) in enumerate(events):
        delay = t_wall0 + t_k / time_scale - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        goal = {"points": points.tolist(), "append": i > 0, **options}
        run.replies.append(_send(session, keys.plan, goal))


def _drive_ros2(node: RosNode, run: CaseRun) -> None:
    """Publish the case's way-points at their arrival times as a ROS user does: a Path with
    every way-point known so far, each pose facing along the path (so that the last pose's
    heading, which the bridge takes as the final heading, is the one the path arrives with)."""
    start, events, _ = parse_scenario(run.doc)
    pub = node.publisher("goal_path", PATH)
    known = [np.asarray(start.position, dtype=float)]
    t_wall0 = time.monotonic()
    time.sleep(0.3)  # the bridge and the router learn the new publisher
    for t_k, points in events:
        delay = t_wall0 + t_k - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        known += [np.asarray(p, dtype=float) for p in points]
        pts = np.array(known)
        yaws = np.arctan2(*(pts[1:] - pts[:-1])[:, ::-1].T)
        pub.publish(node.codec.path(pts[1:, 0], pts[1:, 1], yaws, time.time(), "odom"))


def measured_rbar_p(states: list[dict[str, Any]], qd_max: np.ndarray, tau_max: np.ndarray,
                    t_from: float, t_to: float) -> float:
    """eq. 25 from the simulator's measured wheel speeds and applied torques."""
    rows = [s for s in states if t_from <= s["t"] <= t_to]
    if len(rows) < 2:
        return math.nan
    t = np.array([s["t"] for s in rows])
    qd = np.array([s["qd"] for s in rows])
    # A robot without torque readings: R_tau unknown, R_p is R_v (as the monitor has it).
    tau = np.array([s["tau"] if s.get("tau") is not None else (0.0, 0.0) for s in rows])
    return float(time_average(t, wheel_ratios(qd, tau, qd_max, tau_max)[2]))


def run_cases(opts: DemoOptions) -> DemoResult:
    """Start the stack, drive the cases through the wire (one robot each), collect what the
    robots did and the monitor's summaries; the stack is stopped on return."""
    if opts.ros2 and opts.time_scale != 1.0:
        raise ValueError("--ros2 runs at real time only (ROS stamps are wall-clock times)")
    if opts.ros2 and opts.mode not in (None, "paper"):
        raise ValueError("--mode works without --ros2 only: a ROS goal carries no timing law "
                         "(the planner plans it with its defaults)")
    robot = load_robot(opts.robot_name())
    runs = [CaseRun(c, f"r{i + 1}", case_doc(c, opts.mode)) for i, c in enumerate(opts.cases)]
    by_robot = {r.robot: r for r in runs}
    name = opts.robot_name()
    stack_opts = StackOptions(
        listen=[opts.listen], robots=len(runs), db=str(Path(opts.out) / "twr-metrics.db"),
        multicast=False, time_scale=None if opts.ros2 else opts.time_scale,
        robot_file=None if name is None else str(robot_path(name)),
        ros2=opts.ros2, services=ROS2_SERVICES if opts.ros2 else SERVICES,
    )
    summaries: dict[str, dict[str, Any]] = {}
    with Stack(stack_opts) as stack:
        conf = make_config(mode="client", connect=stack.endpoints, multicast=False)
        with zenoh.open(conf) as session:

            def on_state(sample: zenoh.Sample) -> None:
                msg, _ = decode(sample.payload.to_bytes())
                run = by_robot.get(msg.get("robot"))
                if run is not None:
                    run.states.append(msg)

            def on_event(sample: zenoh.Sample) -> None:
                msg, _ = decode(sample.payload.to_bytes())
                run = by_robot.get(msg.get("robot"))
                if run is not None and opts.ros2:
                    # No reply to a ROS goal: the planner's acceptances and the bridge's
                    # refusals stand for them.
                    if msg.get("type") == "plan_accepted":
                        run.replies.append(msg)
                    elif msg.get("type") == "error" and msg.get("source") == "bridge":
                        run.replies.append({"error": msg.get("error")})
                if run is not None and msg.get("type") in ("goal_reached", "watchdog"):
                    last = run.replies[-1] if run.replies else {}
                    if msg.get("type") == "watchdog" or msg.get("plan_id") == last.get("plan_id"):
                        run.reached.set()

            subs = [session.declare_subscriber("twr/*/state", on_state),
                    session.declare_subscriber("twr/*/events", on_event)]
            nodes = [RosNode(session, "twr_demo", f"/{r.robot}") for r in runs] \
                if opts.ros2 else []
            threads = [threading.Thread(target=_drive_ros2, args=(nodes[i], r)) if opts.ros2
                       else threading.Thread(target=_drive, args=(session, r, opts.time_scale))
                       for i, r in enumerate(runs)]
            for th in threads:
                th.start()
            for th in threads:
                th.join()
            deadline = time.monotonic() + opts.timeout
            for r in runs:
                r.reached.wait(max(deadline - time.monotonic(), 0.1))
            time.sleep(1.5)  # let the monitor close its records
            for r in runs:
                for reply in session.get(Keys(r.robot).metrics, timeout=5.0):
                    if reply.ok is not None:
                        summaries[r.robot] = decode(reply.ok.payload.to_bytes())[0]
            for sub in subs:
                sub.undeclare()
            for node in nodes:
                node.close()
    return DemoResult(runs, summaries, robot)


def run_demo(opts: DemoOptions, plots: bool = True) -> int:
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    result = run_cases(opts)
    return report(result.runs, result.summaries, result.robot, out, plots=plots)


def report(runs: list[CaseRun], summaries: dict[str, dict[str, Any]], robot, out: Path,
           plots: bool) -> int:
    qd_max = np.array(robot.wheel_speed_max)
    tau_max = np.array(robot.wheel_torque_max)
    header = (f"{'case':<5}{'robot':<6}{'plans':>6}{'plan ms p50':>12}{'plan ms max':>12}"
              f"{'T plan [s]':>11}{'Rbar_p plan':>12}{'Rbar_p meas':>12}{'paper':>7}"
              f"{'max R_tau':>10}{'track err max':>14}{'final err':>10}{'outcome':>10}")
    print("\n" + header)
    print("-" * len(header))
    failures = 0
    offline = {}
    for r in runs:
        traj = run_scenario(robot, r.doc)
        offline[r.case] = traj
        errors = [x["error"] for x in r.replies if "error" in x]
        s = summaries.get(r.robot, {})
        last = s.get("last_goal") or {}
        accepted = [x for x in r.replies if "plan_id" in x]
        t_from = accepted[0]["t0"] if accepted else 0.0
        rbar_meas = measured_rbar_p(r.states, qd_max, tau_max, t_from, t_from + traj.duration)
        pt = s.get("planning_time_ms") or {}
        outcome = last.get("outcome") or ("rejected" if errors else "?")
        if errors or outcome != "reached":
            failures += 1
        print(f"{r.case:<5}{r.robot:<6}{s.get('plans', 0):>6}{_f(pt.get('p50'), 3):>12}"
              f"{_f(pt.get('max'), 3):>12}{traj.duration:>11.2f}"
              f"{_pct(traj.metrics().rbar_p):>12}{_pct(rbar_meas):>12}"
              f"{_pct(r.doc.get('paper', {}).get('rbar_p')):>7}{_f(s.get('max_R_tau'), 3):>10}"
              f"{_mm(s.get('max_tracking_error_m')):>14}{_mm(last.get('final_pos_error_m')):>10}"
              f"{outcome:>10}")
        for e in errors:
            print(f"      error: {e.get('code')}: {e.get('message')}")
    print("\nRbar_p plan: the planner's own (eq. 25, planned); meas: from the simulator's "
          "measured wheel speeds and applied torques; paper: Kim 2020, Sec. V (its robot and "
          "way-point coordinates are not published: ours differ).")
    if plots:
        from twr.services.tools.plot import plot_rp_comparison, plot_trajectory

        for r in runs:
            fig = plot_trajectory(offline[r.case], None, title=f"Case {r.case} (planned)")
            if r.states:
                ax = fig.axes[0]
                pose = np.array([s["pose"] for s in r.states])
                ax.plot(pose[:, 0], pose[:, 1], "r--", lw=1.0, label="simulated")
                ax.legend(loc="best", fontsize=7)
            path = out / f"case_{r.case}.png"
            fig.savefig(path, dpi=110)
            print(f"wrote {path}")
        plot_rp_comparison({f"Case {c}": t for c, t in offline.items()}, out / "rp.png")
        print(f"wrote {out / 'rp.png'}")
    return 0 if failures == 0 else 1


def _f(x: Any, nd: int) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def _pct(x: Any) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"


def _mm(x: Any) -> str:
    return "-" if x is None else f"{1000 * x:.1f} mm"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.navigate:
        return run_navigate(args)
    try:
        return run_demo(options_from_args(args), plots=not args.no_plots)
    except ValueError as exc:
        parser.error(str(exc))
        return 2


if __name__ == "__main__":
    sys.exit(main())
