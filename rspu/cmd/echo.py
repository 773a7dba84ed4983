"""``rspu echo SITE``: the vehicle side. Subscribe to a site's tracks and print them.

With ``--cpm`` it subscribes to ``rspu/SITE/cpm`` instead, decodes each ETSI CPM (UPER) and
prints its objects in WGS84 (the message's reference position + each object's East/North offset),
which is what a vehicle's V2X stack receives. With ``--ros2`` it subscribes to the site's ROS 2
topic key (``[ros2] enabled``) as an rmw_zenoh_cpp subscriber would, checks the rmw attachment,
decodes the CDR ``autoware_perception_msgs/msg/TrackedObjects`` and prints it, and reports the ROS
2 publishers of that topic as the ROS graph sees them (liveliness tokens).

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

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


EXIT_TIMEOUT = 3
WAIT_NOTE_S = 5.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.formatter_class = argparse.ArgumentDefaultsHelpFormatter
    p.add_argument("site", metavar="SITE_ID",
                   help="site id (the [site] id of the publisher), or '*' for every site")
    p.add_argument("--connect", "-e", action="append", default=None,
                   help=f"Zenoh endpoint to connect to (repeatable; default {DEFAULT_CONNECT})")
    p.add_argument("--mode", choices=("peer", "client"), default=None,
                   help="Zenoh session mode (default: peer; client with --zenoh-config)")
    p.add_argument("--count", "-n", type=int, default=0, help="exit after N batches (0 = run forever)")
    p.add_argument("--json", action="store_true",
                   help="print each batch as one JSON line (plus recv_ns, latency_ms)")
    p.add_argument("--multicast", action="store_true", help="enable multicast scouting")
    p.add_argument("--quiet", "-q", action="store_true", help="only the per-batch summary line")
    p.add_argument("--timeout", "-t", type=float, default=0.0,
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
    p.add_argument("--domain", type=int, default=0, help="--ros2: ROS_DOMAIN_ID")


def _fmt_batch(b, lat_ms: float, quiet: bool) -> str:
    lines = [f"seq {b.seq:6d}  objects {len(b.objects):3d}  latency {lat_ms:7.1f} ms"]
    if not quiet:
        for o in b.objects:
            lines.append(f"  id {o.track_id:5d}  lat {o.lat:.7f}  lon {o.lon:.7f}  "
                         f"speed {o.speed_mps:5.1f} m/s  heading {o.heading_deg:5.1f} deg"
                         f"{'  stopped' if o.stopped else ''}")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    import zenoh

    from ..config import ZenohConfig
    import msgspec

    from ..messages import from_msgpack
    from ..service.publish import keys, zenoh_config

    # with a Zenoh config file its own connect endpoints apply unless -e is given
    endpoints = args.connect or ([] if args.zenoh_config else [DEFAULT_CONNECT])
    if args.mode is None:  # the shipped vehicle.json5 is a client of the site router
        args.mode = "client" if args.zenoh_config else "peer"
    zc = ZenohConfig(mode=args.mode, listen=[], connect=endpoints,
                     multicast_scouting=bool(args.multicast), config_file=args.zenoh_config)
    k = keys(args.site)
    topic = k["tracks"]
    if args.cpm:
        from ..v2x.decode import decode as decode_cpm, format_cpm, to_dict
        from ..v2x.publisher import cpm_key

        topic = cpm_key(args.site)
    ros_topic = ""
    if args.ros2:
        from ..ros2 import show
        from ..ros2.idl import TRACKED_OBJECTS
        from ..ros2.rmw import parse_token, ros_token, topic_keyexpr

        site = args.site if args.site == "*" else ros_token(args.site)
        ros_topic = args.topic or f"/rspu/{site}/objects"
        topic = topic_keyexpr(args.domain, ros_topic, TRACKED_OBJECTS)
        alive_key = f"@ros2_lv/{args.domain}/**"
    else:
        alive_key = k["alive"]
    q: queue.Queue = queue.Queue(maxsize=1000)
    stop = threading.Event()

    def on_sample(s: zenoh.Sample) -> None:  # Zenoh thread: only enqueue
        try:
            q.put_nowait(("batch", time.time_ns(), s.payload.to_bytes(),
                          s.attachment.to_bytes() if s.attachment is not None else None))
        except queue.Full:
            pass

    def on_alive(s: zenoh.Sample) -> None:
        key = str(s.key_expr)
        if args.ros2:  # the graph's view: only publishers of our topic
            try:
                e = parse_token(key)
            except ValueError:
                return
            if e.kind != "MP" or not fnmatch.fnmatchcase(e.topic, ros_topic):
                return
            key = (f"ROS 2 node {e.namespace.rstrip('/')}/{e.node_name}, {e.topic} "
                   f"[{e.ros_type}], gid {e.gid.hex()}")
        q.put(("alive", s.kind == zenoh.SampleKind.PUT, key))

    prev = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM, signal.SIGINT)}
    n = 0
    out = sys.stdout
    rc = 0
    alive_seen: set[str] = set()
    # what arrives and how it is shown: CPMs (decoded to WGS84) or rspu.tracks/1 batches
    if args.cpm:
        what, decode, as_dict, fmt = ("CPM", lambda data, _: decode_cpm(data, wgs84=True), to_dict,
                                      format_cpm)
    elif args.ros2:
        what, decode, as_dict, fmt = ("ROS 2 message", show.decode, show.to_dict,
                                      show.format_received)
    else:
        what, decode, as_dict, fmt = ("batch", lambda data, _: from_msgpack(data),
                                      msgspec.to_builtins, _fmt_batch)
    try:
        with zenoh.open(zenoh_config(zc, listen=False)) as session:
            sub = session.declare_subscriber(topic, on_sample)
            live = session.liveliness().declare_subscriber(alive_key, on_alive, history=True)
            print(f"rspu echo: {topic} via {args.mode} {','.join(endpoints)}", file=sys.stderr,
                  flush=True)
            t0 = time.monotonic()
            next_note = t0 + WAIT_NOTE_S
            want = args.count or 1
            while not stop.is_set():
                now = time.monotonic()
                if args.timeout and n < want and now - t0 >= args.timeout:
                    print(f"rspu echo: timeout: {n} of {want} batch(es) on {topic} in "
                          f"{args.timeout:g} s ({'publisher alive' if alive_seen else 'no publisher seen'})",
                          file=sys.stderr, flush=True)
                    rc = EXIT_TIMEOUT
                    break
                if n == 0 and now >= next_note:
                    next_note = now + WAIT_NOTE_S
                    who = (f"publisher alive ({', '.join(sorted(alive_seen))}) but no batch yet"
                           if alive_seen else f"no publisher on {alive_key} yet")
                    print(f"rspu echo: waiting {now - t0:.0f} s for {topic}: {who} "
                          f"(endpoint {','.join(endpoints)}, mode {args.mode}; is `rspu run` up "
                          "and reachable?)", file=sys.stderr, flush=True)
                try:
                    item = q.get(timeout=0.1)
                except queue.Empty:
                    continue
                if item[0] == "alive":
                    state = "alive" if item[1] else "gone"
                    (alive_seen.add if item[1] else alive_seen.discard)(item[2])
                    print(f"publisher {state} ({item[2]})", file=sys.stderr, flush=True)
                    continue
                _, recv_ns, data, att = item
                try:
                    msg = decode(data, att)
                except Exception as e:  # noqa: BLE001 - a foreign payload must not end the client
                    print(f"undecodable {what}: {e}", file=sys.stderr)
                    continue
                lat_ms = (recv_ns - msg.capture_ns) / 1e6
                if args.json:
                    d = as_dict(msg)
                    d.update(recv_ns=recv_ns, latency_ms=round(lat_ms, 3))
                    if args.cpm:
                        d.update(bytes=len(data))
                    out.write(json.dumps(d) + "\n")
                else:
                    out.write(fmt(msg, lat_ms, args.quiet) + "\n")
                out.flush()
                n += 1
                if args.count and n >= args.count:
                    break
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
