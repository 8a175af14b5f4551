"""System tests of the simulator service: a real process behind an in-process Zenoh router."""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from tests.procs import (
    WireRecorder,
    alive_tokens,
    endpoint,
    free_port,
    proc_group,
    router_config,
    wait_for,
)
from twr.planner.model import DiffDriveModel
from twr.planner.robot import load_robot
from twr.services import wire

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]

ROBOT = load_robot()
MODEL = DiffDriveModel(ROBOT)
TMAX = ROBOT.wheel_torque_max[0]
SCALE = 2.0  # sim seconds per wall second
DT = 0.005


class Rig:
    """Router session + simulator process + a recorder of states and events."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.rec = WireRecorder()
        self.lock = self.rec.lock
        self.events = self.rec.events  # the recorder's list, guarded by ``lock``
        self.seq = 0  # one planner epoch: seq keeps increasing (the service drops repeats)
        self.subs = self.rec.subscribe(session)

    def snapshot(self, robot: str = "r1") -> list[tuple[float, dict]]:
        """(monotonic arrival, state) of every state of ``robot`` so far."""
        with self.lock:
            return [(m["_wall_seen"], m) for m in self.rec.states.get(robot, [])]

    def sim_now(self) -> float:
        last = self.rec.last_state("r1")
        return last["t"] + (time.time() - last["wall"]) * last["time_scale"]

    def wait_sim(self, t: float, timeout: float = 20.0) -> None:
        wait_for(lambda: self.snapshot()[-1][1]["t"] >= t, timeout, f"sim time {t:.2f}")

    def send(self, t0: float, qd: np.ndarray, tau: np.ndarray, hold: bool, plan_id: str) -> None:
        self.seq += 1
        msg = {"robot": "r1", "plan_id": plan_id, "epoch": "test", "seq": self.seq, "t0": t0,
               "dt": DT, "qd": qd.tolist(), "qdd": np.zeros_like(qd).tolist(),
               "tau_ff": tau.tolist(), "hold": hold}
        self.session.put("twr/r1/wheels/ref", wire.encode(msg, wire.MSGPACK))


def profile(top: tuple[float, float], accel: float, t_cruise: float, stop: bool):
    """Wheel speeds ramping up to ``top``, cruising, then (if ``stop``) ramping to rest."""
    peak = max(abs(top[0]), abs(top[1]))
    unit = np.array(top) / peak
    t_ramp = peak / accel
    total = t_ramp + t_cruise + (t_ramp if stop else 0.0)
    t = np.arange(0.0, total + DT / 2, DT)
    speed = np.minimum(accel * t, peak)
    acc = np.where(t < t_ramp, accel, 0.0)
    if stop:
        speed = np.clip(np.minimum(speed, accel * (total - t)), 0.0, None)
        acc = np.where(t > t_ramp + t_cruise, -accel, acc)
        acc[-1] = 0.0
    qd, qdd = speed[:, None] * unit, acc[:, None] * unit
    return qd, MODEL.inverse_dynamics(qd, qdd)


def send_chunked(rig: Rig, t0: float, qd: np.ndarray, tau: np.ndarray, hold_last: bool,
                 plan_id: str, chunk: int = 40) -> float:
    """Send back-to-back chunks as a planner's preview windows would; returns the end time."""
    n = len(qd)
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        rig.send(t0 + start * DT, qd[start:stop], tau[start:stop], hold_last and stop == n,
                 plan_id)
    return t0 + (n - 1) * DT


@pytest.fixture(scope="module")
def rig() -> Iterator[Rig]:
    ep = endpoint(free_port())
    with zenoh.open(router_config(ep)) as session, proc_group() as group:
        r = Rig(session)
        proc = group.python("sim", "twr.simulator", "--robot-id", "r1", "--time-scale",
                            str(SCALE), "--connect", ep, "--no-multicast-scouting")
        try:
            wait_for(lambda: len(r.snapshot()) > 20, 30.0, "first states")
        except TimeoutError:
            pytest.fail(group.logs())
        yield r
        assert proc.stop() == 0, group.logs()


def test_states_rate_and_liveliness(rig: Rig) -> None:
    t_end = rig.sim_now() + 1.0
    rig.wait_sim(t_end)
    window = [(w, m) for w, m in rig.snapshot() if t_end - 1.0 <= m["t"] <= t_end]
    ts = np.array([m["t"] for _, m in window])
    walls = np.array([w for w, _ in window])
    # The default --state-rate 60: every 4th step of the 240 Hz physics.
    assert (len(ts) - 1) / (ts[-1] - ts[0]) == pytest.approx(60.0, rel=1e-6)  # sim-time rate
    assert (len(ts) - 1) / (walls[-1] - walls[0]) >= 50.0 * SCALE  # wall-clock rate
    np.testing.assert_allclose(np.diff(ts), 4.0 / 240.0, rtol=1e-6)
    seqs = [m["seq"] for _, m in window]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    m = window[-1][1]
    assert set(m) >= {"robot", "t", "seq", "pose", "v", "omega", "qd", "tau", "qd_ref",
                      "plan_id", "status", "wall", "time_scale"}
    assert m["time_scale"] == SCALE and m["status"] == "idle"
    assert alive_tokens(rig.session, "twr/r1/alive/simulator", timeout=2.0) == {
        "twr/r1/alive/simulator"}


def test_follows_reference_then_watchdog_brakes(rig: Rig) -> None:
    qd, tau = profile((5.0, 4.0), 8.0, 0.6, stop=False)  # ends cruising: no hold
    t0 = rig.sim_now() + 0.5  # sim s of lead, so that a loaded machine still delivers in time
    t_end = send_chunked(rig, t0, qd, tau, hold_last=False, plan_id="p-watchdog")
    wait_for(lambda: any(e["type"] == "watchdog" for e in rig.events), 20.0, "watchdog event")
    rig.wait_sim(t_end + 1.5)
    states = [m for _, m in rig.snapshot() if m["t"] >= t0]
    track = [m for m in states if m["t"] <= t_end]
    assert track and all(m["status"] == "tracking" for m in track[1:])
    assert all(m["plan_id"] == "p-watchdog" for m in track[1:])
    err = max(max(abs(a - b) for a, b in zip(m["qd"], m["qd_ref"], strict=True))
              for m in track)
    assert err < 0.05  # rad/s, 1 % of the top speed
    assert all(abs(x) <= TMAX + 1e-12 for m in states for x in m["tau"])
    ev = next(e for e in rig.events if e["type"] == "watchdog")
    assert ev["source"] == "simulator" and ev["robot"] == "r1"
    assert t_end + 0.2 - 0.01 <= ev["t"] <= t_end + 0.25
    assert any(m["status"] == "watchdog" for m in states)
    last = states[-1]
    assert max(abs(x) for x in last["qd"]) < 0.05 and last["status"] == "idle"
    assert abs(last["v"]) < 0.002


def test_hold_gives_no_watchdog(rig: Rig) -> None:
    with rig.lock:
        rig.events.clear()
    qd, tau = profile((4.0, -4.0), 8.0, 0.3, stop=True)  # a turn on the spot, to rest
    t0 = rig.sim_now() + 0.5  # sim s of lead, so that a loaded machine still delivers in time
    t_end = send_chunked(rig, t0, qd, tau, hold_last=True, plan_id="p-hold")
    rig.wait_sim(t_end + 1.0)
    states = [m for _, m in rig.snapshot() if m["t"] >= t0]
    assert not [e for e in rig.events if e["type"] == "watchdog"]
    assert all(abs(x) <= TMAX + 1e-12 for m in states for x in m["tau"])
    last = states[-1]
    assert last["status"] == "holding" and last["plan_id"] == "p-hold"
    assert max(abs(x) for x in last["qd"]) < 0.01
    turned = abs(last["pose"][2] - states[0]["pose"][2])
    assert turned > 0.5  # it did turn


def test_plan_arriving_after_its_start_is_reported(rig: Rig) -> None:
    """A new plan whose t0 has passed on the sim clock: a late_start event names it and how
    late it came, and the state's late_refs / late_last say the same (the planner reads
    them to lengthen its lead)."""
    before = rig.snapshot()[-1][1]
    qd, tau = profile((2.0, 2.0), 8.0, 0.1, stop=True)
    t0 = rig.sim_now() - 0.3  # 0.3 sim s in the past
    rig.send(t0, qd, tau, True, "p-late")
    wait_for(lambda: any(e["type"] == "late_start" for e in rig.events), 10.0, "late_start")
    ev = next(e for e in rig.events if e["type"] == "late_start")
    assert ev["plan_id"] == "p-late" and ev["source"] == "simulator"
    assert ev["t0"] == pytest.approx(t0) and 0.3 - 0.01 <= ev["late_s"] <= 1.0
    wait_for(lambda: rig.snapshot()[-1][1]["late_refs"] > before["late_refs"], 10.0, "state")
    after = rig.snapshot()[-1][1]
    assert after["late_refs"] == before["late_refs"] + 1
    assert after["late_last"] == pytest.approx(ev["late_s"])
    assert after["late_max"] >= after["late_last"]
    rig.wait_sim(t0 + len(qd) * DT + 0.5)


def test_malformed_reference_gives_error_event(rig: Rig) -> None:
    rig.session.put("twr/r1/wheels/ref", wire.encode({"t0": 0.0, "dt": -1, "qd": [[0, 0]]}))
    rig.session.put("twr/r1/wheels/ref", b"\xc1not msgpack")
    wait_for(lambda: sum(e["type"] == "error" for e in rig.events) >= 2, 10.0, "error events")
    errs = [e for e in rig.events if e["type"] == "error"]
    assert {e["error"]["field"] for e in errs} >= {"dt", "payload"}
    assert all(e["source"] == "simulator" for e in errs)


def test_two_robots_and_clean_sigterm() -> None:
    ep = endpoint(free_port())
    with zenoh.open(router_config(ep)) as session, proc_group() as group:
        rig = Rig(session)
        proc = group.python("sim2", "twr.simulator", "--robots", "2", "--time-scale", "max",
                            "--connect", ep, "--no-multicast-scouting")
        wait_for(lambda: len(rig.snapshot("r1")) > 10 and len(rig.snapshot("r2")) > 10, 30.0,
                 "states of r1 and r2")
        assert rig.snapshot("r2")[-1][1]["pose"][:2] == pytest.approx([0.0, 0.0], abs=1e-3)
        time.sleep(0.5)
        assert proc.alive(), group.logs()
        # As fast as possible: time_scale is the measured one (well above real time).
        assert rig.snapshot("r1")[-1][1]["time_scale"] > 2.0
        assert proc.stop(signal.SIGINT) == 0, group.logs()
        assert "stopped" in proc.log() and "Traceback" not in proc.log()
