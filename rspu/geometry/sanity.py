"""Is the camera physically possible? What ``[camera]`` implies about the pole and the picture.

Why: every number of a camera 10 km above the road, of ``fx = 1e-9``, of a camera looking at the
sky or of distortion coefficients that fold the lens back on itself passes its own bounds, and
such a config ran without complaint and published no tracks (or all within 4 m of the pole).
These checks look at what the geometry implies, each against a range a real roadside fisheye
has, and name the key, the value and the check that failed. ``--force`` (check-config, run,
replay) turns them into warnings for someone who knows better.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import Config
from .camera import FisheyeCamera

HEIGHT_M = (2.0, 50.0)  # camera centre above the road: what a pole or a mast can be
MAX_TILT_DEG = 75.0  # optical axis from straight down: beyond this it looks past the road
FOCAL_FACTOR = 10.0  # fx within this factor of what the image size and the lens allow
MAX_ASPECT = 2.0  # fy / fx (and its inverse)
LENS_RATIO = 3.0  # r(theta) / (f theta) at the disc's edge: orthographic 0.64 .. stereographic 1.27
MIN_DISC_IMAGE_FRACTION = 0.02  # the scored disc's picture covers at least this much of the image
MIN_DISC_VISIBLE = 0.25  # ... and at least this much of the disc lands inside the image
SCORED_DISC_M = 60.0  # the disc the checks look at: roi.max_range_m, at most this


def camera_problems(cfg: Config) -> list[tuple[str, str]]:
    """(key path, what is wrong and the value) for every check ``cfg.camera`` fails."""
    cam = FisheyeCamera.from_config(cfg.camera)
    c = cfg.camera
    out: list[tuple[str, str]] = []
    h = cam.height_m
    if not HEIGHT_M[0] <= h <= HEIGHT_M[1]:
        out.append(("camera.tvec", f"the camera centre is {h:.1f} m above the road; a pole-"
                    f"mounted camera is {HEIGHT_M[0]:g}-{HEIGHT_M[1]:g} m up (check tvec, and "
                    "that rvec/tvec are world -> camera)"))
    tilt = cam.tilt_deg
    if tilt > MAX_TILT_DEG:
        where = "at the sky" if tilt > 90.0 else "at the horizon"
        out.append(("camera.rvec", f"the optical axis is {tilt:.1f} deg from straight down: the "
                    f"camera looks {where}, not at the road (a roadside fisheye looks down, "
                    f"<= {MAX_TILT_DEG:g} deg)"))
    fx, fy = c.K[0][0], c.K[1][1]
    expected = _expected_focal(cam)
    if not expected / FOCAL_FACTOR <= fx <= expected * FOCAL_FACTOR:
        out.append(("camera.K", f"fx = {fx:.4g} px, but a fisheye whose 180 deg image circle "
                    f"just fits the {c.width}x{c.height} image has fx ~ {expected:.4g} px "
                    f"(accepted: {expected / FOCAL_FACTOR:.3g}-{expected * FOCAL_FACTOR:.3g})"))
    if not 1.0 / MAX_ASPECT <= fy / fx <= MAX_ASPECT:
        out.append(("camera.K", f"fy / fx = {fy / fx:.3g}: pixels {MAX_ASPECT:g}x taller than "
                    "wide (or wider) are not a camera's"))
    need = _disc_theta_max(cam, cfg)
    if need is not None and cam.theta_max < need:
        out.append(("camera.D", f"r(theta) stops increasing at {math.degrees(cam.theta_max):.1f} "
                    f"deg, but the scored disc is seen up to {math.degrees(need):.1f} deg from "
                    f"the axis: the distortion coefficients {list(c.D)} fold the lens back on "
                    "itself"))
    else:
        ref = min(need or math.pi / 2, math.pi / 2)
        ratio = float(cam.theta_d(np.array([ref]))[0]) / ref if ref > 1e-6 else 1.0
        if not 1.0 / LENS_RATIO <= ratio <= LENS_RATIO:
            out.append(("camera.D", f"the lens maps a ray {math.degrees(ref):.0f} deg off the "
                        f"axis {ratio:.3g}x as far out as an equidistant fisheye (real lenses: "
                        f"{1 / LENS_RATIO:.2g}-{LENS_RATIO:g}x): distortion coefficients "
                        f"{list(c.D)} are not a lens"))
    if not out:  # what the picture looks like only means something for a plausible camera
        out += _disc_in_image(cam, cfg)
    return out


def _expected_focal(cam: FisheyeCamera) -> float:
    """fx of an equidistant fisheye whose 90-degree ray lands on the edge of the shorter image
    side (the distortion is judged on its own)."""
    return min(cam.width, cam.height) / math.pi


SPOKES = 48


def _disc_points(cam: FisheyeCamera, cfg: Config, rings: int = 12,
                 spokes: int = SPOKES) -> np.ndarray:
    """The pole foot, then rings of road points out to the scored radius (equal areas)."""
    r = min(cfg.roi.max_range_m, SCORED_DISC_M)
    pf = cam.pole_foot
    rr = np.sqrt(np.linspace(0.0, 1.0, rings + 1)[1:]) * r  # equal-area rings
    aa = np.linspace(0.0, 2 * np.pi, spokes, endpoint=False)
    A, R = np.meshgrid(aa, rr)  # ring by ring: the last ``spokes`` points are the outline
    pts = np.stack([pf[0] + R.ravel() * np.cos(A.ravel()), pf[1] + R.ravel() * np.sin(A.ravel()),
                    np.zeros(R.size)], axis=1)
    return np.vstack([[pf[0], pf[1], 0.0], pts])


def _disc_theta_max(cam: FisheyeCamera, cfg: Config) -> float | None:
    pc = _disc_points(cam, cfg) @ cam.R.T + cam.t
    theta = np.arctan2(np.hypot(pc[:, 0], pc[:, 1]), pc[:, 2])
    return float(theta.max()) if len(theta) else None


def _disc_in_image(cam: FisheyeCamera, cfg: Config) -> list[tuple[str, str]]:
    pts = _disc_points(cam, cfg)
    uv = cam.world_to_pixel(pts)
    inside = (np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width)
              & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height))
    r = min(cfg.roi.max_range_m, SCORED_DISC_M)
    out: list[tuple[str, str]] = []
    if not inside[0]:
        out.append(("camera", f"the road point below the camera (pole foot) projects to "
                    f"({uv[0, 0]:.0f}, {uv[0, 1]:.0f}), outside the {cam.width}x{cam.height} "
                    "image: K, rvec or tvec are wrong"))
    frac_visible = float(inside[1:].mean())
    if frac_visible < MIN_DISC_VISIBLE:
        out.append(("camera", f"only {100 * frac_visible:.0f} % of the road within {r:g} m of the "
                    f"pole lands in the image (at least {100 * MIN_DISC_VISIBLE:.0f} %): K or D "
                    "make the picture far too large"))
    edge = uv[-SPOKES:]  # the outer ring: the disc's outline in the image
    if np.isfinite(edge).all():
        x, y = np.clip(edge[:, 0], 0, cam.width), np.clip(edge[:, 1], 0, cam.height)
        area = 0.5 * abs(float(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))))
        frac = area / (cam.width * cam.height)
        if frac < MIN_DISC_IMAGE_FRACTION:
            out.append(("camera", f"the road within {r:g} m of the pole covers {100 * frac:.2g} % "
                        f"of the image (at least {100 * MIN_DISC_IMAGE_FRACTION:g} %): vehicles "
                        "would be a pixel or two (is fx or the height far too small or large?)"))
    return out


FORCE_HELP = ("run even if [camera] fails the physical checks (camera 2-50 m above the road, "
              "optical axis at the ground, fx near what the image size allows, r(theta) "
              "increasing over the scored disc, the disc covering a sane part of the image); "
              "they are printed as warnings instead (default: off, a failed check is exit 2)")


FORCE_CHECK_HELP = ("report the [camera] physical checks (see `rspu run --help`, --force) as "
                    "warnings and exit 0 if nothing else is wrong (default: off, a failed check "
                    "is exit 2, as `rspu run` and `rspu replay` would refuse the config)")


def check_camera(cfg: Config, file: str | None = None, force: bool = False) -> list[str]:
    """ConfigError (exit 2) for the first check ``cfg.camera`` fails; with ``force`` the
    problems are returned as warning lines instead."""
    from ..config import ConfigError

    problems = camera_problems(cfg)
    if problems and not force:
        path, why = problems[0]
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ConfigError(path, f"{why}{more}; --force runs it anyway", file)
    return [f"{path}: {why}" for path, why in problems]
