"""The renderer's named looks stay bit-identical: frames, id buffers and ground truth of every
named preset and of random sites 101-103 hash to what the box renderer produced.

New looks are opt-in preset fields whose defaults must reproduce today's frames; this test is
what holds them to it. ``python tests/test_render_identity.py --record`` rewrites the hashes
(only when a change of the default look is intended, and say so in the commit);
``--record-random`` rewrites only the random sites' (when their distribution is changed on
purpose: for them the test then guards determinism, not the old look).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest

from rspu.sim import export, presets

HASHES = Path(__file__).parent / "data" / "render_hashes.json"
SECONDS = 0.8  # 8 frames: every frame is hashed (the noise stream runs frame after frame)
NAMED_SEED = 0
RANDOM_SEEDS = (101, 102, 103)


def cases() -> list[tuple[str, int]]:
    return [(n, NAMED_SEED) for n in sorted(presets.PRESETS)] + [("random", s) for s in RANDOM_SEEDS]


def fingerprint(name: str, seed: int) -> dict[str, str]:
    """sha256 of all frames, all id buffers and the ground truth (JSON) of a short clip."""
    sim = export.Simulation(presets.resolve(name, seed), seed, SECONDS)
    hf, hi, hg = hashlib.sha256(), hashlib.sha256(), hashlib.sha256()
    for seq, t, frame, ids, objs in sim.frames():
        hf.update(frame.tobytes())
        hi.update(ids.tobytes())
        hg.update(json.dumps({"seq": seq, "t": t, "objects": objs}, sort_keys=True).encode())
    return {"frames": hf.hexdigest(), "ids": hi.hexdigest(), "gt": hg.hexdigest()}


@pytest.mark.slow
@pytest.mark.parametrize("name,seed", cases(), ids=[f"{n}-{s}" for n, s in cases()])
def test_named_looks_render_bit_identical(name, seed):
    want = json.loads(HASHES.read_text())[f"{name}-{seed}"]
    assert fingerprint(name, seed) == want


if __name__ == "__main__" and ("--record" in sys.argv or "--record-random" in sys.argv):
    out = json.loads(HASHES.read_text()) if HASHES.exists() else {}
    for n, s in cases():
        if n != "random" and "--record" not in sys.argv:
            continue
        out[f"{n}-{s}"] = fingerprint(n, s)
        print(n, s, out[f"{n}-{s}"]["frames"][:12], flush=True)
    HASHES.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
