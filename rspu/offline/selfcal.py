"""Self-calibration runs that need the product's pipeline: the vehicle pass over a clip and the
whole ``calibrate auto`` (rspu.calib holds the geometry; it sits beside rspu.pipeline, so the
part that runs the contour path lives here)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from ..calib.auto import DEFAULT_FOV_DEG, DEFAULT_MAX_FRAMES
from ..calib.disc import CalibError, Disc, fit_disc  # noqa: F401 (CalibError: callers catch it)
from ..calib.observe import Observations, Sighting, frame_source, guess_config
from ..calib.selfcal import Estimate, calibrate, lens


def collect(frames: Iterator[tuple[float, np.ndarray]], cfg, total: int = 0,
            progress: Callable[[int, str], None] | None = None, keep_samples: int = 12,
            min_hits: int = 3) -> Observations:
    """Run the contour path over the frames; keep every confirmed track's silhouettes."""
    from ..pipeline import Pipeline

    pipe = Pipeline(cfg)
    obs = Observations(cfg.camera.width, cfg.camera.height)
    every = max(1, total // keep_samples) if total else 25
    t_start = time.perf_counter()
    t_prev, run = None, 0
    gap = 3.0 / max(cfg.source.fps, 1e-3)
    for k, (t, img) in enumerate(frames):
        if t_prev is not None and t - t_prev > gap:  # a new run of frames: new background, tracks
            pipe = Pipeline(cfg)
            run += 1
        t_prev = t
        if img.shape[:2] != (cfg.camera.height, cfg.camera.width):
            raise CalibError(f"frame {k} is {img.shape[1]}x{img.shape[0]}, the first was "
                             f"{cfg.camera.width}x{cfg.camera.height}")
        if k % every == 0 and len(obs.sample_frames) < keep_samples:
            obs.sample_frames.append(img.copy())
        res = pipe.process(img, k, int(t * 1e9), t=t)
        obs.times.append(t)
        for tr in res.tracks:
            if tr.det_index < 0 or tr.hits < min_hits or tr.det_index >= len(res.detections):
                continue
            d = res.detections[tr.det_index]
            b = d.blob
            if b is None:
                continue
            obs.sightings.append(Sighting(tr.id + 1_000_000 * run, t, k, b.contour.reshape(-1, 2).astype(np.int32),
                                          (float(b.centroid_px[0]), float(b.centroid_px[1]))))
        obs.frames_used += 1
        if progress is not None:
            progress(1, f"{len(obs.sightings)} sightings")
    obs.frames_read = obs.frames_used
    obs.seconds = time.perf_counter() - t_start
    return obs


@dataclass
class AutoResult:
    estimate: Estimate
    observations: Observations
    disc: Disc
    seconds: dict[str, float]
    fps: float


def run(source: str, fov_deg: float = DEFAULT_FOV_DEG, max_frames: int = DEFAULT_MAX_FRAMES,
        seconds: float = 0.0, parallel: bool = True, progress: bool = True,
        intrinsics=None, log=print) -> AutoResult:
    """The whole self-calibration of one camera (raises CalibError on unusable input)."""
    from ..io.progress import Progress

    t0 = time.perf_counter()
    it, n, fps = frame_source(source, max_frames=max_frames, seconds=seconds)
    first = next(it, None)
    if first is None:
        raise CalibError(f"{source}: no frames could be read")
    t_first, img0 = first
    hgt, wid = img0.shape[:2]
    # the disc from the first frames (held back, then fed to the pipeline too)
    head = [first]
    for _ in range(min(9, max(n - 1, 0)) if n else 9):
        nxt = next(it, None)
        if nxt is None:
            break
        head.append(nxt)
    disc = fit_disc([f for _, f in head])
    log(f"lens disc: centre ({disc.cx:.1f}, {disc.cy:.1f}) px, radius {disc.radius:.1f} px "
        f"(edge fit RMS {disc.rms_px:.2f} px, {100 * disc.clipped:.0f} % of the circle outside "
        "the frame)")
    K, D = lens(disc, fov_deg, 0.0)
    cfg = guess_config(wid, hgt, K, D, fps)
    t1 = time.perf_counter()
    bar = Progress(n or None, "calibrate auto: vehicles") if progress else None

    def chain():
        yield from head
        yield from it

    obs = collect(chain(), cfg, total=n,
                  progress=(lambda k, s: bar.update(k, s)) if bar else None)
    if bar:
        bar.close(f"{len(obs.sightings)} sightings of {len(obs.tracks())} vehicles")
    t2 = time.perf_counter()
    log(f"vehicles: {len(obs.tracks())} tracks, {len(obs.sightings)} sightings in "
        f"{obs.frames_used} frames")
    est = calibrate(obs, disc, fov_deg, parallel=parallel, intrinsics=intrinsics, log=log)
    t3 = time.perf_counter()
    return AutoResult(est, obs, disc, {"disc": t1 - t0, "vehicles": t2 - t1, "estimate": t3 - t2,
                                       "total": t3 - t0}, fps)


