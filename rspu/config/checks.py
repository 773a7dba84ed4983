"""Checks across keys and sections: what one field's bounds cannot say.

Why: a config that ``check-config`` accepts must run. Each field has the bounds of its meaning
(declared on the field); these are the rules between fields: a minimum not above its maximum, a
morphology kernel a fraction of the frame (``morph_close_px = 100000`` made OpenCV allocate a
terabyte, ``cascade.morph_px = 100000`` hung), ROI polygons with at least three points inside
the image or the scored disc (``polygons_enu = [[]]`` crashed in OpenCV), a raster the
interpreter can allocate, image paths OpenCV can write. Each failure is a ConfigError naming
the key path, the value and the reason.
"""

from __future__ import annotations

import math
from pathlib import Path

from .base import ConfigError
from .schema import Config

# what cv2.imwrite/imread handle in the opencv-python wheels (lower case)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")
KERNEL_FRACTION = 8  # a kernel is at most 1/8 of the frame's shorter side...
KERNEL_FLOOR_PX = 15  # ...or this (the defaults, 3-7 px, fit any frame the schema allows)
RASTER_MAX_CELLS = 2048  # the interpreter's road raster: at most this many cells a side


def kernel_limit_px(width: int, height: int) -> int:
    return max(KERNEL_FLOOR_PX, min(width, height) // KERNEL_FRACTION)


def check(cfg: Config, file: str | None = None) -> None:
    """ConfigError for the first rule ``cfg`` breaks (see the module docstring)."""
    for path, reason in _problems(cfg):
        raise ConfigError(path, reason, file)


def _problems(cfg: Config):
    yield from _pairs(cfg)
    yield from _kernels(cfg)
    yield from _polygons(cfg)
    yield from _interpret(cfg)
    yield from _image_paths(cfg)
    yield from _analytics(cfg)


def _pairs(cfg: Config):
    """(key path of the larger one, its value, smaller path, its value, strict)."""
    d, dc = cfg.detection, cfg.detection.contour
    loc, sh = cfg.localisation, cfg.background.shadow
    t, hold, w = cfg.tracking, cfg.background.hold, cfg.worker
    pairs = [
        ("detection.contour.max_area_m2", dc.max_area_m2, "detection.contour.min_area_m2",
         dc.min_area_m2, True),
        ("detection.max_length_m", d.max_length_m, "detection.max_width_m", d.max_width_m, False),
        ("localisation.h_max_m", loc.h_max_m, "localisation.h_min_m", loc.h_min_m, False),
        ("background.shadow.ratio_max", sh.ratio_max, "background.shadow.ratio_min", sh.ratio_min,
         True),
        ("background.hold.max_length_m", hold.max_length_m, "background.hold.max_width_m",
         hold.max_width_m, False),
        ("tracking.motion.process_noise", t.motion.process_noise,
         "tracking.motion.process_noise_low", t.motion.process_noise_low, False),
        ("tracking.gates.gate_chi2", t.gates.gate_chi2, "tracking.gates.tentative_gate_chi2",
         t.gates.tentative_gate_chi2, False),
        ("tracking.lifecycle.max_lost_stopped_s", t.lifecycle.max_lost_stopped_s,
         "tracking.lifecycle.max_lost_s", t.lifecycle.max_lost_s, False),
        ("worker.hang_timeout_s", w.hang_timeout_s, "worker.heartbeat_timeout_s",
         w.heartbeat_timeout_s, True),
    ]
    for big, bv, small, sv, strict in pairs:
        if bv < sv or (strict and bv == sv):
            rel, op = ("not above", ">") if strict else ("below", ">=")
            hi = "maximum" if "max" in big else "larger"
            lo = "minimum" if "min" in small else "smaller"
            yield big, f"{bv:g} is {rel} {small} = {sv:g}: the {hi} must be {op} the {lo}"


def _kernels(cfg: Config):
    w, h = cfg.camera.width, cfg.camera.height
    lim = kernel_limit_px(w, h)
    bg, det = cfg.background, cfg.detection.contour
    for path, v in (("detection.contour.morph_open_px", det.morph_open_px),
                    ("detection.contour.morph_close_px", det.morph_close_px),
                    ("background.open_px", bg.open_px),
                    ("background.cascade.morph_px", bg.cascade.morph_px),
                    ("background.shadow.texture_win", bg.shadow.texture_win),
                    ("background.shadow.grow_px", bg.shadow.grow_px)):
        if v > lim:
            yield path, (f"{v} px is more than 1/{KERNEL_FRACTION} of the {w}x{h} frame (at most "
                         f"{lim} px): a kernel this size merges the whole scene (and costs "
                         "seconds per frame)")


def _pole_foot(rvec: list[float], tvec: list[float]) -> tuple[float, float]:
    """x, y of the camera centre C = -R^T t (R = Rodrigues(rvec)), pure Python."""
    th = math.sqrt(sum(x * x for x in rvec))
    if th < 1e-12:
        r = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    else:
        kx, ky, kz = (x / th for x in rvec)
        c, s, v = math.cos(th), math.sin(th), 1.0 - math.cos(th)
        r = [[c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s],
             [ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s],
             [kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v]]
    return (-sum(r[i][0] * tvec[i] for i in range(3)), -sum(r[i][1] * tvec[i] for i in range(3)))


def _area(poly: list[list[float]]) -> float:
    return 0.5 * abs(sum(poly[i][0] * poly[(i + 1) % len(poly)][1]
                         - poly[(i + 1) % len(poly)][0] * poly[i][1] for i in range(len(poly))))


def _polygons(cfg: Config):
    cam, roi = cfg.camera, cfg.roi
    for i, poly in enumerate(roi.polygons_px):
        path = f"roi.polygons_px[{i}]"
        if len(poly) < 3:
            yield path, f"a polygon needs at least 3 points [u, v], got {len(poly)}"
            continue
        for j, (u, v) in enumerate(poly):
            if not (0.0 <= u <= cam.width and 0.0 <= v <= cam.height):
                yield f"{path}[{j}]", (f"point ({u:g}, {v:g}) is outside the {cam.width}x"
                                       f"{cam.height} image")
        if _area(poly) <= 0.0:
            yield path, "the points are on one line: the polygon has no area"
    fx, fy = _pole_foot(cam.rvec, cam.tvec)
    for i, poly in enumerate(roi.polygons_enu):
        path = f"roi.polygons_enu[{i}]"
        if len(poly) < 3:
            yield path, f"a polygon needs at least 3 points [x, y], got {len(poly)}"
            continue
        for j, (x, y) in enumerate(poly):
            r = math.hypot(x - fx, y - fy)
            if r > roi.max_range_m + 1e-6:
                yield f"{path}[{j}]", (f"point ({x:g}, {y:g}) is {r:.1f} m from the pole foot "
                                       f"({fx + 0.0:.1f}, {fy + 0.0:.1f}), outside the scored disc "
                                       f"(roi.max_range_m = {roi.max_range_m:g})")
        if _area(poly) <= 0.0:
            yield path, "the points are on one line: the polygon has no area"


def _interpret(cfg: Config):
    it = cfg.interpret
    cells = 2.0 * it.range_m / it.cell_m
    if cells > RASTER_MAX_CELLS:
        yield "interpret.range_m", (f"{it.range_m:g} m at cell_m = {it.cell_m:g} is a raster of "
                                    f"{cells:.0f} cells a side (at most {RASTER_MAX_CELLS}): "
                                    "lower range_m or raise cell_m")
    if it.sun_enu:
        if len(it.sun_enu) != 3:
            yield "interpret.sun_enu", f"expected 3 values (east, north, up), got {len(it.sun_enu)}"
        elif not it.sun_enu[2] > 0.0:
            yield "interpret.sun_enu", ("the sun must be above the horizon (up component > 0), "
                                        f"got {it.sun_enu}")
    for i, lane in enumerate(it.lanes):
        if len(lane) < 2:
            yield f"interpret.lanes[{i}]", ("a lane polyline needs at least 2 points, got "
                                            f"{len(lane)}")
        for j, pt in enumerate(lane):
            if len(pt) != 2:
                yield f"interpret.lanes[{i}][{j}]", f"expected a point [x, y], got {pt}"


def _image_paths(cfg: Config):
    for path, value in (("background.save_path", cfg.background.save_path),
                        ("background.image", cfg.background.image),
                        ("output.preview_path", cfg.output.preview_path),
                        ("roi.png", cfg.roi.png)):
        if value and Path(value).suffix.lower() not in IMAGE_SUFFIXES:
            yield path, (f"{value!r}: {Path(value).suffix or 'no extension'} is not an image "
                         f"format OpenCV reads and writes ({', '.join(IMAGE_SUFFIXES[:4])}, ...)")


def _polygon_problems(path: str, poly: list[list[float]], cfg: Config, *, pixels: bool):
    """Too few points, no area, a point outside the image (pixels) or the scored disc."""
    cam, roi = cfg.camera, cfg.roi
    if len(poly) < 3:
        yield path, f"a polygon needs at least 3 points, got {len(poly)}"
        return
    if pixels:
        for j, (u, v) in enumerate(poly):
            if not (0.0 <= u <= cam.width and 0.0 <= v <= cam.height):
                yield f"{path}[{j}]", (f"point ({u:g}, {v:g}) is outside the {cam.width}x"
                                       f"{cam.height} image")
    else:
        fx, fy = _pole_foot(cam.rvec, cam.tvec)
        for j, (x, y) in enumerate(poly):
            r = math.hypot(x - fx, y - fy)
            if r > roi.max_range_m + 1e-6:
                yield f"{path}[{j}]", (f"point ({x:g}, {y:g}) is {r:.1f} m from the pole foot "
                                       f"({fx + 0.0:.1f}, {fy + 0.0:.1f}), outside the scored disc "
                                       f"(roi.max_range_m = {roi.max_range_m:g}): no vehicle is "
                                       "tracked there")
    if _area(poly) <= 1e-6:
        yield path, "the points are on one line: the polygon has no area"


def _analytics(cfg: Config):
    """[[zones]], [[approaches]], [analytics]: names unique, polygons usable, references exist,
    a count bin that divides an hour (bins line up with the clock: 00, 15, 30, 45)."""
    a = cfg.analytics
    if 3600 % a.bin_s:
        yield "analytics.bin_s", (f"{a.bin_s} s does not divide an hour: count bins must line up "
                                  "with the clock (e.g. 300, 600, 900, 1800, 3600)")
    seen: dict[str, int] = {}
    for i, ap in enumerate(cfg.approaches):
        path = f"approaches[{i}]"
        if ap.name in seen:
            yield f"{path}.name", (f"{ap.name!r} is already the name of approaches[{seen[ap.name]}]"
                                   ": names must be unique (they label counts)")
        seen.setdefault(ap.name, i)
        if not ap.entry:
            yield f"{path}.entry", "missing: an approach needs an entry polygon"
        else:
            yield from _polygon_problems(f"{path}.entry", ap.entry, cfg, pixels=False)
        if not ap.exit:
            yield f"{path}.exit", ("missing: an approach without an exit polygon cannot end a "
                                   "movement (give the polygon where vehicles leave by it)")
        else:
            yield from _polygon_problems(f"{path}.exit", ap.exit, cfg, pixels=False)
    names: dict[str, int] = {}
    for i, z in enumerate(cfg.zones):
        path = f"zones[{i}]"
        if z.name in names:
            yield f"{path}.name", (f"{z.name!r} is already the name of zones[{names[z.name]}]: "
                                   "names must be unique (they label calls and metrics)")
        names.setdefault(z.name, i)
        if bool(z.polygon) == bool(z.polygon_px):
            yield f"{path}.polygon", ("give exactly one of polygon (road plane, m) and "
                                      "polygon_px (image, px)")
        elif z.polygon:
            yield from _polygon_problems(f"{path}.polygon", z.polygon, cfg, pixels=False)
        else:
            yield from _polygon_problems(f"{path}.polygon_px", z.polygon_px, cfg, pixels=True)
        if z.approach and z.approach not in seen:
            yield f"{path}.approach", (f"{z.approach!r} is not an approach (have: "
                                       f"{', '.join(seen) or 'none'})")
        if z.kind == "stopbar" and not z.approach:
            yield f"{path}.approach", ("a stop-bar zone needs its approach (its queue is "
                                       "measured back against the approach's direction)")
