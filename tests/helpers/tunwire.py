"""A userspace point-to-point IP link with netem-like impairment, for kernels without sch_netem.

    python tests/helpers/tunwire.py NS1 DEV1 NS2 DEV2 CONTROL_JSON

Creates TUN device DEV1 in network namespace NS1 and DEV2 in NS2 (they vanish when this process
exits) and copies every IP packet between them. CONTROL_JSON (re-read every 50 ms) holds
``{"delay_ms": 50, "loss": 0.05}``: each packet, in each direction, is dropped with probability
``loss`` or else delivered ``delay_ms`` later (order kept, like netem without jitter).
``loss`` = 1 is a partition. Prints "ready" once both devices exist.
"""

import ctypes
import fcntl
import heapq
import json
import os
import random
import select
import signal
import struct
import sys
import time

CLONE_NEWNET = 0x40000000
TUNSETIFF = 0x400454CA
IFF_TUN, IFF_NO_PI = 0x0001, 0x1000
libc = ctypes.CDLL(None, use_errno=True)


def setns(name: str) -> None:
    fd = os.open(f"/var/run/netns/{name}", os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            e = ctypes.get_errno()
            raise OSError(e, f"setns {name}: {os.strerror(e)}")
    finally:
        os.close(fd)


def open_tun(name: str) -> int:
    fd = os.open("/dev/net/tun", os.O_RDWR)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TUN | IFF_NO_PI))
    os.set_blocking(fd, False)
    return fd


def main() -> int:
    ns1, dev1, ns2, dev2, control = sys.argv[1:6]
    setns(ns1)
    a = open_tun(dev1)
    setns(ns2)
    b = open_tun(dev2)
    other = {a: b, b: a}
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    print("ready", flush=True)
    delay, loss, last_read, mtime = 0.0, 0.0, 0.0, None
    q: list = []
    n = 0
    rng = random.Random(1)
    while True:
        now = time.monotonic()
        if now - last_read > 0.05:
            last_read = now
            try:
                m = os.stat(control).st_mtime_ns
                if m != mtime:
                    mtime = m
                    c = json.loads(open(control).read() or "{}")
                    delay, loss = float(c.get("delay_ms", 0)) / 1e3, float(c.get("loss", 0))
            except (OSError, ValueError):
                pass
        timeout = 0.05
        if q:
            timeout = max(0.0, min(timeout, q[0][0] - now))
        r, _, _ = select.select([a, b], [], [], timeout)
        now = time.monotonic()
        for fd in r:
            while True:
                try:
                    pkt = os.read(fd, 65536)
                except BlockingIOError:
                    break
                if loss and rng.random() < loss:
                    continue
                n += 1
                heapq.heappush(q, (now + delay, n, other[fd], pkt))
        while q and q[0][0] <= now:
            _, _, dst, pkt = heapq.heappop(q)
            try:
                os.write(dst, pkt)
            except OSError:
                pass


if __name__ == "__main__":
    sys.exit(main())
