"""``rspu calibrate``: camera pose from GCPs, fisheye intrinsics from checkerboards, overlay check.

  rspu calibrate pose --config site.toml --gcps points.csv [--write | --out NEW.toml]
  rspu calibrate intrinsics --images DIR --board 9x6 --square 0.04 [--config site.toml --write]
  rspu calibrate check --config site.toml --image frame.png --out overlay.png [--gcps points.csv]
  rspu calibrate auto SOURCE --out site.toml [--pole LAT,LON] [--bearing DEG] [--force]
  rspu calibrate auto SOURCE --out site.toml --map-point U,V=LAT,LON --map-point U,V=LAT,LON
  rspu calibrate anchor --config site.toml --map-point U,V=LAT,LON ... (--out NEW.toml | --write)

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
from ..io.argtypes import bounded, clip_seconds, positive


def _latlon(s: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r}: expected LAT,LON in degrees") from None
    if not (-90 <= a <= 90 and -180 <= b <= 180):
        raise argparse.ArgumentTypeError(f"{s!r}: latitude must be in -90..90, longitude in -180..180")
    return a, b


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="{auto,anchor,refine,pose,intrinsics,check}")
    fmt = {"formatter_class": parser.formatter_class}
    sub.required = True
    p = sub.add_parser("auto", **fmt, help="a whole site config from the camera's own video",
                       description="Self-calibration from traffic: the lens disc and a fisheye "
                       "model, tilt from straight vehicle tracks, height from car footprints and "
                       "lane widths; writes a complete site config with the uncertainties in its "
                       "comments. No GCPs, no checkerboard.")
    p.add_argument("source", help="a video file, a folder of frames or an rtsp:// URL")
    p.add_argument("--out", required=True, help="site TOML to write (never overwritten without --force)")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.add_argument("--pole", type=_latlon, default=None, metavar="LAT,LON",
                   help="WGS84 of the road under the camera (from any map); without it the "
                        "config has a local frame at 0, 0 and says so")
    p.add_argument("--bearing", type=bounded(float, -360.0, 360.0), default=None, metavar="DEG",
                   help="compass bearing (deg clockwise from north) the top of the image faces; "
                        "without it the image's up direction is taken as north")
    p.add_argument("--altitude", type=bounded(float, -500.0, 9000.0), default=0.0,
                   help="[site] altitude_m (m)")
    p.add_argument("--site-id", default="", help="[site] id (default: the --out file name)")
    p.add_argument("--fov", type=bounded(float, 120.0, 250.0), default=None,
                   help="the lens' field of view at the disc edge, deg (default 186)")
    p.add_argument("--intrinsics", default=None, metavar="SITE.toml",
                   help="take the lens (K, D) from this config, e.g. written by `calibrate "
                        "intrinsics` from checkerboards, instead of fitting it")
    p.add_argument("--max-frames", type=bounded(int, 50, 100_000), default=None,
                   help="frames read by the vehicle pass (a longer clip is sampled evenly; 1200)")
    p.add_argument("--seconds", type=clip_seconds, default=None,
                   help="use only the first N seconds (an RTSP stream is read this long; 600)")
    p.add_argument("--no-parallel", action="store_true",
                   help="do not assume straight tracks of one road axis are parallel (curved "
                        "roads, roundabouts)")
    p.add_argument("--with", dest="with_", action="append", default=[], metavar="OTHER.toml",
                   help="a calibrated camera of the same site whose view overlaps (repeatable): "
                        "its [source] is read too, and this camera's pose is refined from the "
                        "vehicles both see, in the first one's frame (its [site] origin); the "
                        "agreement is printed in metres")
    p.add_argument("--json", help="also write the estimate as JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _map_point_arguments(p, required=False)
    p.set_defaults(func=_auto)

    p = sub.add_parser("anchor", **fmt, help="geo anchor and north of a calibrated site from "
                       "road points read off a map", description="Fit the pole foot's lat/lon "
                       "and north of --config's camera to two or more road points seen in a "
                       "frame whose lat/lon were read off any map (rspu.calib.anchor); prints "
                       "each point's residual and the anchor's uncertainty. Without --out or "
                       "--write nothing is written.")
    p.add_argument("--config", required=True, help="the calibrated site TOML (calibrate auto)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--out", help="write the anchored config here (never over an existing file "
                                 "without --force)")
    g.add_argument("--write", action="store_true", help="update --config in place")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.add_argument("--height-sigma", type=bounded(float, 0.0, 50.0, strict=True), default=None,
                   metavar="PCT", help="the calibration's height uncertainty, %% (default: from "
                   "the config's comments as calibrate auto writes them, else 2)")
    p.add_argument("--map-points", metavar="CSV", help="more points from a file in the GCP "
                   "format u,v,lat,lon[,alt_m][,name] (the same file draws them: calibrate "
                   "check --gcps)")
    p.add_argument("--json", help="also write the fit (per point) as JSON here")
    _map_point_arguments(p, required=False)
    p.set_defaults(func=_anchor)

    p = sub.add_parser("refine", **fmt, help="has the camera moved? the traffic's estimate "
                       "against the site config", description="Run the self-calibration on a "
                       "recorded clip of a configured site with its lens, and compare the tilt "
                       "and height with [camera]: a drift beyond the estimate's uncertainty is "
                       "reported (exit 1). The running unit checks itself the same way from its live "
                       "tracks ([calibration] drift_check: rspu_calibration_drift, one log line "
                       "'camera moved').")
    p.add_argument("source", help="a clip of the site (video file, frame folder)")
    p.add_argument("--config", required=True, help="the site config the camera runs with")
    p.add_argument("--max-frames", type=bounded(int, 50, 100_000), default=None,
                   help="frames read by the vehicle pass (1200)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_refine)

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
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--image", help="a frame from the camera (same size as [camera])")
    src.add_argument("--source", help="a clip (video, frame folder): the contour path runs over "
                     "its first --frames frames and the last one is drawn with the vehicles' "
                     "footprints (length x width) as this calibration puts them on the road")
    p.add_argument("--frames", type=bounded(int, 1, 100_000), default=150,
                   help="--source: frames to run before drawing (150)")
    p.add_argument("--out", required=True,
                   help="overlay image to write (.png, .jpg, ...: by the extension)")
    p.add_argument("--gcps", help="CSV u,v,lat,lon[,alt_m][,name] to show")
    p.add_argument("--range-m", type=bounded(float, 0.0, 1000.0, strict=True), default=None,
                   help="grid radius around the pole foot (default: [roi] max_range_m, at most 60)")
    p.add_argument("--step-m", type=bounded(float, 0.5, 100.0), default=5.0, help="grid spacing (m; 5)")
    p.set_defaults(func=_check)


def _map_point_arguments(p: argparse.ArgumentParser, required: bool) -> None:
    from ..calib import anchor

    p.add_argument("--map-point", action="append", default=[], type=anchor.parse_map_point,
                   required=required, metavar="U,V=LAT,LON", dest="map_point",
                   help="a road point seen at pixel U,V whose WGS84 LAT,LON was read off a map "
                        "(two or more, >= 10 m apart): the pole's lat/lon and north are fitted "
                        "to them" + ("" if required else " (instead of --pole/--bearing)"))
    p.add_argument("--pixel-sigma", type=bounded(float, 0.0, 100.0), default=anchor.DEFAULT_SIGMA_PX,
                   help="--map-point: the clicks' error, px")
    p.add_argument("--map-sigma", type=bounded(float, 0.0, 100.0), default=anchor.DEFAULT_SIGMA_MAP_M,
                   help="--map-point: the map's error, m")
    p.add_argument("--rescale", action="store_true",
                   help="--map-point: take the height from the points' spacing (default: keep "
                        "the calibration's and report the spacing as a check)")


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


# ---------------------------------------------------------------------------- auto
def _auto(args: argparse.Namespace) -> int:
    from ..calib import auto
    from ..io.outputs import OutputError
    from ..offline.selfcal import run as auto_run

    out = Path(args.out)
    if out.exists() and not args.force:
        raise OutputError("--out", out, "already exists; calibrate auto never replaces a config "
                          "without --force")
    if args.map_point and (args.pole is not None or args.bearing is not None or args.with_):
        raise ValueError("--map-point: give the anchor either as --map-point points or as "
                         "--pole/--bearing (or --with), not both")
    if len(args.map_point) == 1:
        raise ValueError("--map-point: need at least two points (got 1): the bearing comes from "
                         "the line between them")
    plan = OutputPlan()
    if "://" not in args.source or args.source.startswith("file://"):
        plan.read(args.source.removeprefix("file://"), "SOURCE")
    plan.read(args.intrinsics, "--intrinsics")
    plan.write(args.out, "--out", formats=(".toml",)).write(args.json, "--json").check()
    intr = None
    if args.intrinsics:
        ic = config.load(args.intrinsics, site=False).camera
        intr = (np.asarray(ic.K, float), np.asarray(ic.D, float))
    res = auto_run(args.source, fov_deg=args.fov or auto.DEFAULT_FOV_DEG,
                   max_frames=args.max_frames or auto.DEFAULT_MAX_FRAMES,
                   seconds=args.seconds or 0.0, parallel=not args.no_parallel,
                   progress=not args.quiet, intrinsics=intr)
    est = res.estimate
    if args.pole is None and not args.with_ and not args.map_point:
        est.warnings.append("no --pole: latitude/longitude are a local frame at 0, 0 (relative "
                            "positions only)")
    if args.bearing is None and not args.with_ and not args.map_point:
        est.warnings.append("no --bearing: north is the image's up direction, not true north")
    sid = args.site_id or auto.site_id_from(out.stem)
    pole, bearing, extra, north_from = args.pole, args.bearing, [], "given with --bearing"
    if args.with_:
        est, pole, bearing, extra = _with_others(args, res)
        north_from = f"the site frame of {args.with_[0]}"
    refused = None
    if args.map_point:
        from ..calib.anchor import AnchorError

        try:
            est, pole, bearing, extra, north_from = _auto_anchor(args, est)
        except AnchorError as e:  # keep the run: written unanchored, said so, exit 2
            refused = e
            est.warnings.append(f"the --map-point anchor was refused ({e}): latitude/longitude "
                                "are a local frame at 0, 0 and north is the image's up direction")
    text = auto.site_toml(est, args.source, sid, res.fps, pole, bearing, args.altitude,
                          extra_comments=extra, north_from=north_from)
    for line in auto.summary_lines(est):
        print(line)
    for w in est.warnings:
        print(f"warning: {w}", file=sys.stderr)
    write_text_atomic(out, text)
    config.load(out, site=False)  # what the rest of rspu will read
    if args.json:
        cam = est.camera(bearing or 0.0)
        write_text_atomic(args.json, json.dumps({
            "height_m": est.height_m, "tilt_deg": est.tilt_deg, "f_px": est.f_px,
            "K": est.K.tolist(), "D": est.D.tolist(), "rvec": cam.rvec.tolist(),
            "tvec": cam.t.tolist(), "sigma": est.sigma,
            "position_sigma_m": {str(k): v for k, v in est.position_sigma.items()},
            "stats": {k: v for k, v in est.stats.items()}, "seconds": res.seconds,
            "disc": {"cx": res.disc.cx, "cy": res.disc.cy, "radius": res.disc.radius}}, indent=1))
    t = res.seconds
    print(f"took {t['total']:.0f} s ({res.observations.frames_used} frames: vehicles "
          f"{t['vehicles']:.0f} s, estimate {t['estimate']:.0f} s)")
    print(f"wrote {out} (check it: rspu check-config {out}; draw it: rspu calibrate check "
          f"--config {out} --source {args.source} --out check.png)")
    if refused is not None:
        print(f"rspu calibrate auto: {refused}; {out} was written WITHOUT the anchor (a local "
              f"frame): fix the points and run `rspu calibrate anchor --config {out} "
              "--map-point ... --write`", file=sys.stderr)
        return 2
    return 0


def _auto_anchor(args: argparse.Namespace, est):
    """--map-point on calibrate auto: the pole and bearing fitted to the points
    (rspu.calib.anchor); returns (estimate, pole, bearing, comment lines, how)."""
    import dataclasses

    from ..calib import anchor

    hs = float(est.sigma.get("height_m", float("nan"))) / est.height_m
    an = anchor.fit_anchor(args.map_point, est.camera(0.0), sigma_px=args.pixel_sigma,
                           sigma_map_m=args.map_sigma, altitude_m=args.altitude,
                           height_sigma=hs if np.isfinite(hs) and hs > 0 else
                           anchor.DEFAULT_HEIGHT_SIGMA, rescale=args.rescale,
                           disc=anchor.Disc(est.disc.cx, est.disc.cy, est.disc.radius))
    for line in anchor.point_table(an) + anchor.summary_lines(an):
        print(line)
    if an.rescale:
        est = dataclasses.replace(est, height_m=est.height_m * an.scale_applied)
    est.warnings.extend(an.warnings)
    return (est, (an.lat, an.lon), an.bearing_deg,
            ["anchor: " + x for x in anchor.summary_lines(an)], anchor.how_text(an))


def _with_others(args: argparse.Namespace, res):
    """Refine this camera's pose against the --with cameras (held fixed) from shared vehicles;
    returns (estimate in the site's axes, pole lat/lon, bearing, comment lines)."""
    import math

    import msgspec

    from ..calib import multicam
    from ..calib.observe import folder_epoch, frame_source
    from ..offline.selfcal import collect
    from ..calib.selfcal import Estimate
    from ..geometry.camera import FisheyeCamera
    from ..geometry.geo import LocalFrame

    est = res.estimate
    cfgs = [config.load(p, site=False) for p in args.with_]
    ref = LocalFrame.from_site(cfgs[0].site)
    e_new = folder_epoch(args.source)
    cams, placed = [], {}
    for path, cfg in zip(args.with_, cfgs):
        src = cfg.source.url
        if not src:
            raise ValueError(f"{path}: [source] url is empty: its clip is needed to pair vehicles")
        it, n, _ = frame_source(src, max_frames=args.max_frames or 1200, seconds=args.seconds or 0.0)
        c2 = msgspec.structs.replace(cfg, interpret=msgspec.structs.replace(cfg.interpret,
                                                                            enabled=False))
        print(f"reading {src} ({path}) for the vehicles both cameras see")
        obs = collect(it, c2, total=n)
        cam = FisheyeCamera.from_config(cfg.camera)
        e0 = folder_epoch(src)
        t0 = (e0 - e_new) if (e0 is not None and e_new is not None) else 0.0
        foot = cam.pole_foot
        # its camera with the world shifted to its pole foot: the local frame CamData expects
        R = cam.R
        local = Estimate(cam.K, cam.D, R, cam.height_m, cam.width, cam.height, est.disc, 0.0)
        name = Path(path).stem
        d = multicam.cam_data(name, obs, local, t0)
        e, nn, _ = ref.to_enu(cfg.site.latitude, cfg.site.longitude, cfg.site.altitude_m)
        placed[name] = np.r_[0.0, 0.0, math.log(cam.height_m), e + foot[0], nn + foot[1], 0.0]
        cams.append(d)
    me = multicam.cam_data("this", res.observations, est, 0.0)
    cams = cams + [me]
    P0 = multicam.initial_poses(cams, placed_at=placed)
    frozen = set(placed)
    t_mid = float(np.median(me.t))
    held = multicam.adjust(cams, P0, t_split=t_mid, frozen=frozen, log=lambda *_: None)
    fit = multicam.adjust(cams, held.params, frozen=frozen, log=lambda *_: None)
    lines = []
    for k, v in held.agreement.items():
        if "this" in k:
            lines.append(f"agreement with {k.replace('this', '').strip('-')}: median "
                         f"{v['median_m']:.2f} m, p90 {v['p90_m']:.2f} m over {v['pairs_m']} paired "
                         "positions (held-out second half of the clip)")
    for k, v in fit.agreement.items():
        if "this" in k:
            lines.append(f"agreement with {k.replace('this', '').strip('-')} (all frames, "
                         f"in-sample): median {v['median_m']:.2f} m, p90 {v['p90_m']:.2f} m")
    for line in lines:
        print(line)
    p = fit.params["this"]
    cam = me.camera(p)
    lat, lon, _ = ref.to_wgs84(float(p[3]), float(p[4]), 0.0)
    h = math.exp(p[2])
    # in the site's axes with the origin at this pole foot: R absorbs the site yaw
    new = Estimate(est.K, est.D, cam.R, h, est.width, est.height, est.disc, est.fov_deg,
                   est.sigma, est.position_sigma, est.stats, est.warnings)
    new.warnings = [w for w in new.warnings if "--pole" not in w and "--bearing" not in w]
    return new, (lat, lon), 0.0, [f"pose refined against {', '.join(args.with_)} "
                                  "(rspu.calib.multicam)"] + lines


# ---------------------------------------------------------------------------- anchor
def _anchor(args: argparse.Namespace) -> int:
    from ..calib import anchor
    from ..calib.pose import yaw_deg
    from ..calib.tomledit import set_table_keys
    from ..geometry.camera import FisheyeCamera
    from ..io.outputs import OutputError

    dest = Path(args.out) if args.out else (Path(args.config) if args.write else None)
    if args.out and dest.exists() and not args.force:
        raise OutputError("--out", dest, "already exists; calibrate anchor never replaces a "
                          "file without --force (or --write to update --config in place)")
    (OutputPlan().read(args.config, "--config").read(args.map_points, "--map-points")
     .write(args.out, "--out", formats=(".toml",)).write(args.json, "--json").check())
    cfg = config.load(args.config, site=False)
    points = list(args.map_point)
    if args.map_points:
        from ..calib.gcp import read_gcps

        g = read_gcps(args.map_points, cfg.site)
        points += [anchor.MapPoint(float(u), float(v), float(la), float(lo), n,
                                   f"--map-points {args.map_points}")
                   for (u, v), la, lo, n in zip(g.uv, g.lat, g.lon, g.names)]
    text = Path(args.config).read_text()
    if dest is not None and (keys := anchor.enu_geometry(cfg)):
        raise ValueError(f"{args.config}: {', '.join(keys)} hold road-plane geometry of the "
                         "present frame, which anchoring turns and moves: anchor first, then "
                         "draw them (or remove them and redraw)")
    hs = args.height_sigma / 100 if args.height_sigma else anchor.height_sigma_from_comments(text)
    cam = FisheyeCamera.from_config(cfg.camera)
    an = anchor.fit_anchor(points, cam, sigma_px=args.pixel_sigma,
                           sigma_map_m=args.map_sigma, altitude_m=cfg.site.altitude_m,
                           height_sigma=hs or anchor.DEFAULT_HEIGHT_SIGMA, rescale=args.rescale,
                           disc=anchor.disc_from_comments(text))
    for line in anchor.point_table(an) + anchor.summary_lines(an):
        print(line)
    for w in an.warnings:
        print(f"warning: {w}", file=sys.stderr)
    new = anchor.anchored_camera(cam, an)
    print(f"camera: height {new.height_m:.2f} m, tilt {new.tilt_deg:.2f} deg, image +u faces "
          f"{yaw_deg(new):.2f} deg")
    if args.json:
        write_text_atomic(args.json, json.dumps(anchor.as_json(an), indent=1))
    if dest is None:
        print("nothing written (give --out NEW.toml or --write)")
        return 0
    lines = anchor.summary_lines(an) + [f"warning: {w}" for w in an.warnings]
    new_text = anchor.retext_header(text, [f"by rspu calibrate anchor from {len(an.points)} "
                                           "points: " + " ".join(f"{p.u:g},{p.v:g}={p.lat:.8f},{p.lon:.8f}"
                                                      for p in points)] + lines)
    new_text = set_table_keys(new_text, "site", {"latitude": an.lat, "longitude": an.lon})
    new_text = set_table_keys(new_text, "camera", {"rvec": [float(x) for x in new.rvec],
                                                   "tvec": [float(x) for x in new.t]})
    config.from_dict(tomllib.loads(new_text), str(dest))  # refuse to write what rspu won't read
    write_text_atomic(dest, new_text)
    config.load(dest, site=False)
    print(f"wrote {dest}")
    return 0


def _refine(args: argparse.Namespace) -> int:
    from ..calib import auto
    from ..calib.selfcal import drift
    from ..geometry.camera import FisheyeCamera
    from ..offline.selfcal import run as auto_run

    cfg = config.load(args.config, site=False)
    OutputPlan().read(args.config, "--config").read(args.source, "SOURCE").check()
    cam = FisheyeCamera.from_config(cfg.camera)
    res = auto_run(args.source, max_frames=args.max_frames or auto.DEFAULT_MAX_FRAMES,
                   progress=not args.quiet, intrinsics=(cam.K, cam.D))
    d = drift(res.estimate, cam)
    print(f"tilt: configured {d['tilt_cfg_deg']:.2f} deg, from the traffic {d['tilt_now_deg']:.2f} "
          f"deg (drift {d['tilt_drift_deg']:+.2f}, limit {d['tilt_limit_deg']:.2f})")
    print(f"height: configured {d['height_cfg_m']:.2f} m, from the traffic {d['height_now_m']:.2f} m "
          f"(drift {d['height_drift_m']:+.2f}, limit {d['height_limit_m']:.2f})")
    if d["moved"]:
        print(f"camera moved: the traffic's estimate is beyond its uncertainty; re-run "
              f"`rspu calibrate auto` (or `calibrate pose`) for {args.config}")
        return 1
    print("camera where the config says (within the estimate's uncertainty)")
    return 0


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
def _last_frame_footprints(cfg, source: str, n: int):
    """Run the contour path over the first ``n`` frames; (last frame, its footprints)."""
    import msgspec

    from ..calib.observe import frame_source
    from ..pipeline import Pipeline

    cfg = msgspec.structs.replace(cfg, interpret=msgspec.structs.replace(cfg.interpret,
                                                                         enabled=False))
    it, _, fps = frame_source(source, seconds=0.0)
    pipe = Pipeline(cfg)
    img, dets = None, []
    for k, (t, frame) in enumerate(it):
        if k >= n:
            break
        dets = pipe.process(frame, k, int(t * 1e9), t=t).detections
        img = frame
    return img, list(dets)


def _check(args: argparse.Namespace) -> int:
    import cv2

    from ..calib.gcp import read_gcps
    from ..calib.overlay import draw_overlay
    from ..calib.pose import yaw_deg
    from ..geometry.camera import FisheyeCamera

    cfg = config.load(args.config, site=False)
    (OutputPlan().read(args.config, "--config").read(args.image, "--image")
     .read(args.source, "--source")
     .read(args.gcps, "--gcps").write(args.out, "--out", image=True).check())
    cam = FisheyeCamera.from_config(cfg.camera)
    dets = None
    if args.source:
        img, dets = _last_frame_footprints(cfg, args.source, args.frames)
    else:
        img = cv2.imread(args.image, cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"{args.image or args.source}: cannot read a frame")
    if (img.shape[1], img.shape[0]) != (cam.width, cam.height):
        raise ValueError(f"{args.image}: {img.shape[1]}x{img.shape[0]} but [camera] is "
                         f"{cam.width}x{cam.height}")
    gcps = read_gcps(args.gcps, cfg.site) if args.gcps else None
    rng = args.range_m if args.range_m else min(cfg.roi.max_range_m, 60.0)
    out, s = draw_overlay(img, cam, rng, cfg.roi, gcps, max_range_m=cfg.roi.max_range_m,
                          step_m=args.step_m)
    if dets is not None:
        from ..calib.overlay import draw_footprints

        draw_footprints(out, cam, dets)
        cars = [d for d in dets if d.height <= 1.8 and 3.0 <= d.length <= 6.0]
        if cars:
            print(f"footprints: {len(dets)} in the last frame; cars' median "
                  f"{float(np.median([d.length for d in cars])):.2f} x "
                  f"{float(np.median([d.width for d in cars])):.2f} m (expect ~4.5 x 1.8)")
        else:
            print(f"footprints: {len(dets)} in the last frame, none car-sized")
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
    print(f"grid every {args.step_m:g} m to {rng:.0f} m from the pole foot (labels every 10 m); ROI: {s['roi']}")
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
