"""The simulator service: PyBullet robots driven by ``wheels/ref``, publishing ``state``.

Per robot (docs/WIRE.md): subscribes ``{prefix}/{robot}/wheels/ref``, publishes
``{prefix}/{robot}/state`` (msgpack, >= --state-rate Hz of sim time) and watchdog / error
events on ``{prefix}/{robot}/events``, and holds the liveliness token
``{prefix}/{robot}/alive/simulator``.  With ``--map FILE.yaml`` (a map_server map) every
robot's world has the map's obstacles, contacts with them are ``collision`` events (and the
state's ``collisions`` count), and each robot's laser publishes ``{prefix}/{robot}/scan``
(:mod:`.obstacles`, :mod:`.contacts`, :mod:`.laser`).  With ``--ros2`` the robots are
TurtleBot3-like ROS 2 robots instead (:mod:`.ros2_robot`: cmd_vel in; odom, joint_states
and scan out).

    python -m twr.simulator --robots 2 --connect tcp/127.0.0.1:7447 --time-scale max
    python -m twr.simulator --map room.yaml --connect tcp/127.0.0.1:7447
    python -m twr.simulator --ros2 --robot-file turtlebot3_burger --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import zenoh

from twr.planner.errors import MapError, RobotParamsError
from twr.planner.map_file import load_map
from twr.planner.occupancy import OccupancyGrid
from twr.planner.robot import RobotParams, load_robot
from twr.services import wire
from twr.services.runtime.daemon import Daemon, add_daemon_args, positive
from twr.services.runtime.flags import add_zenoh_args, config_from_args
from twr.services.wire.references import BadReferenceError, Segment, parse_reference
from twr.services.wire.scans import scan_message

from . import ros2_robot
from .controller import Command, ControllerParams
from .events import SOURCE, EventSender, collision_event, event_sender
from .laser import LaserError, LaserParams
from .obstacles import ObstacleParams
from .pacing import Pacer
from .simulation import SimOptions, Simulation
from .world import SimRobot, WorldError

LOG = logging.getLogger("twr.simulator")


def state_message(
    rid: str, t: float, seq: int, body: SimRobot, qd: tuple[float, float], cmd: Command,
    time_scale: float,
) -> dict[str, Any]:
    """The ``state`` message of docs/WIRE.md at sim time ``t``; pose is the axle centre.

    ``qd`` is the wheel speed measured at ``t`` (the one the command ``cmd`` was computed from).
    """
    x, y, yaw, v, omega = body.pose_twist()
    return {
        "robot": rid, "t": t, "seq": seq, "pose": [x, y, yaw], "v": v, "omega": omega,
        "qd": [qd[0], qd[1]], "tau": [cmd.tau[0], cmd.tau[1]],
        "qd_ref": [cmd.qd_ref[0], cmd.qd_ref[1]], "plan_id": cmd.plan_id,
        "status": cmd.status, "wall": time.time(), "time_scale": time_scale,
    }


def _time_scale(text: str) -> float:
    if text.strip().lower() in ("max", "inf", "0"):
        return 0.0
    value = float(text)
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError("time scale must be >= 0 or 'max'")
    return value




def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="twr-simulator", description=__doc__.splitlines()[0])
    ap.add_argument("--robot-id", action="append", default=None, metavar="ID",
                    help="robot id to host (repeatable)")
    ap.add_argument("--robots", type=int, default=None, metavar="N",
                    help="host N robots r1..rN (ignored with --robot-id)")
    ap.add_argument("--robot-file", default=None, metavar="FILE",
                    help="robot TOML file (default: planner/robots/burger.toml)")
    ap.add_argument("--prefix", default=wire.DEFAULT_PREFIX)
    ap.add_argument("--physics-rate", type=positive, default=240.0, metavar="HZ")
    ap.add_argument("--state-rate", type=positive, default=60.0, metavar="HZ",
                    help="minimum state rate in sim time (every floor(physics/state) steps)")
    ap.add_argument("--time-scale", type=_time_scale, default=1.0, metavar="X",
                    help="sim seconds per wall second; 0 or 'max' = as fast as possible")
    ap.add_argument("--layout", choices=["separate", "shared"], default="separate",
                    help="one physics client per robot (default) or one shared world")
    ap.add_argument("--gui", action="store_true", help="PyBullet GUI (implies a shared world)")
    ap.add_argument("--kv", type=float, default=ControllerParams.kv,
                    help="wheel-speed feedback gain [N m s/rad]")
    ap.add_argument("--watchdog-timeout", type=positive,
                    default=ControllerParams.watchdog_timeout, metavar="S")
    ap.add_argument("--brake-gain", type=positive, default=ControllerParams.brake_gain)
    add_world_args(ap)
    ros2_robot.add_ros2_args(ap)
    add_daemon_args(ap)
    add_zenoh_args(ap)
    return ap


def add_world_args(ap: argparse.ArgumentParser) -> None:
    """The flags of the world's obstacles and the robots' lasers."""
    lp, op = LaserParams, ObstacleParams
    g = ap.add_argument_group("world (obstacles from a map, a laser per robot)")
    g.add_argument("--map", default=None, metavar="FILE.yaml",
                   help="a ROS map_server map whose occupied cells are obstacles in every "
                   "robot's world, in the robots' frame (they start at its (0, 0)); the "
                   "world's ground truth: twr/<robot>/map is the planner's, never read here")
    g.add_argument("--obstacle-height", type=positive, default=op.height, metavar="M",
                   help=f"height of the obstacles (default {op.height:g} m)")
    g.add_argument("--scan-rate", type=float, default=None, metavar="HZ",
                   help=f"laser scans per sim second on twr/<robot>/scan (ROS 2: <ns>/scan); "
                   f"default {lp.rate:g} with --map, none without; 0: no laser")
    g.add_argument("--scan-beams", type=int, default=lp.beams, metavar="N",
                   help=f"beams of a scan, a full turn (default {lp.beams})")
    g.add_argument("--scan-range", type=float, nargs=2, default=(lp.range_min, lp.range_max),
                   metavar=("MIN", "MAX"),
                   help=f"range limits (default {lp.range_min:g} {lp.range_max:g} m)")
    g.add_argument("--scan-noise", type=float, default=lp.noise, metavar="M",
                   help="standard deviation of a range's Gaussian error (default 0)")
    g.add_argument("--scan-seed", type=int, default=None, metavar="N",
                   help="seed of the range errors (robot i gets N + i; default: from the OS)")


def laser_from_args(args: argparse.Namespace) -> LaserParams | None:
    """The laser of the command line: None without one (a ValueError names a bad flag)."""
    rate = args.scan_rate if args.scan_rate is not None else (
        LaserParams.rate if args.map else 0.0)
    if not math.isfinite(rate) or rate < 0.0:
        raise ValueError(f"--scan-rate must be >= 0 Hz, got {rate:g}")
    if rate == 0.0:
        return None
    if rate > args.physics_rate:
        raise ValueError(f"--scan-rate must be at most --physics-rate ({args.physics_rate:g} "
                         f"Hz), got {rate:g}")
    params = LaserParams(beams=args.scan_beams, range_min=args.scan_range[0],
                         range_max=args.scan_range[1], rate=rate, noise=args.scan_noise,
                         seed=args.scan_seed)
    try:
        params.check(args.obstacle_height)
    except LaserError as exc:
        flag = {"beams": "--scan-beams", "range_min": "--scan-range", "noise": "--scan-noise",
                "height": "--obstacle-height"}.get(exc.field, f"laser {exc.field}")
        raise ValueError(f"{flag}: {exc}") from exc
    return params


def options_from_args(args: argparse.Namespace) -> SimOptions:
    if args.robot_id:
        ids = tuple(args.robot_id)
    else:
        ids = tuple(f"r{i + 1}" for i in range(args.robots or 1))
    if len(set(ids)) != len(ids) or any(not i or "/" in i or "*" in i for i in ids):
        raise SystemExit(f"twr-simulator: invalid or duplicate robot ids {list(ids)}")
    return SimOptions(
        robot_ids=ids, physics_rate=args.physics_rate, state_rate=args.state_rate,
        time_scale=args.time_scale, layout=args.layout, gui=args.gui,
        controller=ControllerParams(
            kv=args.kv, watchdog_timeout=args.watchdog_timeout, brake_gain=args.brake_gain
        ),
        cmd_vel=args.ros2,
        obstacles=ObstacleParams(height=args.obstacle_height),
        laser=laser_from_args(args),
    )


REF_RING = 256  # wheels/ref messages kept per robot between two steps (20 Hz: plenty)


def parse_ref_payload(payload: bytes, rid: str) -> tuple[Segment | None, dict[str, Any]]:
    """A wheels/ref payload -> (segment, meta); (None, meta with ``error``) when it is bad."""
    meta: dict[str, Any] = {}
    try:
        msg, _ = wire.decode(payload)
        if isinstance(msg, dict):
            meta = {"epoch": msg.get("epoch"), "seq": msg.get("seq"),
                    "plan_id": msg.get("plan_id")}
            if msg.get("robot") not in (None, rid):
                raise BadReferenceError(
                    f"message for robot {msg.get('robot')!r} on {rid}'s key", "robot"
                )
        return parse_reference(msg), meta
    except (ValueError, TypeError, OverflowError) as exc:  # DecodeError, BadReference
        meta["error"] = wire.error_body(
            "bad_reference", str(exc), getattr(exc, "field", None)
        )["error"]
        return None, meta


class _Inbox:
    """The robots' wheels/ref subscribers, polled by the step loop once per step.

    Each subscriber fills a Zenoh ring channel without Python (no GIL): with Python
    callbacks, every message had to take the GIL from the step loop, which under load
    delayed references by tens of ms (a new plan then started late, docs/WIRE.md
    ``late_refs``).  Polling costs well under a microsecond per robot and step when
    nothing came; the decoding happens here, in the loop's thread."""

    def __init__(self, session: zenoh.Session, keys: list[wire.Keys]) -> None:
        self.robots = [k.robot for k in keys]
        self.subs = [session.declare_subscriber(k.wheels_ref,
                                                zenoh.handlers.RingChannel(REF_RING))
                     for k in keys]

    def drain(self) -> Iterator[tuple[int, Segment | None, dict[str, Any]]]:
        """Every message received since the last call, per robot in arrival order."""
        for i, sub in enumerate(self.subs):
            sample = sub.try_recv()
            while sample is not None:
                if sample.kind == zenoh.SampleKind.PUT:
                    seg, meta = parse_ref_payload(sample.payload.to_bytes(), self.robots[i])
                    yield i, seg, meta
                sample = sub.try_recv()


def run(args: argparse.Namespace, opts: SimOptions, ros: ros2_robot.RosOptions | None,
        robot: RobotParams, daemon: Daemon, grid: OccupancyGrid | None = None) -> int:
    """Run the service until ``daemon.stop`` is set."""
    conf = config_from_args(args, retry_connect=True)
    if ros is not None:
        return ros2_robot.run(opts, ros, robot, args.prefix, conf, daemon, grid, args.map)
    keys = [wire.Keys(rid, args.prefix) for rid in opts.robot_ids]
    msgpack_enc = zenoh.Encoding(wire.MSGPACK)
    sim = Simulation(robot, opts, grid)
    line = sim.describe_world(args.map)
    if line:
        print(line, flush=True)
    try:
        with daemon.open_session(conf) as session:
            inbox = _Inbox(session, keys)
            pubs = [session.declare_publisher(k.state, encoding=msgpack_enc) for k in keys]
            # Scans are sensor data: a newer one supersedes, a slow reader must not block the
            # step loop (Zenoh's default congestion control, drop).
            scan_pubs = [session.declare_publisher(k.scan, encoding=msgpack_enc)
                         for k in keys] if sim.lasers else []
            tokens = [session.liveliness().declare_token(k.alive(SOURCE)) for k in keys]
            event = event_sender(session, keys, lambda: sim.t)
            print(
                f"twr-simulator: {len(keys)} robot(s) {list(opts.robot_ids)}, "
                f"{opts.physics_rate:g} Hz physics, layout {opts.layout}, "
                f"time scale {opts.time_scale or 'max'}; ready", flush=True,
            )
            # The world, PyBullet, numpy and zenoh live as long as the process: out of the
            # collector's reach, its full collections (every ~10 s with 20 robots) scan only
            # what the loop allocates instead of pausing the loop and the reference
            # callbacks for 30-60 ms (measured with gc.callbacks in bench/fleet.py's run).
            daemon.freeze()
            _loop(sim, opts, inbox, pubs, scan_pubs, event, daemon.stop)
            del inbox, tokens  # undeclared when the session closes
    finally:
        sim.close()
    print("twr-simulator: stopped", flush=True)
    return 0


def _loop(
    sim: Simulation, opts: SimOptions, inbox: _Inbox, pubs: list[Any], scan_pubs: list[Any],
    event: EventSender, stop: threading.Event,
) -> None:
    """Step, control and publish until ``stop`` is set, paced to ``opts.time_scale``."""
    stride = max(1, int(opts.physics_rate / opts.state_rate + 1e-9))
    dt = sim.dt
    n = len(opts.robot_ids)
    seqs = [0] * n
    last_ref: list[tuple[Any, int] | None] = [None] * n  # (epoch, seq) per robot
    # Planner instances superseded by a newer one (a restart): their references are refused,
    # so that a frozen-then-resumed old planner cannot cut the new planner's timeline.
    retired: list[dict[Any, bool]] = [{} for _ in range(n)]  # epoch -> reported
    pacer = Pacer(dt, opts.time_scale)
    controllers, bodies, commands, measured = (
        sim.controllers, sim.bodies, sim.commands, sim.measured
    )
    scan_seqs = [0] * n
    geometry = opts.laser.geometry() if opts.laser is not None else None
    while not stop.is_set():
        for i, seg, meta in inbox.drain():
            if seg is None:
                event(i, {"type": "error", "plan_id": meta.get("plan_id"),
                          "error": meta["error"]})
                continue
            epoch, seq = meta.get("epoch"), meta.get("seq")
            prev = last_ref[i]
            if epoch is not None and epoch in retired[i]:
                if not retired[i][epoch]:  # reported once per retired epoch
                    retired[i][epoch] = True
                    event(i, {"type": "error", "plan_id": meta.get("plan_id"),
                              "error": wire.error_body(
                                  "stale_epoch", f"epoch {epoch!r} was superseded by a newer "
                                  "planner instance; its references are ignored", "epoch",
                              )["error"]})
                continue
            if epoch is not None and prev is not None and prev[0] not in (None, epoch):
                retired[i][prev[0]] = False
                while len(retired[i]) > 64:
                    del retired[i][next(iter(retired[i]))]
            # Zenoh keeps order per publisher; a repeated or older seq of the same
            # planner instance is a duplicate and must not cut the timeline.
            if isinstance(seq, int) and prev is not None and prev[0] == epoch and seq <= prev[1]:
                continue
            if isinstance(seq, int):
                last_ref[i] = (epoch, seq)
            late = controllers[i].add_reference(seg, sim.t)
            if late is not None:  # rare: say which plan, for the planner's logs and benches
                event(i, {"type": "late_start", "plan_id": seg.plan_id, "t0": seg.t0,
                          "late_s": late})
        sim.control()
        k = sim.steps
        if k % stride == 0:
            t = k * dt
            lag = pacer.lag(t)
            for i in range(n):
                cmd = commands[i]
                assert cmd is not None
                msg = state_message(opts.robot_ids[i], t, seqs[i], bodies[i], measured[i], cmd,
                                    pacer.shown_scale)
                msg["lag"] = lag
                msg["late_refs"] = controllers[i].late_refs
                msg["late_max"] = controllers[i].late_max
                msg["late_last"] = controllers[i].late_last
                msg["ref_gaps"] = controllers[i].ref_gaps
                msg["collisions"] = sim.collision_count(i)
                seqs[i] += 1
                pubs[i].put(wire.encode(msg, wire.MSGPACK))
        for i in sim.scans_due():  # at most a few robots a step: their scans are spread
            assert geometry is not None and opts.laser is not None
            ranges, pose = sim.scan(i)
            scan_pubs[i].put(wire.encode(scan_message(
                opts.robot_ids[i], k * dt, scan_seqs[i], pose, geometry, ranges,
                opts.laser.frame_id), wire.MSGPACK))
            scan_seqs[i] += 1
        for i, ctl in enumerate(controllers):
            if ctl.gap_started is not None:  # rare: where the references ran out
                event(i, {"type": "ref_gap", **ctl.gap_started})
                ctl.gap_started = None
            if ctl.watchdog_fired:
                ctl.watchdog_fired = False
                cmd = commands[i]
                assert cmd is not None
                qd = bodies[i].wheel_speeds()
                event(i, {
                    "type": "watchdog", "plan_id": ctl.plan_id,
                    "reason": f"no reference for {opts.controller.watchdog_timeout:g} s",
                    "qd": [qd[0], qd[1]],
                })
        sim.advance()
        for c in sim.take_collisions():  # rare: the start of a contact episode
            LOG.info("%s: collision at t=%.3f, pose (%.3f, %.3f), contact (%.3f, %.3f) on %s",
                     opts.robot_ids[c.index], c.t, c.pose[0], c.pose[1], c.point[0],
                     c.point[1], c.link)
            event(c.index, collision_event(c, controllers[c.index].plan_id))
        pacer.wait(sim.steps)


def main(argv: list[str] | None = None) -> int:
    """Console entry point ``twr-simulator``."""
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        opts = options_from_args(args)
        ros = ros2_robot.ros2_options(args, opts.robot_ids)
    except ValueError as exc:
        ap.error(str(exc))
    try:
        robot = load_robot(args.robot_file)
        grid = load_map(args.map) if args.map else None
        with Daemon(LOG, args.log_level) as daemon:
            return run(args, opts, ros, robot, daemon, grid)
    # A bad robot file, or one that ROS mode cannot drive; a bad map file, or one the robots
    # cannot start in.
    except (RobotParamsError, MapError, WorldError, LaserError) as exc:
        print(f"twr-simulator: {exc.code} (field {exc.field}): {exc}", file=sys.stderr)
        return 2
    return 0  # stopped before the router answered (the daemon logged it)


if __name__ == "__main__":
    sys.exit(main())
