"""The compiled ETSI CPM specification (TS 103 324 V2.1.1 + ETSI-ITS-CDD), loaded once per process.

The six ASN.1 modules ship in ``rspu/v2x/asn1/`` (BSD-3, see LICENSE and LICENSE-CDD there).
Parsing them with asn1tools takes ~0.8 s; compiling the parsed tree ~0.03 s. The parse tree (plain
dicts, lists, tuples and strings) is therefore cached with :mod:`marshal` (no code execution on
load, unlike pickle) in ``$XDG_CACHE_HOME/rspu/asn1/`` (default ``~/.cache/rspu/asn1``), keyed
by a hash of the module files and the asn1tools version. A missing, unreadable or stale cache is
rebuilt silently; an unwritable cache directory only costs the parse time.
"""

from __future__ import annotations

import hashlib
import marshal
import os
import threading
from functools import lru_cache
from importlib import resources
from pathlib import Path

MODULES = (
    "ETSI-ITS-CDD.asn",
    "CPM-PDU-Descriptions.asn",
    "CPM-OriginatingStationContainers.asn",
    "CPM-SensorInformationContainer.asn",
    "CPM-PerceptionRegionContainer.asn",
    "CPM-PerceivedObjectContainer.asn",
)

_lock = threading.Lock()


def module_paths() -> list[Path]:
    base = resources.files("rspu.v2x") / "asn1"
    return [Path(str(base / m)) for m in MODULES]


def cache_dir() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(root) / "rspu" / "asn1"


def _key(paths: list[Path]) -> str:
    import asn1tools

    h = hashlib.sha256(f"asn1tools {asn1tools.__version__}\n".encode())
    for p in paths:
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:24]


def _parsed(paths: list[Path]) -> dict:
    import asn1tools

    f = cache_dir() / f"cpm-{_key(paths)}.marshal"
    try:
        return marshal.loads(f.read_bytes())
    except (OSError, EOFError, ValueError, TypeError):
        pass
    tree = asn1tools.parse_files([str(p) for p in paths])
    try:
        f.parent.mkdir(parents=True, exist_ok=True)
        tmp = f.with_name(f"{f.name}.{os.getpid()}.tmp")
        tmp.write_bytes(marshal.dumps(tree))
        os.replace(tmp, f)
    except OSError:
        pass
    return tree


def _walk_types(obj, seen: set[int]):
    """Every asn1tools codec object reachable from ``obj`` (codec and constraint-checker trees)."""
    if id(obj) in seen:
        return
    seen.add(id(obj))
    if isinstance(obj, (list, tuple)):
        for x in obj:
            yield from _walk_types(x, seen)
        return
    if isinstance(obj, dict):
        for x in obj.values():
            yield from _walk_types(x, seen)
        return
    if not type(obj).__module__.startswith("asn1tools.codecs") or not hasattr(obj, "__dict__"):
        return
    yield obj
    for v in vars(obj).values():
        if isinstance(v, (list, tuple, dict)) or type(v).__module__.startswith("asn1tools.codecs"):
            yield from _walk_types(v, seen)


def fix_vehicle_subclass(compiled) -> int:
    """Work around an asn1tools bug; returns how many type instances were patched.

    ``ObjectClass.vehicleSubClass`` is ``TrafficParticipantType (unknown | passengerCar..tram |
    agricultural)``. X.691 makes a union of single values and ranges PER-visible with the
    smallest covering range as effective constraint, here 0..14 (4 bits); pycrate encodes it so.
    asn1tools 0.169 keeps only the first alternative (0..0, 0 bits) and then ORs the value into
    the preceding bits, corrupting the message (and its constraint checker rejects 5). Both the
    codec and the constraint-checker integers are re-constrained here.
    """
    n = 0
    for t in _walk_types(list(compiled.types.values()), set()):
        if (type(t).__name__ == "Integer" and getattr(t, "name", "") == "vehicleSubClass"
                and getattr(t, "minimum", None) == 0 and getattr(t, "maximum", None) == 0):
            if hasattr(t, "number_of_bits"):
                t.set_restricted_to_range(0, 14, False)
            else:
                t.set_range(0, 14, False)
            n += 1
    return n


@lru_cache(maxsize=None)
def _compiled(codec: str):
    import asn1tools

    compiled = asn1tools.compile_dict(_parsed(module_paths()), codec)
    fix_vehicle_subclass(compiled)
    return compiled


def spec(codec: str = "uper"):
    """The asn1tools specification of the CPM modules (compiled on first use, then shared)."""
    with _lock:
        return _compiled(codec)
