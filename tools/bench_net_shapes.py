"""python tools/bench_net_shapes.py [--threads 1,2] [--repeat 40]: forward time of candidate
footprint-network shapes at 320 x 320 through cv2.dnn (the unit's backend) and onnxruntime (if
installed), interleaved with the shipped model so a loaded machine shifts all rows alike.

The candidates are randomly initialised (rspu.train.net.FootprintNet, exported like
``rspu train`` exports): this says what a shape costs, NOTHING about its accuracy (only
training says that). Needs PyTorch (training's dependency); prints CPU time (the process's,
all threads) median and the ratio to the shipped model's in the same run.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from rspu.detector.model import DEFAULT_MODEL  # noqa: E402

# name: (widths, head, depth (d4, d8, d16, dec)); d2 = the shipped shape
SHAPES = {
    "d2 shipped shape": ((16, 32, 48, 96), 32, (1, 1, 2, 2)),
    "m3": ((16, 32, 48, 96), 32, (0, 1, 2, 1)),
    "h24 dec1": ((16, 32, 48, 96), 24, (1, 1, 2, 1)),
    "s4=24 h24 dec1": ((16, 24, 48, 96), 24, (1, 1, 2, 1)),
    "s4=24 h24 d4=0 dec1": ((16, 24, 48, 96), 24, (0, 1, 2, 1)),
    "12/24/48/96 h16 d4=0 dec1": ((12, 24, 48, 96), 16, (0, 1, 2, 1)),
    "12/24/40/80 h16 d4=0 dec1": ((12, 24, 40, 80), 16, (0, 1, 2, 1)),
    "16/24/32/64 h24 d4=0 dec1": ((16, 24, 32, 64), 24, (0, 1, 2, 1)),
    "8/16/32/64 h16 d4=0 dec1": ((8, 16, 32, 64), 16, (0, 1, 2, 1)),
}


def export(widths, head, depth, path: Path, size: int) -> int:
    import torch
    from rspu.train.net import FootprintNet

    torch.manual_seed(0)
    m = FootprintNet(6, widths, head, depth).eval()
    x = torch.zeros(1, 6, size, size)
    torch.onnx.export(m, x, str(path), input_names=["grid"], output_names=["heads"],
                      opset_version=17, dynamo=False)
    return sum(p.numel() for p in m.parameters())


def macs(path: Path) -> float:
    import onnx
    from onnx import shape_inference

    g = shape_inference.infer_shapes(onnx.load(str(path))).graph
    shp = {v.name: [d.dim_value for d in v.type.tensor_type.shape.dim]
           for v in list(g.value_info) + list(g.output)}
    init = {i.name: i.dims for i in g.initializer}
    return sum(int(np.prod(shp[n.output[0]][2:])) * int(np.prod(init[n.input[1]]))
               for n in g.node if n.op_type == "Conv") / 1e6


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--repeat", type=int, default=40)
    ap.add_argument("--size", type=int, default=320)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="rspu-shapes-"))
    files = {"shipped model": (DEFAULT_MODEL, None)}
    for name, (w, h, d) in SHAPES.items():
        p = tmp / f"{len(files)}.onnx"
        files[name] = (p, export(w, h, d, p, a.size))
    x = (np.random.default_rng(0).random((1, 6, a.size, a.size), np.float32) - 0.5)
    nets = {k: cv2.dnn.readNetFromONNX(str(p)) for k, (p, _) in files.items()}
    try:
        import onnxruntime as ort
    except ImportError:
        ort = None
    for th in [int(t) for t in a.threads.split(",")]:
        cv2.setNumThreads(th)
        sess = {}
        if ort is not None:
            for k, (p, _) in files.items():
                so = ort.SessionOptions()
                so.intra_op_num_threads = th
                so.inter_op_num_threads = 1
                sess[k] = ort.InferenceSession(str(p), so, providers=["CPUExecutionProvider"])
        runs = {("cv2.dnn", k): (lambda n=n: (n.setInput(x), n.forward())) for k, n in nets.items()}
        runs.update({("onnxruntime", k): (lambda s=s: s.run(None, {"grid": x}))
                     for k, s in sess.items()})
        for f in runs.values():
            f()
            f()
        cpu = {k: [] for k in runs}
        wall = {k: [] for k in runs}
        for _ in range(a.repeat):  # interleaved: load changes hit every row alike
            for k, f in runs.items():
                t0, c0 = time.perf_counter(), time.process_time()
                f()
                wall[k].append(time.perf_counter() - t0)
                cpu[k].append(time.process_time() - c0)
        print(f"\n{th} thread(s), {a.size}x{a.size}, {a.repeat} runs each, ms "
              "(CPU: the process's, all threads)")
        print(f"  {'backend':<12} {'shape':<28} {'params':>7} {'MMACs':>6} {'CPU med':>8} "
              f"{'wall med':>8} {'x shipped':>9}")
        for (be, k) in runs:
            p, n = files[k]
            ref = np.median(cpu[("cv2.dnn", "shipped model")])
            c = np.median(cpu[(be, k)])
            print(f"  {be:<12} {k:<28} {n or 0:7d} {macs(p):6.0f} {c * 1e3:8.2f} "
                  f"{np.median(wall[(be, k)]) * 1e3:8.2f} {c / ref:9.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
