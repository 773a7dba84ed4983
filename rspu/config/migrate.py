"""Keys that moved: an old key is an error naming its new place (``MOVED``), or, for the keys of
the last move (``RENAMED``: the flat ``[detection]`` keys that went into ``[detection.contour]``
and ``[detection.learned]``), read from the old place with a warning that names the new one;
``migrate`` rewrites a file this code wrote before a key moved."""

from __future__ import annotations

import logging

import msgspec

from .background import ShadowConfig
from .base import ConfigError
from .detection import ContourDetectionConfig, LearnedDetectionConfig
from .tracking import TrackingConfig

log = logging.getLogger("rspu.config")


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


def _renamed() -> dict[str, str]:
    """Old dotted key -> its new place, still read from the old place (with a warning)."""
    m = {}
    for sub, cls in (("contour", ContourDetectionConfig), ("learned", LearnedDetectionConfig)):
        for k in msgspec.structs.fields(cls):
            m[f"detection.{k.name}"] = f"detection.{sub}.{k.name}"
    return m


RENAMED: dict[str, str] = _renamed()


def migrate_renamed(raw: dict, file: str | None = None) -> dict:
    """``raw`` with every ``RENAMED`` key moved to its new place, one warning per file naming
    them all (``raw`` itself is not changed). A key given at both places is a ConfigError (which
    one is meant cannot be known)."""
    found = [(old, new) for old, new in RENAMED.items() if get_dotted(raw, old)[0]]
    if not found:
        return raw
    for old, new in found:
        if get_dotted(raw, new)[0]:
            raise ConfigError(old, f"moved to {new}, and {new} is set too: remove {old}", file)
    out = _move(raw, found)
    where = f"{file}: " if file else ""
    log.warning("%sconfig keys moved (read from the old place; update the file): %s", where,
                ", ".join(f"{o} -> {n}" for o, n in found))
    return out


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
    return _move(raw, list(MOVED.items()) + list(RENAMED.items()))


def _move(raw: dict, pairs: list[tuple[str, str]]) -> dict:
    out = deep_copy(raw)
    for old, new in pairs:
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
