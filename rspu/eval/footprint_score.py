"""Detections against hand-labelled fisheye footprints: recall and precision on the road plane
(within 1 m and 3 m, per band of distance from the pole) and in the image (within N px of the
labelled centre, or inside the labelled footprint), so a poor calibration cannot hide how good
the detector itself is. Matching is one-to-one (Hungarian) per frame and per criterion.

Don't-care labels (``offroad``, and ``uncertain`` ones when asked): a detection matched to one
is neither a true nor a false positive; missing one is no false negative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..geometry.camera import FisheyeCamera
from .fisheye_labels import LabelFrame, centre_px, inside
from .tracking import assign_pairs

BANDS_M = (0.0, 15.0, 30.0, 45.0, 60.0, math.inf)


def band_names(edges=BANDS_M) -> list[str]:
    return [f"{a:g}-{b:g}" if math.isfinite(b) else f">{a:g}" for a, b in zip(edges, edges[1:])]


@dataclass
class FrameDets:
    """One frame's detections (or tracks): ground ENU metres and their image pixels."""

    xy: np.ndarray  # (M, 2)
    uv: np.ndarray  # (M, 2)
    cls: list[str] = field(default_factory=list)


@dataclass
class LabelArrays:
    ids: list[str]
    uv: np.ndarray  # (N, 2) footprint centre in pixels
    xy: np.ndarray  # (N, 2) footprint centre on the road (NaN where a corner misses the road)
    corners: list[np.ndarray]
    cls: list[str]
    care: np.ndarray  # (N,) bool: scored (not don't-care)


# typical footprint (length, width) per class, m: the far side of a label placed from its
# visible near edge (``centre="near-edge"``); a truck's length varies too much to assume
CLASS_DIMS_M = {"car": (4.6, 1.85), "van": (5.2, 2.0), "truck": (None, 2.5), "bus": (12.0, 2.55)}


def near_edge_centre(g: np.ndarray, pole: np.ndarray, cls: str) -> np.ndarray | None:
    """The footprint centre on the road from a label's near edge (its two corners nearest the
    pole foot: the contact line the camera sees, the far two being behind the body) and the
    class's width (or length, when the near edge is the vehicle's end), away from the camera.
    None when the two nearest corners are not one edge or the needed dimension is unknown."""
    if not np.isfinite(g).all():
        return None
    near = sorted(int(k) for k in np.argsort(np.linalg.norm(g - pole, axis=1))[:2])
    if (near[1] - near[0]) % 2 == 0:
        return None
    i, j = near
    far = [k for k in range(4) if k not in near]
    a, b = g[i], g[j]
    edge = float(np.linalg.norm(b - a))
    k = (i - 1) % 4 if (i - 1) % 4 in far else (i + 1) % 4  # i's neighbour on the far side
    depth_lab = float(np.linalg.norm(g[k] - a))
    length, width = CLASS_DIMS_M[cls]
    depth = width if edge >= depth_lab else length
    if depth is None or edge < 1e-6:
        return None
    n = np.array([-(b - a)[1], (b - a)[0]]) / edge
    if np.dot(g[far].mean(0) - (a + b) / 2, n) < 0:
        n = -n
    return (a + b) / 2 + n * depth / 2


def label_arrays(fr: LabelFrame, cam: FisheyeCamera, uncertain_dont_care: bool = False,
                 centre: str = "corners") -> LabelArrays:
    """The labels of a frame as arrays. The ground centre is the mean of the corners' ground
    points (the rectangle's centre on the road, unlike the image centre under a fisheye); with
    ``centre="near-edge"`` it is placed from the near edge (the two corners nearest the pole
    foot through ``cam``) and the class's width (:func:`near_edge_centre`), and its image point
    is that centre projected: a label's hidden far side is an estimate that tends to carry part
    of the body's lean."""
    vs = fr.vehicles
    cs = [np.asarray(v.corners, float) for v in vs]
    uv = np.array([centre_px(c) for c in cs]).reshape(-1, 2)
    if cs:
        g = cam.pixel_to_ground(np.concatenate(cs))[:, :2].reshape(len(cs), 4, 2)
        xy = g.mean(axis=1)
        if centre == "near-edge":
            for k, v in enumerate(vs):
                c = near_edge_centre(g[k], cam.pole_foot, v.cls)
                if c is not None:
                    xy[k] = c
                    uv[k] = cam.world_to_pixel(np.array([[c[0], c[1], 0.0]]))[0]
    else:
        xy = np.zeros((0, 2))
    care = np.array([not (v.offroad or (uncertain_dont_care and v.uncertain)) for v in vs], bool)
    return LabelArrays([v.id for v in vs], uv, xy, cs, [v.cls for v in vs], care)


@dataclass
class Criterion:
    """A matching rule: ``kind`` "m" (ground distance), "px" (image distance) or "in" (the
    detection's image point inside the labelled footprint)."""

    name: str
    kind: str
    gate: float


DEFAULT_CRITERIA = (Criterion("1 m", "m", 1.0), Criterion("3 m", "m", 3.0),
                    Criterion("10 px", "px", 10.0), Criterion("in footprint", "in", 0.0))


def match_frame(lab: LabelArrays, det: FrameDets, crit: Criterion) -> list[tuple[int, int]]:
    """One-to-one pairs (label index, detection index) under ``crit``, nearest first."""
    n, m = len(lab.ids), len(det.xy)
    if n == 0 or m == 0:
        return []
    if crit.kind == "m":
        d = np.linalg.norm(lab.xy[:, None, :] - det.xy[None, :, :], axis=2)
        ok = np.isfinite(d) & (d <= crit.gate)
    else:
        d = np.linalg.norm(lab.uv[:, None, :] - det.uv[None, :, :], axis=2)
        if crit.kind == "px":
            ok = np.isfinite(d) & (d <= crit.gate)
        else:
            ok = np.array([[bool(np.isfinite(det.uv[j]).all()) and inside(lab.corners[i], det.uv[j])
                            for j in range(m)] for i in range(n)], bool).reshape(n, m)
    return assign_pairs(np.where(ok, d, 0.0), ok)


@dataclass
class Tally:
    """Counts per band: labels, matched labels (by the label's band), detections and matched
    detections (by the detection's own band), and per class."""

    edges: tuple = BANDS_M
    labels: np.ndarray = None  # type: ignore[assignment]
    lab_tp: np.ndarray = None  # type: ignore[assignment]
    dets: np.ndarray = None  # type: ignore[assignment]
    det_tp: np.ndarray = None  # type: ignore[assignment]
    cls_n: dict = field(default_factory=dict)
    cls_tp: dict = field(default_factory=dict)
    errors_m: list = field(default_factory=list)

    def __post_init__(self) -> None:
        k = len(self.edges) - 1
        for a in ("labels", "lab_tp", "dets", "det_tp"):
            setattr(self, a, np.zeros(k, int))

    def band(self, r: np.ndarray) -> np.ndarray:
        """Band index of each range; NaN (no ground point) goes to the last band."""
        r = np.where(np.isfinite(r), r, np.inf)
        return np.clip(np.searchsorted(np.asarray(self.edges), r, side="right") - 1, 0,
                       len(self.edges) - 2)

    def add(self, lab: LabelArrays, det: FrameDets, pairs: list[tuple[int, int]],
            pole: np.ndarray, det_dont_care: np.ndarray | None = None) -> None:
        """``det_dont_care``: detections that count nowhere unless they found a scored label
        (outside the labelled disc, in a parking lot)."""
        lr = np.linalg.norm(lab.xy - pole, axis=1) if len(lab.ids) else np.zeros(0)
        dr = np.linalg.norm(det.xy - pole, axis=1) if len(det.xy) else np.zeros(0)
        lb, db = self.band(lr), self.band(dr)
        matched_l = {i: j for i, j in pairs}
        dont_care_dets = {j for i, j in pairs if not lab.care[i]}
        for i in range(len(lab.ids)):
            if not lab.care[i]:
                continue
            self.labels[lb[i]] += 1
            c = lab.cls[i]
            self.cls_n[c] = self.cls_n.get(c, 0) + 1
            if i in matched_l:
                self.lab_tp[lb[i]] += 1
                self.cls_tp[c] = self.cls_tp.get(c, 0) + 1
                j = matched_l[i]
                self.errors_m.append(float(np.linalg.norm(lab.xy[i] - det.xy[j])))
        tp_dets = {j for i, j in pairs if lab.care[i]}
        for j in range(len(det.xy)):
            if j in dont_care_dets or (j not in tp_dets and det_dont_care is not None
                                       and det_dont_care[j]):
                continue
            self.dets[db[j]] += 1
            if j in tp_dets:
                self.det_tp[db[j]] += 1

    def summary(self, upto_m: float | None = None) -> dict:
        """Recall/precision over all bands, or over the bands ending at or before ``upto_m``."""
        k = len(self.edges) - 1
        sel = np.ones(k, bool) if upto_m is None else np.array(
            [self.edges[i + 1] <= upto_m for i in range(k)])
        return _rp(int(self.labels[sel].sum()), int(self.lab_tp[sel].sum()),
                   int(self.dets[sel].sum()), int(self.det_tp[sel].sum()))

    def as_dict(self) -> dict:
        names = band_names(self.edges)
        e = np.asarray(self.errors_m)
        return {"all": self.summary(), "within_60m": self.summary(60.0),
                "bands": {names[i]: _rp(int(self.labels[i]), int(self.lab_tp[i]),
                                        int(self.dets[i]), int(self.det_tp[i]))
                          for i in range(len(names))},
                "class_recall": {c: {"labels": n, "found": self.cls_tp.get(c, 0),
                                     "recall": _ratio(self.cls_tp.get(c, 0), n)}
                                 for c, n in sorted(self.cls_n.items())},
                "error_m_median": round(float(np.median(e)), 3) if len(e) else None}


def _ratio(a: int, b: int) -> float | None:
    return round(a / b, 3) if b else None


def _rp(n_lab: int, tp_l: int, n_det: int, tp_d: int) -> dict:
    return {"labels": n_lab, "found": tp_l, "detections": n_det, "true": tp_d,
            "recall": _ratio(tp_l, n_lab), "precision": _ratio(tp_d, n_det)}


@dataclass
class FrameMatch:
    """What one frame's scoring paired, for drawing."""

    image: str
    labels: LabelArrays
    dets: FrameDets
    pairs: dict  # criterion name -> list of (label, detection) pairs
    det_dont_care: np.ndarray | None = None


class FootprintScore:
    """Accumulates frames; ``result()`` is every number as a dict, ``table()`` as text."""

    def __init__(self, cam: FisheyeCamera, criteria=DEFAULT_CRITERIA,
                 uncertain_dont_care: bool = False, centre: str = "corners") -> None:
        self.cam = cam
        self.centre = centre
        self.pole = cam.pole_foot
        self.criteria = list(criteria)
        self.uncertain_dont_care = uncertain_dont_care
        self.tallies = {c.name: Tally() for c in self.criteria}
        self.frames = 0

    def add(self, fr: LabelFrame, det: FrameDets, det_dont_care: np.ndarray | None = None
            ) -> FrameMatch:
        lab = label_arrays(fr, self.cam, self.uncertain_dont_care, self.centre)
        pairs = {}
        for c in self.criteria:
            p = match_frame(lab, det, c)
            self.tallies[c.name].add(lab, det, p, self.pole, det_dont_care)
            pairs[c.name] = p
        self.frames += 1
        return FrameMatch(fr.image, lab, det, pairs, det_dont_care)

    def result(self) -> dict:
        return {"frames": self.frames,
                "criteria": {c.name: {"kind": c.kind, "gate": c.gate,
                                      **self.tallies[c.name].as_dict()} for c in self.criteria}}


def format_score(res: dict, title: str = "") -> str:
    """The table a person reads: per criterion, all / within 60 m / per band, R and P."""
    def f(x):
        return "  -  " if x is None else f"{x:5.2f}"

    crits = res["criteria"]
    first = next(iter(crits.values()))
    bands = list(first["bands"])
    cols = ["all", "<=60 m"] + [b + " m" for b in bands]
    lines = []
    if title:
        lines.append(title)
    lines.append(f"{res['frames']} frames; labelled vehicles (scored) per band: "
                 + ", ".join(f"{b} m {first['bands'][b]['labels']}" for b in bands)
                 + f"; all {first['all']['labels']}")
    lines.append(f"{'match':<13}" + "".join(f"{c:>13}" for c in cols) + "   (recall/precision)")
    for name, t in crits.items():
        cells = [t["all"], t["within_60m"]] + [t["bands"][b] for b in bands]
        lines.append(f"{name:<13}" + "".join(f"  {f(c['recall'])}/{f(c['precision'])}"
                                             for c in cells))
    t3 = crits.get("3 m")
    if t3 and t3["class_recall"]:
        lines.append("recall within 3 m per class: " + ", ".join(
            f"{c} {f(v['recall']).strip()} ({v['found']}/{v['labels']})"
            for c, v in t3["class_recall"].items()))
    return "\n".join(lines)


def combine(results: list[dict]) -> dict:
    """Sum the counts of several :meth:`FootprintScore.result` dicts (e.g. one per camera) into
    one result of the same shape: the overall table is counts added, not rates averaged."""
    if not results:
        raise ValueError("no results")
    out = {"frames": sum(r["frames"] for r in results), "criteria": {}}
    for name, first in results[0]["criteria"].items():
        rs = [r["criteria"][name] for r in results if name in r["criteria"]]

        def add(key):
            cells = [r[key] if key in ("all", "within_60m") else None for r in rs]
            return _sum_rp(cells)

        bands = {b: _sum_rp([r["bands"][b] for r in rs]) for b in first["bands"]}
        cls: dict = {}
        for r in rs:
            for c, v in r["class_recall"].items():
                n, f = cls.get(c, (0, 0))
                cls[c] = (n + v["labels"], f + v["found"])
        out["criteria"][name] = {
            "kind": first["kind"], "gate": first["gate"], "all": add("all"),
            "within_60m": add("within_60m"), "bands": bands,
            "class_recall": {c: {"labels": n, "found": f, "recall": _ratio(f, n)}
                             for c, (n, f) in sorted(cls.items())},
            "error_m_median": None}
    return out


def _sum_rp(cells: list[dict]) -> dict:
    return _rp(sum(c["labels"] for c in cells), sum(c["found"] for c in cells),
               sum(c["detections"] for c in cells), sum(c["true"] for c in cells))
