"""``twr up``: start the router, planner, simulator and monitor as separate processes.

Every child is ``sys.executable -m <module>`` (no console scripts needed on PATH), started in
its own session so that a Ctrl-C in the terminal reaches only the launcher, which then stops
the children itself: SIGTERM by PID, wait, SIGKILL after a timeout, the router last.  The
children's output is streamed to stdout, each line prefixed with the service name.

Readiness is seen from the outside, through the router: the launcher opens its own client
session and subscribes to the liveliness tokens ``{prefix}/*/alive/*`` (with history).  A
service is up when

* planner:   some token ``{prefix}/*/alive/planner`` exists (``_planner`` or a robot's),
* monitor:   some token ``{prefix}/*/alive/monitor`` exists (``_monitor`` or a robot's),
* simulator: ``{prefix}/r<i>/alive/simulator`` exists for every hosted robot r1..rN,
* navigator (``--navigate``): ``{prefix}/r<i>/alive/navigator`` for every robot too.

Library use (demo command, end-to-end tests)::

    with start_stack(StackOptions(listen=["tcp/127.0.0.1:17447"], multicast=False)) as stack:
        ...  # stack.endpoints, stack.pids(), stack.failed()
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import zenoh

from twr.services.runtime.flags import DEFAULT_ROUTER, add_zenoh_args, make_config
from twr.services.runtime.security import SecureDir
from twr.services.runtime.security import ensure as ensure_secure_dir
from twr.services.wire import DEFAULT_PREFIX

MODULES: dict[str, str] = {
    "router": "twr.services.router",
    "planner": "twr.services.planner_service",
    "simulator": "twr.simulator",
    "monitor": "twr.services.monitor",
    "bridge": "twr.services.ros2_bridge",
    "navigator": "twr.services.navigator",
}
SERVICES: tuple[str, ...] = ("planner", "simulator", "monitor")
# With --ros2: the robots are ROS 2 robots, reached through the bridge; the simulator (unless
# --no-sim: a real robot) is the TurtleBot3-like one, which takes only ROS 2 cmd_vel.
ROS2_SERVICES: tuple[str, ...] = ("planner", "bridge", "simulator", "monitor")
ROS2_ROBOT = "turtlebot3_burger"  # the robot of --ros2 (the simulator needs its [cmd_vel])
KNOWN_SERVICES = tuple(dict.fromkeys(SERVICES + ROS2_SERVICES + ("navigator",)))
DEFAULT_DB = "./twr-metrics.db"
TAIL_LINES = 30

LogSink = Callable[[str, str], None]


class StackError(RuntimeError):
    """A service did not come up, or died; the message names it and shows its last lines."""


@dataclass
class StackOptions:
    """What :class:`Stack` starts.  Defaults are those of ``twr up``."""

    listen: list[str] = field(default_factory=lambda: [DEFAULT_ROUTER])
    connect: list[str] | None = None  # default: the router's listen endpoints
    router: bool = True  # False: use an existing router at ``connect``
    services: tuple[str, ...] = SERVICES
    robots: int = 1
    robot_ids_list: list[str] | None = None  # simulator hosts these ids instead of r1..rN
    planner_robots: str | None = None  # planner's --robots key chunk (a shard), e.g. 'a$*'
    prefix: str = DEFAULT_PREFIX
    robot_file: str | None = None
    time_scale: float | None = None
    gui: bool = False
    # The simulator's world (its obstacles and lasers), a map_server YAML file.  Not the
    # planner's: it takes maps only over the wire (twr map, a navigator's discovered map).
    map_file: str | None = None
    db: str = DEFAULT_DB
    mode: str = "client"  # session mode of planner/simulator/monitor
    config_file: str | None = None  # zenoh config file for planner/simulator/monitor
    router_config: str | None = None  # zenoh config file for the router
    cfg: list[str] = field(default_factory=list)  # --cfg KEY:VALUE for every process
    secure: str | None = None  # security directory (services/security.py, docs/SECURITY.md)
    tls: bool = False  # with ``secure``: generate TLS files (also implied by a tls/ endpoint)
    multicast: bool = True
    ready_timeout: float = 60.0
    stop_timeout: float = 10.0
    python: str = sys.executable
    extra_args: dict[str, list[str]] = field(default_factory=dict)  # per service
    modules: dict[str, str] = field(default_factory=lambda: dict(MODULES))  # name -> module
    env: dict[str, str] | None = None
    cwd: str | None = None
    ros2: bool = False  # ROS 2 robots: the bridge, and the simulator in its ROS 2 mode
    ros_domain: int | None = None  # ROS_DOMAIN_ID of the bridge and the simulator
    ros_distro: str | None = None
    cmd_vel_type: str | None = None  # "twist" or "stamped"
    ros_namespace: str | None = None  # the robots' ROS namespace template ("/{robot}")

    def endpoints(self) -> list[str]:
        """Where the services (and the launcher's watcher) connect."""
        if self.connect:
            return list(self.connect)
        if not self.router:
            return [DEFAULT_ROUTER]
        return [_connectable(ep) for ep in self.listen]

    def robot_ids(self) -> list[str]:
        if self.robot_ids_list:
            return list(self.robot_ids_list)
        return [f"r{i}" for i in range(1, self.robots + 1)]

    def service_config(self, name: str) -> str | None:
        """The zenoh config file of a child (``router`` included) or of the launcher."""
        if self.secure:
            sd = SecureDir(Path(self.secure))
            return str(sd.router if name == "router" else sd.client(name))
        return self.router_config if name == "router" else self.config_file

    def wants_tls(self) -> bool:
        return self.tls or any(ep.startswith("tls/") for ep in [*self.listen,
                                                                 *(self.connect or [])])


def _connectable(ep: str) -> str:
    # A router listening on every interface is reached on the loopback.
    for wildcard in ("0.0.0.0", "[::]"):
        ep = ep.replace(f"/{wildcard}:", "/127.0.0.1:")
    return ep


def _zenoh_flags(opts: StackOptions) -> list[str]:
    flags: list[str] = []
    if not opts.multicast:
        flags.append("--no-multicast-scouting")
    for item in opts.cfg:
        flags += ["--cfg", item]
    return flags


def command_lines(opts: StackOptions) -> dict[str, list[str]]:
    """The argv of every child, router first (when managed), in start order."""
    py = [opts.python, "-m"]
    common = _zenoh_flags(opts)
    client = ["--mode", opts.mode]
    for ep in opts.endpoints():
        client += ["--connect", ep]
    shared = ["--prefix", opts.prefix]
    if opts.robot_file:
        shared += ["--robot-file", opts.robot_file]

    argvs: dict[str, list[str]] = {}
    if opts.router:
        router = [*py, opts.modules["router"]]
        for ep in opts.listen:
            router += ["--listen", ep]
        if opts.service_config("router"):
            router += ["--config", str(opts.service_config("router"))]
        argvs["router"] = router + common
    for name in opts.services:
        conf = opts.service_config(name)
        argv = [*py, opts.modules[name], *client, *(["--config", conf] if conf else []),
                *common, *shared]
        if name == "simulator":
            if opts.robot_ids_list:
                for rid in opts.robot_ids_list:
                    argv += ["--robot-id", rid]
            else:
                argv += ["--robots", str(opts.robots)]
            if opts.time_scale is not None:
                argv += ["--time-scale", repr(float(opts.time_scale))]
            if opts.gui:
                argv.append("--gui")
            if opts.map_file:
                argv += ["--map", os.path.abspath(opts.map_file)]
            if opts.ros2:
                argv += ["--ros2", *_ros_flags(opts)]
        elif name == "bridge":
            for rid in opts.robot_ids():
                argv += ["--robot-id", rid]
            argv += _ros_flags(opts)
            if "navigator" in opts.services:
                argv.append("--navigate")  # goal_pose to the navigator
        elif name == "monitor":
            argv += ["--db", os.path.abspath(opts.db)]
        elif name == "planner" and opts.planner_robots:
            argv += ["--robots", opts.planner_robots]
        elif name == "navigator":
            for rid in opts.robot_ids():
                argv += ["--robot-id", rid]
        argvs[name] = argv + list(opts.extra_args.get(name, []))
    return argvs


def _ros_flags(opts: StackOptions) -> list[str]:
    """The ROS 2 flags that the bridge and the simulator share."""
    flags: list[str] = []
    for flag, value in (("--ros-domain", opts.ros_domain), ("--ros-distro", opts.ros_distro),
                        ("--cmd-vel-type", opts.cmd_vel_type),
                        ("--ros-namespace", opts.ros_namespace)):
        if value is not None:
            flags += [flag, str(value)]
    return flags


def print_sink(lock: threading.Lock | None = None) -> LogSink:
    """A sink writing ``name | line`` to stdout (thread-safe)."""
    guard = lock or threading.Lock()

    def sink(name: str, line: str) -> None:
        with guard, contextlib.suppress(OSError, ValueError):
            sys.stdout.write(f"{name:<9}| {line}\n")
            sys.stdout.flush()

    return sink


class Child:
    """One started service process and the thread that reads its output."""

    def __init__(self, name: str, argv: list[str]) -> None:
        self.name = name
        self.argv = argv
        self.popen: subprocess.Popen[bytes] | None = None
        self.killed = False
        self._tail: collections.deque[str] = collections.deque(maxlen=TAIL_LINES)
        self._lock = threading.Lock()
        self._reader: threading.Thread | None = None

    def start(self, sink: LogSink, env: dict[str, str], cwd: str | None) -> None:
        self.popen = subprocess.Popen(
            self.argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, env=env, cwd=cwd, start_new_session=True,
        )
        self._reader = threading.Thread(
            target=self._read, args=(sink,), name=f"log-{self.name}", daemon=True,
        )
        self._reader.start()

    def _read(self, sink: LogSink) -> None:
        assert self.popen is not None and self.popen.stdout is not None
        with self.popen.stdout as pipe:
            for raw in iter(pipe.readline, b""):
                line = raw.decode("utf-8", errors="replace").rstrip("\r\n")
                with self._lock:
                    self._tail.append(line)
                sink(self.name, line)

    @property
    def pid(self) -> int | None:
        return self.popen.pid if self.popen else None

    def returncode(self) -> int | None:
        return self.popen.poll() if self.popen else None

    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def tail(self, n: int = 15) -> str:
        with self._lock:
            lines = list(self._tail)[-n:]
        return "\n".join(f"    {line}" for line in lines) or "    (no output)"

    def terminate(self) -> None:
        if self.running():
            assert self.popen is not None
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.popen.pid, signal.SIGTERM)

    def wait(self, deadline: float) -> None:
        """Wait until ``deadline`` (monotonic), then SIGKILL; always reaps the process."""
        if self.popen is None:
            return
        try:
            self.popen.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self.killed = True
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.popen.pid, signal.SIGKILL)
            self.popen.wait()
        if self._reader is not None:
            self._reader.join(2.0)


class _Tokens:
    """Liveliness tokens currently alive, fed by a liveliness subscriber callback."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._keys: set[str] = set()

    def __call__(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._keys.discard(key)
            else:
                self._keys.add(key)

    def snapshot(self) -> set[str]:
        with self._lock:
            return set(self._keys)


def service_ready(name: str, keys: set[str], prefix: str, robots: Sequence[str]) -> bool:
    """Whether the liveliness tokens in ``keys`` show ``name`` as up (see module doc)."""
    if name in ("simulator", "bridge", "navigator"):
        return all(f"{prefix}/{r}/alive/{name}" in keys for r in robots)
    suffix = f"/alive/{name}"
    return any(k.startswith(f"{prefix}/") and k.endswith(suffix) for k in keys)


class Stack:
    """The set of service processes of one ``twr up``; use as a context manager.

    ``__enter__`` starts everything and waits until every service is up (raises
    :class:`StackError` otherwise, after stopping what it started); ``__exit__`` stops.
    """

    def __init__(
        self,
        options: StackOptions,
        sink: LogSink | None = None,
        should_abort: Callable[[], bool] | None = None,
    ) -> None:
        self.options = options
        self.sink = sink or print_sink()
        self._should_abort = should_abort or (lambda: False)
        self.children: dict[str, Child] = {}
        self._tokens = _Tokens()
        self._exit = contextlib.ExitStack()
        self._stopped = False
        self.exit_codes: dict[str, int | None] = {}

    # -- life cycle -------------------------------------------------------------------
    def __enter__(self) -> Stack:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    @property
    def endpoints(self) -> list[str]:
        return self.options.endpoints()

    def say(self, line: str) -> None:
        self.sink("twr", line)

    def pids(self) -> dict[str, int]:
        return {n: c.pid for n, c in self.children.items() if c.pid is not None}

    def alive_tokens(self) -> set[str]:
        return self._tokens.snapshot()

    def start(self) -> None:
        opts = self.options
        unknown = [s for s in opts.services if s not in KNOWN_SERVICES]
        if unknown:
            raise StackError(f"unknown service(s) {unknown}; known: {list(KNOWN_SERVICES)}")
        if opts.robots < 1:
            raise StackError("--robots must be at least 1")
        env = dict(os.environ if opts.env is None else opts.env)
        env["PYTHONUNBUFFERED"] = "1"
        if opts.secure:
            sd = ensure_secure_dir(opts.secure, tls=opts.wants_tls(), prefix=opts.prefix)
            self.say(f"secure mode: configs and credentials in {sd.root}"
                     f"{' (TLS)' if sd.tls else ''}")
        argvs = command_lines(opts)
        if "router" in argvs:
            self._spawn("router", argvs.pop("router"), env)
        self._open_watcher()
        for name, argv in argvs.items():
            self._spawn(name, argv, env)
        self._wait_ready()

    def _spawn(self, name: str, argv: list[str], env: dict[str, str]) -> None:
        child = Child(name, argv)
        self.children[name] = child
        child.start(self.sink, env, self.options.cwd)
        self.say(f"started {name} (pid {child.pid}): {' '.join(argv[1:])}")

    def _check_abort(self) -> None:
        if self._should_abort():
            raise KeyboardInterrupt("stop requested during start-up")

    def _open_watcher(self) -> None:
        """Open the launcher's own client session on the router (retrying until it is up)."""
        opts = self.options
        conf_args: dict[str, Any] = dict(
            mode="client", connect=self.endpoints, config_file=opts.service_config("launcher"),
            extra=opts.cfg, multicast=opts.multicast,
        )
        deadline = time.monotonic() + opts.ready_timeout
        last_error = ""
        while True:
            self._check_abort()
            router = self.children.get("router")
            if router is not None and not router.running():
                raise StackError(
                    f"router exited with code {router.returncode()} before accepting "
                    f"connections; last lines:\n{router.tail()}"
                )
            conf = make_config(**conf_args)
            conf.insert_json5("connect/timeout_ms", "1000")
            try:
                session = zenoh.open(conf)
                break
            except zenoh.ZError as exc:
                last_error = str(exc)
            if time.monotonic() > deadline:
                where = "router" if router is not None else f"existing router {self.endpoints}"
                tail = f"; last lines:\n{router.tail()}" if router is not None else ""
                raise StackError(
                    f"{where} not reachable after {opts.ready_timeout:.0f} s "
                    f"({last_error}){tail}"
                )
            time.sleep(0.1)
        self._exit.enter_context(session)
        subscriber = session.liveliness().declare_subscriber(
            f"{opts.prefix}/*/alive/*", self._tokens, history=True,
        )
        self._exit.callback(subscriber.undeclare)
        self.say(f"router up at {', '.join(self.endpoints)}")

    def _wait_ready(self) -> None:
        opts = self.options
        robots = opts.robot_ids()
        pending = list(opts.services)
        started = time.monotonic()
        deadline = started + opts.ready_timeout
        while pending:
            self._check_abort()
            dead = self.failed()
            if dead:
                name = dead[0]
                child = self.children[name]
                raise StackError(
                    f"{name} exited with code {child.returncode()} during start-up; "
                    f"last lines:\n{child.tail()}"
                )
            keys = self._tokens.snapshot()
            for name in list(pending):
                if service_ready(name, keys, opts.prefix, robots):
                    pending.remove(name)
                    self.say(f"{name} is up ({time.monotonic() - started:.1f} s)")
            if pending and time.monotonic() > deadline:
                parts = [
                    f"{name} did not come up within {opts.ready_timeout:.0f} s "
                    f"(no liveliness token {self._expected(name)}); last lines:\n"
                    f"{self.children[name].tail()}"
                    for name in pending
                ]
                raise StackError("\n".join(parts))
            time.sleep(0.05)

    def _expected(self, name: str) -> str:
        p = self.options.prefix
        if name in ("simulator", "bridge", "navigator"):
            return " ".join(f"{p}/{r}/alive/{name}" for r in self.options.robot_ids())
        return f"{p}/*/alive/{name}"

    def failed(self) -> list[str]:
        """Names of children that have exited (while the stack was not stopping)."""
        if self._stopped:
            return []
        return [n for n, c in self.children.items() if c.popen and not c.running()]

    def stop(self) -> dict[str, int | None]:
        """Stop every child (services first, router last); idempotent.  Returns exit codes."""
        if self._stopped:
            return self.exit_codes
        self._stopped = True
        services = [c for n, c in self.children.items() if n != "router"]
        for child in reversed(services):
            child.terminate()
        deadline = time.monotonic() + self.options.stop_timeout
        for child in services:
            child.wait(deadline)
        with contextlib.suppress(Exception):
            self._exit.close()  # the watcher session, before its router goes away
        router = self.children.get("router")
        if router is not None:
            router.terminate()
            router.wait(time.monotonic() + self.options.stop_timeout)
        self.exit_codes = {n: c.returncode() for n, c in self.children.items()}
        return self.exit_codes

    def unclean(self) -> list[str]:
        """After :meth:`stop`: children that needed SIGKILL or exited with an error."""
        bad = []
        for name, child in self.children.items():
            rc = child.returncode()
            if child.killed:
                bad.append(f"{name} (did not stop within {self.options.stop_timeout:.0f} s, "
                           "killed)")
            elif rc not in (0, -signal.SIGTERM, None):
                bad.append(f"{name} (exit code {rc})")
        return bad


@contextlib.contextmanager
def start_stack(
    options: StackOptions | None = None, sink: LogSink | None = None, **overrides: Any,
) -> Iterator[Stack]:
    """Start a :class:`Stack` (``StackOptions`` fields as keyword overrides) and stop it."""
    opts = dataclasses.replace(options or StackOptions(), **overrides)
    with Stack(opts, sink) as stack:
        yield stack


# -- command line -----------------------------------------------------------------------
def add_up_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``twr up`` (also used by ``python -m twr.services.tools.launcher``);
    ``--zenoh-mode`` is the services' ``--mode``."""
    add_zenoh_args(parser, default_mode="client", mode_flags=("--zenoh-mode",))
    parser.set_defaults(zenoh_listen=None)
    up = parser.add_argument_group("stack")
    up.add_argument("--no-router", action="store_true",
                    help="do not start a router; use the one at --connect "
                         f"(default {DEFAULT_ROUTER})")
    up.add_argument("--router-config", metavar="FILE", default=None,
                    help="zenoh config file for the router (--config goes to the services)")
    up.add_argument("--secure", metavar="DIR", default=None,
                    help="user/password authentication and access control: configs and "
                    "credentials in DIR, generated if missing (docs/SECURITY.md)")
    up.add_argument("--tls", action="store_true",
                    help="with --secure: generate TLS files; listen on tls/... endpoints")
    up.add_argument("--robots", type=int, default=1, metavar="N",
                    help="number of simulated robots, ids r1..rN (default 1)")
    up.add_argument("--robot-ids", default=None, metavar="LIST",
                    help="comma-separated robot ids for the simulator instead of r1..rN "
                         "(e.g. a1,a2 on machine A of a fleet)")
    up.add_argument("--planner-robots", default=None, metavar="KEYEXPR",
                    help="robots the planner serves, one key chunk (default '*'; a shard: "
                         "'a$*' serves a1, a2, ...)")
    up.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix (default twr)")
    up.add_argument("--robot-file", default=None, metavar="FILE", help="robot parameter file")
    up.add_argument("--time-scale", type=float, default=None, metavar="X",
                    help="simulation seconds per wall second (simulator default if unset)")
    up.add_argument("--gui", action="store_true", help="PyBullet GUI")
    up.add_argument("--map", default=None, metavar="FILE.yaml",
                    help="the simulated world: a map_server map whose occupied cells are "
                    "obstacles (and a laser per robot on twr/<robot>/scan); given to the "
                    "simulator only, the planner takes maps over the wire (twr map)")
    up.add_argument("--db", default=DEFAULT_DB, metavar="PATH",
                    help=f"monitor's metrics database (default {DEFAULT_DB})")
    up.add_argument("--services", default=None, metavar="LIST",
                    help=f"comma-separated services to start (default {','.join(SERVICES)}; "
                    f"with --ros2 {','.join(ROS2_SERVICES)})")
    up.add_argument("--navigate", action="store_true",
                    help="also start the navigator (twr-navigator): a destination put on "
                    "twr/<robot>/goal is routed on a map built from the robot's scans "
                    "(docs/NAVIGATOR.md); with --ros2 the bridge sends goal_pose there")
    ros = parser.add_argument_group("ROS 2 (docs/ROS2.md)")
    ros.add_argument("--ros2", action="store_true",
                     help="ROS 2 robots over rmw_zenoh: the bridge (twr-ros2-bridge) and the "
                     f"TurtleBot3-like simulator (robot file {ROS2_ROBOT} unless --robot-file)")
    ros.add_argument("--no-sim", action="store_true",
                     help="with --ros2: no simulator, the robots are real")
    ros.add_argument("--ros-domain", type=int, default=None, metavar="ID",
                     help="ROS_DOMAIN_ID (default 0)")
    ros.add_argument("--ros-distro", choices=("jazzy", "humble"), default=None,
                     help="the robots' ROS 2 distribution (default jazzy)")
    ros.add_argument("--cmd-vel-type", choices=("twist", "stamped"), default=None,
                     help="cmd_vel as Twist (default) or TwistStamped (a TurtleBot3 on "
                     "Jazzy)")
    ros.add_argument("--ros-namespace", default=None, metavar="TEMPLATE",
                     help="the robots' ROS namespace, {robot} is the id (default '/{robot}'; "
                     "'/' for one robot's plain topics)")
    up.add_argument("--ready-file", default=None, metavar="PATH",
                    help="write a JSON file (pids, endpoints) once every service is up")
    up.add_argument("--ready-timeout", type=float, default=60.0, metavar="S",
                    help="seconds to wait for every service to come up (default 60)")
    up.add_argument("--stop-timeout", type=float, default=10.0, metavar="S",
                    help="seconds between SIGTERM and SIGKILL (default 10)")


def options_from_args(args: argparse.Namespace) -> StackOptions:
    if args.services is not None:
        services = tuple(s.strip() for s in args.services.split(",") if s.strip())
    elif args.ros2:
        services = tuple(s for s in ROS2_SERVICES if not (args.no_sim and s == "simulator"))
    else:
        services = SERVICES
    if getattr(args, "navigate", False) and "navigator" not in services:
        services = (*services, "navigator")
    return StackOptions(
        listen=list(args.zenoh_listen or [DEFAULT_ROUTER]),
        connect=list(args.zenoh_connect) if args.zenoh_connect else None,
        router=not args.no_router,
        services=services,
        robots=args.robots,
        robot_ids_list=[r.strip() for r in args.robot_ids.split(",") if r.strip()]
        if args.robot_ids else None,
        planner_robots=args.planner_robots,
        prefix=args.prefix,
        robot_file=args.robot_file or (ROS2_ROBOT if args.ros2 else None),
        time_scale=args.time_scale,
        gui=args.gui,
        map_file=args.map,
        db=args.db,
        mode=args.zenoh_mode,
        config_file=args.zenoh_config,
        router_config=args.router_config,
        cfg=list(args.zenoh_cfg),
        secure=args.secure,
        tls=args.tls,
        multicast=not args.zenoh_no_multicast,
        ready_timeout=args.ready_timeout,
        stop_timeout=args.stop_timeout,
        ros2=args.ros2,
        ros_domain=args.ros_domain,
        ros_distro=args.ros_distro,
        cmd_vel_type=args.cmd_vel_type,
        ros_namespace=args.ros_namespace,
    )


def _write_ready_file(path: str, stack: Stack) -> None:
    opts = stack.options
    body = {
        "launcher_pid": os.getpid(),
        "pids": stack.pids(),
        "endpoints": stack.endpoints,
        "router": opts.router,
        "prefix": opts.prefix,
        "robots": opts.robot_ids(),
        "services": list(opts.services),
        "db": os.path.abspath(opts.db),
        "wall": time.time(),
    }
    target = Path(path)
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_text(json.dumps(body, indent=2) + "\n")
    os.replace(tmp, target)


def run_up(args: argparse.Namespace) -> int:
    """Run the stack until SIGINT/SIGTERM or a child's death.

    Exit codes: 0 clean stop; 1 a child died or did not stop cleanly; 2 bad options or a
    service did not come up.
    """
    if args.tls and not args.secure:
        print("twr up: --tls needs --secure DIR", file=sys.stderr)
        return 2
    if args.no_router and args.zenoh_listen:
        print("twr up: --listen makes no sense with --no-router (use --connect)",
              file=sys.stderr)
        return 2
    ros_only = [f for f, v in (("--no-sim", args.no_sim), ("--ros-domain", args.ros_domain),
                               ("--ros-distro", args.ros_distro),
                               ("--cmd-vel-type", args.cmd_vel_type),
                               ("--ros-namespace", args.ros_namespace)) if v]
    if ros_only and not args.ros2:
        print(f"twr up: {', '.join(ros_only)} needs --ros2", file=sys.stderr)
        return 2
    opts = options_from_args(args)
    unknown = [s for s in opts.services if s not in KNOWN_SERVICES]
    if unknown:
        print(f"twr up: unknown service(s) {unknown}; known: {list(KNOWN_SERVICES)}",
              file=sys.stderr)
        return 2
    if args.ready_file:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(args.ready_file)

    stop_requested = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop_requested.set()

    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    sink = print_sink()
    stack = Stack(opts, sink, should_abort=stop_requested.is_set)
    code = 0
    try:
        try:
            stack.start()
        except KeyboardInterrupt:
            stack.say("stop requested during start-up")
        except StackError as exc:
            stack.say(f"ERROR: {exc}")
            code = 2
        else:
            if args.ready_file:
                _write_ready_file(args.ready_file, stack)
            stack.say(f"all services up: {', '.join(opts.services) or '(router only)'}"
                      f"; pids {stack.pids()}")
            while not stop_requested.wait(0.2):
                dead = stack.failed()
                if dead:
                    for name in dead:
                        child = stack.children[name]
                        stack.say(f"ERROR: {name} exited unexpectedly with code "
                                  f"{child.returncode()}; last lines:\n{child.tail()}")
                    code = 1
                    break
        stack.say("stopping")
    finally:
        codes = stack.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    bad = stack.unclean()
    if bad and code == 0:
        stack.say(f"ERROR: not stopped cleanly: {', '.join(bad)}")
        code = 1
    stack.say(f"stopped: {' '.join(f'{n}={c}' for n, c in codes.items())}; exit {code}")
    return code


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="twr up", description="Start router, planner, simulator and monitor.",
    )
    add_up_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    return run_up(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
