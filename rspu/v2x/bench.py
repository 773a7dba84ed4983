"""CPM size and encode time for 1/10/50 objects (``rspu cpm-bench`` prints them).

Encode time = one generation event from TrackObjects to UPER bytes (quantisation, the perceived
object container's bit packer, the outer message through asn1tools), median of ``repeat`` runs on
this machine; "asn1tools" = the same message with the perceived object container encoded by
asn1tools instead (the reference the packer is tested against).
"""

from __future__ import annotations

import math
import random
import statistics
import time

from ..messages import TrackObject
from .cpm import CpmEncoder


def random_tracks(n: int, seed: int = 0) -> list[TrackObject]:
    rng = random.Random(seed)
    out = []
    for i in range(n):
        r, a = rng.uniform(2.0, 60.0), rng.uniform(0.0, 2.0 * math.pi)
        ln = rng.choice([4.5, 4.5, 4.5, 5.8, 12.0])
        out.append(TrackObject(
            track_id=1000 + i, lat=0.0, lon=0.0, x_m=round(r * math.cos(a), 3),
            y_m=round(r * math.sin(a), 3), speed_mps=round(rng.uniform(0.0, 15.0), 3),
            heading_deg=round(rng.uniform(0.0, 360.0), 2), length_m=ln, width_m=1.8,
            stopped=False, age_s=round(rng.uniform(0.0, 30.0), 2),
            pos_sigma_m=round(rng.uniform(0.1, 1.5), 3), bbox_px=[0, 0, 10, 10]))
    return out


def _time(fn, repeat: int) -> float:
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def run(counts=(1, 10, 50), repeat: int = 200, max_message_bytes: int = 1100) -> list[dict]:
    t0 = time.perf_counter()
    big = CpmEncoder(station_id=1, latitude=33.97562, longitude=-117.32797, altitude_m=300.0,
                     max_message_bytes=1 << 20)
    first = time.perf_counter() - t0
    seg = CpmEncoder(station_id=1, latitude=33.97562, longitude=-117.32797, altitude_m=300.0,
                     max_message_bytes=max_message_bytes)
    ns = 1_765_000_000_000_000_000
    rows = []
    for n in counts:
        objs = random_tracks(n)
        msg = big.encode(ns, objs, sensor_info=False)[0].data
        segs = seg.encode(ns, objs, sensor_info=False)

        def ref():
            return big.encode_reference(0, big.quantise(objs), n)

        rows.append({
            "objects": n, "bytes": len(msg), "bytes_per_object": (len(msg) - 25) / n,
            "segments": len(segs), "segment_bytes": [len(m.data) for m in segs],
            "encode_ms": 1e3 * _time(lambda: big.encode(ns, objs, sensor_info=False), repeat),
            "asn1tools_ms": 1e3 * _time(ref, max(repeat // 10, 5)),
        })
    rows.append({"first_encoder_s": first})
    return rows
