"""The contour detector (the thesis' path): background model -> blobs (split by the tracker's
predictions) -> footprints on the road (heading prior from the matching predicted track).

It owns its background model (a saved one restores it; an oracle passes a ground-truth one) and
gives the scene interpreter the cleaned silhouettes and the model's shadow labels.
"""

from __future__ import annotations

import time
from functools import partial

import cv2
import numpy as np

from ..config import Config
from ..geometry.camera import FisheyeCamera
from ..objects import Blob, Detection, Track
from ..vision.background import BackgroundModel
from ..vision.detect import BlobDetector
from ..vision.localise import Localiser, height_for_length
from .held import HeldBackground
from .stage import Footprints, SceneLabels

# a predicted track lends its heading to the localiser once it has this many hits: a younger
# one's heading is still its first footprint's yaw, which would only echo the localiser
HEADING_PRIOR_MIN_HITS = 3
# a predicted track's image position belongs to a blob inside its box grown by this fraction of
# the box size on each side
PRIOR_BOX_MARGIN = 0.25


class ContourDetector:
    name = "contour"
    keeps_background = True
    labels = ("vehicle", "shadow")

    def __init__(self, cfg: Config, cam: FisheyeCamera, roi: np.ndarray | None,
                 background: BackgroundModel) -> None:
        self.dc = cfg.detection
        self.cc = cfg.detection.contour
        self.loc_cfg = cfg.localisation
        self.shape = (cfg.camera.height, cfg.camera.width)
        self.bg = HeldBackground(background, cfg.background.hold, self._draw_held)
        self.blobs = BlobDetector(self.cc, cam.pixel_area_map, roi)
        self.localiser = Localiser(cfg.localisation, cam)

    def detect(self, frame: np.ndarray, pred: list[Track], t: float, timings: dict[str, float],
               defer_learning: bool = False) -> Footprints:
        t0 = time.perf_counter()
        mask = self.bg.classify(frame, defer_learning)
        t1 = time.perf_counter()
        timings["background"] = t1 - t0
        model = self.bg.model
        priors = self._priors_px(pred)
        det_mask = model.detect_mask
        blobs, clean = self.blobs.detect(mask if det_mask is None else det_mask, priors)
        dets, every = [], []  # every: also those too big for one vehicle (the interpreter's)
        for b in blobs:
            for d in self.localiser.locate_all(b, self._heading_prior(b, pred, priors)):
                every.append(d)
                # a footprint no vehicle has (a ghost region, a whole merged queue) is not
                # reported as one vehicle somewhere in its middle
                if d.length <= self.dc.max_length_m and d.width <= self.dc.max_width_m:
                    dets.append(d)
        timings["detection"] = time.perf_counter() - t1
        if not self.cc.fill_holes:
            out = lambda _dets, m=mask: m  # noqa: E731
        elif det_mask is not None:  # the output mask, cleaned the same way
            out = lambda _dets, f=partial(self.blobs.filled, mask): f()  # noqa: E731
        else:
            out = lambda _dets, m=clean: m  # noqa: E731
        return Footprints(dets, every, every, out, SceneLabels(clean, model.shadow_mask),
                          model.shadow_mask)

    def settle(self, tracks: list[Track], dets: list[Detection], timings: dict[str, float]
               ) -> None:
        self.bg.settle(tracks, dets, timings)

    def learn(self) -> None:
        self.bg.learn()

    def background_image(self) -> np.ndarray:
        return self.bg.model.background()

    # ------------------------------------------------------------------ helpers
    def _draw_held(self, held: list[Detection]) -> np.ndarray:
        """The held vehicles' blobs (rspu.track.travel)."""
        m = np.zeros(self.shape, np.uint8)
        cv2.drawContours(m, [d.blob.contour for d in held if d.blob is not None], -1, 255,
                         cv2.FILLED)
        return m

    def _priors_px(self, pred: list[Track]) -> np.ndarray:
        if not pred:
            return np.zeros((0, 2))
        xs = np.array([p.x for p in pred])
        ys = np.array([p.y for p in pred])
        hs = np.array([height_for_length(p.length, self.loc_cfg) for p in pred])
        return self.localiser.predicted_px(xs, ys, hs)

    @staticmethod
    def _heading_prior(blob: Blob, pred: list[Track], priors: np.ndarray) -> float | None:
        """Heading of the predicted track whose image position falls in (or nearest to) the blob."""
        if not pred:
            return None
        x, y, w, h = blob.bbox
        u, v = priors[:, 0], priors[:, 1]
        mw, mh = PRIOR_BOX_MARGIN * w, PRIOR_BOX_MARGIN * h
        near = (u >= x - mw) & (u <= x + w + mw) & (v >= y - mh) & (v <= y + h + mh)
        if not near.any():
            return None
        cx, cy = blob.centroid_px
        d = np.where(near, (u - cx) ** 2 + (v - cy) ** 2, np.inf)
        best = pred[int(np.argmin(d))]
        return best.heading_deg if best.hits >= HEADING_PRIOR_MIN_HITS else None
