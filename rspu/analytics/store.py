"""The counts in the state directory: what a restart or a crash must not lose.

One entry (``analytics.state`` in the unit's state directory, rspu.io.state: written atomically,
fsync'ed, a torn or foreign file set aside) holds the counter's closed and open bins and the
tracks still running. Its fingerprint is the approaches and the bin size: counts taken under
other approaches are set aside, never mixed in.
"""

from __future__ import annotations

from pathlib import Path

import msgspec

from ..config import Config
from ..io.state import StateError, StateStore, decode, fingerprint
from .counts import Bin, MovementCounter

ENTRY = "analytics"


def store_fingerprint(cfg: Config) -> str:
    return fingerprint({"approaches": msgspec.to_builtins(cfg.approaches),
                        "bin_s": cfg.analytics.bin_s})


def open_store(directory: str | Path, cfg: Config) -> StateStore:
    return StateStore(directory, store_fingerprint(cfg))


def load_bins(directory: str | Path, cfg: Config) -> tuple[list[Bin], str]:
    """The bins a unit stored (closed, then open ones so far); or ([], why not)."""
    d = Path(directory)
    if not d.is_dir():
        return [], "not a directory"
    if not (d / f"{ENTRY}.state").exists():
        return [], (f"no {ENTRY}.state: the unit has counted nothing there yet (is it the "
                    "directory of `rspu run --state`?)")
    try:  # read only: an export never moves the unit's files
        hdr, st = decode((d / f"{ENTRY}.state").read_bytes())
    except (OSError, StateError) as e:
        return [], f"{ENTRY}.state is unusable: {e}"
    if hdr.fingerprint != store_fingerprint(cfg):
        return [], (f"{ENTRY}.state was counted under other [[approaches]] or another bin size "
                    "than --config has")
    return [Bin.from_dict(b) for b in st.get("closed", []) + st.get("open", [])], ""


def restore(counter: MovementCounter, store: StateStore) -> bool:
    st = store.get(ENTRY)
    return bool(st) and counter.load_state(st)


def save(counter: MovementCounter, store: StateStore) -> bool:
    return store.put(ENTRY, counter.state())
