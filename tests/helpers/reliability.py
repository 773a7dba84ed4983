"""The reliability figures the fault, multi-host and soak tests measure: printed, and with
RSPU_RELIABILITY_JSON=path merged into that file for tools/reliability.py."""

from __future__ import annotations

import json
import os
from pathlib import Path


def write_reliability(section: str, values: dict, merge: bool = True) -> None:
    """``values`` into ``section`` of the RSPU_RELIABILITY_JSON file (merged with what it holds,
    or replacing it); nothing without the variable."""
    out = os.environ.get("RSPU_RELIABILITY_JSON")
    if not out:
        return
    try:
        d = json.loads(Path(out).read_text())
    except (OSError, ValueError):
        d = {}
    if merge:
        d.setdefault(section, {}).update(values)
    else:
        d[section] = values
    Path(out).write_text(json.dumps(d, indent=1))
