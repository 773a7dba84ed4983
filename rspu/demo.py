"""``rspu demo``: the whole service on a synthetic intersection, with nothing to set up.

First run renders a short clip with ground truth into the user cache (reused afterwards), then
runs the live service on it exactly as at an intersection: the file is paced at the camera rate
and looped, tracks are published over Zenoh in peer mode on loopback, metrics are served on
localhost, an annotated preview image is refreshed, and a status line shows FPS, latency and
vehicles tracked.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path

import msgspec

from . import config as config_mod


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="default", help="simulator preset (rspu simulate --help)")
    p.add_argument("--seconds", type=float, default=60.0, help="length of the generated clip")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--duration", type=float, default=0.0,
                   help="stop after this many seconds (0 = until Ctrl-C)")
    p.add_argument("--zenoh-listen", default="tcp/127.0.0.1:7447")
    p.add_argument("--metrics", default="127.0.0.1:9108", help="HOST:PORT, empty to disable")
    p.add_argument("--cache", default=os.environ.get("RSPU_CACHE", str(Path.home() / ".cache" / "rspu")))
    p.add_argument("--replay", action="store_true",
                   help="process the clip once as fast as possible instead of running live")


def _usable(d: Path) -> bool:
    """A cached scene is reused only if complete and its site.toml still loads."""
    if not ((d / "video.mp4").exists() and (d / "site.toml").exists() and (d / "gt.jsonl").exists()):
        return False
    try:
        config_mod.load(d / "site.toml")
    except config_mod.ConfigError:
        return False
    return True


def demo_scene(preset: str, seconds: float, seed: int, cache: Path) -> Path:
    from .cli import run as cli_run

    d = cache / f"demo-{preset}-{seconds:g}s-seed{seed}"
    if not _usable(d):
        print(f"demo: rendering a {seconds:g} s synthetic intersection into {d} (first run only)",
              file=sys.stderr)
        d.mkdir(parents=True, exist_ok=True)
        rc = cli_run(["simulate", "--out", str(d), "--seconds", f"{seconds:g}", "--seed",
                      str(seed), "--preset", preset])
        if rc != 0:
            raise SystemExit(rc)
    return d


def demo_config(scene: Path, zenoh_listen: str, metrics: str) -> config_mod.Config:
    raw = msgspec.to_builtins(config_mod.load(scene / "site.toml"))
    raw["source"] = {**raw.get("source", {}), "url": str(scene / "video.mp4"), "realtime": True,
                     "loop": True}
    raw["zenoh"] = {**raw.get("zenoh", {}), "mode": "peer", "listen": [zenoh_listen], "connect": []}
    raw["metrics"] = {**raw.get("metrics", {}), "listen": metrics}
    raw["output"] = {**raw.get("output", {}), "preview_path": str(scene / "preview.jpg")}
    raw["background"] = {**raw.get("background", {}), "save_path": str(scene / "background.png")}
    return config_mod.from_dict(raw, str(scene / "site.toml"))


def main(args: argparse.Namespace) -> int:
    scene = demo_scene(args.preset, args.seconds, args.seed, Path(args.cache))
    cfg = demo_config(scene, args.zenoh_listen, args.metrics)
    if args.replay:
        from .replay import run_replay

        summary, _ = run_replay(cfg, str(scene / "video.mp4"), str(scene / "tracks.jsonl"),
                                str(scene / "masks"))
        print(f"demo: {summary['frames']} frames at {summary['fps']} FPS -> {scene / 'tracks.jsonl'}")
        print(f"score it: rspu eval --gt {scene} --tracks {scene / 'tracks.jsonl'} "
              f"--masks {scene / 'masks'} --plot {scene / 'eval.png'}")
        return 0
    from .daemon import serve

    site = cfg.site.id
    print("\n".join([
        "rspu demo: live service on a synthetic fisheye intersection (Ctrl-C to stop)",
        f"  video      {cfg.source.url} (paced at {cfg.fps:g} FPS, looped)",
        f"  tracks     Zenoh key rspu/{site}/tracks (peer, listening on {args.zenoh_listen})",
        f"  subscribe  rspu echo {site} --connect {args.zenoh_listen}",
        f"  status     Zenoh get rspu/{site}/status",
        f"  metrics    http://{args.metrics}/metrics" if args.metrics else "  metrics    disabled",
        f"  preview    {cfg.output.preview_path} (annotated frame, refreshed every "
        f"{cfg.output.preview_every_s:g} s)",
        f"  truth      {scene / 'gt.jsonl'}",
    ]), file=sys.stderr, flush=True)
    if args.duration > 0:
        t = threading.Timer(args.duration, lambda: os.kill(os.getpid(), signal.SIGINT))
        t.daemon = True
        t.start()
    return serve(cfg, status_line=True)
