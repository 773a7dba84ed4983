"""The named pipeline variants that ``rspu bench`` and the suites compare: each is a set of config
overrides applied to the scene's own config, so a variant differs from the default in nothing
else."""

from __future__ import annotations

from ..config import Config, with_overrides

# name -> config overrides (section -> fields)
VARIANTS: dict[str, dict[str, dict]] = {
    "cascade": {"background": {"method": "cascade"}},
    "mog2": {"background": {"method": "mog2"}},
    "knn": {"background": {"method": "knn"}},
    # what a stock OpenCV pipeline does: MOG2, blob centroid ray-cast, no splitting
    "stock": {"background": {"method": "mog2"}, "localisation": {"method": "centroid"},
              "detection": {"contour": {"split_merged": False}}},
    "thesis": {"background": {"method": "cascade"}, "localisation": {"method": "chassis"}},
    # the cascade with the scene interpreter (off by default; before/after in one run)
    "interp": {"background": {"method": "cascade"}, "interpret": {"enabled": True}},
    # the footprint network on the frame (rspu.detector): no background model, no silhouettes
    "learned": {"detection": {"method": "learned"}},
    # the scene interpreter on top of the learned detector (the cascade runs for its labels)
    "learned-interp": {"detection": {"method": "learned"}, "interpret": {"enabled": True}},
}


def method_config(cfg: Config, method: str) -> Config:
    """The scene config with a variant applied (``cascade``, ``knn``, ``stock`` ...)."""
    if method not in VARIANTS:
        raise ValueError(f"unknown method {method!r} (choose from {', '.join(VARIANTS)})")
    return with_overrides(cfg, VARIANTS[method])
