"""A camera config fitted to the dev labels' cars, so that a detector can be judged on the road
plane without a site calibration (issue 24 scored its held-out camera this way): an equidistant
fisheye on the lens disc, its focal length, tilt (two angles) and height chosen so that each
labelled car's VISIBLE near edge (the corners not flagged hidden) is 4.6 m long when it is the
car's side and 1.85 m when it is its end. The hidden far sides are not used: they carry part of
the bodies' lean (tests/data/msight-state-ellsworth-dev/PROVENANCE.md).

    python tools/fit_config_to_labels.py LABELS.json FRAME.jpg --out cam.toml

Yaw and the geo anchor are placeholders (x = image right at the nadir, a nominal latitude):
sizes and distances follow from the labels, bearings and lat/lon do not. A measuring aid that
reads the labels, not the self-calibration (`rspu calibrate auto`), which must not.
"""

from __future__ import annotations

import argparse
import math
import sys

import cv2
import numpy as np
from scipy.optimize import least_squares

from rspu.eval.fisheye_labels import load_labels
from rspu.geometry.camera import FisheyeCamera

CAR_L, CAR_W = 4.6, 1.85


def lens_disc(img: np.ndarray) -> tuple[float, float, float]:
    """Centre and radius (px) of the bright lens disc: an algebraic circle fit to its outline."""
    g = cv2.GaussianBlur(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), (5, 5), 0)
    cs, _ = cv2.findContours((g > 25).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = max(cs, key=cv2.contourArea).reshape(-1, 2).astype(float)
    sol = np.linalg.lstsq(np.c_[2 * pts, np.ones(len(pts))], (pts ** 2).sum(1), rcond=None)[0]
    return float(sol[0]), float(sol[1]), float(math.sqrt(sol[2] + sol[0] ** 2 + sol[1] ** 2))


def camera(p, cx: float, cy: float, w: int, h: int) -> FisheyeCamera:
    """f (px), tilt about the camera's x and y axes (rad), height (m) -> a camera over (0, 0)."""
    f, ax, ay, hc = p
    r = cv2.Rodrigues(np.array([ax, ay, 0.0]))[0] @ np.diag([1.0, -1.0, -1.0])
    return FisheyeCamera.from_pose([[f, 0, cx], [0, f, cy], [0, 0, 1]], [0, 0, 0, 0],
                                   cv2.Rodrigues(r)[0].ravel(), -r @ np.array([0, 0, hc]), w, h)


def visible_edges(ls) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 2, 2) pixel end points of the cars' visible edges, (N,) is-the-side, (N,) weights."""
    edges, side, wts = [], [], []
    for fr in ls.frames:
        for v in fr.vehicles:
            if v.cls != "car" or v.uncertain or v.offroad:
                continue
            vis = [i for i in range(4) if not v.hidden[i]]
            if len(vis) != 2 or (vis[1] - vis[0]) % 2 == 0:
                continue
            c = np.asarray(v.corners, float)
            i, j = vis
            k = (i - 1) % 4 if (i - 1) % 4 not in vis else (i + 1) % 4
            e_px, d_px = np.linalg.norm(c[j] - c[i]), np.linalg.norm(c[k] - c[i])
            edges.append(c[[i, j]])
            side.append(e_px >= d_px)
            wts.append(min(1.0, e_px / 40.0))  # a far car's corners are a few pixels apart
    return np.array(edges), np.array(side), np.array(wts)


def fit(edges, side, wts, cx, cy, rd, w, h):
    def res(p):
        g = camera(p, cx, cy, w, h).pixel_to_ground(edges.reshape(-1, 2))[:, :2]
        g = g.reshape(-1, 2, 2)
        ln = np.linalg.norm(g[:, 1] - g[:, 0], axis=1)
        ln = np.where(np.isfinite(ln) & (ln > 0), ln, 100.0)
        return wts * np.log(ln / np.where(side, CAR_L, CAR_W))

    f0 = rd / (math.pi / 2)
    best = None
    for f in (0.85 * f0, f0, 1.15 * f0):  # the cost has local minima: start from a grid
        for ax in (-0.4, -0.2, 0.0, 0.2, 0.4):
            for ay in (-0.4, -0.2, 0.0, 0.2, 0.4):
                r = least_squares(res, [f, ax, ay, 10.0], loss="soft_l1", f_scale=0.15,
                                  bounds=([0.6 * f0, -1.3, -1.3, 3.0], [1.5 * f0, 1.3, 1.3, 40.0]))
                if best is None or r.cost < best.cost:
                    best = r
    return best.x


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("labels")
    ap.add_argument("frame", help="one frame of the camera (for the lens disc)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    ls = load_labels(args.labels)
    img = cv2.imread(args.frame)
    if img is None:
        print(f"{args.frame}: not an image", file=sys.stderr)
        return 2
    h, w = img.shape[:2]
    cx, cy, rd = lens_disc(img)
    edges, side, wts = visible_edges(ls)
    p = fit(edges, side, wts, cx, cy, rd, w, h)
    cam = camera(p, cx, cy, w, h)
    g = cam.pixel_to_ground(edges.reshape(-1, 2))[:, :2].reshape(-1, 2, 2)
    ln = np.linalg.norm(g[:, 1] - g[:, 0], axis=1)
    q = np.nanpercentile(ln[side], [25, 50, 75])
    nad = cam.world_to_pixel(np.array([[0.0, 0.0, 0.0]]))[0]
    summary = (f"{ls.camera}: {len(edges)} visible car edges; disc ({cx:.1f}, {cy:.1f}) r {rd:.0f} "
               f"px; f {p[0]:.1f} px, tilt {cam.tilt_deg:.1f} deg (nadir px {nad[0]:.0f}, "
               f"{nad[1]:.0f}), height {p[3]:.2f} m; car sides {q[1]:.2f} m (IQR {q[0]:.2f}-{q[2]:.2f})")
    print(summary)
    K, rv, t = cam.K, cam.rvec, cam.t
    with open(args.out, "w") as fh:
        fh.write(f"""# FITTED TO THE DEV LABELS' CARS (tools/fit_config_to_labels.py), a measuring aid:
# {summary}
# Sizes and distances follow from the labels; yaw and lat/lon are placeholders.
[site]
id = "msight-{ls.camera}-labelfit"
latitude = 42.2293
longitude = -83.7390
altitude_m = 250.0

[camera]
model = "fisheye"
width = {w}
height = {h}
K = [[{K[0, 0]:.3f}, 0.0, {K[0, 2]:.3f}], [0.0, {K[1, 1]:.3f}, {K[1, 2]:.3f}], [0.0, 0.0, 1.0]]
D = [0.0, 0.0, 0.0, 0.0]
rvec = [{rv[0]:.8f}, {rv[1]:.8f}, {rv[2]:.8f}]
tvec = [{t[0]:.6f}, {t[1]:.6f}, {t[2]:.6f}]

[roi]
max_range_m = 80.0

[source]
fps = 5.0
""")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
