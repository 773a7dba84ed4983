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

from .. import config as config_mod
from ..sim import cache
from ..io.argtypes import clip_seconds, non_negative, non_negative_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..sim.presets import CHOICES

    p.add_argument("--preset", default="default", choices=CHOICES,
                   help="simulator preset ('random': an unseen site drawn from --seed)")
    p.add_argument("--seconds", type=clip_seconds, default=60.0, help="length of the generated clip")
    p.add_argument("--seed", type=non_negative_int, default=7,
                   help="random seed of the generated scene (same seed = same clip)")
    p.add_argument("--duration", type=non_negative, default=0.0,
                   help="stop after this many seconds (0 = until Ctrl-C)")
    p.add_argument("--zenoh-listen", default="tcp/127.0.0.1:7447",
                   help="Zenoh endpoint the demo listens on (`rspu echo SITE --connect ENDPOINT` "
                        "subscribes; SITE is sim-PRESET, the demo prints the command)")
    p.add_argument("--metrics", default="127.0.0.1:9108", help="HOST:PORT, empty to disable")
    p.add_argument("--view", default="127.0.0.1:8088",
                   help="HOST:PORT of the live view page (video, map, health), empty to disable")
    p.add_argument("--cache", default=str(cache.cache_root()),
                   help="where generated scenes are kept and reused (clip, ground truth, "
                        "site.toml, learned background); delete a folder to render it again")
    p.add_argument("--cpm", action="store_true",
                   help="also publish ETSI CPMs on rspu/<site>/cpm ([v2x] cpm = true)")
    p.add_argument("--detector", choices=("contour", "learned"), default=None,
                   help="[detection] method: contour (background model + silhouettes) or "
                        "learned (the footprint network); default: the scene's, i.e. [detection] "
                        "method's default, contour")
    p.add_argument("--ros2", action="store_true",
                   help="also publish ROS 2 TrackedObjects over rmw_zenoh ([ros2] enabled = true)")
    p.add_argument("--replay", action="store_true",
                   help="process the clip once as fast as possible instead of running live")


def demo_config(scene: Path, zenoh_listen: str, metrics: str,
                view: str = "127.0.0.1:8088") -> config_mod.Config:
    return config_mod.with_overrides(config_mod.load(scene / "site.toml", site=False), {
        "view": {"enabled": bool(view), **({"listen": view} if view else {})},
        "source": {"url": str(scene / "video.mp4"), "realtime": True, "loop": True},
        "zenoh": {"mode": "peer", "listen": [zenoh_listen], "connect": []},
        "metrics": {"listen": metrics},
        "output": {"preview_path": str(scene / "preview.jpg")},
        "background": {"save_path": str(scene / "background.png")},
    })


def main(args: argparse.Namespace) -> int:
    scene = cache.scene(args.preset, args.seconds, args.seed, prefix="demo",
                         root=Path(args.cache), announce="demo")
    cfg = demo_config(scene, args.zenoh_listen, args.metrics, args.view)
    if args.cpm:
        cfg = config_mod.with_overrides(cfg, {"v2x": {"cpm": True, "station_id": 1}})
    if args.detector:
        cfg = config_mod.with_overrides(cfg, {"detection": {"method": args.detector}})
    if args.ros2:
        cfg = config_mod.with_overrides(cfg, {"ros2": {"enabled": True}})
    if args.replay:
        from ..offline.replay import run_replay

        summary, _ = run_replay(cfg, str(scene / "video.mp4"), str(scene / "tracks.jsonl"),
                                str(scene / "masks"))
        print(f"demo: {summary['frames']} frames at {summary['fps']} FPS -> {scene / 'tracks.jsonl'}")
        print(f"score it: rspu eval --gt {scene} --tracks {scene / 'tracks.jsonl'} "
              f"--masks {scene / 'masks'} --plot {scene / 'eval.png'}")
        return 0
    from ..service.daemon import serve

    site = cfg.site.id
    print("\n".join([
        "rspu demo: live service on a synthetic fisheye intersection (Ctrl-C to stop)",
        f"  video      {cfg.source.url} (paced at {cfg.source.fps:g} FPS, looped)",
        f"  tracks     Zenoh key rspu/{site}/tracks (peer, listening on {args.zenoh_listen})",
        f"  subscribe  rspu echo {site} --connect {args.zenoh_listen}",
        f"  status     rspu status {site} --connect {args.zenoh_listen}",
        *([f"  cpm        rspu echo {site} --cpm --connect {args.zenoh_listen}"] if args.cpm
          else []),
        *([f"  ros2       rspu echo {site} --ros2 --connect {args.zenoh_listen}"] if args.ros2
          else []),
        f"  metrics    http://{args.metrics}/metrics" if args.metrics else "  metrics    disabled",
        f"  live view  http://{args.view}/ (video, map, health)" if args.view
        else "  live view  disabled",
        f"  preview    {cfg.output.preview_path} (annotated frame, refreshed every "
        f"{cfg.output.preview_every_s:g} s)",
        f"  truth      {scene / 'gt.jsonl'}",
    ]), file=sys.stderr, flush=True)
    if args.duration > 0:
        t = threading.Timer(args.duration, lambda: os.kill(os.getpid(), signal.SIGINT))
        t.daemon = True
        t.start()
    return serve(cfg, status_line=True)
