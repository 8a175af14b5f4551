"""``twr record``: a real recorder process behind a real router writes a rosbag2 (MCAP) of the
ROS topics it sees and of the monitor's record of each plan that ends; read back with rosbags'
reader (software nobody here wrote)."""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import msgpack
import pytest
import zenoh
from rosbags.highlevel import AnyReader

from tests.procs import NO_MULTICAST, ProcGroup, client_config, endpoint, free_port, wait_for
from twr.services import wire
from twr.services.ros2.messages import ODOMETRY, PATH, TWIST, codec
from twr.services.ros2.node import RosNode

pytestmark = pytest.mark.system
PLAN = "r1-test-000001"


def test_a_run_is_recorded_as_an_mcap_bag(tmp_path: Path) -> None:
    ep = endpoint(free_port())
    group = ProcGroup(tmp_path)
    bag = tmp_path / "run"
    try:
        group.python("router", "twr.services.router", "--listen", ep, *NO_MULTICAST)
        time.sleep(0.3)
        group.python("monitor", "twr.services.monitor", "--db", str(tmp_path / "m.db"),
                     "--connect", ep, *NO_MULTICAST, "--flush-interval", "0.2")
        rec = group.start("record", [sys.executable, "-m", "twr.services.tools.cli", "record",
                                     "--robot", "r1", "--out", str(bag), "--connect", ep,
                                     *NO_MULTICAST])
        conf = client_config(ep)
        conf.insert_json5("connect/timeout_ms", "10000")
        c = codec()
        with zenoh.open(conf) as session, RosNode(session, "robot", "/r1") as node:
            wait_for(lambda: "recording r1" in rec.log(), 30.0, "the recorder")
            wait_for(lambda: any("alive/monitor" in str(r.ok.key_expr) for r in
                                 session.liveliness().get("twr/*/alive/monitor", timeout=1.0)
                                 if r.ok is not None), 30.0, "the monitor")
            time.sleep(0.5)  # the recorder's subscriptions reach the router
            cmd = node.publisher("cmd_vel", TWIST)
            odom = node.publisher("odom", ODOMETRY)
            plan = node.publisher("plan", PATH)
            t0 = 100.0
            session.put("twr/r1/events", wire.encode({
                "robot": "r1", "source": "planner", "type": "plan_accepted", "t": t0,
                "wall": time.time(), "plan_id": PLAN, "mode": "paper", "t0": t0,
                "duration": 1.0, "rbar_p": 0.5, "segments": 1, "goal": [0.2, 0.0, 0.0]}))
            plan.publish(c.path([0.0, 0.2], [0.0, 0.0], [0.0, 0.0], t0, "odom"))
            for k in range(21):
                t = t0 + 0.05 * k
                cmd.publish(c.twist(0.2 if k < 20 else 0.0, 0.0))
                odom.publish(c.odometry(0.01 * k, 0.0, 0.0, 0.2, 0.0, t, "odom",
                                        "base_footprint"))
                session.put("twr/r1/state", msgpack.packb({
                    "robot": "r1", "t": t, "seq": k, "pose": [0.01 * k, 0.0, 0.0],
                    "qd": [6.0, 6.0], "tau": [0.001, 0.001], "plan_id": PLAN,
                    "status": "tracking"}))
                time.sleep(0.01)
            session.put("twr/r1/events", wire.encode({
                "robot": "r1", "source": "planner", "type": "goal_reached", "t": t0 + 1.05,
                "wall": time.time(), "plan_id": PLAN}))
            time.sleep(1.0 + 2.0)  # the recorder asks the monitor 1.5 s after the end
        assert rec.stop(signal.SIGINT) == 0, rec.log()
    finally:
        group.stop_all()
    assert "storage_identifier: mcap" in (bag / "metadata.yaml").read_text()
    assert len(list(bag.glob("*.mcap"))) == 1
    with AnyReader([bag]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics["/r1/cmd_vel"] == TWIST and topics["/r1/odom"] == ODOMETRY
        assert topics["/r1/plan"] == PATH
        assert topics["/r1/twr/plan_metrics"] == "std_msgs/msg/String"
        got: dict[str, list] = {}
        for conn, stamp, raw in reader.messages():
            got.setdefault(conn.topic, []).append((stamp, reader.deserialize(raw,
                                                                             conn.msgtype)))
    assert len(got["/r1/cmd_vel"]) == 21 and len(got["/r1/odom"]) == 21
    assert [m.linear.x for _, m in got["/r1/cmd_vel"]][-2:] == [0.2, 0.0]
    assert got["/r1/odom"][-1][1].pose.pose.position.x == pytest.approx(0.2)
    stamps = [s for s, _ in got["/r1/odom"]]
    assert stamps == sorted(stamps) and stamps[-1] - stamps[0] > 0.1e9  # receipt times
    events = [json.loads(m.data)["type"] for _, m in got["/r1/twr/events"]]
    assert events == ["plan_accepted", "goal_reached"]
    (_, metrics), = got["/r1/twr/plan_metrics"]
    record = json.loads(metrics.data)
    assert record["plan_id"] == PLAN and record["outcome"] == "reached"
    assert record["samples"] == 21 and record["rbar_p_planned"] == 0.5
