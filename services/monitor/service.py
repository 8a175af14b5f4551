"""The monitor service: per-plan metrics (MATH.md eq. 25) from the wire, stored in SQLite.

It listens to ``{prefix}/*/state`` (measured, msgpack), ``{prefix}/*/events``,
``{prefix}/*/trajectory`` and, with ``--watch-refs``, ``{prefix}/*/wheels/ref`` (only to time
the first reference of a plan), and answers ``{prefix}/<robot>/metrics``,
``.../metrics/plans`` and ``.../metrics/plans/<plan_id>`` (docs/WIRE.md).  What is measured:
``metrics``; the records: ``core`` and ``store``; here, the Zenoh glue and ``main``.

Run: ``twr-monitor --db ./twr-metrics.db --connect tcp/127.0.0.1:7447``;
export: ``python -m twr.services.monitor export --db PATH --out plans.csv``.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from twr.planner.robot import load_robot
from twr.services import wire
from twr.services.runtime.daemon import Daemon, add_daemon_args
from twr.services.runtime.flags import add_zenoh_args, config_from_args
from twr.services.runtime.rings import STATE_DRAIN_PERIOD, STATE_RING

from .core import MonitorCore
from .metrics import Limits
from .store import MetricsStore

LOG = logging.getLogger("twr.monitor")

DEFAULT_DB = "./twr-metrics.db"
TRAJECTORY_MAX_BYTES = 64 << 20  # a 200 000-sample document is about 40 MiB of JSON
DEFAULT_NICE = 10  # the monitor records; the simulator and the planner come first on the CPU


# ---------------------------------------------------------------------- Zenoh service
class MonitorService:
    """Zenoh glue around a :class:`MonitorCore`."""

    def __init__(self, core: MonitorCore, session: Any, prefix: str,
                 watch_refs: bool = False) -> None:
        self.core = core
        self.session = session
        self.prefix = prefix
        self._tokens: dict[str, Any] = {}
        self._entities: list[Any] = []
        handlers = {
            "events": self.core.on_event,
            "trajectory": self.core.on_trajectory,
        }
        if watch_refs:
            # Every robot's reference stream (20 Hz each) only for the monitor's own receipt
            # time of each plan's first reference: the planner reports it too (docs/WIRE.md).
            handlers["wheels/ref"] = self.core.on_wheels_ref
        for suffix, handler in handlers.items():
            self._entities.append(
                session.declare_subscriber(
                    f"{prefix}/*/{suffix}", self._sub_callback(suffix, handler)
                )
            )
        self._state_sub = session.declare_subscriber(
            f"{prefix}/*/state", zenoh.handlers.RingChannel(STATE_RING)
        )
        self._entities.append(self._state_sub)
        self._drain_lock = threading.Lock()
        self._drain_stop = threading.Event()
        self._drain_thread = threading.Thread(
            target=self._drain_loop, name="twr-monitor-states", daemon=True
        )
        self._drain_thread.start()
        self._entities.append(
            session.declare_queryable(f"{prefix}/*/metrics", self._query_callback(deep=False))
        )
        self._entities.append(
            session.declare_queryable(f"{prefix}/*/metrics/**", self._query_callback(deep=True))
        )
        self._tokens["_monitor"] = session.liveliness().declare_token(
            f"{prefix}/_monitor/alive/monitor"
        )

    def _robot_of(self, key: str) -> str:
        return wire.robot_of(key, self.prefix)

    def _handle(self, channel: str, handler: Any, sample: Any) -> None:
        key = str(sample.key_expr)
        try:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            # Trajectory documents of long plans exceed the 1 MiB limit for goals; they
            # come from the planner and are bounded by its sample cap.
            limit = TRAJECTORY_MAX_BYTES if channel == "trajectory" else wire.MAX_PAYLOAD_BYTES
            value, _enc = wire.decode(sample.payload.to_bytes(), max_bytes=limit)
            handler(self._robot_of(key), value)
        except Exception as exc:  # never let a message kill the callback thread
            self.core.bad_message(channel, key, exc)

    def _sub_callback(self, channel: str, handler: Any) -> Any:
        def callback(sample: Any) -> None:
            self._handle(channel, handler, sample)

        return callback

    def drain_states(self) -> int:
        """Handle every state received since the last drain, in arrival order."""
        with self._drain_lock:
            n = 0
            sample = self._state_sub.try_recv()
            while sample is not None:
                self._handle("state", self.core.on_state, sample)
                n += 1
                sample = self._state_sub.try_recv()
            return n

    def _drain_loop(self) -> None:
        while not self._drain_stop.wait(STATE_DRAIN_PERIOD):
            self.drain_states()

    def _reply_format(self, query: Any) -> str:
        fmt = query.parameters.get("format") if query.parameters is not None else None
        payload = query.payload
        if payload is not None:
            raw = payload.to_bytes()
            if raw:
                value, enc = wire.decode(raw)
                if isinstance(value, dict) and isinstance(value.get("format"), str):
                    fmt = value["format"]
                elif fmt is None:
                    fmt = "msgpack" if enc == wire.MSGPACK else "json"
        fmt = (fmt or "json").lower()
        if fmt not in ("json", "msgpack", "csv"):
            raise wire.DecodeError(f"unknown format {fmt!r} (json, msgpack, csv)", field="format")
        return fmt

    def _candidates(self, query_key: str, deep: bool) -> list[str]:
        ke = zenoh.KeyExpr(query_key)
        out = []
        for robot in self.core.known_robots():
            base = f"{self.prefix}/{robot}/metrics"
            if not deep:
                if ke.intersects(base):
                    out.append(base)
                continue
            if ke.intersects(f"{base}/plans"):
                out.append(f"{base}/plans")
            if ke.intersects(f"{base}/plans/*"):
                for rec in self.core.plans(robot):
                    key = f"{base}/plans/{rec['plan_id']}"
                    try:
                        if ke.intersects(key):
                            out.append(key)
                    except Exception:  # a plan id that is not a valid key chunk
                        continue
        return out

    def _query_callback(self, *, deep: bool) -> Any:
        json_enc = zenoh.Encoding.APPLICATION_JSON
        msgpack_enc = zenoh.Encoding("application/msgpack")
        csv_enc = zenoh.Encoding.TEXT_CSV

        def reply_err(query: Any, body: dict[str, Any]) -> None:
            query.reply_err(wire.encode(body), encoding=json_enc)

        def callback(query: Any) -> None:
            key = str(query.key_expr)
            try:
                try:
                    fmt = self._reply_format(query)
                except wire.DecodeError as exc:
                    reply_err(query, wire.error_body(exc.code, str(exc), exc.field))
                    return
                wildcard = "*" in key or "$" in key
                if wildcard:
                    keys = self._candidates(key, deep)
                else:
                    metrics_only = key.endswith("/metrics")
                    if deep == metrics_only:
                        return  # the other queryable answers this key
                    keys = [key]
                for k in keys:
                    rkey, body = self.core.answer(k, self.prefix)
                    if rkey is None:
                        if not wildcard:
                            reply_err(query, body)
                        continue
                    robot = self._robot_of(rkey)
                    if fmt == "csv":
                        query.reply(rkey, self.core.plans_csv(robot).encode(), encoding=csv_enc)
                    elif fmt == "msgpack":
                        query.reply(rkey, wire.encode(body, wire.MSGPACK), encoding=msgpack_enc)
                    else:
                        query.reply(rkey, wire.encode(body), encoding=json_enc)
            except Exception as exc:
                LOG.exception("query %s failed", key)
                try:
                    reply_err(query, wire.error_body("internal_error", str(exc)))
                except Exception:
                    LOG.exception("reply_err failed")

        return callback

    def declare_robot_tokens(self) -> None:
        for robot in self.core.take_new_robots():
            if robot not in self._tokens:
                try:
                    self._tokens[robot] = self.session.liveliness().declare_token(
                        f"{self.prefix}/{robot}/alive/monitor"
                    )
                except Exception as exc:
                    LOG.warning("cannot declare the liveliness token of %s: %s", robot, exc)

    def close(self) -> None:
        if self._drain_stop.is_set():
            return
        self._drain_stop.set()
        self._drain_thread.join(timeout=5.0)
        self.drain_states()  # what came in since the last drain is recorded too
        for ent in self._entities:
            try:
                ent.undeclare()
            except Exception:
                LOG.debug("undeclare failed", exc_info=True)
        for tok in self._tokens.values():
            try:
                tok.undeclare()
            except Exception:
                LOG.debug("token undeclare failed", exc_info=True)
        self._entities.clear()
        self._tokens.clear()


# ---------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="twr-monitor",
        description="Monitor: per-plan metrics (R_v, R_tau, Rbar_p, tracking error) in SQLite. "
        "Subcommand 'export' writes the plans table as CSV.",
    )
    p.add_argument("--db", default=DEFAULT_DB, help=f"SQLite file (default {DEFAULT_DB})")
    p.add_argument("--prefix", default=wire.DEFAULT_PREFIX, help="key prefix (default twr)")
    p.add_argument("--robot-file", default=None, help="robot TOML (default: the shipped robot)")
    p.add_argument("--series-hz", type=float, default=100.0, help="R_p series rate (max)")
    p.add_argument("--flush-interval", type=float, default=1.0,
                   help="seconds between writes of the running plans' metrics")
    add_daemon_args(p)
    p.add_argument("--watch-refs", action="store_true",
                   help="also subscribe to every wheels/ref stream, to record when the monitor "
                   "itself saw each plan's first reference (wall_first_ref_seen)")
    p.add_argument("--nice", type=int, default=DEFAULT_NICE,
                   help="raise the process's niceness by this much at start (default "
                   f"{DEFAULT_NICE}: the simulator and the planner first; 0 keeps it)")
    add_zenoh_args(p)
    return p


def _export_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="twr-monitor export", description="plans table -> CSV")
    p.add_argument("--db", default=DEFAULT_DB)
    p.add_argument("--out", required=True, help="CSV file to write ('-' for stdout)")
    p.add_argument("--robot", default=None, help="only this robot")
    return p


def export_main(argv: list[str]) -> int:
    args = _export_parser().parse_args(argv)
    if not Path(args.db).exists():
        print(f"no database at {args.db}", file=sys.stderr)
        return 2
    with MetricsStore(args.db) as store:
        if args.out == "-":
            sys.stdout.write(store.plans_csv(args.robot))
            return 0
        n = store.export_csv(args.out, args.robot)
    print(f"wrote {n} plan(s) to {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "export":
        return export_main(argv[1:])
    args = build_parser().parse_args(argv)
    with Daemon(LOG, args.log_level) as daemon:
        try:
            robot = load_robot(args.robot_file)
        except Exception as exc:
            LOG.error("%s", exc)
            return 2
        if args.nice > 0:
            try:
                os.nice(args.nice)
            except OSError as exc:
                LOG.warning("cannot lower the monitor's priority (--nice %d): %s", args.nice,
                            exc)
        conf = config_from_args(args, retry_connect=True)
        with MetricsStore(args.db, synchronous="FULL") as store:
            core = MonitorCore(store, Limits.from_robot(robot), series_hz=args.series_hz)
            with daemon.open_session(conf) as session:
                service = MonitorService(core, session, args.prefix, watch_refs=args.watch_refs)
                daemon.freeze()
                LOG.info("monitor up: db=%s prefix=%s robot=%s", args.db, args.prefix,
                         robot.name)
                try:
                    _record(core, service, args.flush_interval, daemon.stop)
                finally:
                    service.close()
                    try:
                        core.flush()
                    except Exception:
                        LOG.exception("final flush failed")
                    LOG.info("monitor stopped")
    return 0


def _record(core: MonitorCore, service: MonitorService, flush_interval: float,
            stop: threading.Event) -> None:
    """Until ``stop``: liveliness tokens for new robots, the running plans flushed every
    ``flush_interval`` seconds."""
    last_flush = time.monotonic()
    while not stop.wait(0.05):
        service.declare_robot_tokens()
        if time.monotonic() - last_flush >= flush_interval:
            core.flush()
            last_flush = time.monotonic()


if __name__ == "__main__":
    sys.exit(main())
