"""The TurtleBot3-like robot in PyBullet, in process (no Zenoh): the Simulation driven by its
firmware (simulator/firmware.py) tracks constant commands, stops on a zero command, and its
step response is that of the wheel-velocity loop."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from twr.planner.robot import load_robot
from twr.simulator.simulation import SimOptions, Simulation

TB3 = load_robot("turtlebot3_burger")
R, L = TB3.wheel_radius, TB3.half_track
# Measured (240 Hz physics) over 0.5-1.0 s after each command below, from the previous one's
# state: |v - v_cmd| <= 4e-4 m/s and |omega - omega_cmd| <= 1e-3 rad/s (the largest while
# spinning); the tolerances leave 2.5x that.
V_TOL = 1e-3  # m/s
W_TOL = 3e-3  # rad/s
COMMANDS = [  # (v, omega) sent -> what the firmware makes of it
    (0.1, 0.0), (0.2, 0.0), (0.25, 0.0),  # 0.25 clamped to 0.2108
    (0.0, 1.5), (0.0, -2.635),  # -2.635 truncated to -2.63
    (0.15, 1.0), (-0.1, -0.8), (0.05, -0.3), (0.21, 0.5),
    (0.2, 2.0),  # the right wheel clamped on its own: (0.153, 1.417)
]


@pytest.fixture()
def sim() -> Iterator[Simulation]:
    s = Simulation(TB3, SimOptions(cmd_vel=True))
    try:
        yield s
    finally:
        s.close()


def expected(sim: Simulation) -> tuple[float, float]:
    """(v, omega) of the firmware's wheel targets (eq. 2)."""
    right, left = sim.firmwares[0].target
    return R * (right + left) / 2.0, R * (right - left) / (2.0 * L)


def run(sim: Simulation, seconds: float) -> np.ndarray:
    """Step ``seconds``; rows (t, v, omega, qd_right, qd_left) after each step."""
    body = sim.bodies[0]
    out = []
    for _ in range(int(round(seconds / sim.dt))):
        sim.control()
        sim.advance()
        _, _, _, v, w = body.pose_twist()
        out.append((sim.t, v, w, *body.wheel_speeds()))
    return np.array(out)


def test_constant_commands_are_tracked(sim: Simulation) -> None:
    fw = sim.firmwares[0]
    for v, w in COMMANDS:
        fw.command(v, w)
        ve, we = expected(sim)
        rows = run(sim, 1.0)
        late = rows[rows[:, 0] >= rows[0, 0] + 0.5]
        assert np.abs(late[:, 1] - ve).max() < V_TOL, (v, w, ve)
        assert np.abs(late[:, 2] - we).max() < W_TOL, (v, w, we)
    assert expected(sim) == pytest.approx((0.1534, 1.4169), abs=1e-4)  # the bent command


def test_a_zero_command_stops_the_robot(sim: Simulation) -> None:
    fw = sim.firmwares[0]
    fw.command(0.2, 1.0)
    run(sim, 0.5)
    fw.command(0.0, 0.0)
    rows = run(sim, 1.0)
    stopped = rows[rows[:, 0] >= rows[0, 0] + 0.25]  # measured: within 0.18 s
    assert np.abs(stopped[:, 1]).max() < 1e-3 and np.abs(stopped[:, 2]).max() < 1e-2
    assert np.abs(stopped[:, 3:]).max() < 0.01
    x0, y0, _, _, _ = sim.bodies[0].pose_twist()
    run(sim, 0.5)
    x1, y1, _, _, _ = sim.bodies[0].pose_twist()
    assert abs(x1 - x0) + abs(y1 - y0) < 1e-3  # and stays where it stopped


def _rise(t: np.ndarray, y: np.ndarray, target: float) -> float:
    def cross(level: float) -> float:
        i = int(np.argmax(y >= level))
        return float(t[i - 1] + (level - y[i - 1]) / (y[i] - y[i - 1]) * (t[i] - t[i - 1]))
    return cross(0.9 * target) - cross(0.1 * target)


@pytest.mark.parametrize(("v", "rise_ms"), [
    # As the analytic model's (tests/test_firmware.py): the torque limit is the tyres'
    # traction, below what makes them slip on PyBullet's floor.
    (0.05, 15.3),
    (0.2, 44.5),
])
def test_step_response_in_pybullet(sim: Simulation, v: float, rise_ms: float) -> None:
    sim.firmwares[0].command(v, 0.0)
    rows = run(sim, 0.5)
    t = np.concatenate([[0.0], rows[:, 0] - rows[0, 0] + sim.dt])
    body_v = np.concatenate([[0.0], rows[:, 1]])
    assert _rise(t, body_v, v) * 1e3 == pytest.approx(rise_ms, abs=1.0)
    assert body_v.max() < 1.12 * v  # at most about 10 % overshoot
