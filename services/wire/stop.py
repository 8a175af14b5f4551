"""The payload of ``{prefix}/<robot>/stop`` (docs/WIRE.md).

Well-formed: empty or blank, JSON/msgpack ``null``, or an object whose only key is ``id`` (a
string of at most :data:`MAX_ID_LENGTH` characters).  A stop is never refused on its form: the
planner stops the robot anyway and reports a bad payload with an ``error`` event.
"""

from __future__ import annotations

from .codec import JSON, MAX_PAYLOAD_BYTES, WireError, check_keys, decode_message
from .goals import MAX_ID_LENGTH

STOP_KEYS = ("id",)  # the only key a stop payload may carry


def check_stop_payload(raw: bytes) -> str:
    """The encoding of a well-formed stop payload; raises :class:`WireError` (with the
    payload's encoding) for a bad one."""
    if not raw.strip():
        return JSON
    value, encoding = decode_message(raw, MAX_PAYLOAD_BYTES, error=WireError)
    if value is None:
        return encoding
    if not isinstance(value, dict):
        raise WireError("stop payload must be empty or an object such as {} or "
                        f'{{"id": "..."}}, got {type(value).__name__}', field="payload",
                        code="invalid_stop", encoding=encoding)
    try:
        check_keys(value, STOP_KEYS, "stop")
    except WireError as exc:
        exc.encoding = encoding
        raise
    for item in value.values():
        if not isinstance(item, str) or len(item) > MAX_ID_LENGTH:
            raise WireError(f"id must be a string of at most {MAX_ID_LENGTH} characters",
                            field="id", code="invalid_field", encoding=encoding)
    return encoding
