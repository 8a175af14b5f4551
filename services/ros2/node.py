"""A ROS 2 node on a plain Zenoh session, as rmw_zenoh nodes see one.

The node holds its graph tokens (so ``ros2 node list`` / ``ros2 topic list`` on the robot show
it and its topics), publishes CDR samples with the attachment rmw_zenoh requires, and receives
samples of a topic whatever their type: a sample of another type or hash, without a valid
attachment or with malformed CDR is handed to ``on_error`` (with a code and the field), never
to the message callback.  The session should be a client of a router (ROS's ``rmw_zenohd``
routes between its peers and clients, not between two peers it cannot reach directly).

Only volatile topics: a transient-local subscriber that joins late gets no history from
these publishers.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import zenoh

from . import attachment
from .messages import MAX_MESSAGE_BYTES, Codec, MessageError, codec
from .names import (
    DEFAULT_DISTRO,
    DEFAULT_DOMAIN,
    QoS,
    data_key,
    entity_token,
    node_token,
    resolve,
    split_data_key,
    topic_pattern,
    validate_name,
)

LOG = logging.getLogger("twr.ros2")


@dataclass(frozen=True)
class SampleInfo:
    """Where a received sample came from."""

    key: str
    sequence: int
    timestamp_ns: int
    gid: bytes
    received: float  # time.time() at receipt


ErrorHandler = Callable[[MessageError, str], None]

# rmw_zenoh numbers the nodes and entities of a context (a session) from one counter, and the
# graph tells nodes apart by (zid, node id): the nodes of one session (a bridge serving
# several robots) share a counter, so that no two of them have the same id.
_COUNTERS: dict[str, Iterator[int]] = {}
_COUNTERS_LOCK = threading.Lock()


class _Ids:
    """A thread-safe counter (``next()`` from several nodes' threads)."""

    def __init__(self) -> None:
        self._count = itertools.count(0)
        self._lock = threading.Lock()

    def __iter__(self) -> _Ids:
        return self

    def __next__(self) -> int:
        with self._lock:
            return next(self._count)


def _session_ids(zid: str) -> Iterator[int]:
    with _COUNTERS_LOCK:
        ids = _COUNTERS.get(zid)
        if ids is None:
            ids = _COUNTERS[zid] = _Ids()
        return ids


class RosPublisher:
    """A topic's publisher: ``publish(msg)`` serialises ``msg`` (a typestore object)."""

    def __init__(self, node: RosNode, topic: str, ros_type: str, qos: QoS) -> None:
        self.topic, self.ros_type, self.qos = topic, ros_type, qos
        self.key = data_key(node.domain, topic, ros_type, node.codec.type_hash(ros_type))
        self.token_key = node.entity_token("MP", topic, ros_type, qos)
        self._codec = node.codec
        self._legacy = node.legacy_attachment
        self._gid = attachment.gid_of(self.token_key)
        self._seq = itertools.count(1)  # rmw_zenoh counts a publisher's samples from 1
        self._lock = threading.Lock()
        # Congestion control DROP, as rmw_zenoh's volatile publishers: a slow reader never
        # blocks the control loop that publishes.
        self._pub = node.session.declare_publisher(
            self.key, congestion_control=zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE if qos.reliability == 1
            else zenoh.Reliability.BEST_EFFORT)
        self._token = node.session.liveliness().declare_token(self.token_key)
        self.published = 0

    def publish(self, msg: Any) -> None:
        payload = self._codec.serialize(msg, self.ros_type)
        with self._lock:  # one sequence per publisher, in the order of the samples
            seq = next(self._seq)
            att = attachment.encode(seq, time.time_ns(), self._gid, legacy=self._legacy)
            self._pub.put(payload, attachment=att)
            self.published += 1

    def undeclare(self) -> None:
        for obj in (self._token, self._pub):
            try:
                obj.undeclare()
            except Exception:  # the session may be closing already
                LOG.debug("undeclare failed", exc_info=True)


class RosSubscription:
    """A topic's subscription: ``callback(msg, info)`` for every valid sample of its type;
    ``on_error(error, key)`` for anything else on the topic."""

    def __init__(self, node: RosNode, topic: str, ros_type: str, qos: QoS,
                 callback: Callable[[Any, SampleInfo], None], on_error: ErrorHandler,
                 max_bytes: int | None = None,
                 precheck: Callable[[bytes], None] | None = None) -> None:
        self.topic, self.ros_type, self.qos = topic, ros_type, qos
        self._codec = node.codec
        self._hash = node.codec.type_hash(ros_type)
        self._callback = callback
        self._on_error = on_error
        self.max_bytes = max_bytes
        self._precheck = precheck
        self.token_key = node.entity_token("MS", topic, ros_type, qos)
        self.received = 0
        self.rejected = 0
        self._sub = node.session.declare_subscriber(topic_pattern(node.domain, topic),
                                                    self._on_sample)
        self._token = node.session.liveliness().declare_token(self.token_key)

    def check(self, key: str, payload: bytes, att: bytes | None) -> tuple[Any, SampleInfo]:
        """Validate one sample (type, hash, attachment, size, CDR); raises MessageError.
        The size limit and the precheck come before the CDR is decoded."""
        try:
            _, _, ros_type, type_hash = split_data_key(key)
        except ValueError as exc:
            raise MessageError(f"not an rmw_zenoh data key: {key}", "key") from exc
        if ros_type != self.ros_type:
            raise MessageError(f"{self.topic} carries {ros_type}, this node takes "
                               f"{self.ros_type}", "type", "wrong_type")
        if type_hash != self._hash:
            raise MessageError(f"{self.topic}: type hash {type_hash} is not {self._hash} "
                               f"({self.ros_type}, {self._codec.distro})", "type_hash",
                               "wrong_type_hash")
        try:
            meta = attachment.parse(att)
        except attachment.AttachmentError as exc:
            raise MessageError(f"{self.topic}: {exc}", exc.field, exc.code) from exc
        if self.max_bytes is not None and len(payload) > self.max_bytes:
            raise MessageError(f"{self.topic}: sample of {len(payload)} bytes exceeds the "
                               f"limit of {self.max_bytes} bytes", "payload",
                               "payload_too_large")
        if self._precheck is not None:
            self._precheck(payload)
        msg = self._codec.deserialize(payload, self.ros_type,
                                      max(self.max_bytes or 0, MAX_MESSAGE_BYTES))
        return msg, SampleInfo(key, meta.sequence, meta.timestamp_ns, meta.gid, time.time())

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        key = str(sample.key_expr)
        try:
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            msg, info = self.check(key, sample.payload.to_bytes(), att)
        except MessageError as exc:
            self.rejected += 1
            self._report(exc, key)
            return
        except Exception as exc:  # never let a sample kill the callback thread
            self.rejected += 1
            self._report(MessageError(f"{self.topic}: {type(exc).__name__}: {exc}",
                                      "payload"), key)
            return
        self.received += 1
        try:
            self._callback(msg, info)
        except Exception:
            LOG.exception("callback of %s failed", self.topic)

    def _report(self, exc: MessageError, key: str) -> None:
        try:
            self._on_error(exc, key)
        except Exception:
            LOG.exception("error handler of %s failed", self.topic)

    def undeclare(self) -> None:
        for obj in (self._token, self._sub):
            try:
                obj.undeclare()
            except Exception:
                LOG.debug("undeclare failed", exc_info=True)


class RosNode:
    """A node ``name`` in ``namespace`` on ``session``; topics resolve against the namespace
    (``cmd_vel`` in ``/r1`` is ``/r1/cmd_vel``).  Use as a context manager or call
    :meth:`close` (undeclares every token, publisher and subscription)."""

    def __init__(self, session: zenoh.Session, name: str, namespace: str = "/", *,
                 domain: int = DEFAULT_DOMAIN, distro: str = DEFAULT_DISTRO,
                 legacy_attachment: bool = False, enclave: str = "/") -> None:
        self.session = session
        self.name = name
        self.namespace = validate_name(namespace, "namespace")
        self.domain = domain
        self.enclave = enclave
        self.codec: Codec = codec(distro)
        self.legacy_attachment = legacy_attachment
        self.zid = str(session.zid())
        self._ids = _session_ids(self.zid)
        self.node_id = next(self._ids)
        self.token_key = node_token(domain, self.zid, self.node_id, self.namespace, name,
                                    enclave)
        self._token = session.liveliness().declare_token(self.token_key)
        self._entities: list[RosPublisher | RosSubscription] = []

    def __enter__(self) -> RosNode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def topic(self, name: str) -> str:
        return validate_name(resolve(self.namespace, name), "topic")

    def entity_token(self, kind: str, topic: str, ros_type: str, qos: QoS) -> str:
        return entity_token(kind, self.domain, self.zid, self.node_id, next(self._ids),
                            self.namespace, self.name, topic, ros_type,
                            self.codec.type_hash(ros_type), qos, self.enclave)

    def publisher(self, topic: str, ros_type: str, qos: QoS | None = None) -> RosPublisher:
        pub = RosPublisher(self, self.topic(topic), ros_type, qos or QoS())
        self._entities.append(pub)
        return pub

    def subscription(self, topic: str, ros_type: str, callback: Callable[[Any, SampleInfo], None],
                     on_error: ErrorHandler, qos: QoS | None = None, *,
                     max_bytes: int | None = None,
                     precheck: Callable[[bytes], None] | None = None) -> RosSubscription:
        """A subscription of ``topic``; samples over ``max_bytes`` are refused, and
        ``precheck(payload)`` (which raises MessageError) runs, before the CDR is decoded."""
        sub = RosSubscription(self, self.topic(topic), ros_type, qos or QoS(), callback, on_error,
                              max_bytes, precheck)
        self._entities.append(sub)
        return sub

    def close(self) -> None:
        for ent in reversed(self._entities):
            ent.undeclare()
        self._entities.clear()
        try:
            self._token.undeclare()
        except Exception:
            LOG.debug("undeclare failed", exc_info=True)
