"""How each vehicle looks: the box, a lofted model (:mod:`.vehicles`) or a real car crop.

The look of a vehicle is drawn once, when it is first seen, from its own stream
``(look seed, vehicle id)``: the same seed gives the same looks whatever else was drawn, and the
traffic stream is never touched. Model vehicles are projected, culled and shaded for all
vehicles of a variant at once; painting is one ``fillPoly`` per visible face. A crop vehicle is
a model whose top is replaced by a real photo: the whole crop on a plane at belt height, the
model's cabin sides, then the crop's cabin band again at roof height, so the roof leans away from
the camera as a real roof does.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.camera import FisheyeCamera
from .presets import Preset
from .scene import CLASSES
from .vehicles import GLASS, GLOSS, MAT_BGR, PAINT, VARIANTS, Mesh, pick_variant

BOX, MODEL, CROP = 0, 1, 2
SKY_SUN = np.array([215.0, 196.0, 178.0])  # BGR the paint reflects under a clear sky
SKY_GREY = np.array([196.0, 196.0, 194.0])  # under overcast
_LOOK_STREAM = 0x100C


@dataclass
class Look:
    kind: int
    variant: int
    gloss: float  # clear-coat strength (0 matte .. 1 new car)
    dirt: float  # 0 clean .. 1 dirty
    glass: float = 1.0  # how much of the sky its glass reflects (tinted .. bright)
    crop: int = -1
    flip: bool = False  # crop turned 180 deg (front and back of a photo are not known)
    mirror: bool = False
    jitter: tuple[float, float, float] = (1.0, 1.0, 1.0)  # BGR gains of the crop
    prepared: tuple | None = None  # (the turned, jittered crop, its median paint colour)


@dataclass
class ModelRow:
    """One model vehicle in one frame."""

    mesh: Mesh
    uv: np.ndarray  # (M, 2) pixels of the mesh points
    vis: np.ndarray  # (F,) faces that look at the camera
    col: np.ndarray  # (F, 3) shaded face colours
    extra_uv: np.ndarray  # (E, 2) pixels of ``mesh.extra``
    plan_xy: np.ndarray  # (P, 2) footprint outline on the road (ENU)
    roof_xy: np.ndarray  # (Q, 2) roof outline, ground position straight below it


@dataclass
class ModelFrame:
    """One frame's model vehicles after projection: vehicle index -> its row."""

    rows: dict[int, ModelRow]


class VehicleLooks:
    """Per-vehicle looks for a preset; ``bank`` (a :class:`.drone.CarBank`) enables crops."""

    def __init__(self, p: Preset, look_seed: int, bank=None) -> None:
        self.p, self.seed, self.bank = p, int(look_seed), bank
        self.cache: dict[int, Look] = {}
        self.enabled = p.model_frac > 0 or p.crop_frac > 0

    def look(self, vid: int, cls: int) -> Look:
        lk = self.cache.get(vid)
        if lk is not None:
            return lk
        r = np.random.default_rng([self.seed, int(vid), _LOOK_STREAM])
        u_kind, u_var, u_crop = r.random(3)
        name = CLASSES[int(cls)]
        kind = BOX
        if u_kind < self.p.model_frac + self.p.crop_frac:
            kind = MODEL
            if name == "car" and u_kind < self.p.crop_frac and self.bank is not None:
                kind = CROP
        lk = Look(kind, pick_variant(name, float(u_var)), float(r.uniform(0.2, 1.0)),
                  float(r.beta(1.5, 4.0)), float(np.exp(r.normal(0.0, 0.5))))
        if kind == CROP:
            lk.crop = int(u_crop * len(self.bank)) % len(self.bank)
            lk.flip, lk.mirror = bool(r.random() < 0.5), bool(r.random() < 0.5)
            g = r.uniform(0.85, 1.12) * np.exp(r.normal(0, 0.025, 3))
            lk.jitter = (float(g[0]), float(g[1]), float(g[2]))
        self.cache[vid] = lk
        return lk

    def kinds(self, snap: dict) -> np.ndarray:
        """(n,) look kind of every vehicle of the snapshot."""
        if not self.enabled:
            return np.zeros(len(snap["id"]), int)
        return np.array([self.look(int(v), int(c)).kind for v, c in zip(snap["id"], snap["cls"])],
                        int)

    # ------------------------------------------------------------ projection and shading
    def project(self, cam: FisheyeCamera, snap: dict, sel: list[int], sun: np.ndarray | None
                ) -> ModelFrame:
        """Project, cull and shade the meshes of vehicles ``sel`` (model and crop looks)."""
        rows: dict[int, tuple] = {}
        if not sel:
            return ModelFrame(rows)
        groups: dict[tuple[int, int], list[int]] = {}
        for i in sel:
            lk = self.cache[int(snap["id"][i])]
            groups.setdefault((int(snap["cls"][i]), lk.variant), []).append(i)
        centre = cam.centre
        sky = SKY_SUN if sun is not None else SKY_GREY
        for (c, var), idx in groups.items():
            mesh = VARIANTS[CLASSES[c]][var][0]
            ix = np.array(idx)
            L, Wd, Hh = snap["L"][ix, None], snap["Wd"][ix, None], snap["H"][ix, None]
            co, si = np.cos(snap["hdg"][ix])[:, None], np.sin(snap["hdg"][ix])[:, None]
            x0, y0 = snap["x"][ix, None], snap["y"][ix, None]

            def world(p3):
                lx, ly = p3[None, :, 0] * L, p3[None, :, 1] * Wd
                return np.stack([x0 + co * lx - si * ly, y0 + si * lx + co * ly,
                                 p3[None, :, 2] * Hh], -1)

            extra = mesh.extra
            wp = world(np.concatenate([mesh.pts, extra]))  # (k, M + E, 3)
            uv = cam.world_to_pixel(wp.reshape(-1, 3)).reshape(len(ix), -1, 2)
            m_pts = len(mesh.pts)
            plan = world(np.column_stack([mesh.plan, np.zeros(len(mesh.plan))]))[..., :2]
            roof = world(mesh.cabin)[..., :2]
            fc = world(mesh.centre)  # (k, F, 3)
            nu = mesh.normal[None] / np.stack([L, Wd, Hh], -1)  # normals under the scaling
            nw = np.stack([co * nu[..., 0] - si * nu[..., 1], si * nu[..., 0] + co * nu[..., 1],
                           nu[..., 2]], -1)
            nw /= np.linalg.norm(nw, axis=-1, keepdims=True)
            view = centre[None, None, :] - fc
            view /= np.linalg.norm(view, axis=-1, keepdims=True)
            ndv = np.sum(nw * view, -1)
            # faces that look at the camera and cover more than a pixel (far vehicles: fewer)
            lo = np.minimum.reduceat(uv[:, :len(mesh.pts)], mesh.starts[:-1], axis=1)
            hi = np.maximum.reduceat(uv[:, :len(mesh.pts)], mesh.starts[:-1], axis=1)
            ext = hi - lo
            vis = (ndv > 0) & (ext[..., 0] * ext[..., 1] > 0.8)
            col = self._shade(snap, ix, mesh.mat, nw, view, ndv, sun, sky)
            for k, i in enumerate(idx):
                rows[i] = ModelRow(mesh, uv[k, :m_pts], vis[k], col[k], uv[k, m_pts:], plan[k],
                                   roof[k])
        return ModelFrame(rows)

    def _shade(self, snap, ix, mat, nw, view, ndv, sun, sky) -> np.ndarray:
        """(k, F, 3) face colours: diffuse sun and sky light, clear-coat / glass reflection of
        the sky (Fresnel, Schlick), a sun glint, dirt."""
        nz = nw[..., 2]
        if sun is not None:
            diff = np.maximum(0.0, nw @ sun)
            light = 0.62 * (0.7 + 0.3 * nz) + 0.5 * diff
            refl = 2.0 * ndv[..., None] * nw - view
            glint = np.maximum(0.0, refl @ sun)
        else:
            light = 0.62 + 0.38 * nz
            glint = np.zeros_like(nz)
        fres = 0.04 + 0.96 * (1.0 - np.clip(ndv, 0, 1)) ** 5
        looks = [self.cache[int(snap["id"][i])] for i in ix]
        gloss = np.array([lk.gloss for lk in looks])[:, None]
        dirt = np.array([lk.dirt for lk in looks])[:, None]
        glass_k = np.array([lk.glass for lk in looks])[:, None]
        paint = snap["colour"][ix].astype(np.float64)[:, None, :]  # (k, 1, 3)
        base = np.broadcast_to(paint, nw.shape).copy()
        for m, bgr in MAT_BGR.items():
            sel = mat == m
            if sel.any():
                base[:, sel] = np.array(bgr, float)
        # dirt: towards a dull grey-brown, less gloss
        base = base * (1 - 0.18 * dirt[..., None]) + np.array([70.0, 80.0, 88.0]) * \
            (0.18 * dirt[..., None])
        g = np.array([GLOSS.get(int(m), 0.0) for m in mat])[None, :] * gloss * (1 - 0.6 * dirt)
        is_glass = (mat == GLASS)[None, :]
        k_env = np.where(is_glass, (0.06 + 0.7 * fres) * glass_k, (0.1 + 0.5 * fres) * g)
        out = base * light[..., None] + sky[None, None, :] * k_env[..., None]
        sharp = np.where(is_glass, glint ** 300, glint ** 60)
        out += 255.0 * (0.9 * sharp * g)[..., None]
        return np.clip(out, 0, 255)

    # ------------------------------------------------------------ painting
    def paint_model(self, frame: np.ndarray, ids: np.ndarray, vid: int, row: ModelRow) -> None:
        uv, vis, col, mesh = row.uv, row.vis, row.col, row.mesh
        p16 = np.round(uv * 16).astype(np.int32)
        st, cl = mesh.starts.tolist(), col.tolist()
        for f in np.flatnonzero(vis).tolist():
            cv2.fillPoly(frame, [p16[st[f]:st[f + 1]]], cl[f], cv2.LINE_8, shift=4)
        _fill_ids(ids, p16, mesh, vid)

    def paint_crop(self, frame: np.ndarray, ids: np.ndarray, cam: FisheyeCamera, snap: dict,
                   i: int, row: ModelRow) -> None:
        """The model's lower body in the crop's paint, the crop at belt height, the model's
        cabin sides, and the crop's cabin band again at roof height."""
        vid = int(snap["id"][i])
        lk = self.cache[vid]
        if lk.prepared is None:
            crop = self.bank[lk.crop]
            if lk.flip:
                crop = crop[::-1, ::-1]
            if lk.mirror:
                crop = crop[::-1]
            crop = np.clip(crop * np.array(lk.jitter, np.float32), 0, 255).astype(np.uint8)
            paint = np.median(crop[crop.shape[0] // 4: -crop.shape[0] // 4 or None], axis=(0, 1))
            lk.prepared = (crop, paint)
        crop, paint = lk.prepared
        uv, vis, col, mesh = row.uv, row.vis, row.col, row.mesh
        starts = mesh.starts
        ratio = paint / np.maximum(snap["colour"][i].astype(float), 8.0)
        lower = mesh.centre[:, 2] < 0.62
        col = np.where((mesh.mat == PAINT)[:, None], np.clip(col * ratio, 0, 255), col)
        p16 = np.round(uv * 16).astype(np.int32)
        for f in np.nonzero(vis & lower)[0]:
            cv2.fillPoly(frame, [p16[starts[f]:starts[f + 1]]], col[f].tolist(), cv2.LINE_8,
                         shift=4)
        _fill_ids(ids, p16, mesh, vid)
        a0, a1, _ = mesh.BELT
        self._warp_crop(frame, ids, crop, row.extra_uv[0:4], a0, a1, vid)
        for f in np.nonzero(vis & ~lower & (np.abs(mesh.normal[:, 2]) < 0.7))[0]:
            poly = p16[starts[f]:starts[f + 1]]  # cabin sides: pillars and side windows
            cv2.fillPoly(frame, [poly], col[f].tolist(), cv2.LINE_8, shift=4)
        a0, a1, _ = mesh.band
        self._warp_crop(frame, ids, crop, row.extra_uv[4:8], a0, a1, vid, inset=0.12)

    def _warp_crop(self, frame, ids, crop, dst, a0: float, a1: float, vid: int,
                   inset: float = 0.0) -> None:
        """Warp the part ``a0..a1`` (share of the length, rear to front) of the crop onto the
        quad ``dst`` (pixels of its corners: rear-left, front-left, front-right, rear-right),
        with a soft rounded mask. Crop column 0 is the rear, row 0 the left side."""
        h, w = crop.shape[:2]
        dst = np.asarray(dst, np.float32)
        src = np.array([[a0 * w, 0], [a1 * w, 0], [a1 * w, h], [a0 * w, h]], np.float32)
        Hf, Wf = frame.shape[:2]
        u0, v0 = np.floor(np.maximum(dst.min(0) - 1, 0)).astype(int)
        u1, v1 = np.ceil(np.minimum(dst.max(0) + 2, [Wf, Hf])).astype(int)
        if u1 - u0 < 2 or v1 - v0 < 2:
            return
        M = cv2.getPerspectiveTransform(src, dst - np.array([u0, v0], np.float32))
        size = (int(u1 - u0), int(v1 - v0))
        img = cv2.warpPerspective(crop, M, size, flags=cv2.INTER_AREA
                                  if (u1 - u0) * (v1 - v0) < 0.5 * w * h else cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REPLICATE)
        a = _round_mask(h, w, a0, a1, inset)
        am = cv2.warpPerspective(a, M, size, flags=cv2.INTER_LINEAR)
        roi = frame[v0:v1, u0:u1]
        roi[:] = cv2.blendLinear(img, roi, am, 1.0 - am)
        ids[v0:v1, u0:u1][am > 0.5] = vid


def _fill_ids(ids: np.ndarray, p16: np.ndarray, mesh: Mesh, vid: int) -> None:
    """The silhouette: the union of the projections of the mesh's convex solids, each the
    convex hull of its projected points (one polygon per solid; faces of one call to
    ``fillPoly`` would cancel where they overlap)."""
    for a, b in mesh.parts:
        hull = cv2.convexHull(p16[a:b])
        cv2.fillConvexPoly(ids, hull, vid, cv2.LINE_8, shift=4)


_MASKS: dict[tuple, np.ndarray] = {}


def _round_mask(h: int, w: int, a0: float, a1: float, inset: float) -> np.ndarray:
    """Soft alpha of a car seen from above: a rounded rectangle (corners ~ 28 % of the width),
    feathered over a pixel; columns outside ``a0..a1`` and an ``inset`` share at the sides
    (the cabin band) fade out."""
    key = (h, w, round(a0, 3), round(a1, 3), round(inset, 3))
    m = _MASKS.get(key)
    if m is not None:
        return m
    m = np.zeros((h * 4, w * 4), np.uint8)
    r = int(0.28 * h * 4)
    yi = int(inset * h * 4)
    x0, x1 = int(a0 * w * 4), int(a1 * w * 4) - 1
    cv2.rectangle(m, (x0 + r, yi), (x1 - r, h * 4 - 1 - yi), 255, -1)
    cv2.rectangle(m, (x0, yi + r), (x1, h * 4 - 1 - yi - r), 255, -1)
    for cx in (x0 + r, x1 - r):
        for cy in (yi + r, h * 4 - 1 - yi - r):
            cv2.circle(m, (cx, cy), r, 255, -1)
    m = cv2.resize(m, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    m = cv2.GaussianBlur(m, (0, 0), 0.7 + 2.0 * inset)
    _MASKS[key] = m
    return m
