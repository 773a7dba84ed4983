"""The whole config file: one field per section, each section in its own module."""

from __future__ import annotations

from typing import Annotated

from .analytics import AnalyticsConfig, ApproachConfig, ZoneConfig
from .background import BackgroundConfig
from .base import Section, doc
from .calibration import CalibrationConfig
from .camera import CameraConfig
from .detection import DetectionConfig
from .interpret import InterpretConfig
from .localisation import LocalisationConfig
from .log import LogConfig
from .metrics import MetricsConfig
from .output import OutputConfig
from .roi import RoiConfig
from .ros2 import Ros2Config
from .site import SiteConfig
from .source import SourceConfig
from .tracking import TrackingConfig
from .v2x import V2xConfig
from .view import ViewConfig
from .worker import WorkerConfig
from .zenoh import ZenohConfig


class Config(Section):
    """The whole site file: one field per section."""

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
    ros2: Ros2Config = Ros2Config()
    view: ViewConfig = ViewConfig()
    analytics: AnalyticsConfig = AnalyticsConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    zones: Annotated[list[ZoneConfig], doc("presence, stop-bar and count zones ([[zones]])")] = []
    approaches: Annotated[list[ApproachConfig],
                          doc("the intersection's legs: entry and exit polygons "
                              "([[approaches]])")] = []
