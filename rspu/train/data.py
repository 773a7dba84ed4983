"""Training data: rendered random sites (exact footprints) and real top-down photos.

A rendered site is a folder in the cache: ``site.json`` (camera, the drawn preset, per-frame
ground truth) and the sampled fisheye frames as JPEG (quality 95), so any grid (or the fisheye
image itself) can be built from the same samples. Frames are spread in time (``spacing_s``
apart, traffic stepped in between without rendering), so a site gives different queues and
light, not 30 copies of one moment. A folder whose ``site.json`` exists is complete (it is
written last) and is reused.

Sites come from ``--preset random`` seeds outside 1-120 (101-120 are the validation and
benchmark sites; 1-3 the standard presets' seeds).
"""

from __future__ import annotations

import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from ..detector.layout import CLASSES

RESERVED_SEEDS = range(1, 121)  # the standard presets' seeds and the validation/benchmark sites
# per object: x, y (ENU m), length, width (m), heading (deg clockwise from north), class index,
# height (m), visible pixels in the fisheye frame
OBJ_FIELDS = ("x", "y", "length", "width", "heading", "cls", "height", "visible_px")


def renderer_tag(real: bool = False) -> str:
    """A short hash of the simulator's sources (and whether real car crops and asphalt were
    used): a changed renderer renders new samples instead of reusing ones drawn by the old one."""
    import hashlib

    h = hashlib.sha256(b"real" if real else b"")
    for p in sorted((Path(__file__).resolve().parent.parent / "sim").glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return f"sim-{h.hexdigest()[:10]}"


LOOK_SETS = ("", "nobox", "box", "nomodel", "model")  # "" = the site's own mix of looks


def looks_preset(p, looks: str):
    """The preset with its vehicle looks restricted: ``nobox`` / ``nomodel`` hold one look out
    (its share goes to the others), ``box`` / ``model`` draw only that look (the held-out-look
    scenes)."""
    from dataclasses import replace

    if looks not in LOOK_SETS:
        raise ValueError(f"looks {looks!r}: one of {', '.join(repr(v) for v in LOOK_SETS)}")
    m, c = p.model_frac, p.crop_frac
    if looks == "nobox":
        s = max(m + c, 1e-9)
        return replace(p, model_frac=m / s, crop_frac=c / s)
    if looks == "box":
        return replace(p, model_frac=0.0, crop_frac=0.0)
    if looks == "nomodel":  # crops are drawn on model bodies: they go too, boxes only left
        return replace(p, model_frac=0.0, crop_frac=0.0)
    if looks == "model":
        return replace(p, model_frac=1.0, crop_frac=0.0)
    return p


def site_dir(root: Path, seed: int, frames: int, spacing_s: float, looks: str = "") -> Path:
    return root / (f"site-{seed}-{frames}x{spacing_s:g}s" + (f"-{looks}" if looks else ""))


def site_complete(d: Path, masks: bool = False, background: bool = False) -> bool:
    """``site.json`` is written last; a site rendered before the vehicle-id and background
    files existed is rendered again when they are asked for."""
    if not (d / "site.json").exists():
        return False
    if masks and not ((d / "m000.png").exists() or (d / "i000.png").exists()):
        return False
    return not background or (d / "b000.jpg").exists()


def _empty_snapshot(snap: dict) -> dict:
    return {k: v[:0] for k, v in snap.items()}


def render_site(root: Path, seed: int, frames: int, spacing_s: float,
                allow_reserved: bool = False, masks: bool = False, background: bool = False,
                looks: str = "") -> Path:
    """Render ``frames`` samples of the random site ``seed`` (cached). Returns its folder.

    Per frame ``k``: ``fKKK.jpg`` the degraded frame; with ``masks`` ``iKKK.png``, a 16-bit
    image of each pixel's vehicle (its row in the frame's objects + 1, 0 = none: the
    renderer's own per-vehicle pixels after occlusion) and ``mKKK.png`` their union; with
    ``background`` ``bKKK.jpg``, the same site at the same moment with no vehicles (same
    light, clouds and tree sway) through the camera's exposure, blur and noise but with noise
    of its own: the raw material of a background estimate (training degrades it further).
    The fisheye frames are the same bytes with or without these extras."""
    from ..sim import presets
    from ..sim.degrade import Degrader, from_extra
    from ..sim.export import Simulation

    if seed in RESERVED_SEEDS and not allow_reserved:
        raise ValueError(f"seed {seed} is reserved for validation and benchmarks (1-120)")
    d = site_dir(root, seed, frames, spacing_s, looks)
    if site_complete(d, masks, background):
        return d
    d.mkdir(parents=True, exist_ok=True)
    p = looks_preset(presets.resolve("random", seed), looks)
    fps = p.fps
    step = max(1, int(round(spacing_s * fps)))
    bank, plate = _real_parts()
    sim = Simulation(p, seed, frames * step / fps, car_bank=bank, road_plate=plate)
    cam = sim.cam
    dt = 1.0 / fps
    shots = []
    bgs = []
    # the empty-road renders draw their sensor noise from a stream of their own, so the
    # frames' noise (and the frames) stay what they are without them
    bg_noise = np.random.default_rng([int(seed), 0xB6])
    for k in range(frames):
        t = k * step * dt
        snap = sim.traffic.snapshot()
        img, ids, vis, inim = sim.renderer.render(snap, t)
        objs = sim.objects(snap, vis, inim)
        shots.append((t, img, ids if masks else None, objs))
        if background:
            bgs.append(sim.renderer.render(_empty_snapshot(snap), t, noise_rng=bg_noise)[0])
        for _ in range(step):
            sim.traffic.step(dt)
    # the site's camera and encoder (exposure, blur, noise, H.264 at its bit rate) over the
    # sampled frames as one sequence, as the benchmark sites' videos are degraded
    deg = from_extra(p.extra)
    imgs = [s[1] for s in shots]
    if deg.active:
        imgs = Degrader(deg, seed, fps).sequence(imgs)
        if bgs:  # a background estimate is a median of many frames: no encoder artefacts
            bd = Degrader(deg, seed + 0x5EED, fps)
            bgs = [bd.frame(b) for b in bgs]
    out_frames = []
    for k, ((t, _, ids, objs), img) in enumerate(zip(shots, imgs)):
        name = f"f{k:03d}.jpg"
        cv2.imwrite(str(d / name), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        if ids is not None:
            lut = np.zeros(int(ids.max()) + 1, np.uint16)
            for n, o in enumerate(objs):
                if o["id"] < len(lut):
                    lut[o["id"]] = n + 1
            own = lut[ids]
            cv2.imwrite(str(d / f"i{k:03d}.png"), own)
            # the true vehicle pixels: the perfect background labels (the label-channel ceiling)
            cv2.imwrite(str(d / f"m{k:03d}.png"), np.where(own > 0, 255, 0).astype(np.uint8))
        if bgs:
            cv2.imwrite(str(d / f"b{k:03d}.jpg"), bgs[k], [cv2.IMWRITE_JPEG_QUALITY, 95])
        rows = [[o["x_m"], o["y_m"], o["length_m"], o["width_m"], o["heading_deg"],
                 CLASSES.index(o["cls"]), o["height_m"], o["visible_px"]] for o in objs]
        looks_of = [o.get("look", "box") for o in objs]
        out_frames.append({"file": name, "t_s": round(t, 2), "objects": rows,
                           "looks": looks_of})
    meta = {"seed": seed, "frames": out_frames, "fields": list(OBJ_FIELDS), "looks": looks,
            "camera": {"K": cam.K.tolist(), "D": cam.D.tolist(), "rvec": cam.rvec.tolist(),
                       "tvec": cam.t.tolist(), "width": cam.width, "height": cam.height},
            "preset": {k: v for k, v in asdict(p).items() if k != "extra"} | dict(p.extra)}
    tmp = d / "site.json.tmp"
    tmp.write_text(json.dumps(meta) + "\n")
    os.replace(tmp, d / "site.json")
    return d


DRONE_DIR = "drone-nadir-cars"
GRIDSMART_DIR = "gridsmart-ucr"
_PARTS: dict = {}


def set_real_data(root: str) -> None:
    """Where the real material for rendering lives (``shared/data``): drone car crops of groups
    0-4 for the crop-look cars, the GridSmart plate's asphalt texture. Missing ones are skipped
    (the renderer then draws models and its own asphalt)."""
    _PARTS["root"] = root


def _real_parts():
    """Car bank and road plate, built once per process."""
    if "bank" not in _PARTS:
        root = Path(_PARTS.get("root", ""))
        bank = plate = None
        if root and (root / DRONE_DIR / "images").is_dir():
            from ..sim.drone import CarBank

            bank = CarBank(root / DRONE_DIR)
        if root and (root / GRIDSMART_DIR).is_dir():
            from ..sim.roadplate import asphalt_detail

            plate = asphalt_detail(root / GRIDSMART_DIR)
        _PARTS["bank"], _PARTS["plate"] = bank, plate
    return _PARTS["bank"], _PARTS["plate"]


def _render_one(args: tuple) -> tuple[int, float]:
    root, seed, frames, spacing, allow, masks, background, looks, real = args
    if real and "root" not in _PARTS:
        set_real_data(real)
    t0 = time.perf_counter()
    render_site(Path(root), seed, frames, spacing, allow, masks, background, looks)
    return seed, time.perf_counter() - t0


def render_sites(root: Path, seeds: list[int], frames: int, spacing_s: float, workers: int = 2,
                 allow_reserved: bool = False, label: str = "render", masks: bool = False,
                 background: bool = False, looks: str = "") -> list[Path]:
    """Render (or reuse) every site, ``workers`` processes at a time, with a progress line."""
    from ..io.progress import Progress

    def done(s: int) -> bool:
        return site_complete(site_dir(root, s, frames, spacing_s, looks), masks, background)

    todo = [s for s in seeds if not done(s)]
    if todo:
        prog = Progress(len(todo), f"{label} {len(todo)} sites x {frames} frames")
        real = _PARTS.get("root", "")
        jobs = [(str(root), s, frames, spacing_s, allow_reserved, masks, background, looks, real)
                for s in todo]
        if workers <= 1:
            for j in jobs:
                _render_one(j)
                prog.update()
        else:
            with ProcessPoolExecutor(workers) as ex:
                for _ in ex.map(_render_one, jobs):
                    prog.update()
        prog.close()
    return [site_dir(root, s, frames, spacing_s, looks) for s in seeds]


def load_site(d: Path) -> dict:
    return json.loads((d / "site.json").read_text())


def site_camera(meta: dict):
    from ..geometry.camera import FisheyeCamera

    c = meta["camera"]
    return FisheyeCamera.from_pose(c["K"], c["D"], c["rvec"], c["tvec"], c["width"], c["height"])


# ------------------------------------------------------------------------------ drone photos
def drone_images(root: Path, groups: tuple[int, ...]) -> list[Path]:
    """The photos of the given groups (``<group>_<n>.jpg``), sorted for determinism."""
    out = []
    for p in sorted((root / "images").glob("*.jpg")):
        try:
            g = int(p.stem.split("_")[0])
        except ValueError:
            continue
        if g in groups:
            out.append(p)
    return out


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)
