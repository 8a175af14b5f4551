"""docker/compose.yaml: valid for the real Compose v2 binary, and every command it runs is
accepted by the program it names (console script or ``python -m`` module).

No Docker engine is needed: the PyPI package ``compose-go`` ships the Compose binary, which
validates and normalises a file offline (``config``).  Its ``bin/`` wrapper always exits 0,
so the binary inside the package is called directly.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import shlex
import subprocess
import tomllib
from pathlib import Path
from typing import Any

import pytest
import zenoh

from twr.services.runtime.flags import TX_QUEUE, make_config

REPO = Path(__file__).resolve().parents[1]
COMPOSE_FILE = REPO / "docker" / "compose.yaml"
ROUTER_IMAGE = "eclipse/zenoh:1.10.1"
OUR_SERVICES = ("planner", "simulator", "monitor")
ROS2_SERVICES = ("planner", "bridge", "ros2-simulator", "monitor")  # --profile ros2-sim
# Variables the file interpolates: the test uses their defaults.
COMPOSE_VARS = ("TWR_ROBOTS", "TWR_TIME_SCALE", "TWR_PORT", "TWR_ROBOT_FILE", "TWR_ROBOT_ID",
                "ROS_DOMAIN_ID", "TWR_CMD_VEL_TYPE", "COMPOSE_PROFILES")


def compose_binary() -> Path:
    spec = importlib.util.find_spec("compose")
    if spec is None or spec.origin is None:
        pytest.skip("package compose-go is not installed (pip install compose-go)")
    binary = Path(spec.origin).parent / "docker-compose"
    if not binary.is_file():
        pytest.skip(f"package 'compose' has no docker-compose binary at {binary}")
    return binary


def run_compose(*args: str, **env_vars: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in COMPOSE_VARS} | env_vars
    return subprocess.run(
        [str(compose_binary()), "-f", str(COMPOSE_FILE), *args],
        capture_output=True, text=True, timeout=60, env=env, cwd=REPO,
    )


@pytest.fixture(scope="module")
def config() -> dict[str, Any]:
    result = run_compose("config", "--format", "json")
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def ros2_config() -> dict[str, Any]:
    """The ros2-sim profile (the bridge and the TurtleBot3-like simulator), on the TurtleBot3
    robot file as docker/compose.yaml's header says to run it."""
    result = run_compose("--profile", "ros2-sim", "config", "--format", "json",
                         TWR_ROBOT_FILE="turtlebot3_burger")
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def scripts() -> dict[str, str]:
    with open(REPO / "pyproject.toml", "rb") as fh:
        return dict(tomllib.load(fh)["project"]["scripts"])


def as_argv(command: Any) -> list[str]:
    return shlex.split(command) if isinstance(command, str) else [str(c) for c in command]


def resolve_program(argv: list[str], scripts: dict[str, str]) -> tuple[str, list[str]]:
    """(module, flags) of a command: a console script, or ``python -m module``."""
    if argv[0] in scripts:
        module = scripts[argv[0]].split(":")[0]
        return module, argv[1:]
    if len(argv) >= 3 and argv[0] in ("python", "python3") and argv[1] == "-m":
        return argv[2], argv[3:]
    raise AssertionError(
        f"{argv[0]!r} is neither a console script of pyproject.toml ({sorted(scripts)}) "
        "nor 'python -m <module>'"
    )


def parse_with_program(module: str, flags: list[str], what: str) -> argparse.Namespace:
    """Parse ``flags`` with ``module.build_parser()``; skip (with the reason) if the module
    does not exist yet."""
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{what}: module {module} does not exist yet; flags not checked: "
                    f"{' '.join(flags)}")
    mod = importlib.import_module(module)
    build = getattr(mod, "build_parser", None)
    assert callable(build), f"{what}: {module} has no build_parser() to check flags with"
    parser = build()
    assert isinstance(parser, argparse.ArgumentParser)
    try:
        return parser.parse_args(flags)
    except SystemExit as exc:
        raise AssertionError(
            f"{what}: {module}'s parser rejects {flags} (exit {exc.code}); see stderr"
        ) from exc


def test_compose_file_validates() -> None:
    result = run_compose("config", "-q")
    assert result.returncode == 0, f"compose config -q failed:\n{result.stderr}"


def test_compose_binary_rejects_a_broken_file(tmp_path: Path) -> None:
    # The check above means something only if the binary does fail on bad files.
    bad = tmp_path / "compose.yaml"
    bad.write_text("services:\n  a:\n    image: x\n    depends_on: [nope]\n")
    result = subprocess.run(
        [str(compose_binary()), "-f", str(bad), "config", "-q"],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode != 0


def test_services_present(config: dict[str, Any]) -> None:
    assert set(config["services"]) == {"router", *OUR_SERVICES}
    assert config["services"]["router"]["image"] == ROUTER_IMAGE


def test_ros2_profiles(ros2_config: dict[str, Any], scripts: dict[str, str]) -> None:
    assert set(ros2_config["services"]) == {"router", *ROS2_SERVICES}  # no torque simulator
    real = run_compose("--profile", "ros2", "config", "--services")
    assert set(real.stdout.split()) == {"router", "planner", "bridge", "monitor"}
    for service in ROS2_SERVICES:
        svc = ros2_config["services"][service]
        module, flags = resolve_program(as_argv(svc["command"]), scripts)
        args = parse_with_program(module, flags, f"service {service}")
        assert args.zenoh_connect == ["tcp/router:7447"] and args.zenoh_no_multicast
        assert args.robot_file == "turtlebot3_burger"  # every service, one robot
        test = as_argv(svc["healthcheck"]["test"])[1:]
        hmod, hflags = resolve_program(test, scripts)
        assert parse_with_program(hmod, hflags, f"health check of {service}").service == (
            "simulator" if service == "ros2-simulator" else service)
    sim = as_argv(ros2_config["services"]["ros2-simulator"]["command"])
    assert "--ros2" in sim


def test_router_config_file(config: dict[str, Any]) -> None:
    router = config["services"]["router"]
    argv = as_argv(router["command"])
    assert argv[:1] == ["-c"], argv
    target = argv[1]
    mounts = {v["target"]: v for v in router.get("volumes", [])}
    assert target in mounts, f"router config {target} is not mounted"
    source = Path(mounts[target]["source"])
    assert source.is_file(), source
    conf = zenoh.Config.from_file(str(source))  # the same config parser as zenohd's
    assert json.loads(conf.get_json("mode")) == "router"
    endpoints = json.loads(conf.get_json("listen/endpoints"))
    assert any(ep.endswith(":7447") for ep in endpoints), endpoints
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    for key, value in TX_QUEUE.items():  # the references' queue, as the services' own
        assert json.loads(conf.get_json(key)) == json.loads(value), key
    published = [p for p in router.get("ports", []) if int(p["target"]) == 7447]
    assert published, "router port 7447 is not published"
    assert all(p.get("host_ip") == "127.0.0.1" for p in published), published


@pytest.mark.parametrize("service", OUR_SERVICES)
def test_service_uses_our_image(config: dict[str, Any], service: str) -> None:
    svc = config["services"][service]
    assert svc["build"]["dockerfile"] == "docker/Dockerfile"
    assert Path(svc["build"]["context"]).resolve() == REPO
    assert (REPO / "docker" / "Dockerfile").is_file()


@pytest.mark.parametrize("service", OUR_SERVICES)
def test_service_command_is_accepted(
    config: dict[str, Any], scripts: dict[str, str], service: str,
) -> None:
    argv = as_argv(config["services"][service]["command"])
    module, flags = resolve_program(argv, scripts)
    args = parse_with_program(module, flags, f"service {service}")
    assert args.zenoh_connect == ["tcp/router:7447"]
    assert args.zenoh_no_multicast is True


@pytest.mark.parametrize("service", OUR_SERVICES)
def test_healthcheck_command_is_accepted(
    config: dict[str, Any], scripts: dict[str, str], service: str,
) -> None:
    test = as_argv(config["services"][service]["healthcheck"]["test"])
    assert test[0] in ("CMD", "CMD-SHELL")
    argv = test[1:] if test[0] == "CMD" else shlex.split(test[1])
    module, flags = resolve_program(argv, scripts)
    assert module == "twr.services.tools.healthcheck"
    args = parse_with_program(module, flags, f"health check of {service}")
    assert args.service == service
    assert args.zenoh_connect == ["tcp/router:7447"]


def test_depends_on_conditions(config: dict[str, Any]) -> None:
    services = config["services"]
    for name in OUR_SERVICES:
        deps = services[name].get("depends_on", {})
        assert "router" in deps, f"{name} does not depend on the router"
        for dep, spec in deps.items():
            assert spec["condition"] in ("service_started", "service_healthy"), (name, dep)
            if spec["condition"] == "service_healthy":
                assert "healthcheck" in services[dep], f"{name} waits for {dep}'s health"


def test_metrics_database_on_named_volume(config: dict[str, Any], scripts: dict[str, str]) -> None:
    monitor = config["services"]["monitor"]
    argv = as_argv(monitor["command"])
    db = argv[argv.index("--db") + 1]
    db_dir = str(Path(db).parent)
    named = {v["target"]: v for v in monitor.get("volumes", []) if v["type"] == "volume"}
    assert db_dir in named, f"--db {db}: {db_dir} is not a named volume ({named})"
    assert named[db_dir]["source"] in config.get("volumes", {})


def test_dockerfile_copies_existing_paths() -> None:
    dockerfile = (REPO / "docker" / "Dockerfile").read_text()
    froms = [line.split()[1] for line in dockerfile.splitlines() if line.startswith("FROM ")]
    assert froms and all(image == "python:3.11-slim" for image in froms), froms
    for line in dockerfile.splitlines():
        words = line.split()
        if not words or words[0] != "COPY" or any(w.startswith("--from") for w in words):
            continue
        sources = words[1:-1]
        # A wildcard may match nothing as long as another source of the line matches.
        assert any(list(REPO.glob(src)) for src in sources), line
        for src in sources:
            if "*" not in src:
                assert (REPO / src).exists(), f"{line}: {src} is not in the repository"


def test_services_queue_references_deeper_than_zenohs_defaults(tmp_path: Path) -> None:
    """Every service's config (services/zenoh_flags.py) keeps more REAL_TIME batches and waits
    longer before dropping one than Zenoh's defaults (the references of a fleet were dropped
    with those), and a config file that sets its own values keeps them."""
    default = zenoh.Config()
    conf = make_config(mode="client", connect=["tcp/127.0.0.1:7447"])
    for key, value in TX_QUEUE.items():
        assert json.loads(conf.get_json(key)) == json.loads(value)
        assert json.loads(value) > json.loads(default.get_json(key)), key
    own = tmp_path / "own.json5"
    own.write_text('{transport: {link: {tx: {queue: {size: {real_time: 3}}}}}}')
    conf = make_config(mode="client", config_file=str(own))
    assert json.loads(conf.get_json("transport/link/tx/queue/size/real_time")) == 3
    assert json.loads(conf.get_json(
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop")) == 10000
