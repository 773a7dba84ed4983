"""Size and cost of one ROS 2 TrackedObjects message (``rspu ros2-bench`` prints them).

Cost = what the ROS 2 thread does per batch: the field mapping (UUIDs, classes, covariances) and
the CDR encoding, from a ``rspu.tracks/1`` batch to the payload bytes. Median and p95 over
``--repeat`` runs, for 1, 10 and 50 objects (random tracks as ``rspu cpm-bench`` uses).
"""

from __future__ import annotations

import time

import numpy as np

from ..messages import TrackBatch
from ..v2x.bench import random_tracks
from . import cdr
from .mapping import TrackedObjectsMapper


def measure(n: int, repeat: int) -> dict:
    objs = random_tracks(n, seed=n)
    rng = np.random.default_rng(n)
    for o in objs:
        o.confidence = float(rng.uniform(0.5, 1.0))
        o.vel_sigma_mps = float(rng.uniform(0.1, 1.0))
        o.heading_from = str(rng.choice(["velocity", "footprint", "none"]))
    batch = TrackBatch(site="bench", seq=0, capture_ns=time.time_ns(), publish_ns=0, objects=objs)
    m = TrackedObjectsMapper("bench")
    data = m.encode(batch)
    msg = m.message(batch)
    full, general = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        m.encode(batch)
        t1 = time.perf_counter()
        cdr.encode(msg)
        t2 = time.perf_counter()
        full.append(t1 - t0)
        general.append(t2 - t1)
    f = np.array(full) * 1e3
    return {"objects": n, "bytes": len(data), "median_ms": float(np.median(f)),
            "p95_ms": float(np.percentile(f, 95)),
            "general_encoder_ms": float(np.median(general) * 1e3)}


def run(repeat: int = 2000) -> list[dict]:
    return [measure(n, repeat) for n in (1, 10, 50)]
