"""Our ROS 2 node against ROBOTIS's zenoh-ros2-sdk (an rmw_zenoh client nobody here wrote),
through a real router on 127.0.0.1: each receives the other's samples, the SDK computes the
same type hashes from the ROS 2 wheels' message definitions, and its topic listing shows our
node's topics."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from tests.procs import (
    REPO,
    ProcGroup,
    client_config,
    endpoint,
    free_port,
    router_config,
    wait_for,
)
from twr.services.ros2 import attachment
from twr.services.ros2.messages import (
    PATH,
    POSE_STAMPED,
    TWIST,
    MessageError,
    check_path_size,
    pose_of,
)
from twr.services.ros2.node import RosNode

pytestmark = pytest.mark.system
PEER = str(REPO / "tests" / "ros2_peer.py")
SDK_ENV = {"ZENOH_CONFIG_OVERRIDE": 'mode="client";scouting/multicast/enabled=false'}


class Peer:
    """A tests/ros2_peer.py process and the JSON lines it printed."""

    def __init__(self, group: ProcGroup, port: int, *args: str) -> None:
        self.proc = group.start("ros2-peer", [sys.executable, PEER, "--port", str(port), *args],
                                env=SDK_ENV)

    def events(self, ev: str, **match: object) -> list[dict]:
        out = []
        for line in self.proc.log().splitlines():
            if line.startswith("{"):
                item = json.loads(line)
                if item.get("ev") == ev and all(item.get(k) == v for k, v in match.items()):
                    out.append(item)
        return out


def sdk_topic_list(port: int) -> str:
    cli = Path(sys.executable).parent / "zenoh-ros2"
    out = subprocess.run([str(cli), "--router", f"127.0.0.1:{port}", "--timeout", "1.0",
                          "--no-daemon", "topic", "list", "-t"], capture_output=True, text=True,
                         timeout=60, env=dict(os.environ, **SDK_ENV))
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_node_exchanges_samples_with_the_sdk(tmp_path: Path) -> None:
    port = free_port()
    ep = endpoint(port)
    group = ProcGroup(tmp_path)
    try:
        group.python("router", "twr.services.router", "--listen", ep, "--no-multicast-scouting")
        time.sleep(0.3)
        conf = client_config(ep)
        conf.insert_json5("connect/timeout_ms", "10000")
        goals: list[tuple[float, float, float]] = []
        errors: list[MessageError] = []
        with zenoh.open(conf) as session, RosNode(session, "twr_bridge", "/r1") as node:
            cmd = node.publisher("cmd_vel", TWIST)
            plan = node.publisher("plan", PATH)
            node.subscription("goal_pose", POSE_STAMPED,
                              lambda msg, info: goals.append(pose_of(msg.pose)),
                              lambda exc, key: errors.append(exc))
            # Before any SDK entity exists: what the SDK lists is our node's graph tokens.
            listing = sdk_topic_list(port)
            for topic, ros_type in (("/r1/cmd_vel", TWIST), ("/r1/plan", PATH),
                                    ("/r1/goal_pose", POSE_STAMPED)):
                assert f"{topic} [{ros_type}]" in listing, listing
            peer = Peer(group, port, "--sub", f"/r1/cmd_vel={TWIST}",
                                 "--sub", f"/r1/plan={PATH}", "--goal", "1.0,2.0,0.5",
                                 "--repeat", "10", "--seconds", "6")
            wait_for(lambda: peer.events("ready"), 30.0, "the SDK peer")
            # The SDK hashed the ROS 2 wheels' message definitions itself.
            hashes = peer.events("ready")[0]["hashes"]
            assert hashes["ROS2Publisher:/r1/goal_pose"] == node.codec.type_hash(POSE_STAMPED)
            assert hashes["ROS2Subscriber:/r1/cmd_vel"] == node.codec.type_hash(TWIST)

            def exchange() -> bool:
                cmd.publish(node.codec.twist(0.15, -0.5))
                plan.publish(node.codec.path([0.0, 1.0], [0.0, 1.0], [0.0, 0.7], time.time(),
                                             "odom"))
                return bool(peer.events("got", topic="/r1/cmd_vel")
                            and peer.events("got", topic="/r1/plan") and goals)

            wait_for(exchange, 10.0, "samples both ways", poll=0.1)
        got = peer.events("got", topic="/r1/cmd_vel")[0]
        assert (got["v"], got["omega"]) == (0.15, -0.5)
        assert peer.events("got", topic="/r1/plan")[0]["last"] == [[1.0, 1.0]]
        assert goals[0][:2] == (1.0, 2.0) and goals[0][2] == pytest.approx(0.5, abs=1e-12)
        assert not errors
    finally:
        group.stop_all()


def test_size_limit_and_precheck_come_before_decoding() -> None:
    """A subscription refuses a sample over its byte limit, or one its precheck refuses,
    without decoding it (a Path of 100 000 poses is never built)."""
    with zenoh.open(router_config(endpoint(free_port()))) as session, \
            RosNode(session, "twr_bridge", "/r1") as node:
        decoded: list[object] = []
        sub = node.subscription("goal_path", PATH, lambda m, i: decoded.append(m),
                                lambda e, k: None, max_bytes=4096,
                                precheck=lambda raw: check_path_size(raw, 5))
        key = f"0/r1/goal_path/nav_msgs::msg::dds_::Path_/{node.codec.type_hash(PATH)}"
        att = attachment.encode(1, 0, bytes(16))
        small = node.codec.serialize(node.codec.path([0.0, 1.0], [0.0, 0.0], [0.0, 0.0], 1.0,
                                                     "odom"), PATH)
        msg, _ = sub.check(key, small, att)
        assert len(msg.poses) == 2
        six = node.codec.serialize(node.codec.path(*[[0.0] * 6] * 3, 1.0, "odom"), PATH)
        with pytest.raises(MessageError) as err:
            sub.check(key, six, att)
        assert (err.value.code, err.value.field) == ("too_many_points", "poses")
        with pytest.raises(MessageError) as err:
            sub.check(key, small + bytes(5000), att)
        assert (err.value.code, err.value.field) == ("payload_too_large", "payload")


def test_nodes_of_one_session_have_distinct_ids() -> None:
    """The graph tells nodes apart by (zid, node id): two nodes of one session (a bridge
    serving two robots) must not share an id, nor their entities."""
    with zenoh.open(router_config(endpoint(free_port()))) as session, \
            RosNode(session, "twr_bridge", "/r1") as a, RosNode(session, "twr_bridge", "/r2") as b:
        pa, pb = a.publisher("cmd_vel", TWIST), b.publisher("cmd_vel", TWIST)
        ids = [a.node_id, b.node_id] + [int(k.split("/")[4]) for k in (pa.token_key,
                                                                        pb.token_key)]
        assert len(set(ids)) == 4
        assert a.token_key.split("/")[3] != b.token_key.split("/")[3]


def test_a_humble_node_has_no_type_hashes_in_its_keys() -> None:
    with zenoh.open(router_config(endpoint(free_port()))) as session, \
            RosNode(session, "twr_bridge", "/r1", distro="humble") as node:
        pub = node.publisher("cmd_vel", TWIST)
        assert pub.key == "0/r1/cmd_vel/geometry_msgs::msg::dds_::Twist_/TypeHashNotSupported"
        assert "/geometry_msgs::msg::dds_::Twist_/TypeHashNotSupported/" in pub.token_key
