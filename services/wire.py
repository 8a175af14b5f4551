"""The wire: Zenoh key expressions and message (de)serialisation shared by all services.

Keys (``prefix`` defaults to ``twr``, ``robot`` is the robot id)::

    {prefix}/{robot}/waypoints        put  -> planner      a goal (see docs/WIRE.md)
    {prefix}/{robot}/plan             get  -> planner      plan (dry run with "execute": false)
    {prefix}/{robot}/stop             put  -> planner      stop along the path in minimum time
    {prefix}/{robot}/wheels/ref       planner -> simulator wheel references with preview window
    {prefix}/{robot}/state            simulator ->         measured state, >= 100 Hz
    {prefix}/{robot}/trajectory       planner ->           the accepted plan (trajectory schema)
    {prefix}/{robot}/events           all ->               accepted/rejected/reached/watchdog...
    {prefix}/{robot}/metrics          monitor queryable    summary; .../metrics/plans[/<id>]
    {prefix}/{robot}/alive/{service}  liveliness tokens

Payloads are JSON or msgpack.  A receiver never trusts the declared encoding (zenoh-cli
sends JSON as ``zenoh/bytes``): :func:`decode` sniffs the bytes.  Messages are plain dicts;
their fields are documented in ``docs/WIRE.md``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import msgpack

DEFAULT_PREFIX = "twr"
MAX_PAYLOAD_BYTES = 1 << 20  # goals larger than 1 MiB are refused before parsing

JSON = "application/json"
MSGPACK = "application/msgpack"


@dataclass(frozen=True)
class Keys:
    """Key expressions of one robot (or of all robots with ``robot='*'``)."""

    robot: str
    prefix: str = DEFAULT_PREFIX

    def _k(self, suffix: str) -> str:
        return f"{self.prefix}/{self.robot}/{suffix}"

    @property
    def waypoints(self) -> str:
        return self._k("waypoints")

    @property
    def plan(self) -> str:
        return self._k("plan")

    @property
    def stop(self) -> str:
        return self._k("stop")

    @property
    def wheels_ref(self) -> str:
        return self._k("wheels/ref")

    @property
    def state(self) -> str:
        return self._k("state")

    @property
    def trajectory(self) -> str:
        return self._k("trajectory")

    @property
    def events(self) -> str:
        return self._k("events")

    @property
    def metrics(self) -> str:
        return self._k("metrics")

    def alive(self, service: str) -> str:
        return self._k(f"alive/{service}")


def robot_of(key: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Robot id from a concrete key ``prefix/robot/...``."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != prefix:
        raise ValueError(f"key {key!r} is not under prefix {prefix!r}")
    return parts[1]


class DecodeError(ValueError):
    """A payload is neither valid JSON nor valid msgpack (or is too large)."""

    code = "malformed_payload"

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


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


def error_body(code: str, message: str, field: str | None = None) -> dict[str, Any]:
    """The body of every reply_err and error event; the message always names the field."""
    if field and field not in message:
        message = f"{field}: {message}"
    return {"error": {"code": code, "message": message, "field": field}}
