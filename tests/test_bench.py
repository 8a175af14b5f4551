"""Smoke runs of every script in bench/, at small sizes.

Each script runs as a subprocess (``sys.executable bench/<name>.py``), as a user runs it,
and must exit 0 and print its table: the header and data rows whose cells are numbers.  The
values themselves are not judged here (they depend on the machine); the scripts that start
real processes (fleet, sim_rate, latency) run with their quickest settings.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.procs import REPO

pytestmark = pytest.mark.bench

BENCH = REPO / "bench"
NUM = r"-?\d+\.\d+"


def run_bench(tmp: Path, name: str, *args: str, timeout: float = 180.0) -> str:
    """stdout of ``bench/<name>.py args``; fails with its output unless it exits 0.  The
    script's temporary folders (its logs) go under ``tmp``."""
    out = subprocess.run([sys.executable, str(BENCH / f"{name}.py"), *args], cwd=REPO,
                         env={**os.environ, "TMPDIR": str(tmp)}, capture_output=True,
                         text=True, timeout=timeout)
    assert out.returncode == 0, (
        f"bench/{name}.py exited {out.returncode}\n--- stdout\n{out.stdout[-4000:]}\n"
        f"--- stderr\n{out.stderr[-4000:]}")
    return out.stdout


def lines(text: str, pattern: str) -> list[re.Match[str]]:
    """The lines of ``text`` matching ``pattern`` entirely."""
    return [m for line in text.splitlines() if (m := re.fullmatch(pattern, line.rstrip()))]


def one(text: str, pattern: str) -> re.Match[str]:
    found = lines(text, pattern)
    assert found, f"no line matches {pattern!r} in:\n{text[-4000:]}"
    return found[0]


def test_every_bench_script_has_a_smoke_run() -> None:
    scripts = {p.stem for p in BENCH.glob("*.py")}
    smoked = {name[len("test_"):] for name in globals() if name.startswith("test_")}
    assert scripts and scripts <= smoked, f"no smoke run for {sorted(scripts - smoked)}"


def test_planner_bench(tmp_path: Path) -> None:
    out = run_bench(tmp_path, "planner_bench", "--runs", "20")
    one(out, r"what\s+p50 \[ms\]\s+p99 \[ms\]\s+paper/p50")
    one(out, rf"Algorithm 1 replan, Case I\s+{NUM}\s+{NUM}\s+{NUM}x")
    one(out, rf"  same, corner not cached\s+{NUM}\s+{NUM}\s+{NUM}x")
    one(out, rf"sample 5000 points \({NUM} s traj\.\)\s+{NUM}\s+{NUM}")


def test_corners_bench(tmp_path: Path) -> None:
    out = run_bench(tmp_path, "corners_bench", "--chains", "1")
    one(out, r"route\s+bound \[m\]\s+T base \[s\]\s+T best \[s\]\s+saved\s+plans\s+search ms")
    for route in ("Case I", "Case II", "Case III", "chain 0"):
        rows = lines(out, rf"{route}\s+({NUM})\s+{NUM}\s+{NUM}\s+{NUM}%\s+\d+\s+{NUM}")
        assert [m.group(1) for m in rows] == ["0.02", "0.05", "0.10"], (route, out)
    one(out, rf"bound 0\.05 m: median saving {NUM} %, max {NUM} %")


def test_jerk_bench(tmp_path: Path) -> None:
    out = run_bench(tmp_path, "jerk_bench", "--runs", "1")
    one(out, r"case\s+mode\s+j=none\s+j=300\s+j=100\s+j=30")
    cell = rf"\s+{NUM} s\s*[+-]{NUM}%"
    for case in ("I", "II", "III"):
        one(out, rf"Case {case}\s+paper({cell}){{4}}")
        one(out, rf"Case {case}\s+optimal({cell}){{4}}")
    one(out, rf"plan p50 optimal(\s+{NUM} ms){{4}}")


def test_optimal_bench(tmp_path: Path) -> None:
    out = run_bench(tmp_path, "optimal_bench", "--chains", "1", "--runs", "1", "--ref-runs", "1",
                    "--replan-runs", "5", "--out", str(tmp_path))
    one(out, r"\| mode \| p50 \[ms\] \| p99 \[ms\] \| corner not cached: .*")
    one(out, rf"\| optimal \| {NUM} \| {NUM} \| {NUM} \| {NUM} \| .*")
    one(out, r"\| path \| T_ref \[s\] \| T_paper/T_ref \| T_opt/T_ref \| .*")
    ratios = rf"{NUM} \| {NUM} \| {NUM} \| {NUM} % \| {NUM} % \| [yN]/[yN]"
    for path in ("Case I", "Case II", "Case III", r"chain 0 \([^)]*\)"):
        one(out, rf"\| {path} \| {ratios} \| .*")
    one(out, r"Summary over 4 paths: .*")
    one(out, rf"\| default robot \(speed and torque limits\) \| {NUM} \| {NUM} \| {NUM} \| .*")
    assert (tmp_path / "optimal_bench.md").read_text(encoding="utf-8") in out
    assert (tmp_path / "optimal_bench.png").stat().st_size > 0


def test_scaling(tmp_path: Path) -> None:
    png = tmp_path / "scaling.png"
    out = run_bench(tmp_path, "scaling", "--sizes", "2,5,10,20", "--runs", "1", "--replans", "3",
                    "--grid-per-corner", "20", "--dense", "1", "--tolerances", "0.05",
                    "--png", str(png))
    one(out, r"corners\s+segs \| paper plan\s+replan\s+p90 \| opt\. plan\s+replan\s+p90 \| .*")
    cells = rf"\s+{NUM}\s+{NUM}\s+{NUM} \|"
    for n in (2, 5, 10, 20):
        one(out, rf"\s+{n}\s+\d+ \|{cells}{cells}\s+{NUM}\s+\d+ \|\s+{NUM}x\s+{NUM}")
    for name in ("paper plan", "optimal plan", "optimal replan \\(n >= 10\\)", "toppra"):
        one(out, rf"{name}\s+-?{NUM}\s+-?{NUM}\s+({NUM}|nan)")
    one(out, rf"toppra / optimal plan per path: min {NUM}x, max {NUM}x .*")
    # The dense route: simplified within its tolerance (a line flagged beyond it fails here).
    one(out, rf"\s+0\s+0\.050\s+400\s+\d+\s+0\.0[0-4]\d\d \|\s+{NUM}\s+{NUM}")
    one(out, rf"worst p50: paper {NUM} ms, optimal {NUM} ms .*")
    assert png.stat().st_size > 0


def test_reference_convergence(tmp_path: Path) -> None:
    out = run_bench(tmp_path, "reference_convergence", "--max-nodes", "1000")
    exp = r"[+-]\d\.\d+e[+-]\d\d"
    one(out, r"== straight line 0\.7 m, torque limit only: T vs closed form")
    rows = lines(out, rf"  sd0={NUM} sd1={NUM} T_closed={NUM}  rel\.err( +\d+:{exp})+")
    assert len(rows) == 3, out
    one(out, r"== curved paths .*")
    assert len(lines(out, rf"  k0={NUM} S={NUM} T={NUM}  rel\. change per doubling( \d+:{exp})+"
                     )) == 3, out
    one(out, r"== toppra .* at fv = 0")
    toppra = lines(out, rf"  k0={NUM} S={NUM}: toppra T={NUM} \(\d+ ms\), .*toppra/ref-1={exp}")
    assert len(toppra) == 2, out
    one(out, rf"  N=1000: {NUM} ms; max \|tau\|/tau_max nodes {NUM}, .*")


@pytest.mark.system
def test_sim_rate(tmp_path: Path) -> None:
    out = run_bench(tmp_path, "sim_rate", "--robots", "1", "--seconds", "1")
    rows = lines(out, rf"robots= 1 layout=separate time_scale=(  1|max): state\s+({NUM}) msg/s "
                      rf"per robot \(wall\), real-time factor\s+({NUM})")
    assert [m.group(1) for m in rows] == ["  1", "max"], out
    assert all(float(m.group(2)) > 0 and float(m.group(3)) > 0 for m in rows), out


@pytest.mark.system
def test_sim_rate_with_a_map(tmp_path: Path) -> None:
    from tests.test_world_system import room_file

    out = run_bench(tmp_path, "sim_rate", "--robots", "1", "--seconds", "1", "--map",
                    str(room_file(tmp_path)))
    rows = lines(out, rf"robots= 1 layout=separate time_scale=(  1|max): state\s+{NUM} msg/s "
                      rf"per robot \(wall\), real-time factor\s+({NUM}), "
                      rf"scans\s+({NUM}) msg/s per robot \(wall\)")
    assert [m.group(1) for m in rows] == ["  1", "max"], out
    for m in rows:  # 5 scans per sim second, whatever the time scale
        assert float(m.group(3)) == pytest.approx(5.0 * float(m.group(2)), rel=0.35), out


def test_world_bench(tmp_path: Path) -> None:
    out = run_bench(tmp_path, "world_bench", "--seconds", "0.2", "--robots", "1", "--scans",
                    "10")
    one(out, r"map \(200 x 200 cells\)\s+boxes\s+meshes\s+merge \[ms\]\s+pybullet \[ms\]"
             r"\s+scan p50 \[us\]\s+scan p99 \[us\]")
    for name in ("flat", "noise"):
        one(out, rf"{name}\s+\d+\s+\d+(\s+{NUM}){{4}}")
    for world in ("no map", "flat", r"flat \+ 5 Hz scans"):
        assert float(one(out, rf"\s+1 {world}\s+({NUM})").group(1)) > 0, out


@pytest.mark.system
def test_fleet(tmp_path: Path) -> None:
    out = run_bench(tmp_path, "fleet", "--robots", "2", "--seconds", "3")
    one(out, r"\s+1 robot\(s\), 1 sim proc\(s\)\s+2 robot\(s\), 1 sim proc\(s\)\s+ratio")
    accepted = one(out, rf"plans accepted\s+(\d+)\s+(\d+)\s+{NUM}")
    assert int(accepted.group(1)) >= 1 and int(accepted.group(2)) >= 2, out
    one(out, rf"planning core p50 \[ms\]\s+{NUM}\s+{NUM}\s+{NUM}")
    one(out, rf"CPU planner \[% core\]\s+{NUM}\s+{NUM}\s+{NUM}")
    one(out, r"deadline misses at 2 robots: \d+ \((none|SOME)\)")


@pytest.mark.system
def test_latency(tmp_path: Path) -> None:
    out = run_bench(tmp_path, "latency", "--goals", "5", "--interval", "0.1")
    one(out, r"\| case +\| +n \| +p50 ms \| +p99 ms \| +max ms \|")
    row = rf" +\| +(\d+) \| +{NUM} \| +{NUM} \| +{NUM} \|"
    for case in ("bare put->sub round trip", r"goal -> first ref \(idle\)",
                 r"goal -> first ref \(moving\)"):
        assert one(out, rf"\| {case}{row}").group(1) == "5", out
    # The split comes from the trajectory documents: at least one of them decoded.
    service = lines(out, rf"\|   in service: plan \+ 1st ref{row}")
    assert len(service) == 2 and int(service[0].group(1)) >= 1, out


@pytest.mark.system
def test_reserve_bench(tmp_path: Path) -> None:
    out = run_bench(tmp_path, "reserve_bench", "--reserves", "0:0,0.03:0.05", "--modes",
                    "optimal", "--cases", "I", "--time-scale", "2")
    one(out, r"reserve v / tau\s+mode\s+case\s+T plan \[s\]\s+T / T\(0\)\s+violations"
             r"\s+max track \[mm\]\s+final \[mm\]\s+outcome")
    base = one(out, rf"0 / 0 %\s+optimal\s+I\s+{NUM}\s+(1\.0000)\s+\d+\s+{NUM}\s+{NUM}"
                    r"\s+reached")
    cost = one(out, rf"3 / 5 %\s+optimal\s+I\s+{NUM}\s+({NUM})\s+\d+\s+{NUM}\s+{NUM}\s+reached")
    assert base and float(cost.group(1)) > 1.0, out  # a reserve costs time


@pytest.mark.system
def test_ros2_bench(tmp_path: Path) -> None:
    out = run_bench(tmp_path, "ros2_bench", "--goals", "2", "--cases", "I")
    one(out, r"what\s+n\s+p50\s+p99\s+max")
    lat = one(out, rf"goal_pose -> first cmd_vel \[ms\]\s+(\d+)\s+{NUM}\s+{NUM}\s+{NUM}")
    assert lat.group(1) == "2", out
    one(out, rf"cmd_vel period - 50 ms \[ms\]\s+\d+\s+{NUM}\s+{NUM}\s+{NUM}")
    for sim in (r"TurtleBot3-like \(ROS 2\)", "torque mode"):
        one(out, rf"{sim}\s+I\s+{NUM}\s+{NUM}\s+\d+\s+reached")


@pytest.mark.system
def test_load_bench(tmp_path: Path) -> None:
    # (a bound no hiccup reaches: the smoke run checks the table, and with a few goals per
    # rate one slow goal is the p99 that would end the ramp)
    out = run_bench(tmp_path, "load_bench", "--robots", "2", "--rates", "5,10", "--seconds",
                    "1.5", "--bound-ms", "1000")
    one(out, r"\s*goals/s\s+sent\s+accepted\s+refused\s+lost\s+accepted/s\s+recv->acc p50\s+"
             r"p99 \[ms\]\s+moving n\s+recv->1st ref p50\s+p99 \[ms\]\s+answer p99 \[s\]")
    rows = lines(out, rf"\s+(\d+)\s+(\d+)\s+(\d+)\s+0\s+0\s+{NUM}\s+{NUM}\s+{NUM}\s+\d+"
                      rf"\s+{NUM}\s+{NUM}\s+{NUM}")
    assert [m.group(1) for m in rows] == ["5", "10"], out
    assert all(m.group(2) == m.group(3) for m in rows), out  # every goal accepted
    one(out, rf"sustained with p99 received -> accepted <= 1000 ms, every goal answered, p99 "
             rf"within 1 s: {NUM} goals/s .*")


def test_routing_bench(tmp_path: Path) -> None:
    out = run_bench(tmp_path, "routing_bench", "--size", "60", "--runs", "2")
    one(out, r"library \(60 x 60 cells\)\s+p50 \[ms\]\s+max \[ms\]\s+cost p50 \[m\]")
    one(out, rf"skimage MCP_Geometric\s+{NUM}\s+{NUM}\s+{NUM}")
    one(out, rf"networkx A\* \(graph \+ search\)\s+{NUM}\s+{NUM}\s+{NUM}")
    one(out, rf"networkx / skimage: {NUM}x; largest cost difference 0\.00e\+00 m")


def test_navigate_bench(tmp_path: Path) -> None:
    """Two small worlds (a closed door, clutter) through real processes."""
    out = run_bench(tmp_path, "navigate_bench", "--worlds", "2", "--kinds", "door,clutter",
                    "--time-scale", "3", "--timeout", "90", timeout=400.0)
    one(out, r"world\s+reached\s+dist \[m\]\s+coll\s+routes\s+T nav \[s\]\s+T stop-turn \[s\]"
             r"\s+saved\s+route ms p50\s+route ms max\s+plan ms p50\s+plan ms max")
    rows = lines(out, rf"(door|clutter)-0\s+yes\s+{NUM}\s+0\s+\d+\s+{NUM}\s+{NUM}\s+-?{NUM}%"
                      rf"(\s+{NUM}){{4}}")
    assert len(rows) == 2, out
    one(out, r"reached 2/2, collisions 0, routes \d+ \(\d+ worlds rerouted\)")
