"""What every config section shares: the base struct, ``doc``, the bounded number types and
``ConfigError``.

Sections are frozen msgspec Structs that forbid unknown keys, so a typo or an out-of-range value
fails at load time with its key path; every field carries a one-line description (``doc(...)``)
that ``rspu check-config --explain`` prints.
"""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta, Struct


def doc(text: str, *, secret: bool = False) -> Meta:
    """The one-line description of a config field (shown by ``rspu check-config --explain``).

    ``secret``: the value is a credential; ``--explain`` and every other printer of the config
    show it as ``***`` (see :func:`rspu.config.explain.is_secret`)."""
    return Meta(description=text, extra={"secret": True} if secret else None)


Lat = Annotated[float, Meta(ge=-90.0, le=90.0)]
Lon = Annotated[float, Meta(ge=-180.0, le=180.0)]
Pos = Annotated[float, Meta(gt=0.0)]
NonNeg = Annotated[float, Meta(ge=0.0)]
Unit = Annotated[float, Meta(ge=0.0, le=1.0)]
PosInt = Annotated[int, Meta(ge=1)]
NonNegInt = Annotated[int, Meta(ge=0)]
Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3)]
# morphology kernels and windows: OpenCV builds an N x N structuring element per call; beyond a few
# hundred pixels that is minutes per frame or an allocation failure (also checked against the
# frame: rspu.config.checks)
KERNEL_MAX_PX = 255
Point2 = Annotated[list[float], Meta(min_length=2, max_length=2)]


class ConfigError(Exception):
    """A config problem: ``path`` names the key (dotted), ``reason`` says what is wrong."""

    def __init__(self, path: str, reason: str, file: str | None = None) -> None:
        self.path, self.reason, self.file = path, reason, file
        where = f"{file}: " if file else ""
        super().__init__(f"{where}{path or '<root>'}: {reason}")


class Section(Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """Base for every config section: unknown keys are errors, instances are immutable."""
