"""The navigator's Zenoh shell (``twr-navigator``): the wire in, :class:`NavigatorCore`'s
decisions out.  Keys, per robot (docs/WIRE.md)::

    {prefix}/<robot>/goal           sub   a destination (put) or a cancel (delete, null)
    {prefix}/<robot>/scan           sub   laser scans with the pose at them
    {prefix}/<robot>/state          sub   the robot's state (pose, speed, sim time)
    {prefix}/<robot>/map            sub   a prior map (the planner reads it too)
    {prefix}/<robot>/plan           get   a route's way-points, to the planner
    {prefix}/<robot>/stop           put   when a navigation fails or is cancelled
    {prefix}/<robot>/events         put   navigation_started / route_planned / _reached / ...
    {prefix}/<robot>/navigator/map  put   the map seen so far (--publish-map)
    {prefix}/<robot>/alive/navigator      liveliness token

Threads: Zenoh's callbacks only queue what arrives (the newest state of each robot is kept,
older ones are of no use); one worker thread owns the cores and does all the work (maps,
routes), so the cores need no lock; a second one sends routes to the planner as ``get`` on
``plan`` (which always answers, with the plan's summary or the error) so that a slow planner
never holds the worker, and feeds the answers back.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import sys
import threading
import time
import traceback
from typing import Any

import zenoh

from twr.services import wire
from twr.services.runtime.daemon import Daemon
from twr.services.runtime.flags import EVENTS_CONGESTION, config_from_args
from twr.services.wire.destinations import DestinationError, decode_destination
from twr.services.wire.maps import MapMessageError, decode_map, map_message
from twr.services.wire.scans import ScanMessageError, decode_scan

from .core import Event, NavigatorCore, SendWaypoints, Stop
from .settings import NavigatorSettings, build_parser, settings_from_args

LOG = logging.getLogger("twr.navigator")
SERVICE = "navigator"
MAX_SCAN_BACKLOG = 50  # scans waiting beyond this are dropped, the oldest first


class NavigatorService:
    """Zenoh glue around one :class:`NavigatorCore` per robot (module docstring)."""

    def __init__(self, settings: NavigatorSettings, session: Any) -> None:
        self.settings = settings
        self.session = session
        self.cores = {r: NavigatorCore(r, settings.core) for r in settings.robots}
        self.keys = {r: wire.Keys(r, settings.prefix) for r in settings.robots}
        self.inbox: queue.Queue[tuple[str, str, Any]] = queue.Queue()
        self._states: dict[str, bytes] = {}
        self._states_lock = threading.Lock()
        self._routes: dict[str, tuple[str, dict[str, Any]]] = {}
        self._routes_cv = threading.Condition()
        self._stop = threading.Event()
        self._entities: list[Any] = []
        self._map_sent: dict[str, tuple[float, int]] = {}
        for robot, keys in self.keys.items():
            for key, kind in ((keys.goal, "goal"), (keys.scan, "scan"), (keys.map, "map")):
                self._entities.append(session.declare_subscriber(key, self._queue(robot, kind)))
            self._entities.append(session.declare_subscriber(keys.state, self._state(robot)))
            self._entities.append(session.liveliness().declare_token(keys.alive(SERVICE)))
        self._threads = [threading.Thread(target=self._work, name="nav-worker", daemon=True),
                         threading.Thread(target=self._plan_loop, name="nav-planner",
                                          daemon=True)]
        for th in self._threads:
            th.start()

    # ------------------------------------------------------------------ callbacks
    def _queue(self, robot: str, kind: str) -> Any:
        def callback(sample: zenoh.Sample) -> None:
            deleted = sample.kind == zenoh.SampleKind.DELETE
            self.inbox.put((robot, kind, None if deleted else sample.payload.to_bytes()))

        return callback

    def _state(self, robot: str) -> Any:
        def callback(sample: zenoh.Sample) -> None:
            with self._states_lock:
                self._states[robot] = sample.payload.to_bytes()

        return callback

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        period = self.settings.tick_period
        while not self._stop.is_set():
            try:
                item = self.inbox.get(timeout=period)
            except queue.Empty:
                item = None
            items = [item] if item is not None else []
            while True:
                try:
                    items.append(self.inbox.get_nowait())
                except queue.Empty:
                    break
            scans = [i for i in items if i[1] == "scan"]
            if len(scans) > MAX_SCAN_BACKLOG:
                drop = {id(i) for i in scans[:-MAX_SCAN_BACKLOG]}
                items = [i for i in items if id(i) not in drop]
            with self._states_lock:
                states, self._states = self._states, {}
            try:
                for robot, raw in states.items():
                    self._handle(robot, "state", raw)
                for robot, kind, raw in items:
                    self._handle(robot, kind, raw)
                for robot, core in self.cores.items():
                    self._execute(robot, core.tick())
                    self._publish_map(robot, core)
            except Exception:
                LOG.error("navigator step failed:\n%s", traceback.format_exc())

    def _handle(self, robot: str, kind: str, raw: Any) -> None:
        core = self.cores[robot]
        try:
            if kind == "state":
                value, _ = wire.decode(raw)
                if isinstance(value, dict):
                    self._execute(robot, core.on_state(value))
            elif kind == "scan":
                if raw is not None:
                    self._execute(robot, core.on_scan(decode_scan(raw)))
            elif kind == "goal":
                dest = None if raw is None else decode_destination(raw)[0]
                self._execute(robot, core.on_goal(dest))
            elif kind == "map":
                grid = None if raw is None else decode_map(raw)[0]
                self._execute(robot, core.on_prior(grid))
            elif kind == "reply":
                ident, ok, body = raw
                self._execute(robot, core.on_plan_reply(ident, ok, body))
        except (DestinationError, MapMessageError, ScanMessageError, wire.WireError) as exc:
            LOG.info("%s of %s refused: %s: %s", kind, robot, exc.code, exc.message)
            self._event(robot, "error", {**exc.body(), "topic": kind})

    def _execute(self, robot: str, actions: list[Any]) -> None:
        for action in actions:
            if isinstance(action, SendWaypoints):
                payload: dict[str, Any] = {"points": action.points, "id": action.id}
                if action.heading is not None:
                    payload["heading"] = action.heading
                if self.settings.mode is not None:
                    payload["mode"] = self.settings.mode
                with self._routes_cv:
                    self._routes[robot] = (action.id, payload)  # a newer route replaces it
                    self._routes_cv.notify()
            elif isinstance(action, Stop):
                self.session.put(self.keys[robot].stop, wire.encode({"id": SERVICE}))
            elif isinstance(action, Event):
                self._event(robot, action.type, action.body)

    def _event(self, robot: str, etype: str, body: dict[str, Any]) -> None:
        msg = {"robot": robot, "source": SERVICE, "type": etype, "t": self.cores[robot].t,
               "wall": time.time(), **body}
        try:
            self.session.put(self.keys[robot].events, wire.encode(msg),
                             congestion_control=EVENTS_CONGESTION)
        except Exception:
            LOG.error("event %s of %s not sent:\n%s", etype, robot, traceback.format_exc())

    def _publish_map(self, robot: str, core: NavigatorCore) -> None:
        period = self.settings.publish_map
        if period <= 0.0 or core.mapping is None:
            return
        last_wall, last_version = self._map_sent.get(robot, (-1e9, -1))
        now = time.monotonic()
        if now - last_wall < period or core.mapping.version == last_version:
            return
        self._map_sent[robot] = (now, core.mapping.version)
        msg = map_message(core.mapping.grid(), ident=f"navigator-{core.mapping.version}")
        self.session.put(self.keys[robot].navigator_map, wire.encode(msg, wire.MSGPACK))

    # ------------------------------------------------------------------ planner
    def _plan_loop(self) -> None:
        while not self._stop.is_set():
            with self._routes_cv:
                while not self._routes and not self._stop.is_set():
                    self._routes_cv.wait(0.2)
                if self._stop.is_set():
                    return
                robot = next(iter(self._routes))
                ident, payload = self._routes.pop(robot)
            ok, body = self._ask_planner(robot, payload)
            if not ok:
                LOG.info("planner refused route %s: %s", ident, body)
            self.inbox.put((robot, "reply", (ident, ok, body)))

    def _ask_planner(self, robot: str, payload: dict[str, Any]) -> tuple[bool, dict[str, Any]]:
        try:
            replies = self.session.get(self.keys[robot].plan, payload=wire.encode(payload),
                                       timeout=self.settings.plan_timeout)
            for reply in replies:
                if reply.ok is not None:
                    return True, wire.decode(reply.ok.payload.to_bytes())[0]
                try:
                    return False, wire.decode(reply.err.payload.to_bytes())[0]
                except ValueError:
                    return False, wire.error_body("planner_error", "undecodable reply")
        except Exception as exc:
            return False, wire.error_body("planner_unreachable", f"{type(exc).__name__}: {exc}")
        return False, wire.error_body("planner_unreachable",
                                      f"no reply from {self.keys[robot].plan} within "
                                      f"{self.settings.plan_timeout:g} s")

    def close(self) -> None:
        self._stop.set()
        with self._routes_cv:
            self._routes_cv.notify_all()
        for th in self._threads:
            th.join(2.0)
        for entity in self._entities:
            with contextlib.suppress(Exception):
                entity.undeclare()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    with Daemon(LOG, args.log_level) as daemon:
        try:
            settings = settings_from_args(args)
        except Exception as exc:
            LOG.error("%s", exc)
            return 2
        conf = config_from_args(args, retry_connect=True)
        with daemon.open_session(conf) as session:
            service = NavigatorService(settings, session)
            daemon.freeze()
            LOG.info("navigator up: robots=%s prefix=%s inflation=%.3f m", ",".join(
                settings.robots), settings.prefix, settings.core.inflation)
            try:
                daemon.stop.wait()
            finally:
                service.close()
                LOG.info("navigator stopped")
    return 0
