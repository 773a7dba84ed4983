"""Run a detection path over real fisheye frames and score it against hand-made footprint labels
(:mod:`rspu.eval.fisheye_labels`): the learned detector frame by frame, or the whole core
(background model, contour path, tracker) over the frame sequence, scoring the tracks it
reports on the labelled frames (the contour path needs the video history before them).

Pictures: one PNG per labelled frame with the labels (green; yellow = uncertain), the
detections (red), the 3 m matches (white lines), the missed labels (magenta) and the range
rings of the scoring bands, so a person sees what the numbers mean.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from pathlib import Path

import cv2
import numpy as np

from ..config import Config
from ..geometry.camera import FisheyeCamera
from .fisheye_labels import LabelSet
from .footprint_score import BANDS_M, FootprintScore, FrameDets, FrameMatch
from .inputs import EvalError, load_tracks

GREEN, YELLOW, RED = (60, 210, 60), (0, 220, 255), (40, 40, 235)
WHITE, MAGENTA, GREY = (255, 255, 255), (220, 60, 220), (150, 150, 150)


def labelled_paths(paths: list[Path], labels: LabelSet, where: str) -> list[tuple[Path, int]]:
    """The input images the labels name, with their labels' frame index; EvalError when a
    labelled frame is not among the inputs (scoring without it would count its vehicles
    nowhere)."""
    by_name = {p.name: p for p in paths}
    out, missing = [], []
    for k, fr in enumerate(labels.frames):
        if fr.image in by_name:
            out.append((by_name[fr.image], k))
        else:
            missing.append(fr.image)
    if missing:
        raise EvalError(f"{where}: {len(missing)} labelled frame(s) are not among the input "
                        f"images (first: {missing[0]}); pass the camera's frame folder")
    return out


def _dets_from_xy(cam: FisheyeCamera, xy: np.ndarray, cls: list[str]) -> FrameDets:
    xy = np.asarray(xy, float).reshape(-1, 2)
    uv = cam.world_to_pixel(np.c_[xy, np.zeros(len(xy))]) if len(xy) else np.zeros((0, 2))
    return FrameDets(xy, uv, cls)


def score_learned(cam: FisheyeCamera, detector, images: list[tuple[Path, int]],
                  labels: LabelSet, score: FootprintScore,
                  on_frame: Callable[[Path, np.ndarray, FrameMatch, list], None] | None = None,
                  every: list[Path] | None = None,
                  progress: Callable[[], None] | None = None) -> None:
    """The learned detector alone (``detector.detect(img)``) on each labelled frame, or with
    ``every`` on every frame of the sequence in order (a detector that keeps a background
    estimate then has the history), scoring the labelled ones."""
    want = {p: k for p, k in images}
    for p in (every if every is not None else [p for p, _ in images]):
        img = _read(p)
        dets = detector.detect(img)
        if progress:
            progress()
        if p not in want:
            continue
        fd = _dets_from_xy(cam, np.array([[d.x, d.y] for d in dets]), [d.cls for d in dets])
        fm = score.add(labels.frames[want[p]], fd, labels.dont_care_px(fd.uv))
        if on_frame:
            on_frame(p, img, fm, dets)


def score_sequence(cfg: Config, paths: list[Path], labels: LabelSet, score: FootprintScore,
                   on_frame: Callable[[Path, np.ndarray, FrameMatch, list], None] | None = None,
                   progress: Callable[[], None] | None = None, what: str = "tracks") -> int:
    """Every input frame through the core in order (seq = 0, 1, ...; t = seq / source.fps),
    scoring on the labelled frames the tracks it reports (``what="tracks"``) or the footprints
    its detector gave the tracker (``"detections"``: the detector judged apart from the
    tracker's smoothing and coasting). Returns the frames processed."""
    from ..pipeline import Pipeline

    pipe = Pipeline(cfg)
    want = {fr.image: k for k, fr in enumerate(labels.frames)}
    shape = (cfg.camera.height, cfg.camera.width)
    for seq, p in enumerate(paths):
        img = _read(p)
        if img.shape[:2] != shape:
            raise EvalError(f"{p}: {img.shape[1]}x{img.shape[0]}, the camera config says "
                            f"{shape[1]}x{shape[0]}")
        res = pipe.process(img, seq, 0)
        if p.name in want:
            tr = res.tracks if what == "tracks" else res.detections
            fd = _dets_from_xy(pipe.cam, np.array([[t.x, t.y] for t in tr]),
                               [getattr(t, "cls", "") for t in tr])
            fm = score.add(labels.frames[want[p.name]], fd, labels.dont_care_px(fd.uv))
            if on_frame:
                on_frame(p, img, fm, tr)
        if progress:
            progress()
    return len(paths)


def score_tracks_file(cam: FisheyeCamera, tracks: str | Path, paths: list[Path],
                      labels: LabelSet, score: FootprintScore,
                      on_frame: Callable[[Path, np.ndarray, FrameMatch, list], None] | None = None
                      ) -> None:
    """An ``rspu replay`` output of the same frame folder: batch ``seq`` n is the n-th image."""
    hyp = load_tracks(tracks)
    for p, k in labelled_paths(paths, labels, str(tracks)):
        seq = paths.index(p)
        h = hyp.get(seq)
        if h is None:
            raise EvalError(f"{tracks}: no batch for seq {seq} ({p.name}): tracks of another "
                            "clip, or a replay stopped early?")
        fd = _dets_from_xy(cam, h.xy, [""] * len(h.xy))
        fm = score.add(labels.frames[k], fd, labels.dont_care_px(fd.uv))
        if on_frame:
            on_frame(p, _read(p), fm, [])


def _read(p: Path) -> np.ndarray:
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        raise EvalError(f"{p}: not an image OpenCV can read")
    return img


# ------------------------------------------------------------------------------ pictures


def _ring(cam: FisheyeCamera, r: float, n: int = 180) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n)
    pf = cam.pole_foot
    pts = np.c_[pf[0] + r * np.cos(a), pf[1] + r * np.sin(a), np.zeros(n)]
    uv = cam.world_to_pixel(pts)
    ok = np.isfinite(uv).all(1) & (uv[:, 0] > -50) & (uv[:, 0] < cam.width + 50) \
        & (uv[:, 1] > -50) & (uv[:, 1] < cam.height + 50)
    return np.round(uv[ok]).astype(np.int32)


def draw_match(img: np.ndarray, cam: FisheyeCamera, fm: FrameMatch, labels: LabelSet,
               dets: list | None = None, crit: str = "3 m", title: str = "") -> np.ndarray:
    """The labelled frame with labels, detections and the matches of ``crit``."""
    vis = img.copy()
    for r in BANDS_M[1:-1]:
        ring = _ring(cam, r)
        if len(ring) > 2:
            cv2.polylines(vis, [ring], False, GREY, 1, cv2.LINE_AA)
            q = ring[int(np.argmin(ring[:, 0]))]  # the ring's leftmost point
            cv2.putText(vis, f"{r:g} m", (int(q[0]) + 3, int(q[1])), cv2.FONT_HERSHEY_SIMPLEX,
                        0.4, GREY, 1, cv2.LINE_AA)
    if len(labels.scored_disc) == 3:
        cx, cy, r = labels.scored_disc
        cv2.circle(vis, (int(cx), int(cy)), int(r), YELLOW, 1, cv2.LINE_AA)
    for poly in labels.ignore_regions:
        cv2.polylines(vis, [np.round(np.asarray(poly)).astype(np.int32)], True, MAGENTA, 1)
    pairs = fm.pairs.get(crit, [])
    matched_l = {i for i, _ in pairs}
    matched_d = {j for _, j in pairs}
    lab = fm.labels
    fr_vs = {v.id: v for v in _frame_vehicles(labels, fm.image)}
    for i, c in enumerate(lab.corners):
        v = fr_vs.get(lab.ids[i])
        col = YELLOW if (v is not None and v.uncertain) else GREEN
        if not lab.care[i]:
            col = GREY
        th = 1 if i in matched_l else 2
        cv2.polylines(vis, [np.round(c).astype(np.int32)], True,
                      col if i in matched_l or not lab.care[i] else MAGENTA, th, cv2.LINE_AA)
        cv2.circle(vis, tuple(int(x) for x in lab.uv[i]), 2, col, -1)
    for j, uv in enumerate(fm.dets.uv):
        if not np.isfinite(uv).all():
            continue
        p = (int(round(uv[0])), int(round(uv[1])))
        dc = fm.det_dont_care is not None and fm.det_dont_care[j] and j not in matched_d
        col = GREY if dc else RED
        if j in matched_d:
            cv2.circle(vis, p, 4, col, 1, cv2.LINE_AA)
        else:
            cv2.drawMarker(vis, p, col, cv2.MARKER_TILTED_CROSS, 10, 2)
    for i, j in pairs:
        a = tuple(int(x) for x in lab.uv[i])
        b = tuple(int(round(x)) for x in fm.dets.uv[j])
        cv2.line(vis, a, b, WHITE, 1, cv2.LINE_AA)
    n_care = int(lab.care.sum())
    n_tp = len([1 for i, _ in pairs if lab.care[i]])
    txt = (f"{title} {fm.image}: {n_care} labels, {len(fm.dets.xy)} detections, "
           f"{n_tp} matched within {crit}").strip()
    cv2.rectangle(vis, (0, 0), (min(vis.shape[1], 12 + 10 * len(txt)), 28), (0, 0, 0), -1)
    cv2.putText(vis, txt, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(vis, txt, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, WHITE, 1, cv2.LINE_AA)
    keys = ("labels: green, yellow uncertain, magenta missed", "detections: red x false, o found",
            "white: match; grey: don't-care", "rings: 15/30/45/60 m (config)")
    for k, key in enumerate(keys):
        y = vis.shape[0] - 10 - 18 * (len(keys) - 1 - k)
        cv2.putText(vis, key, (8, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(vis, key, (8, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, WHITE, 1, cv2.LINE_AA)
    return vis


def _frame_vehicles(labels: LabelSet, image: str) -> Iterable:
    for fr in labels.frames:
        if fr.image == image:
            return fr.vehicles
    return []
