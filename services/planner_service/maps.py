"""The maps of the robots a planner serves: the newest good one of each (docs/WIRE.md,
``twr/<robot>/map``).  A new map replaces the robot's map; a bad one is refused and the
last good one kept; a delete on the key removes it.  No Zenoh here: the service publishes
the events.
"""

from __future__ import annotations

import threading
from typing import Any

from twr.planner.clearance import distance_fields
from twr.planner.occupancy import OccupancyGrid
from twr.services.wire.maps import MapMessageError, decode_map

from .errors import RequestError

__all__ = ["MapStore"]


class MapStore:
    """Robot id -> its occupancy grid (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._maps: dict[str, OccupancyGrid] = {}

    def get(self, robot: str | None) -> OccupancyGrid | None:
        if robot is None:
            return None
        with self._lock:
            return self._maps.get(robot)

    def put(self, robot: str, payload: bytes) -> tuple[dict[str, Any], str]:
        """Decode, validate and install a map message; ``(event body, encoding)``.  Its
        distance fields are computed here, once, so that no plan waits for them.  Raises
        :class:`RequestError` (event ``map_rejected``) naming the field."""
        try:
            grid, ident, encoding = decode_map(payload)
        except MapMessageError as exc:
            raise RequestError(exc.code, exc.message, exc.field, "map_rejected",
                               exc.encoding) from exc
        distance_fields(grid)
        with self._lock:
            replaced = robot in self._maps
            self._maps[robot] = grid
        body = {"map": grid.describe(), "replaced": replaced}
        if ident is not None:
            body["id"] = ident
        return body, encoding

    def clear(self, robot: str) -> bool:
        """Remove the robot's map; whether it had one."""
        with self._lock:
            return self._maps.pop(robot, None) is not None


