"""The simulator's twr events: ``error``, ``watchdog``, ``late_start``, ``ref_gap``,
``collision`` on ``{prefix}/{robot}/events`` (docs/WIRE.md), JSON, stamped with the sim and
the wall time."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import zenoh

from twr.services import wire
from twr.services.runtime.flags import EVENTS_CONGESTION

from .simulation import Collision

SOURCE = "simulator"  # the events' source, and the service of the liveliness token

EventSender = Callable[[int, dict[str, Any]], None]


def event_sender(session: zenoh.Session, keys: list[wire.Keys],
                 sim_time: Callable[[], float]) -> EventSender:
    """``send(i, body)`` puts the event ``body`` of robot ``keys[i]``."""
    json_enc = zenoh.Encoding(wire.JSON)

    def send(i: int, body: dict[str, Any]) -> None:
        msg = {"robot": keys[i].robot, "source": SOURCE, "t": sim_time(), "wall": time.time(),
               **body}
        session.put(keys[i].events, wire.encode(msg), encoding=json_enc,
                    congestion_control=EVENTS_CONGESTION)

    return send


def collision_event(c: Collision, plan_id: str | None) -> dict[str, Any]:
    """The body of the ``collision`` event of a contact episode's start (``plan_id``: the plan
    the robot was following, None when it is not known or there was none)."""
    return {"type": "collision", "t": c.t, "plan_id": plan_id, "pose": list(c.pose),
            "v": c.v, "point": list(c.point), "link": c.link, "count": c.count}
