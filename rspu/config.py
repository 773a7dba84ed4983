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


class Background(_S):
    method: Literal["cascade", "mog2", "knn"] = "cascade"
    cascade: Cascade = Cascade()
    bootstrap_frames: NonNegInt = 30  # frames used to build the initial background
    image: str = ""  # saved background to start from (skips bootstrap); see save_path
    save_path: str = ""  # where `save_background` writes (daemon: also on shutdown)
    fg_threshold: Pos = 30.0  # final foreground: distance of frame to background
    history: PosInt = 500  # mog2/knn
    var_threshold: Pos = 16.0  # mog2
    dist2_threshold: Pos = 400.0  # knn


class Detection(_S):
    morph_open_px: NonNegInt = 3
    morph_close_px: NonNegInt = 7
    fill_holes: bool = True
    min_area_m2: Pos = 1.5  # minimum footprint on the road; converted per pixel by distance
    max_area_m2: Pos = 60.0
    split_merged: bool = True
    shadow_suppression: bool = True


class Localisation(_S):
    method: Literal["centroid", "chassis", "box3d"] = "box3d"
    h_min_m: NonNeg = 1.2  # eq. 3.6 predefined vehicle heights
    h_max_m: NonNeg = 1.8
    default_height_m: Pos = 1.5


class Tracking(_S):
    gate_m: Pos = 4.0  # association gate (Mahalanobis-scaled) in metres
    confirm_hits: PosInt = 3
    max_lost_s: Pos = 2.0  # a track unseen this long is dropped
    stopped_speed_mps: NonNeg = 0.5
    process_noise: Pos = 2.0  # acceleration std (m/s^2) of the constant-velocity model
    meas_sigma_m: Pos = 0.4


class Output(_S):
    preview_path: str = ""  # annotated preview JPEG, refreshed periodically by the daemon
    preview_every_s: NonNeg = 1.0


class Source(_S):
    url: str = ""
    realtime: bool = True
    loop: bool = False
    reconnect_min_s: Pos = 0.5
    reconnect_max_s: Pos = 10.0
    stall_timeout_s: Pos = 1.5  # no frame for this long = camera stalled
    open_timeout_s: Pos = 3.0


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
    hang_timeout_s: Pos = 5.0
    ring_slots: Annotated[int, Meta(ge=2, le=64)] = 4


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


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(d: dict, prefix: str = "") -> str:
    """Minimal TOML writer for nested dicts of scalars and lists (no external dependency)."""
    lines: list[str] = []
    tables: list[tuple[str, dict]] = []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((f"{prefix}{k}", v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines)
    for name, sub in tables:
        body = dumps_toml(sub, f"{name}.")
        out += f"\n\n[{name}]\n{body}" if body and not body.startswith("\n") else f"\n\n[{name}]{body}"
    return out.strip("\n") + "\n" if not prefix else out
