"""Render a synthetic fisheye intersection with ground truth into a scene folder
(``write_scene``; the ``rspu simulate`` command and the scene cache call it).

Writes the "Synthetic scene directory" of docs/CONTRACTS.md: video.mp4, site.toml, scene.json,
gt.jsonl, groundtruth/gt%06d.png (CDnet 0/255/85), ROI.bmp, temporalROI.txt. Encoding and PNG
writing run on a worker thread (OpenCV releases the GIL), overlapping with rendering.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import cv2
import msgspec
import numpy as np

from .. import config
from ..geo import LocalFrame
from . import presets
from .render import SCORED_RANGE_M, Renderer, camera_pose, make_camera, sun_vector
from .scene import CLASSES, Traffic, compass_deg


class Video:
    """ffmpeg/libx264 through a pipe when available, else cv2.VideoWriter('mp4v')."""

    def __init__(self, path: Path, w: int, h: int, fps: float, codec: str = "auto") -> None:
        self.proc = None
        self.codec = "mp4v"
        if codec == "x264" and not shutil.which("ffmpeg"):
            raise RuntimeError("--codec x264 needs ffmpeg on PATH")
        if codec != "mp4v" and shutil.which("ffmpeg"):
            self.proc = subprocess.Popen(
                ["ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24",
                 "-s", f"{w}x{h}", "-r", str(fps), "-i", "-", "-c:v", "libx264", "-preset",
                 "veryfast", "-crf", "23", "-pix_fmt", "yuv420p", str(path)],
                stdin=subprocess.PIPE)
            self.codec = "libx264"
        else:
            self.vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
            if not self.vw.isOpened():
                raise RuntimeError(f"cannot open video writer for {path}")

    def write(self, frame: np.ndarray) -> None:
        if self.proc is not None:
            self.proc.stdin.write(frame.tobytes())
        else:
            self.vw.write(frame)

    def close(self) -> None:
        if self.proc is not None:
            self.proc.stdin.close()
            self.proc.wait()
        else:
            self.vw.release()


def site_config(p: presets.Preset, site_id: str) -> config.Config:
    """The rspu config of the rendered camera (exactly: rvec/tvec as used by the renderer)."""
    K, D, rvec, tvec = camera_pose(p)
    cam = config.CameraConfig(width=p.width, height=p.height, K=[[float(v) for v in r] for r in K],
                        D=[float(v) for v in D], rvec=[float(v) for v in rvec],
                        tvec=[float(v) for v in tvec])
    return config.Config(site=config.SiteConfig(id=site_id), camera=cam,
                         roi=config.RoiConfig(max_range_m=SCORED_RANGE_M + 5.0),
                         source=config.SourceConfig(fps=p.fps))


def gt_mask(ids: np.ndarray, roi255: np.ndarray, notroi85: np.ndarray) -> np.ndarray:
    """CDnet encoding: 255 vehicle, 0 background, 85 outside the scored region."""
    m = cv2.bitwise_and(cv2.compare(ids, 0, cv2.CMP_GT), roi255)
    return cv2.max(m, notroi85)


class Simulation:
    """Traffic + renderer for one preset/seed; ``frames()`` yields everything per frame."""

    def __init__(self, preset: presets.Preset, seed: int, seconds: float) -> None:
        self.p = preset
        self.seed = seed
        ss = np.random.SeedSequence(seed)
        r_traffic, r_render = (np.random.default_rng(s) for s in ss.spawn(2))
        self.traffic = Traffic(preset, r_traffic)
        self.cam = make_camera(preset)
        self.n_frames = max(1, int(round(seconds * preset.fps)))
        self.renderer = Renderer(preset, self.cam, self.traffic.geo, r_render,
                                 self.n_frames / preset.fps)
        self.cfg = site_config(preset, f"sim-{preset.name}")
        self.frame = LocalFrame.from_site(self.cfg.site)
        self.traffic.run_until(0.0, 1.0 / preset.fps)

    def objects(self, snap: dict, vis_px: dict[int, int], in_image: set) -> list[dict]:
        keep = [i for i in range(len(snap["id"])) if int(snap["id"][i]) in in_image]
        if not keep:
            return []
        k = np.array(keep)
        lat, lon, _ = self.frame.to_wgs84(snap["x"][k], snap["y"][k], np.zeros(len(k)))
        lat, lon = np.atleast_1d(lat), np.atleast_1d(lon)
        hd = compass_deg(snap["hdg"][k])
        out = []
        for n, i in enumerate(keep):
            vid = int(snap["id"][i])
            out.append({"id": vid, "cls": CLASSES[int(snap["cls"][i])],
                        "x_m": round(float(snap["x"][i]), 4), "y_m": round(float(snap["y"][i]), 4),
                        "lat": float(lat[n]), "lon": float(lon[n]),
                        "heading_deg": round(float(hd[n]), 3),
                        "speed_mps": round(float(snap["v"][i]), 4),
                        "length_m": round(float(snap["L"][i]), 3),
                        "width_m": round(float(snap["Wd"][i]), 3),
                        "height_m": round(float(snap["H"][i]), 3),
                        "stopped_s": round(float(snap["stopped"][i]), 2),
                        "visible_px": int(vis_px.get(vid, 0))})
        return out

    def frames(self):
        """Yield (seq, t_s, frame, ids, objects) and advance the traffic by one frame."""
        dt = 1.0 / self.p.fps
        for seq in range(self.n_frames):
            t = seq * dt
            snap = self.traffic.snapshot()
            frame, ids, vis_px, in_image = self.renderer.render(snap, t)
            yield seq, t, frame, ids, self.objects(snap, vis_px, in_image)
            self.traffic.step(dt)


SITE_SECTIONS = ("site", "camera", "roi")  # what the scene determines, besides source.fps


def write_scene(out: Path, preset: str, seconds: float, seed: int, *, sample_png: str = "",
                codec: str = "auto", quiet: bool = False) -> None:
    """Render ``seconds`` of ``preset`` with ``seed`` into ``out`` (created)."""
    p = presets.get(preset)
    (out / "groundtruth").mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    sim = Simulation(p, seed, seconds)
    t_setup = time.perf_counter() - t_start
    # only what the scene determines: everything else keeps the reader's defaults
    raw = msgspec.to_builtins(sim.cfg)
    site = {k: raw[k] for k in SITE_SECTIONS} | {"source": {"fps": raw["source"]["fps"]}}
    (out / "site.toml").write_text("# written by rspu simulate: the renderer's exact camera\n"
                                   + config.dumps_toml(site))
    roi = sim.renderer.roi
    cv2.imwrite(str(out / "ROI.bmp"), np.where(roi, 255, 0).astype(np.uint8))
    (out / "temporalROI.txt").write_text(f"1 {sim.n_frames}\n")
    video = Video(out / "video.mp4", p.width, p.height, p.fps, codec)
    pool = ThreadPoolExecutor(1)
    pending: list[Future] = []
    gt_f = open(out / "gt.jsonl", "w")
    stats = {"objects": 0, "max_stopped_s": 0.0, "ids": set()}

    def write(seq: int, frame: np.ndarray, mask: np.ndarray) -> None:
        video.write(frame)
        cv2.imwrite(str(out / "groundtruth" / f"gt{seq + 1:06d}.png"), mask)

    t0 = time.perf_counter()
    last = t0
    n = sim.n_frames
    for seq, t, frame, ids, objs in sim.frames():
        mask = gt_mask(ids, sim.renderer.roi255, sim.renderer.notroi85)
        pending.append(pool.submit(write, seq, frame, mask))
        if len(pending) > 6:
            pending.pop(0).result()
        gt_f.write(json.dumps({"seq": seq, "t_s": round(t, 4), "objects": objs}) + "\n")
        stats["objects"] += len(objs)
        for o in objs:
            stats["ids"].add(o["id"])
            stats["max_stopped_s"] = max(stats["max_stopped_s"], o["stopped_s"])
        if sample_png and seq == n // 2:
            cv2.imwrite(sample_png, frame)
        now = time.perf_counter()
        if not quiet and (now - last > 2.0 or seq == n - 1):
            last = now
            print(f"simulate: frame {seq + 1}/{n}  {(seq + 1) / (now - t0):.1f} fps  "
                  f"{len(objs)} vehicles in view", file=sys.stderr, flush=True)
    for f in pending:
        f.result()
    pool.shutdown()
    video.close()
    gt_f.close()
    elapsed = time.perf_counter() - t0
    fps = n / elapsed if elapsed > 0 else float("inf")
    sun = sun_vector(p)
    scene = {
        "preset": p.name, "description": p.description, "seed": seed, "fps": p.fps,
        "frames": n, "width": p.width, "height": p.height, "codec": video.codec,
        "sun_enu": [float(v) for v in sun] if p.sun else None,
        "sun_azimuth_deg": p.sun_azimuth_deg if p.sun else None,
        "sun_elevation_deg": p.sun_elevation_deg if p.sun else None,
        "camera_height_m": p.height_m, "yaw_deg": p.yaw_deg, "tilt_deg": p.tilt_deg,
        "fov_deg": p.fov_deg, "scored_range_m": SCORED_RANGE_M,
        "intersection_centre_enu": [p.centre_e, p.centre_n], "lanes_per_direction": p.lanes,
        "signal_cycle_s": sim.traffic.signals.cycle,
        "signal_plan": [[ph, st, d] for ph, st, d in sim.traffic.signals.plan],
        "signal_offset_s": sim.traffic.signals.offset,
        "red_s_through": sim.traffic.signals.red_s(0), "warmup_s": p.warmup_s,
        "brightness_end": p.brightness_end, "cloud_cover": p.cloud_cover,
        "noise_sigma": p.noise_sigma, "trees": len(sim.renderer.trees),
        "vehicles_seen": len(stats["ids"]), "max_stopped_s": stats["max_stopped_s"],
        "render_fps": round(fps, 2), "setup_s": round(t_setup, 2),
    }
    (out / "scene.json").write_text(json.dumps(scene, indent=2) + "\n")
    if not quiet:
        print(f"simulate: wrote {out} — preset {p.name}, seed {seed}, {n} frames in "
              f"{elapsed:.1f} s ({fps:.1f} fps, setup {t_setup:.1f} s), "
              f"{len(stats['ids'])} vehicles, {stats['objects'] / max(n, 1):.1f} per frame, "
              f"longest stop {stats['max_stopped_s']:.0f} s, codec {video.codec}",
              file=sys.stderr)
