"""System tests of the planner service: a real ``python -m twr.services.planner_service``
process, an in-process Zenoh router on 127.0.0.1 (multicast off) and a synthetic state
stream for robot ``r1`` published from the test.  The samples on the wire are checked
against the planner library called here, independently of the service."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from tests.procs import (
    ProcGroup,
    endpoint,
    free_port,
    proc_group,
    router_config,
    unpack_ref,
    wait_for,
)
from twr import planner
from twr.services.planner_service.clock import measured_state
from twr.services.planner_service.settings import Settings
from twr.services.wire import decode

pytestmark = pytest.mark.system

ZENOH_CLI = Path(sys.executable).parent / "zenoh"  # zenoh-cli, in the venv running the tests
DT = 0.005
PREVIEW_SAMPLES = round(Settings.preview / DT)  # --preview's default (0.4 s: 80)


@dataclass
class StateStream:
    """Publishes ``twr/<robot>/state`` at 100 Hz: at rest at the origin, sim time = wall
    time since start (so 't' advances as if the robot moved on)."""

    session: zenoh.Session
    robots: tuple[str, ...] = ("r1",)
    t_start: float = field(default_factory=time.time)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2)

    def sim_now(self) -> float:
        return time.time() - self.t_start

    def _run(self) -> None:
        seq = 0
        while not self._stop.wait(0.01):
            seq += 1
            wall = time.time()
            for robot in self.robots:
                msg = {
                    "robot": robot, "t": wall - self.t_start, "seq": seq,
                    "pose": [0.0, 0.0, 0.0], "v": 0.0, "omega": 0.0, "qd": [0.0, 0.0],
                    "tau": [0.0, 0.0], "qd_ref": [0.0, 0.0], "plan_id": None,
                    "status": "idle", "wall": wall, "time_scale": 1.0,
                }
                self.session.put(f"twr/{robot}/state", msgpack.packb(msg),
                                 encoding=zenoh.Encoding("application/msgpack"))


class Inbox:
    """Decoded samples of one key expression, with waiting helpers."""

    def __init__(self, transform: Any = None) -> None:
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self.items: list[tuple[str, Any, float]] = []
        self.raw: list[bytes] = []
        self._transform = transform

    def __call__(self, sample: zenoh.Sample) -> None:
        raw = sample.payload.to_bytes()
        value, _ = decode(raw)
        if self._transform is not None:
            value = self._transform(value)
        with self._cond:
            self.raw.append(raw)
            self.items.append((str(sample.key_expr), value, time.time()))
            self._cond.notify_all()

    def snapshot(self) -> list[Any]:
        with self._lock:
            return [v for _, v, _ in self.items]

    def wait(self, pred, timeout: float = 5.0, what: str = "message") -> Any:
        deadline = time.monotonic() + timeout
        seen = 0
        with self._cond:
            while True:
                for _, value, _ in self.items[seen:]:
                    if pred(value):
                        return value
                seen = len(self.items)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no {what} within {timeout} s; got {self.items[-5:]}")
                self._cond.wait(left)


@dataclass
class Rig:
    session: zenoh.Session
    group: ProcGroup
    proc: Any
    port: int
    states: StateStream
    refs: Inbox
    events: Inbox
    trajs: Inbox

    def get(self, key: str, value: Any, *, raw: bytes | None = None,
            timeout: float = 5.0) -> tuple[str, Any]:
        payload = raw if raw is not None else json.dumps(value).encode()
        replies = list(self.session.get(key, payload=payload, timeout=timeout))
        assert replies, f"no reply to get {key}"
        reply = replies[0]
        if reply.ok is not None:
            return "ok", decode(reply.ok.payload.to_bytes())[0]
        return "err", decode(reply.err.payload.to_bytes())[0]

    def put(self, key: str, value: Any = None, *, raw: bytes | None = None) -> float:
        payload = raw if raw is not None else json.dumps(value).encode()
        wall = time.time()
        self.session.put(key, payload)
        return wall

    def reset(self, robot: str = "r1") -> None:
        """Make the robot idle: a simulator token that disappears cancels its plan."""
        token = self.session.liveliness().declare_token(f"twr/{robot}/alive/simulator")
        time.sleep(0.05)
        token.undeclare()
        time.sleep(0.1)
        wait_for(lambda: self.alive_keys(f"twr/{robot}/alive/planner"), 5, "planner token")
        time.sleep(0.05)

    def alive_keys(self, keyexpr: str) -> list[str]:
        return [str(r.ok.key_expr) for r in self.session.liveliness().get(keyexpr, timeout=1)
                if r.ok is not None]


@pytest.fixture(scope="module")
def rig() -> Iterator[Rig]:
    port = free_port()
    ep = endpoint(port)
    with zenoh.open(router_config(ep)) as session, proc_group() as group:
        refs, events, trajs = Inbox(unpack_ref), Inbox(), Inbox()
        subs = [session.declare_subscriber("twr/*/wheels/ref", refs),
                session.declare_subscriber("twr/*/events", events),
                session.declare_subscriber("twr/*/trajectory", trajs)]
        proc = group.python("planner", "twr.services.planner_service", "--connect", ep,
                            "--no-multicast-scouting")
        states = StateStream(session)
        states.start()
        r = Rig(session, group, proc, port, states, refs, events, trajs)
        try:
            wait_for(lambda: not proc.alive() or r.alive_keys("twr/r1/alive/planner"), 20,
                     "planner liveliness token of r1")
            assert proc.alive(), proc.log()
            yield r
        finally:
            states.stop()
            for sub in subs:
                sub.undeclare()
            code = proc.stop()
            print(group.logs())
            assert code == 0, f"planner exit code {code}\n{proc.log()}"


def core_plan(points: list[list[float]], **opts: Any) -> Any:
    robot = planner.load_robot()
    start = planner.StartState(position=(0.0, 0.0), heading=0.0, speed=0.0)
    return planner.plan(robot, start, points, planner.PlanOptions(**opts))


def ref_of(rig: Rig, plan_id: str, timeout: float = 5.0) -> dict[str, Any]:
    return rig.refs.wait(lambda m: m.get("plan_id") == plan_id, timeout, f"ref of {plan_id}")


def event_of(rig: Rig, etype: str, robot: str = "r1", timeout: float = 5.0,
             after: float = 0.0) -> dict[str, Any]:
    return rig.events.wait(
        lambda e: e.get("type") == etype and e.get("robot") == robot and e["wall"] >= after,
        timeout, f"{etype} event",
    )


def check_samples(msg: dict[str, Any], traj: Any, t0_plan: float) -> None:
    k0 = round((msg["t0"] - t0_plan) / msg["dt"])
    assert abs(msg["t0"] - (t0_plan + k0 * msg["dt"])) < 1e-9
    n = len(msg["qd"])
    smp = traj.sample(np.arange(k0, k0 + n) * msg["dt"])
    np.testing.assert_allclose(np.asarray(msg["qd"]), smp.qd, atol=1e-9, rtol=0)
    np.testing.assert_allclose(np.asarray(msg["qdd"]), smp.qdd, atol=1e-9, rtol=0)
    np.testing.assert_allclose(np.asarray(msg["tau_ff"]), smp.tau, atol=1e-9, rtol=0)
    # The planned pose of each sample, for a controller that tracks the pose (the bridge's).
    np.testing.assert_allclose(np.asarray(msg["pose"]),
                               np.column_stack((smp.x, smp.y, smp.yaw)), atol=1e-9, rtol=0)


# ============================================================================ tests
def test_dry_run_summary(rig: Rig) -> None:
    n_refs = len(rig.refs.snapshot())
    kind, summary = rig.get("twr/r1/plan", {"points": [[1.0, 0.0]], "execute": False})
    assert kind == "ok", summary
    for key in ("plan_id", "robot", "mode", "t0", "duration", "rbar_p", "planning_time_ms",
                "segments", "goal"):
        assert key in summary, key
    assert summary["robot"] == "r1" and summary["plan_id"].startswith("r1-")
    core = core_plan([[1.0, 0.0]])
    assert summary["duration"] == pytest.approx(core.duration, rel=1e-9)
    assert summary["goal"] == pytest.approx(list(core.end_pose), abs=1e-9)
    time.sleep(0.1)
    assert len(rig.refs.snapshot()) == n_refs, "a dry run must not stream"


def test_goal_streams_the_core_samples(rig: Rig) -> None:
    rig.reset()
    points = [[0.6, 0.0], [0.6, 0.4]]
    wall = rig.put("twr/r1/waypoints", {"points": points, "id": "g1"})
    acc = event_of(rig, "plan_accepted", after=wall)
    plan_id = acc["plan_id"]
    assert acc["id"] == "g1" and acc["source"] == "planner"
    first = ref_of(rig, plan_id)
    assert first["t0"] == pytest.approx(acc["t0"], abs=1e-12), "first window starts the plan"
    assert first["dt"] == pytest.approx(DT) and len(first["qd"]) == PREVIEW_SAMPLES
    assert first["epoch"] and first["robot"] == "r1"
    doc = rig.trajs.wait(lambda d: d.get("plan_id") == plan_id, 5, "trajectory")
    assert set(doc["timing"]) == {"wall_received", "wall_accepted", "wall_first_ref"}
    assert doc["timing"]["wall_received"] <= doc["timing"]["wall_accepted"]
    assert doc["t0"] == pytest.approx(acc["t0"])
    core = core_plan(points)
    assert acc["duration"] == pytest.approx(core.duration, rel=1e-9)
    # On the wire: packed float64 pairs in wheels/ref, a msgpack document with packed samples.
    raw_first = msgpack.unpackb(next(r for r in rig.refs.raw if plan_id.encode() in r))
    assert isinstance(raw_first["qd"], bytes) and len(raw_first["qd"]) == 16 * PREVIEW_SAMPLES
    smp = doc["samples"]
    assert smp["count"] == len(smp["t"]) // 8 and smp["rate"] == pytest.approx(100.0)
    expect = core.sample_uniform(smp["rate"])
    for name in ("t", "x", "y", "yaw", "R_p"):
        np.testing.assert_allclose(np.frombuffer(smp[name], "<f8"), getattr(expect, name),
                                   atol=1e-9, rtol=0, err_msg=name)
    np.testing.assert_allclose(np.frombuffer(smp["qd"], "<f8").reshape(-1, 2), expect.qd,
                               atol=1e-9, rtol=0)
    raw_doc = next(r for r in rig.trajs.raw if plan_id.encode() in r)
    assert planner.Trajectory.from_msgpack(raw_doc).duration == pytest.approx(core.duration)
    time.sleep(0.3)
    msgs = [m for m in rig.refs.snapshot() if m.get("plan_id") == plan_id]
    assert len(msgs) >= 5, "streaming at about 20 Hz (--publish-rate default)"
    seqs = [m["seq"] for m in msgs]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    t0s = [m["t0"] for m in msgs]
    assert t0s == sorted(t0s)
    for msg in msgs:
        check_samples(msg, core, acc["t0"])
    # the windows follow the sim clock
    assert msgs[-1]["t0"] > acc["t0"] + 0.1


def test_second_goal_while_moving_continues_wheel_speed(rig: Rig) -> None:
    rig.reset()
    points1 = [[1.0, 0.0]]
    wall = rig.put("twr/r1/waypoints", {"points": points1})
    acc1 = event_of(rig, "plan_accepted", after=wall)
    time.sleep(0.6)  # the synthetic sim clock advances: the robot is "moving"
    points2 = [[1.0, 0.5]]
    wall2 = rig.put("twr/r1/waypoints", {"points": points2})
    acc2 = event_of(rig, "plan_accepted", after=wall2)
    assert acc2["plan_id"] != acc1["plan_id"] and acc2["replaces"] == acc1["plan_id"]
    first2 = ref_of(rig, acc2["plan_id"])
    old = core_plan(points1)
    t_sw = acc2["t0"] - acc1["t0"]
    assert t_sw > 0.5
    k_sw = round(t_sw / DT)
    assert abs(t_sw - k_sw * DT) < 1e-6, "the switch time lies on the old plan's grid"
    t_sw = k_sw * DT
    new = planner.replan(old, t_sw, points2, planner.PlanOptions())
    assert first2["t0"] == pytest.approx(acc2["t0"], abs=1e-12)
    check_samples(first2, new, acc2["t0"])
    qd_old = old.sample(t_sw).qd.reshape(-1, 2)[0]
    core_jump = np.abs(new.sample(0.0).qd.reshape(-1, 2)[0] - qd_old)
    wire_jump = np.abs(np.asarray(first2["qd"][0]) - qd_old)
    assert np.all(wire_jump <= core_jump + 1e-6), (wire_jump, core_jump)
    assert np.max(np.abs(qd_old)) > 1.0, "the old plan was moving at the switch"
    # the old plan's last window before the switch overlaps: the switch is in the future
    old_msgs = [m for m in rig.refs.snapshot() if m.get("plan_id") == acc1["plan_id"]]
    assert old_msgs and old_msgs[-1]["t0"] <= acc2["t0"]


def test_stop_while_moving(rig: Rig) -> None:
    rig.reset()
    wall = rig.put("twr/r1/waypoints", {"points": [[1.0, 0.0]]})
    acc = event_of(rig, "plan_accepted", after=wall)
    time.sleep(0.5)
    wall2 = rig.put("twr/r1/stop", {})
    ev = event_of(rig, "stopped", after=wall2)
    assert ev["replaces"] == acc["plan_id"] and ev["plan_id"] != acc["plan_id"]
    first = ref_of(rig, ev["plan_id"])
    old = core_plan([[1.0, 0.0]])
    t_sw = ev["t0"] - acc["t0"]
    halt = planner.stop(old, round(t_sw / DT) * DT)
    check_samples(first, halt, ev["t0"])
    last = rig.refs.wait(lambda m: m.get("plan_id") == ev["plan_id"] and m["hold"],
                         halt.duration + 3, "hold message of the stop")
    assert np.allclose(last["qd"][-1], halt.sample(halt.duration).qd.reshape(-1, 2)[0])


def test_short_goal_reaches_and_holds(rig: Rig) -> None:
    rig.reset()
    wall = rig.put("twr/r1/waypoints", [[0.05, 0.0]])
    acc = event_of(rig, "plan_accepted", after=wall)
    hold = rig.refs.wait(lambda m: m.get("plan_id") == acc["plan_id"] and m["hold"],
                         acc["duration"] + 3, "hold")
    core = core_plan([[0.05, 0.0]])
    check_samples(hold, core, acc["t0"])
    assert hold["t0"] + (len(hold["qd"]) - 1) * DT >= acc["t0"] + acc["duration"] - 1e-9
    reached = event_of(rig, "goal_reached", after=wall, timeout=acc["duration"] + 3)
    assert reached["plan_id"] == acc["plan_id"]
    seg = event_of(rig, "segment_started", after=wall)
    assert seg["plan_id"] == acc["plan_id"] and seg["segment"] == 0
    order = [e["type"] for e in rig.events.snapshot()
             if e.get("plan_id") == acc["plan_id"] and e.get("robot") == "r1"]
    assert order.index("plan_accepted") < order.index("segment_started")
    assert order.index("segment_started") < order.index("goal_reached")
    assert order[-1] == "goal_reached"


def test_simulator_gone_cancels_the_plan(rig: Rig) -> None:
    token = rig.session.liveliness().declare_token("twr/r1/alive/simulator")
    time.sleep(0.1)
    wall = rig.put("twr/r1/waypoints", {"points": [[1.0, 0.0]]})
    acc = event_of(rig, "plan_accepted", after=wall)
    token.undeclare()
    ev = event_of(rig, "plan_cancelled", after=wall)
    assert ev["plan_id"] == acc["plan_id"] and ev["reason"] == "simulator_gone"
    time.sleep(0.2)
    n = len([m for m in rig.refs.snapshot() if m.get("plan_id") == acc["plan_id"]])
    time.sleep(0.2)
    assert len([m for m in rig.refs.snapshot() if m.get("plan_id") == acc["plan_id"]]) == n


def test_bridge_gone_cancels_the_plan(rig: Rig) -> None:
    """A bridge is a robot's endpoint as its simulator is (docs/WIRE.md ``alive``)."""
    rig.reset()
    token = rig.session.liveliness().declare_token("twr/r1/alive/bridge")
    time.sleep(0.1)
    wall = rig.put("twr/r1/waypoints", {"points": [[1.0, 0.0]]})
    acc = event_of(rig, "plan_accepted", after=wall)
    token.undeclare()
    ev = event_of(rig, "plan_cancelled", after=wall)
    assert ev["plan_id"] == acc["plan_id"] and ev["reason"] == "bridge_gone"
    time.sleep(0.2)
    n = len([m for m in rig.refs.snapshot() if m.get("plan_id") == acc["plan_id"]])
    time.sleep(0.2)
    assert len([m for m in rig.refs.snapshot() if m.get("plan_id") == acc["plan_id"]]) == n
    assert "bridge of r1 gone" in rig.proc.log()


@pytest.mark.parametrize(
    ("raw", "code", "field"),
    [
        (b"{not json", "malformed_payload", "payload"),
        (b'{"points": [[1.0, NaN]]}', "invalid_waypoints", "points[0][1]"),
        (b'{"points": [[1.0, 0.0]], "colour": "red"}', "unknown_key", "colour"),
        (b'{"points": [[1.0, 0.0]], "append": "yes"}', "invalid_field", "append"),
        (b'{"heading": 1.0}', "invalid_goal", "points"),
        (b"", "malformed_payload", "payload"),
    ],
)
def test_malformed_goals(rig: Rig, raw: bytes, code: str, field: str) -> None:
    kind, body = rig.get("twr/r1/plan", None, raw=raw)
    assert kind == "err", body
    assert body["error"]["code"] == code and body["error"]["field"] == field
    assert body["error"]["message"]
    wall = rig.put("twr/r1/waypoints", raw=raw)
    ev = rig.events.wait(lambda e: e.get("type") in ("error", "plan_rejected")
                         and e["wall"] >= wall and e.get("robot") == "r1", 5, "error event")
    assert ev["error"]["code"] == code and ev["error"]["field"] == field
    assert rig.proc.alive()


def test_nan_message_names_the_field(rig: Rig) -> None:
    kind, body = rig.get("twr/r1/plan", None, raw=b'{"points": [[0, 0], [1, 1], [2, NaN]]}')
    assert kind == "err"
    assert body["error"]["message"] == "points[2][1] must be a finite number, got nan"


def test_unknown_robot(rig: Rig) -> None:
    kind, body = rig.get("twr/ghost/plan", {"points": [[1, 0]]})
    assert kind == "err" and body["error"]["code"] == "unknown_robot"
    kind, body = rig.get("twr/*/plan", {"points": [[1, 0]]})
    assert kind == "err" and body["error"]["code"] == "unknown_robot"
    wall = rig.put("twr/ghost/waypoints", {"points": [[1, 0]]})
    ev = event_of(rig, "error", robot="ghost", after=wall)
    assert ev["error"]["code"] == "unknown_robot"
    wall = rig.put("twr/ghost/stop", {})
    ev = event_of(rig, "error", robot="ghost", after=wall)
    assert ev["error"]["code"] == "unknown_robot"


def test_planner_error_is_rejected(rig: Rig) -> None:
    kind, body = rig.get("twr/r1/plan", {"points": [[1, 0]], "mode": "no-such-mode",
                                         "execute": False})
    assert kind == "err", body
    try:
        core_plan([[1, 0]], mode="no-such-mode")
    except planner.errors.PlannerError as exc:
        assert body["error"]["code"] == exc.code
    else:  # pragma: no cover - the core accepted it
        pytest.fail("the core accepted an unknown mode")


def test_msgpack_request_gets_msgpack_reply(rig: Rig) -> None:
    raw = msgpack.packb({"points": [[0.5, 0.0]], "execute": False})
    replies = list(rig.session.get("twr/r1/plan", payload=raw, timeout=5))
    assert replies and replies[0].ok is not None
    data = replies[0].ok.payload.to_bytes()
    assert msgpack.unpackb(data)["robot"] == "r1"
    assert str(replies[0].ok.encoding).startswith("application/msgpack")
    kind, body = rig.get("twr/r1/plan", None, raw=msgpack.packb({"points": "x"}))
    assert kind == "err" and body["error"]["field"] == "points"


def test_still_plans_after_errors(rig: Rig) -> None:
    for raw in (b"\xc1\xc1", b"[[1, Infinity]]", b'{"points": []}', b"[" * 5000):
        rig.put("twr/r1/waypoints", raw=raw)
    kind, body = rig.get("twr/r1/plan", {"points": [[0.3, 0.2]], "execute": False})
    assert kind == "ok", body
    assert rig.proc.alive()


@pytest.mark.skipif(not ZENOH_CLI.exists() and not shutil.which("zenoh"), reason="no zenoh-cli")
def test_zenoh_cli_put_plans(rig: Rig) -> None:
    rig.reset()
    cli = str(ZENOH_CLI) if ZENOH_CLI.exists() else str(shutil.which("zenoh"))
    wall = time.time()
    subprocess.run(
        [cli, "--mode", "client", "--connect", endpoint(rig.port),
         "--cfg", "scouting/multicast/enabled:false",
         "put", "-k", "twr/r1/waypoints", "-v", '{"points": [[1,0]]}'],
        check=True, timeout=30, capture_output=True,
    )
    acc = event_of(rig, "plan_accepted", after=wall, timeout=10)
    first = ref_of(rig, acc["plan_id"])
    check_samples(first, core_plan([[1.0, 0.0]]), acc["t0"])
    out = subprocess.run(
        [cli, "--mode", "client", "--connect", endpoint(rig.port),
         "--cfg", "scouting/multicast/enabled:false", "--cfg", "queries_default_timeout:5000",
         "get", "-s", "twr/r1/plan", "-v", '{"points": [[1,0]], "execute": false}',
         "--decoder", "json"],
        check=True, timeout=30, capture_output=True, text=True,
    )
    line = [x for x in out.stdout.splitlines() if x.strip()][-1]
    assert "r1-" in line, out


def test_get_with_execute_plans_and_streams(rig: Rig) -> None:
    rig.reset()
    wall = time.time()
    kind, summary = rig.get("twr/r1/plan", {"points": [[0.4, 0.3]]})
    assert kind == "ok", summary
    acc = event_of(rig, "plan_accepted", after=wall)
    assert acc["plan_id"] == summary["plan_id"]
    first = ref_of(rig, summary["plan_id"])
    check_samples(first, core_plan([[0.4, 0.3]]), summary["t0"])
    doc = rig.trajs.wait(lambda d: d.get("plan_id") == summary["plan_id"], 5, "trajectory")
    assert doc["timing"]["wall_first_ref"] >= doc["timing"]["wall_accepted"]
    first_ev = event_of(rig, "first_reference", after=wall)
    assert first_ev["plan_id"] == summary["plan_id"]


def test_liveliness_tokens(rig: Rig) -> None:
    assert rig.alive_keys("twr/_planner/alive/planner") == ["twr/_planner/alive/planner"]
    assert "twr/r1/alive/planner" in rig.alive_keys("twr/*/alive/planner")


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_clean_exit_on_signal(rig: Rig, sig: str) -> None:
    import signal as signal_module

    group = ProcGroup()
    proc = group.python("planner-extra", "twr.services.planner_service", "--connect",
                        endpoint(rig.port), "--no-multicast-scouting", "--robots", "r9")
    try:
        wait_for(lambda: "serving" in proc.log() or not proc.alive(), 20, "planner start")
        assert proc.alive(), proc.log()
        code = proc.stop(getattr(signal_module, sig))
        assert code == 0, proc.log()
    finally:
        group.stop_all()


def test_bad_flags_exit_nonzero() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "twr.services.planner_service", "--ref-rate", "0"],
        capture_output=True, text=True, timeout=30, cwd=Path(__file__).resolve().parents[1],
    )
    assert out.returncode == 2 and "--ref-rate" in out.stderr


def test_lead_grows_with_reported_late_starts_and_decays() -> None:
    """The lead of new plans: --lead at least; 1.5 x (state age + planning time) under load;
    plus the allowance for the late starts the simulators report, which halves every
    LATE_HALF_LIFE; capped at MAX_LEAD; a stop gets half --lead at least."""
    from twr.services.planner_service.lead import LATE_HALF_LIFE, MAX_LEAD, LeadEstimator

    est = LeadEstimator(0.06)
    assert est.lead(100.0) == 0.06 and est.lead(100.0, urgent=True) == 0.03
    est.transited(0.02, 100.0)
    est.planned_in(0.03)
    assert est.lead(100.0) == pytest.approx(1.5 * (0.02 + 0.03))  # 75 ms > 60 ms
    assert est.lead(100.0, planning=False) == 0.06  # 30 ms of transit: the floor
    assert est.late_seen(0.04, 100.0) == pytest.approx(0.04)
    assert est.lead(100.0) == pytest.approx(0.075 + 0.04)
    assert est.lead(100.0, planning=False) == pytest.approx(0.06 + 0.04)
    assert est.lead(100.0 + LATE_HALF_LIFE) == pytest.approx(0.075 + 0.02, rel=1e-3)
    assert est.late_seen(0.01, 100.0 + LATE_HALF_LIFE) == pytest.approx(0.02, rel=1e-3)
    est.late_seen(5.0, 200.0)  # a frozen simulator: capped
    assert est.lead(200.0) == pytest.approx(MAX_LEAD)
    stop = LeadEstimator(0.06)
    assert stop.lead(0.0, planning=False, urgent=True) == pytest.approx(0.03)
    assert LeadEstimator(0.5).lead(0.0) == 0.5  # a --lead above MAX_LEAD is kept


@pytest.mark.parametrize("time_scale", [1.0, 3.0])
def test_a_replan_switches_a_wall_lead_ahead_at_any_time_scale(time_scale: float) -> None:
    """The lead is wall time: a simulator at time scale k has run k times the lead (in sim
    seconds) by the time the replan's first references reach it, so the switch is k leads
    ahead of the sim clock (at time scale 3 a 60 ms lead put the switch 120 ms of sim time
    too early: the robot had passed it when the references came)."""
    import logging

    from twr.services.planner_service.clock import MeasuredState
    from twr.services.planner_service.lead import LeadEstimator
    from twr.services.planner_service.planning import plan_goal
    from twr.services.planner_service.streaming import ActivePlan, last_index
    from twr.services.wire.goals import goal_from_value

    settings = Settings()
    core = planner.Planner(planner.load_robot())
    traj = core.plan(planner.StartState(), [[3.0, 0.0], [3.0, 2.0]])
    current = ActivePlan("p", traj, 10.0, last_index(traj.duration, settings.dt), "goal", {})
    now = 12.0
    state = MeasuredState(t=now, wall=time.time(), time_scale=time_scale, pose=(0, 0, 0),
                          status="tracking")
    leads = LeadEstimator(0.06)
    planned = plan_goal(core, goal_from_value({"points": [[3.0, 0.0], [3.0, -2.0]]}), state,
                        current, now, settings, leads, logging.getLogger("test"))
    ahead = planned.t0 - now
    # (a few ms more where the replan took long enough to be planned again, later_switch)
    assert 0.06 * time_scale <= ahead < 0.06 * time_scale + 0.05, ahead


def test_replaced_plan_is_streamed_up_to_the_switch() -> None:
    """A plan replaced from a switch beyond the end of its last streamed window (a lead
    longer than the preview: on a loaded machine the lead grows) is streamed up to that
    switch (the planner's bridge window), so that no control step between the two plans is
    left without a reference."""
    preview, lead = 0.1, 0.15  # the switch ~0.1 s beyond the last regular window
    port = free_port()
    ep = endpoint(port)
    with zenoh.open(router_config(ep)) as session, proc_group() as group:
        refs, events = Inbox(unpack_ref), Inbox()
        subs = [session.declare_subscriber("twr/*/wheels/ref", refs),
                session.declare_subscriber("twr/*/events", events)]
        proc = group.python("planner", "twr.services.planner_service", "--connect", ep,
                            "--no-multicast-scouting", "--preview", str(preview),
                            "--lead", str(lead))
        states = StateStream(session)
        states.start()
        rig = Rig(session, group, proc, port, states, refs, events, Inbox())
        try:
            wait_for(lambda: not proc.alive() or rig.alive_keys("twr/r1/alive/planner"), 20,
                     "planner liveliness token of r1")
            wall = rig.put("twr/r1/waypoints", {"points": [[2.0, 0.0]]})
            acc1 = event_of(rig, "plan_accepted", after=wall)
            time.sleep(0.8)
            wall2 = rig.put("twr/r1/waypoints", {"points": [[2.0, 0.5]]})
            acc2 = event_of(rig, "plan_accepted", after=wall2)
            ref_of(rig, acc2["plan_id"])
            time.sleep(0.2)
        finally:
            states.stop()
            for sub in subs:
                sub.undeclare()
            assert proc.stop() == 0, proc.log()
    assert acc2["replaces"] == acc1["plan_id"]
    old = [m for m in refs.snapshot() if m.get("plan_id") == acc1["plan_id"]]
    dt = old[0]["dt"]
    n_switch = round((acc2["t0"] - acc1["t0"]) / dt)  # the switch, on the old plan's grid
    covered = np.zeros(n_switch, dtype=bool)
    for m in old:
        k0 = round((m["t0"] - acc1["t0"]) / dt)
        covered[max(k0, 0):min(k0 + len(m["qd"]), n_switch)] = True
    # (the first window starts WINDOW_BACK before the estimated sim time: from step 0 on)
    missing = np.nonzero(~covered)[0]
    spans = [(round((m["t0"] - acc1["t0"]) / dt), len(m["qd"])) for m in old]
    assert not missing.size, (
        f"old plan's steps {missing[:5]}.. of {n_switch} not streamed; windows {spans}"
    )
    windows = round(preview / dt)
    last_regular = max(round((m["t0"] - acc1["t0"]) / dt) for m in old[:-1]) + windows
    assert last_regular < n_switch, "the test needs a switch beyond the last regular window"


def test_a_state_without_torques_is_a_state() -> None:
    """The bridge's states have ``tau`` null when the robot measures no torques."""
    state = measured_state({"robot": "r1", "t": 1765500000.25, "seq": 3, "pose": [1.0, 2.0, 0.5],
                            "v": 0.0, "omega": 0.0, "qd": [0.0, 0.0], "tau": None,
                            "status": "idle", "wall": 1765500000.3, "time_scale": 1.0})
    assert state is not None and state.pose == (1.0, 2.0, 0.5)
    assert state.sim_now(1765500000.4) == pytest.approx(1765500000.35)
