"""Two "machines" on the loopback: a router each (router B connects to router A), a planner
shard each serving its side's robots by key expression (``--robots 'a$*'`` / ``'b$*'``) and a
simulator each; one monitor, on side A.  Goals and metrics cross the router link:

* a goal put through router B for robot a1, whose planner and simulator sit behind router
  A, is planned (by planner A only) and driven to its goal;
* a goal for b1 (side B) through the same session is planned by planner B;
* the monitor on side A, queried through router B, reports robots of both sides.

Real processes, 127.0.0.1 only, multicast scouting off; only the processes started here
are stopped, by PID.
"""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
import zenoh

from tests.procs import (
    NO_MULTICAST,
    WireRecorder,
    alive_tokens,
    client_config,
    endpoint,
    free_port,
    get_json,
    proc_group,
    wait_for,
)
from twr.services.wire import decode

pytestmark = pytest.mark.system

TIME_SCALE = "1"
TOLERANCE = 0.05  # [m] final position (the e2e test checks tracking accuracy itself)




def test_goals_and_metrics_cross_two_routers(tmp_path) -> None:
    ep_a, ep_b = endpoint(free_port()), endpoint(free_port())
    with proc_group() as group:
        group.python("routerA", "twr.services.router", "--listen", ep_a, *NO_MULTICAST)
        # Router B is the second machine's router: it listens for its own services and
        # connects to router A (a router retries until its peer router is up).
        group.python("routerB", "twr.services.router", "--listen", ep_b, "--connect", ep_a,
                     *NO_MULTICAST)
        side = {"A": ["--connect", ep_a, *NO_MULTICAST], "B": ["--connect", ep_b, *NO_MULTICAST]}
        group.python("plannerA", "twr.services.planner_service", *side["A"], "--robots", "a$*")
        group.python("plannerB", "twr.services.planner_service", *side["B"], "--robots", "b$*")
        group.python("simA", "twr.simulator", *side["A"], "--robot-id", "a1",
                     "--robot-id", "a2", "--time-scale", TIME_SCALE)
        group.python("simB", "twr.simulator", *side["B"], "--robot-id", "b1",
                     "--robot-id", "b2", "--time-scale", TIME_SCALE)
        group.python("monitorA", "twr.services.monitor", *side["A"], "--db",
                     str(tmp_path / "metrics.db"))

        conf = client_config(ep_b)  # the test client sits on machine B only
        conf.insert_json5("connect/timeout_ms", "10000")
        rec = WireRecorder()
        try:
            with zenoh.open(conf) as session:
                session.declare_subscriber("twr/*/events", rec.on_event)
                session.declare_subscriber("twr/*/state", rec.on_state)
                want = {f"twr/{r}/alive/{s}" for r in ("a1", "a2", "b1", "b2")
                        for s in ("simulator", "planner")} | {"twr/_monitor/alive/monitor"}

                def up() -> bool:
                    dead = [p.name for p in group.procs if not p.alive()]
                    assert not dead, f"{dead} exited:\n{group.logs()}"
                    return want <= alive_tokens(session)

                wait_for(up, 45.0, "both sides' planners, simulators and the monitor", 0.2)

                # A goal through router B for a1 (planner and simulator behind router A).
                session.put("twr/a1/waypoints", json.dumps(
                    {"points": [[0.3, 0.2]], "id": "cross-a1"}))
                session.put("twr/b1/waypoints", json.dumps(
                    {"points": [[-0.2, 0.3]], "id": "local-b1"}))
                wait_for(lambda: rec.find_events(type="plan_accepted", id="cross-a1")
                         and rec.find_events(type="plan_accepted", id="local-b1"), 10.0,
                         "plan_accepted for a1 and b1")
                acc_a = rec.find_events(type="plan_accepted", id="cross-a1")
                acc_b = rec.find_events(type="plan_accepted", id="local-b1")
                assert len(acc_a) == 1 and len(acc_b) == 1, "exactly one shard plans a robot"
                assert acc_a[0]["plan_id"].startswith("a1-")
                epoch_a = acc_a[0]["plan_id"].split("-")[1]
                epoch_b = acc_b[0]["plan_id"].split("-")[1]
                assert epoch_a != epoch_b, "a1 and b1 are planned by different planners"

                goals = {"a1": (0.3, 0.2), "b1": (-0.2, 0.3)}
                for robot, plan in (("a1", acc_a[0]), ("b1", acc_b[0])):
                    wait_for(lambda r=robot, p=plan: rec.find_events(type="goal_reached", robot=r,
                                                              plan_id=p["plan_id"]),
                             30.0, f"goal_reached of {robot}")

                    def holding(r: str = robot, p: dict[str, Any] = plan) -> bool:
                        st = (rec.last_state(r) or {})
                        return st.get("status") == "holding" and st.get("plan_id") == p["plan_id"]

                    wait_for(holding, 10.0, f"{robot} holding at the end of its plan")
                    st = (rec.last_state(robot) or {})
                    assert st["robot"] == robot
                    gx, gy = goals[robot]
                    assert math.hypot(st["pose"][0] - gx, st["pose"][1] - gy) < TOLERANCE, (
                        robot, st, rec.find_events(robot=robot))

                # The monitor on side A, asked through router B, knows both sides.
                def summaries() -> dict[str, dict[str, Any]]:
                    out = {}
                    for reply in session.get("twr/*/metrics", timeout=5.0):
                        if reply.ok is not None:
                            body, _ = decode(reply.ok.payload.to_bytes())
                            out[str(reply.ok.key_expr).split("/")[1]] = body
                    return out

                wait_for(lambda: {"a1", "a2", "b1", "b2"} <= set(summaries()), 10.0,
                         "monitor summaries of robots of both sides", 0.5)
                for robot, plan in (("a1", acc_a[0]), ("b1", acc_b[0])):
                    def reached(r: str = robot, p: dict[str, Any] = plan) -> bool:
                        plans = get_json(session, f"twr/{r}/metrics/plans")
                        return isinstance(plans, list) and any(
                            x["plan_id"] == p["plan_id"] and x["outcome"] == "reached"
                            for x in plans)

                    wait_for(reached, 10.0, f"monitor record of {robot}'s plan", 0.5)
        except BaseException:
            print(group.logs())
            raise
