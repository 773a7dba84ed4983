"""Describing the config: every key with its description (``rspu check-config --explain``), and
the keys that lack one."""

from __future__ import annotations

import typing

import msgspec
from msgspec import Meta, Struct

from .schema import Config
from .write import toml_value


def explain(cfg: Config | None = None) -> str:
    """Every key as TOML (``cfg``'s values, defaults without one) with its description."""
    cfg = Config() if cfg is None else cfg
    lines: list[str] = []

    def walk(obj: Struct, name: str) -> None:
        hints = typing.get_type_hints(type(obj), include_extras=True)
        fields = msgspec.structs.fields(obj)
        values = msgspec.structs.asdict(obj)
        scalars = [f for f in fields if not isinstance(values[f.name], Struct)]
        if name:
            lines.append("")
            head = (type(obj).__doc__ or "").strip().splitlines()
            lines.append(f"[{name}]" + (f"  # {head[0]}" if head else ""))
        for f in scalars:
            text = _description(hints[f.name])
            raw = values[f.name]
            value = toml_value("***" if raw and is_secret(hints[f.name]) else
                               msgspec.to_builtins(raw))
            lines.append(f"{f.name} = {value}" + (f"  # {text}" if text else ""))
        for f in fields:
            sub = values[f.name]
            if isinstance(sub, Struct):
                walk(sub, f"{name}.{f.name}" if name else f.name)

    walk(cfg, "")
    return "\n".join(lines).strip("\n") + "\n"


def _description(tp: object) -> str:
    for m in getattr(tp, "__metadata__", ()):
        if isinstance(m, Meta) and m.description:
            return m.description
    return ""


def is_secret(tp: object) -> bool:
    """True for a field declared with ``doc(..., secret=True)`` (a credential: never printed)."""
    return any(isinstance(m, Meta) and (m.extra or {}).get("secret")
               for m in getattr(tp, "__metadata__", ()))


def undocumented() -> list[str]:
    """Dotted keys without a description (the tests keep this empty)."""
    out: list[str] = []

    def walk(cls: type, name: str) -> None:
        hints = typing.get_type_hints(cls, include_extras=True)
        for f in msgspec.structs.fields(cls):
            t = f.type
            if isinstance(t, type) and issubclass(t, Struct):
                walk(t, f"{name}{f.name}.")
            elif not _description(hints[f.name]):
                out.append(f"{name}{f.name}")

    walk(Config, "")
    return out
