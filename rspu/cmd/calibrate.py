"""``rspu calibrate``: camera pose from GCPs, fisheye intrinsics from checkerboards, overlay check.

  rspu calibrate pose --config site.toml --gcps points.csv [--write | --out NEW.toml]
  rspu calibrate intrinsics --images DIR --board 9x6 --square 0.04 [--config site.toml --write]
  rspu calibrate check --config site.toml --image frame.png --out overlay.png [--gcps points.csv]

Conventions: world = local ENU metres, origin on the road surface under the camera ([site]), z up;
x_cam = R x_world + t (OpenCV). Yaw = heading of the camera x axis (image +u) projected on the
ground, degrees clockwise from north. Problems with the inputs (too few / collinear GCPs, bad CSV,
no usable checkerboard views) exit 2 with a message.
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path

import msgspec
import numpy as np

from .. import config
from ..io.images import write_image_atomic, write_text_atomic
from ..io.outputs import OutputPlan
from ..io.argtypes import bounded, positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="{pose,intrinsics,check}")
    fmt = {"formatter_class": parser.formatter_class}
    sub.required = True
    p = sub.add_parser("pose", **fmt, help="camera rvec/tvec from ground control points (CSV)",
                       description="Estimate [camera] rvec/tvec from GCPs: CSV u,v,lat,lon[,alt_m]"
                       "[,name] with a header row; alt_m missing = [site] altitude_m.")
    p.add_argument("--config", required=True, help="site TOML (intrinsics K, D and [site] are used)")
    p.add_argument("--gcps", required=True, help="CSV u,v,lat,lon[,alt_m][,name]")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--write", action="store_true", help="update [camera] rvec/tvec in --config in place")
    g.add_argument("--out", help="write the updated config text to this file instead (a new "
                                 "file gets the usual 0666 & ~umask mode, an existing one keeps "
                                 "its own)")
    p.add_argument("--sigma-px", type=bounded(float, 0.0, 100.0, strict=True), default=1.0,
                   help="expected pixel noise of the GCP clicks (px; the floor of the noise "
                        "estimate)")
    p.add_argument("--outlier-k", type=bounded(float, 0.0, 100.0, strict=True), default=None,
                   help="studentised leave-one-out threshold in sigmas (default 3.72: p=0.001)")
    p.add_argument("--json", help="also write the result (per point and pose) as JSON here")
    p.set_defaults(func=_pose)

    p = sub.add_parser("intrinsics", **fmt, help="fisheye K, D from checkerboard photos",
                       description="cv2.fisheye.calibrate from photos of a checkerboard with "
                       "COLSxROWS inner corners.")
    p.add_argument("--images", required=True, help="directory of checkerboard photos")
    p.add_argument("--board", required=True, help="inner corners COLSxROWS, e.g. 9x6")
    p.add_argument("--square", required=True, type=positive, help="square size in metres")
    p.add_argument("--config", help="site TOML to update with --write")
    p.add_argument("--write", action="store_true", help="write K, D into [camera] of --config in place")
    p.set_defaults(func=_intrinsics)

    p = sub.add_parser("check", **fmt, help="draw the ENU grid, ROI and GCPs over a frame",
                       description="Draw the road-plane grid (every 5 m), the ROI and, with "
                       "--gcps, the ground control points over a camera frame, to see at a glance "
                       "whether [camera] is right.")
    p.add_argument("--config", required=True,
                   help="site TOML whose [camera] (K, D, rvec, tvec) and [roi] are drawn")
    p.add_argument("--image", required=True, help="a frame from the camera (same size as [camera])")
    p.add_argument("--out", required=True,
                   help="overlay image to write (.png, .jpg, ...: by the extension)")
    p.add_argument("--gcps", help="CSV u,v,lat,lon[,alt_m][,name] to show")
    p.add_argument("--range-m", type=bounded(float, 0.0, 1000.0, strict=True), default=None,
                   help="grid radius around the pole foot (default: [roi] max_range_m, at most 60)")
    p.set_defaults(func=_check)


def main(args: argparse.Namespace) -> int:
    from ..calib.gcp import GcpError

    try:
        return int(args.func(args) or 0)
    except (GcpError, ValueError, FileNotFoundError) as e:
        print(f"rspu calibrate {args.action}: {e}", file=sys.stderr)
        return 2


# ---------------------------------------------------------------------------- helpers
def _write_text(path: Path, text: str) -> None:
    """Atomic replace so a crash never leaves a half-written site file; the file keeps its
    permission bits, a new one gets the umask's (never a 0600 left by a temporary file)."""
    from ..io.atomic import write_bytes_atomic

    write_bytes_atomic(path, text.encode())


def update_camera_keys(src: str | Path, values: dict, out: str | Path | None = None) -> config.Config:
    """Set [camera] keys in the TOML text of ``src`` (in place, or into ``out``) and validate."""
    from ..calib.tomledit import set_table_keys

    src = Path(src)
    text = src.read_text()
    new = set_table_keys(text, "camera", values)
    try:
        cfg = config.from_dict(tomllib.loads(new), str(out or src))
    except tomllib.TOMLDecodeError as e:  # should not happen; do not write a broken file
        raise ValueError(f"internal error: edited TOML does not parse ({e}); nothing written") from None
    cam = msgspec.structs.asdict(cfg.camera)
    for k, v in values.items():
        got = np.asarray(cam[k], float)
        if not np.allclose(got, np.asarray(v, float), rtol=0, atol=1e-12):
            raise ValueError(f"internal error: camera.{k} did not round-trip; nothing written")
    _write_text(Path(out) if out else src, new)
    config.load(out or src, site=False)  # what the rest of rspu will read
    return cfg


# ---------------------------------------------------------------------------- pose
def _pose(args: argparse.Namespace) -> int:
    from ..calib.gcp import read_gcps
    from ..calib.pose import CHI2_2DOF_P001, ground_uncertainty, site_checks, solve_pose, yaw_deg
    from ..geometry.geo import LocalFrame

    cfg = config.load(args.config, site=False)
    (OutputPlan().read(args.config, "--config").read(args.gcps, "--gcps")
     .write(args.out, "--out").write(args.json, "--json").check())
    g = read_gcps(args.gcps, cfg.site)
    c = cfg.camera
    gcp_pixel_check(g, c)  # before fitting: a point no camera pose can explain
    res = solve_pose(c.K, c.D, g.enu, g.uv, c.width, c.height, names=g.names,
                     sigma_px=args.sigma_px,
                     outlier_k=args.outlier_k if args.outlier_k is not None else CHI2_2DOF_P001)
    cam = res.camera
    w = max(4, max(len(n) for n in g.names))
    print(f"{len(g)} GCPs, {int(res.inlier.sum())} inliers; noise sigma {res.sigma_px:.2f} px, "
          f"outlier test: leave-one-out residual > {res.outlier_k:.2f} sigma (studentised)")
    hdr = (f"{'name':<{w}} {'u':>8} {'v':>8} {'u_proj':>9} {'v_proj':>9} {'err_px':>7} "
           f"{'loo_px':>7} {'loo_sig':>7} {'ground_m':>8}  status")
    print(hdr)
    print("-" * len(hdr))
    for i, n in enumerate(g.names):
        st = "inlier" if res.inlier[i] else "OUTLIER"
        print(f"{n:<{w}} {g.uv[i, 0]:8.2f} {g.uv[i, 1]:8.2f} {res.reproj[i, 0]:9.2f} "
              f"{res.reproj[i, 1]:9.2f} {res.err_px[i]:7.2f} {res.loo_px[i]:7.2f} "
              f"{res.loo_stat[i]:7.2f} {res.ground_err_m[i]:8.2f}  {st}")
    gi = res.ground_err_m[res.inlier]
    print(f"RMS reprojection error (inliers): {res.rms_px:.3f} px; ground error (inliers): "
          f"mean {np.nanmean(gi):.3f} m, max {np.nanmax(gi):.3f} m")
    if res.outliers:
        print("OUTLIERS (excluded from the fit): " + ", ".join(res.outliers))
    foot = cam.pole_foot
    print(f"camera height {cam.height_m:.3f} m above the origin, tilt {cam.tilt_deg:.3f} deg, "
          f"yaw {yaw_deg(cam):.3f} deg (image +u axis heading, clockwise from north)")
    print(f"pole foot offset from the origin: E {foot[0]:+.3f} m, N {foot[1]:+.3f} m "
          f"({float(np.hypot(*foot)):.3f} m)")
    unc = ground_uncertainty(res)
    if unc:
        print("pose uncertainty -> ground error (1 sigma RMS, road points around the pole): "
              + ", ".join(f"{r:.0f} m: {e:.2f} m" for r, e in unc.items())
              + " (add GCPs farther out to shrink it)")
    rv, tv = [float(x) for x in cam.rvec], [float(x) for x in cam.t]
    print("[camera]")
    print(f"rvec = {rv!r}")
    print(f"tvec = {tv!r}")
    frame = LocalFrame.from_site(cfg.site)
    for wmsg in res.warnings:
        if not wmsg.startswith("outliers excluded"):
            print(f"warning: {wmsg}", file=sys.stderr)
    for msg in site_checks(res, frame):
        print(f"origin check: {msg}")
    if args.json:
        write_text_atomic(args.json, json.dumps({
            "rvec": rv, "tvec": tv, "height_m": cam.height_m, "tilt_deg": cam.tilt_deg,
            "yaw_deg": yaw_deg(cam), "pole_foot_enu": [float(x) for x in foot],
            "rms_px": res.rms_px, "sigma_px": res.sigma_px, "outliers": res.outliers,
            "ground_sigma_m": {str(k): v for k, v in unc.items()},
            "points": [{"name": n, "u": float(g.uv[i, 0]), "v": float(g.uv[i, 1]),
                        "enu": [float(x) for x in g.enu[i]],
                        "u_proj": float(res.reproj[i, 0]), "v_proj": float(res.reproj[i, 1]),
                        "err_px": float(res.err_px[i]), "loo_px": float(res.loo_px[i]),
                        "ground_err_m": float(res.ground_err_m[i]), "inlier": bool(res.inlier[i])}
                       for i, n in enumerate(g.names)]}, indent=1))
    if args.write or args.out:
        dest = args.out or args.config
        update_camera_keys(args.config, {"rvec": rv, "tvec": tv}, args.out)
        print(f"wrote [camera] rvec/tvec to {dest}")
    return 0


def gcp_pixel_check(g, c) -> None:
    """GcpError naming every GCP whose pixel is outside the [camera] image or outside the lens'
    image circle (no ray of K, D reaches it: behind the lens), before the fit: with every point
    outside SciPy said "Residuals are not finite in the initial point"; with two of six, a
    camera 0.001 m high was fitted and then refused."""
    from ..calib.gcp import GcpError
    from ..geometry.camera import FisheyeCamera

    cam = FisheyeCamera.from_pose(c.K, c.D, [0.0, 0.0, 0.0], [0.0, 0.0, 10.0], c.width, c.height)
    outside, behind = [], []
    edge = 1.0  # px: a click on the border pixel (centres 0..W-1, its edge at -0.5) is inside
    for n, (u, v) in zip(g.names, g.uv):
        if not (-edge <= u <= c.width + edge and -edge <= v <= c.height + edge):
            outside.append(f"{n} ({u:g}, {v:g})")
        elif not np.isfinite(cam.pixel_to_ray(np.array([[u, v]]))).all():
            behind.append(f"{n} ({u:g}, {v:g})")
    msgs = []
    if outside:
        msgs.append(f"{len(outside)} of {len(g)} GCPs are outside the {c.width}x{c.height} image: "
                    + ", ".join(outside))
    if behind:
        msgs.append(f"{len(behind)} of {len(g)} GCPs are outside the lens' image circle (no ray "
                    "of [camera] K, D reaches them: behind the lens): " + ", ".join(behind))
    if msgs:
        raise GcpError("; ".join(msgs) + " (check the u,v columns, the image size and that the "
                       "clicks were made on this camera's full-size frames)")


# ---------------------------------------------------------------------------- intrinsics
def _parse_board(s: str) -> tuple[int, int]:
    try:
        a, b = s.lower().split("x")
        cols, rows = int(a), int(b)
    except ValueError:
        raise ValueError(f"--board {s!r}: expected COLSxROWS inner corners, e.g. 9x6") from None
    if cols < 2 or rows < 2:
        raise ValueError("--board: need at least 2x2 inner corners")
    return cols, rows


def _intrinsics(args: argparse.Namespace) -> int:
    from ..calib.intrinsics import calibrate_images, list_images

    cols, rows = _parse_board(args.board)
    if args.square <= 0:
        raise ValueError("--square must be > 0 (metres)")
    if args.write and not args.config:
        raise ValueError("--write needs --config")
    paths = list_images(args.images)
    if not paths:
        raise ValueError(f"{args.images}: no images (.png/.jpg/.bmp/.tif)")
    r = calibrate_images(paths, cols, rows, args.square)
    print(f"{len(paths)} images: {len(r.used)} used, {len(r.not_found)} board not found, "
          f"{len(r.rejected)} rejected")
    if r.not_found:
        print("  board not found: " + ", ".join(r.not_found))
    for n, why in r.rejected.items():
        print(f"  rejected {n}: {why}")
    for n, e in r.per_view_rms.items():
        held = r.held_out_rms.get(n)
        print(f"  {n}: {e:.3f} px" + (f" (held out: {held:.3f} px)" if held is not None else ""))
    print(f"RMS reprojection error: {r.rms_px:.4f} px (image {r.image_size[0]}x{r.image_size[1]})")
    K = [[float(r.K[0, 0]), 0.0, float(r.K[0, 2])], [0.0, float(r.K[1, 1]), float(r.K[1, 2])],
         [0.0, 0.0, 1.0]]
    D = [float(x) for x in r.D]
    print("[camera]")
    print(f"width = {r.image_size[0]}")
    print(f"height = {r.image_size[1]}")
    print(f"K = {K!r}")
    print(f"D = {D!r}")
    if len(r.used) < 6:
        print(f"warning: only {len(r.used)} views; 8-15 spread over the image are recommended",
              file=sys.stderr)
    if args.write:
        cfg = config.load(args.config, site=False)
        vals: dict = {"K": K, "D": D}
        if (cfg.camera.width, cfg.camera.height) != r.image_size:
            print(f"note: [camera] size {cfg.camera.width}x{cfg.camera.height} differs from the "
                  f"photos'; writing width/height too", file=sys.stderr)
            vals.update(width=r.image_size[0], height=r.image_size[1])
        update_camera_keys(args.config, vals)
        print(f"wrote [camera] K/D to {args.config} (re-run `calibrate pose`: the pose depends on them)")
    return 0


# ---------------------------------------------------------------------------- check
def _check(args: argparse.Namespace) -> int:
    import cv2

    from ..calib.gcp import read_gcps
    from ..calib.overlay import draw_overlay
    from ..calib.pose import yaw_deg
    from ..geometry.camera import FisheyeCamera

    cfg = config.load(args.config, site=False)
    (OutputPlan().read(args.config, "--config").read(args.image, "--image")
     .read(args.gcps, "--gcps").write(args.out, "--out", image=True).check())
    cam = FisheyeCamera.from_config(cfg.camera)
    img = cv2.imread(args.image, cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"{args.image}: cannot read image")
    if (img.shape[1], img.shape[0]) != (cam.width, cam.height):
        raise ValueError(f"{args.image}: {img.shape[1]}x{img.shape[0]} but [camera] is "
                         f"{cam.width}x{cam.height}")
    gcps = read_gcps(args.gcps, cfg.site) if args.gcps else None
    rng = args.range_m if args.range_m else min(cfg.roi.max_range_m, 60.0)
    out, s = draw_overlay(img, cam, rng, cfg.roi, gcps, max_range_m=cfg.roi.max_range_m)
    if cfg.zones or cfg.approaches:  # the installer checks the drawn zones on the same picture
        from ..analytics.draw import draw_layout
        from ..analytics.layout import Layout

        out = draw_layout(out, cam, Layout.from_config(cfg))
        print(f"zones: {len(cfg.approaches)} approaches (entries cyan, exits violet), "
              f"{len(cfg.zones)} zones (green)")
    write_image_atomic(args.out, out)
    foot = cam.pole_foot
    print(f"camera: height {cam.height_m:.2f} m, tilt {cam.tilt_deg:.2f} deg, yaw "
          f"{yaw_deg(cam):.2f} deg, pole foot E {foot[0]:+.2f} N {foot[1]:+.2f} m")
    print(f"grid every 5 m to {rng:.0f} m from the pole foot (labels every 10 m); ROI: {s['roi']}")
    if "roi_png_error" in s:
        print(f"warning: {s['roi_png_error']}", file=sys.stderr)
    if gcps is not None:
        e = s["gcp_err_px"]
        vals = [v for v in e.values() if np.isfinite(v)]
        if vals:
            worst = max((k for k in e if np.isfinite(e[k])), key=lambda k: e[k])
            print(f"GCPs: {len(vals)}/{len(e)} visible, reprojection RMS "
                  f"{float(np.sqrt(np.mean(np.square(vals)))):.2f} px, worst {worst} {e[worst]:.2f} px")
        else:
            print(f"GCPs: none of {len(e)} project into the image")
    print(f"wrote {args.out}")
    return 0
