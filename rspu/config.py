"""Typed site configuration.

The TOML file is decoded straight into frozen msgspec Structs, so unknown keys and out-of-range
values fail at load time with the key path (``camera.K``, ``background.cascade.lr``) in the
message. ``[site]``, ``[camera]``, ``[source]``, ``[zenoh]`` and ``[metrics]`` are a contract
other tools write: their names and meaning must not change.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal

import msgspec
from msgspec import Meta, Struct, field

Lat = Annotated[float, Meta(ge=-90.0, le=90.0)]
Lon = Annotated[float, Meta(ge=-180.0, le=180.0)]
Pos = Annotated[float, Meta(gt=0.0)]
NonNeg = Annotated[float, Meta(ge=0.0)]
Unit = Annotated[float, Meta(ge=0.0, le=1.0)]
PosInt = Annotated[int, Meta(ge=1)]
NonNegInt = Annotated[int, Meta(ge=0)]
Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3)]


class ConfigError(Exception):
    """A config problem: ``path`` names the key (dotted), ``reason`` says what is wrong."""

    def __init__(self, path: str, reason: str, file: str | None = None) -> None:
        self.path, self.reason, self.file = path, reason, file
        where = f"{file}: " if file else ""
        super().__init__(f"{where}{path or '<root>'}: {reason}")


class _S(Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """Base for every config section: unknown keys are errors, instances are immutable."""


class Site(_S):
    id: Annotated[str, Meta(pattern=r"^[A-Za-z0-9_\-]+$", min_length=1, max_length=64)] = "demo"
    latitude: Lat = 33.97562
    longitude: Lon = -117.32797
    altitude_m: Annotated[float, Meta(ge=-500.0, le=9000.0)] = 300.0


class Camera(_S):
    model: Literal["fisheye"] = "fisheye"
    width: Annotated[int, Meta(ge=16, le=8192)] = 960
    height: Annotated[int, Meta(ge=16, le=8192)] = 960
    K: Annotated[list[Vec3], Meta(min_length=3, max_length=3)] = field(
        default_factory=lambda: [[310.0, 0.0, 479.5], [0.0, 310.0, 479.5], [0.0, 0.0, 1.0]]
    )
    D: Annotated[list[float], Meta(min_length=4, max_length=4)] = field(
        default_factory=lambda: [0.0, 0.0, 0.0, 0.0]
    )
    rvec: Vec3 = field(default_factory=lambda: [3.14159265, 0.0, 0.0])
    tvec: Vec3 = field(default_factory=lambda: [0.0, 0.0, 9.5])

    def __post_init__(self) -> None:
        k = self.K
        if k[0][0] <= 0 or k[1][1] <= 0:
            raise ValueError("K: focal lengths K[0][0], K[1][1] must be > 0")
        if k[2] != [0.0, 0.0, 1.0] or k[1][0] != 0.0:
            raise ValueError("K: must be [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]")


class Roi(_S):
    """Where vehicles can be. Empty = the whole image inside the fisheye circle."""

    # Pixel polygons [[[u, v], ...], ...] and/or road-plane polygons in ENU metres.
    polygons_px: list[list[Annotated[list[float], Meta(min_length=2, max_length=2)]]] = []
    polygons_enu: list[list[Annotated[list[float], Meta(min_length=2, max_length=2)]]] = []
    png: str = ""  # a 0/255 mask image, same size as the camera; combined (AND) with the polygons
    max_range_m: Pos = 80.0  # ground distance from the pole beyond which nothing is detected


class Cascade(_S):
    """Parameters of the thesis' Algorithm 1 (AFD -> g1 -> g2 -> AFD -> g3)."""

    scale: Annotated[float, Meta(gt=0.05, le=1.0)] = 0.5  # background modelled at this scale
    lr: Unit = 0.05  # AFD learning rate (eq. 3.2)
    afd_threshold: Pos = 30.0  # sqrt of the eq. 3.1 squared-RGB-distance threshold
    g_lr: Unit = 0.01  # learning rate of the GMM modules g1, g3
    g2_lr: Unit = 0.005  # g2 follows the raw frames; its lr sets how fast light changes are learned
    k_sigma: Pos = 2.5  # ||Z - mu|| < k sigma matches a component (eq. 3.4)
    morph_px: NonNegInt = 3  # MorphoTrans kernel size (Algorithm 1 steps 6, 12)
    g_every: Annotated[int, Meta(ge=1, le=4)] = 2  # GMM modules update every n-th frame (x n rate)
    min_model_px: PosInt = 320  # the model's longer side is at least this (small videos: full res)
    sigma_min: Pos = 3.0  # variance floor of the Gaussian modules (grey levels)
    gain_cell_px: PosInt = 16  # illumination gain field: one cell per this many model pixels
    gain_sigma_cells: Pos = 2.0  # smoothing of the gain field (cells)
    gain_max_step: Unit = 0.08  # largest per-frame relative illumination change followed
    dark_luma: NonNeg = 110.0  # below this background luma the threshold shrinks ~sqrt (0 = off)
    blink_lr: Unit = 0.02  # EMA rate of the per-pixel blink (flicker) rate
    blink_gain: NonNeg = 5.0  # threshold multiplier 1 + blink_gain * blink_rate (vegetation)
    ghost_every: NonNegInt = 5  # frames between ghost checks (0 = never)
    ghost_edge_ratio: Pos = 1.5  # outline edge fraction background/frame above which: ghost
    ghost_checks: PosInt = 3  # consecutive static-foreground checks before the edge test
    ghost_held_ratio: NonNeg = 0.0  # >0: held ghosts are reset on this x ghost_edge_ratio evidence
    fade_frames: NonNegInt = 1800  # static, un-held foreground older than this is learned (0 = never)


class Background(_S):
    method: Literal["cascade", "mog2", "knn"] = "cascade"
    cascade: Cascade = Cascade()
    bootstrap_frames: NonNegInt = 30  # frames used to build the initial background
    image: str = ""  # saved background to start from (skips bootstrap); see save_path
    save_path: str = ""  # where `save_background` writes (daemon: also on shutdown)
    hold_after_m: NonNeg = 6.0  # vehicles that travelled this far are never learned (0: hold all)
    fg_threshold: Pos = 22.0  # final foreground: RGB distance of frame to background (cascade)
    history: PosInt = 500  # mog2/knn
    var_threshold: Pos = 16.0  # mog2
    dist2_threshold: Pos = 400.0  # knn
    open_px: NonNegInt = 3  # final opening of the output mask (all methods)
    shadow_suppression: bool = True  # remove cast shadows from the output mask
    shadow_ratio_min: Unit = 0.35  # a shadow is darker than the background by this ratio range
    shadow_ratio_max: Unit = 0.9
    shadow_chroma: Unit = 0.08  # max relative per-channel ratio deviation (same chromaticity)
    shadow_texture: Pos = 6.0  # max mean gradient difference (grey levels/px) (same texture)
    shadow_light_max: NonNeg = 1.6  # also drop pure brightenings up to this ratio (0 = off)
    shadow_texture_win: PosInt = 5  # texture also passes if a 5x5 window within this (px) does...
    shadow_texture_cap: Pos = 1.3  # ...and the pixel's own window misses by less than this factor
    shadow_adapt: bool = False  # learn the scene's shadow ratio; darker "shadow" stays fg
    shadow_adapt_lr: Unit = 0.05  # EMA rate of that estimate (per frame with enough shadow)
    shadow_grow_px: NonNegInt = 0  # penumbra: shadow spreads this far into darker same-chroma fg
    # detection mask (cascade): shadows removed without the texture test, at this chroma
    # tolerance (0 = detect on the output mask). Footprints need the whole shadow gone, even if
    # dark-grey paint goes with it; the output mask keeps the texture test (pixel recall)
    shadow_detect_chroma: Unit = 0.12


class Detection(_S):
    morph_open_px: NonNegInt = 3
    morph_close_px: NonNegInt = 7
    fill_holes: bool = True
    min_area_m2: Pos = 1.5  # minimum footprint on the road; converted per pixel by distance
    max_area_m2: Pos = 60.0
    max_length_m: Pos = 16.0  # footprints longer/wider than any vehicle are dropped
    max_width_m: Pos = 4.5
    split_merged: bool = True


class Localisation(_S):
    method: Literal["centroid", "chassis", "box3d"] = "box3d"
    h_min_m: NonNeg = 1.2  # eq. 3.6 predefined vehicle heights
    h_max_m: NonNeg = 1.8
    default_height_m: Pos = 1.5
    # box3d: vehicle heights tried per blob (car, van, truck/bus); the best silhouette fit wins
    heights_m: Annotated[list[Pos], Meta(min_length=1, max_length=8)] = field(
        default_factory=lambda: [1.5, 2.2, 3.1])
    split_queues: bool = False  # cut footprints too long/wide for one vehicle into car-sized pieces


class Tracking(_S):
    """Multi-object tracker (rspu.track): IMM Kalman (CV/CA/ZV models) + cascaded Hungarian."""

    gate_m: Pos = 4.0  # Euclidean association gate in metres, widened by the prediction's sigma
    confirm_hits: PosInt = 3
    max_lost_s: Pos = 2.0  # a track unseen this long is dropped
    stopped_speed_mps: NonNeg = 0.5
    process_noise: Pos = 2.0  # acceleration std (m/s^2) of the manoeuvring CV model
    meas_sigma_m: Pos = 0.4  # measurement sigma used when a detection's cov is missing/invalid
    # --- added by the tracker (defaults are the tested values) ---
    process_noise_low: Pos = 0.15  # acceleration std of the quiet CV model (cruise / stopped)
    # IMM model set: quiet CV + manoeuvring CV and/or CA, optionally a zero-velocity model
    imm_models: Literal["cv2", "cv_ca", "cv2_ca", "zv_cv_ca", "zv_cv2_ca"] = "zv_cv2_ca"
    zv_noise: Pos = 0.05  # position random walk (m/sqrt(s)) of the zero-velocity model
    zv_entry_speed_mps: Pos = 1.0  # switching into the ZV model fades out above this speed
    jerk_noise: Pos = 3.0  # jerk std (m/s^3) of the constant-acceleration model
    init_accel_sigma_mps2: Pos = 2.0  # acceleration prior std of a new track (CA model)
    imm_switch_rate: Pos = 0.5  # model switches per second (IMM transition matrix)
    meas_floor_m: NonNeg = 0.1  # added (in quadrature) to every detection's sigma
    meas_cov_scale: Pos = 1.0  # multiplies Detection.cov (> 1 if the localiser is over-confident)
    meas_cov_adapt_max: Annotated[float, Meta(ge=1.0)] = 10.0  # learn an extra scale <= this (1 = off)
    init_speed_sigma_mps: Pos = 10.0  # velocity prior std of a new track
    max_speed_mps: NonNeg = 30.0  # plausibility gate for tentative tracks (0 = off)
    gate_chi2: Pos = 13.8  # Mahalanobis gate (2 dof; 13.8 = 99.9 %)
    tentative_gate_chi2: Pos = 9.21  # tighter for tentative tracks (99 %): keeps clutter out
    gate_growth_max_m: NonNeg = 4.0  # max widening of gate_m by 3 sigma of the predicted position
    size_cost: NonNeg = 1.0  # weight of the (log length/width ratio)^2 term in the cost
    confirm_window_s: Pos = 1.0  # confirm_hits must arrive within this time of the first hit
    tentative_max_misses: NonNegInt = 1  # consecutive misses a tentative track survives
    max_lost_stopped_s: Pos = 10.0  # longer patience for stopped tracks (background absorption)
    stopped_confirm_s: NonNeg = 2.0  # ...that have been stopped at least this long
    coast_s: NonNeg = 0.5  # confirmed tracks are still reported this long after their last hit
    coast_max_sigma_m: Pos = 2.0  # ...if their predicted position sigma is below this
    coast_damp_s: Pos = 0.5  # velocity time constant while coasting, for slow tracks
    coast_damp_below_mps: NonNeg = 2.0  # tracks slower than this are damped while coasting
    stopped_hysteresis: Annotated[float, Meta(ge=1.0)] = 2.0  # leave "stopped" above x * speed
    heading_min_speed_mps: NonNeg = 1.0  # heading from velocity only above this speed
    heading_max_sigma_deg: Pos = 25.0  # ...and only if the velocity's direction sigma is below this
    heading_sigma_ref_deg: Pos = 6.0  # sigmas above this only partly update the heading
    yaw_fuse: Unit = 0.0  # weight of a footprint-yaw correction of the velocity heading (0 = off;
    # only for a localiser whose yaw is measured independently of the heading prior it is given)
    yaw_fuse_ema: Unit = 0.5  # EMA weight of the newest yaw residual
    yaw_fuse_gate_deg: Annotated[float, Meta(ge=0.0, le=90.0)] = 30.0  # larger residuals ignored
    speed_ema: Unit = 0.5  # EMA weight of the newest speed
    size_ema: Unit = 0.2  # EMA weight of the newest length/width
    yaw_ema: Unit = 0.3  # EMA weight of the newest footprint yaw (heading of never-moved tracks)
    spawn_min_dist_m: NonNeg = 2.0  # no new track this close to a track updated this frame
    spawn_footprint_margin_m: float = 0.3  # ...nor inside its footprint + this margin (< 0 = off)
    merge_after_s: NonNeg = 1.0  # a track inside an older one's footprint this long is dropped


class Output(_S):
    preview_path: str = ""  # annotated preview JPEG, refreshed periodically by the daemon
    preview_every_s: NonNeg = 1.0


class Source(_S):
    """Frame ingest (rspu.source): rtsp(s)/http camera URL, video file, or image folder."""

    url: str = ""  # rtsp://user:pass@host/path, a video file (or file://), or an image folder
    realtime: bool = True  # files/folders: pace at their FPS and keep only the newest frame
    loop: bool = False  # files/folders: restart at the end (seq keeps increasing)
    # Capped exponential backoff between reconnect attempts. The cap bounds how long after the
    # camera comes back the first frame arrives (<= cap + ~1 s open/first key frame).
    reconnect_min_s: Pos = 0.5
    reconnect_max_s: Pos = 1.0
    stall_timeout_s: Pos = 1.5  # no frame for this long = camera stalled
    open_timeout_s: Pos = 3.0
    read_timeout_s: Pos = 2.0  # FFmpeg read timeout (CAP_PROP_READ_TIMEOUT_MSEC)
    transport: Literal["tcp", "udp"] = "tcp"  # RTSP transport (OPENCV_FFMPEG_CAPTURE_OPTIONS)
    probe_s: Annotated[float, Meta(ge=0.0, le=10.0)] = 0.5  # FFmpeg analyzeduration at open
    ffmpeg_options: str = ""  # extra "key;value|key;value" FFmpeg options for live sources
    fps: Annotated[float, Meta(gt=0.0, le=240.0)] = 10.0  # image folders; files lacking FPS

    def __post_init__(self) -> None:
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s: must be >= reconnect_min_s")


class Zenoh(_S):
    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = []
    config_file: str = ""
    multicast_scouting: bool = False


class Metrics(_S):
    listen: str = "127.0.0.1:9108"

    def __post_init__(self) -> None:
        if self.listen and not re.fullmatch(r"\[?[0-9A-Za-z.:\-]*\]?:\d{1,5}", self.listen):
            raise ValueError("listen: expected HOST:PORT (or empty to disable)")


class Worker(_S):
    restart_budget: NonNegInt = 5  # restarts allowed per restart_window_s
    restart_window_s: Pos = 300.0
    hang_timeout_s: Pos = 5.0  # no result for an in-flight frame this long = worker hung
    ring_slots: Annotated[int, Meta(ge=2, le=64)] = 4
    startup_timeout_s: Pos = 60.0  # a new worker must report ready within this
    slow_retry_s: Pos = 60.0  # restart interval once the restart budget is spent
    background_save_s: Pos = 30.0  # how often the worker's background is saved for restarts


class Log(_S):
    format: Literal["text", "json"] = "text"
    level: Literal["debug", "info", "warning", "error"] = "info"


class Config(_S):
    site: Site = Site()
    camera: Camera = Camera()
    roi: Roi = Roi()
    background: Background = Background()
    detection: Detection = Detection()
    localisation: Localisation = Localisation()
    tracking: Tracking = Tracking()
    output: Output = Output()
    source: Source = Source()
    zenoh: Zenoh = Zenoh()
    metrics: Metrics = Metrics()
    worker: Worker = Worker()
    log: Log = Log()
    fps: Annotated[float, Meta(gt=0.0, le=240.0)] = 10.0  # nominal camera rate


_PATH_RE = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)


def _dotted(path: str) -> str:
    return re.sub(r"\[(\d+)\]", r"[\1]", path).lstrip(".")


def from_dict(raw: dict, file: str | None = None) -> Config:
    """Validate a plain dict (parsed TOML) into a Config or raise ConfigError."""
    try:
        return msgspec.convert(raw, Config, strict=False)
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
        raise ConfigError(_dotted(path), msg, file) from None


def load(path: str | Path) -> Config:
    """Read a TOML file; relative paths inside it stay relative to the caller's cwd."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError("", "file not found", str(p)) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("", f"invalid TOML: {e}", str(p)) from None
    return from_dict(raw, str(p))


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
