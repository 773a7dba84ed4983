"""Hand-made labels of real fisheye frames: every on-road vehicle's footprint as seen.

A label file (``rspu.fisheye-labels/1``, one per camera) lists frames by image name; each vehicle
has the four ground-contact corners of its body's rectangle in image pixels, in order around it
(``hidden[i]``: corner i is behind the body, its position an estimate), a class, ``uncertain``
(the labeller is not sure of the footprint or that it is a vehicle) and ``offroad`` (a vehicle
that is not on a carriageway, e.g. in a parking lot: don't-care, neither found nor missed).
``same_as`` names the same vehicle in another camera's labels at the same moment (ids are
``CAMERA/FRAME/N``), for a multi-camera calibration's agreement. Pixels only: the labels do not
depend on any calibration, so a better calibration re-scores them unchanged.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import msgspec
import numpy as np
from msgspec import Struct, field

from .inputs import EvalError

FORMAT = "rspu.fisheye-labels/1"
CLASSES = ("car", "van", "truck", "bus")


class LabelVehicle(Struct, forbid_unknown_fields=True):
    id: str
    cls: Literal["car", "van", "truck", "bus"] = field(name="class")
    corners: list[list[float]] = field(default_factory=list)  # 4 x [u, v], around the body
    hidden: list[bool] = field(default_factory=lambda: [False] * 4)
    uncertain: bool = False
    offroad: bool = False
    same_as: list[str] = field(default_factory=list)
    note: str = ""


class LabelFrame(Struct, forbid_unknown_fields=True):
    image: str
    vehicles: list[LabelVehicle]
    timestamp: str = ""


class LabelSet(Struct, forbid_unknown_fields=True):
    format: str
    camera: str
    image_size: list[int]  # [width, height]
    frames: list[LabelFrame]
    source: str = ""
    licence: str = ""
    provenance: str = ""
    on_road: str = ""  # what the labeller counted as on-road
    # [cx, cy, r] px: vehicles are labelled only inside this disc; detections outside it are
    # don't-care (the far rim, where a car is a few pixels, is not labelled)
    scored_disc: list[float] = field(default_factory=list)
    # image polygons [[u, v], ...] where detections are don't-care (parking lots, driveways)
    ignore_regions: list[list[list[float]]] = field(default_factory=list)
    nadir_px_estimate: list[float] = field(default_factory=list)  # where verticals converge

    def dont_care_px(self, uv: np.ndarray) -> np.ndarray:
        """(M,) bool: image points outside the scored disc or inside an ignore region."""
        uv = np.asarray(uv, float).reshape(-1, 2)
        out = ~np.isfinite(uv).all(axis=1)
        if len(self.scored_disc) == 3:
            cx, cy, r = self.scored_disc
            out |= np.hypot(uv[:, 0] - cx, uv[:, 1] - cy) > r
        for poly in self.ignore_regions:
            pg = np.asarray(poly, float)
            out |= np.array([bool(np.isfinite(q).all()) and inside(pg, q) for q in uv], bool)
        return out


def load_labels(path: str | Path) -> LabelSet:
    """Read and check a label file; EvalError names the file, the vehicle and what is wrong."""
    try:
        ls = msgspec.json.decode(Path(path).read_bytes(), type=LabelSet)
    except OSError as e:
        raise EvalError(f"{path}: cannot read labels ({e.strerror or e})") from None
    except (msgspec.ValidationError, msgspec.DecodeError) as e:
        raise EvalError(f"{path}: not an {FORMAT} label file ({e})") from None
    if ls.format != FORMAT:
        raise EvalError(f"{path}: format {ls.format!r}, expected {FORMAT!r}")
    if len(ls.image_size) != 2 or min(ls.image_size) <= 0:
        raise EvalError(f"{path}: image_size must be [width, height]")
    if ls.scored_disc and (len(ls.scored_disc) != 3 or not ls.scored_disc[2] > 0):
        raise EvalError(f"{path}: scored_disc must be [cx, cy, r] with r > 0")
    for k, poly in enumerate(ls.ignore_regions):
        if len(poly) < 3 or any(len(q) != 2 for q in poly):
            raise EvalError(f"{path}: ignore_regions[{k}]: a polygon of >= 3 [u, v] points")
    seen_img, seen_id = set(), set()
    w, h = ls.image_size
    for fr in ls.frames:
        if fr.image in seen_img:
            raise EvalError(f"{path}: frame {fr.image} is listed twice")
        seen_img.add(fr.image)
        for v in fr.vehicles:
            where = f"{path}: {fr.image}: vehicle {v.id}"
            if v.id in seen_id:
                raise EvalError(f"{where}: id used twice")
            seen_id.add(v.id)
            c = np.asarray(v.corners, float)
            if c.shape != (4, 2) or not np.isfinite(c).all():
                raise EvalError(f"{where}: corners must be 4 finite [u, v] pairs")
            if len(v.hidden) != 4:
                raise EvalError(f"{where}: hidden must have 4 flags, one per corner")
            if (c[:, 0] < -0.5).any() or (c[:, 0] > w).any() or (c[:, 1] < -0.5).any() \
                    or (c[:, 1] > h).any():
                raise EvalError(f"{where}: a corner is outside the {w}x{h} image")
            if polygon_area(c) < 1.0:
                raise EvalError(f"{where}: the corners enclose no area (order them around the "
                                "body)")
    return ls


def polygon_area(c: np.ndarray) -> float:
    x, y = c[:, 0], c[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def centre_px(c: np.ndarray) -> np.ndarray:
    """The footprint centre in the image: where the diagonals cross (the mean if they do not)."""
    p0, p1, p2, p3 = (np.asarray(q, float) for q in c)
    d1, d2 = p2 - p0, p3 - p1
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-9:
        return np.asarray(c, float).mean(0)
    s = ((p1[0] - p0[0]) * d2[1] - (p1[1] - p0[1]) * d2[0]) / den
    if not 0.0 <= s <= 1.0:
        return np.asarray(c, float).mean(0)
    return p0 + s * d1


def inside(c: np.ndarray, uv: np.ndarray) -> bool:
    """Is pixel ``uv`` inside the quadrilateral ``c``?"""
    import cv2

    return cv2.pointPolygonTest(np.asarray(c, np.float32).reshape(-1, 1, 2),
                                (float(uv[0]), float(uv[1])), False) >= 0
