"""``[detection]``: which footprint detector runs (``method``) and each detector's own keys in its
subsection: ``[detection.contour]`` (blobs from the background model's mask, rspu.vision) and
``[detection.learned]`` (the footprint network, rspu.detector)."""

from __future__ import annotations

from typing import Annotated, Literal

from msgspec import Meta

from .base import KERNEL_MAX_PX, NonNegInt, Pos, Section, Unit, doc


class ContourDetectionConfig(Section):
    """The contour detector: blobs from the background model's mask (rspu.vision.detect)."""

    morph_open_px: Annotated[NonNegInt, Meta(le=KERNEL_MAX_PX),
                             doc("opening kernel before contours (px)")] = 3
    morph_close_px: Annotated[NonNegInt, Meta(le=KERNEL_MAX_PX),
                              doc("closing kernel before contours (px)")] = 7
    fill_holes: Annotated[bool, doc("fill holes inside blobs (also in the output mask)")] = True
    min_area_m2: Annotated[Pos, Meta(le=500.0),
                           doc("smallest footprint on the road; converted per pixel by "
                               "distance")] = 1.5
    max_area_m2: Annotated[Pos, Meta(le=1000.0), doc("largest footprint on the road")] = 60.0
    split_merged: Annotated[bool, doc("split blobs at concave points / tracker "
                                      "predictions")] = True


class LearnedDetectionConfig(Section):
    """The learned detector: the footprint network on the road-plane image (rspu.detector)."""

    model: Annotated[str, doc("the ONNX model file (its .json description beside it); empty = "
                              "the model shipped with rspu")] = ""
    backend: Annotated[Literal["opencv", "onnxruntime"],
                       doc("what runs the network (onnxruntime only if installed)")] = "opencv"
    score_threshold: Annotated[Unit, doc("smallest centre score that starts a new track (0 = "
                                         "the model's own)")] = 0.0
    keep_threshold: Annotated[Unit, doc("weaker detections (down to this score) are kept only "
                                        "near a confirmed track's prediction: they keep a "
                                        "vehicle, they never start one (0 = off)")] = 0.0
    keep_radius_m: Annotated[Pos, Meta(le=20.0), doc("how near to the prediction (m)")] = 2.0


class DetectionConfig(Section):
    """Which footprint detector runs, and the size of one vehicle's footprint (both detectors and
    the scene interpreter)."""

    method: Annotated[Literal["contour", "learned"],
                      doc("contour = footprints from the background model's silhouettes (the "
                          "thesis' method, [detection.contour]); learned = the footprint "
                          "network on the road-plane image ([detection.learned]; no background "
                          "model runs unless the scene interpreter needs its labels)")] = "contour"
    max_length_m: Annotated[Pos, Meta(le=100.0),
                            doc("footprints longer than any vehicle are not one vehicle")] = 16.0
    max_width_m: Annotated[Pos, Meta(le=20.0),
                           doc("footprints wider than any vehicle are not one vehicle")] = 4.5
    contour: ContourDetectionConfig = ContourDetectionConfig()
    learned: LearnedDetectionConfig = LearnedDetectionConfig()
