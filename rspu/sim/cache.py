"""The cache of simulated scenes that ``bench``, ``demo`` and ``latency`` share.

A scene is rendered once (by :func:`rspu.sim.export.write_scene`) into the user cache
(``$RSPU_CACHE``, default ``~/.cache/rspu``) and reused while it is complete and its site.toml
loads. A site.toml written before a config key moved is migrated in place rather than the scene
being rendered again: the renderer's output does not depend on where the key lives.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from .. import config
from ..io.images import write_text_atomic

SCENE_FILES = ("video.mp4", "site.toml", "gt.jsonl")


def cache_root() -> Path:
    return Path(os.environ.get("RSPU_CACHE", Path.home() / ".cache" / "rspu"))


def usable(d: Path) -> bool:
    """A cached scene is reused only if complete and its site.toml loads (migrated if needed)."""
    if not all((d / f).exists() for f in SCENE_FILES):
        return False
    site = d / "site.toml"
    try:
        config.load(site, site=False)  # written by rspu simulate
    except config.ConfigError as e:
        if not e.reason.startswith("moved to "):
            return False
        try:
            raw = config.migrate(config.read_toml(site))
            config.from_dict(raw, str(site))
        except config.ConfigError:
            return False
        write_text_atomic(site, "# written by rspu simulate: the renderer's exact camera "
                                "(keys moved to their current place)\n" + config.dumps_toml(raw))
    return True


def scene(preset: str, seconds: float, seed: int, *, prefix: str = "scene",
          root: Path | None = None, announce: str = "") -> Path:
    """The folder of a rendered scene, rendering it first if the cache has none (saying so,
    prefixed ``announce``, if given)."""
    from . import presets
    from .export import write_scene

    try:
        presets.resolve(preset, seed)  # a name, or "random" (a site drawn from the seed)
    except ValueError as e:
        print(f"rspu: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    # a random site's folder names the draw of random_preset it holds: when the distribution
    # changes, older renders of the same seed are not reused
    name = f"random{presets.RANDOM_VERSION}" if preset == "random" else preset
    d = (root or cache_root()) / f"{prefix}-{name}-{seconds:g}s-seed{seed}"
    if not usable(d):
        if announce:
            print(f"{announce}: rendering a {seconds:g} s synthetic intersection into {d} (first run only)",
                  file=sys.stderr)
        d.mkdir(parents=True, exist_ok=True)
        write_scene(d, preset, seconds, seed)
    return d
