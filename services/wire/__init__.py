"""The wire protocol of the twr services: key expressions, payload codecs, goals, stops and
wheel references (docs/WIRE.md).

Pure: no Zenoh session and no daemon is imported here, so the simulator, the monitor, the CLI
and any bridge use the same parsing.  Messages are plain dicts (JSON or msgpack).
"""

from .codec import (
    JSON,
    MAX_PAYLOAD_BYTES,
    MSGPACK,
    PACKED_DTYPE,
    DecodeError,
    WireError,
    all_finite,
    decode,
    encode,
    error_body,
    pack_f8,
    unpack_f8,
)
from .keys import DEFAULT_PREFIX, WILDCARD_CHARS, Keys, is_one_robot, robot_of

__all__ = [
    "DEFAULT_PREFIX",
    "JSON",
    "MAX_PAYLOAD_BYTES",
    "MSGPACK",
    "PACKED_DTYPE",
    "WILDCARD_CHARS",
    "DecodeError",
    "Keys",
    "WireError",
    "all_finite",
    "decode",
    "encode",
    "error_body",
    "is_one_robot",
    "pack_f8",
    "robot_of",
    "unpack_f8",
]
