"""In-place edits of keys in one TOML table, keeping everything else byte for byte.

``calibrate --write`` must not reformat a hand-written site file (comments, key order, other
sections), so instead of re-serialising the Config we replace just the ``key = value`` lines (a
value may span several lines, e.g. a multi-line K array) inside the ``[table]`` and append missing
keys at the end of the table. The result is re-parsed and validated by the caller.
"""

from __future__ import annotations

import re
import tomllib

from ..config import toml_value

_HEADER = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_\-.\"' ]+?)\s*\]\]?\s*(#.*)?$")


def _strip_comment(line: str) -> str:
    """Line without a trailing comment (ignores '#' inside simple strings)."""
    out, q = [], None
    for ch in line:
        if q:
            if ch == q:
                q = None
        elif ch in "\"'":
            q = ch
        elif ch == "#":
            break
        out.append(ch)
    return "".join(out)


def _value_end(lines: list[str], start: int) -> int:
    """Index of the last line of the value that starts on ``lines[start]`` (bracket balance)."""
    depth = 0
    for j in range(start, len(lines)):
        body = _strip_comment(lines[j])
        if j == start:
            body = body.split("=", 1)[1] if "=" in body else body
        depth += body.count("[") + body.count("{") - body.count("]") - body.count("}")
        if depth <= 0:
            return j
    return len(lines) - 1


def set_table_keys(text: str, table: str, values: dict) -> str:
    """Return ``text`` with ``table.key = value`` set for each item of ``values``."""
    lines = text.splitlines(keepends=True)
    nl = "\r\n" if "\r\n" in text else "\n"
    start = end = None
    for i, ln in enumerate(lines):
        m = _HEADER.match(ln.rstrip("\r\n"))
        if not m:
            continue
        name = m.group(1).strip().strip("\"'")
        if start is None and name == table and not ln.lstrip().startswith("[["):
            start = i
        elif start is not None:
            end = i
            break
    if start is None:
        raw = tomllib.loads(text)
        if table in raw:
            raise ValueError(f"[{table}] is not a plain table in this file (inline or dotted keys); "
                             f"cannot edit it in place - use --out and fix by hand")
        body = "".join(f"{k} = {toml_value(v)}{nl}" for k, v in values.items())
        sep = "" if not text or text.endswith(("\n", "\r\n")) else nl
        return text + sep + f"{nl}[{table}]{nl}" + body
    if end is None:
        end = len(lines)
    todo = dict(values)
    out = lines[:start + 1]
    i = start + 1
    last_content = start  # index in `out` after which to append missing keys
    while i < end:
        ln = lines[i]
        m = re.match(r"^(\s*)([A-Za-z0-9_\-]+|\"[^\"]*\")\s*=", ln)
        if m and m.group(2).strip('"') in todo:
            key = m.group(2).strip('"')
            j = _value_end(lines, i)
            tail = lines[j].rstrip("\r\n")
            comment = ""
            stripped = _strip_comment(tail)
            if len(stripped) < len(tail):
                comment = "  " + tail[len(stripped):].strip()
            out.append(f"{m.group(1)}{m.group(2)} = {toml_value(todo.pop(key))}{comment}{nl}")
            last_content = len(out) - 1
            i = j + 1
            continue
        out.append(ln)
        if ln.strip() and not ln.lstrip().startswith("#"):
            last_content = len(out) - 1
        i += 1
    if todo:
        ins = "".join(f"{k} = {toml_value(v)}{nl}" for k, v in todo.items())
        if not out[last_content].endswith(("\n", "\r")):
            out[last_content] += nl
        out.insert(last_content + 1, ins)
    out += lines[end:]
    return "".join(out)
