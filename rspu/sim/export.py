"""Render a synthetic fisheye intersection with ground truth into a scene folder
(``write_scene``; the ``rspu simulate`` command and the scene cache call it).

Writes the "Synthetic scene directory" of docs/CONTRACTS.md: video.mp4, site.toml, scene.json,
gt.jsonl, groundtruth/gt%06d.png (CDnet 0/255/85), ROI.bmp, temporalROI.txt. Encoding and PNG
writing run on a worker thread (OpenCV releases the GIL), overlapping with rendering.
"""

from __future__ import annotations

import dataclasses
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
from ..geometry.geo import LocalFrame
from . import presets
from .approaches import analytics_sections
from .render import SCORED_RANGE_M, Renderer, camera_pose, make_camera, sun_vector
from .scene import CLASSES, Traffic, compass_deg, luma

LOOK_NAMES = ("box", "model", "crop")  # by rspu.sim.looks kind
DEGRADE_CHUNK = 20  # frames encoded together by Simulation(degrade=True): a 2 s GOP at 10 fps
REGION_TOL_PX = 2  # silhouettes this close in the image are one region (morphology merges them)


class Video:
    """ffmpeg/libx264 through a pipe when available, else cv2.VideoWriter('mp4v')."""

    def __init__(self, path: Path, w: int, h: int, fps: float, codec: str = "auto",
                 kbps: float = 0.0) -> None:
        """``kbps`` > 0: libx264 at that bit rate (a camera's stream), no B-frames, a key frame
        every 2 s; 0: constant quality (crf 23)."""
        self.proc = None
        rate = ["-crf", "23"] if kbps <= 0 else [
            "-b:v", f"{int(round(kbps))}k", "-maxrate", f"{int(round(kbps * 1.5))}k", "-bufsize",
            f"{int(round(kbps))}k", "-bf", "0", "-g", str(int(round(2 * fps)))]
        self.codec = "mp4v"
        if codec == "x264" and not shutil.which("ffmpeg"):
            raise RuntimeError("--codec x264 needs ffmpeg on PATH")
        if codec != "mp4v" and shutil.which("ffmpeg"):
            self.proc = subprocess.Popen(
                ["ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24",
                 "-s", f"{w}x{h}", "-r", str(fps), "-i", "-", "-c:v", "libx264", "-preset",
                 "veryfast", *rate, "-pix_fmt", "yuv420p", str(path)],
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


def silhouette_regions(ids: np.ndarray, tol_px: int = REGION_TOL_PX) -> dict[int, int]:
    """Vehicle id -> region key (the smallest vehicle id of its region).

    A region is a connected part of the ground-truth vehicle mask (all vehicle pixels, 8-connected)
    after closing gaps of up to ``tol_px`` pixels (a (2 tol + 1)^2 dilation): vehicles whose
    visible silhouettes touch or nearly touch in the image, as a queue does, share a region. A
    vehicle split into pieces by an occluder joins the regions of all its pieces.
    """
    fg = cv2.compare(ids, 0, cv2.CMP_GT)
    if tol_px > 0:
        fg = cv2.dilate(fg, np.ones((2 * tol_px + 1, 2 * tol_px + 1), np.uint8))
    n, lab = cv2.connectedComponents(fg, connectivity=8, ltype=cv2.CV_32S)
    nz = ids > 0
    if not nz.any():
        return {}
    pairs = np.unique(lab[nz].astype(np.int64) * 65536 + ids[nz])
    lab_of, vid_of = pairs // 65536, pairs % 65536
    parent: dict[int, int] = {}

    def find(a: int) -> int:
        while parent.setdefault(a, a) != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    first: dict[int, int] = {}
    for lb, v in zip(lab_of.tolist(), vid_of.tolist()):
        if lb in first:
            ra, rb = find(first[lb]), find(v)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
        else:
            first[lb] = v
            find(v)
    return {v: find(v) for v in parent}


def difficulty_fields(snap: dict, keep: list[int], ids: np.ndarray, renderer: Renderer,
                      t: float) -> list[dict]:
    """Per kept vehicle: ``body_luma`` (Rec. 601 luma of its paint, 0-255), ``seen_luma`` (the
    same times the scene brightness at t: what a dark vehicle at dusk looks like),
    ``shadow_m`` (length of its cast shadow on the road beyond its footprint, 0 without sun),
    ``region`` (key of its ground-truth silhouette region, 0 when no pixel is visible) and
    ``region_n`` (vehicles in that region; >= 2 means it touches another vehicle in the image)."""
    reg = silhouette_regions(ids)
    count: dict[int, int] = {}
    for r in reg.values():
        count[r] = count.get(r, 0) + 1
    b, _ = renderer.brightness(t)
    shadow_per_m = float(np.linalg.norm(renderer.shadow_shift)) if renderer.p.sun else 0.0
    out = []
    for i in keep:
        vid = int(snap["id"][i])
        bl = float(luma(snap["colour"][i]))
        r = reg.get(vid, 0)
        out.append({"body_luma": round(bl, 1), "seen_luma": round(bl * b, 1),
                    "shadow_m": round(shadow_per_m * float(snap["H"][i]), 2),
                    "region": int(r), "region_n": int(count.get(r, 0))})
    return out


def gt_mask(ids: np.ndarray, roi255: np.ndarray, notroi85: np.ndarray) -> np.ndarray:
    """CDnet encoding: 255 vehicle, 0 background, 85 outside the scored region."""
    m = cv2.bitwise_and(cv2.compare(ids, 0, cv2.CMP_GT), roi255)
    return cv2.max(m, notroi85)


class Simulation:
    """Traffic + renderer for one preset/seed; ``frames()`` yields everything per frame."""

    def __init__(self, preset: presets.Preset, seed: int, seconds: float, *,
                 car_bank=None, road_plate=None, degrade: bool = False) -> None:
        """Options (the defaults change nothing):

        - ``car_bank``: a :class:`.drone.CarBank` (or the path of the drone set, whose
          training groups are then loaded) for the preset's crop-look cars; without one they
          are drawn as models.
        - ``road_plate``: the GridSmart set's path (or a tile from
          :func:`.roadplate.asphalt_detail`) for the preset's ``road_detail``.
        - ``degrade``: ``frames()`` yields frames through the camera and encoder the preset
          draws (``extra["degrade"]``, :mod:`.degrade`; H.264 in chunks of ``DEGRADE_CHUNK``
          frames)."""
        if isinstance(car_bank, (str, Path)):
            from .drone import CarBank

            car_bank = CarBank(car_bank)
        if isinstance(road_plate, (str, Path)):
            from .roadplate import asphalt_detail

            road_plate = asphalt_detail(road_plate)
        self.degrader = None
        if degrade:
            from .degrade import Degrader, from_extra

            d = from_extra(preset.extra)
            self.degrader = Degrader(d, seed, preset.fps) if d.active else None
        self.p = preset
        self.seed = seed
        ss = np.random.SeedSequence(seed)
        r_traffic, r_render = (np.random.default_rng(s) for s in ss.spawn(2))
        self.traffic = Traffic(preset, r_traffic)
        if preset.queue_start:  # own stream: the rest of the scene is drawn as without it
            r_queue = np.random.default_rng([int(seed), 0x0E0E])
            self.traffic.seed_queues(r_queue)
            self.traffic.all_red_now(r_queue)
        self.cam = make_camera(preset)
        self.n_frames = max(1, int(round(seconds * preset.fps)))
        self.renderer = Renderer(preset, self.cam, self.traffic.geo, r_render,
                                 self.n_frames / preset.fps, look_seed=seed, car_bank=car_bank,
                                 road_detail=road_plate)
        self.cfg = site_config(preset, f"sim-{preset.name}")
        self.frame = LocalFrame.from_site(self.cfg.site)
        self.traffic.run_until(0.0, 1.0 / preset.fps)

    def objects(self, snap: dict, vis_px: dict[int, int], in_image: set,
                ids: np.ndarray | None = None, t: float = 0.0) -> list[dict]:
        """Ground truth of the vehicles in the image. With the frame's id buffer ``ids`` each
        object also gets the fields the difficulty classes of ``rspu eval`` need (see
        :func:`difficulty_fields`)."""
        keep = [i for i in range(len(snap["id"])) if int(snap["id"][i]) in in_image]
        if not keep:
            return []
        extra = difficulty_fields(snap, keep, ids, self.renderer, t) if ids is not None else None
        k = np.array(keep)
        looks = self.renderer.looks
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
            if extra is not None:
                out[-1].update(extra[n])
            if looks.enabled:  # which look drew it (a photo's front and back are not known)
                out[-1]["look"] = LOOK_NAMES[looks.look(vid, int(snap["cls"][i])).kind]
        return out

    def frames(self):
        """Yield (seq, t_s, frame, ids, objects) and advance the traffic by one frame."""
        if self.degrader is not None:
            yield from self._degraded_frames()
            return
        dt = 1.0 / self.p.fps
        for seq in range(self.n_frames):
            t = seq * dt
            snap = self.traffic.snapshot()
            frame, ids, vis_px, in_image = self.renderer.render(snap, t)
            yield seq, t, frame, ids, self.objects(snap, vis_px, in_image, ids, t)
            self.traffic.step(dt)

    def _degraded_frames(self):
        """Frames rendered ``DEGRADE_CHUNK`` at a time, passed through the degrader together
        (the encoder needs a sequence)."""
        dt = 1.0 / self.p.fps
        chunk: list = []
        for seq in range(self.n_frames):
            t = seq * dt
            snap = self.traffic.snapshot()
            frame, ids, vis_px, in_image = self.renderer.render(snap, t)
            chunk.append((seq, t, frame, ids, self.objects(snap, vis_px, in_image, ids, t)))
            self.traffic.step(dt)
            if len(chunk) == DEGRADE_CHUNK or seq == self.n_frames - 1:
                out = self.degrader.sequence([c[2] for c in chunk])
                for (s, tt, _, ii, oo), f in zip(chunk, out):
                    yield s, tt, f, ii, oo
                chunk = []


SITE_SECTIONS = ("site", "camera", "roi")  # what the scene determines, besides source.fps


def write_scene(out: Path, preset: str, seconds: float, seed: int, *, sample_png: str = "",
                codec: str = "auto", quiet: bool = False, car_bank=None,
                road_plate=None) -> None:
    """Render ``seconds`` of ``preset`` with ``seed`` into ``out`` (created). ``preset``
    ``random`` renders the unseen site drawn from ``seed`` (:func:`presets.random_preset`)."""
    p = presets.resolve(preset, seed)
    (out / "groundtruth").mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    sim = Simulation(p, seed, seconds, car_bank=car_bank, road_plate=road_plate)
    t_setup = time.perf_counter() - t_start
    # only what the scene determines: everything else keeps the reader's defaults
    raw = msgspec.to_builtins(sim.cfg)
    site = {k: raw[k] for k in SITE_SECTIONS} | {"source": {"fps": raw["source"]["fps"]}}
    # the approaches and lane zones from the simulator's own roads (rspu.sim.approaches)
    site |= analytics_sections(sim.traffic.geo, sim.cam.pole_foot, sim.cfg.roi.max_range_m)
    config.from_dict(site)  # what we write must load
    (out / "site.toml").write_text("# written by rspu simulate: the renderer's exact camera; "
                                   "approaches and zones from the simulated roads\n"
                                   + config.dumps_toml(site))
    roi = sim.renderer.roi
    cv2.imwrite(str(out / "ROI.bmp"), np.where(roi, 255, 0).astype(np.uint8))
    (out / "temporalROI.txt").write_text(f"1 {sim.n_frames}\n")
    from .degrade import Degrader, from_extra

    deg = from_extra(p.extra)  # the site's camera and encoder (random sites draw one)
    degrader = Degrader(deg, seed, p.fps) if deg.active else None
    video = Video(out / "video.mp4", p.width, p.height, p.fps, codec, kbps=deg.h264_kbps)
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
        if degrader is not None:
            frame = degrader.frame(frame)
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
        "degrade": deg.to_dict() if deg.active else None,
        "vehicles_seen": len(stats["ids"]), "max_stopped_s": stats["max_stopped_s"],
        "render_fps": round(fps, 2), "setup_s": round(t_setup, 2),
        "params": dataclasses.asdict(p),  # every preset field (random sites: the drawn site)
    }
    (out / "scene.json").write_text(json.dumps(scene, indent=2) + "\n")
    if not quiet:
        print(f"simulate: wrote {out} — preset {p.name}, seed {seed}, {n} frames in "
              f"{elapsed:.1f} s ({fps:.1f} fps, setup {t_setup:.1f} s), "
              f"{len(stats['ids'])} vehicles, {stats['objects'] / max(n, 1):.1f} per frame, "
              f"longest stop {stats['max_stopped_s']:.0f} s, codec {video.codec}",
              file=sys.stderr)
