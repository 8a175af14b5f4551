"""Map messages of ``{prefix}/<robot>/map`` (docs/WIRE.md): nav_msgs/OccupancyGrid's fields.

Pure parsing and validation, no Zenoh.  A message is JSON or msgpack (sniffed)::

    {"resolution": 0.05, "origin": [x, y, yaw], "width": W, "height": H,
     "data": <msgpack bin: W*H int8> | [W*H ints], "frame_id": "map", "id": "client id"}

``data`` is row-major from cell (0, 0), whose lower-left corner is at ``origin`` (row 0 is
the bottom of the map, as nav_msgs has it), each cell -1 (unknown) or an occupancy in
[0, 100]: a ROS 2 bridge forwards an OccupancyGrid as it is.  ``frame_id`` and ``id`` are
optional.  The payload is at most :data:`MAX_MAP_PAYLOAD_BYTES` (a grid at the core's cap of
:data:`~twr.planner.occupancy.MAX_CELLS` cells, packed); every problem raises a
:class:`MapMessageError` whose ``field`` names the field (``resolution``, ``origin``,
``width``, ``height``, ``data``, ...) and whose code is ``invalid_map`` (``malformed_payload``
and ``payload_too_large`` for the payload itself, ``unknown_key``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twr.planner.errors import MapError, describe
from twr.planner.occupancy import MAX_CELLS, OccupancyGrid

from .codec import WireError, check_keys, decode_message

MAX_MAP_PAYLOAD_BYTES = MAX_CELLS + (1 << 16)
MAP_KEYS = ("resolution", "origin", "width", "height", "data", "frame_id", "id")
MAX_ID_LENGTH = 200

__all__ = ["MAP_KEYS", "MAX_MAP_PAYLOAD_BYTES", "MapMessageError", "decode_map",
           "map_message"]


class MapMessageError(WireError):
    """A map message is unusable (code ``invalid_map`` unless said otherwise)."""

    code = "invalid_map"


def decode_map(payload: bytes | bytearray | memoryview) -> tuple[OccupancyGrid, str | None, str]:
    """Size check, decode and validate: ``(grid, id, encoding)``."""
    value, encoding = decode_message(payload, MAX_MAP_PAYLOAD_BYTES, "map",
                                     f" ({MAX_CELLS} cells, packed)", MapMessageError)
    try:
        grid, ident = map_from_value(value)
    except MapMessageError as exc:
        exc.encoding = encoding
        raise
    return grid, ident, encoding


def map_from_value(value: Any) -> tuple[OccupancyGrid, str | None]:
    """Validate an already decoded map message: ``(grid, id)``."""
    if not isinstance(value, dict):
        raise MapMessageError(f"a map must be an object with {', '.join(MAP_KEYS[:5])}, got "
                              f"{describe(value)}", field="payload")
    check_keys(value, MAP_KEYS, "map", MapMessageError)
    for key in MAP_KEYS[:5]:
        if key not in value:
            raise MapMessageError(f"map has no '{key}'", field=key)
    ident = value.get("id")
    if ident is not None and (not isinstance(ident, str) or len(ident) > MAX_ID_LENGTH):
        raise MapMessageError(f"id must be a string of at most {MAX_ID_LENGTH} characters, "
                              f"got {describe(ident)}", field="id")
    frame = value.get("frame_id", "map")
    if not isinstance(frame, str) or len(frame) > MAX_ID_LENGTH:
        raise MapMessageError(f"frame_id must be a string of at most {MAX_ID_LENGTH} "
                              f"characters, got {describe(frame)}", field="frame_id")
    try:
        cells = _cells(value["data"])
        grid = OccupancyGrid.from_cells(value["resolution"], value["origin"], value["width"],
                                        value["height"], cells, frame)
    except MapError as exc:
        raise MapMessageError(str(exc), field=exc.field) from exc
    return grid, ident


def _cells(raw: Any) -> np.ndarray:
    """The cells of ``data``: packed int8 bytes, or a list of integers."""
    if isinstance(raw, bytes | bytearray | memoryview):
        return np.frombuffer(bytes(raw), dtype=np.int8)
    if not isinstance(raw, list):
        raise MapError(f"data must be packed int8 bytes or a list of integers, got "
                       f"{describe(raw)}", field="data")
    if len(raw) > MAX_CELLS:
        raise MapError(f"data has {len(raw)} cells, more than the cap of {MAX_CELLS}",
                       field="data")
    try:
        arr = np.array(raw)
    except (ValueError, OverflowError) as exc:
        raise MapError(f"data must be a flat list of integers: {exc}", field="data") from exc
    if arr.size == 0 or arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
        bad = next((i for i, v in enumerate(raw)
                    if isinstance(v, bool) or not isinstance(v, int)), None)
        where = f"data[{bad}] is {describe(raw[bad])}" if bad is not None else \
            f"data has {arr.size} cells"
        raise MapError(f"data must be a flat, non-empty list of integers -1 or 0..100 ({where})",
                       field="data")
    if arr.min() < -1 or arr.max() > 100:
        i = int(np.argmax((arr < -1) | (arr > 100)))
        raise MapError(f"data[{i}] is {int(arr[i])}; a cell is -1 (unknown) or an occupancy "
                       "in [0, 100]", field="data")
    return arr.astype(np.int8)


def map_message(grid: OccupancyGrid, *, ident: str | None = None, packed: bool = True
                ) -> dict[str, Any]:
    """The message of ``grid``: ``data`` packed int8 bytes (msgpack) or a list (JSON)."""
    flat = grid.data.ravel()
    msg: dict[str, Any] = {
        "resolution": grid.resolution, "origin": list(grid.origin), "width": grid.width,
        "height": grid.height, "data": flat.tobytes() if packed else flat.tolist(),
        "frame_id": grid.frame_id,
    }
    if ident is not None:
        msg["id"] = ident
    return msg

