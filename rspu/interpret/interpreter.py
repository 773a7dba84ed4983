"""The scene interpreter: per frame, the set of vehicles that best explains each region.

Stage between detection and tracking. Input: the cleaned vehicle mask, the background model's
shadow labels, the fast-path detections (box3d per blob) and the tracker's confirmed
predictions. Each connected region of vehicle cells on the road grid is either

- explained by the fast path: one vehicle-sized detection and at most one predicted track in
  it (today's localiser; most regions, no search), or
- searched (:mod:`.search`): seeded by the predictions in it (their ids go with the fitted
  hypotheses, so a vehicle in a merged queue keeps its track), then chain proposals for what
  the seeds leave unexplained, then local moves, within the frame's time budget.

It also says which moving tracks have lost their evidence (no vehicle cells where they are
predicted) so the tracker stops them coasting across empty road, and it learns the lane field
and the sun direction (``state`` / ``load_state`` persist them).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..config import DetectionConfig, InterpretConfig
from ..geometry.camera import FisheyeCamera
from ..objects import Blob, Detection, Track
from .hypothesis import CLASSES, Hyp, class_for
from .lanes import LaneField
from .raster import SHADOW, VEHICLE, RoadRaster
from .score import RegionScene, mismatch_table
from .search import Budget, explain
from .sun import SunEstimator


@dataclass
class InterpretResult:
    detections: list[Detection]
    gone: set[int] = field(default_factory=set)  # track ids whose evidence is gone
    searched: int = 0  # regions searched (not fast path)
    evals: int = 0
    hyps: list[Hyp] = field(default_factory=list)  # searched regions' hypotheses (debug draws)


LANE_MIN_VOTES = 5.0  # a lane cell is known once this many moving tracks voted (decayed)


class Interpreter:
    def __init__(self, ic: InterpretConfig, detection: DetectionConfig,
                 camera: FisheyeCamera) -> None:
        """``detection``: the size limits a fitted vehicle must respect (``[detection]``)."""
        self.icfg = ic
        self.dcfg = detection
        self.cam = camera
        self.rs = RoadRaster(camera, ic.cell_m, ic.range_m, (camera.height, camera.width))
        self.lanes = LaneField(camera.pole_foot, ic.range_m)
        for pl in ic.lanes:
            self.lanes.add_polyline(pl)
        self.sun = SunEstimator(ic.sun_enu or None)
        self.tables = {k: mismatch_table(ic.shadow_as_vehicle, k) for k in (False, True)}
        self.cls: dict[int, str] = {}  # track id -> class last fitted
        self._ev: dict[int, float] = {}  # track id -> last time vehicle cells were seen there
        self._n = 0
        self.labels: np.ndarray | None = None

    # ------------------------------------------------------------------ per frame
    def labels_for(self, vehicle_mask: np.ndarray, shadow_mask: np.ndarray | None) -> np.ndarray:
        """The grid's labels (BG / SHADOW / VEHICLE) from 0/255 masks (OpenCV ops only)."""
        veh = cv2.bitwise_and(self.rs.remap(vehicle_mask), VEHICLE)
        if shadow_mask is None:
            return veh
        return cv2.max(veh, cv2.bitwise_and(self.rs.remap(shadow_mask), SHADOW))

    def interpret(self, vehicle_mask: np.ndarray, shadow_mask: np.ndarray | None,
                  dets: list[Detection], pred: list[Track], t: float) -> InterpretResult:
        """``dets``: the fast path's detections of this frame (all sizes); ``pred``: the
        tracker's confirmed predictions at t."""
        ic = self.icfg
        self._n += 1
        lab = self.labels_for(vehicle_mask, shadow_mask)
        deadline = Budget(ic.budget_evals, time.perf_counter() + ic.budget_ms / 1000.0)
        self.labels = lab
        veh = cv2.compare(lab, VEHICLE, cv2.CMP_EQ)
        # labels without stats, boxes from the outer contours: ~5x cheaper than WithStats
        nreg, reg = cv2.connectedComponents(veh, connectivity=8)
        stats = np.zeros((nreg, 5), np.int32)
        for c in cv2.findContours(veh, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)[0]:
            x0, y0 = c[0, 0]
            stats[reg[y0, x0], :4] = cv2.boundingRect(c)
        rs = self.rs

        def region_of(x: float, y: float) -> int:
            c, r = rs.to_cell(np.array([[x, y]]))[0]
            ci, ri = int(c), int(r)
            if not (1 <= ci < rs.n - 1 and 1 <= ri < rs.n - 1):
                return 0
            win = reg[ri - 1:ri + 2, ci - 1:ci + 2]
            v = int(win[1, 1])
            if v:
                return v
            nz = win[win > 0]
            return int(nz[0]) if nz.size else 0

        det_reg = [region_of(d.x, d.y) for d in dets]
        by_reg: dict[int, list[int]] = {}
        for j, r in enumerate(det_reg):
            by_reg.setdefault(r, []).append(j)
        seeds_by: dict[int, list[Track]] = {}
        orphans: list[Track] = []  # predicted where only shadow-like pixels are: dark vehicles?
        for p in pred:
            r = region_of(p.x, p.y)
            if r:
                seeds_by.setdefault(r, []).append(p)
                self._ev[p.id] = t
            elif self.icfg.dark_vehicles and self._label_near(lab, p.x, p.y) == SHADOW:
                orphans.append(p)
                self._ev[p.id] = t
        dc = self.dcfg
        out: list[Detection] = []
        res = InterpretResult(out)
        fast_iso: list[tuple[Detection, Track]] = []
        todo = []
        for r, js in by_reg.items():
            if r == 0:
                continue  # a footprint off every region (edge of the grid): keep the fast path
            ss = seeds_by.get(r, [])
            sized = [j for j in js if dets[j].length <= dc.max_length_m and dets[j].width <= dc.max_width_m]
            if len(ss) <= 1 and len(js) == 1 and len(sized) == 1:
                out.append(dets[js[0]])
                if ss and ss[0].speed_mps > 2.0 and not ss[0].stopped:
                    fast_iso.append((dets[js[0]], ss[0]))
                continue
            todo.append(r)
        for j, r in enumerate(det_reg):  # detections outside the grid: fast path as before
            if r == 0 and dets[j].length <= dc.max_length_m and dets[j].width <= dc.max_width_m:
                out.append(dets[j])
        for r, ss in seeds_by.items():  # regions with seeds but no detection (all dropped)
            if r not in by_reg:
                todo.append(r)
        todo.sort(key=lambda r: -len(seeds_by.get(r, [])))
        sun_d = self.sun.direction()
        for r in todo:
            js = by_reg.get(r, [])
            if deadline.over(2.0):
                # far past the budget (a pathological frame): the fast path's detections
                out.extend(d for d in (dets[j] for j in js)
                           if d.length <= dc.max_length_m and d.width <= dc.max_width_m)
                continue
            hyps, dropped = self._search(r, reg, stats, lab, seeds_by.get(r, []),
                                         [dets[j] for j in js], sun_d, deadline, res)
            res.searched += 1
            res.hyps.extend(hyps)
            out.extend(self._detection(h) for h in hyps)
            for tid in dropped:
                self._ev.pop(tid, None)
        for p in orphans:  # a tracked vehicle the background model took for shadow
            if deadline.over():
                break
            hyps, dropped = self._search_orphan(p, lab, sun_d, deadline, res)
            res.searched += 1
            res.hyps.extend(hyps)
            out.extend(self._detection(h) for h in hyps)
        # isolated moving vehicles: the sun's direction from their shadows (every 5th frame)
        if shadow_mask is not None and ic.learn_sun and self._n % 5 == 0:
            for d, _ in sorted(fast_iso, key=lambda a: -a[0].area_px)[:2]:
                if d.yaw_deg is None:
                    continue
                h = Hyp(d.x, d.y, d.yaw_deg, "car", d.length, d.width, d.height)
                self.sun.observe(rs, lab, h.footprint(), d.height)
        # moving tracks with no vehicle cells where predicted: their evidence is gone
        for p in pred:
            if p.speed_mps > 1.0 and not p.stopped:
                last = self._ev.setdefault(p.id, t)
                if t - last > ic.evidence_horizon_s:
                    res.gone.add(p.id)
        if self._n % 200 == 0:
            live = {p.id for p in pred}
            self._ev = {k: v for k, v in self._ev.items() if k in live}
            self.cls = {k: v for k, v in self.cls.items() if k in live}
        return res

    def after_tracking(self, tracks: list[Track]) -> None:
        """Learn the lane field from the frame's tracks."""
        self.lanes.update(tracks)

    # ------------------------------------------------------------------ helpers
    def _search(self, r, reg, stats, lab, seeds: list[Track], dets: list[Detection], sun_d,
                deadline, res: InterpretResult) -> tuple[list[Hyp], set[int]]:
        rs = self.rs
        x, y, w, h, _ = stats[r]
        m = int(math.ceil(2.0 / rs.cell))
        box = (max(x - m, 0), max(y - m, 0), min(x + w + m, rs.n), min(y + h + m, rs.n))
        member = reg[box[1]:box[3], box[0]:box[2]] == r
        ic = self.icfg

        def axis(px: float, py: float, near: float | None = None) -> float | None:
            return self.lanes.axis(px, py, near, min_w=LANE_MIN_VOTES)

        sc = RegionScene(rs, lab, box, self.tables[sun_d is not None], sun_d, ic.vehicle_cost, ic.overlap_cost,
                         ic.yaw_cost, lane_yaw=lambda px, py: None, member=member)
        hs = [self._seed(p) for p in seeds]
        for d in dets:  # fast-path footprints away from every seed start as free hypotheses
            if d.length > self.dcfg.max_length_m or d.width > self.dcfg.max_width_m:
                continue
            if any(math.hypot(d.x - g.x, d.y - g.y) < 0.5 * (g.L + 2.0) for g in hs):
                continue
            yaw = d.yaw_deg if d.yaw_deg is not None else 0.0
            hs.append(Hyp.of_class(d.x, d.y, yaw, class_for(d.length, d.width)))
        sc.budget = deadline
        ev0 = sc.evals
        hyps, dropped = explain(sc, hs, axis, deadline, ic.seed_support, ic.chains,
                                ic.chain_support)
        res.evals += sc.evals - ev0
        for hh in hyps:
            if hh.track_id >= 0:
                self.cls[hh.track_id] = hh.cls
        return hyps, dropped

    def _label_near(self, lab: np.ndarray, x: float, y: float) -> int:
        """The most telling label in the 3x3 cells at (x, y): vehicle > shadow > background."""
        c, r = self.rs.to_cell(np.array([[x, y]]))[0]
        ci, ri = int(c), int(r)
        if not (1 <= ci < self.rs.n - 1 and 1 <= ri < self.rs.n - 1):
            return 0
        return int(lab[ri - 1:ri + 2, ci - 1:ci + 2].max())

    def _seed(self, p: Track) -> Hyp:
        name = self.cls.get(p.id) or class_for(p.length, p.width)
        L, W, H, _ = CLASSES[name]
        if name in ("car", "van"):  # the track's own measured size, within its class
            L = float(np.clip(p.length, 0.85 * L, 1.15 * L))
            W = float(np.clip(p.width, 0.9 * W, 1.1 * W))
        return Hyp(p.x, p.y, p.heading_deg, name, L, W, H, track_id=p.id, seeded=True,
                   stopped=bool(p.stopped))

    def _search_orphan(self, p: Track, lab, sun_d, deadline, res: InterpretResult
                       ) -> tuple[list[Hyp], set[int]]:
        rs = self.rs
        h = self._seed(p)
        g = h.silhouette(rs.P, rs.Hc)
        cr = rs.to_cell(g)
        m = int(math.ceil(2.0 / rs.cell))
        c0, r0 = (np.floor(cr.min(0)).astype(int) - m).tolist()
        c1, r1 = (np.ceil(cr.max(0)).astype(int) + m).tolist()
        box = (max(c0, 0), max(r0, 0), min(c1, rs.n), min(r1, rs.n))
        if box[2] - box[0] < 3 or box[3] - box[1] < 3:
            return [], set()
        ic = self.icfg
        sc = RegionScene(rs, lab, box, self.tables[sun_d is not None], sun_d, ic.vehicle_cost,
                         ic.overlap_cost, ic.yaw_cost, lane_yaw=lambda px, py: None)
        sc.budget = deadline
        hyps, dropped = explain(sc, [h], lambda px, py, near=None: None, deadline,
                                ic.seed_support, False, vehicle_only=False)
        res.evals += sc.evals
        return [x for x in hyps if x.seeded], dropped

    def _detection(self, h: Hyp) -> Detection:
        F = h.footprint()
        top = np.hstack([F, np.full((4, 1), h.H)])
        pts = np.vstack([np.hstack([F, np.zeros((4, 1))]), top])
        uv = self.cam.world_to_pixel(pts)
        uv = uv[np.isfinite(uv).all(1)]
        if len(uv) >= 3:
            hull = cv2.convexHull(uv.astype(np.float32)).astype(np.int32)
        else:
            hull = np.zeros((1, 1, 2), np.int32)
        bx = tuple(int(v) for v in cv2.boundingRect(hull))
        area = float(cv2.contourArea(hull))
        mom = uv.mean(0) if len(uv) else np.zeros(2)
        blob = Blob(contour=hull.reshape(-1, 1, 2), bbox=bx, area_px=area,
                    centroid_px=(float(mom[0]), float(mom[1])))
        sig = 0.35 if h.seeded else 0.5
        d = Detection(x=float(h.x), y=float(h.y), cov=np.eye(2) * sig * sig, length=float(h.L),
                      width=float(h.W), yaw_deg=float(h.yaw % 180.0), bbox=bx, area_px=area,
                      blob=blob, height=float(h.H), track_id=h.track_id)
        return d

    # ------------------------------------------------------------------ learned state
    def state(self) -> dict:
        """The slowly learned scene model (lane field, sun), JSON-serialisable."""
        return {"version": 1, "lanes": self.lanes.state(), "sun": self.sun.state(),
                "sun_vector": self.sun.sun_vector()}

    def load_state(self, st: dict) -> bool:
        """Restore ``state()``; False (and nothing changed) if it does not fit this camera."""
        if st.get("version") != 1:
            return False
        lanes = LaneField(self.cam.pole_foot, self.icfg.range_m)
        sun = SunEstimator(self.icfg.sun_enu or None)
        if not (lanes.load_state(st.get("lanes", {})) and sun.load_state(st.get("sun", {}))):
            return False
        self.lanes, self.sun = lanes, sun
        return True
