"""The planner service under load: goals per second on one planner process, ramped until the
p99 of received -> accepted breaks its bound.

The stack: router, one planner, one simulator hosting ``--robots`` robots at real time (the
monitor is left out: the planner is what is measured).  At each rate of the ramp, goals are
put on ``twr/r<k>/waypoints`` for ``--seconds`` (the robots in turn, each goal a short chain
near the origin), most of them while the robot follows its previous plan (a replan).  From
each plan's ``plan_accepted`` and ``first_reference`` events (the planner's own wall times,
docs/WIRE.md):

* received -> accepted: decode, plan, install (``wall_accepted - wall_received``);
* received -> first reference (``wall_first_ref - wall_received``), for robots that were
  moving (the plan replaces another: a replan from 20-200 ms ahead);
* goals accepted per second, refused, and goals that got no answer at all (the bench waits up
  to DRAIN_TIMEOUT for the queued ones), with the p99 of sent -> answer (``plan_accepted``
  follows the trajectory document, so a backlog of documents shows there first).

A rate is sustained when its p99 received -> accepted is within ``--bound-ms``, every goal
was answered and the p99 of sent -> answer is within ANSWER_BOUND.

    python bench/load_bench.py [--robots 10] [--rates 5,10,20,40,80] [--seconds 8]
                               [--bound-ms 20] [--mode paper|optimal]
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

from twr.services.runtime.flags import make_config
from twr.services.tools.launcher import Stack, StackOptions
from twr.services.tools.loopback import endpoint, file_sink, free_port
from twr.services.wire import Keys, decode, encode

DRAIN_TIMEOUT = 15.0  # [s] after the last goal of a rate, for the answers still queued
ANSWER_BOUND = 1.0  # [s] p99 of sent -> answer (plan_accepted comes after the document)


class Events:
    """plan_accepted / first_reference / error events by the goal's id."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.accepted: dict[str, dict] = {}
        self.first_ref: dict[str, dict] = {}  # by plan_id
        self.refused: dict[str, dict] = {}
        self.answered: dict[str, float] = {}  # goal id -> perf_counter() of its answer

    def __call__(self, sample: zenoh.Sample) -> None:
        msg, _ = decode(sample.payload.to_bytes())
        if not isinstance(msg, dict):
            return
        kind = msg.get("type")
        with self.lock:
            if kind in ("plan_accepted", "plan_rejected", "error") and msg.get("id"):
                self.answered.setdefault(msg["id"], time.perf_counter())
            if kind == "plan_accepted" and msg.get("id"):
                self.accepted[msg["id"]] = msg
            elif kind == "first_reference" and msg.get("plan_id"):
                self.first_ref[msg["plan_id"]] = msg
            elif kind in ("plan_rejected", "error") and msg.get("id"):
                self.refused[msg["id"]] = msg


def goal(rng: np.random.Generator, ident: str, mode: str) -> bytes:
    """A chain of 1-3 way-points within 1 m of the origin."""
    pts = rng.uniform(-1.0, 1.0, size=(int(rng.integers(1, 4)), 2)).round(3).tolist()
    return encode({"points": pts, "id": ident, "mode": mode})


def run_rate(session: zenoh.Session, events: Events, robots: list[str], rate: float,
             seconds: float, rng: np.random.Generator, mode: str, tag: str) -> dict:
    pubs = {r: session.declare_publisher(Keys(r).waypoints) for r in robots}
    ids: list[str] = []
    sent: dict[str, float] = {}
    n = max(1, int(rate * seconds))
    t0 = time.perf_counter()
    for i in range(n):
        delay = t0 + i / rate - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        robot = robots[i % len(robots)]
        ident = f"{tag}-{i}"
        ids.append(ident)
        sent[ident] = time.perf_counter()
        pubs[robot].put(goal(rng, ident, mode))
    # Every goal is answered (plan_accepted after its trajectory document, or refused): wait
    # for the backlog, so that "lost" counts only goals that got no answer at all.
    deadline = time.perf_counter() + DRAIN_TIMEOUT
    while time.perf_counter() < deadline:
        with events.lock:
            if all(i in events.answered for i in ids):
                break
        time.sleep(0.05)
    for p in pubs.values():
        p.undeclare()
    with events.lock:
        acc = [events.accepted[i] for i in ids if i in events.accepted]
        refused = sum(1 for i in ids if i in events.refused)
        refs = dict(events.first_ref)
        answer_ms = [1e3 * (events.answered[i] - sent[i]) for i in ids if i in events.answered]
    accept_ms, moving = [], []
    for a in acc:  # the planner's wall times travel in the first_reference event
        ref = refs.get(a["plan_id"])
        if not ref or not ref.get("wall_received"):
            continue
        accept_ms.append(1e3 * (ref["wall_accepted"] - ref["wall_received"]))
        if a.get("replaces") and ref.get("wall_first_ref"):
            moving.append(1e3 * (ref["wall_first_ref"] - ref["wall_received"]))
    return {"rate": rate, "sent": n, "accepted": len(acc), "refused": refused,
            "lost": n - len(acc) - refused, "per_s": len(acc) / seconds,
            "accept_p50": _p(accept_ms, 50), "accept_p99": _p(accept_ms, 99),
            "moving_n": len(moving), "moving_p50": _p(moving, 50), "moving_p99": _p(moving, 99),
            "answer_p99": _p(answer_ms, 99)}


def _p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--rates", default="5,10,20,40,80", help="goals per second, in order")
    ap.add_argument("--seconds", type=float, default=8.0, help="per rate")
    ap.add_argument("--bound-ms", type=float, default=20.0,
                    help="the p99 of received -> accepted that ends the ramp")
    ap.add_argument("--mode", choices=("paper", "optimal"), default="optimal")
    args = ap.parse_args(argv)
    rates = [float(r) for r in args.rates.split(",")]
    rng = np.random.default_rng(11)
    rows = []
    with tempfile.TemporaryDirectory(prefix="twr-load-") as tmp:
        opts = StackOptions(listen=[endpoint(free_port())], robots=args.robots,
                            services=("planner", "simulator"), multicast=False,
                            ready_timeout=120.0)
        with Stack(opts, file_sink(Path(tmp))) as stack:
            conf = make_config(mode="client", connect=stack.endpoints, multicast=False)
            with zenoh.open(conf) as session:
                events = Events()
                sub = session.declare_subscriber("twr/*/events", events)
                robots = opts.robot_ids()
                time.sleep(1.0)
                run_rate(session, events, robots, 5.0, 2.0, rng, args.mode, "warm")
                for k, rate in enumerate(rates):
                    row = run_rate(session, events, robots, rate, args.seconds, rng,
                                   args.mode, f"r{k}")
                    rows.append(row)
                    if row["accept_p99"] > args.bound_ms or row["lost"]:
                        break
                sub.undeclare()
    head = (f"{'goals/s':>8}{'sent':>6}{'accepted':>9}{'refused':>8}{'lost':>6}"
            f"{'accepted/s':>11}{'recv->acc p50':>14}{'p99 [ms]':>9}"
            f"{'moving n':>9}{'recv->1st ref p50':>18}{'p99 [ms]':>9}{'answer p99 [s]':>15}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['rate']:>8.0f}{r['sent']:>6}{r['accepted']:>9}{r['refused']:>8}"
              f"{r['lost']:>6}{r['per_s']:>11.1f}{r['accept_p50']:>14.2f}"
              f"{r['accept_p99']:>9.2f}{r['moving_n']:>9}{r['moving_p50']:>18.2f}"
              f"{r['moving_p99']:>9.2f}{r['answer_p99'] / 1e3:>15.2f}")
    ok = [r for r in rows if r["accept_p99"] <= args.bound_ms and not r["lost"]
          and r["answer_p99"] <= 1e3 * ANSWER_BOUND]
    best = max((r["per_s"] for r in ok), default=0.0)
    print(f"\nsustained with p99 received -> accepted <= {args.bound_ms:g} ms, every goal "
          f"answered, p99 within {ANSWER_BOUND:g} s: "
          f"{best:.1f} goals/s ({args.mode} mode, {args.robots} robots, one planner)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
