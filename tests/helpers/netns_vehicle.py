"""A vehicle for the multi-host test: subscribes to ``rspu/**`` through a router and writes one
line per received batch: ``recv_ns site seq capture_ns`` (flushed). Runs until SIGTERM.

    python tests/helpers/netns_vehicle.py ENDPOINT OUTFILE
"""

import json
import signal
import sys
import threading
import time

import zenoh

from rspu.messages import from_msgpack


def main() -> int:
    ep, out = sys.argv[1], sys.argv[2]
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([ep]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", "false")
    # a vehicle that loses its link retries often, so it is back soon after the link
    c.insert_json5("connect/timeout_ms", "-1")
    c.insert_json5("connect/exit_on_failure", "false")
    c.insert_json5("connect/retry", json.dumps({"period_init_ms": 100, "period_max_ms": 500,
                                                "period_increase_factor": 1.5}))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    f = open(out, "a", buffering=1)
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        t = time.time_ns()
        key = str(s.key_expr)
        if not key.endswith("/tracks"):
            return
        try:
            b = from_msgpack(s.payload.to_bytes())
        except Exception:  # noqa: BLE001
            return
        with lock:
            f.write(f"{t} {b.site} {b.seq} {b.capture_ns}\n")

    with zenoh.open(c) as s:
        s.declare_subscriber("rspu/**", on_sample)
        print("vehicle subscribed to rspu/**", flush=True)
        while not stop.wait(0.2):
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
