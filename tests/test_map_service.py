"""Maps through the wire: a real router, planner and simulator (separate processes,
127.0.0.1, no multicast).  A map put on ``twr/r1/map`` is taken by the planner: a goal whose
corner would clip an obstacle is planned with a smaller r and its trajectory document keeps
clearance (checked against the map by brute force); a goal through a wall is refused with
the code, the segment and the point; hundreds of bad map messages are each refused with the
field named, the planner stays up and keeps the last good map; a delete removes it."""

from __future__ import annotations

import json
import random
import threading
import time
from collections.abc import Iterator
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from tests.procs import WireRecorder, client_config, endpoint, free_port, get_json, wait_for
from tests.test_maps import brute, mark
from twr.planner import Trajectory, load_robot
from twr.planner.occupancy import OccupancyGrid
from twr.services.tools.launcher import Stack, StackOptions
from twr.services.wire import MSGPACK, encode
from twr.services.wire.maps import map_message

pytestmark = pytest.mark.system

ROBOT = load_robot()
N_BAD = 300
BLOCK = zenoh.CongestionControl.BLOCK


def test_map() -> OccupancyGrid:
    """4 x 4 m at 2 cm: a post inside the corner at (1, 0) of the route (0, 0) -> (1, 0) ->
    (1, 1), 0.15 m from both lines, and a wall across y = 0 at x = 2."""
    grid = OccupancyGrid(0.02, (-1.0, -2.0, 0.0), np.zeros((200, 200), dtype=np.int8))
    grid = mark(grid, 100, 0.83, 0.85, 0.15, 0.17)
    return mark(grid, 100, 2.0, 2.1, -1.5, 1.5)


test_map.__test__ = False  # a helper, not a test


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("maps")
    ep = endpoint(free_port())
    lines: list[str] = []
    opts = StackOptions(listen=[ep], multicast=False, robots=1, time_scale=4.0,
                        services=("planner", "simulator"), db=str(tmp / "metrics.db"),
                        ready_timeout=60.0)
    with (Stack(opts, sink=lambda name, line: lines.append(f"{name}| {line}")) as st,
          zenoh.open(client_config(ep)) as session):
        rec = WireRecorder()
        rec.subscribe(session)
        docs: list[bytes] = []
        lock = threading.Lock()

        def on_traj(sample: zenoh.Sample) -> None:
            with lock:
                docs.append(sample.payload.to_bytes())

        session.declare_subscriber("twr/r1/trajectory", on_traj)
        wait_for(lambda: rec.last_state("r1") is not None, 30.0, "state of r1")
        yield {"stack": st, "session": session, "rec": rec, "docs": docs, "lock": lock,
               "lines": lines}


def put_map(session: zenoh.Session, payload: bytes) -> None:
    session.put("twr/r1/map", payload, encoding=zenoh.Encoding(MSGPACK),
                congestion_control=BLOCK)


def wait_event(rec: WireRecorder, mark_: int, etype: str, timeout: float = 10.0) -> dict:
    def found() -> dict | None:
        return next((e for e in rec.since(mark_) if e.get("type") == etype), None)

    wait_for(lambda: found() is not None, timeout, etype)
    return found()  # type: ignore[return-value]


def test_a_map_shapes_the_plans(stack: dict[str, Any]) -> None:
    session, rec = stack["session"], stack["rec"]
    grid = test_map()
    m = rec.mark()
    put_map(session, encode(map_message(grid, ident="room"), MSGPACK))
    ev = wait_event(rec, m, "map_accepted")
    assert ev["id"] == "room" and ev["map"]["width"] == 200 and ev["map"]["occupied"] > 0
    x, y, _ = rec.last_state("r1")["pose"]
    assert abs(x) < 0.01 and abs(y) < 0.01  # the simulator's robot starts at the origin

    # A goal through the wall: refused with the code, the segment and the point.
    reply = get_json(session, "twr/r1/plan", {"points": [[2.5, 0.0]], "execute": False})
    err = reply["reply_err"]["error"]
    assert err["code"] == "collision" and err["field"] == "points" and err["segment"] == 0
    px, py = err["point"]
    assert 1.8 < px < 2.0 and abs(py) < 0.01 and f"({px:.3f}, {py:.3f})" in err["message"]

    reply = get_json(session, "twr/r1/plan", {"points": [[0.5, 0.5], [0.5, 5.0]],
                                              "execute": False})
    err = reply["reply_err"]["error"]
    assert err["code"] == "outside_map" and err["segment"] == 1 and err["waypoint"] == 1

    # A corner whose r = 0.4 curve would clip the post: accepted with a smaller r.
    with stack["lock"]:
        stack["docs"].clear()
    m = rec.mark()
    reply = get_json(session, "twr/r1/plan", {"points": [[1.0, 0.0], [1.0, 1.0]], "r": 0.4,
                                              "id": "corner"})
    assert "reply_err" not in reply, reply
    wait_for(lambda: bool(stack["docs"]), 20.0, "trajectory document")
    with stack["lock"]:
        doc = stack["docs"][-1]
    traj = Trajectory.from_msgpack(doc)
    corner = traj.info["corners"][0]
    assert corner["type"] == "curve" and corner["r"] < 0.4 and corner["clearance_backoffs"] > 0
    raw = msgpack.unpackb(doc, raw=False)["samples"]
    pts = np.column_stack((np.frombuffer(raw["x"], "<f8"), np.frombuffer(raw["y"], "<f8")))
    assert len(pts) > 100
    occ = grid.cell_centres(grid.occupied)
    assert brute(pts, occ).min() >= ROBOT.footprint
    # and the robot drives it to the end
    wait_event(rec, m, "goal_reached", timeout=30.0)


def bad_map_payloads(seed: int, n: int) -> list[bytes]:
    rng = random.Random(seed)
    good = map_message(test_map(), packed=False)
    good["data"] = good["data"][:12]
    good.update(width=4, height=3)
    wrong = ["x", "", True, None, [], {}, -1, 0, 2.5, 1e300, float("nan"), float("inf"),
             [1, 2], [0, 0, 0, 0], "0.05", b"\x00", 10**20]
    out: list[bytes] = []
    for i in range(n):
        kind = i % 6
        msg = dict(good)
        if kind == 0:  # a field of the wrong type or range
            msg[rng.choice(["resolution", "origin", "width", "height", "data", "frame_id"])] = \
                rng.choice(wrong)
        elif kind == 1:  # sizes that do not match
            msg["data"] = [0] * rng.choice([0, 1, 11, 13, 100])
        elif kind == 2:  # cells out of range
            msg["data"] = [0] * 11 + [rng.choice([-2, 101, 127, -128, 1000])]
        elif kind == 3:  # a missing or an unknown key
            if rng.random() < 0.5:
                del msg[rng.choice(["resolution", "origin", "width", "height", "data"])]
            else:
                msg[rng.choice(["colour", "", "Width"])] = 1
        elif kind == 4:  # too large a grid
            msg.update(width=rng.choice([5000, 4097, 10**6]), height=5000)
        else:  # not a map at all
            out.append(rng.choice([b"\xc1", b"{", b"[1, 2]", b"null", bytes(range(40)),
                                   encode(msg, MSGPACK)[: rng.randrange(1, 20)]]))
            continue
        try:  # msgpack has no 10**20, JSON no bytes
            out.append(encode(msg, MSGPACK) if rng.random() < 0.7 else json.dumps(msg).encode())
        except (TypeError, ValueError, OverflowError):
            try:
                out.append(json.dumps(msg).encode())
            except (TypeError, ValueError):
                out.append(encode(msg, MSGPACK))
    return out


def test_bad_maps_are_refused_and_the_last_good_map_is_kept(stack: dict[str, Any]) -> None:
    session, rec, st = stack["session"], stack["rec"], stack["stack"]
    wait_for(lambda: rec.last_state("r1")["status"] in ("idle", "holding"), 30.0, "at rest")
    m = rec.mark()
    payloads = bad_map_payloads(7, N_BAD)
    for p in payloads:
        put_map(session, p)

    def rejected() -> list[dict]:
        return [e for e in rec.since(m) if e.get("type") == "map_rejected"]

    wait_for(lambda: len(rejected()) >= N_BAD, 60.0, f"{N_BAD} map_rejected events")
    for ev in rejected():
        err = ev["error"]
        assert err["code"] in ("invalid_map", "unknown_key", "malformed_payload"), err
        assert err["field"] and err["field"] in err["message"], err
    assert not any(e.get("type") == "map_accepted" for e in rec.since(m))
    assert all(c.popen is not None and c.popen.poll() is None for c in st.children.values()), \
        stack["lines"][-20:]
    # the good map is still the one the plans keep clear of
    reply = get_json(session, "twr/r1/plan", {"points": [[2.5, 0.5]], "execute": False})
    assert reply["reply_err"]["error"]["code"] == "collision"
    # a delete removes it
    m = rec.mark()
    session.delete("twr/r1/map")
    assert wait_event(rec, m, "map_cleared")["had_map"] is True
    x, y, _ = rec.last_state("r1")["pose"]
    reply = get_json(session, "twr/r1/plan", {"points": [[x + 2.5, y + 0.5]],
                                              "execute": False})
    assert "reply_err" not in reply, reply
    time.sleep(0.1)


def test_twr_map_puts_a_map_file_and_clears_it(stack: dict[str, Any], tmp_path,
                                               capsys) -> None:
    from tests.test_maps import write_pgm, write_yaml
    from twr.services.tools import cli

    px = np.full((40, 40), 254, dtype=np.uint8)
    px[:, 30] = 0
    write_pgm(tmp_path / "m.pgm", px)
    x, y, _ = stack["rec"].last_state("r1")["pose"]  # a wall 0.5 m ahead of the robot
    yaml = write_yaml(tmp_path / "m.yaml", "m.pgm", origin=[x - 1.0, y - 1.0, 0.0])
    flags = ["--robot", "r1", "--connect", stack["stack"].endpoints[0],
             "--no-multicast-scouting", "--timeout", "10"]
    assert cli.main(["map", str(yaml), *flags]) == 0
    assert "map accepted for r1: 40 x 40 cells" in capsys.readouterr().out
    reply = get_json(stack["session"], "twr/r1/plan", {"points": [[x + 0.9, y]],
                                                       "execute": False})
    assert reply["reply_err"]["error"]["code"] == "collision"
    (tmp_path / "bad.yaml").write_text("image: m.pgm\nresolution: -1\norigin: [0, 0, 0]\n")
    assert cli.main(["map", str(tmp_path / "bad.yaml"), *flags]) == 2
    assert "resolution" in capsys.readouterr().err
    assert cli.main(["map", "--clear", *flags]) == 0
    assert "map of r1 cleared" in capsys.readouterr().out
