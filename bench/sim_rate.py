"""State rate and real-time factor of the simulator service with 1 and 10 robots.

Starts an in-process Zenoh router and ``python -m twr.simulator`` at ``--time-scale max``
(and at real time), subscribes to every robot's state for a few seconds and prints, per run,
the state messages per robot per wall second and the sim seconds per wall second.

    /work/venv/bin/python bench/sim_rate.py [--seconds 5] [--layout separate|shared]
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.procs import endpoint, free_port, proc_group, router_config, wait_for  # noqa: E402
from twr.services import wire  # noqa: E402


def measure(n: int, scale: str, seconds: float, layout: str) -> tuple[float, float]:
    ep = endpoint(free_port())
    lock = threading.Lock()
    seen: dict[str, list[tuple[float, float]]] = {}

    def on_state(sample: zenoh.Sample) -> None:
        msg, _ = wire.decode(sample.payload.to_bytes())
        with lock:
            seen.setdefault(msg["robot"], []).append((time.monotonic(), msg["t"]))

    with zenoh.open(router_config(ep)) as session, proc_group() as group:
        sub = session.declare_subscriber("twr/*/state", on_state)
        group.python("sim", "twr.simulator", "--robots", str(n), "--time-scale", scale,
                     "--layout", layout, "--connect", ep, "--no-multicast-scouting")
        wait_for(lambda: len(seen) == n, 30.0, "states of every robot")
        time.sleep(0.5)
        with lock:
            for v in seen.values():
                v.clear()
        time.sleep(seconds)
        with lock:
            runs = [list(v) for v in seen.values()]
        del sub
    rates = [(len(v) - 1) / (v[-1][0] - v[0][0]) for v in runs]
    rtf = [(v[-1][1] - v[0][1]) / (v[-1][0] - v[0][0]) for v in runs]
    return min(rates), min(rtf)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--layout", choices=["separate", "shared"], default="separate")
    a = ap.parse_args()
    for n in (1, 10):
        for scale in ("1", "max"):
            rate, rtf = measure(n, scale, a.seconds, a.layout)
            print(f"robots={n:2d} layout={a.layout} time_scale={scale:>3}: "
                  f"state {rate:7.1f} msg/s per robot (wall), real-time factor {rtf:6.2f}")


if __name__ == "__main__":
    main()
