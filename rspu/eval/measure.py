"""Measuring the pipeline the way it fails: the library behind ``rspu bench``.

- :func:`run_scene` runs the pipeline (a method variant, or an *oracle* in place of one part)
  over a simulated scene, writing ``tracks.jsonl`` and ``masks/bin%06d.png``.
- :func:`score_scene` scores a run over the whole clip and over the steady state (from 60 s)
  with the difficulty-class recalls of :mod:`rspu.eval.tracking`.
- Oracles measure the ceiling of each part: ``gt-masks`` feeds the ground-truth vehicle masks
  (``groundtruth/gt%06d.png``) in place of the background model, so MOTA with perfect masks says
  how much is lost after the background model (turning a mask into vehicles, tracking);
  ``gt-footprints`` also replaces detection and localisation by the true footprints of the
  scored vehicles: what is then lost is the tracker's (and the reporting rules').
- :func:`run_suite` renders (cached) and scores a list of scenes, e.g. the held-out random sites
  ``random`` seed 101.. that nobody tuned on, and :func:`format_suite` prints one table.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .inputs import load_gt, load_tracks, pole_foot_from_site
from .pixels import cdnet_ratios, pixel_metrics
from .report import format_summary, mean_rows, summary_row
from .tracking import EvalParams, evaluate_whole_and_steady
from .variants import method_config

ORACLES = ("gt-masks", "gt-footprints")
STEADY_FROM_S = 60.0


# ------------------------------------------------------------------------------ oracles
class GtMaskBackground:
    """Stands in for the background model: frame k's foreground is the ground-truth vehicle
    mask ``groundtruth/gt{k+1:06d}.png`` (255 = vehicle; shadows, 0 and 85 are background).

    ``degrade(mask, seq) -> mask`` optionally spoils it (tests, sensitivity studies). The frame
    itself is ignored, so an oracle run needs no video decoding.
    """

    detect_mask = None
    shadow_mask = None

    def __init__(self, scene: str | Path, shape: tuple[int, int],
                 degrade: Callable[[np.ndarray, int], np.ndarray] | None = None,
                 first_seq: int = 0) -> None:
        self.gdir = Path(scene) / "groundtruth"
        self.shape = shape
        self.degrade = degrade
        self.seq = first_seq
        if not (self.gdir / f"gt{first_seq + 1:06d}.png").exists():
            raise FileNotFoundError(f"no ground-truth masks in {self.gdir}")

    def ready(self) -> bool:
        return True

    def classify(self, frame_bgr: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray:
        g = cv2.imread(str(self.gdir / f"gt{self.seq + 1:06d}.png"), cv2.IMREAD_GRAYSCALE)
        m = np.zeros(self.shape, np.uint8) if g is None else cv2.compare(g, 255, cv2.CMP_EQ)
        if m.shape != self.shape:
            m = cv2.resize(m, (self.shape[1], self.shape[0]), interpolation=cv2.INTER_NEAREST)
        if self.degrade is not None:
            m = self.degrade(m, self.seq)
        self.seq += 1
        return m

    apply = classify

    def learn(self) -> None:
        pass

    def background(self) -> np.ndarray:
        return np.zeros(self.shape + (3,), np.uint8)

    def save(self, path: str | Path) -> None:
        pass


class GtFootprints:
    """Each frame's ground-truth footprints (centre, length, width, heading) of the vehicles the
    evaluator scores (at least ``min_visible_px`` visible, within ``range_m`` of the pole foot),
    with ``sigma_m`` of stated uncertainty and no noise, read in order from ``gt.jsonl``."""

    def __init__(self, scene: str | Path, cam, range_m: float = 65.0,
                 min_visible_px: float = 30.0, sigma_m: float = 0.2) -> None:
        self.f = open(Path(scene) / "gt.jsonl", "rb")
        self.cam = cam
        self.range_m, self.min_px, self.sig = range_m, min_visible_px, sigma_m
        self.pf = np.asarray(cam.pole_foot[:2], float)

    def next_frame(self) -> list:
        from ..objects import Detection

        line = self.f.readline()
        objs = json.loads(line)["objects"] if line.strip() else []
        keep = [o for o in objs if o.get("visible_px", 1e9) >= self.min_px
                and np.hypot(o["x_m"] - self.pf[0], o["y_m"] - self.pf[1]) <= self.range_m]
        if not keep:
            return []
        uv = self.cam.world_to_pixel(np.array([[o["x_m"], o["y_m"], 0.0] for o in keep]))
        return [Detection(x=float(o["x_m"]), y=float(o["y_m"]), cov=np.eye(2) * self.sig ** 2,
                          length=float(o["length_m"]), width=float(o["width_m"]),
                          yaw_deg=float(o["heading_deg"]) % 180.0,
                          bbox=(int(p[0]) - 4, int(p[1]) - 4, 9, 9), area_px=81.0,
                          height=float(o.get("height_m", 1.5)))
                for o, p in zip(keep, uv)]


class GtFootprintDetector:
    """A footprint detector (rspu.pipeline.stage) that stands in for the background model,
    detection and localisation: the true footprints of the scored vehicles, and the
    ground-truth masks as its mask. What the tracker then loses is the tracker's own ceiling.
    Footprints larger than one vehicle are not reported as one (as the contour detector)."""

    name = "gt-footprints"
    keeps_background = False
    labels = ("vehicle",)

    def __init__(self, cfg, scene: str | Path, cam, masks: GtMaskBackground) -> None:
        self.gt = GtFootprints(scene, cam)
        self.masks = masks
        self.max_length_m, self.max_width_m = cfg.detection.max_length_m, cfg.detection.max_width_m

    def detect(self, frame: np.ndarray, pred: list, t: float, timings: dict[str, float],
               defer_learning: bool = False):
        from ..pipeline import Footprints, SceneLabels

        t0 = time.perf_counter()
        mask = self.masks.classify(frame)
        every = self.gt.next_frame()
        dets = [d for d in every if d.length <= self.max_length_m and d.width <= self.max_width_m]
        timings["detection"] = time.perf_counter() - t0
        return Footprints(dets, every, every, lambda _dets: mask, SceneLabels(mask, None))

    def settle(self, tracks: list, dets: list, timings: dict[str, float]) -> None:
        pass

    def learn(self) -> None:
        pass

    def background_image(self) -> None:
        return None


def drop_half(mask: np.ndarray, seq: int) -> np.ndarray:
    """A deliberately degraded mask: every region whose centroid lies in the left half of the
    image is removed, so about half the vehicles are missing for as long as they are there (a
    mask missing them only now and then would be bridged by the tracker)."""
    n, lab, _, cen = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return mask
    keep = cen[:, 0] >= mask.shape[1] / 2
    keep[0] = False
    return np.where(keep[lab], 255, 0).astype(np.uint8)


def merge_neighbours(mask: np.ndarray, seq: int, px: int = 9) -> np.ndarray:
    """Degraded: vehicles grown by ``px`` pixels, so neighbours merge (like shadows do)."""
    return cv2.dilate(mask, np.ones((px, px), np.uint8))


DEGRADE = {"drop-half": drop_half, "merge": merge_neighbours}


# ------------------------------------------------------------------------------ runs
@dataclass
class RunInfo:
    frames: int
    seconds: float

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds else 0.0


def run_scene(scene: str | Path, out_dir: str | Path, method: str = "cascade",
              oracle: str | None = None, degrade: str | Callable | None = None,
              max_frames: int = 0, progress: bool = False) -> RunInfo:
    """Run the pipeline over ``scene/video.mp4`` (or, with an oracle, over its ground truth)
    and write ``out_dir/tracks.jsonl`` and ``out_dir/masks/bin%06d.png`` (1-based)."""
    from .. import config as config_mod
    from ..pipeline import Pipeline, build_detector, site_geometry
    from ..pipeline.offline import process_frames

    scene, out_dir = Path(scene), Path(out_dir)
    cfg = method_config(config_mod.load(scene / "site.toml"), method)
    shape = (cfg.camera.height, cfg.camera.width)
    n_total = _scene_frames(scene)
    if max_frames:
        n_total = min(n_total, max_frames)
    if oracle is None:
        pipe = Pipeline(cfg)
        frames = _read_video(scene / "video.mp4", n_total)
    else:
        if oracle not in ORACLES:
            raise ValueError(f"unknown oracle {oracle!r} (choose from {', '.join(ORACLES)})")
        fn = DEGRADE[degrade] if isinstance(degrade, str) else degrade
        masks = GtMaskBackground(scene, shape, fn)
        cam, roi = site_geometry(cfg)
        det = (GtFootprintDetector(cfg, scene, cam, masks) if oracle == "gt-footprints"
               else build_detector(cfg, cam, roi, background=masks))  # the masks replaced
        pipe = Pipeline(cfg, detector=det, cam=cam)
        blank = np.zeros(shape + (3,), np.uint8)
        frames = (blank for _ in range(n_total))
    out_dir.mkdir(parents=True, exist_ok=True)
    prog = None
    if progress:
        from ..io.progress import Progress

        prog = Progress(n_total, f"{scene.name} {oracle or method}")
    run = process_frames(pipe, enumerate(frames, 1), out_dir / "tracks.jsonl", out_dir / "masks",
                         on_frame=None if prog is None else (lambda _: prog.update()))
    if prog is not None:
        prog.close()
    return RunInfo(run.frames, run.seconds)


def _scene_frames(scene: Path) -> int:
    sj = scene / "scene.json"
    if sj.exists():
        return int(json.loads(sj.read_text())["frames"])
    return sum(1 for _ in open(scene / "gt.jsonl", "rb"))


def _read_video(path: Path, n: int):
    cap = cv2.VideoCapture(str(path))
    try:
        for _ in range(n):
            ok, img = cap.read()
            if not ok:
                return
            yield img
    finally:
        cap.release()


def score_scene(scene: str | Path, out_dir: str | Path, steady_from_s: float = STEADY_FROM_S,
                pixels: bool = True, params: EvalParams | None = None) -> dict:
    """Score a run: ``tracking``/``pixels`` (whole clip, as ``rspu eval``), ``steady`` (the same
    from ``steady_from_s`` on, or None for a shorter clip) and ``summary`` rows of both."""
    from dataclasses import replace

    from .. import config as config_mod

    scene, out_dir = Path(scene), Path(out_dir)
    p = params or EvalParams()
    p = replace(p, pole_foot=pole_foot_from_site(scene / "site.toml"))
    fps = float(config_mod.load(scene / "site.toml").source.fps)
    gt = load_gt(scene / "gt.jsonl")
    hyp = load_tracks(out_dir / "tracks.jsonl")
    # score only the frames that were run (a --max-frames run)
    gt = {s: g for s, g in gt.items() if s <= max(hyp, default=-1)} if hyp else gt
    ws = evaluate_whole_and_steady(gt, hyp, p, steady_from_s, fps)
    res: dict = {"tracking": ws["whole"], "pixels": None,
                 "steady": {"from_s": steady_from_s, "first_seq": ws["steady_first_seq"],
                            "tracking": ws["steady"], "pixels": None}}
    if pixels and (scene / "groundtruth").is_dir():
        last = len(gt)
        first = ws["steady_first_seq"]
        if first is not None and 1 <= first < last:  # counts add up: read every mask once
            a = pixel_metrics(scene, out_dir / "masks", (1, first))
            b = pixel_metrics(scene, out_dir / "masks", (first + 1, last))
            res["steady"]["pixels"] = b
            res["pixels"] = {"frames": a["frames"] + b["frames"], "first": 1, "last": last,
                             **cdnet_ratios(*(a[k] + b[k] for k in ("tp", "fp", "tn", "fn")))}
        else:
            res["pixels"] = pixel_metrics(scene, out_dir / "masks", (1, last))
    st = res["steady"]
    res["summary"] = {"whole": summary_row(res["tracking"], res["pixels"]),
                      "steady": summary_row(st["tracking"], st["pixels"])
                      if st["tracking"] else None}
    return res


def score_run(scene: str | Path, out_dir: str | Path, steady_from_s: float = STEADY_FROM_S) -> dict:
    """Whatever the scene can score: :func:`score_scene` with a ``gt.jsonl``, else only the
    ``pixels`` of a folder with ``groundtruth/`` masks (a CDnet sequence), else nothing."""
    scene, out_dir = Path(scene), Path(out_dir)
    if not (scene / "gt.jsonl").exists():
        return {"pixels": pixel_metrics(scene, out_dir / "masks")} \
            if (scene / "groundtruth").is_dir() else {}
    return score_scene(scene, out_dir, steady_from_s)


# ------------------------------------------------------------------------------ scenes
def scene_path(preset: str, seconds: float, seed: int) -> Path:
    """The shared scene cache (``rspu bench --preset P --seed S``): rendered once."""
    from ..sim.cache import scene

    return scene(preset, seconds, seed)


def suite_scenes(suite: str, n: int = 3, seconds: float = 120.0, first_seed: int = 101
                 ) -> list[tuple[str, str, int, float]]:
    """(label, preset, seed, seconds) of a named suite.

    ``unseen``: ``n`` random sites, seeds ``first_seed``.. (101, 102, 103 by default); nothing
    was tuned on them. ``standard``: the four standard scenes (default 1, cloudy 2, dusk 3,
    dense 1; docs/results.md). ``hard``: the fixed hard presets (queues 1, dusk-low 1).
    """
    if suite == "unseen":
        return [(f"random-{s}", "random", s, seconds) for s in range(first_seed, first_seed + n)]
    if suite == "standard":
        return [(p, p, s, seconds) for p, s in (("default", 1), ("cloudy", 2), ("dusk", 3),
                                                ("dense", 1))]
    if suite == "hard":
        return [(p, p, 1, seconds) for p in ("queues", "dusk-low")]
    raise ValueError(f"unknown suite {suite!r} (unseen, standard, hard)")


SUITES = ("unseen", "standard", "hard")
LEGEND = ("MOTA/IDF1 CLEAR-MOT on the road plane (3 m gate, 60 m); err/p95 position error "
          "(m); stopR stopped >= 10 s, movR moving recall; pixF pixel F (shadows are not "
          "vehicle); queuR/isoR recall of vehicles whose GT silhouette region holds others / "
          "is alone; darkR paint luma < 50; shdR shadow > 5 m; farR > 40 m; rows '60s-' = "
          "steady state, scored from 60 s on")


def run_suite(scenes: list[tuple[str, str, int, float]], methods: list[str],
              oracles: list[str] = (), out_root: str | Path | None = None,
              steady_from_s: float = STEADY_FROM_S, max_frames: int = 0,
              log: Callable[[str], None] | None = None) -> dict:
    """Render (cached), run every method and oracle on every scene, score. Returns
    ``{label: {"scene": dir, "runs": {name: {"summary": {"whole", "steady"}, "fps", ...}}}}``.
    With ``out_root`` each run's tracks, masks and ``score.json`` are kept (and a run whose
    ``score.json`` exists is not repeated)."""
    import tempfile

    tmp = tempfile.TemporaryDirectory(prefix="rspu-suite-") if out_root is None else None
    root = Path(out_root) if out_root is not None else Path(tmp.name)
    out: dict = {}
    try:
        for label, preset, seed, seconds in scenes:
            d = scene_path(preset, seconds, seed)
            runs: dict = {}
            todo = [(m, None) for m in methods] + [(f"oracle:{o}", o) for o in oracles]
            for name, orc in todo:
                rd = root / label / name.replace(":", "-")
                sf = rd / "score.json"
                if sf.exists():
                    runs[name] = json.loads(sf.read_text())
                    continue
                # an oracle replaces one part of the default (cascade) pipeline
                info = run_scene(d, rd, method="cascade" if orc else name, oracle=orc,
                                 max_frames=max_frames)
                sc = score_scene(d, rd, steady_from_s)
                sc["fps"] = info.fps
                sc["frames"] = info.frames
                rd.mkdir(parents=True, exist_ok=True)
                sf.write_text(json.dumps(sc, indent=1, default=float) + "\n")
                runs[name] = sc
                if log:
                    w = sc["summary"]["whole"]
                    log(f"suite: {label} {name}: MOTA {_n(w['mota'])} IDF1 {_n(w['idf1'])} "
                        f"({info.frames} frames, {info.fps:.1f} FPS)")
                if out_root is None:  # nothing kept: free the disk as we go
                    import shutil

                    shutil.rmtree(rd / "masks", ignore_errors=True)
            desc = ""
            sj = d / "scene.json"
            if sj.exists():
                desc = json.loads(sj.read_text()).get("description", "")
            out[label] = {"scene": str(d), "description": desc, "runs": runs}
    finally:
        if tmp is not None:
            tmp.cleanup()
    return out


def _n(v, nd=3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def format_suite(res: dict, steady: bool = True) -> str:
    """One table: a row per scene and run (whole clip, and steady state below it), then the
    mean over scenes per run."""
    rows: list[tuple[str, dict]] = []
    per_run: dict[str, list[dict]] = {}
    per_run_st: dict[str, list[dict]] = {}
    for label, r in res.items():
        for name, sc in r["runs"].items():
            s = sc["summary"]
            rows.append((f"{label} {name}", s["whole"]))
            per_run.setdefault(name, []).append(s["whole"])
            if steady and s.get("steady"):
                rows.append((f"{label} {name} 60s-", s["steady"]))
                per_run_st.setdefault(name, []).append(s["steady"])
    if len(res) > 1:
        for name, lst in per_run.items():
            rows.append((f"mean {name}", mean_rows(lst)))
            if name in per_run_st:
                rows.append((f"mean {name} 60s-", mean_rows(per_run_st[name])))
    return format_summary(rows, "scene run") + "\n" + LEGEND
