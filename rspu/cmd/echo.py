"""``rspu echo SITE``: the vehicle side. Subscribe to a site's tracks and print them.

With ``--cpm`` it subscribes to ``rspu/SITE/cpm`` instead, decodes each ETSI CPM (UPER) and
prints its objects in WGS84 (the message's reference position + each object's East/North offset),
which is what a vehicle's V2X stack receives. With ``--ros2`` it subscribes to the site's ROS 2
topic key (``[ros2] enabled``) as an rmw_zenoh_cpp subscriber would, checks the rmw attachment,
decodes the CDR ``autoware_perception_msgs/msg/TrackedObjects`` and prints it, and reports the ROS
2 publishers of that topic as the ROS graph sees them (their liveliness tokens).

Also watches the site's liveliness token, so the operator sees at once when the roadside unit
goes away (``publisher gone``) or comes back. ``SITE`` may be ``*`` (every site: ``rspu/*/...``).
Until the first batch it says what it is waiting for, and repeats that every 5 s.

Exit codes: 0 on Ctrl-C / SIGTERM or after ``--count`` batches; 1 if no Zenoh session could be
opened; 3 if ``--timeout`` passed without the batches asked for.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..config import ZenohConfig

from ..io.argtypes import bounded, non_negative, non_negative_int, site_id

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


EXIT_TIMEOUT = 3
WAIT_NOTE_S = 5.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("site", metavar="SITE_ID", type=site_id,
                   help="site id (the [site] id of the publisher), or '*' for every site")
    p.add_argument("--connect", "-e", action="append", default=None,
                   help=f"Zenoh endpoint to connect to, repeatable (default: {DEFAULT_CONNECT}, or "
                        "the --zenoh-config file's)")
    p.add_argument("--mode", choices=("peer", "client"), default=None,
                   help="Zenoh session mode (default: peer; client with --zenoh-config)")
    p.add_argument("--count", "-n", type=non_negative_int, default=0,
                   help="exit after N batches (0 = run forever)")
    p.add_argument("--json", action="store_true",
                   help="print each batch as one JSON line (plus recv_ns, latency_ms)")
    p.add_argument("--multicast", action="store_true", help="enable multicast scouting")
    p.add_argument("--quiet", "-q", action="store_true", help="only the per-batch summary line")
    p.add_argument("--timeout", "-t", type=non_negative, default=0.0,
                   help="give up (exit 3) if --count batches (or, without --count, the first "
                        "one) have not arrived after this many seconds (0 = wait forever)")
    p.add_argument("--zenoh-config", default="",
                   help="Zenoh JSON5 file applied first (TLS certificates, e.g. "
                        "deploy/zenoh/vehicle.json5)")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--cpm", action="store_true",
                      help="the site's ETSI CPMs (rspu/SITE/cpm, needs [v2x] cpm = true) instead "
                           "of its tracks: decoded, objects in WGS84")
    what.add_argument("--ros2", action="store_true",
                      help="what a ROS 2 vehicle on rmw_zenoh receives (needs [ros2] enabled = "
                           "true): autoware_perception_msgs/msg/TrackedObjects on the topic below")
    p.add_argument("--topic", default="",
                   help="--ros2: the unit's [ros2] topic (default /rspu/SITE/objects)")
    p.add_argument("--domain", type=bounded(int, 0, 232), default=0, help="--ros2: ROS_DOMAIN_ID")


def _fmt_batch(b, lat_ms: float, quiet: bool) -> str:
    lines = [f"seq {b.seq:6d}  objects {len(b.objects):3d}  latency {lat_ms:7.1f} ms"]
    if not quiet:
        for o in b.objects:
            lines.append(f"  id {o.track_id:5d}  lat {o.lat:.7f}  lon {o.lon:.7f}  "
                         f"speed {o.speed_mps:5.1f} m/s  heading {o.heading_deg:5.1f} deg"
                         f"{'  stopped' if o.stopped else ''}")
    return "\n".join(lines)


@dataclass
class Stream:
    """What is subscribed to and how it is shown: rspu.tracks/1 batches, CPMs (decoded to WGS84)
    or ROS 2 TrackedObjects (CDR + rmw attachment)."""

    what: str  # "batch", "CPM" or "ROS 2 message", for messages
    topic: str
    decode: Callable[[bytes, bytes | None], Any]  # (payload, attachment) -> message
    as_dict: Callable[[Any], dict]
    fmt: Callable[[Any, float, bool], str]
    alive_key: str  # the liveliness key expression that says a publisher is there
    # liveliness key -> what to print about it; None: not a publisher of this stream
    alive_label: Callable[[str], str | None] = lambda key: key

    @classmethod
    def of(cls, site: str, cpm: bool = False, ros2: bool = False, topic: str = "",
           domain: int = 0) -> Stream:
        from ..service.publish import keys

        alive = keys(site)["alive"]
        if cpm:
            from ..v2x.decode import decode as decode_cpm
            from ..v2x.decode import format_cpm, to_dict
            from ..v2x.publisher import cpm_key

            return cls("CPM", cpm_key(site), lambda data, _: decode_cpm(data, wgs84=True),
                       to_dict, format_cpm, alive)
        if ros2:
            return cls._ros2(site, topic, domain)
        import msgspec

        from ..messages import from_msgpack

        return cls("batch", keys(site)["tracks"], lambda data, _: from_msgpack(data),
                   msgspec.to_builtins, _fmt_batch, alive)

    @classmethod
    def _ros2(cls, site: str, topic: str, domain: int) -> Stream:
        from ..ros2 import show
        from ..ros2.idl import TRACKED_OBJECTS
        from ..ros2.rmw import PUBLISHER, parse_token, ros_token, topic_keyexpr

        ros_topic = topic or f"/rspu/{site if site == '*' else ros_token(site)}/objects"

        def label(key: str) -> str | None:  # the ROS graph's view: publishers of our topic
            try:
                e = parse_token(key)
            except ValueError:
                return None
            if e.kind != PUBLISHER or not fnmatch.fnmatchcase(e.topic, ros_topic):
                return None
            return (f"ROS 2 node {e.namespace.rstrip('/')}/{e.node_name}, {e.topic} "
                    f"[{e.ros_type}], gid {e.gid.hex()}")

        return cls("ROS 2 message", topic_keyexpr(domain, ros_topic, TRACKED_OBJECTS),
                   show.decode, show.to_dict, show.format_received, f"@ros2_lv/{domain}/**",
                   label)


def session_config(args: argparse.Namespace) -> tuple[ZenohConfig, list[str]]:
    """The Zenoh client session asked for, and the endpoints it connects to (``args.mode`` is
    settled too)."""
    # with a Zenoh config file its own connect endpoints apply unless -e is given
    endpoints = args.connect or ([] if args.zenoh_config else [DEFAULT_CONNECT])
    if args.mode is None:  # the shipped vehicle.json5 is a client of the site router
        args.mode = "client" if args.zenoh_config else "peer"
    return ZenohConfig(mode=args.mode, listen=[], connect=endpoints,
                       multicast_scouting=bool(args.multicast),
                       config_file=args.zenoh_config), endpoints


class Echo:
    """The receive loop: Zenoh's threads only enqueue (samples, liveliness changes); the main
    thread prints, counts, and says what it is waiting for."""

    def __init__(self, args: argparse.Namespace, stream: Stream, keys: dict[str, str],
                 endpoints: list[str], out=None) -> None:
        self.args, self.stream, self.keys, self.endpoints = args, stream, keys, endpoints
        self.out = out or sys.stdout
        self.q: queue.Queue = queue.Queue(maxsize=1000)
        self.n = 0
        self.alive_seen: set[str] = set()

    def on_sample(self, s) -> None:  # Zenoh thread: only enqueue
        att = s.attachment
        try:
            self.q.put_nowait(("batch", time.time_ns(), s.payload.to_bytes(),
                               att.to_bytes() if att is not None else None))
        except queue.Full:
            pass

    def on_alive(self, s) -> None:
        import zenoh

        label = self.stream.alive_label(str(s.key_expr))
        if label is not None:
            self.q.put(("alive", s.kind == zenoh.SampleKind.PUT, label))

    def run(self, stop: threading.Event) -> int:
        """Until stopped, ``--count`` messages or ``--timeout``; the exit code."""
        t0 = time.monotonic()
        next_note = t0 + WAIT_NOTE_S
        want = self.args.count or 1
        while not stop.is_set():
            now = time.monotonic()
            if self.args.timeout and self.n < want and now - t0 >= self.args.timeout:
                self.say_timeout(want)
                return EXIT_TIMEOUT
            if self.n == 0 and now >= next_note:
                next_note = now + WAIT_NOTE_S
                self.say_waiting(now - t0)
            try:
                item = self.q.get(timeout=0.1)
            except queue.Empty:
                continue
            if item[0] == "alive":
                self.liveliness(item[1], item[2])
            elif self.show(item[1], item[2], item[3]):
                self.n += 1
                if self.args.count and self.n >= self.args.count:
                    break
        return 0

    def say_timeout(self, want: int) -> None:
        print(f"rspu echo: timeout: {self.n} of {want} batch(es) on {self.stream.topic} in "
              f"{self.args.timeout:g} s "
              f"({'publisher alive' if self.alive_seen else 'no publisher seen'})",
              file=sys.stderr, flush=True)

    def say_waiting(self, waited_s: float) -> None:
        who = (f"publisher alive ({', '.join(sorted(self.alive_seen))}) but no batch yet"
               if self.alive_seen else f"no publisher on {self.stream.alive_key} yet")
        print(f"rspu echo: waiting {waited_s:.0f} s for {self.stream.topic}: {who} "
              f"(endpoint {','.join(self.endpoints)}, mode {self.args.mode}; is `rspu run` up "
              "and reachable?)", file=sys.stderr, flush=True)

    def liveliness(self, alive: bool, key: str) -> None:
        (self.alive_seen.add if alive else self.alive_seen.discard)(key)
        print(f"publisher {'alive' if alive else 'gone'} ({key})", file=sys.stderr, flush=True)

    def show(self, recv_ns: int, data: bytes, attachment: bytes | None = None) -> bool:
        """Print one message; False if it could not be decoded (a foreign payload must not end
        the client)."""
        st = self.stream
        try:
            msg = st.decode(data, attachment)
        except Exception as e:  # noqa: BLE001
            print(f"undecodable {st.what}: {e}", file=sys.stderr)
            return False
        lat_ms = (recv_ns - msg.capture_ns) / 1e6
        if self.args.json:
            d = st.as_dict(msg)
            d.update(recv_ns=recv_ns, latency_ms=round(lat_ms, 3))
            if self.args.cpm:
                d.update(bytes=len(data))
            self.out.write(json.dumps(d) + "\n")
        else:
            self.out.write(st.fmt(msg, lat_ms, self.args.quiet) + "\n")
        self.out.flush()
        return True


def main(args: argparse.Namespace) -> int:
    import zenoh

    from ..service.preflight import zenoh_file_problem
    from ..service.publish import keys, zenoh_config

    why = zenoh_file_problem(args.zenoh_config) if args.zenoh_config else ""
    if why:  # said here, not as "cannot open a Zenoh client session to : ... lib.rs:1507"
        print(f"rspu echo: --zenoh-config {args.zenoh_config}: {why}", file=sys.stderr)
        return 2
    zc, endpoints = session_config(args)
    k = keys(args.site)
    stream = Stream.of(args.site, cpm=args.cpm, ros2=args.ros2, topic=args.topic,
                       domain=args.domain)
    echo = Echo(args, stream, k, endpoints)
    stop = threading.Event()
    prev = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM, signal.SIGINT)}
    rc = 0
    try:
        with zenoh.open(zenoh_config(zc, listen=False)) as session:
            sub = session.declare_subscriber(stream.topic, echo.on_sample)
            live = session.liveliness().declare_subscriber(stream.alive_key, echo.on_alive,
                                                           history=True)
            print(f"rspu echo: {stream.topic} via {args.mode} {','.join(endpoints)}",
                  file=sys.stderr, flush=True)
            rc = echo.run(stop)
            sub.undeclare()
            live.undeclare()
    except KeyboardInterrupt:
        pass
    except zenoh.ZError as e:
        print(f"rspu echo: cannot open a Zenoh {args.mode} session to {','.join(endpoints)}: {e}",
              file=sys.stderr)
        return 1
    except BrokenPipeError:  # `rspu echo ... | head`
        return 0
    finally:
        for sig, h in prev.items():
            signal.signal(sig, h)
    return rc
