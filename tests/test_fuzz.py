"""Bad input, fast: generated bad payloads on every input key of a real stack, and the same
spirit for the library API (hypothesis over ``Planner.plan``) and the ``twr plan`` CLI.

A real stack (router, planner, simulator, monitor as separate processes, 127.0.0.1, no
multicast) receives at least ``N_PER_KEY`` bad payloads on each of ``twr/<robot>/waypoints``
(put), ``twr/<robot>/plan`` (get) and ``twr/<robot>/stop`` (put).  Every one must get a
reply_err or an ``error`` / ``plan_rejected`` event whose ``error`` has a code, a message and
a field named in the message; no service may die or grow its RSS beyond ``RSS_SLACK_KB``
(``/proc/<pid>/status``, after a warm-up round); a valid goal afterwards is planned and
driven to its end.  What counts as a bad stop is in docs/WIRE.md: a stop always stops, a
malformed stop payload is reported with an extra ``error`` event.
"""

from __future__ import annotations

import json
import math
import random
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from tests.procs import (
    WireRecorder,
    alive_tokens,
    client_config,
    endpoint,
    free_port,
    get_json,
    wait_for,
)
from twr import planner
from twr.planner.errors import PlannerError
from twr.services.tools import cli
from twr.services.tools.launcher import Stack, StackOptions
from twr.services.wire import decode, encode
from twr.services.wire.goals import GoalError, parse_goal

pytestmark = pytest.mark.system

N_PER_KEY = 1000  # bad payloads per input key (the issue asks for at least 1000)
N_WARMUP = 150  # per key, before the RSS baseline
HUGE_POINTS = 1_000_000  # points of the few "huge array" payloads
N_HUGE = 2  # huge payloads per key and format (each is several MB)
RSS_SLACK_KB = 40_000  # allowed RSS growth per service between warm-up and the end
TIME_SCALE = 4.0
UNKNOWN_ROBOTS = ("ghost", "r99", "R1")
ERROR_TYPES = ("error", "plan_rejected")
# Puts are sent as fast as possible: with the default congestion control (drop) a burst of
# puts from one session loses some on the way (measured: 58 of 150); BLOCK makes it lossless.
BLOCK = zenoh.CongestionControl.BLOCK


# ============================================================================ payloads
class BadPayloads:
    """Deterministic generator of bad goal / stop payloads.  ``pose`` is the robot's
    position (for "repeated points at the start", which the planner core refuses)."""

    def __init__(self, seed: int, pose: tuple[float, float]) -> None:
        self.rng = random.Random(seed)
        self.pose = pose
        self.valid = {"points": [[0.4, 0.1], [0.6, 0.3]], "heading": 0.5, "v_final": 0.0,
                      "mode": "paper", "append": False, "r": 0.1, "m": 3, "id": "fuzz"}
        self._huge: list[bytes] = []

    def huge(self) -> list[bytes]:
        if not self._huge:
            pts = [[0.001 * (i % 1000), 0.5] for i in range(HUGE_POINTS)]
            self._huge = [json.dumps({"points": pts}).encode(), msgpack.packb(pts)]
            assert all(len(b) > (1 << 20) for b in self._huge)
        return self._huge

    def _enc(self, value: Any) -> bytes:
        if self.rng.random() < 0.5:
            try:
                return json.dumps(value, allow_nan=True).encode()
            except (TypeError, ValueError):  # bytes, huge ints: msgpack only
                pass
        return msgpack.packb(value, use_bin_type=True)

    def _wrong(self) -> Any:
        return self.rng.choice([
            "x", "", "1.0", True, False, [], {}, [1, 2, 3], {"a": 1}, [[1, 2]], -1, 2.5,
            10**18, "paper", b"\x00\x01", math.nan, math.inf, -math.inf, None,
        ])

    # each generator returns one payload (bytes)
    def truncated(self) -> bytes:
        whole = self._enc(self.valid)
        return whole[: self.rng.randrange(1, len(whole))]

    def invalid_json(self) -> bytes:
        text = json.dumps(self.valid)
        i = self.rng.randrange(len(text))
        junk = self.rng.choice(["", "{", "}", "]", ",,", ":", "\"", "\\", "NaNx", "\x00", "'"])
        return (text[:i] + junk + text[i + 1:]).encode("utf-8", "replace")

    def random_bytes(self) -> bytes:
        n = self.rng.choice([1, 2, 3, 8, 64, 500])
        return bytes(self.rng.randrange(256) for _ in range(n))

    def wrong_type(self) -> bytes:
        goal = dict(self.valid)
        key = self.rng.choice(["points", "heading", "v_final", "mode", "append", "r", "m", "id",
                               "execute"])
        goal[key] = self._wrong()
        if key == "points" and self.rng.random() < 0.5:
            goal["points"] = [[0.5, 0.0], [self._wrong(), 0.3]]
        return self._enc(goal)

    def not_a_goal(self) -> bytes:
        return self._enc(self.rng.choice([
            {}, {"heading": 1.0}, {"x": 1.0}, {"y": 2.0}, {"points": [[1, 0]], "x": 1, "y": 1},
            "points", 42, None, True, 1.5, [], {"points": []}, {"points": [[]]}, [[1.0]],
            [[1.0, 2.0, 3.0]], {"points": {"x": 1, "y": 2}}, {"points": [[0.5, 0.5]], "speed": 1},
            {"Points": [[1, 0]]}, {"points": [[1, 0]], "v_final": -1.0},
            {"points": [[1, 0]], "r": 0.0}, {"points": [[1, 0]], "m": 3.5},
            {"points": [[1, 0]], "id": "x" * 500}, {"": 1, "points": [[1, 0]]},
            {5: 1, "points": [[1, 0]]}, {"points": [[1, 0]], None: 2},
        ]))

    def non_finite(self) -> bytes:
        bad = self.rng.choice([math.nan, math.inf, -math.inf])
        goal: Any = self.rng.choice([
            {"points": [[bad, 0.0]]}, {"points": [[0.5, 0.0], [0.5, bad]]},
            {"points": [[0.5, 0.0]], "heading": bad}, {"points": [[0.5, 0.0]], "r": bad},
            {"points": [[0.5, 0.0]], "v_final": bad}, {"x": bad, "y": 0.0}, [[0.1, bad]],
        ])
        if self.rng.random() < 0.5:  # JSON text with NaN / Infinity literals
            return json.dumps(goal, allow_nan=True).encode()
        return msgpack.packb(goal)

    def big_coordinate(self) -> bytes:
        big = self.rng.choice([1e12, -1e12, 1e300, -1e7, 10**18])
        return self._enc(self.rng.choice([
            {"points": [[big, 0.0]]}, {"points": [[0.5, 0.0], [0.5, big]]},
            {"x": big, "y": 1.0}, [[big, big]],
        ]))

    def many_points(self) -> bytes:
        n = self.rng.choice([1001, 2000, 20_000])
        return self._enc({"points": [[0.5, 0.5]] * n})

    def deep(self) -> bytes:
        depth = self.rng.choice([1000, 50_000])
        return self.rng.choice([b"[" * depth + b"]" * depth, b"\x91" * depth + b"\xc0",
                                b'{"points":' + b"[" * depth])

    def semantic(self) -> bytes:
        """Well-formed goals that the planner must refuse (core or service rules)."""
        x, y = self.pose
        return self._enc(self.rng.choice([
            {"points": [[x, y], [x, y], [x, y]]},  # repeated points, all at the start
            {"points": [[x + 1e-6, y], [x, y - 1e-5]]},  # within the noise of the start
            {"points": [[0.5, 0.0]], "mode": self.rng.choice(["fast", "PAPER", "x" * 50])},
            {"points": [[0.5, 0.0]], "m": self.rng.choice([2, 1, 0, -3])},
            {"points": [[0.2, 0.0], [0.2, 0.05], [0.0, 0.05]], "r": 5.0},  # r does not fit
            {"points": [[9e5, 0.0]]},  # a plan of days: plan_too_long
        ]))

    GOAL_KINDS: tuple[str, ...] = (
        "truncated", "invalid_json", "random_bytes", "wrong_type", "not_a_goal", "non_finite",
        "big_coordinate", "many_points", "deep", "semantic",
    )

    def goal_payloads(self, n: int) -> list[bytes]:
        out: list[bytes] = list(self.huge()) * N_HUGE
        while len(out) < n:
            kind = self.rng.choice(self.GOAL_KINDS)
            payload = getattr(self, kind)()
            if kind != "semantic" and _parses(payload):
                continue  # a mutation that happens to be a valid goal is not a bad payload
            out.append(payload)
        return out

    def stop_payloads(self, n: int) -> list[bytes]:
        out: list[bytes] = list(self.huge())
        while len(out) < n:
            payload = getattr(self, self.rng.choice(self.GOAL_KINDS))()
            if _stop_is_wellformed(payload):
                continue
            out.append(payload)
        return out


def _parses(payload: bytes) -> bool:
    try:
        parse_goal(payload)
    except GoalError:
        return False
    return True


def _stop_is_wellformed(payload: bytes) -> bool:
    if not payload.strip():
        return True
    try:
        value, _ = decode(payload)
    except Exception:
        return False
    return value is None or (isinstance(value, dict) and set(value) <= {"id"})


# ============================================================================ the stack


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("fuzz")
    ep = endpoint(free_port())
    lines: list[str] = []
    opts = StackOptions(listen=[ep], multicast=False, robots=1, time_scale=TIME_SCALE,
                        db=str(tmp / "metrics.db"), ready_timeout=60.0)
    with Stack(opts, sink=lambda name, line: lines.append(f"{name}| {line}")) as st_:
        conf = client_config(ep)
        with zenoh.open(conf) as session:
            ev = WireRecorder()
            session.declare_subscriber("twr/*/events", ev.on_event)
            session.declare_subscriber("twr/*/state", ev.on_state)
            wait_for(lambda: "r1" in ev.latest, 20.0, "state of r1")
            yield {"stack": st_, "session": session, "events": ev, "lines": lines}


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for pid {pid}")


def service_rss(st_: Stack) -> dict[str, int]:
    return {n: rss_kb(p) for n, p in st_.pids().items() if n != "router"}


def check_error(body: Any, where: str, problems: list[str]) -> None:
    err = body.get("error") if isinstance(body, dict) else None
    if not isinstance(err, dict):
        problems.append(f"{where}: no error object in {str(body)[:200]}")
        return
    code, message, field = err.get("code"), err.get("message"), err.get("field")
    if not (isinstance(code, str) and code and isinstance(message, str) and message):
        problems.append(f"{where}: code/message missing in {err}")
    elif not (isinstance(field, str) and field and field in message):
        problems.append(f"{where}: field {field!r} not named in message {message!r}")


def fuzz_waypoints(session: zenoh.Session, ev: WireRecorder, payloads: list[bytes]) -> list[str]:
    """Put every payload (to r1, some to unknown robots); one error event each."""
    problems: list[str] = []
    rng = random.Random(7)
    mark = ev.mark()
    for i, payload in enumerate(payloads):
        robot = rng.choice(UNKNOWN_ROBOTS) if i % 10 == 9 else "r1"
        if robot != "r1":  # a valid goal to a robot nobody serves
            payload = encode({"points": [[0.5, 0.0]]})
        session.put(f"twr/{robot}/waypoints", payload, congestion_control=BLOCK)
    n = len(payloads)

    def answered() -> bool:
        return sum(1 for e in ev.since(mark) if e.get("type") in ERROR_TYPES) >= n

    wait_for(answered, 60.0, f"{n} error events for the bad waypoints")
    time.sleep(0.3)  # nothing more may come
    got = ev.since(mark)
    errors = [e for e in got if e.get("type") in ERROR_TYPES and e.get("source") == "planner"]
    if len(errors) != n:
        problems.append(f"waypoints: {len(errors)} error events for {n} payloads")
    accepted = [e for e in got if e.get("type") == "plan_accepted"]
    if accepted:
        problems.append(f"waypoints: bad payloads accepted: {accepted[:3]}")
    for e in errors:
        check_error(e, f"waypoints event {e.get('type')}", problems)
    return problems


def fuzz_plan(session: zenoh.Session, payloads: list[bytes]) -> list[str]:
    problems: list[str] = []
    rng = random.Random(8)
    for i, payload in enumerate(payloads):
        robot = rng.choice(UNKNOWN_ROBOTS) if i % 10 == 9 else "r1"
        if robot != "r1":
            payload = encode({"points": [[0.5, 0.0]], "execute": False})
        replies = list(session.get(f"twr/{robot}/plan", payload=payload, timeout=10.0))
        if len(replies) != 1 or replies[0].err is None:
            oks = [r.ok.payload.to_bytes()[:200] for r in replies if r.ok is not None]
            problems.append(f"plan #{i} ({payload[:60]!r}): {len(replies)} replies, ok={oks}")
            continue
        try:
            body, _ = decode(replies[0].err.payload.to_bytes())
        except Exception as exc:
            problems.append(f"plan #{i}: undecodable reply_err: {exc}")
            continue
        if body == "Timeout" or isinstance(body, str):
            problems.append(f"plan #{i} ({payload[:60]!r}): {body!r}")
            continue
        check_error(body, f"plan #{i} ({payload[:40]!r})", problems)
    return problems


def fuzz_stop(session: zenoh.Session, ev: WireRecorder, payloads: list[bytes]) -> list[str]:
    """A bad stop payload still stops (``stopped`` event) and is reported (``error``)."""
    problems: list[str] = []
    mark = ev.mark()
    n_r1 = 0
    for i, payload in enumerate(payloads):
        robot = UNKNOWN_ROBOTS[i % len(UNKNOWN_ROBOTS)] if i % 10 == 9 else "r1"
        n_r1 += robot == "r1"
        session.put(f"twr/{robot}/stop", payload, congestion_control=BLOCK)
    n = len(payloads)

    def answered() -> bool:
        return sum(1 for e in ev.since(mark) if e.get("type") == "error") >= n

    wait_for(answered, 60.0, f"{n} error events for the bad stops")
    time.sleep(0.3)
    got = ev.since(mark)
    errors = [e for e in got if e.get("type") == "error" and e.get("source") == "planner"]
    stopped = [e for e in got if e.get("type") == "stopped" and e.get("robot") == "r1"]
    if len(errors) != n:
        problems.append(f"stop: {len(errors)} error events for {n} payloads")
    if len(stopped) != n_r1:
        problems.append(f"stop: {len(stopped)} stopped events for {n_r1} stops of r1")
    for e in errors:
        check_error(e, "stop event", problems)
    return problems


def test_bad_payloads_on_every_input_key(stack) -> None:
    session, ev, st_ = stack["session"], stack["events"], stack["stack"]
    pose = ev.latest["r1"]["pose"]
    gen = BadPayloads(seed=20261212, pose=(pose[0], pose[1]))
    # Warm-up round (imports, caches, Zenoh buffers), then the RSS baseline.
    warm = gen.goal_payloads(N_WARMUP)
    problems = fuzz_waypoints(session, ev, warm) + fuzz_plan(session, warm[:N_WARMUP])
    problems += fuzz_stop(session, ev, gen.stop_payloads(N_WARMUP))
    assert not problems, "\n".join(problems[:20])
    before = service_rss(st_)
    t0 = time.monotonic()
    counts = {}
    for key in ("waypoints", "plan", "stop"):
        payloads = gen.stop_payloads(N_PER_KEY) if key == "stop" else gen.goal_payloads(N_PER_KEY)
        counts[key] = len(payloads)
        if key == "waypoints":
            problems += fuzz_waypoints(session, ev, payloads)
        elif key == "plan":
            problems += fuzz_plan(session, payloads)
        else:
            problems += fuzz_stop(session, ev, payloads)
    elapsed = time.monotonic() - t0
    after = service_rss(st_)
    print(f"fuzz: {counts} payloads in {elapsed:.1f} s; RSS kB before {before} after {after}")
    assert not problems, f"{len(problems)} problems:\n" + "\n".join(problems[:20])
    assert not st_.failed(), f"services died: {st_.failed()}\n" + "\n".join(stack["lines"][-40:])
    for name, kb in after.items():
        assert kb - before[name] < RSS_SLACK_KB, f"{name} RSS grew {before[name]} -> {kb} kB"
    # Goals to unknown robots leave no trace in the services (no entries, no tokens).
    ghosts = [k for k in alive_tokens(session, timeout=2.0)
              if k.split("/")[1] in UNKNOWN_ROBOTS]
    assert not ghosts, ghosts
    # A valid goal afterwards is planned and driven normally.
    summary = get_json(session, "twr/r1/plan", {"points": [[0.3, 0.1]]}, timeout=10.0)
    assert "plan_id" in summary, summary
    wait_for(lambda: ev.find_event(type="goal_reached", plan_id=summary["plan_id"]),
             30.0, "goal_reached after the fuzz")
    time.sleep(0.2)
    x, y, _ = ev.latest["r1"]["pose"]
    assert math.hypot(x - 0.3, y - 0.1) < 0.03, (x, y)


def test_garbage_stop_stops_a_moving_robot(stack) -> None:
    session, ev = stack["session"], stack["events"]
    mark = ev.mark()
    session.put("twr/r1/waypoints", encode({"points": [[1.5, 0.1]]}))
    wait_for(lambda: abs(ev.latest["r1"]["v"]) > 0.1, 20.0, "r1 moving")
    session.put("twr/r1/stop", b"\xc1 not a stop \xff")
    wait_for(lambda: any(e.get("type") == "stopped" and e.get("reason") == "requested"
                         for e in ev.since(mark)), 5.0, "stopped (requested)")
    # The error event follows the stop itself (the stop is applied first).
    wait_for(lambda: any(e.get("type") == "error" for e in ev.since(mark)), 5.0, "error event")
    err = [e for e in ev.since(mark) if e.get("type") == "error"]
    assert err[0]["error"]["code"] == "malformed_payload", err
    assert err[0]["stop"] == "applied"
    wait_for(lambda: abs(ev.latest["r1"]["v"]) < 1e-3, 20.0, "r1 at rest")


# ============================================================================ library API
ROBOT = planner.load_robot()
PLANNER = planner.Planner(ROBOT)
_anything = st.one_of(
    st.none(), st.booleans(), st.text(max_size=4), st.integers(-10**15, 10**15),
    st.floats(allow_nan=True, allow_infinity=True), st.lists(st.integers(), max_size=3),
)
_coord = st.one_of(st.floats(-3.0, 3.0), st.sampled_from([1e12, -1e12, 1e6, 0.0, math.nan,
                                                          math.inf, -math.inf]),
                   st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5))
# Start positions within the workspace (the service's start is a measured pose); a start
# beyond it is test_start_beyond_the_workspace_is_refused.
_start = st.one_of(st.floats(-3.0, 3.0), st.sampled_from([1e6, -1e6, 0.0, 1e-300]),
                   st.integers(-5, 5))
_point = st.one_of(st.lists(_coord, min_size=2, max_size=2), st.lists(_anything, max_size=3),
                   _anything)
_points = st.one_of(st.lists(st.lists(_coord, min_size=2, max_size=2), max_size=6),
                    st.lists(_point, max_size=6), _anything, st.just([[0.0, 0.0]] * 4))


def _plan_only_planner_errors(points: Any, position: Any, heading: Any, speed: Any, mode: Any,
                              r: Any, m: Any, final_heading: Any, v_final: Any) -> None:
    try:
        start = planner.StartState(position=position, heading=heading, speed=speed)
        opts = planner.PlanOptions(mode=mode, r=r, m=m, final_heading=final_heading,
                                   v_final=v_final)
        traj = PLANNER.plan(start, points, opts)
    except PlannerError:
        return
    assert math.isfinite(traj.duration) and traj.duration > 0.0
    smp = traj.sample([0.0, traj.duration])
    assert all(math.isfinite(v) for v in (*smp.x, *smp.y))


@settings(max_examples=400, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
@given(points=_points, position=st.tuples(_start, _start),
       heading=st.one_of(st.none(), _coord), speed=_coord,
       mode=st.one_of(st.just("paper"), st.text(max_size=4)), r=st.one_of(st.none(), _coord),
       m=st.one_of(st.just(3), st.integers(-2, 9)),
       final_heading=st.one_of(st.none(), _coord), v_final=st.one_of(st.just(0.0), _coord))
def test_planner_plan_raises_only_planner_errors(points, position, heading, speed, mode, r, m,
                                                 final_heading, v_final) -> None:
    """Numbers of every kind (NaN, inf, 1e12, negative, int) and any points value."""
    _plan_only_planner_errors(points, position, heading, speed, mode, r, m, final_heading,
                              v_final)


@pytest.mark.parametrize("position", [(0.0, 3.0509103030436904e161), (1e12, 0.0)])
def test_start_beyond_the_workspace_is_refused(position: tuple[float, float]) -> None:
    with pytest.raises(PlannerError):
        traj = PLANNER.plan(planner.StartState(position=position, heading=None, speed=0.0),
                            [[0.0, 0.0]] * 4)
        assert traj.duration > 0.0  # reached only if nothing was raised


@pytest.mark.parametrize("speed, options, field, what", [
    # (found by the fuzz test above: a curve 1e84 m across, a ZeroDivisionError in its speed)
    (0.125, {"r": 8.590402500818958e83, "final_heading": 1.0}, "r", "approach"),
    (0.0, {"r": 1e6, "final_heading": 1.0}, "r", "approach"),
    (0.0, {"approach_distance": 3e6, "final_heading": 1.0}, "approach_distance", "approach"),
    (0.125, {"r": 1e7}, "r", "first corner"),
])
def test_a_point_an_option_puts_beyond_the_workspace_is_refused(
        speed: float, options: dict[str, float], field: str, what: str) -> None:
    """The points the planner inserts (the final heading's approach 2 r or approach_distance
    behind the goal, a moving start's corner b + r ahead) are held to the way-points'
    workspace limit, the option named."""
    start = planner.StartState(position=(0.0, 1.0), heading=0.0, speed=speed)
    with pytest.raises(planner.PathParameterError, match=f"{field} = .* puts .*{what}.* beyond "
                       "the workspace limit") as err:
        PLANNER.plan(start, [[0.0, 0.0]] * 4, planner.PlanOptions(**options))
    assert err.value.field == field
    # Within it, the same options plan (a corner r = 10 m, its approach 20 m behind the goal).
    small = {k: 10.0 if k in ("r", "approach_distance") else v for k, v in options.items()}
    assert PLANNER.plan(start, [[0.0, 0.0]] * 4, planner.PlanOptions(**small)).duration > 0.0


@settings(max_examples=300, deadline=None, database=None, report_multiple_bugs=False,
          phases=[Phase.explicit, Phase.generate],
          suppress_health_check=list(HealthCheck))
@given(points=_points, position=st.one_of(st.tuples(_coord, _coord), st.tuples(_anything)),
       heading=st.one_of(st.none(), _coord, _anything), speed=st.one_of(_coord, _anything),
       mode=st.one_of(st.just("paper"), _anything), r=st.one_of(st.none(), _coord, _anything),
       m=st.one_of(st.just(3), st.integers(-2, 9), _anything),
       final_heading=st.one_of(st.none(), _coord), v_final=st.one_of(st.just(0.0), _coord))
def test_planner_plan_wrong_types_raise_planner_errors(points, position, heading, speed, mode,
                                                       r, m, final_heading, v_final) -> None:
    _plan_only_planner_errors(points, position, heading, speed, mode, r, m, final_heading,
                              v_final)


# ============================================================================ CLI
_cli_text = st.one_of(
    st.text(max_size=30), st.sampled_from([
        "[[0,0],[1,0]]", "[[0,0]]", "[]", "[[0,0],[NaN,1]]", "[[0,0],[1e12,0]]", "{", "[[",
        "[[0,0],[1e6,0]]", "[[0,0],[0,0]]", '{"points": [[0,0],[1,"x"]]}', "/nonexistent.json",
        "[[0,0],[1,0,2]]", "[[true,false],[1,1]]", "[[0,0],[0.5,0],[0.5,0.5]]", "\x00",
    ]),
)
_cli_num = st.one_of(st.none(), st.sampled_from(["nan", "inf", "-1", "0", "1e308", "abc", "",
                                                 "0.1", "3", "2", "-inf", "1e12"]))


@settings(max_examples=150, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
@given(waypoints=_cli_text, r=_cli_num, m=_cli_num, rate=_cli_num, fh=_cli_num, fs=_cli_num,
       sh=_cli_num, mode=st.one_of(st.none(), st.sampled_from(["paper", "fast", ""])))
def test_cli_plan_reports_bad_input(capsys, waypoints, r, m, rate, fh, fs, sh, mode) -> None:
    argv = ["plan", "--waypoints", waypoints]
    for flag, value in (("--r", r), ("--m", m), ("--rate", rate), ("--final-heading", fh),
                        ("--final-speed", fs), ("--start-heading", sh), ("--mode", mode)):
        if value is not None:
            argv.append(f"{flag}={value}")
    code = cli.main(argv)  # must return, never raise
    out = capsys.readouterr()
    assert code in (0, 2, 3), (argv, code, out.err)
    if code != 0:
        assert out.err.strip(), (argv, code)
        assert "Traceback" not in out.err, out.err


@pytest.mark.parametrize("argv, code, words", [
    (["--waypoints", "[[0,0],[1,\"x\"]]"], 2, "--waypoints[1]"),
    (["--waypoints", "[[0,0],[1e12,0]]"], 3, "points[0][0]"),
    (["--waypoints", "[[0,0],[1e6,0]]"], 3, "plan_too_long"),
    (["--waypoints", "[[0,0],[1,0]]", "--m", "2"], 3, "m must be"),
    (["--waypoints", "[[0,0],[1,0]", "--r", "0.1"], 2, "invalid JSON"),
    (["--waypoints", "[[0,0],[1,0]]", "--rate", "1e9"], 2, "--rate"),
])
def test_cli_process_exit_codes(argv: list[str], code: int, words: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "twr.services.tools.cli", "plan", *argv],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert words in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
