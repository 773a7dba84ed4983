"""``[background]`` and its subsections: the background model, shadows, what is held."""

from __future__ import annotations

from typing import Annotated, Literal

from msgspec import Meta

from .base import KERNEL_MAX_PX, NonNeg, NonNegInt, Pos, PosInt, Section, Unit, doc


class CascadeConfig(Section):
    """Parameters of the thesis' Algorithm 1 (AFD -> g1 -> g2 -> AFD -> g3) and our additions."""

    scale: Annotated[float, Meta(gt=0.05, le=1.0), doc("the background is modelled at this "
                                                       "scale of the frame")] = 0.5
    lr: Annotated[Unit, doc("AFD learning rate (eq. 3.2)")] = 0.05
    afd_threshold: Annotated[Pos, Meta(le=442.0),
                             doc("sqrt of the eq. 3.1 squared-RGB-distance threshold")] = 30.0
    g_lr: Annotated[Unit, doc("learning rate of the GMM modules g1, g3")] = 0.01
    g2_lr: Annotated[Unit, doc("learning rate of g2 (raw frames): how fast light changes are "
                               "learned")] = 0.005
    k_sigma: Annotated[Pos, Meta(le=10.0),
                       doc("||Z - mu|| < k sigma matches a component (eq. 3.4)")] = 2.5
    morph_px: Annotated[NonNegInt, Meta(le=KERNEL_MAX_PX),
                        doc("MorphoTrans kernel size (Algorithm 1 steps 6, 12)")] = 3
    g_every: Annotated[int, Meta(ge=1, le=4), doc("GMM modules update every n-th frame (at n x "
                                                  "their rate)")] = 2
    min_model_px: Annotated[PosInt, Meta(le=8192),
                            doc("the model's longer side is at least this (small videos: "
                                "full resolution)")] = 320
    sigma_min: Annotated[Pos, Meta(le=128.0),
                         doc("variance floor of the Gaussian modules (grey levels)")] = 3.0
    fg_threshold: Annotated[Pos, Meta(le=442.0),
                            doc("final foreground: RGB distance of frame to background")] = 22.0
    gain_cell_px: Annotated[PosInt, Meta(le=512),
                            doc("illumination gain field: one cell per this many model "
                                "pixels")] = 16
    gain_sigma_cells: Annotated[Pos, Meta(le=32.0),
                                doc("smoothing of the gain field (cells)")] = 2.0
    gain_max_step: Annotated[Unit, doc("largest per-frame relative illumination change "
                                       "followed")] = 0.08
    dark_luma: Annotated[NonNeg, Meta(le=255.0),
                         doc("below this background luma the threshold shrinks ~sqrt "
                             "(0 = off)")] = 110.0
    blink_lr: Annotated[Unit, doc("EMA rate of the per-pixel blink (flicker) rate")] = 0.02
    blink_gain: Annotated[NonNeg, Meta(le=100.0),
                          doc("threshold x (1 + blink_gain * blink_rate): swaying "
                              "vegetation")] = 5.0
    ghost_every: Annotated[NonNegInt, Meta(le=10000),
                           doc("frames between ghost checks (0 = never)")] = 5
    ghost_edge_ratio: Annotated[Pos, Meta(le=100.0),
                                doc("outline edge fraction background/frame above which a "
                                    "blob is a ghost")] = 1.5
    ghost_checks: Annotated[PosInt, Meta(le=1000),
                            doc("consecutive static-foreground checks before the edge "
                                "test")] = 3
    ghost_held_ratio: Annotated[NonNeg, Meta(le=100.0), doc(">0: held ghosts are reset on this x "
                                            "ghost_edge_ratio evidence")] = 0.0
    fade_frames: Annotated[NonNegInt, Meta(le=10_000_000),
                           doc("static, un-held foreground older than this is learned "
                               "(0 = never)")] = 1800


class StockConfig(Section):
    """OpenCV's MOG2/KNN subtractors (method = "mog2" / "knn"), for comparison."""

    history: Annotated[PosInt, Meta(le=100_000), doc("frames of history (mog2, knn)")] = 500
    var_threshold: Annotated[Pos, Meta(le=10_000.0), doc("MOG2 varThreshold")] = 16.0
    dist2_threshold: Annotated[Pos, Meta(le=195_075.0), doc("KNN dist2Threshold")] = 400.0


class ShadowConfig(Section):
    """Cast-shadow removal (rspu.vision.shadow): darker, same chromaticity, same texture."""

    enabled: Annotated[bool, doc("remove cast shadows from the output mask")] = True
    ratio_min: Annotated[Unit, doc("a shadow is darker than the background by a ratio of at "
                                   "least this...")] = 0.35
    ratio_max: Annotated[Unit, doc("...and at most this")] = 0.9
    chroma: Annotated[Unit, doc("max relative per-channel ratio deviation (same "
                                "chromaticity)")] = 0.08
    texture: Annotated[Pos, Meta(le=255.0),
                       doc("max mean gradient difference (grey levels/px) (same "
                           "texture)")] = 6.0
    light_max: Annotated[NonNeg, Meta(le=10.0),
                         doc("also drop pure brightenings up to this ratio (0 = "
                             "off)")] = 1.6
    texture_win: Annotated[PosInt, Meta(le=KERNEL_MAX_PX),
                           doc("texture also passes if a 5x5 window within this (px) "
                               "does...")] = 5
    texture_cap: Annotated[Pos, Meta(le=10.0),
                           doc("...and the pixel's own window misses by less than this "
                               "factor")] = 1.3
    adapt: Annotated[bool, doc("learn the scene's shadow ratio; darker 'shadow' stays "
                               "foreground")] = False
    adapt_lr: Annotated[Unit, doc("EMA rate of that estimate (per frame with enough "
                                  "shadow)")] = 0.05
    grow_px: Annotated[NonNegInt, Meta(le=KERNEL_MAX_PX),
                       doc("penumbra: shadow spreads this far into darker same-chroma "
                           "foreground")] = 0
    # Footprints need the whole shadow gone, even if dark-grey paint goes with it; the output
    # mask keeps the texture test (pixel recall).
    detect_chroma: Annotated[Unit, doc("detection mask: shadows removed without the texture test "
                                       "at this chroma tolerance (0 = detect on the output "
                                       "mask)")] = 0.12


class HoldConfig(Section):
    """Which tracked vehicles the background must not learn (rspu.track.travel)."""

    after_m: Annotated[NonNeg, Meta(le=1000.0),
                       doc("vehicles that travelled this far from where they were first "
                           "seen are held (0: hold all)")] = 6.0
    # A footprint larger than a single vehicle is a merged blob or a ghost region: holding it
    # would freeze a large part of the background.
    max_length_m: Annotated[Pos, Meta(le=100.0),
                            doc("footprints longer than this are not held")] = 14.0
    max_width_m: Annotated[Pos, Meta(le=20.0),
                           doc("footprints wider than this are not held")] = 4.0


class BackgroundConfig(Section):
    """The background model (rspu.vision) and its final foreground mask."""

    method: Annotated[Literal["cascade", "mog2", "knn"],
                      doc("cascade (the thesis' Algorithm 1) or a stock OpenCV subtractor")] = \
        "cascade"
    bootstrap_frames: Annotated[NonNegInt, Meta(le=100_000),
                                doc("frames used to build the initial "
                                    "background")] = 30
    image: Annotated[str, doc("saved background to start from (skips the bootstrap)")] = ""
    save_path: Annotated[str, doc("where the service saves its background (periodically and on "
                                  "shutdown); reused at start")] = ""
    open_px: Annotated[NonNegInt, Meta(le=KERNEL_MAX_PX),
                       doc("final opening of the output mask (all methods)")] = 3
    cascade: CascadeConfig = CascadeConfig()
    stock: StockConfig = StockConfig()
    shadow: ShadowConfig = ShadowConfig()
    hold: HoldConfig = HoldConfig()
