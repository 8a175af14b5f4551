"""Load and scale: a fleet of robots at real time, each with a new goal every 1-2 s.

Starts, with the launcher's ``Stack`` on 127.0.0.1 with multicast scouting off, a Python
Zenoh router, the planner, the monitor (SQLite in a temporary folder) and ``--sim-procs``
simulator processes (default 1, as ``twr up``) sharing the robots ``r1..rN`` (real time,
``--time-scale 1``); their output goes to one log file per process.  Then, for
``--seconds`` of wall time, every robot gets a random goal every 1-2 s (seeded; 1-3
way-points in a 2 m x 2 m square around the robot's own origin; about a third appended to
the current plan, the rest replace it), and the script measures:

* planning time: the planner core's ``planning_time_ms`` (``plan_accepted`` events) and the
  service's request-received -> plan-accepted time and received -> first reference time
  (the monitor's plan records, ``twr/*/metrics/plans``);
* deadline misses, from the simulator's state counters (docs/WIRE.md): ``late_refs``, the
  plans whose first reference message arrived after its ``t0`` had passed on the sim clock
  (its first samples were never applied at their time), and ``ref_gaps``, the control steps
  at which a plan was active but the timeline held no sample covering the step's time
  (the robot coasted on the last sample); plus ``watchdog`` events;
* state messages per robot per wall second as received here, and the simulators'
  real-time factor (sim seconds per wall second);
* CPU per process (``utime + stime`` from ``/proc/<pid>/stat`` over the run, in % of one core;
  the planner's document worker process on a line of its own).

The same run is made with one robot first (the baseline) and the two are printed side by
side with their ratio.  Everything stops by itself; only the processes started here are
stopped, by PID.

    python bench/fleet.py                 # 20 robots, 60 s (+ 1-robot baseline)
    python bench/fleet.py --quick         # 5 robots, 10 s
    python bench/fleet.py --robots 20 --seconds 30 --sim-procs 1 --no-baseline
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import json
import os
import random
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from twr.services import wire
from twr.services.tools.launcher import Stack, StackOptions
from twr.services.tools.loopback import client_config, endpoint, file_sink, free_port, wait_for

CLK_TCK = os.sysconf("SC_CLK_TCK")
AREA = 1.0  # goals lie in [-AREA, AREA]^2 around each robot's origin [m]
MIN_STEP = 0.3  # [m] between consecutive way-points of a goal
APPEND_P = 1.0 / 3.0


# ---------------------------------------------------------------------------- helpers
def cpu_seconds(pid: int) -> float | None:
    """utime + stime of a process (all its threads) in seconds, None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # fields 14 and 15 of stat(5)


def cpu_with_children(pids: dict[str, int]) -> dict[str, float | None]:
    """cpu_seconds of each process, and as ``"<name> workers"`` that of its live child
    processes (the planner's document worker)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        ppid = int(text[text.rindex(")") + 2:].split()[1])
        children.setdefault(ppid, []).append(int(stat.parent.name))
    out: dict[str, float | None] = {}
    for name, pid in pids.items():
        out[name] = cpu_seconds(pid)
        if name != "bench" and children.get(pid):
            out[f"{name} workers"] = sum(cpu_seconds(c) or 0.0 for c in children[pid])
    return out


def machine_ticks() -> tuple[int, int, int]:
    """(busy, steal, total) clock ticks of all CPUs since boot (/proc/stat; busy excludes
    idle, iowait and steal: the time a virtual machine's host gave to others)."""
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return 0, 0, 0
    total = sum(fields[:8])
    return total - fields[3] - fields[4] - fields[7], fields[7], total


def pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def split(ids: list[str], parts: int) -> list[list[str]]:
    parts = max(1, min(parts, len(ids)))
    return [ids[i::parts] for i in range(parts)]


def random_goal(rng: random.Random, last: tuple[float, float]) -> list[list[float]]:
    """1-3 way-points in the square, each at least MIN_STEP from the one before."""
    points: list[list[float]] = []
    prev = last
    for _ in range(rng.choice((1, 1, 2, 3))):
        for _try in range(50):
            p = (rng.uniform(-AREA, AREA), rng.uniform(-AREA, AREA))
            if (p[0] - prev[0]) ** 2 + (p[1] - prev[1]) ** 2 >= MIN_STEP**2:
                break
        points.append([round(p[0], 4), round(p[1], 4)])
        prev = p
    return points


@dataclass
class Observer:
    """Subscriber callbacks of the bench: as little work as possible per state message."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    counting: bool = False
    state_count: dict[str, int] = field(default_factory=dict)
    first_state: dict[str, bytes] = field(default_factory=dict)
    last_state: dict[str, bytes] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    ref_seq: dict[str, int] = field(default_factory=dict)
    ref_lost: int = 0  # wheels/ref messages missing here (a jump in a robot's seq)
    ref_plans: dict[str, str] = field(default_factory=dict)
    ref_first_missed: int = 0  # plans whose first message (t0 == plan start) never came

    def on_ref(self, sample: zenoh.Sample) -> None:
        msg, _ = wire.decode(sample.payload.to_bytes())
        key = str(sample.key_expr)
        with self.lock:
            seq, last = msg.get("seq"), self.ref_seq.get(key)
            if self.counting and isinstance(seq, int) and last is not None and seq > last + 1:
                self.ref_lost += seq - last - 1
            if isinstance(seq, int):
                self.ref_seq[key] = seq
            plan = msg.get("plan_id")
            if plan != self.ref_plans.get(key):
                self.ref_plans[key] = plan
                if self.counting and seq is not None and last is not None and seq > last + 1:
                    self.ref_first_missed += 1

    def on_state(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        raw = sample.payload.to_bytes()
        with self.lock:
            self.last_state[key] = raw
            if self.counting:
                self.state_count[key] = self.state_count.get(key, 0) + 1
                self.first_state.setdefault(key, raw)

    def drain_states(self, sub: Any, stop: threading.Event) -> None:
        """Take the states from a ring channel every 20 ms (as the monitor does): a Python
        callback per state would cost this process, and the machine, more than counting."""
        while True:
            sample = sub.try_recv()
            while sample is not None:
                self.on_state(sample)
                sample = sub.try_recv()
            if stop.wait(0.02):
                return

    def on_event(self, sample: zenoh.Sample) -> None:
        try:
            msg, _ = wire.decode(sample.payload.to_bytes())
        except Exception:
            return
        if isinstance(msg, dict):
            msg["_wall_seen"] = time.time()
            with self.lock:
                self.events.append(msg)

    def start_counting(self) -> None:
        with self.lock:
            self.counting = True
            self.state_count.clear()
            self.first_state.clear()
            self.events.clear()

    def stop_counting(self) -> dict[str, Any]:
        """End of the window for states (events are taken later: :meth:`take_events`)."""
        with self.lock:
            self.counting = False
            return {"count": dict(self.state_count), "first": dict(self.first_state),
                    "last": dict(self.last_state)}

    def take_events(self) -> list[dict[str, Any]]:
        with self.lock:
            return list(self.events)


# ---------------------------------------------------------------------------- one run
@dataclass
class RunResult:
    robots: int
    seconds: float
    sim_procs: int
    goals_sent: int = 0
    accepted: int = 0
    rejected: int = 0
    errors: int = 0
    reached: int = 0
    watchdog: int = 0
    late_refs: int = 0
    late_max: float = 0.0  # [s] the largest lateness of a late plan start (any robot)
    ref_gaps: int = 0
    core_ms: list[float] = field(default_factory=list)
    service_ms: list[float] = field(default_factory=list)
    first_ref_ms: list[float] = field(default_factory=list)
    state_rate: list[float] = field(default_factory=list)
    rtf: list[float] = field(default_factory=list)
    cpu: dict[str, float] = field(default_factory=dict)
    machine_busy: float | None = None  # [% core] all CPUs, from /proc/stat
    machine_steal: float | None = None  # [% core] taken by the host (virtual machines)
    error_samples: list[str] = field(default_factory=list)
    late_starts: list[dict[str, Any]] = field(default_factory=list)  # late_start events
    gap_starts: list[dict[str, Any]] = field(default_factory=list)  # ref_gap events


def run_fleet(n: int, seconds: float, seed: int, sim_procs: int, log_dir: Path,
              planner_args: list[str], verbose: bool = True,
              check_refs: bool = False) -> RunResult:
    ep = endpoint(free_port())
    ids = [f"r{i}" for i in range(1, n + 1)]
    shards = split(ids, sim_procs)
    result = RunResult(robots=n, seconds=seconds, sim_procs=len(shards))
    obs = Observer()
    run_dir = log_dir / f"fleet-{n}"
    logs = file_sink(run_dir)
    # One Stack: the router, the planner, the monitor and the first simulator; one more
    # (on that router) per further simulator process.  Simulator k logs as simulator<k>.
    main = StackOptions(
        listen=[ep], multicast=False, robot_ids_list=shards[0], time_scale=1.0,
        db=str(run_dir / "metrics.db"),
        extra_args={"planner": ["--log-level", "WARNING", *planner_args]},
    )
    stacks = [(main, "simulator1")] + [
        (StackOptions(router=False, connect=[ep], multicast=False, services=("simulator",),
                      robot_ids_list=shard, time_scale=1.0), f"simulator{k + 1}")
        for k, shard in enumerate(shards[1:], start=1)
    ]
    with contextlib.ExitStack() as running:
        pids: dict[str, int] = {}
        for opts, sim_name in stacks:
            def sink(name: str, line: str, sim_name: str = sim_name) -> None:
                logs(sim_name if name == "simulator" else name, line)

            stack = running.enter_context(Stack(opts, sink))
            pids.update({sim_name if k == "simulator" else k: pid
                         for k, pid in stack.pids().items()})
        with zenoh.open(client_config(ep)) as session:
            state_sub = session.declare_subscriber("twr/*/state",
                                                   zenoh.handlers.RingChannel(16384))
            drain_stop = threading.Event()
            drainer = threading.Thread(target=obs.drain_states, args=(state_sub, drain_stop),
                                       daemon=True)
            drainer.start()
            subs = [state_sub, session.declare_subscriber("twr/*/events", obs.on_event)]
            if check_refs:
                subs.append(session.declare_subscriber("twr/*/wheels/ref", obs.on_ref))
            wait_for(lambda: len(obs.last_state) == n, 20.0, "states of every robot")
            time.sleep(1.0)  # the planner has seen every robot's state by now
            pids["bench"] = os.getpid()

            rngs = {rid: random.Random(f"{seed}-{rid}") for rid in ids}
            last_point = {rid: (0.0, 0.0) for rid in ids}
            t_start = time.monotonic()
            heap = [(t_start + rngs[r].uniform(0.0, 1.0), r) for r in ids]
            heapq.heapify(heap)
            pubs = {r: session.declare_publisher(f"twr/{r}/waypoints") for r in ids}
            cpu0 = cpu_with_children(pids)
            ticks0 = machine_ticks()
            wall0 = time.monotonic()
            obs.start_counting()
            end = t_start + seconds
            while True:
                due, rid = heap[0]
                if due >= end:
                    break
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                heapq.heappop(heap)
                rng = rngs[rid]
                points = random_goal(rng, last_point[rid])
                goal: dict[str, Any] = {"points": points, "id": f"{rid}-{result.goals_sent}"}
                if rng.random() < APPEND_P:
                    goal["append"] = True
                pubs[rid].put(json.dumps(goal).encode(), encoding=zenoh.Encoding.APPLICATION_JSON)
                result.goals_sent += 1
                last_point[rid] = (points[-1][0], points[-1][1])
                heapq.heappush(heap, (due + rng.uniform(1.0, 2.0), rid))
            time.sleep(max(0.0, end - time.monotonic()))
            wall = time.monotonic() - wall0
            seen = obs.stop_counting()
            cpu1 = cpu_with_children(pids)
            ticks1 = machine_ticks()
            if ticks1[2] > ticks0[2]:
                cores = 100.0 * (os.cpu_count() or 1) / (ticks1[2] - ticks0[2])
                result.machine_busy = cores * (ticks1[0] - ticks0[0])
                result.machine_steal = cores * (ticks1[1] - ticks0[1])
            for name, b in cpu1.items():
                # A worker process is started at the first job, after cpu0 was read.
                a = cpu0.get(name, 0.0 if name.endswith(" workers") else None)
                if a is not None and b is not None:
                    result.cpu[name] = 100.0 * (b - a) / wall
            time.sleep(1.5)  # the answers to the last goals, the monitor's last records
            seen["events"] = obs.take_events()
            records = monitor_records(session)
            drain_stop.set()
            drainer.join(timeout=5.0)
            for sub in subs:
                sub.undeclare()
            for pub in pubs.values():
                pub.undeclare()

    accepted_ids: set[str] = set()
    accepted_ev: dict[str, dict[str, Any]] = {}
    for ev in seen["events"]:
        etype = ev.get("type")
        if etype == "late_start":
            result.late_starts.append(ev)
        if etype == "ref_gap":
            result.gap_starts.append(ev)
        if etype == "plan_accepted":
            result.accepted += 1
            accepted_ids.add(str(ev.get("plan_id")))
            accepted_ev[str(ev.get("plan_id"))] = ev
            if isinstance(ev.get("planning_time_ms"), int | float):
                result.core_ms.append(float(ev["planning_time_ms"]))
        elif etype == "plan_rejected":
            result.rejected += 1
            if len(result.error_samples) < 3:
                result.error_samples.append(json.dumps(ev.get("error")))
        elif etype == "error":
            result.errors += 1
            if len(result.error_samples) < 3:
                result.error_samples.append(json.dumps(ev.get("error")))
        elif etype == "goal_reached":
            result.reached += 1
        elif etype == "watchdog":
            result.watchdog += 1
    by_plan = {str(rec.get("plan_id")): rec for rec in records}
    if verbose:
        for ev in result.gap_starts[:10]:
            until = ev.get("covered_until")
            print(f"  ref gap: {ev.get('plan_id')} from sim t {float(ev.get('t', 0.0)):.3f} s "
                  f"(last sample valid until {_fmt(until, '.3f')} s, of "
                  f"{ev.get('last_plan_id')})", flush=True)
        for ev in result.late_starts[:10]:
            pid = str(ev.get("plan_id"))
            acc, rec = accepted_ev.get(pid, {}), by_plan.get(pid, {})
            print(f"  late start: {pid} {1e3 * float(ev.get('late_s', 0.0)):.1f} ms late "
                  f"(planning {_fmt(acc.get('planning_time_ms'), '.1f')} ms, received->"
                  f"accepted {_fmt(rec.get('planning_time_ms'), '.1f')} ms, ->first ref "
                  f"{_fmt(rec.get('total_latency_ms'), '.1f')} ms)", flush=True)
    for rec in records:
        if str(rec.get("plan_id")) not in accepted_ids:
            continue
        if isinstance(rec.get("planning_time_ms"), int | float):
            result.service_ms.append(float(rec["planning_time_ms"]))
        if isinstance(rec.get("total_latency_ms"), int | float):
            result.first_ref_ms.append(float(rec["total_latency_ms"]))
    for key, count in seen["count"].items():
        first, last = seen["first"].get(key), seen["last"].get(key)
        if first is None or last is None:
            continue
        m0, _ = wire.decode(first)
        m1, _ = wire.decode(last)
        span_wall = float(m1["wall"]) - float(m0["wall"])
        result.state_rate.append(count / wall)
        if span_wall > 0:
            result.rtf.append((float(m1["t"]) - float(m0["t"])) / span_wall)
        result.late_refs += int(m1.get("late_refs", 0)) - int(m0.get("late_refs", 0))
        if int(m1.get("late_refs", 0)) > int(m0.get("late_refs", 0)):
            result.late_max = max(result.late_max, float(m1.get("late_max", 0.0)))
        result.ref_gaps += int(m1.get("ref_gaps", 0)) - int(m0.get("ref_gaps", 0))
    if check_refs:
        print(f"  {n} robot(s): wheels/ref lost on the way to this process: {obs.ref_lost}, "
              f"of which first messages of a plan: {obs.ref_first_missed}", flush=True)
    if verbose:
        print(f"  {n} robot(s): {result.goals_sent} goals, {result.accepted} accepted, "
              f"{result.rejected} rejected, {result.errors} errors; logs in {run_dir}",
              flush=True)
    return result


def monitor_records(session: zenoh.Session) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for reply in session.get("twr/*/metrics/plans", timeout=10.0):
        if reply.ok is None:
            continue
        try:
            body, _ = wire.decode(reply.ok.payload.to_bytes())
        except Exception:
            continue
        if isinstance(body, dict):
            body = body.get("plans", [])
        if isinstance(body, list):
            out.extend(r for r in body if isinstance(r, dict))
    return out


# ---------------------------------------------------------------------------- report
def _fmt(v: float | None, spec: str = ".2f") -> str:
    return "-" if v is None else format(v, spec)


def report(runs: list[RunResult]) -> None:
    base = runs[0] if len(runs) > 1 else None
    last = runs[-1]
    head = [f"{r.robots} robot(s), {r.sim_procs} sim proc(s)" for r in runs]
    rows: list[tuple[str, list[float | None], str]] = [
        ("goals sent", [r.goals_sent for r in runs], "d"),
        ("plans accepted", [r.accepted for r in runs], "d"),
        ("plans rejected / errors", [r.rejected + r.errors for r in runs], "d"),
        ("goals reached", [r.reached for r in runs], "d"),
        ("planning core p50 [ms]", [pct(r.core_ms, 50) for r in runs], ".2f"),
        ("planning core p99 [ms]", [pct(r.core_ms, 99) for r in runs], ".2f"),
        ("received->accepted p50 [ms]", [pct(r.service_ms, 50) for r in runs], ".2f"),
        ("received->accepted p99 [ms]", [pct(r.service_ms, 99) for r in runs], ".2f"),
        ("received->first ref p50 [ms]", [pct(r.first_ref_ms, 50) for r in runs], ".2f"),
        ("received->first ref p99 [ms]", [pct(r.first_ref_ms, 99) for r in runs], ".2f"),
        ("late_refs (plans started late)", [r.late_refs for r in runs], "d"),
        ("  the latest of them [ms]", [1e3 * r.late_max for r in runs], ".1f"),
        ("ref_gaps (uncovered steps)", [r.ref_gaps for r in runs], "d"),
        ("watchdog events", [r.watchdog for r in runs], "d"),
        ("state rate/robot min [Hz]", [min(r.state_rate, default=None) for r in runs], ".1f"),
        ("state rate/robot mean [Hz]",
         [float(np.mean(r.state_rate)) if r.state_rate else None for r in runs], ".1f"),
        ("sim real-time factor min", [min(r.rtf, default=None) for r in runs], ".3f"),
    ]
    names = sorted({k for r in runs for k in r.cpu},
                   key=lambda k: (k.startswith("sim"), k))
    for name in names:
        rows.append((f"CPU {name} [% core]", [r.cpu.get(name) for r in runs], ".1f"))
    rows.append(("CPU total [% core]", [sum(r.cpu.values()) for r in runs], ".1f"))
    rows.append(("machine busy, all CPUs [% core]", [r.machine_busy for r in runs], ".1f"))
    rows.append(("machine steal (host) [% core]", [r.machine_steal for r in runs], ".1f"))
    width = 32
    line = f"{'':<{width}}" + "".join(f"{h:>28}" for h in head)
    if base is not None:
        line += f"{'ratio':>8}"
    print(line)
    for label, vals, spec in rows:
        cells = "".join(f"{_fmt(v, spec):>28}" for v in vals)
        ratio = ""
        if base is not None:
            a, b = vals[0], vals[-1]
            ratio = f"{b / a:8.2f}" if a and b is not None else f"{'-':>8}"
        print(f"{label:<{width}}{cells}{ratio}")
    misses = last.late_refs + last.ref_gaps + last.watchdog
    print(f"deadline misses at {last.robots} robots: {misses} "
          f"({'none' if misses == 0 else 'SOME'})")
    if base is not None:
        for label, a, b in (("core", pct(base.core_ms, 99), pct(last.core_ms, 99)),
                            ("received->accepted", pct(base.service_ms, 99),
                             pct(last.service_ms, 99))):
            if a and b is not None:
                verdict = "within" if b <= 3.0 * a else "NOT within"
                print(f"planning p99 ({label}): {b:.2f} ms vs {a:.2f} ms at 1 robot = "
                      f"{b / a:.2f}x, {verdict} 3x")
    for r in runs:
        for text in r.error_samples:
            print(f"  sample error at {r.robots} robot(s): {text}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--quick", action="store_true", help="smoke test: --robots 5 --seconds 10")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--sim-procs", type=int, default=1, metavar="K",
                    help="simulator processes sharing the robots (default 1, as twr up)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the 1-robot run")
    ap.add_argument("--planner-arg", action="append", default=[], metavar="ARG",
                    help="extra argument for the planner service (repeatable)")
    ap.add_argument("--json", metavar="PATH", help="also write the raw results as JSON")
    ap.add_argument("--check-refs", action="store_true",
                    help="also subscribe to every wheels/ref here and count lost messages")
    a = ap.parse_args(argv)
    if a.quick:
        a.robots, a.seconds = 5, 10.0
    if a.robots < 1 or a.seconds <= 0:
        ap.error("--robots must be >= 1 and --seconds > 0")
    sim_procs = max(1, a.sim_procs)
    log_dir = Path(tempfile.mkdtemp(prefix="twr-fleet-"))
    print(f"fleet bench: {a.robots} robots, {a.seconds:g} s at real time, seed {a.seed}, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}", flush=True)
    runs: list[RunResult] = []
    if not a.no_baseline and a.robots > 1:
        runs.append(run_fleet(1, a.seconds, a.seed, 1, log_dir, a.planner_arg))
    runs.append(run_fleet(a.robots, a.seconds, a.seed, sim_procs, log_dir, a.planner_arg,
                          check_refs=a.check_refs))
    report(runs)
    print("load average (1, 5, 15 min) at the end: "
          + ", ".join(f"{v:.2f}" for v in os.getloadavg())
          + f" on {os.cpu_count()} CPUs (other work on the machine skews every number)")
    if a.json:
        Path(a.json).write_text(json.dumps([r.__dict__ for r in runs], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
