"""The router (``python -m twr.services.router``) and the launcher (``twr up``).

System tests start real processes with Zenoh sessions on 127.0.0.1, multicast scouting off,
and stop only what they started, by PID.  Besides the real services (whichever exist), a
fake service written to a temporary directory exercises readiness, a child's death, the
readiness timeout and the SIGKILL fallback.

``TWR_TEST_SERVICES=simulator,monitor`` restricts the "available services" test to a subset
(e.g. while one service is broken).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from tests.procs import (
    NO_MULTICAST,
    REPO,
    alive_tokens,
    client_config,
    endpoint,
    free_port,
    proc_group,
    wait_for,
)
from twr.services.tools import launcher
from twr.services.tools.launcher import SERVICES, Stack, StackError, StackOptions, service_ready

READY_TIMEOUT = 90.0  # first imports of scipy / pybullet can be slow on a cold machine


# ---------------------------------------------------------------------------------------
# helpers
def existing_services() -> list[str]:
    return [s for s in SERVICES if importlib.util.find_spec(launcher.MODULES[s]) is not None]


def pid_gone(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return "\nState:\tZ" in status  # a zombie is dead, only not reaped yet


def parse_flags(module: str, flags: list[str]) -> argparse.Namespace:
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"module {module} does not exist yet; flags not checked: {flags}")
    build = getattr(importlib.import_module(module), "build_parser", None)
    assert callable(build), f"{module} has no build_parser() to check the launcher's flags with"
    try:
        return build().parse_args(flags)
    except SystemExit as exc:
        raise AssertionError(f"{module} rejects the launcher's flags {flags}") from exc


FAKE_SERVICE = '''
"""A stand-in for a twr service, for the launcher's tests."""
import argparse
import signal
import sys
import threading
import time

import zenoh

from twr.services.runtime.flags import add_zenoh_args, config_from_args


def main():
    p = argparse.ArgumentParser()
    add_zenoh_args(p)
    for flag in ("--prefix", "--robots", "--robot-file", "--db", "--time-scale"):
        p.add_argument(flag, default=None)
    p.add_argument("--gui", action="store_true")
    p.add_argument("--name", required=True)
    p.add_argument("--die-after", type=float, default=None)
    p.add_argument("--ignore-term", action="store_true")
    p.add_argument("--no-token", action="store_true")
    args = p.parse_args()
    prefix = args.prefix or "twr"
    stop = threading.Event()
    if args.ignore_term:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    else:
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with zenoh.open(config_from_args(args, retry_connect=True)) as session:
        if args.name == "simulator":
            keys = [f"{prefix}/r{i}/alive/simulator" for i in range(1, int(args.robots) + 1)]
        else:
            keys = [f"{prefix}/_{args.name}/alive/{args.name}"]
        tokens = [] if args.no_token else [session.liveliness().declare_token(k) for k in keys]
        print(f"fake {args.name} up: {keys if tokens else 'no tokens'}", flush=True)
        start = time.monotonic()
        while not stop.wait(0.05):
            if args.die_after is not None and time.monotonic() - start > args.die_after:
                print(f"fake {args.name} dying", flush=True)
                return 3
        for token in tokens:
            token.undeclare()
    print(f"fake {args.name} stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
'''


@pytest.fixture
def fake_modules(tmp_path: Path) -> Path:
    """Writes the fake service module ``fake_twr_service`` into ``tmp_path``."""
    path = tmp_path / "fake_twr_service.py"
    path.write_text(FAKE_SERVICE)
    return path


def fake_options(tmp_path: Path, **extra: list[str]) -> StackOptions:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), str(REPO), env.get("PYTHONPATH", "")])
    opts = StackOptions(
        listen=[endpoint(free_port())], multicast=False, db=str(tmp_path / "m.db"),
        ready_timeout=20.0, stop_timeout=5.0, env=env, cwd=str(REPO), robots=2,
    )
    opts.modules = {**launcher.MODULES, **{s: "fake_twr_service" for s in SERVICES}}
    opts.extra_args = {s: ["--name", s, *extra.get(s, [])] for s in SERVICES}
    return opts


class Lines:
    """A log sink that keeps every (name, line)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.items: list[tuple[str, str]] = []

    def __call__(self, name: str, line: str) -> None:
        with self._lock:
            self.items.append((name, line))

    def text(self) -> str:
        with self._lock:
            return "\n".join(f"{n}| {line}" for n, line in self.items)


# ---------------------------------------------------------------------------------------
# no processes
def test_service_ready_rules() -> None:
    keys = {"twr/_planner/alive/planner", "twr/r1/alive/simulator", "twr/r1/alive/monitor"}
    assert service_ready("planner", keys, "twr", ["r1"])
    assert service_ready("monitor", keys, "twr", ["r1"])
    assert service_ready("simulator", keys, "twr", ["r1"])
    assert not service_ready("simulator", keys, "twr", ["r1", "r2"])
    assert not service_ready("planner", keys, "other", ["r1"])
    assert not service_ready("planner", {"twr/r1/alive/planner2"}, "twr", ["r1"])


def test_command_lines_default() -> None:
    opts = StackOptions(listen=["tcp/0.0.0.0:7447"], robots=3, db="x.db", time_scale=2.0)
    argvs = launcher.command_lines(opts)
    assert list(argvs) == ["router", "planner", "simulator", "monitor"]
    assert argvs["router"][1:] == ["-m", "twr.services.router", "--listen", "tcp/0.0.0.0:7447"]
    for name in SERVICES:
        assert argvs[name][:3] == [sys.executable, "-m", launcher.MODULES[name]]
        assert "--connect" in argvs[name]
        assert argvs[name][argvs[name].index("--connect") + 1] == "tcp/127.0.0.1:7447"
    sim = argvs["simulator"]
    assert sim[sim.index("--robots") + 1] == "3"
    assert sim[sim.index("--time-scale") + 1] == "2.0"
    assert argvs["monitor"][argvs["monitor"].index("--db") + 1] == os.path.abspath("x.db")


def test_the_map_goes_to_the_simulator_only() -> None:
    args = launcher.build_parser().parse_args(["--map", "room.yaml", "--robots", "2"])
    argvs = launcher.command_lines(launcher.options_from_args(args))
    sim = argvs["simulator"]
    assert sim[sim.index("--map") + 1] == os.path.abspath("room.yaml")
    assert all("--map" not in argvs[name] for name in ("router", "planner", "monitor"))
    parsed = parse_flags(sim[2], sim[3:])
    assert parsed.map == os.path.abspath("room.yaml")
    args = launcher.build_parser().parse_args(["--ros2", "--map", "room.yaml"])
    argvs = launcher.command_lines(launcher.options_from_args(args))
    assert "--map" in argvs["simulator"] and "--map" not in argvs["bridge"]


def test_command_lines_no_router() -> None:
    opts = StackOptions(router=False, connect=["tcp/10.0.0.1:7447"], multicast=False)
    argvs = launcher.command_lines(opts)
    assert "router" not in argvs
    assert all("--no-multicast-scouting" in argv for argv in argvs.values())


@pytest.mark.parametrize("name", ["router", *SERVICES])
def test_launcher_flags_are_accepted(name: str) -> None:
    opts = StackOptions(
        listen=["tcp/127.0.0.1:7447"], multicast=False, robots=2, robot_file="robot.toml",
        time_scale=2.0, gui=True, cfg=["transport/unicast/max_links:1"],
    )
    argv = launcher.command_lines(opts)[name]
    args = parse_flags(argv[2], argv[3:])
    assert args.zenoh_no_multicast is True
    if name != "router":
        assert args.zenoh_connect == ["tcp/127.0.0.1:7447"]
        assert args.prefix == "twr"


@pytest.mark.parametrize("name", launcher.ROS2_SERVICES)
def test_ros2_stack_flags_are_accepted(name: str) -> None:
    args = launcher.build_parser().parse_args(
        ["--ros2", "--robots", "2", "--ros-domain", "7", "--ros-distro", "humble",
         "--cmd-vel-type", "stamped", "--ros-namespace", "/tb3_{robot}",
         "--no-multicast-scouting"])
    opts = launcher.options_from_args(args)
    assert opts.services == launcher.ROS2_SERVICES and opts.robot_file == launcher.ROS2_ROBOT
    argv = launcher.command_lines(opts)[name]
    parsed = parse_flags(argv[2], argv[3:])
    assert parsed.robot_file == launcher.ROS2_ROBOT
    if name in ("bridge", "simulator"):
        assert (parsed.ros_domain, parsed.ros_distro, parsed.cmd_vel_type) == (
            7, "humble", "stamped")
        dest = "namespace" if name == "bridge" else "ros_namespace"
        assert getattr(parsed, dest) == "/tb3_{robot}"
    if name == "bridge":
        assert parsed.robot_id == ["r1", "r2"]
    if name == "simulator":
        assert parsed.ros2 is True and parsed.robots == 2


def test_ros2_options() -> None:
    args = launcher.build_parser().parse_args(["--ros2", "--no-sim"])
    assert launcher.options_from_args(args).services == ("planner", "bridge", "monitor")
    args = launcher.build_parser().parse_args(["--ros2", "--robot-file", "mine.toml"])
    assert launcher.options_from_args(args).robot_file == "mine.toml"
    assert launcher.service_ready("bridge", {"twr/r1/alive/bridge"}, "twr", ["r1"])
    assert not launcher.service_ready("bridge", {"twr/r1/alive/bridge"}, "twr", ["r1", "r2"])
    for bad in (["--no-sim"], ["--ros-domain", "3"], ["--cmd-vel-type", "stamped"]):
        assert launcher.run_up(launcher.build_parser().parse_args(bad)) == 2


def test_up_parser_defaults() -> None:
    args = launcher.build_parser().parse_args([])
    opts = launcher.options_from_args(args)
    assert opts.listen == ["tcp/127.0.0.1:7447"]
    assert opts.endpoints() == ["tcp/127.0.0.1:7447"]
    assert opts.router and opts.robots == 1 and opts.services == SERVICES
    assert opts.db == "./twr-metrics.db"
    args = launcher.build_parser().parse_args(["--no-router", "--services", "planner"])
    opts = launcher.options_from_args(args)
    assert not opts.router and opts.services == ("planner",)
    assert opts.endpoints() == ["tcp/127.0.0.1:7447"]


# ---------------------------------------------------------------------------------------
# the router alone
@pytest.mark.system
def test_router_routes_pubsub_and_queries() -> None:
    ep = endpoint(free_port())
    with proc_group() as group:
        router = group.python("router", "twr.services.router", "--listen", ep, *NO_MULTICAST)
        wait_for(lambda: "listening on" in router.log(), 20, "the router's ready line")
        got: list[str] = []
        lock = threading.Lock()

        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                got.append(sample.payload.to_bytes().decode())

        def on_query(query: zenoh.Query) -> None:
            query.reply("test/q/answer", b"42")

        with zenoh.open(client_config(ep)) as a, zenoh.open(client_config(ep)) as b:
            sub = a.declare_subscriber("test/pub/**", on_sample)
            queryable = a.declare_queryable("test/q/answer", on_query)
            token = a.liveliness().declare_token("test/alive/a")
            time.sleep(0.3)  # let the declarations reach b through the router
            b.put("test/pub/x", "hello")
            wait_for(lambda: got == ["hello"], 5, "the sample through the router")
            replies = list(b.get("test/q/*", timeout=5))
            assert [r.ok.payload.to_bytes() for r in replies if r.ok] == [b"42"]
            assert alive_tokens(b, "test/alive/*", timeout=5) == {"test/alive/a"}
            token.undeclare()
            queryable.undeclare()
            sub.undeclare()
        assert router.stop(signal.SIGTERM, timeout=10) == 0, router.log()
        assert "stopping" in router.log()


@pytest.mark.system
def test_router_fails_on_busy_port() -> None:
    ep = endpoint(free_port())
    with proc_group() as group:
        first = group.python("router", "twr.services.router", "--listen", ep, *NO_MULTICAST)
        wait_for(lambda: "listening on" in first.log(), 20, "the first router")
        second = group.python("router2", "twr.services.router", "--listen", ep, *NO_MULTICAST)
        assert second.popen.wait(20) == 1
        assert "cannot open" in second.log()


# ---------------------------------------------------------------------------------------
# the launcher as a program
def launcher_argv(tmp_path: Path, services: list[str], *extra: str):
    ready = tmp_path / "ready.json"
    db = tmp_path / "metrics.db"
    argv = [
        sys.executable, "-m", "twr.services.tools.launcher", "--listen", endpoint(free_port()),
        *NO_MULTICAST, "--db", str(db), "--ready-file", str(ready),
        "--ready-timeout", str(READY_TIMEOUT), "--services", ",".join(services), *extra,
    ]
    return argv, ready


@pytest.mark.system
@pytest.mark.parametrize("which", ["router-only", "available", "all"])
def test_launcher_ready_and_clean_shutdown(tmp_path: Path, which: str) -> None:
    if which == "router-only":
        services: list[str] = []
    elif which == "available":
        wanted = os.environ.get("TWR_TEST_SERVICES")
        services = ([s for s in wanted.split(",") if s] if wanted is not None
                    else existing_services())
    else:
        missing = [launcher.MODULES[s] for s in SERVICES if s not in existing_services()]
        if missing:
            pytest.skip(f"full stack: modules not written yet: {missing}")
        services = list(SERVICES)
    argv, ready = launcher_argv(tmp_path, services, "--robots", "2")
    with proc_group() as group:
        up = group.start("launcher", argv)
        wait_for(lambda: ready.exists() or not up.alive(), READY_TIMEOUT + 10,
                 "the launcher's ready file")
        assert up.alive(), f"launcher exited with {up.popen.returncode}:\n{up.log()}"
        info = json.loads(ready.read_text())
        pids = info["pids"]
        assert set(pids) == {"router", *services}
        assert info["launcher_pid"] == up.popen.pid
        assert all(not pid_gone(pid) for pid in pids.values())
        # The tokens are visible to anyone on the router.
        if services:
            with zenoh.open(client_config(info["endpoints"][0])) as session:
                keys = alive_tokens(session, "twr/*/alive/*", timeout=5)
            for name in services:
                assert service_ready(name, keys, "twr", ["r1", "r2"]), (name, keys)
        code = up.stop(signal.SIGTERM, timeout=30)
        log = up.log()
        assert code == 0, log
        assert "exit 0" in log.splitlines()[-1], log[-3000:]
        gone = {name: pid_gone(pid) for name, pid in pids.items()}
        assert all(gone.values()), f"children still there: {gone}\n{log[-3000:]}"
        lines = log.splitlines()
        router_stop = max(i for i, line in enumerate(lines) if line.startswith("router"))
        for name in services:  # the router stops last
            assert max(i for i, line in enumerate(lines) if line.startswith(name)) < router_stop


@pytest.mark.system
def test_launcher_no_router_without_router_fails_fast(tmp_path: Path) -> None:
    argv = [sys.executable, "-m", "twr.services.tools.launcher", "--no-router",
            "--connect", endpoint(free_port()), *NO_MULTICAST, "--services", "",
            "--ready-timeout", "2"]
    result = subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=REPO)
    assert result.returncode == 2, result.stdout + result.stderr
    assert "existing router" in result.stdout and "not reachable" in result.stdout


# ---------------------------------------------------------------------------------------
# the Stack with fake services
@pytest.mark.system
def test_stack_with_fake_services(tmp_path: Path, fake_modules: Path) -> None:
    sink = Lines()
    opts = fake_options(tmp_path)
    with launcher.start_stack(opts, sink, robots=2) as stack:
        pids = stack.pids()
        assert set(pids) == {"router", *SERVICES}
        assert {"twr/r1/alive/simulator", "twr/r2/alive/simulator"} <= stack.alive_tokens()
        assert stack.failed() == []
    assert stack.exit_codes == {"router": 0, "planner": 0, "simulator": 0, "monitor": 0}
    assert stack.unclean() == []
    assert all(pid_gone(pid) for pid in pids.values())
    text = sink.text()
    for name in SERVICES:
        assert f"{name}| fake {name} stopped" in text


@pytest.mark.system
def test_stack_reports_a_dead_child(tmp_path: Path, fake_modules: Path) -> None:
    opts = fake_options(tmp_path, planner=["--die-after", "0.5"])
    with Stack(opts, Lines()) as stack:
        wait_for(lambda: stack.failed() != [], 20, "the planner's death")
        assert stack.failed() == ["planner"]
        assert "fake planner dying" in stack.children["planner"].tail()
    assert stack.exit_codes["planner"] == 3
    assert stack.exit_codes["router"] == 0


@pytest.mark.system
def test_stack_readiness_timeout_names_the_service(
    tmp_path: Path, fake_modules: Path,
) -> None:
    opts = fake_options(tmp_path, monitor=["--no-token"])
    opts.ready_timeout = 5.0
    stack = Stack(opts, Lines())
    with pytest.raises(StackError) as err:
        stack.__enter__()
    message = str(err.value)
    assert "monitor did not come up" in message
    assert "fake monitor up: no tokens" in message  # its last log lines
    assert "planner" not in message.split("monitor did not come up")[0]
    assert all(pid_gone(pid) for pid in stack.pids().values())


@pytest.mark.system
def test_stack_kills_a_child_that_ignores_sigterm(
    tmp_path: Path, fake_modules: Path,
) -> None:
    opts = fake_options(tmp_path, simulator=["--ignore-term"])
    opts.stop_timeout = 1.0
    with Stack(opts, Lines()) as stack:
        pids = stack.pids()
    assert stack.children["simulator"].killed
    assert stack.exit_codes["simulator"] == -signal.SIGKILL
    assert any(item.startswith("simulator") for item in stack.unclean())
    assert all(pid_gone(pid) for pid in pids.values())


@pytest.mark.system
def test_run_up_exits_1_when_a_child_dies(
    tmp_path: Path, fake_modules: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    for name in SERVICES:
        monkeypatch.setitem(launcher.MODULES, name, "fake_twr_service")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), str(REPO)]))
    args = launcher.build_parser().parse_args([
        "--listen", endpoint(free_port()), *NO_MULTICAST, "--services", "planner",
        "--db", str(tmp_path / "m.db"), "--ready-timeout", "20",
    ])
    # The fake needs --name; the command line has no such option, so it is patched in.
    real = launcher.command_lines

    def with_name(opts: StackOptions) -> dict[str, list[str]]:
        argvs = real(opts)
        argvs["planner"] += ["--name", "planner", "--die-after", "0.5"]
        return argvs

    monkeypatch.setattr(launcher, "command_lines", with_name)
    assert launcher.run_up(args) == 1
    out = capsys.readouterr().out
    assert "planner exited unexpectedly with code 3" in out
    assert "router=0" in out


def test_navigate_adds_the_navigator_and_the_bridge_sends_it_goal_pose() -> None:
    args = launcher.build_parser().parse_args(["--navigate", "--robots", "2",
                                               "--no-multicast-scouting"])
    opts = launcher.options_from_args(args)
    assert opts.services == (*SERVICES, "navigator")
    argv = launcher.command_lines(opts)["navigator"]
    assert argv[2] == "twr.services.navigator"
    parsed = parse_flags(argv[2], argv[3:])
    assert parsed.robot_id == ["r1", "r2"] and parsed.zenoh_no_multicast
    assert launcher.service_ready("navigator", {"twr/r1/alive/navigator"}, "twr", ["r1"])
    assert not launcher.service_ready("navigator", {"twr/r1/alive/navigator"}, "twr",
                                      ["r1", "r2"])
    ros = launcher.options_from_args(launcher.build_parser().parse_args(["--ros2",
                                                                         "--navigate"]))
    assert ros.services == (*launcher.ROS2_SERVICES, "navigator")
    bridge = parse_flags("twr.services.ros2_bridge", launcher.command_lines(ros)["bridge"][3:])
    assert bridge.navigate is True
    plain = launcher.options_from_args(launcher.build_parser().parse_args(["--ros2"]))
    assert "--navigate" not in launcher.command_lines(plain)["bridge"]
