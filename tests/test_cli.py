"""The ``twr`` command line: offline planning, export, figure, bad inputs, Zenoh paths.

The Zenoh tests use a real router session opened in this process on a free 127.0.0.1 port
(multicast scouting off) and tiny queryables standing in for the planner and the monitor.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.procs import REPO, client_config, endpoint, free_port, router_config
from twr.planner import Trajectory
from twr.planner.goal_fields import GOAL_FIELDS, GoalField
from twr.planner.scenario import load_case
from twr.services.tools import cli
from twr.services.wire.goals import GOAL_KEYS, goal_from_value

WAYPOINTS = "[[0, 0], [1, 0], [1, 1]]"
ZFLAGS = ["--no-multicast-scouting"]


def run_cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "twr.services.tools.cli", *args], capture_output=True, text=True,
        timeout=timeout, cwd=REPO, env=env,
    )


# ---------------------------------------------------------------------- twr plan
def test_plan_inline_writes_document(tmp_path: Path) -> None:
    out = tmp_path / "traj.json"
    res = run_cli("plan", "--waypoints", WAYPOINTS, "--out", str(out))
    assert res.returncode == 0, res.stderr
    traj = Trajectory.from_json(out.read_text())
    doc = json.loads(out.read_text())
    assert traj.duration == pytest.approx(doc["duration"], abs=1e-9)
    assert doc["samples"]["rate"] == 100.0
    assert len(doc["samples"]["t"]) == pytest.approx(doc["duration"] * 100, abs=2)
    # The summary names the figures of merit.
    for word in ("duration", "Rbar_p", "max R_v", "max R_tau", "planning time", "segments"):
        assert word in res.stdout
    assert f"{traj.duration:.3f} s" in res.stdout


def test_plan_from_json_file_and_msgpack(tmp_path: Path) -> None:
    wp = tmp_path / "wp.json"
    wp.write_text(WAYPOINTS)
    out_json = tmp_path / "a.json"
    out_mp = tmp_path / "a.msgpack"
    assert cli.main(["plan", "--waypoints", str(wp), "--out", str(out_json)]) == 0
    assert cli.main(["plan", "--waypoints", WAYPOINTS, "--out", str(out_mp), "--rate", "0"]) == 0
    a = Trajectory.from_json(out_json.read_text())
    b = Trajectory.from_msgpack(out_mp.read_bytes())
    assert a.duration == pytest.approx(b.duration, rel=1e-12)
    assert out_mp.read_bytes()[:1] != b"{"


def test_plan_options_reach_the_planner(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    out = tmp_path / "t.json"
    code = cli.main(["plan", "--waypoints", "[[0,0],[1,0]]", "--final-heading", "1.5708",
                     "--start-heading", "0", "--r", "0.05", "--m", "4", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    traj = Trajectory.from_json(out.read_text())
    assert traj.end_pose[2] == pytest.approx(1.5708, abs=1e-3)
    assert "bezier5" in traj.segment_kinds()


def test_plan_moving_start_without_heading(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """--start-heading defaults to facing the first way-point, at rest or moving."""
    out = tmp_path / "t.json"
    code = cli.main(["plan", "--waypoints", "[[0, 0], [0.6, 0.8], [0, 1.5]]",
                     "--start-speed", "0.2", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    first = Trajectory.from_json(out.read_text()).sample(0.0)
    assert first.v[0] == pytest.approx(0.2) and first.yaw[0] == pytest.approx(math.atan2(0.8, 0.6))


def test_plan_case_I(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "case.json"
    assert cli.main(["plan", "--case", "I", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Case I" in text and "paper: 66.6 %" in text
    assert Trajectory.from_json(out.read_text()).duration > 0.0


def test_plan_user_scenario(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    doc = load_case("I")
    doc["name"] = "mine"
    path = tmp_path / "s.json"
    path.write_text(json.dumps(doc))
    assert cli.main(["plan", "--scenario", str(path)]) == 0
    assert capsys.readouterr().out.startswith("mine:")


@pytest.mark.parametrize("case", ["II", "III"])
def test_plan_later_cases(case: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["plan", "--case", case]) == 0
    paper = load_case(case)["paper"]["rbar_p"]
    assert f"paper: {100 * paper:.1f} %" in capsys.readouterr().out


def test_plot_png(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    png = tmp_path / "fig.png"
    t0 = time.perf_counter()
    assert cli.main(["plan", "--waypoints", WAYPOINTS, "--plot", str(png)]) == 0
    elapsed = time.perf_counter() - t0
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert 30_000 < len(data) < 3_000_000
    img = mpimg.imread(str(png))
    h, w = img.shape[:2]
    assert w > 1000 and h > 600
    dark = img[..., :3].mean(axis=2) < 0.9
    # Each panel region holds drawn pixels: path on the left half, three stacked on the right.
    regions = {
        "path": dark[int(0.1 * h):int(0.9 * h), int(0.08 * w):int(0.48 * w)],
        "speeds": dark[int(0.07 * h):int(0.3 * h), int(0.6 * w):int(0.98 * w)],
        "torques": dark[int(0.38 * h):int(0.6 * h), int(0.6 * w):int(0.98 * w)],
        "R_p": dark[int(0.7 * h):int(0.9 * h), int(0.6 * w):int(0.98 * w)],
    }
    for name, region in regions.items():
        assert region.mean() > 0.01, name
    assert elapsed < 30.0  # generous: imports included, slow CI machines


def test_plot_fast_and_rp_comparison(tmp_path: Path) -> None:
    from twr import planner
    from twr.services.tools import plot

    robot = planner.load_robot()
    traj = planner.Planner(robot).plan(planner.StartState((0.0, 0.0), None, 0.0),
                                       [[1.0, 0.0], [1.0, 1.0]])
    assert traj.duration > 8.0
    plot.plot_trajectory(traj, tmp_path / "warm.png")  # fonts, mathtext caches
    t0 = time.perf_counter()
    plot.plot_trajectory(traj, tmp_path / "a.png")
    assert time.perf_counter() - t0 < 4.0
    other = planner.Planner(robot).plan(planner.StartState((0.0, 0.0), 0.0, 0.0),
                                        [[0.5, 0.0], [0.8, 0.4]])
    rbars = []
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    rbars = plot.plot_rp(ax, {"L": traj, "bend": other})
    styles = [line.get_linestyle() for line in ax.get_lines()[:2]]
    plt.close(fig)
    assert styles == ["-", "--"]
    assert rbars[0] == pytest.approx(traj.metrics().rbar_p)
    plot.plot_rp_comparison([("L", traj), ("bend", other)], tmp_path / "rp.png")
    assert (tmp_path / "rp.png").stat().st_size > 10_000


def test_footprint_polygons() -> None:
    from twr import planner
    from twr.services.tools.plot import footprint_polygons

    robot = planner.load_robot()
    body, wheels = footprint_polygons(robot, np.array([1.0]), np.array([2.0]),
                                      np.array([np.pi / 2]))
    assert body.shape == (1, 4, 2) and wheels.shape == (2, 4, 2)
    g = robot.geometry
    # Rotated by 90 degrees: the chassis length lies along y.
    assert np.ptp(body[0, :, 1]) == pytest.approx(g.chassis_length)
    assert np.ptp(body[0, :, 0]) == pytest.approx(g.chassis_width)
    # The right wheel (index 0) is at -L along the robot's y, i.e. +x in the world here.
    assert wheels[0, :, 0].mean() == pytest.approx(1.0 + robot.half_track)
    assert wheels[1, :, 0].mean() == pytest.approx(1.0 - robot.half_track)


# ---------------------------------------------------------------------- bad inputs
@pytest.mark.parametrize(
    ("args", "code", "words"),
    [
        (["--waypoints", "[[0, 0], [1, NaN]]"], 3, ["invalid_waypoints", "points"]),
        (["--waypoints", "[[0, 0]]"], 2, ["waypoints", "at least 2"]),
        (["--waypoints", "[[0, 0], [1]]"], 2, ["waypoints[1]"]),
        (["--waypoints", WAYPOINTS, "--m", "2"], 3, ["invalid_field", "--m must"]),
        (["--waypoints", WAYPOINTS, "--mode", "bogus"], 3, ["unknown_mode", "mode"]),
        (["--waypoints", WAYPOINTS, "--r", "5"], 3, ["invalid_path_parameter", "r = 5"]),
        (["--waypoints", "/no/such/file.json"], 2, ["unreadable_file", "--waypoints"]),
        (["--waypoints", "[[0, 0], [1, 0"], 2, ["invalid_json", "--waypoints"]),
        (["--waypoints", WAYPOINTS, "--robot", "/no/such/robot.toml"], 3, ["invalid_robot"]),
        (["--waypoints", WAYPOINTS, "--rate", "-5"], 2, ["rate"]),
        (["--waypoints", WAYPOINTS, "--start-speed", "-1"], 3, ["start speed"]),
        (["--scenario", "/no/such/scenario.json"], 2, ["--scenario"]),
        (["--case", "IV"], 2, ["--case"]),
        ([], 2, ["--waypoints"]),
        (["--waypoints", WAYPOINTS, "--m", "three"], 2, ["--m"]),
    ],
)
def test_plan_bad_input(args: list[str], code: int, words: list[str],
                        capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["plan", *args]) == code
    err = capsys.readouterr().err
    for word in words:
        assert word in err, err
    if code == 3:
        assert err.startswith("error: ")


def test_plan_bad_input_subprocess() -> None:
    res = run_cli("plan", "--waypoints", "[[0, 0], [1, NaN]]")
    assert res.returncode == 3
    assert res.stderr.startswith("error: invalid_waypoints: ")
    assert res.stdout == ""


def test_unwritable_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "missing-dir" / "t.json"
    assert cli.main(["plan", "--waypoints", WAYPOINTS, "--out", str(out)]) == 2
    assert "--out" in capsys.readouterr().err


def test_help_and_usage() -> None:
    assert cli.main(["--help"]) == 0
    assert cli.main([]) == 2
    assert cli.main(["frobnicate"]) == 2


# ---------------------------------------------------------------------- Zenoh, no router
def test_send_without_router_exits_4_fast() -> None:
    port = free_port()  # nothing listens there
    t0 = time.perf_counter()
    res = run_cli("send", "--robot", "r1", "--points", "[[1, 0], [1, 1]]",
                  "--connect", endpoint(port), *ZFLAGS, "--timeout", "2", timeout=30.0)
    assert time.perf_counter() - t0 < 15.0
    assert res.returncode == 4, res.stderr
    assert "twr up" in res.stderr  # the hint


@pytest.mark.parametrize("cmd", [["stop", "--robot", "r1"], ["metrics", "--robot", "r1"],
                                 ["status"]])
def test_other_zenoh_commands_without_router(cmd: list[str]) -> None:
    port = free_port()
    assert cli.main([*cmd, "--connect", endpoint(port), *ZFLAGS, "--timeout", "1"]) == 4


@pytest.mark.parametrize(
    "extra",
    [["--points", "[[1, 0], 3]"], ["--points", "[[1, NaN]]"], ["--points", "[]"],
     ["--points", "[[1, 0]]", "--timeout", "0"], ["--points", "[[1, 0]]", "--prefix", "a/b"]],
)
def test_send_bad_input_is_usage(extra: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["send", "--robot", "r1", *extra,
                     "--connect", endpoint(free_port()), *ZFLAGS]) == 2
    assert capsys.readouterr().err.startswith("error: ")


def test_wildcard_robot_is_usage(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["metrics", "--robot", "r*", "--connect", endpoint(free_port()),
                     *ZFLAGS]) == 2
    assert "--robot" in capsys.readouterr().err


# ---------------------------------------------------------------------- Zenoh, fake services
@pytest.fixture
def router() -> Iterator[tuple[str, Any]]:
    """An in-process Zenoh router on a free port and a client session attached to it."""
    import zenoh

    ep = endpoint(free_port())
    with zenoh.open(router_config(ep)) as rsession:
        time.sleep(0.2)
        with zenoh.open(client_config(ep)) as client:
            yield ep, client
        del rsession


def _fake_planner(session: Any, received: list[Any]) -> Any:
    import zenoh

    from twr.services import wire

    def on_query(query: Any) -> None:
        goal = json.loads(query.payload.to_bytes())
        received.append(goal)
        if goal["points"][-1][0] < 0:
            query.reply_err(wire.encode(wire.error_body(
                "invalid_waypoints", "points[0] is behind the wall", "points")))
            return
        summary = {"plan_id": "r1-000001", "robot": "r1", "mode": goal.get("mode", "paper"),
                   "t0": 1.5,
                   "duration": 4.25, "rbar_p": 0.671, "planning_time_ms": 0.42,
                   "segments": 3, "goal": [1.0, 1.0, 1.57]}
        query.reply(query.key_expr, wire.encode(summary),
                    encoding=zenoh.Encoding.APPLICATION_JSON)

    return session.declare_queryable("twr/r1/plan", on_query)


def _send(ep: str, *extra: str) -> list[str]:
    return ["send", "--robot", "r1", "--connect", ep, *ZFLAGS, "--timeout", "3", *extra]


def test_send_reply_and_error(router: tuple[str, Any], capsys: pytest.CaptureFixture[str]
                              ) -> None:
    ep, session = router
    received: list[Any] = []
    qbl = _fake_planner(session, received)
    try:
        time.sleep(0.3)
        code = cli.main(_send(ep, "--points", "[[1, 0], [1, 1]]", "--final-heading", "1.57",
                              "--r", "0.1", "--m", "3", "--dry-run", "--id", "abc"))
        out = capsys.readouterr()
        assert code == 0, out.err
        assert "r1-000001" in out.out and "4.250 s" in out.out and "67.1 %" in out.out
        assert received[-1] == {"points": [[1.0, 0.0], [1.0, 1.0]],
                                "append": False, "execute": False, "heading": 1.57,
                                "r": 0.1, "m": 3, "id": "abc"}

        code = cli.main(_send(ep, "--points", "[[-1, 0]]", "--append"))
        err = capsys.readouterr().err
        assert code == 3
        assert err.startswith("error: invalid_waypoints: points[0] is behind the wall")
        assert received[-1]["append"] is True and received[-1]["execute"] is True

        assert cli.main(_send(ep, "--points", "[[1, 0]]", "--json")) == 0
        assert json.loads(capsys.readouterr().out)["plan_id"] == "r1-000001"
    finally:
        qbl.undeclare()


def test_send_no_queryable_exits_4(router: tuple[str, Any],
                                   capsys: pytest.CaptureFixture[str]) -> None:
    ep, _ = router
    t0 = time.perf_counter()
    assert cli.main(["send", "--robot", "r9", "--points", "[[1, 0]]", "--connect", ep,
                     *ZFLAGS, "--timeout", "1.5"]) == 4
    assert time.perf_counter() - t0 < 10.0
    assert "no reply" in capsys.readouterr().err


def test_send_slow_planner_times_out(router: tuple[str, Any]) -> None:
    ep, session = router
    release = threading.Event()

    def on_query(query: Any) -> None:
        release.wait(5.0)  # never answers in time

    qbl = session.declare_queryable("twr/r1/plan", on_query)
    try:
        time.sleep(0.3)
        t0 = time.perf_counter()
        assert cli.main(_send(ep, "--points", "[[1, 0]]", "--timeout", "1")) == 4
        assert time.perf_counter() - t0 < 8.0
    finally:
        release.set()
        qbl.undeclare()


def test_metrics_and_status(router: tuple[str, Any], capsys: pytest.CaptureFixture[str]
                            ) -> None:
    import zenoh

    from twr.services import wire

    ep, session = router
    summary = {"robot": "r1", "plans": 2, "rejected": 1, "violations": 0,
               "last_goal": {"plan_id": "r1-000002", "outcome": "reached"},
               "planning_time_ms": {"p50": 0.4, "p99": 0.9, "max": 0.9},
               "rbar_p_measured_mean": 0.66, "max_R_tau": 0.98, "max_tracking_error_m": 0.01}
    plans = [{"plan_id": "r1-000001", "outcome": "replaced", "duration": 3.0},
             {"plan_id": "r1-000002", "outcome": "reached", "duration": 4.0}]

    def on_query(query: Any) -> None:
        key = str(query.key_expr)
        fmt = query.parameters.get("format") if query.parameters is not None else None
        if fmt == "csv":
            query.reply("twr/r1/metrics/plans", b"plan_id,outcome\nr1-000001,replaced\n",
                        encoding=zenoh.Encoding.TEXT_CSV)
        elif key in ("twr/r1/metrics", "twr/*/metrics"):
            query.reply("twr/r1/metrics", wire.encode(summary))
        elif key == "twr/r1/metrics/plans":
            query.reply(key, wire.encode(plans))
        elif key == "twr/r1/metrics/plans/r1-000002":
            query.reply(key, wire.encode({**plans[1], "series": {"t": [0, 1], "R_p": [0, 1]}}))
        else:
            query.reply_err(wire.encode(wire.error_body("unknown_plan", f"no plan at {key}")))

    qbls = [session.declare_queryable("twr/r1/metrics", on_query),
            session.declare_queryable("twr/r1/metrics/**", on_query)]
    tokens = [session.liveliness().declare_token(k) for k in
              ("twr/_planner/alive/planner", "twr/r1/alive/planner", "twr/r1/alive/simulator",
               "twr/_monitor/alive/monitor", "twr/r1/alive/monitor")]
    flags = ["--connect", ep, *ZFLAGS, "--timeout", "2"]
    try:
        time.sleep(0.3)
        assert cli.main(["metrics", "--robot", "r1", *flags]) == 0
        out = capsys.readouterr().out
        assert "last_goal.outcome" in out and "reached" in out
        assert cli.main(["metrics", "--robot", "r1", "--plans", *flags]) == 0
        out = capsys.readouterr().out
        assert "r1-000001" in out and "replaced" in out and "2 plan(s)" in out
        assert cli.main(["metrics", "--robot", "r1", "--plan", "r1-000002", *flags]) == 0
        assert "2 samples" in capsys.readouterr().out
        assert cli.main(["metrics", "--robot", "r1", "--plan", "nope", *flags]) == 3
        assert "error: unknown_plan" in capsys.readouterr().err
        assert cli.main(["metrics", "--all", *flags, "--json"]) == 0
        assert json.loads(capsys.readouterr().out)[0]["robot"] == "r1"
        assert cli.main(["metrics", "--robot", "r1", "--csv", *flags]) == 0
        assert capsys.readouterr().out.startswith("plan_id,outcome")
        assert cli.main(["metrics", *flags]) == 2  # neither --robot nor --all

        assert cli.main(["status", *flags]) == 0
        out = capsys.readouterr().out
        assert "planner" in out and "simulator" in out and "monitor" in out
        row = next(line for line in out.splitlines() if line.startswith("r1 "))
        assert row.split()[1:4] == ["yes", "yes", "yes"] and "reached" in row
        assert cli.main(["status", "--robot", "r1", "--json", *flags]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["alive"]["r1"] == ["monitor", "planner", "simulator"]
        assert doc["alive"]["_planner"] == ["planner"]
        assert doc["metrics"]["r1"]["plans"] == 2

        assert cli.main(["stop", "--robot", "r1", *flags]) == 0
        assert "stop sent" in capsys.readouterr().out
    finally:
        for ent in qbls + tokens:
            ent.undeclare()


def test_status_nothing_alive(router: tuple[str, Any]) -> None:
    ep, _ = router
    assert cli.main(["status", "--connect", ep, *ZFLAGS, "--timeout", "1"]) == 4


def test_up_delegates_to_launcher(monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse

    from twr.services.tools import launcher

    seen: dict[str, Any] = {}

    def fake_run_up(args: argparse.Namespace) -> int:
        seen["args"] = args
        return 0

    monkeypatch.setattr(launcher, "run_up", fake_run_up)
    assert cli.main(["up", "--robots", "2", "--no-multicast-scouting"]) == 0
    assert seen["args"].robots == 2 and seen["args"].zenoh_no_multicast
    # twr up spells Zenoh's session mode --zenoh-mode and passes it on as the services' --mode.
    assert cli.main(["up", "--zenoh-mode", "peer", "--no-multicast-scouting"]) == 0
    argv = launcher.command_lines(launcher.options_from_args(seen["args"]))["planner"]
    assert argv[argv.index("--mode") + 1] == "peer"


def test_plan_jerk_and_corner_search(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                     ) -> None:
    pts = "[[0,0],[1,0],[1,1],[0,1.2]]"
    plain, smooth, wide = (tmp_path / f"{n}.json" for n in ("plain", "smooth", "wide"))
    assert cli.main(["plan", "--waypoints", pts, "--out", str(plain)]) == 0
    assert cli.main(["plan", "--waypoints", pts, "--jerk", "30", "--out", str(smooth)]) == 0
    assert cli.main(["plan", "--waypoints", pts, "--max-deviation", "0.1",
                     "--out", str(wide)]) == 0
    assert "saved" in capsys.readouterr().out
    t_plain, t_smooth, t_wide = (Trajectory.from_json(p.read_text()).duration
                                 for p in (plain, smooth, wide))
    assert t_smooth > t_plain > t_wide
    assert cli.main(["plan", "--case", "I", "--max-deviation", "0.1"]) == 2
    assert cli.main(["plan", "--waypoints", pts, "--jerk", "-1"]) == 3


# ---------------------------------------------------------------------- goal fields
CLI_TYPES = {"number": float, "integer": int, "name": str}


def _valid_text(f: GoalField) -> str:
    """A value of the goal field within its range, as typed on the command line."""
    if f.kind == "name":
        return f.choices[-1]
    if f.kind == "integer":
        return str(int(f.minimum or 0) + 1)
    return repr((f.minimum or 0.0) + 0.25)


@pytest.mark.parametrize("f", GOAL_FIELDS, ids=lambda f: f.key)
def test_every_goal_field_is_a_flag_of_send_and_plan(f: GoalField) -> None:
    text = _valid_text(f)
    value = CLI_TYPES[f.kind](text)
    parser = cli.build_parser()
    args = parser.parse_args(["send", "--robot", "r1", "--points", "[[1, 0]]", f.flag, text])
    body = cli.goal_body(args)
    assert body[f.key] == value  # under its wire key
    assert getattr(goal_from_value(body).options(), f.option) == value
    args = parser.parse_args(["plan", "--waypoints", WAYPOINTS, f.flag, text])
    assert cli._goal_values(args) == {f.key: value}


def test_send_reaches_every_wire_key() -> None:
    argv = ["send", "--robot", "r1", "--points", "[[1, 0]]", "--append", "--id", "c7",
            "--dry-run"]
    for f in GOAL_FIELDS:
        argv += [f.flag, _valid_text(f)]
    body = cli.goal_body(cli.build_parser().parse_args(argv))
    assert set(body) == GOAL_KEYS
    assert body["append"] is True and body["execute"] is False and body["id"] == "c7"


@pytest.mark.parametrize(("flag", "value", "words"), [
    ("--final-speed", "-1", "invalid_field: --final-speed must be in [0, 100] m/s, got -1.0"),
    ("--m", "2", "invalid_field: --m must be an integer > 2, got 2"),
    ("--jerk", "nan", "invalid_field: --jerk must be a finite number, got nan"),
    ("--mode", "fast", "unknown_mode: unknown --mode 'fast'"),
])
def test_send_errors_name_the_flag(flag: str, value: str, words: str,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    # Checked by the same parser as the wire's goals, before any connection.
    assert cli.main(["send", "--robot", "r1", "--points", "[[1, 0]]", f"{flag}={value}",
                     "--connect", endpoint(free_port()), *ZFLAGS, "--timeout", "1"]) == 3
    assert words in capsys.readouterr().err


def test_zenoh_mode_flag_of_the_zenoh_commands() -> None:
    parser = cli.build_parser()
    for cmd in (["send", "--robot", "r1", "--points", "[[1, 0]]"], ["stop", "--robot", "r1"],
                ["metrics", "--robot", "r1"], ["status"]):
        args = parser.parse_args([*cmd, "--zenoh-mode", "peer"])
        assert args.zenoh_mode == "peer"
    args = parser.parse_args(["send", "--robot", "r1", "--points", "[[1, 0]]",
                              "--mode", "optimal"])
    assert args.mode == "optimal" and args.zenoh_mode == "client"


@pytest.mark.system
def test_send_mode_optimal_to_a_real_planner(capsys: pytest.CaptureFixture[str]) -> None:
    """twr send --mode optimal, through a real router to a real planner (and simulator)."""
    from twr.services.tools.launcher import Stack, StackOptions

    ep = endpoint(free_port())
    opts = StackOptions(listen=[ep], multicast=False, robots=1,
                        services=("planner", "simulator"))
    lines: list[str] = []
    with Stack(opts, sink=lambda name, line: lines.append(f"{name}| {line}")):

        def send(*extra: str) -> dict[str, Any]:
            argv = ["send", "--robot", "r1", "--points", "[[0.6, 0.0], [0.6, 0.6]]",
                    "--dry-run", "--json", "--connect", ep, "--zenoh-mode", "client", *ZFLAGS,
                    *extra]
            deadline = time.monotonic() + 20.0
            while True:
                code = cli.main(argv)
                out = capsys.readouterr()
                if code == 0:
                    return json.loads(out.out)
                # The planner knows r1 once the simulator's first state reached it.
                assert "unknown_robot" in out.err and time.monotonic() < deadline, \
                    (out.err, lines[-20:])
                time.sleep(0.2)

        optimal = send("--mode", "optimal")
        paper = send()
    assert optimal["mode"] == "optimal" and paper["mode"] == "paper"
    assert optimal["duration"] < paper["duration"]


def test_simplify_reduces_a_dense_path_for_send_and_plan(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dense = [[0.025 * i, 0.3 * math.sin(0.05 * i)] for i in range(400)]  # Nav2-like spacing
    args = cli.build_parser().parse_args(
        ["send", "--robot", "r1", "--points", json.dumps(dense), "--simplify", "0.01"])
    body = cli.goal_body(args)
    assert 2 < len(body["points"]) < 60
    assert body["points"][0] == dense[0] and body["points"][-1] == dense[-1]
    out = tmp_path / "t.json"
    assert cli.main(["plan", "--waypoints", json.dumps(dense), "--simplify", "0.01",
                     "--out", str(out)]) == 0
    text = capsys.readouterr()
    assert "simplified 400 points to" in text.err
    traj = Trajectory.from_json(out.read_text())
    assert len(traj.waypoints) == len(body["points"]) - 1  # the start is not a way-point
    assert cli.main(["plan", "--case", "I", "--simplify", "0.01"]) == 2
    assert "--simplify works with --waypoints only" in capsys.readouterr().err
