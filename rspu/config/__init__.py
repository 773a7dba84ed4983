"""Typed site configuration: one module per section (``site``, ``camera``, ..., ``interpret``),
each a frozen Struct on the shared ``base.Section``; ``load`` reads and validates, ``migrate``
knows the keys that moved, ``explain`` describes every key, ``write`` writes TOML.

Everything public is re-exported here: ``from rspu.config import Config, ConfigError, load``.
"""

from __future__ import annotations

from .base import (
    doc,
    Lat,
    Lon,
    Pos,
    NonNeg,
    Unit,
    PosInt,
    NonNegInt,
    Vec3,
    Point2,
    KERNEL_MAX_PX,
    ConfigError,
    Section,
)
from .site import SiteConfig
from .camera import CameraConfig, MIN_CAMERA_HEIGHT_M, camera_height_m
from .roi import RoiConfig
from .source import SourceConfig
from .zenoh import ZenohConfig
from .metrics import MetricsConfig
from .background import CascadeConfig, StockConfig, ShadowConfig, HoldConfig, BackgroundConfig
from .detection import ContourDetectionConfig, DetectionConfig, LearnedDetectionConfig
from .localisation import LocalisationConfig
from .tracking import (
    MotionConfig,
    MeasurementConfig,
    GatesConfig,
    LifecycleConfig,
    CoastConfig,
    SpawnConfig,
    StateConfig,
    HeadingConfig,
    TrackingConfig,
)
from .output import OutputConfig
from .worker import WorkerConfig
from .log import LogConfig
from .v2x import V2xConfig
from .interpret import InterpretConfig
from .ros2 import Ros2Config
from .analytics import ZONE_KINDS, AnalyticsConfig, ApproachConfig, ZoneConfig
from .view import VIEW_LAYERS, ViewConfig, is_loopback_listen
from .calibration import CalibrationConfig
from .schema import Config
from .migrate import MOVED, RENAMED, get_dotted, check_moved, migrate, migrate_renamed, deep_copy
from .load import from_dict, read_toml, SITE_SECTIONS, load, with_overrides
from .explain import explain, undocumented
from .write import to_toml, toml_value, dumps_toml

__all__ = [
    "doc",
    "Lat",
    "Lon",
    "Pos",
    "NonNeg",
    "Unit",
    "PosInt",
    "NonNegInt",
    "Vec3",
    "Point2",
    "KERNEL_MAX_PX",
    "ConfigError",
    "Section",
    "SiteConfig",
    "CameraConfig",
    "MIN_CAMERA_HEIGHT_M",
    "camera_height_m",
    "RoiConfig",
    "SourceConfig",
    "ZenohConfig",
    "MetricsConfig",
    "CascadeConfig",
    "StockConfig",
    "ShadowConfig",
    "HoldConfig",
    "BackgroundConfig",
    "DetectionConfig",
    "ContourDetectionConfig",
    "LearnedDetectionConfig",
    "LocalisationConfig",
    "MotionConfig",
    "MeasurementConfig",
    "GatesConfig",
    "LifecycleConfig",
    "CoastConfig",
    "SpawnConfig",
    "StateConfig",
    "HeadingConfig",
    "TrackingConfig",
    "OutputConfig",
    "WorkerConfig",
    "LogConfig",
    "V2xConfig",
    "InterpretConfig",
    "Ros2Config",
    "VIEW_LAYERS",
    "ViewConfig",
    "CalibrationConfig",
    "ZONE_KINDS",
    "AnalyticsConfig",
    "ApproachConfig",
    "ZoneConfig",
    "is_loopback_listen",
    "Config",
    "MOVED",
    "RENAMED",
    "migrate_renamed",
    "get_dotted",
    "check_moved",
    "migrate",
    "deep_copy",
    "from_dict",
    "read_toml",
    "SITE_SECTIONS",
    "load",
    "with_overrides",
    "explain",
    "undocumented",
    "to_toml",
    "toml_value",
    "dumps_toml",
]
