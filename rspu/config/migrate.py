"""Keys that moved: an old key is an error naming its new place; ``migrate`` rewrites a file this
code wrote before a key moved."""

from __future__ import annotations

import msgspec

from .background import ShadowConfig
from .base import ConfigError
from .tracking import TrackingConfig


def _moved() -> dict[str, str]:
    """Old dotted key -> its new place (from the flat layout before sections were nested)."""
    m = {"fps": "source.fps", "background.hold_after_m": "background.hold.after_m",
         "background.fg_threshold": "background.cascade.fg_threshold",
         "background.shadow_suppression": "background.shadow.enabled"}
    for k in ("history", "var_threshold", "dist2_threshold"):
        m[f"background.{k}"] = f"background.stock.{k}"
    for k in msgspec.structs.fields(ShadowConfig):
        if k.name != "enabled":
            m[f"background.shadow_{k.name}"] = f"background.shadow.{k.name}"
    for f in msgspec.structs.fields(TrackingConfig):
        for k in msgspec.structs.fields(f.type):
            m[f"tracking.{k.name}"] = f"tracking.{f.name}.{k.name}"
    return m


MOVED: dict[str, str] = _moved()


def get_dotted(raw: dict, dotted: str) -> tuple[bool, object]:
    """(found, value) of the dotted key in a nested dict."""
    d: object = raw
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return False, None
        d = d[part]
    return True, d


def check_moved(raw: dict, file: str | None) -> None:
    """ConfigError for the first moved key; the reason also lists the others, so that an old
    file can be fixed in one pass."""
    moved = [(old, new) for old, new in MOVED.items() if get_dotted(raw, old)[0]]
    if moved:
        (old, new), rest = moved[0], moved[1:]
        more = f" (also {', '.join(f'{o} -> {n}' for o, n in rest)})" if rest else ""
        raise ConfigError(old, f"moved to {new}{more}", file)


def migrate(raw: dict) -> dict:
    """A copy of ``raw`` with every moved key put in its new place (a value already at the new
    place wins). For files this code wrote before a key moved (cached simulator scenes)."""
    out = deep_copy(raw)
    for old, new in MOVED.items():
        found, v = get_dotted(out, old)
        if not found:
            continue
        *head, last = old.split(".")
        parent = out
        for p in head:
            parent = parent[p]
        del parent[last]
        *nhead, nlast = new.split(".")
        d = out
        for p in nhead:
            d = d.setdefault(p, {})
        d.setdefault(nlast, v)
    return out


def deep_copy(d: dict) -> dict:
    """A copy of nested dicts (the leaves are shared)."""
    return {k: deep_copy(v) if isinstance(v, dict) else v for k, v in d.items()}
