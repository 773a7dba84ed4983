"""``[output]``: operator aids."""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta

from .base import NonNeg, Section, doc


class OutputConfig(Section):
    """Operator aids."""

    preview_path: Annotated[str, doc("annotated preview JPEG refreshed by the service (\"\" = "
                                     "none)")] = ""
    preview_every_s: Annotated[NonNeg, Meta(le=86_400.0), doc("preview refresh interval")] = 1.0
