"""``[metrics]``: the Prometheus exporter (part of the operator's contract)."""

from __future__ import annotations

import re
from typing import Annotated

from .base import Section, doc


class MetricsConfig(Section):
    """The Prometheus exporter (rspu.service.metrics)."""

    listen: Annotated[str, doc('HOST:PORT of the /metrics endpoint; "" disables it')] = \
        "127.0.0.1:9108"

    def __post_init__(self) -> None:
        if self.listen and not re.fullmatch(r"\[?[0-9A-Za-z.:\-]*\]?:\d{1,5}", self.listen):
            raise ValueError("listen: expected HOST:PORT (or empty to disable)")
        if self.listen and not 1 <= int(self.listen.rpartition(":")[2]) <= 65535:
            raise ValueError(f"listen: port {self.listen.rpartition(':')[2]} is not in 1-65535")
