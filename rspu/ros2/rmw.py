"""What rmw_zenoh_cpp puts on Zenoh besides the payload, so that a ROS 2 node sees us as one of its
own: the topic key expression, the attachment of every sample, the liveliness tokens of the node
and the publisher, and the publisher's GID.

Followed: rmw_zenoh_cpp for ROS 2 Jazzy, 0.2.x branch ``jazzy``, from 0.2.4 (2025-04-20, "Change
serialization format in attachment_helpers.cpp") on; checked against its ``docs/design.md``,
``src/detail/liveliness_utils.cpp`` (Entity, qos_to_keyexpr / keyexpr_to_qos, mangle_name),
``attachment_helpers.cpp``, ``rmw_publisher_data.cpp``, ``qos.cpp`` and ``cdr.cpp``. Jazzy
0.2.0-0.2.3 put the attachment as key/value pairs and cannot read ours.

- Topic key: ``<domain_id>/<fully qualified topic without its leading />/<DDS type name>/<RIHS01
  type hash>``, e.g. ``0/rspu/north/objects/autoware_perception_msgs::msg::dds_::TrackedObjects_/
  RIHS01_3559...``. Subscribers match only on the same domain, name, type and hash.
- Attachment on every sample (zenoh-ext serialisation): int64 sequence number (from 1, +1 per
  message), int64 source timestamp (UTC ns at publication), the GID as a sequence of 16 uint8
  (LEB128 length 0x10, then 16 bytes); 33 bytes, little endian.
- Liveliness tokens (the ROS graph: ``ros2 node list`` / ``topic list`` / ``topic info``):
  ``@ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/<enclave>/<namespace>/<node name>`` and
  ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/MP/<enclave>/<namespace>/<node name>/<topic>/
  <type>/<hash>/<qos>``; names "mangled" (every ``/`` -> ``%``), an empty enclave or root
  namespace is ``%``; ``<zid>`` the Zenoh session id as Zenoh prints it.
- QoS: ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
  <liveliness>,<lease s>,<ns>`` with the rmw enum values, every value equal to rmw_zenoh's
  default (reliable, volatile, keep last, depth 42, infinite durations, automatic) left empty:
  reliable/volatile/keep-last depth 10 is ``::,10:,:,:,,``.
- GID: XXH3-128 of the entity's liveliness key expression, low 64 bits then high 64 bits, each
  little endian (what ``Entity`` computes and ``ros2 topic info -v`` shows).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

from .idl import dds_type_name, type_hash

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT = "NN", "MP", "MS", "SS", "SC"
ENTITY_KINDS = (NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT)

# rmw/types.h enum values
RELIABILITY = {"system_default": 0, "reliable": 1, "best_effort": 2, "unknown": 3,
               "best_available": 4}
DURABILITY = {"system_default": 0, "transient_local": 1, "volatile": 2, "unknown": 3,
              "best_available": 4}
HISTORY = {"system_default": 0, "keep_last": 1, "keep_all": 2, "unknown": 3}
LIVELINESS = {"system_default": 0, "automatic": 1, "manual_by_topic": 3, "unknown": 4,
              "best_available": 5}
INFINITE = (9223372036, 854775807)  # RMW_DURATION_INFINITE (sec, nsec)


@dataclass(frozen=True)
class Qos:
    reliability: int = RELIABILITY["reliable"]
    durability: int = DURABILITY["volatile"]
    history: int = HISTORY["keep_last"]
    depth: int = 42
    deadline: tuple[int, int] = INFINITE
    lifespan: tuple[int, int] = INFINITE
    liveliness: int = LIVELINESS["automatic"]
    lease: tuple[int, int] = INFINITE


DEFAULT_QOS = Qos()  # rmw_zenoh_cpp's QoS::default_qos()


def qos_to_keyexpr(q: Qos) -> str:
    d = DEFAULT_QOS

    def v(x, dx) -> str:
        return "" if x == dx else str(x)

    return (f"{v(q.reliability, d.reliability)}:{v(q.durability, d.durability)}:"
            f"{v(q.history, d.history)},{v(q.depth, d.depth)}:"
            f"{v(q.deadline[0], d.deadline[0])},{v(q.deadline[1], d.deadline[1])}:"
            f"{v(q.lifespan[0], d.lifespan[0])},{v(q.lifespan[1], d.lifespan[1])}:"
            f"{v(q.liveliness, d.liveliness)},{v(q.lease[0], d.lease[0])},"
            f"{v(q.lease[1], d.lease[1])}")


def keyexpr_to_qos(s: str) -> Qos:
    """The inverse, with rmw_zenoh's checks (ValueError where it would reject the token)."""
    d = DEFAULT_QOS
    parts = s.split(":")
    if len(parts) < 6:
        raise ValueError(f"QoS {s!r}: {len(parts)} of 6 parts")
    hist, dl, ls, lv = (p.split(",") for p in parts[2:6])
    if len(hist) < 2 or len(dl) < 2 or len(ls) < 2 or len(lv) < 3:
        raise ValueError(f"QoS {s!r}: a component is missing")

    def enum(x: str, allowed: dict[str, int], default: int) -> int:
        if x == "":
            return default
        if x not in {str(n) for n in allowed.values()}:
            raise ValueError(f"QoS {s!r}: unknown policy value {x!r}")
        return int(x)

    def num(x: str, default: int) -> int:
        if x == "":
            return default
        if not x.isdigit():
            raise ValueError(f"QoS {s!r}: {x!r} is not a number")
        return int(x)

    return Qos(reliability=enum(parts[0], RELIABILITY, d.reliability),
               durability=enum(parts[1], DURABILITY, d.durability),
               history=enum(hist[0], HISTORY, d.history), depth=num(hist[1], d.depth),
               deadline=(num(dl[0], d.deadline[0]), num(dl[1], d.deadline[1])),
               lifespan=(num(ls[0], d.lifespan[0]), num(ls[1], d.lifespan[1])),
               liveliness=enum(lv[0], LIVELINESS, d.liveliness),
               lease=(num(lv[1], d.lease[0]), num(lv[2], d.lease[1])))


# ---------------------------------------------------------------- names
def ros_token(text: str) -> str:
    """A site id (letters, digits, ``_``, ``-``) as one valid ROS name token."""
    t = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9_]", "_", text)) or "_"
    return "_" + t if t[0].isdigit() else t


def fully_qualified(topic: str, namespace: str) -> str:
    """A relative topic resolves under the node's namespace (``~`` substitution not supported)."""
    if topic.startswith("/"):
        return topic
    ns = namespace.strip("/")
    return f"/{ns}/{topic}" if ns else f"/{topic}"


def mangle(name: str) -> str:
    return name.replace("/", "%")


def demangle(name: str) -> str:
    return name.replace("%", "/")


def topic_keyexpr(domain_id: int, fq_topic: str, type_name: str) -> str:
    return f"{domain_id}/{fq_topic.strip('/')}/{dds_type_name(type_name)}/{type_hash(type_name)}"


# ---------------------------------------------------------------- liveliness tokens, GID
def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str,
               enclave: str = "/") -> str:
    ns = namespace if namespace.startswith("/") else "/" + namespace
    return "/".join([ADMIN_SPACE, str(domain_id), zid, str(node_id), str(node_id), NODE,
                     mangle(enclave or "/"), mangle(ns), mangle(node)])


def publisher_token(domain_id: int, zid: str, node_id: int, entity_id: int, namespace: str,
                    node: str, fq_topic: str, type_name: str, qos: Qos, enclave: str = "/") -> str:
    ns = namespace if namespace.startswith("/") else "/" + namespace
    return "/".join([ADMIN_SPACE, str(domain_id), zid, str(node_id), str(entity_id), PUBLISHER,
                     mangle(enclave or "/"), mangle(ns), mangle(node), mangle(fq_topic),
                     mangle(dds_type_name(type_name)), mangle(type_hash(type_name)),
                     qos_to_keyexpr(qos)])


def node_token_pattern(domain_id: int, namespace: str, node: str, enclave: str = "/") -> str:
    """Every node token of ``namespace``/``node`` whatever the session and ids (an ACL rule)."""
    ns = namespace if namespace.startswith("/") else "/" + namespace
    return "/".join([ADMIN_SPACE, str(domain_id), "*", "*", "*", NODE, mangle(enclave or "/"),
                     mangle(ns), mangle(node)])


def publisher_token_pattern(domain_id: int, namespace: str, node: str, fq_topic: str,
                            enclave: str = "/") -> str:
    """Every publisher token of that node on ``fq_topic`` (any type, hash, QoS, ids)."""
    ns = namespace if namespace.startswith("/") else "/" + namespace
    return "/".join([ADMIN_SPACE, str(domain_id), "*", "*", "*", PUBLISHER, mangle(enclave or "/"),
                     mangle(ns), mangle(node), mangle(fq_topic), "**"])


def gid(liveliness_keyexpr: str) -> bytes:
    """rmw_zenoh's entity GID: XXH3-128 of the liveliness key expression, (low64, high64) LE."""
    import xxhash

    return xxhash.xxh3_128(liveliness_keyexpr.encode()).intdigest().to_bytes(16, "little")


_ATTACHMENT = struct.Struct("<qqB16s")
GID_SIZE = 16  # RMW_GID_STORAGE_SIZE (Jazzy)


def attachment(sequence_number: int, source_timestamp_ns: int, gid16: bytes) -> bytes:
    return _ATTACHMENT.pack(sequence_number, source_timestamp_ns, GID_SIZE, gid16)


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp ns, GID) of an rmw_zenoh attachment."""
    if len(data) != _ATTACHMENT.size or data[16] != GID_SIZE:
        raise ValueError(f"not an rmw_zenoh attachment ({len(data)} bytes)")
    seq, ts, _, g = _ATTACHMENT.unpack(data)
    return seq, ts, g


# ---------------------------------------------------------------- reading tokens back
@dataclass(frozen=True)
class Entity:
    """A liveliness token as rmw_zenoh's graph cache reads it (``Entity::make(keyexpr)``)."""

    domain_id: int
    zid: str
    node_id: str
    entity_id: str
    kind: str
    enclave: str
    namespace: str
    node_name: str
    topic: str = ""
    type_name: str = ""  # DDS type name, as in the key expression
    type_hash: str = ""
    qos: Qos | None = None
    keyexpr: str = ""

    @property
    def gid(self) -> bytes:
        return gid(self.keyexpr)

    @property
    def ros_type(self) -> str:
        """``pkg::msg::dds_::Type_`` -> ``pkg/msg/Type`` (what ``ros2 topic list -t`` shows)."""
        t = self.type_name
        return t.replace("::dds_::", "::").rstrip("_").replace("::", "/") if t else ""


def parse_token(keyexpr: str) -> Entity:
    """Parse a token with the checks of rmw_zenoh's ``Entity::make``; ValueError where it would
    log "Received invalid liveliness token" and ignore it."""
    parts = keyexpr.split("/")
    if len(parts) < 9:
        raise ValueError(f"{keyexpr}: {len(parts)} of at least 9 parts")
    if any(p == "" for p in parts):
        raise ValueError(f"{keyexpr}: empty part")
    if parts[0] != ADMIN_SPACE:
        raise ValueError(f"{keyexpr}: admin space is not {ADMIN_SPACE}")
    if parts[5] not in ENTITY_KINDS:
        raise ValueError(f"{keyexpr}: unknown entity kind {parts[5]}")
    if not parts[1].isdigit():
        raise ValueError(f"{keyexpr}: domain id {parts[1]!r}")
    base = dict(domain_id=int(parts[1]), zid=parts[2], node_id=parts[3], entity_id=parts[4],
                kind=parts[5], enclave=demangle(parts[6]), namespace=demangle(parts[7]),
                node_name=demangle(parts[8]), keyexpr=keyexpr)
    if parts[5] == NODE:
        return Entity(**base)
    if len(parts) < 13:
        raise ValueError(f"{keyexpr}: a {parts[5]} token needs 13 parts, has {len(parts)}")
    return Entity(**base, topic=demangle(parts[9]), type_name=demangle(parts[10]),
                  type_hash=demangle(parts[11]), qos=keyexpr_to_qos(parts[12]))
