"""State rate and real-time factor of the simulator service with 1 and 10 robots.

Opens a Zenoh router in this process, starts ``python -m twr.simulator`` on it with the
launcher's ``Stack`` at real time and at ``--time-scale max``, subscribes to every robot's
state for a few seconds and prints, per run, the state messages per robot per wall second
and the sim seconds per wall second.  With ``--map FILE.yaml`` the simulator runs in that
world (obstacles, and a laser per robot publishing 5 Hz scans of sim time), as ``twr up
--map`` starts it; the row then also gives the scans per robot per wall second.

    python bench/sim_rate.py [--robots 1,10] [--seconds 5] [--layout separate|shared]
                             [--map FILE.yaml]
"""

from __future__ import annotations

import argparse
import threading
import time

import zenoh

from twr.services import wire
from twr.services.tools.launcher import Stack, StackOptions
from twr.services.tools.loopback import endpoint, free_port, router_config, wait_for

TIME_SCALES = {"1": 1.0, "max": 0.0}  # the simulator's --time-scale: 0 is as fast as it can


def measure(n: int, scale: str, seconds: float, layout: str, map_file: str | None = None
            ) -> tuple[float, float, float]:
    """(state rate, real-time factor, scan rate) of the slowest robot; rates per wall s."""
    ep = endpoint(free_port())
    lock = threading.Lock()
    seen: dict[str, list[tuple[float, float]]] = {}
    scans: dict[str, int] = {}

    def on_state(sample: zenoh.Sample) -> None:
        msg, _ = wire.decode(sample.payload.to_bytes())
        with lock:
            seen.setdefault(msg["robot"], []).append((time.monotonic(), msg["t"]))

    def on_scan(sample: zenoh.Sample) -> None:
        robot = wire.robot_of(str(sample.key_expr))
        with lock:
            scans[robot] = scans.get(robot, 0) + 1

    opts = StackOptions(router=False, connect=[ep], multicast=False, services=("simulator",),
                        robots=n, time_scale=TIME_SCALES[scale], map_file=map_file,
                        extra_args={"simulator": ["--layout", layout]})
    with zenoh.open(router_config(ep)) as session:
        subs = [session.declare_subscriber("twr/*/state", on_state),
                session.declare_subscriber("twr/*/scan", on_scan)]
        with Stack(opts, sink=lambda _name, _line: None):
            wait_for(lambda: len(seen) == n, 30.0, "states of every robot")
            time.sleep(0.5)
            with lock:
                for v in seen.values():
                    v.clear()
                scans.clear()
            start = time.monotonic()
            time.sleep(seconds)
            with lock:
                runs = [list(v) for v in seen.values()]
                counts = [scans.get(r, 0) for r in seen]
            wall = time.monotonic() - start
        for sub in subs:
            sub.undeclare()
    rates = [(len(v) - 1) / (v[-1][0] - v[0][0]) for v in runs]
    rtf = [(v[-1][1] - v[0][1]) / (v[-1][0] - v[0][0]) for v in runs]
    return min(rates), min(rtf), min(counts) / wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="1,10", metavar="LIST",
                    help="comma-separated robot counts, one pair of runs each (default 1,10)")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--layout", choices=["separate", "shared"], default="separate")
    ap.add_argument("--map", default=None, metavar="FILE.yaml",
                    help="the simulator's world: obstacles and 5 Hz scans (twr up --map)")
    a = ap.parse_args(argv)
    for n in (int(x) for x in a.robots.split(",")):
        for scale in TIME_SCALES:
            rate, rtf, scan_rate = measure(n, scale, a.seconds, a.layout, a.map)
            world = f", scans {scan_rate:7.1f} msg/s per robot (wall)" if a.map else ""
            print(f"robots={n:2d} layout={a.layout} time_scale={scale:>3}: "
                  f"state {rate:7.1f} msg/s per robot (wall), real-time factor {rtf:6.2f}"
                  f"{world}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
