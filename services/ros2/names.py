"""rmw_zenoh's names on Zenoh: data key expressions and graph tokens (docs/ROS2.md).

Data key of a topic (one per type)::

    <domain>/<topic without its leading '/'>/<pkg>::msg::dds_::<Type>_/<type hash>

e.g. ``0/r1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45...``; Humble has no type
hashes (the chunk reads ``TypeHashNotSupported``).

Graph discovery is by liveliness tokens, one per node (``NN``) and one per publisher (``MP``)
or subscription (``MS``)::

    @ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/<enclave>/<namespace>/<node name>
    @ros2_lv/<domain>/<zid>/<node id>/<entity id>/MP|MS/<enclave>/<namespace>/<node name>/
        <topic>/<dds type>/<type hash>/<qos>

where every '/' inside a name becomes '%' (``/r1/cmd_vel`` -> ``%r1%cmd_vel``), no chunk may
be empty, ``zid`` is ``str(session.zid())`` and ids are unique per session.  The QoS chunk is
``R:D:H,DEPTH:DEADLINE:LIFESPAN:LIVELINESS,LEASE`` with rmw's enum values; we write every
enum explicitly (older rmw_zenoh releases read an empty durability as transient-local).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

GRAPH_PREFIX = "@ros2_lv"
NO_HASH = "TypeHashNotSupported"  # the hash chunk of distributions before Iron
DISTROS = ("jazzy", "humble")
DEFAULT_DISTRO = "jazzy"
DEFAULT_DOMAIN = 0
MAX_DOMAIN = 232  # ROS_DOMAIN_ID range (0..232 with the default DDS port mapping)

# rmw enum values (rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
LIVELINESS_AUTOMATIC = 1
INFINITE = (9223372036, 854775807)  # RMW_DURATION_INFINITE as (s, ns)

ENTITY_KINDS = ("NN", "MP", "MS", "SS", "SC")
_NAME_CHUNK = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


@dataclass(frozen=True)
class QoS:
    """A topic's quality of service as rmw_zenoh advertises it (the defaults: reliable,
    volatile, keep last 10, as ``rclpy``'s ``qos_profile`` of depth 10)."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 10

    def chunk(self) -> str:
        """The QoS chunk of a graph token (durations infinite, liveliness automatic)."""
        dl = f"{INFINITE[0]},{INFINITE[1]}"
        return (f"{self.reliability}:{self.durability}:{self.history},{self.depth}:"
                f"{dl}:{dl}:{LIVELINESS_AUTOMATIC},{dl}")


def mangle(name: str) -> str:
    """A ROS name as one key chunk: every '/' becomes '%' (``/`` -> ``%``)."""
    return name.replace("/", "%")


def dds_type(ros_type: str) -> str:
    """``geometry_msgs/msg/Twist`` -> ``geometry_msgs::msg::dds_::Twist_``."""
    parts = ros_type.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"ROS type {ros_type!r} is not of the form <pkg>/msg/<Type>")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type_of(dds: str) -> str:
    """Inverse of :func:`dds_type`."""
    parts = dds.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise ValueError(f"{dds!r} is not a DDS type name <pkg>::msg::dds_::<Type>_")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def resolve(namespace: str, name: str) -> str:
    """The fully qualified topic name of ``name`` in ``namespace`` (``/r1`` + ``cmd_vel`` ->
    ``/r1/cmd_vel``; an absolute ``name`` stays as it is)."""
    if name.startswith("/"):
        return name
    ns = namespace.rstrip("/")
    return f"{ns}/{name}" if ns else f"/{name}"


def validate_name(name: str, what: str) -> str:
    """A ROS namespace or topic: starts with '/', chunks of letters, digits and '_'."""
    if not name.startswith("/"):
        raise ValueError(f"{what} {name!r} must start with '/'")
    if name == "/":
        return name
    for c in name[1:].split("/"):
        if not _NAME_CHUNK.fullmatch(c):
            raise ValueError(f"{what} {name!r}: {c!r} is not a valid ROS name chunk "
                             "(letters, digits and '_', not starting with a digit)")
    return name


def data_key(domain: int, topic: str, ros_type: str, type_hash: str) -> str:
    """The key expression of a topic's samples (``topic`` fully qualified)."""
    return f"{domain}/{topic.strip('/')}/{dds_type(ros_type)}/{type_hash}"


def topic_pattern(domain: int, topic: str) -> str:
    """Every type and hash of a topic (to receive and report samples of the wrong type)."""
    return f"{domain}/{topic.strip('/')}/*/*"


def split_data_key(key: str) -> tuple[int, str, str, str]:
    """``(domain, topic, ros type, hash)`` of a data key (the topic fully qualified)."""
    parts = str(key).split("/")
    if len(parts) < 4:
        raise ValueError(f"{key!r} is not an rmw_zenoh data key")
    return int(parts[0]), "/" + "/".join(parts[1:-2]), ros_type_of(parts[-2]), parts[-1]


def node_token(domain: int, zid: str, node_id: int, namespace: str, node: str,
               enclave: str = "/") -> str:
    return (f"{GRAPH_PREFIX}/{domain}/{zid}/{node_id}/{node_id}/NN/{mangle(enclave)}/"
            f"{mangle(namespace)}/{mangle(node)}")


def entity_token(kind: str, domain: int, zid: str, node_id: int, entity_id: int,
                 namespace: str, node: str, topic: str, ros_type: str, type_hash: str,
                 qos: QoS, enclave: str = "/") -> str:
    """The graph token of a publisher (``MP``) or a subscription (``MS``)."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"entity kind must be MP or MS, got {kind!r}")
    return (f"{GRAPH_PREFIX}/{domain}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/"
            f"{mangle(namespace)}/{mangle(node)}/{mangle(topic)}/{dds_type(ros_type)}/"
            f"{type_hash}/{qos.chunk()}")


@dataclass(frozen=True)
class GraphEntity:
    """A parsed graph token (what ``ros2 topic list`` and ``ros2 node list`` read)."""

    domain: int
    zid: str
    node_id: str
    entity_id: str
    kind: str
    namespace: str
    node: str
    topic: str | None = None
    ros_type: str | None = None
    type_hash: str | None = None
    qos: str | None = None


def parse_token(key: str) -> GraphEntity:
    """Parse a graph token, with rmw_zenoh's rules (no empty chunk, known kind)."""
    parts = str(key).split("/")
    if len(parts) < 9 or parts[0] != GRAPH_PREFIX or any(not p for p in parts):
        raise ValueError(f"{key!r} is not a graph token")
    kind = parts[5]
    if kind not in ENTITY_KINDS:
        raise ValueError(f"{key!r}: unknown entity kind {kind!r}")
    base = dict(domain=int(parts[1]), zid=parts[2], node_id=parts[3], entity_id=parts[4],
                kind=kind, namespace=parts[7].replace("%", "/"), node=parts[8].replace("%", "/"))
    if kind == "NN":
        return GraphEntity(**base)
    if len(parts) < 13:
        raise ValueError(f"{key!r}: an {kind} token has 13 chunks")
    return GraphEntity(**base, topic=parts[9].replace("%", "/"), ros_type=ros_type_of(parts[10]),
                       type_hash=parts[11], qos=parts[12])
