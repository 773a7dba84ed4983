"""``[detection]``: blobs from the mask and the footprints kept."""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta

from .base import KERNEL_MAX_PX, NonNegInt, Pos, Section, doc


class DetectionConfig(Section):
    """Blobs from the mask (rspu.vision.detect) and the footprints kept (rspu.pipeline)."""

    morph_open_px: Annotated[NonNegInt, Meta(le=KERNEL_MAX_PX),
                             doc("opening kernel before contours (px)")] = 3
    morph_close_px: Annotated[NonNegInt, Meta(le=KERNEL_MAX_PX),
                              doc("closing kernel before contours (px)")] = 7
    fill_holes: Annotated[bool, doc("fill holes inside blobs (also in the output mask)")] = True
    min_area_m2: Annotated[Pos, Meta(le=500.0),
                           doc("smallest footprint on the road; converted per pixel by "
                               "distance")] = 1.5
    max_area_m2: Annotated[Pos, Meta(le=1000.0), doc("largest footprint on the road")] = 60.0
    max_length_m: Annotated[Pos, Meta(le=100.0),
                            doc("footprints longer than any vehicle are dropped")] = 16.0
    max_width_m: Annotated[Pos, Meta(le=20.0),
                           doc("footprints wider than any vehicle are dropped")] = 4.5
    split_merged: Annotated[bool, doc("split blobs at concave points / tracker "
                                      "predictions")] = True
