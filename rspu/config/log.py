"""``[log]``: service logs."""

from __future__ import annotations

from typing import Annotated, Literal

from .base import Section, doc


class LogConfig(Section):
    """Service logs (rspu.service.logs)."""

    format: Annotated[Literal["text", "json"], doc("text, or one JSON object per line")] = "text"
    level: Annotated[Literal["debug", "info", "warning", "error"], doc("lowest level "
                                                                       "logged")] = "info"
