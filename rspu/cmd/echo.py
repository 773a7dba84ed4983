"""``rspu echo SITE``: the vehicle side. Subscribe to a site's tracks and print them.

With ``--cpm`` it subscribes to ``rspu/SITE/cpm`` instead, decodes each ETSI CPM (UPER) and
prints its objects in WGS84 (the message's reference position + each object's East/North offset),
which is what a vehicle's V2X stack receives.

Also watches the site's liveliness token, so the operator sees at once when the roadside unit
goes away (``publisher gone``) or comes back. ``SITE`` may be ``*`` (every site: ``rspu/*/...``).
Until the first batch it says what it is waiting for, and repeats that every 5 s.

Exit codes: 0 on Ctrl-C / SIGTERM or after ``--count`` batches; 1 if no Zenoh session could be
opened; 3 if ``--timeout`` passed without the batches asked for.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import sys
import threading
import time

from .argtypes import non_negative, non_negative_int, site_id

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
    p.add_argument("--cpm", action="store_true",
                   help="the site's ETSI CPMs (rspu/SITE/cpm, needs [v2x] cpm = true) instead of "
                        "its tracks: decoded, objects in WGS84")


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
    q: queue.Queue = queue.Queue(maxsize=1000)
    stop = threading.Event()

    def on_sample(s: zenoh.Sample) -> None:  # Zenoh thread: only enqueue
        try:
            q.put_nowait(("batch", time.time_ns(), s.payload.to_bytes()))
        except queue.Full:
            pass

    def on_alive(s: zenoh.Sample) -> None:
        q.put(("alive", s.kind == zenoh.SampleKind.PUT, str(s.key_expr)))

    prev = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM, signal.SIGINT)}
    n = 0
    out = sys.stdout
    rc = 0
    alive_seen: set[str] = set()
    # what arrives and how it is shown: CPMs (decoded to WGS84) or rspu.tracks/1 batches
    if args.cpm:
        what, decode, as_dict, fmt = ("CPM", lambda data: decode_cpm(data, wgs84=True), to_dict,
                                      format_cpm)
    else:
        what, decode, as_dict, fmt = "batch", from_msgpack, msgspec.to_builtins, _fmt_batch
    try:
        with zenoh.open(zenoh_config(zc, listen=False)) as session:
            sub = session.declare_subscriber(topic, on_sample)
            live = session.liveliness().declare_subscriber(k["alive"], on_alive, history=True)
            print(f"rspu echo: {topic} via {args.mode} {','.join(endpoints)}", file=sys.stderr,
                  flush=True)
            t0 = time.monotonic()
            next_note = t0 + WAIT_NOTE_S
            want = args.count or 1
            while not stop.is_set():
                now = time.monotonic()
                if args.timeout and n < want and now - t0 >= args.timeout:
                    print(f"rspu echo: timeout: {n} of {want} batch(es) on {k['tracks']} in "
                          f"{args.timeout:g} s ({'publisher alive' if alive_seen else 'no publisher seen'})",
                          file=sys.stderr, flush=True)
                    rc = EXIT_TIMEOUT
                    break
                if n == 0 and now >= next_note:
                    next_note = now + WAIT_NOTE_S
                    who = (f"publisher alive ({', '.join(sorted(alive_seen))}) but no batch yet"
                           if alive_seen else f"no publisher on {k['alive']} yet")
                    print(f"rspu echo: waiting {now - t0:.0f} s for {k['tracks']}: {who} "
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
                _, recv_ns, data = item
                try:
                    msg = decode(data)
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
