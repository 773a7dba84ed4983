"""Reading and validating a config: TOML file -> dict -> ``Config``, or a ``ConfigError`` that
names the key path and the reason.

The TOML file is decoded straight into the frozen section Structs, so unknown keys and
out-of-range values fail here with the key path (``camera.K``, ``background.cascade.lr``).
``[site]``, ``[camera]``, ``[roi]``, ``[source]``, ``[zenoh]`` and ``[metrics]`` are a contract
other tools write: their names and meaning must not change. A key that moved to another place is
an error that names its new place (``migrate.MOVED``), or, for the last move
(``migrate.RENAMED``), read from the old place with a warning.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path

import msgspec
import msgspec.inspect

from . import checks
from .base import ConfigError
from .migrate import check_moved, get_dotted, migrate_renamed
from .schema import Config

_PATH_RE = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)


def _dotted(path: str) -> str:
    return re.sub(r"\[(\d+)\]", r"[\1]", path).lstrip(".")


def _non_finite(v: object, path: str) -> tuple[str, float] | None:
    """The first NaN/inf number in ``v`` (any depth) and its dotted path."""
    if isinstance(v, float) and not math.isfinite(v):
        return path, v
    if isinstance(v, dict):
        for k, x in v.items():
            r = _non_finite(x, f"{path}.{k}" if path else str(k))
            if r:
                return r
    elif isinstance(v, list):
        for i, x in enumerate(v):
            r = _non_finite(x, f"{path}[{i}]")
            if r:
                return r
    return None


def _exact_length(path: str) -> int | None:
    """N if the list at dotted ``path`` must have exactly N items."""
    def bare(t: object) -> object:
        while isinstance(t, msgspec.inspect.Metadata):
            t = t.type
        return t

    t: object = bare(msgspec.inspect.type_info(Config))
    for part in re.findall(r"[^.\[\]]+|\[\d+\]", path):
        t = bare(t)
        if part.startswith("["):
            t = getattr(t, "item_type", None)
            continue
        if isinstance(t, msgspec.inspect.StructType):
            t = next((f.type for f in t.fields if f.encode_name == part), None)
        else:
            return None
    t = bare(t)
    if isinstance(t, msgspec.inspect.ListType) and t.min_length is not None \
            and t.min_length == t.max_length:
        return t.min_length
    return None


def from_dict(raw: dict, file: str | None = None) -> Config:
    """Validate a plain dict (parsed TOML) into a Config or raise ConfigError.

    Strict: no coercion (``width = "960"`` is an error, as is ``true`` for a number); every
    number must be finite (a NaN focal length or an infinite range would pass every bound); the
    rules between keys hold (rspu.config.checks)."""
    cfg = _convert(raw, file)
    checks.check(cfg, file)
    return cfg


def _convert(raw: dict, file: str | None = None) -> Config:
    """Types and per-field bounds only (a renamed key read from its old place, with a warning)."""
    raw = migrate_renamed(raw, file)
    check_moved(raw, file)
    bad = _non_finite(raw, "")
    if bad:
        raise ConfigError(bad[0], f"must be a finite number, got {bad[1]}", file)
    try:
        return msgspec.convert(raw, Config, strict=True)
    except msgspec.ValidationError as e:
        m = _PATH_RE.match(str(e))
        msg, path = (m.group("msg"), m.group("path") or "") if m else (str(e), "")
        unknown = re.match(r"Object contains unknown field `([^`]+)`", msg)
        if unknown:
            path = f"{path}.{unknown.group(1)}"
            msg = "unknown key"
        sub = re.match(r"^([A-Za-z_][A-Za-z0-9_]*): (.*)$", msg, re.S)
        if sub:  # __post_init__ convention: "key: reason"
            path, msg = f"{path}.{sub.group(1)}", sub.group(2)
        path = _dotted(path)
        if re.match(r"Expected `array` of length [<>]=", msg):
            n = _exact_length(path)
            if n is not None:
                found, v = get_dotted(raw, path) if "[" not in path else (False, None)
                got = f", got {len(v)}" if found and isinstance(v, list) else ""
                msg = f"expected exactly {n} values{got}"
        raise ConfigError(path, msg, file) from None


def read_toml(path: str | Path) -> dict:
    """The parsed TOML file, or ConfigError (not found, a directory, unreadable, not UTF-8 text,
    invalid TOML): never an OSError/UnicodeDecodeError traceback. A UTF-8 byte-order mark (what
    Notepad writes) is skipped; UTF-16 is named."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError("", "file not found", str(p)) from None
    except IsADirectoryError:
        raise ConfigError("", "is a directory, not a config file", str(p)) from None
    except PermissionError:
        raise ConfigError("", "cannot read it (permission denied; the service runs as user "
                              "rspu)", str(p)) from None
    except OSError as e:
        raise ConfigError("", f"cannot read it: {e.strerror or e}", str(p)) from None
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise ConfigError("", "is UTF-16 text (a byte-order mark FF FE / FE FF): save it as UTF-8 "
                              "(TOML is UTF-8)", str(p))
    if data.startswith(b"\xef\xbb\xbf"):  # Windows editors' UTF-8 byte-order mark: harmless
        data = data[3:]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError("", f"not a UTF-8 text file (byte {e.start}): is it a TOML config?",
                          str(p)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("", f"invalid TOML: {e}", str(p)) from None


# A site config must say where the camera is and how it sees: without these sections the
# built-in defaults (a demo camera at a demo origin) would silently publish wrong positions.
SITE_SECTIONS = ("site", "camera")


def load(path: str | Path, *, site: bool = True) -> Config:
    """Read a TOML file; relative paths inside it stay relative to the caller's cwd.

    ``site=True`` (services, replay, check-config): ``[site]`` and ``[camera]`` are required.
    Tools that use only other sections (``rspu masks``) pass ``site=False``."""
    raw = read_toml(path)
    cfg = _convert(raw, str(path))
    if site:
        for sec in SITE_SECTIONS:
            if not isinstance(raw.get(sec), dict):
                raise ConfigError(sec, f"missing: a site config needs [{sec}] (the built-in "
                                       "default is a demo value, not this site's)", str(path))
    checks.check(cfg, str(path))
    return cfg


def with_overrides(cfg: Config, patch: dict) -> Config:
    """``cfg`` with ``patch`` (nested dicts: section -> key -> value, any depth) merged in,
    validated again."""
    raw = msgspec.to_builtins(cfg)

    def merge(d: dict, p: dict) -> None:
        for k, v in p.items():
            if isinstance(v, dict) and isinstance(d.get(k), dict):
                merge(d[k], v)
            else:
                d[k] = v

    merge(raw, migrate_renamed(patch))
    return from_dict(raw)
