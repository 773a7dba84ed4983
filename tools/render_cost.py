"""Median milliseconds per ``Renderer.render`` call (traffic stepping excluded) for a preset.

    python tools/render_cost.py --preset dense --frames 40 [--set vehicle_look=real ...]

``--set FIELD=VALUE`` overrides preset fields (parsed as Python literals when possible), so the
same command times the box look and the new looks on the same scene.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import statistics
import time

from rspu.sim import export, presets


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="dense")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--bank", default="", help="car-crop bank directory (drone set)")
    a = ap.parse_args()
    p = presets.resolve(a.preset, a.seed)
    kw = {}
    for s in a.set:
        k, v = s.split("=", 1)
        try:
            kw[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            kw[k] = v
    p = dataclasses.replace(p, **kw)
    t0 = time.perf_counter()
    sim = export.Simulation(p, a.seed, a.frames / p.fps, car_bank=a.bank or None)
    setup = time.perf_counter() - t0
    dt = 1.0 / p.fps
    ms, cpu = [], []
    for seq in range(sim.n_frames):
        snap = sim.traffic.snapshot()
        t1, c1 = time.perf_counter(), time.process_time()
        sim.renderer.render(snap, seq * dt)
        ms.append((time.perf_counter() - t1) * 1e3)
        cpu.append((time.process_time() - c1) * 1e3)
        sim.traffic.step(dt)
    ms.sort()
    print(f"{p.name} {' '.join(a.set) or '(preset as is)'}: render median {statistics.median(ms):.1f} "
          f"ms wall (p90 {ms[int(0.9 * (len(ms) - 1))]:.1f}), {statistics.median(cpu):.1f} ms CPU, "
          f"over {len(ms)} frames ({len(snap['id'])} vehicles), setup {setup:.1f} s")


if __name__ == "__main__":
    main()
