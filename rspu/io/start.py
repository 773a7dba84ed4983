"""Where a background model starts from: the one place that decides it.

A saved state (the service's own periodic save, a ``--background`` given on the command line)
wins over the configured ``background.image``; nothing usable means bootstrapping from the first
frames.
"""

from __future__ import annotations

import os

import numpy as np

from ..config import BackgroundConfig
from .images import read_image


def start_background_path(cfg: BackgroundConfig, saved: str = "") -> str:
    """``saved`` if that file exists, else ``background.image`` ("" = bootstrap)."""
    if saved and os.path.isfile(saved):
        return saved
    return cfg.image


def load_start_background(path: str, shape: tuple[int, int] | None = None) -> np.ndarray | None:
    """The BGR image at ``path``; None for "", an unreadable file or (``shape`` = (H, W) given) an
    image of another size."""
    img = read_image(path) if path else None
    if img is not None and shape is not None and img.shape[:2] != tuple(shape):
        return None
    return img


def start_background(cfg: BackgroundConfig, saved: str = "",
                     shape: tuple[int, int] | None = None) -> np.ndarray | None:
    """The image to start from (see the module docstring), or None to bootstrap."""
    return load_start_background(start_background_path(cfg, saved), shape)
