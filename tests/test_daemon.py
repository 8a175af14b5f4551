"""The common process of the services (services/runtime/daemon.py), with real processes: a
service (the planner, the monitor, the simulator, the ROS 2 bridge) that waits for a router
that is not there still stops cleanly on a signal."""

from __future__ import annotations

import signal

import pytest

from tests.procs import NO_MULTICAST, endpoint, free_port, proc_group, wait_for

pytestmark = pytest.mark.system

OPENING = "opening the Zenoh session"  # the daemon's debug line before it waits


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_stops_every_service_waiting_for_its_router(tmp_path, sig: int) -> None:
    nowhere = endpoint(free_port())  # nothing listens there: the services wait for ever
    common = ["--connect", nowhere, *NO_MULTICAST, "--log-level", "DEBUG"]
    with proc_group() as group:
        procs = [
            group.python("planner", "twr.services.planner_service", *common),
            group.python("monitor", "twr.services.monitor", *common, "--db",
                         str(tmp_path / "m.db")),
            group.python("simulator", "twr.simulator", *common),
            group.python("ros2-bridge", "twr.services.ros2_bridge", *common),
        ]
        for proc in procs:
            wait_for(lambda p=proc: OPENING in p.log() or not p.alive(), 30.0,
                     f"{proc.name} waiting for its router")
        for proc in procs:
            assert proc.stop(sig, timeout=10.0) == 0, proc.log()
            assert "stopped before the Zenoh session was open" in proc.log(), proc.log()
            assert "Traceback" not in proc.log(), proc.log()
