"""Typed site configuration.

The TOML file is decoded straight into frozen msgspec Structs, so unknown keys and out-of-range
values fail at load time with the key path (``camera.K``, ``background.cascade.lr``) in the
message. Sections are nested by concern (``[background.shadow]``, ``[tracking.gates]``, ...);
every field carries a one-line description (``doc(...)``) that ``rspu check-config --explain``
prints. ``[site]``, ``[camera]``, ``[roi]``, ``[source]``, ``[zenoh]`` and ``[metrics]`` are a
contract other tools write: their names and meaning must not change. A key that moved to another
place is an error that names its new place (``MOVED``).
"""

from __future__ import annotations

import math
import re
import tomllib
import typing
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import msgspec.inspect
from msgspec import Meta, Struct, field

from .interpret.config import InterpretConfig


def doc(text: str) -> Meta:
    """The one-line description of a config field (shown by ``rspu check-config --explain``)."""
    return Meta(description=text)


Lat = Annotated[float, Meta(ge=-90.0, le=90.0)]
Lon = Annotated[float, Meta(ge=-180.0, le=180.0)]
Pos = Annotated[float, Meta(gt=0.0)]
NonNeg = Annotated[float, Meta(ge=0.0)]
Unit = Annotated[float, Meta(ge=0.0, le=1.0)]
PosInt = Annotated[int, Meta(ge=1)]
NonNegInt = Annotated[int, Meta(ge=0)]
Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3)]
Point2 = Annotated[list[float], Meta(min_length=2, max_length=2)]


class ConfigError(Exception):
    """A config problem: ``path`` names the key (dotted), ``reason`` says what is wrong."""

    def __init__(self, path: str, reason: str, file: str | None = None) -> None:
        self.path, self.reason, self.file = path, reason, file
        where = f"{file}: " if file else ""
        super().__init__(f"{where}{path or '<root>'}: {reason}")


class _S(Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """Base for every config section: unknown keys are errors, instances are immutable."""


# ==================================================================== the operator's contract
class SiteConfig(_S):
    """Where the camera is: the local ENU origin on the road surface under it."""

    id: Annotated[str, Meta(pattern=r"^[A-Za-z0-9_\-]+$", min_length=1, max_length=64),
                  doc("site name, used in topic names rspu/<id>/tracks, /status, /alive")] = "demo"
    latitude: Annotated[Lat, doc("WGS84 latitude of the local origin (deg)")] = 33.97562
    longitude: Annotated[Lon, doc("WGS84 longitude of the local origin (deg)")] = -117.32797
    altitude_m: Annotated[float, Meta(ge=-500.0, le=9000.0),
                          doc("ellipsoidal height of the local origin (m)")] = 300.0


class CameraConfig(_S):
    """The fisheye model (OpenCV cv2.fisheye, Kannala-Brandt) and its pose."""

    model: Annotated[Literal["fisheye"], doc("camera model (only fisheye)")] = "fisheye"
    width: Annotated[int, Meta(ge=16, le=8192), doc("image width (px)")] = 960
    height: Annotated[int, Meta(ge=16, le=8192), doc("image height (px)")] = 960
    K: Annotated[list[Vec3], Meta(min_length=3, max_length=3),
                 doc("intrinsics [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]")] = field(
        default_factory=lambda: [[310.0, 0.0, 479.5], [0.0, 310.0, 479.5], [0.0, 0.0, 1.0]]
    )
    D: Annotated[list[float], Meta(min_length=4, max_length=4),
                 doc("fisheye distortion k1..k4 (the thesis' r(theta) polynomial)")] = field(
        default_factory=lambda: [0.0, 0.0, 0.0, 0.0]
    )
    rvec: Annotated[Vec3, doc("world -> camera rotation (Rodrigues); world = local ENU")] = field(
        default_factory=lambda: [3.14159265, 0.0, 0.0])
    tvec: Annotated[Vec3, doc("world -> camera translation: x_cam = R x_world + t (m)")] = field(
        default_factory=lambda: [0.0, 0.0, 9.5])

    def __post_init__(self) -> None:
        k = self.K
        if k[0][0] <= 0 or k[1][1] <= 0:
            raise ValueError("K: focal lengths K[0][0], K[1][1] must be > 0")
        if k[2] != [0.0, 0.0, 1.0] or k[1][0] != 0.0:
            raise ValueError("K: must be [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]")
        if not (0.0 <= k[0][2] <= self.width and 0.0 <= k[1][2] <= self.height):
            raise ValueError(f"K: principal point ({k[0][2]:g}, {k[1][2]:g}) is outside the "
                             f"{self.width}x{self.height} image")
        h = camera_height_m(self.rvec, self.tvec)
        if not h > MIN_CAMERA_HEIGHT_M:
            raise ValueError(f"tvec: the camera centre (-R^T tvec) is {h:.2f} m above the road; "
                             f"a pole-mounted camera is above it (> {MIN_CAMERA_HEIGHT_M} m): check "
                             "rvec/tvec (world -> camera, `rspu calibrate pose` writes both)")


MIN_CAMERA_HEIGHT_M = 0.5


def camera_height_m(rvec: list[float], tvec: list[float]) -> float:
    """Height of the camera centre C = -R^T t above the road plane (z = 0), R = Rodrigues(rvec)."""
    theta = math.sqrt(sum(x * x for x in rvec))
    if theta < 1e-12:
        col2 = (0.0, 0.0, 1.0)  # third column of R = I
    else:
        kx, ky, kz = (x / theta for x in rvec)
        c, s_, v = math.cos(theta), math.sin(theta), 1.0 - math.cos(theta)
        col2 = (kx * kz * v + ky * s_, ky * kz * v - kx * s_, c + kz * kz * v)  # R[:, 2]
    return -sum(col2[i] * tvec[i] for i in range(3))


class RoiConfig(_S):
    """Where vehicles can be. Empty = the whole image inside the fisheye circle."""

    polygons_px: Annotated[list[list[Point2]], doc("image polygons [[[u, v], ...], ...] (px)")] = []
    polygons_enu: Annotated[list[list[Point2]],
                            doc("road-plane polygons [[[x, y], ...], ...] (ENU m)")] = []
    png: Annotated[str, doc("0/255 mask image, camera size; combined (AND) with the polygons")] = ""
    max_range_m: Annotated[Pos, doc("ground distance from the pole beyond which nothing is "
                                    "detected (m)")] = 80.0


class SourceConfig(_S):
    """Frame ingest (rspu.service.source): rtsp(s)/http camera URL, video file, or image folder."""

    url: Annotated[str, doc("rtsp://user:pass@host/path, a video file (or file://), or an image "
                            "folder")] = ""
    realtime: Annotated[bool, doc("files/folders: pace at their frame rate and keep only the "
                                  "newest frame")] = True
    loop: Annotated[bool, doc("files/folders: restart at the end (seq keeps increasing)")] = False
    # The backoff cap bounds how long after the camera comes back the first frame arrives
    # (<= cap + ~1 s to open and get a key frame).
    reconnect_min_s: Annotated[Pos, doc("first reconnect delay (capped exponential backoff)")] = 0.5
    reconnect_max_s: Annotated[Pos, doc("largest reconnect delay")] = 1.0
    stall_timeout_s: Annotated[Pos, doc("no frame for this long = camera stalled")] = 1.5
    open_timeout_s: Annotated[Pos, doc("FFmpeg open timeout (CAP_PROP_OPEN_TIMEOUT_MSEC)")] = 3.0
    read_timeout_s: Annotated[Pos, doc("FFmpeg read timeout (CAP_PROP_READ_TIMEOUT_MSEC)")] = 2.0
    transport: Annotated[Literal["tcp", "udp"], doc("RTSP transport")] = "tcp"
    probe_s: Annotated[float, Meta(ge=0.0, le=10.0),
                       doc("FFmpeg analyzeduration at open (s)")] = 0.5
    ffmpeg_options: Annotated[str, doc('extra "key;value|key;value" FFmpeg options for live '
                                       'sources')] = ""
    fps: Annotated[float, Meta(gt=0.0, le=240.0),
                   doc("camera frame rate: the tracker's clock (t = seq / fps); paces image "
                       "folders and files that state none")] = 10.0

    def __post_init__(self) -> None:
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s: must be >= reconnect_min_s")


class ZenohConfig(_S):
    """How tracks leave the box (rspu.service.publish)."""

    mode: Annotated[Literal["peer", "client"], doc("peer, or client (then connect to a "
                                                    "router)")] = "peer"
    listen: Annotated[list[str], doc("endpoints to listen on")] = field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: Annotated[list[str], doc("endpoints to connect to (routers, peers)")] = []
    config_file: Annotated[str, doc("optional Zenoh JSON5 file applied first")] = ""
    multicast_scouting: Annotated[bool, doc("find peers by multicast")] = False


class MetricsConfig(_S):
    """The Prometheus exporter (rspu.service.metrics)."""

    listen: Annotated[str, doc('HOST:PORT of the /metrics endpoint; "" disables it')] = \
        "127.0.0.1:9108"

    def __post_init__(self) -> None:
        if self.listen and not re.fullmatch(r"\[?[0-9A-Za-z.:\-]*\]?:\d{1,5}", self.listen):
            raise ValueError("listen: expected HOST:PORT (or empty to disable)")


# ==================================================================== vision
class CascadeConfig(_S):
    """Parameters of the thesis' Algorithm 1 (AFD -> g1 -> g2 -> AFD -> g3) and our additions."""

    scale: Annotated[float, Meta(gt=0.05, le=1.0), doc("the background is modelled at this "
                                                       "scale of the frame")] = 0.5
    lr: Annotated[Unit, doc("AFD learning rate (eq. 3.2)")] = 0.05
    afd_threshold: Annotated[Pos, doc("sqrt of the eq. 3.1 squared-RGB-distance threshold")] = 30.0
    g_lr: Annotated[Unit, doc("learning rate of the GMM modules g1, g3")] = 0.01
    g2_lr: Annotated[Unit, doc("learning rate of g2 (raw frames): how fast light changes are "
                               "learned")] = 0.005
    k_sigma: Annotated[Pos, doc("||Z - mu|| < k sigma matches a component (eq. 3.4)")] = 2.5
    morph_px: Annotated[NonNegInt, doc("MorphoTrans kernel size (Algorithm 1 steps 6, 12)")] = 3
    g_every: Annotated[int, Meta(ge=1, le=4), doc("GMM modules update every n-th frame (at n x "
                                                  "their rate)")] = 2
    min_model_px: Annotated[PosInt, doc("the model's longer side is at least this (small videos: "
                                        "full resolution)")] = 320
    sigma_min: Annotated[Pos, doc("variance floor of the Gaussian modules (grey levels)")] = 3.0
    fg_threshold: Annotated[Pos, doc("final foreground: RGB distance of frame to background")] = 22.0
    gain_cell_px: Annotated[PosInt, doc("illumination gain field: one cell per this many model "
                                        "pixels")] = 16
    gain_sigma_cells: Annotated[Pos, doc("smoothing of the gain field (cells)")] = 2.0
    gain_max_step: Annotated[Unit, doc("largest per-frame relative illumination change "
                                       "followed")] = 0.08
    dark_luma: Annotated[NonNeg, doc("below this background luma the threshold shrinks ~sqrt "
                                     "(0 = off)")] = 110.0
    blink_lr: Annotated[Unit, doc("EMA rate of the per-pixel blink (flicker) rate")] = 0.02
    blink_gain: Annotated[NonNeg, doc("threshold x (1 + blink_gain * blink_rate): swaying "
                                      "vegetation")] = 5.0
    ghost_every: Annotated[NonNegInt, doc("frames between ghost checks (0 = never)")] = 5
    ghost_edge_ratio: Annotated[Pos, doc("outline edge fraction background/frame above which a "
                                         "blob is a ghost")] = 1.5
    ghost_checks: Annotated[PosInt, doc("consecutive static-foreground checks before the edge "
                                        "test")] = 3
    ghost_held_ratio: Annotated[NonNeg, doc(">0: held ghosts are reset on this x "
                                            "ghost_edge_ratio evidence")] = 0.0
    fade_frames: Annotated[NonNegInt, doc("static, un-held foreground older than this is learned "
                                          "(0 = never)")] = 1800


class StockConfig(_S):
    """OpenCV's MOG2/KNN subtractors (method = "mog2" / "knn"), for comparison."""

    history: Annotated[PosInt, doc("frames of history (mog2, knn)")] = 500
    var_threshold: Annotated[Pos, doc("MOG2 varThreshold")] = 16.0
    dist2_threshold: Annotated[Pos, doc("KNN dist2Threshold")] = 400.0


class ShadowConfig(_S):
    """Cast-shadow removal (rspu.vision.shadow): darker, same chromaticity, same texture."""

    enabled: Annotated[bool, doc("remove cast shadows from the output mask")] = True
    ratio_min: Annotated[Unit, doc("a shadow is darker than the background by a ratio of at "
                                   "least this...")] = 0.35
    ratio_max: Annotated[Unit, doc("...and at most this")] = 0.9
    chroma: Annotated[Unit, doc("max relative per-channel ratio deviation (same "
                                "chromaticity)")] = 0.08
    texture: Annotated[Pos, doc("max mean gradient difference (grey levels/px) (same "
                                "texture)")] = 6.0
    light_max: Annotated[NonNeg, doc("also drop pure brightenings up to this ratio (0 = "
                                     "off)")] = 1.6
    texture_win: Annotated[PosInt, doc("texture also passes if a 5x5 window within this (px) "
                                       "does...")] = 5
    texture_cap: Annotated[Pos, doc("...and the pixel's own window misses by less than this "
                                    "factor")] = 1.3
    adapt: Annotated[bool, doc("learn the scene's shadow ratio; darker 'shadow' stays "
                               "foreground")] = False
    adapt_lr: Annotated[Unit, doc("EMA rate of that estimate (per frame with enough "
                                  "shadow)")] = 0.05
    grow_px: Annotated[NonNegInt, doc("penumbra: shadow spreads this far into darker same-chroma "
                                      "foreground")] = 0
    # Footprints need the whole shadow gone, even if dark-grey paint goes with it; the output
    # mask keeps the texture test (pixel recall).
    detect_chroma: Annotated[Unit, doc("detection mask: shadows removed without the texture test "
                                       "at this chroma tolerance (0 = detect on the output "
                                       "mask)")] = 0.12


class HoldConfig(_S):
    """Which tracked vehicles the background must not learn (rspu.track.travel)."""

    after_m: Annotated[NonNeg, doc("vehicles that travelled this far from where they were first "
                                   "seen are held (0: hold all)")] = 6.0
    # A footprint larger than a single vehicle is a merged blob or a ghost region: holding it
    # would freeze a large part of the background.
    max_length_m: Annotated[Pos, doc("footprints longer than this are not held")] = 14.0
    max_width_m: Annotated[Pos, doc("footprints wider than this are not held")] = 4.0


class BackgroundConfig(_S):
    """The background model (rspu.vision) and its final foreground mask."""

    method: Annotated[Literal["cascade", "mog2", "knn"],
                      doc("cascade (the thesis' Algorithm 1) or a stock OpenCV subtractor")] = \
        "cascade"
    bootstrap_frames: Annotated[NonNegInt, doc("frames used to build the initial "
                                               "background")] = 30
    image: Annotated[str, doc("saved background to start from (skips the bootstrap)")] = ""
    save_path: Annotated[str, doc("where the service saves its background (periodically and on "
                                  "shutdown); reused at start")] = ""
    open_px: Annotated[NonNegInt, doc("final opening of the output mask (all methods)")] = 3
    cascade: CascadeConfig = CascadeConfig()
    stock: StockConfig = StockConfig()
    shadow: ShadowConfig = ShadowConfig()
    hold: HoldConfig = HoldConfig()


class DetectionConfig(_S):
    """Blobs from the mask (rspu.vision.detect) and the footprints kept (rspu.pipeline)."""

    method: Annotated[Literal["contour", "learned"],
                      doc("contour = footprints from the background model's silhouettes (the "
                          "thesis' method); learned = the footprint network on the road-plane "
                          "image (rspu.detector; the background model is not run)")] = "contour"
    model: Annotated[str, doc("learned: the ONNX model file (its .json description beside "
                              "it); empty = the model shipped with rspu")] = ""
    backend: Annotated[Literal["opencv", "onnxruntime"],
                       doc("learned: what runs the network (onnxruntime only if installed)")
                       ] = "opencv"
    score_threshold: Annotated[Unit, doc("learned: smallest centre score reported as a vehicle "
                                         "(0 = the model's own)")] = 0.0
    morph_open_px: Annotated[NonNegInt, doc("opening kernel before contours (px)")] = 3
    morph_close_px: Annotated[NonNegInt, doc("closing kernel before contours (px)")] = 7
    fill_holes: Annotated[bool, doc("fill holes inside blobs (also in the output mask)")] = True
    min_area_m2: Annotated[Pos, doc("smallest footprint on the road; converted per pixel by "
                                    "distance")] = 1.5
    max_area_m2: Annotated[Pos, doc("largest footprint on the road")] = 60.0
    max_length_m: Annotated[Pos, doc("footprints longer than any vehicle are dropped")] = 16.0
    max_width_m: Annotated[Pos, doc("footprints wider than any vehicle are dropped")] = 4.5
    split_merged: Annotated[bool, doc("split blobs at concave points / tracker "
                                      "predictions")] = True


class LocalisationConfig(_S):
    """Blob -> footprint on the road (rspu.vision.localise)."""

    method: Annotated[Literal["centroid", "chassis", "box3d"],
                      doc("centroid ray-cast, the thesis' chassis correction, or a 3-D box "
                          "fit")] = "box3d"
    h_min_m: Annotated[NonNeg, doc("eq. 3.6 smallest predefined vehicle height (m)")] = 1.2
    h_max_m: Annotated[NonNeg, doc("eq. 3.6 largest predefined vehicle height (m)")] = 1.8
    default_height_m: Annotated[Pos, doc("height assumed for a vehicle of unknown size (m)")] = 1.5
    heights_m: Annotated[list[Pos], Meta(min_length=1, max_length=8),
                         doc("box3d: heights tried per blob (car, van, truck/bus); the best "
                             "silhouette fit wins")] = field(
        default_factory=lambda: [1.5, 2.2, 3.1])
    split_queues: Annotated[bool, doc("cut footprints too long/wide for one vehicle into "
                                      "car-sized pieces")] = False


# ==================================================================== tracking
class MotionConfig(_S):
    """The IMM filter's models (rspu.track.kalman) and a new track's prior."""

    imm_models: Annotated[Literal["cv2", "cv_ca", "cv2_ca", "zv_cv_ca", "zv_cv2_ca"],
                          doc("model set: quiet CV + manoeuvring CV and/or CA, optionally "
                              "zero-velocity")] = "zv_cv2_ca"
    process_noise_low: Annotated[Pos, doc("acceleration std of the quiet CV model (cruise, "
                                          "stopped) (m/s^2)")] = 0.15
    process_noise: Annotated[Pos, doc("acceleration std of the manoeuvring CV model "
                                      "(m/s^2)")] = 2.0
    jerk_noise: Annotated[Pos, doc("jerk std of the constant-acceleration model (m/s^3)")] = 3.0
    zv_noise: Annotated[Pos, doc("position random walk of the zero-velocity model "
                                 "(m/sqrt(s))")] = 0.05
    zv_entry_speed_mps: Annotated[Pos, doc("switching into the ZV model fades out above this "
                                           "speed")] = 1.0
    imm_switch_rate: Annotated[Pos, doc("model switches per second (IMM transition "
                                        "matrix)")] = 0.5
    init_speed_sigma_mps: Annotated[Pos, doc("velocity prior std of a new track")] = 10.0
    init_accel_sigma_mps2: Annotated[Pos, doc("acceleration prior std of a new track (CA "
                                              "model)")] = 2.0


class MeasurementConfig(_S):
    """How far a detection's own covariance is trusted."""

    meas_sigma_m: Annotated[Pos, doc("position sigma used when a detection's covariance is "
                                     "missing or invalid")] = 0.4
    meas_floor_m: Annotated[NonNeg, doc("added (in quadrature) to every detection's sigma")] = 0.1
    meas_cov_scale: Annotated[Pos, doc("multiplies Detection.cov (> 1 if the localiser is "
                                       "over-confident)")] = 1.0
    meas_cov_adapt_max: Annotated[float, Meta(ge=1.0),
                                  doc("learn an extra scale up to this from settled tracks "
                                      "(1 = off)")] = 10.0


class GatesConfig(_S):
    """Association: which detection may update which track (rspu.track.assign)."""

    gate_m: Annotated[Pos, doc("Euclidean gate (m), widened by the prediction's sigma")] = 4.0
    gate_growth_max_m: Annotated[NonNeg, doc("largest widening of gate_m by 3 sigma of the "
                                             "predicted position (m)")] = 4.0
    gate_chi2: Annotated[Pos, doc("Mahalanobis gate, 2 dof (13.8 = 99.9 %)")] = 13.8
    tentative_gate_chi2: Annotated[Pos, doc("tighter gate for tentative tracks (9.21 = 99 %): "
                                            "keeps clutter out")] = 9.21
    size_cost: Annotated[NonNeg, doc("weight of the (log length/width ratio)^2 term in the "
                                     "cost")] = 1.0
    max_speed_mps: Annotated[NonNeg, doc("plausibility gate for tentative tracks; 1.5 x this "
                                         "deletes a track (0 = off)")] = 30.0


class LifecycleConfig(_S):
    """Confirmation and deletion."""

    confirm_hits: Annotated[PosInt, doc("hits that confirm a tentative track...")] = 3
    confirm_window_s: Annotated[Pos, doc("...within this time of its first hit")] = 1.0
    tentative_max_misses: Annotated[NonNegInt, doc("consecutive misses a tentative track "
                                                   "survives")] = 1
    max_lost_s: Annotated[Pos, doc("a confirmed track unseen this long is deleted")] = 2.0
    max_lost_stopped_s: Annotated[Pos, doc("longer patience for stopped tracks (their blob "
                                           "fades into the background)...")] = 10.0
    stopped_confirm_s: Annotated[NonNeg, doc("...that have been stopped at least this long")] = 2.0


class CoastConfig(_S):
    """Tracks without a detection this frame."""

    coast_s: Annotated[NonNeg, doc("confirmed tracks are still reported this long after their "
                                   "last hit...")] = 0.5
    coast_max_sigma_m: Annotated[Pos, doc("...if their predicted position sigma is below this "
                                          "(m)")] = 2.0
    coast_damp_s: Annotated[Pos, doc("velocity time constant while coasting, for slow "
                                     "tracks")] = 0.5
    coast_damp_below_mps: Annotated[NonNeg, doc("tracks slower than this (or stopped) are damped "
                                                "while coasting")] = 2.0


class SpawnConfig(_S):
    """New tracks from leftover detections, and duplicates of one vehicle."""

    spawn_min_dist_m: Annotated[NonNeg, doc("no new track this close to a track updated this "
                                            "frame")] = 2.0
    spawn_footprint_margin_m: Annotated[float, doc("...nor inside its footprint + this margin "
                                                   "(< 0 = off)")] = 0.3
    merge_after_s: Annotated[NonNeg, doc("a track inside an older one's footprint this long is "
                                         "deleted (0 = never)")] = 1.0


class StateConfig(_S):
    """Reported speed, size and the stopped flag."""

    stopped_speed_mps: Annotated[NonNeg, doc("a track slower than this is stopped")] = 0.5
    stopped_hysteresis: Annotated[float, Meta(ge=1.0), doc("a stopped track moves again above "
                                                           "this x stopped_speed_mps")] = 2.0
    speed_ema: Annotated[Unit, doc("EMA weight of the newest speed")] = 0.5
    size_ema: Annotated[Unit, doc("EMA weight of the newest length/width")] = 0.2


class HeadingConfig(_S):
    """Reported heading: velocity direction, or the footprint yaw of a track that never moved."""

    heading_min_speed_mps: Annotated[NonNeg, doc("heading from velocity only above this "
                                                 "speed...")] = 1.0
    heading_max_sigma_deg: Annotated[Pos, doc("...and only if the velocity's direction sigma is "
                                              "below this")] = 25.0
    heading_sigma_ref_deg: Annotated[Pos, doc("direction sigmas above this only partly update "
                                              "the heading")] = 6.0
    # only for a localiser whose yaw is measured independently of the heading prior it is given
    yaw_fuse: Annotated[Unit, doc("weight of a footprint-yaw correction of the velocity heading "
                                  "(0 = off)")] = 0.0
    yaw_fuse_ema: Annotated[Unit, doc("EMA weight of the newest yaw residual")] = 0.5
    yaw_fuse_gate_deg: Annotated[float, Meta(ge=0.0, le=90.0),
                                 doc("yaw residuals larger than this are ignored")] = 30.0
    yaw_ema: Annotated[Unit, doc("EMA weight of the newest footprint yaw (tracks that never "
                                 "moved)")] = 0.3


class TrackingConfig(_S):
    """Multi-object tracker (rspu.track): IMM Kalman (CV/CA/ZV models) + cascaded Hungarian."""

    motion: MotionConfig = MotionConfig()
    measurement: MeasurementConfig = MeasurementConfig()
    gates: GatesConfig = GatesConfig()
    lifecycle: LifecycleConfig = LifecycleConfig()
    coast: CoastConfig = CoastConfig()
    spawn: SpawnConfig = SpawnConfig()
    state: StateConfig = StateConfig()
    heading: HeadingConfig = HeadingConfig()


# ==================================================================== service
class OutputConfig(_S):
    """Operator aids."""

    preview_path: Annotated[str, doc("annotated preview JPEG refreshed by the service (\"\" = "
                                     "none)")] = ""
    preview_every_s: Annotated[NonNeg, doc("preview refresh interval")] = 1.0


class WorkerConfig(_S):
    """The vision worker process and its supervision (rspu.service.supervisor)."""

    restart_budget: Annotated[NonNegInt, doc("restarts allowed per restart_window_s")] = 5
    restart_window_s: Annotated[Pos, doc("window of the restart budget")] = 300.0
    hang_timeout_s: Annotated[Pos, doc("no result for an in-flight frame this long = worker "
                                       "hung")] = 5.0
    heartbeat_timeout_s: Annotated[Annotated[float, Meta(ge=0.3, le=30.0)],
                                   doc("no heartbeat (sent every 0.2 s) this long and the process "
                                       "stopped = worker hung (silent but running: after "
                                       "hang_timeout_s)")] = 0.7
    ring_slots: Annotated[int, Meta(ge=2, le=64), doc("shared-memory frame slots")] = 4
    startup_timeout_s: Annotated[Pos, doc("a new worker must report ready within this")] = 60.0
    slow_retry_s: Annotated[Pos, doc("restart interval once the restart budget is spent")] = 60.0
    background_save_s: Annotated[Pos, doc("how often the worker's background is saved for "
                                          "restarts")] = 30.0


class LogConfig(_S):
    """Service logs (rspu.service.logs)."""

    format: Annotated[Literal["text", "json"], doc("text, or one JSON object per line")] = "text"
    level: Annotated[Literal["debug", "info", "warning", "error"], doc("lowest level "
                                                                       "logged")] = "info"


class V2xConfig(_S):
    """ETSI Collective Perception Messages (TS 103 324 V2.1.1, UPER) on rspu/<id>/cpm (rspu.v2x)."""

    cpm: Annotated[bool, doc("publish CPMs beside the tracks (key rspu/<site.id>/cpm)")] = False
    station_id: Annotated[int, Meta(ge=0, le=4294967295),
                          doc("ITS station id of this roadside unit (CPM header stationId)")] = 0
    max_message_bytes: Annotated[int, Meta(ge=64, le=65535),
                                 doc("larger CPMs are segmented (at most 8 segments)")] = 1100
    region_radius_m: Annotated[Pos, Meta(le=409.5),
                               doc("perception region announced in the sensor information: a "
                                   "circle of this radius around the pole (m)")] = 60.0
    reference_confidence_m: Annotated[NonNeg, doc("95 % horizontal accuracy of the site origin "
                                                  "(m); 0 = unknown (sent as unavailable)")] = 0.0
    classification: Annotated[bool, doc("send each object's vehicle class (from its length); "
                                        "false for receivers on asn1tools <= 0.169, which "
                                        "misdecodes it")] = True


class Config(_S):
    site: SiteConfig = SiteConfig()
    camera: CameraConfig = CameraConfig()
    roi: RoiConfig = RoiConfig()
    source: SourceConfig = SourceConfig()
    zenoh: ZenohConfig = ZenohConfig()
    metrics: MetricsConfig = MetricsConfig()
    background: BackgroundConfig = BackgroundConfig()
    detection: DetectionConfig = DetectionConfig()
    localisation: LocalisationConfig = LocalisationConfig()
    tracking: TrackingConfig = TrackingConfig()
    output: OutputConfig = OutputConfig()
    worker: WorkerConfig = WorkerConfig()
    log: LogConfig = LogConfig()
    v2x: V2xConfig = V2xConfig()
    interpret: InterpretConfig = InterpretConfig()


# ==================================================================== keys that moved
def _moved() -> dict[str, str]:
    """Old dotted key -> its new place (from the flat layout before sections were nested)."""
    m = {"fps": "source.fps", "background.hold_after_m": "background.hold.after_m",
         "background.fg_threshold": "background.cascade.fg_threshold",
         "background.shadow_suppression": "background.shadow.enabled"}
    for k in ("history", "var_threshold", "dist2_threshold"):
        m[f"background.{k}"] = f"background.stock.{k}"
    for k in msgspec.structs.fields(ShadowConfig):
        if k.name != "enabled":
            m[f"background.shadow_{k.name}"] = f"background.shadow.{k.name}"
    for f in msgspec.structs.fields(TrackingConfig):
        for k in msgspec.structs.fields(f.type):
            m[f"tracking.{k.name}"] = f"tracking.{f.name}.{k.name}"
    return m


MOVED: dict[str, str] = _moved()


def _get(raw: dict, dotted: str) -> tuple[bool, object]:
    d: object = raw
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return False, None
        d = d[part]
    return True, d


def _check_moved(raw: dict, file: str | None) -> None:
    """ConfigError for the first moved key; the reason also lists the others, so that an old
    file can be fixed in one pass."""
    moved = [(old, new) for old, new in MOVED.items() if _get(raw, old)[0]]
    if moved:
        (old, new), rest = moved[0], moved[1:]
        more = f" (also {', '.join(f'{o} -> {n}' for o, n in rest)})" if rest else ""
        raise ConfigError(old, f"moved to {new}{more}", file)


def migrate(raw: dict) -> dict:
    """A copy of ``raw`` with every moved key put in its new place (a value already at the new
    place wins). For files this code wrote before a key moved (cached simulator scenes)."""
    out = _deepcopy(raw)
    for old, new in MOVED.items():
        found, v = _get(out, old)
        if not found:
            continue
        *head, last = old.split(".")
        parent = out
        for p in head:
            parent = parent[p]
        del parent[last]
        *nhead, nlast = new.split(".")
        d = out
        for p in nhead:
            d = d.setdefault(p, {})
        d.setdefault(nlast, v)
    return out


def _deepcopy(d: dict) -> dict:
    return {k: _deepcopy(v) if isinstance(v, dict) else v for k, v in d.items()}


# ==================================================================== load / validate
_PATH_RE = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)


def _dotted(path: str) -> str:
    return re.sub(r"\[(\d+)\]", r"[\1]", path).lstrip(".")


def _non_finite(v: object, path: str) -> tuple[str, float] | None:
    """The first NaN/inf number in ``v`` (any depth) and its dotted path."""
    if isinstance(v, float) and not math.isfinite(v):
        return path, v
    if isinstance(v, dict):
        for k, x in v.items():
            r = _non_finite(x, f"{path}.{k}" if path else str(k))
            if r:
                return r
    elif isinstance(v, list):
        for i, x in enumerate(v):
            r = _non_finite(x, f"{path}[{i}]")
            if r:
                return r
    return None


def _exact_length(path: str) -> int | None:
    """N if the list at dotted ``path`` must have exactly N items."""
    def bare(t: object) -> object:
        while isinstance(t, msgspec.inspect.Metadata):
            t = t.type
        return t

    t: object = bare(msgspec.inspect.type_info(Config))
    for part in re.findall(r"[^.\[\]]+|\[\d+\]", path):
        t = bare(t)
        if part.startswith("["):
            t = getattr(t, "item_type", None)
            continue
        if isinstance(t, msgspec.inspect.StructType):
            t = next((f.type for f in t.fields if f.encode_name == part), None)
        else:
            return None
    t = bare(t)
    if isinstance(t, msgspec.inspect.ListType) and t.min_length is not None \
            and t.min_length == t.max_length:
        return t.min_length
    return None


def from_dict(raw: dict, file: str | None = None) -> Config:
    """Validate a plain dict (parsed TOML) into a Config or raise ConfigError.

    Strict: no coercion (``width = "960"`` is an error, as is ``true`` for a number); every
    number must be finite (a NaN focal length or an infinite range would pass every bound)."""
    _check_moved(raw, file)
    bad = _non_finite(raw, "")
    if bad:
        raise ConfigError(bad[0], f"must be a finite number, got {bad[1]}", file)
    try:
        return msgspec.convert(raw, Config, strict=True)
    except msgspec.ValidationError as e:
        m = _PATH_RE.match(str(e))
        msg, path = (m.group("msg"), m.group("path") or "") if m else (str(e), "")
        unknown = re.match(r"Object contains unknown field `([^`]+)`", msg)
        if unknown:
            path = f"{path}.{unknown.group(1)}"
            msg = "unknown key"
        sub = re.match(r"^([A-Za-z_][A-Za-z0-9_]*): (.*)$", msg, re.S)
        if sub:  # __post_init__ convention: "key: reason"
            path, msg = f"{path}.{sub.group(1)}", sub.group(2)
        path = _dotted(path)
        if re.match(r"Expected `array` of length [<>]=", msg):
            n = _exact_length(path)
            if n is not None:
                found, v = _get(raw, path) if "[" not in path else (False, None)
                got = f", got {len(v)}" if found and isinstance(v, list) else ""
                msg = f"expected exactly {n} values{got}"
        raise ConfigError(path, msg, file) from None


def read_toml(path: str | Path) -> dict:
    """The parsed TOML file, or ConfigError (not found, a directory, unreadable, not UTF-8 text,
    invalid TOML): never an OSError/UnicodeDecodeError traceback."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError("", "file not found", str(p)) from None
    except IsADirectoryError:
        raise ConfigError("", "is a directory, not a config file", str(p)) from None
    except PermissionError:
        raise ConfigError("", "cannot read it (permission denied; the service runs as user "
                              "rspu)", str(p)) from None
    except OSError as e:
        raise ConfigError("", f"cannot read it: {e.strerror or e}", str(p)) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError("", f"not a UTF-8 text file (byte {e.start}): is it a TOML config?",
                          str(p)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("", f"invalid TOML: {e}", str(p)) from None


# A site config must say where the camera is and how it sees: without these sections the
# built-in defaults (a demo camera at a demo origin) would silently publish wrong positions.
SITE_SECTIONS = ("site", "camera")


def load(path: str | Path, *, site: bool = True) -> Config:
    """Read a TOML file; relative paths inside it stay relative to the caller's cwd.

    ``site=True`` (services, replay, check-config): ``[site]`` and ``[camera]`` are required.
    Tools that use only other sections (``rspu masks``) pass ``site=False``."""
    raw = read_toml(path)
    cfg = from_dict(raw, str(path))
    if site:
        for sec in SITE_SECTIONS:
            if not isinstance(raw.get(sec), dict):
                raise ConfigError(sec, f"missing: a site config needs [{sec}] (the built-in "
                                       "default is a demo value, not this site's)", str(path))
    return cfg


def with_overrides(cfg: Config, patch: dict) -> Config:
    """``cfg`` with ``patch`` (nested dicts: section -> key -> value, any depth) merged in,
    validated again."""
    raw = msgspec.to_builtins(cfg)

    def merge(d: dict, p: dict) -> None:
        for k, v in p.items():
            if isinstance(v, dict) and isinstance(d.get(k), dict):
                merge(d[k], v)
            else:
                d[k] = v

    merge(raw, patch)
    return from_dict(raw)


# ==================================================================== describe / write
def explain(cfg: Config | None = None) -> str:
    """Every key as TOML (``cfg``'s values, defaults without one) with its description."""
    cfg = Config() if cfg is None else cfg
    lines: list[str] = []

    def walk(obj: Struct, name: str) -> None:
        hints = typing.get_type_hints(type(obj), include_extras=True)
        fields = msgspec.structs.fields(obj)
        scalars = [f for f in fields if not isinstance(getattr(obj, f.name), Struct)]
        if name:
            lines.append("")
            head = (type(obj).__doc__ or "").strip().splitlines()
            lines.append(f"[{name}]" + (f"  # {head[0]}" if head else ""))
        for f in scalars:
            text = _description(hints[f.name])
            value = toml_value(msgspec.to_builtins(getattr(obj, f.name)))
            lines.append(f"{f.name} = {value}" + (f"  # {text}" if text else ""))
        for f in fields:
            sub = getattr(obj, f.name)
            if isinstance(sub, Struct):
                walk(sub, f"{name}.{f.name}" if name else f.name)

    walk(cfg, "")
    return "\n".join(lines).strip("\n") + "\n"


def _description(tp: object) -> str:
    for m in getattr(tp, "__metadata__", ()):
        if isinstance(m, Meta) and m.description:
            return m.description
    return ""


def undocumented() -> list[str]:
    """Dotted keys without a description (the tests keep this empty)."""
    out: list[str] = []

    def walk(cls: type, name: str) -> None:
        hints = typing.get_type_hints(cls, include_extras=True)
        for f in msgspec.structs.fields(cls):
            t = f.type
            if isinstance(t, type) and issubclass(t, Struct):
                walk(t, f"{name}{f.name}.")
            elif not _description(hints[f.name]):
                out.append(f"{name}{f.name}")

    walk(Config, "")
    return out


def to_toml(cfg: Config) -> str:
    """Serialise a Config to TOML (used by `simulate` and `calibrate --write`)."""
    return dumps_toml(msgspec.to_builtins(cfg))


def toml_value(v: object) -> str:
    """One TOML value (scalars, strings, nested lists; numpy arrays as lists)."""
    if hasattr(v, "tolist"):
        v = v.tolist()
    if isinstance(v, tuple):
        v = list(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(d: dict, prefix: str = "") -> str:
    """Minimal TOML writer for nested dicts of scalars and lists (no external dependency)."""
    lines: list[str] = []
    tables: list[tuple[str, dict]] = []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((f"{prefix}{k}", v))
        else:
            lines.append(f"{k} = {toml_value(v)}")
    out = "\n".join(lines)
    for name, sub in tables:
        body = dumps_toml(sub, f"{name}.")
        out += f"\n\n[{name}]\n{body}" if body and not body.startswith("\n") else f"\n\n[{name}]{body}"
    return out.strip("\n") + "\n" if not prefix else out
