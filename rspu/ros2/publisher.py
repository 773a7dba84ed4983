"""The ROS 2 publisher of the live service: a thread beside the tracks, on the service's session.

``start`` declares, on the Zenoh session the tracks go out on, what an rmw_zenoh_cpp node with
one publisher would declare (see :mod:`rspu.ros2.rmw`): the node's and the publisher's liveliness
tokens, and a Zenoh publisher on the topic key. The daemon hands each batch to :meth:`submit`
*after* the tracks batch was put; that only appends to a bounded queue
(:class:`rspu.io.outbox.Outbox`). The thread maps and encodes it (``rspu.ros2.mapping``) and puts it with the rmw attachment (sequence number from 1,
source timestamp, GID). If the thread falls behind, the oldest waiting batch is dropped and
counted: a ROS subscriber with keep-last QoS would drop it too, and the event loop never waits.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Callable

from ..config import LocalisationConfig, Ros2Config
from ..io.outbox import Outbox
from ..messages import TrackBatch
from . import rmw
from .idl import TRACKED_OBJECTS
from .mapping import TrackedObjectsMapper

log = logging.getLogger("rspu.ros2")

NODE_ID, PUBLISHER_ID = 0, 1  # ids within our one-node "context" (rmw_zenoh counts from 0)


@dataclass(frozen=True)
class Ros2Names:
    """Everything the ROS 2 side is called, from ``[ros2]`` and the site id."""

    domain_id: int
    namespace: str  # "/" for the root namespace
    node: str
    topic: str  # fully qualified
    key: str  # the Zenoh key expression of the topic
    qos: rmw.Qos

    @classmethod
    def from_config(cls, rc: Ros2Config, site_id: str) -> "Ros2Names":
        site = rmw.ros_token(site_id)
        ns = rc.namespace.rstrip("/") or "/"
        ns = ns if ns.startswith("/") else "/" + ns
        topic = rmw.fully_qualified(rc.topic or f"/rspu/{site}/objects", ns)
        qos = rmw.Qos(reliability=rmw.RELIABILITY[rc.reliability],
                      durability=rmw.DURABILITY[rc.durability],
                      history=rmw.HISTORY["keep_last"], depth=rc.depth)
        return cls(domain_id=rc.domain_id, namespace=ns, node=rc.node_name or f"rspu_{site}",
                   topic=topic, key=rmw.topic_keyexpr(rc.domain_id, topic, TRACKED_OBJECTS),
                   qos=qos)

    def tokens(self, zid: str) -> tuple[str, str]:
        """(node token, publisher token) for the Zenoh session ``zid``."""
        return (rmw.node_token(self.domain_id, zid, NODE_ID, self.namespace, self.node),
                rmw.publisher_token(self.domain_id, zid, NODE_ID, PUBLISHER_ID, self.namespace,
                                    self.node, self.topic, TRACKED_OBJECTS, self.qos))

    def token_patterns(self) -> tuple[str, str]:
        """``tokens`` for any session and ids: this node's entries in the ROS graph (ACL rules)."""
        return (rmw.node_token_pattern(self.domain_id, self.namespace, self.node),
                rmw.publisher_token_pattern(self.domain_id, self.namespace, self.node, self.topic))


class Ros2Publisher:
    """Owns the ROS 2 thread, the tokens and the Zenoh publisher declared on the service's session."""

    def __init__(self, rc: Ros2Config, site_id: str, *,
                 localisation: LocalisationConfig | None = None,
                 on_sent: Callable[[int, float], None] | None = None,
                 on_dropped: Callable[[int], None] | None = None, backlog: int = 4) -> None:
        self.names = Ros2Names.from_config(rc, site_id)
        self._reliable = rc.reliability == "reliable"
        self.mapper = TrackedObjectsMapper(site_id, rc.frame_id, localisation)
        self._on_sent = on_sent
        self._box: Outbox[TrackBatch] = Outbox(
            "ros2", self._send, backlog=backlog, on_dropped=on_dropped, log=log,
            what=lambda b: f"ROS 2 message for batch seq {getattr(b, 'seq', '?')}")
        self._pub = None
        self._tokens: list = []
        self.gid = bytes(rmw.GID_SIZE)
        self.sequence_number = 0  # of the last message put

    @property
    def dropped(self) -> int:
        return self._box.dropped

    @property
    def errors(self) -> int:
        return self._box.errors

    def start(self, session) -> None:
        """Declare tokens and publisher on ``session`` (a zenoh.Session; None: encode only)."""
        if session is not None:
            import zenoh

            node_tok, pub_tok = self.names.tokens(str(session.zid()))
            self.gid = rmw.gid(pub_tok)
            self._pub = session.declare_publisher(
                self.names.key, congestion_control=zenoh.CongestionControl.DROP,
                reliability=(zenoh.Reliability.RELIABLE if self._reliable
                             else zenoh.Reliability.BEST_EFFORT))
            live = session.liveliness()
            self._tokens = [live.declare_token(node_tok), live.declare_token(pub_tok)]
            log.info("ROS 2: node %s%s publishing autoware_perception_msgs/msg/TrackedObjects "
                     "on %s (domain %d, key %s)", self.names.namespace.rstrip("/") + "/",
                     self.names.node, self.names.topic, self.names.domain_id, self.names.key)
        self._box.start()

    def submit(self, batch: TrackBatch) -> None:
        """Event loop side: a deque append, never blocks."""
        self._box.submit(batch)

    # -- ROS 2 thread --------------------------------------------------------------------------
    def _send(self, batch: TrackBatch) -> None:
        t0 = time.perf_counter()
        payload = self.mapper.encode(batch)
        enc_s = time.perf_counter() - t0
        self.sequence_number += 1
        if self._pub is not None:
            self._pub.put(payload, attachment=rmw.attachment(
                self.sequence_number, time.time_ns(), self.gid))
        if self._on_sent:
            self._on_sent(len(payload), enc_s)

    def close(self, timeout: float = 1.0) -> None:
        """Tokens first (``ros2 node list`` forgets us at once), then the queue, the publisher."""
        for t in self._tokens:
            _quietly(t.undeclare)
        self._tokens = []
        self._box.close(timeout)
        if self._pub is not None:
            _quietly(self._pub.undeclare)
            self._pub = None


def _quietly(fn: Callable[[], object]) -> None:
    try:
        fn()
    except Exception:  # noqa: BLE001 - Zenoh error while shutting down is moot
        pass
