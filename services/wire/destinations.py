"""Destinations of ``{prefix}/<robot>/goal`` (docs/WIRE.md), the navigator's input.

Pure parsing and validation, no Zenoh.  A destination is JSON or msgpack (sniffed)::

    {"x": 4.0, "y": 2.5, "theta": 1.57, "id": "optional client id", "tolerance": 0.1}

``x`` and ``y`` (required) are the position to reach in the world frame of ``state``;
``theta`` (optional, rad) the heading to arrive with; ``tolerance`` (optional, m, in
[0.01, 5]) how close counts as reached.  Unlike ``waypoints`` there is no route here: the
navigator finds one on the map it builds.  A Zenoh delete on the key (or the payload
``null``) cancels the navigation.  Every problem raises a :class:`DestinationError` whose
``field`` names the field (code ``invalid_goal``; ``unknown_key``, ``malformed_payload`` and
``payload_too_large`` as for the planner's goals).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from twr.planner.errors import describe
from twr.planner.waypoints import MAX_COORDINATE

from .codec import JSON, MAX_PAYLOAD_BYTES, WireError, check_keys, decode_message
from .goals import MAX_ID_LENGTH

DESTINATION_KEYS = ("x", "y", "theta", "id", "tolerance")
MIN_TOLERANCE = 0.01  # [m]
MAX_TOLERANCE = 5.0  # [m]

__all__ = ["DESTINATION_KEYS", "Destination", "DestinationError", "decode_destination",
           "destination_from_value", "destination_message"]


class DestinationError(WireError):
    """A destination is unusable (code ``invalid_goal`` unless said otherwise)."""

    code = "invalid_goal"


@dataclass(frozen=True)
class Destination:
    """A validated destination; ``theta`` None: arrive with any heading; ``tolerance`` None:
    the navigator's default."""

    x: float
    y: float
    theta: float | None = None
    id: str | None = None
    tolerance: float | None = None


def _number(value: Any, field: str, limit: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DestinationError(f"{field} must be a number, got {describe(value)}", field=field)
    try:
        out = float(value)
    except OverflowError:
        out = math.inf
    if not math.isfinite(out):
        raise DestinationError(f"{field} must be finite, got {describe(value)}", field=field)
    if abs(out) > limit:
        raise DestinationError(f"{field} = {out:g} is beyond the limit of {limit:g}",
                               field=field)
    return out


def destination_from_value(value: Any) -> Destination | None:
    """Validate a decoded destination; None for ``null`` (cancel)."""
    if value is None:
        return None
    if not isinstance(value, dict):
        raise DestinationError(f'a goal must be an object {{"x": .., "y": ..}}, got '
                               f"{describe(value)}", field="payload")
    check_keys(value, DESTINATION_KEYS, "goal", DestinationError)
    for key in ("x", "y"):
        if key not in value:
            raise DestinationError(f"goal has no '{key}'", field=key)
    x = _number(value["x"], "x", MAX_COORDINATE)
    y = _number(value["y"], "y", MAX_COORDINATE)
    theta = value.get("theta")
    if theta is not None:
        theta = _number(theta, "theta", 4.0 * math.pi)
    tol = value.get("tolerance")
    if tol is not None:
        tol = _number(tol, "tolerance", MAX_TOLERANCE)
        if tol < MIN_TOLERANCE:
            raise DestinationError(f"tolerance must be in [{MIN_TOLERANCE:g}, "
                                   f"{MAX_TOLERANCE:g}] m, got {tol:g}", field="tolerance")
    ident = value.get("id")
    if ident is not None and (not isinstance(ident, str) or len(ident) > MAX_ID_LENGTH):
        raise DestinationError(f"id must be a string of at most {MAX_ID_LENGTH} characters, "
                               f"got {describe(ident)}", field="id")
    return Destination(x, y, theta, ident, tol)


def decode_destination(payload: bytes | bytearray | memoryview
                       ) -> tuple[Destination | None, str]:
    """Size check, decode and validate: ``(destination or None to cancel, encoding)``."""
    if not bytes(payload).strip():
        return None, JSON
    value, encoding = decode_message(payload, MAX_PAYLOAD_BYTES, error=DestinationError)
    try:
        return destination_from_value(value), encoding
    except DestinationError as exc:
        exc.encoding = encoding
        raise


def destination_message(dest: Destination) -> dict[str, Any]:
    """The message of ``dest`` (None fields left out)."""
    msg: dict[str, Any] = {"x": dest.x, "y": dest.y}
    for key in ("theta", "id", "tolerance"):
        value = getattr(dest, key)
        if value is not None:
            msg[key] = value
    return msg
