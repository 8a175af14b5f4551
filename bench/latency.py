"""Latency of the planner service: way-point put -> first wheels/ref on the wire.

One run, one Python Zenoh router on 127.0.0.1 (in this process), the planner service as a
real process on it (``python -m twr.services.planner_service``, started by the launcher's
``Stack``) and an echo process (this file with ``--echo``) that re-publishes every
``bench/ping`` as ``bench/pong``.  Measured from this
process (the clock of the put and of the arriving sample is the same):

* ``bare put->sub round trip``: put ``bench/ping`` -> echo process -> ``bench/pong``, the
  same topology as goal -> planner -> reference without any work in between;
* ``goal -> first ref (idle)``: put ``twr/r1/waypoints`` on an idle robot (``plan``) -> the
  first ``twr/r1/wheels/ref`` of the new plan;
* ``goal -> first ref (moving)``: the same while the robot follows a plan (``replan``);
* ``in service``: ``wall_first_ref - wall_received`` from the trajectory messages (the
  planner's own decode + plan + first window), ``of which core``: the planner core's own
  ``planning_time`` (from ``plan_accepted``); the rest is the wire.

Usage::

    python bench/latency.py [--goals 200] [--interval 0.3] [--robot-file FILE]

Prints a small table (ms, p50 / p99 / max).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from twr.services.tools.launcher import Child, Stack, StackOptions
from twr.services.tools.loopback import (
    alive_tokens,
    client_config,
    endpoint,
    file_sink,
    free_port,
    router_config,
    wait_for,
)
from twr.services.wire import decode


# ---------------------------------------------------------------------------- echo process
def run_echo(ep: str) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with zenoh.open(client_config(ep)) as session:
        pub = session.declare_publisher("bench/pong")
        sub = session.declare_subscriber("bench/ping", lambda s: pub.put(s.payload))
        token = session.liveliness().declare_token("bench/alive/echo")
        stop.wait()
        token.undeclare()
        sub.undeclare()
    return 0


# ---------------------------------------------------------------------------- measurement
@dataclass
class Waiter:
    """Wakes the main thread when the awaited sample arrives; stamps its arrival."""

    cond: threading.Condition = field(default_factory=threading.Condition)
    arrived: float | None = None
    want: object = None
    seen_plans: set = field(default_factory=set)
    timings: dict[str, tuple[float, float]] = field(default_factory=dict)
    last_error: dict | None = None
    planning: dict[str, float] = field(default_factory=dict)
    arrived_wall: float | None = None
    arrived_plan: str | None = None

    def on_pong(self, sample: zenoh.Sample) -> None:
        t = time.perf_counter()
        with self.cond:
            if sample.payload.to_bytes() == self.want:
                self.arrived = t
                self.cond.notify_all()

    def on_ref(self, sample: zenoh.Sample) -> None:
        t = time.perf_counter()
        plan_id = decode(sample.payload.to_bytes())[0].get("plan_id")
        with self.cond:
            if plan_id not in self.seen_plans:
                self.seen_plans.add(plan_id)
                if self.want == "new-plan":
                    self.arrived, self.arrived_wall = t, time.time()
                    self.arrived_plan = plan_id
                    self.cond.notify_all()

    def on_traj(self, sample: zenoh.Sample) -> None:
        doc, _ = decode(sample.payload.to_bytes())  # msgpack, or JSON (--trajectory-format)
        timing = doc.get("timing") or {}
        if timing.get("wall_first_ref") and timing.get("wall_received"):
            self.timings[doc.get("plan_id")] = (timing["wall_received"],
                                                timing["wall_first_ref"])

    def on_event(self, sample: zenoh.Sample) -> None:
        event, _ = decode(sample.payload.to_bytes())
        if event.get("type") == "plan_accepted" and event.get("planning_time_ms") is not None:
            self.planning[event["plan_id"]] = event["planning_time_ms"] * 1e-3
        if "error" in event:
            with self.cond:
                self.last_error = event
                self.cond.notify_all()

    def arm(self, want: object) -> None:
        with self.cond:
            self.want, self.arrived, self.last_error = want, None, None

    def wait(self, timeout: float = 5.0) -> float:
        with self.cond:
            done = self.cond.wait_for(
                lambda: self.arrived is not None or self.last_error is not None, timeout)
            if self.arrived is None:
                raise TimeoutError(f"no reference: {self.last_error}" if done else
                                   f"no reply for {self.want!r} within {timeout} s")
            return float(self.arrived)


def state_stream(session: zenoh.Session, stop: threading.Event) -> None:
    """Robot r1 at rest at the origin, 100 Hz, sim time = wall time since start."""
    t_start, seq = time.time(), 0
    pub = session.declare_publisher("twr/r1/state",
                                    encoding=zenoh.Encoding("application/msgpack"))
    while not stop.wait(0.01):
        seq += 1
        wall = time.time()
        pub.put(msgpack.packb({
            "robot": "r1", "t": wall - t_start, "seq": seq, "pose": [0.0, 0.0, 0.0],
            "v": 0.0, "omega": 0.0, "qd": [0.0, 0.0], "tau": [0.0, 0.0],
            "qd_ref": [0.0, 0.0], "plan_id": None, "status": "idle", "wall": wall,
            "time_scale": 1.0,
        }))


def measure(session: zenoh.Session, w: Waiter, case: Case, goal: bytes, warm: bool) -> None:
    w.arm("new-plan")
    wall = time.time()
    t = time.perf_counter()
    session.put("twr/r1/waypoints", goal)
    try:
        arrived = w.wait()
    except TimeoutError as exc:
        case.lost.append(str(exc))
        return
    case.put_wall.append(wall)
    case.arrived_wall.append(float(w.arrived_wall or 0.0))
    case.plan_ids.append(w.arrived_plan)
    if not warm:
        case.total.append(arrived - t)


@dataclass
class Case:
    """Put -> first ref of one kind of goal, with the wall stamps to split it."""

    total: list[float] = field(default_factory=list)
    put_wall: list[float] = field(default_factory=list)
    arrived_wall: list[float] = field(default_factory=list)
    plan_ids: list[str | None] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)

    def split(self, timings: dict[str, tuple[float, float]], skip: int
              ) -> tuple[list[float], list[float], list[float]]:
        inbound: list[float] = []
        service: list[float] = []
        outbound: list[float] = []
        rows = list(zip(self.plan_ids, self.put_wall, self.arrived_wall, strict=True))
        for plan_id, put, arrived in rows[skip:]:
            if plan_id not in timings:
                continue
            received, first = timings[plan_id]
            inbound.append(received - put)
            service.append(first - received)
            outbound.append(arrived - first)
        return inbound, service, outbound


def stats(name: str, values_s: list[float]) -> str:
    a = np.asarray(values_s) * 1e3
    if not a.size:
        return f"| {name:<30} | {0:>4} | {'-':>7} | {'-':>7} | {'-':>7} |"
    return (f"| {name:<30} | {len(a):>4} | {np.percentile(a, 50):7.3f} | "
            f"{np.percentile(a, 99):7.3f} | {a.max():7.3f} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--goals", type=int, default=200, help="goals per case (default 200)")
    parser.add_argument("--interval", type=float, default=0.3,
                        help="seconds between goals to the moving robot (default 0.3, as the "
                        "paper's way-points)")
    parser.add_argument("--robot-file", default=None)
    parser.add_argument("--echo", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo:
        return run_echo(args.echo)

    ep = endpoint(free_port())
    logdir = Path(tempfile.mkdtemp(prefix="twr-bench-"))
    logs = file_sink(logdir)
    planner = StackOptions(router=False, connect=[ep], multicast=False, services=("planner",),
                           robot_file=args.robot_file,
                           extra_args={"planner": ["--log-level", "WARNING"]})
    stack = Stack(planner, logs)
    echo = Child("echo", [sys.executable, str(Path(__file__).resolve()), "--echo", ep])
    stop = threading.Event()
    w = Waiter()
    rows: list[str] = []
    cases: tuple[tuple[str, Case], ...] = ()
    with zenoh.open(router_config(ep)) as session:
        try:
            subs = [session.declare_subscriber("bench/pong", w.on_pong),
                    session.declare_subscriber("twr/r1/wheels/ref", w.on_ref),
                    session.declare_subscriber("twr/r1/trajectory", w.on_traj),
                    session.declare_subscriber("twr/r1/events", w.on_event)]
            feeder = threading.Thread(target=state_stream, args=(session, stop), daemon=True)
            feeder.start()
            echo.start(logs, dict(os.environ, PYTHONUNBUFFERED="1"), None)
            stack.start()
            wait_for(lambda: alive_tokens(session, "bench/alive/echo"), 20.0, "the echo",
                     poll=0.05)
            wait_for(lambda: alive_tokens(session, "twr/r1/alive/planner"), 20.0,
                     "the planner's token of r1 (it has seen r1's state)", poll=0.05)

            # bare round trip, same router, same payload size as a goal
            bare = []
            for i in range(args.goals + 20):
                payload = json.dumps({"points": [[1.0, 0.0]], "id": f"p{i}"}).encode()
                w.arm(payload)
                t = time.perf_counter()
                session.put("bench/ping", payload)
                arrived = w.wait()
                if i >= 20:  # warm-up
                    bare.append(arrived - t)
                time.sleep(0.005)

            # goals on an idle robot: a simulator token that disappears cancels the plan
            idle = Case()
            for i in range(args.goals + 5):
                token = session.liveliness().declare_token("twr/r1/alive/simulator")
                time.sleep(0.02)
                token.undeclare()
                time.sleep(0.05)  # the service drops the state; the feeder brings it back
                goal = json.dumps({"points": [[1.0, 0.1 * (i % 5)]], "id": f"i{i}"}).encode()
                measure(session, w, idle, goal, warm=i < 5)
            time.sleep(0.1)

            # goals while the robot follows a plan (replan every --interval s)
            moving = Case()
            for i in range(args.goals + 5):
                goal = json.dumps({"points": [[1.0 + 0.01 * (i % 7), 0.2 * (i % 3)]],
                                   "id": f"m{i}"}).encode()
                measure(session, w, moving, goal, warm=i < 5)
                time.sleep(args.interval)
            time.sleep(0.2)
            rows = [stats("bare put->sub round trip", bare)]
            cases = (("idle", idle), ("moving", moving))
            for name, case in cases:
                inbound, service, outbound = case.split(w.timings, 5)
                rows += [
                    stats(f"goal -> first ref ({name})", case.total),
                    stats("  put -> service callback", inbound),
                    stats("  in service: plan + 1st ref", service),
                    stats("    of which core (re)plan()",
                          [w.planning[p] for p in case.plan_ids[5:] if p in w.planning]),
                    stats("  ref put -> bench callback", outbound),
                ]
            for sub in subs:
                sub.undeclare()
        finally:
            stop.set()
            stack.stop()
            echo.terminate()
            echo.wait(time.monotonic() + 10.0)
    print(f"latency through one Python router on 127.0.0.1 (logs in {logdir})")
    print("| case                           |    n |  p50 ms |  p99 ms |  max ms |")
    print("|--------------------------------|------|---------|---------|---------|")
    for row in rows:
        print(row)
    for name, case in cases:
        if case.lost:
            print(f"{name}: {len(case.lost)} goals without a reference:")
            for line in case.lost:
                print(f"  {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
