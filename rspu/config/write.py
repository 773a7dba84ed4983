"""Writing TOML (``rspu simulate``, ``rspu calibrate --write``): no external dependency."""

from __future__ import annotations

import msgspec

from .schema import Config


def to_toml(cfg: Config) -> str:
    """Serialise a Config to TOML (used by `simulate` and `calibrate --write`)."""
    return dumps_toml(msgspec.to_builtins(cfg))


def toml_value(v: object) -> str:
    """One TOML value (scalars, strings, nested lists; numpy arrays as lists)."""
    if hasattr(v, "tolist"):
        v = v.tolist()
    if isinstance(v, tuple):
        v = list(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(d: dict, prefix: str = "") -> str:
    """Minimal TOML writer for nested dicts of scalars, lists and lists of flat tables
    (``[[zones]]``; no external dependency)."""
    lines: list[str] = []
    tables: list[tuple[str, dict]] = []
    arrays: list[tuple[str, list[dict]]] = []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((f"{prefix}{k}", v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            arrays.append((f"{prefix}{k}", v))  # an array of tables: [[name]]
        else:
            lines.append(f"{k} = {toml_value(v)}")
    out = "\n".join(lines)
    for name, sub in tables:
        body = dumps_toml(sub, f"{name}.")
        out += f"\n\n[{name}]\n{body}" if body and not body.startswith("\n") else f"\n\n[{name}]{body}"
    for name, items in arrays:
        for item in items:
            body = dumps_toml(item, f"{name}.")
            out += f"\n\n[[{name}]]\n{body}"
    return out.strip("\n") + "\n" if not prefix else out
