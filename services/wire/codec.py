"""Payload codecs of the wire: JSON or msgpack, packed float64 arrays, error bodies.

Payloads are JSON or msgpack.  A receiver never trusts the declared encoding (zenoh-cli
sends JSON as ``zenoh/bytes``): :func:`decode` sniffs the bytes.  Messages are plain dicts;
their fields are documented in ``docs/WIRE.md``.
"""

from __future__ import annotations

import array
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

import msgpack

from twr.planner.schema import PACKED_DTYPE

MAX_PAYLOAD_BYTES = 1 << 20  # goals larger than 1 MiB are refused before parsing

JSON = "application/json"
MSGPACK = "application/msgpack"


class WireError(ValueError):
    """A message is unusable; ``code`` (stable) and ``field`` go on the wire unchanged
    (:func:`error_body`), ``encoding`` is the request's, for the answer."""

    code = "malformed_payload"

    def __init__(self, message: str, *, field: str | None = None, code: str | None = None,
                 encoding: str = JSON) -> None:
        super().__init__(message)
        self.message = message
        self.field = field
        if code is not None:
            self.code = code
        self.encoding = encoding

    def body(self) -> dict[str, Any]:
        return error_body(self.code, self.message, self.field)


class DecodeError(WireError):
    """A payload is neither valid JSON nor valid msgpack (or is too large)."""

    code = "malformed_payload"


def decode(payload: bytes, max_bytes: int = MAX_PAYLOAD_BYTES) -> tuple[Any, str]:
    """Decode JSON or msgpack bytes; returns ``(value, encoding)``.

    The size check comes first so that a huge payload is never parsed.  JSON is tried when
    the first non-blank byte can start a JSON text; msgpack otherwise (or as fallback).
    """
    if len(payload) > max_bytes:
        raise DecodeError(
            f"payload of {len(payload)} bytes exceeds the limit of {max_bytes} bytes",
            field="payload",
        )
    if not payload:
        raise DecodeError("empty payload", field="payload")
    head = payload.lstrip()[:1]
    if head and head in b'{["-0123456789tfn':
        try:
            return json.loads(payload.decode("utf-8")), JSON
        except RecursionError as exc:
            raise DecodeError("payload is JSON nested too deeply", field="payload") from exc
        except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, int too long
            if head in b"{[":
                raise DecodeError(f"payload is not valid JSON: {exc}", field="payload") from exc
    try:
        return msgpack.unpackb(payload, raw=False, strict_map_key=False), MSGPACK
    except Exception as exc:  # msgpack raises several unrelated types
        raise DecodeError(
            f"payload is neither JSON nor msgpack: {type(exc).__name__}: {exc}", field="payload"
        ) from exc


def decode_message(payload: bytes | bytearray | memoryview, max_bytes: int, what: str = "",
                   limit_note: str = "", error: type[WireError] = DecodeError
                   ) -> tuple[Any, str]:
    """:func:`decode` of a message of at most ``max_bytes`` bytes: ``(value, encoding)``.  Every
    failure is an ``error`` (the message's own WireError type) with its code
    (``payload_too_large`` before anything is parsed, else ``malformed_payload``) and field.
    ``what`` names the message in the size error ("map payload of ..."), ``limit_note``
    says what the limit means."""
    data = bytes(payload)
    if len(data) > max_bytes:
        raise error(
            f"{what + ' ' if what else ''}payload of {len(data)} bytes exceeds the limit of "
            f"{max_bytes} bytes{limit_note}", field="payload", code="payload_too_large")
    try:
        return decode(data, max_bytes)
    except DecodeError as exc:
        raise error(exc.message, field=exc.field or "payload", code=exc.code) from exc
    except RecursionError as exc:
        raise error("payload is nested too deeply", field="payload",
                    code="malformed_payload") from exc


def check_keys(value: dict[Any, Any], allowed: Sequence[str], what: str,
               error: type[WireError] = WireError) -> None:
    """An ``error`` (the message's own WireError type; code ``unknown_key``) for the first key
    of the message ``value`` that is not in ``allowed``; its field is the key itself (an
    empty or non-string key is named by its repr)."""
    for key in value:
        if not isinstance(key, str) or key not in allowed:
            name = key if isinstance(key, str) and key else repr(key)
            raise error(f"unknown key {key!r} in {what} (allowed: {', '.join(allowed)})",
                        field=name, code="unknown_key")


def encode(value: Any, encoding: str = JSON) -> bytes:
    """Encode a message as JSON (compact, NaN refused) or msgpack."""
    if encoding == MSGPACK:
        return msgpack.packb(value, use_bin_type=True)
    try:  # fast path: no Python walk over a large document (a trajectory's samples)
        return json.dumps(value, separators=(",", ":"), allow_nan=False,
                          default=_to_plain).encode()
    except ValueError:  # a non-finite float somewhere: the slow path sends it as null
        pass
    return json.dumps(_json_safe(value), separators=(",", ":"), allow_nan=False).encode()


def _to_plain(value: Any) -> Any:
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def _json_safe(value: Any) -> Any:
    # Non-finite floats have no JSON form; they are sent as null rather than crash a reply.
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if hasattr(value, "tolist"):
        return _json_safe(value.tolist())
    return value


# ---------------------------------------------------------------------- packed arrays
# Bulk float arrays (wheels/ref samples, the trajectory document's samples) travel as msgpack
# ``bin`` values of little-endian IEEE-754 float64, pairs interleaved (right, left, right,
# ...): packing and unpacking them is a copy, where a msgpack or JSON list costs a Python
# float object per number (docs/WIRE.md "Packed arrays").


def pack_f8(values: Any) -> bytes:
    """Little-endian float64 bytes of ``values`` (a numpy array or a flat/nested sequence),
    row-major: an (N, 2) array of pairs becomes right0, left0, right1, left1, ..."""
    import numpy as np  # the services that pack have numpy; the simulator only unpacks

    return np.ascontiguousarray(values, dtype=PACKED_DTYPE).tobytes()


def unpack_f8(raw: bytes | bytearray | memoryview, field: str, width: int = 1) -> array.array:
    """The float64 values of a packed array, as an ``array('d')`` (no numpy needed).

    Raises :class:`DecodeError` naming ``field`` when the byte count is not a multiple of
    ``8 * width`` (``width`` values per sample, 2 for pairs) or when the array is empty;
    finiteness is the caller's check (:func:`all_finite`)."""
    n = len(raw)
    if n == 0:
        raise DecodeError(f"{field}: packed array is empty", field=field)
    if n % (8 * width):
        what = "pairs of float64" if width == 2 else "float64 values"
        raise DecodeError(f"{field}: packed array of {n} bytes is not a whole number of "
                          f"{what} ({8 * width} bytes each)", field=field)
    values = array.array("d")
    values.frombytes(raw)
    if sys.byteorder == "big":
        values.byteswap()
    return values


def all_finite(values: Any) -> bool:
    """Whether every float in ``values`` is finite (fast path: one sum)."""
    try:
        if math.isfinite(math.fsum(values)):
            return True
    except (OverflowError, ValueError):  # inf - inf, or finite values summing past 1e308
        pass
    return all(math.isfinite(v) for v in values)


def error_body(code: str, message: str, field: str | None = None,
               details: dict[str, Any] | None = None) -> dict[str, Any]:
    """The body of every reply_err and error event; the message always names the field.
    ``details`` (plain values: a collision's ``segment`` and ``point``) join the error's
    keys, never replacing code, message or field."""
    if field and field not in message:
        message = f"{field}: {message}"
    body: dict[str, Any] = {"code": code, "message": message, "field": field}
    for key, value in (details or {}).items():
        body.setdefault(key, value)
    return {"error": body}
