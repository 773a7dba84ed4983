"""The unit's state directory: everything it learns, under one directory.

``StateStore(dir, fingerprint)`` keeps named entries (a background image, the gain field, the
interpreter's lane field and sun vector, ...), each one file ``<name>.state``:

    b"RSPUSTATE1\\n" | u32 header length | msgpack header | msgpack body

The header holds the format version, the entry name, the fingerprint of the camera config the
state was learned under, the write time and the SHA-256 of the body. A body is any msgpack value
(dicts, lists, numbers, strings, bytes) in which numpy arrays are allowed anywhere.

* Writes are atomic: a temporary file in the same directory, ``fsync``, ``rename``, ``fsync`` of
  the directory. A crash leaves the old entry or the new one, never half of one.
* Reads at start never fail the service: a file that is truncated, corrupt, of another format or
  learned under another camera config (fingerprint mismatch) is renamed ``<name>.state.bad-<ts>``
  with one WARNING and treated as absent. Only the newest ``KEEP_BAD`` set-aside files per entry
  are kept, so a recurring problem cannot fill the disk.
* A full (or read-only) disk is survived: the write is abandoned with a WARNING, the newest value
  stays in memory and ``flush()`` (called periodically by the owner, and by every later ``put``)
  retries it.
"""

from __future__ import annotations

import errno
import hashlib
import logging
import os
import struct
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from ..config import Config
from .atomic import write_bytes_atomic

log = logging.getLogger("rspu.state")

MAGIC = b"RSPUSTATE1\n"
VERSION = 1
SUFFIX = ".state"
KEEP_BAD = 3
_ND = "__ndarray__"


class _Header(msgspec.Struct, frozen=True):
    version: int
    name: str
    fingerprint: str
    written_ns: int
    sha256: str


def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        return {_ND: [a.dtype.str, list(a.shape), a.tobytes()]}
    if isinstance(obj, np.generic):
        return obj.item()
    raise NotImplementedError(f"cannot store {type(obj).__name__}")


def _decode_arrays(v: Any) -> Any:
    if isinstance(v, dict):
        if len(v) == 1 and _ND in v:
            dt, shape, buf = v[_ND]
            return np.frombuffer(buf, dtype=np.dtype(dt)).reshape(shape).copy()
        return {k: _decode_arrays(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_decode_arrays(x) for x in v]
    return v


_ENC = msgspec.msgpack.Encoder(enc_hook=_enc_hook)


def encode_value(value: Any) -> bytes:
    """msgpack with numpy arrays kept (dtype, shape): for passing state between processes."""
    return _ENC.encode(value)


def decode_value(data: bytes) -> Any:
    return _decode_arrays(msgspec.msgpack.decode(data))


def fingerprint(obj: Any) -> str:
    """A short stable hash of a config section (``cfg.camera``) or any msgpack-able value."""
    canon = msgspec.json.encode(msgspec.to_builtins(obj, enc_hook=_enc_hook), order="sorted")
    return hashlib.sha256(canon).hexdigest()[:16]


def camera_fingerprint(cfg: Any) -> str:
    """What learned image-space state depends on: the camera model and the image size."""
    return fingerprint(cfg.camera if isinstance(cfg, Config) else cfg)


class StateError(Exception):
    pass


def encode(name: str, fp: str, value: Any) -> bytes:
    body = _ENC.encode(value)
    hdr = msgspec.msgpack.encode(_Header(VERSION, name, fp, time.time_ns(),
                                         hashlib.sha256(body).hexdigest()))
    return MAGIC + struct.pack(">I", len(hdr)) + hdr + body


def decode(data: bytes) -> tuple[_Header, Any]:
    """Parse one state file's bytes; StateError says what is wrong."""
    if not data.startswith(MAGIC):
        raise StateError("not an rspu state file")
    off = len(MAGIC)
    if len(data) < off + 4:
        raise StateError("truncated header")
    (n,) = struct.unpack(">I", data[off:off + 4])
    off += 4
    if len(data) < off + n:
        raise StateError("truncated header")
    try:
        hdr = msgspec.msgpack.decode(data[off:off + n], type=_Header)
    except msgspec.DecodeError as e:
        raise StateError(f"bad header: {e}") from None
    if hdr.version != VERSION:
        raise StateError(f"format version {hdr.version} (this build reads {VERSION})")
    body = data[off + n:]
    if hashlib.sha256(body).hexdigest() != hdr.sha256:
        raise StateError("checksum mismatch (truncated or corrupt)")
    try:
        return hdr, _decode_arrays(msgspec.msgpack.decode(body))
    except (msgspec.DecodeError, ValueError, TypeError) as e:
        raise StateError(f"bad body: {e}") from None


def atomic_write(path: Path, data: bytes) -> None:
    """tmp + fsync + rename + fsync(dir). Raises OSError; leaves no temporary behind."""
    write_bytes_atomic(path, data, durable=True, mode=0o640)


class StateStore:
    """Named entries under one directory; see the module docstring for the guarantees."""

    def __init__(self, directory: str | Path, fingerprint: str, *, retry_s: float = 30.0) -> None:
        self.dir = Path(directory)
        self.fp = fingerprint
        self.retry_s = retry_s
        self._pending: dict[str, Any] = {}  # name -> value whose write failed
        self._next_retry = 0.0
        self._warned_full = False
        self.set_aside: list[Path] = []
        self.write_errors = 0
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            log.warning("state directory %s cannot be created (%s): state is kept in memory only",
                        self.dir, e)
        self._clean_tmp()

    def path(self, name: str) -> Path:
        if not name or "/" in name or name.startswith("."):
            raise ValueError(f"bad state entry name {name!r}")
        return self.dir / f"{name}{SUFFIX}"

    def _clean_tmp(self) -> None:
        try:
            for p in self.dir.glob(f".*{SUFFIX}.tmp-*"):  # left by a crash mid-write
                p.unlink(missing_ok=True)
        except OSError:
            pass

    # ------------------------------------------------------------------ read
    def get(self, name: str, default: Any = None) -> Any:
        """The stored value, or ``default`` if absent/unusable (then set aside, one WARNING)."""
        if name in self._pending:
            return self._pending[name]
        p = self.path(name)
        try:
            data = p.read_bytes()
        except FileNotFoundError:
            return default
        except OSError as e:  # unreadable (permissions, EIO, a directory)
            self._set_aside(p, f"unreadable: {e}")
            return default
        try:
            hdr, value = decode(data)
        except StateError as e:
            self._set_aside(p, str(e))
            return default
        if hdr.name != name:
            self._set_aside(p, f"holds entry {hdr.name!r}")
            return default
        if hdr.fingerprint != self.fp:
            self._set_aside(p, f"learned under another camera config (fingerprint {hdr.fingerprint},"
                               f" now {self.fp})")
            return default
        return value

    def names(self) -> list[str]:
        try:
            return sorted(p.name[:-len(SUFFIX)] for p in self.dir.glob(f"*{SUFFIX}")
                          if not p.name.startswith("."))
        except OSError:
            return []

    def _set_aside(self, p: Path, why: str) -> None:
        ts = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        bad = p.with_name(f"{p.name}.bad-{ts}")
        k = 1
        while bad.exists():
            bad = p.with_name(f"{p.name}.bad-{ts}-{k}")
            k += 1
        try:
            os.replace(p, bad)
            self.set_aside.append(bad)
            log.warning("state %s: %s; set aside as %s, starting without it", p.name, why, bad.name)
        except OSError as e:
            log.warning("state %s: %s; could not set it aside (%s), ignoring it", p.name, why, e)
            return
        olds = sorted(p.parent.glob(f"{p.name}.bad-*"), key=lambda q: q.stat().st_mtime)
        for q in olds[:-KEEP_BAD]:
            try:
                q.unlink()
            except OSError:
                pass

    # ------------------------------------------------------------------ write
    def put(self, name: str, value: Any) -> bool:
        """Store atomically. False (and kept for ``flush``) if the disk refused it."""
        self._pending[name] = value
        return self.flush(force=True, only=name) and self.flush(force=True)

    def flush(self, force: bool = False, only: str | None = None) -> bool:
        """Retry writes that failed (at most every ``retry_s`` unless forced). True if none left."""
        if not self._pending:
            return True
        now = time.monotonic()
        if not force and now < self._next_retry:
            return False
        for name in ([only] if only else list(self._pending)):
            if name not in self._pending:
                continue
            value = self._pending[name]
            try:
                data = encode(name, self.fp, value)
                atomic_write(self.path(name), data)
            except OSError as e:
                self.write_errors += 1
                self._next_retry = now + self.retry_s
                full = e.errno in (errno.ENOSPC, errno.EDQUOT)
                if not self._warned_full:
                    self._warned_full = True
                    log.warning("state %s not written (%s)%s; kept in memory, retrying every %.0f s",
                                name, e.strerror or e, ": disk full" if full else "", self.retry_s)
                return False
            if self._pending.get(name) is value:
                del self._pending[name]
            if self._warned_full:
                self._warned_full = False
                log.info("state %s written again after earlier failures", name)
        return not self._pending

    @property
    def pending(self) -> list[str]:
        return sorted(self._pending)

    def delete(self, name: str) -> None:
        self._pending.pop(name, None)
        try:
            self.path(name).unlink()
        except OSError:
            pass


# --------------------------------------------------------------------------- the unit's directory
BACKGROUND = "background.png"


class UnitState:
    """``--state DIR`` of ``rspu run`` / ``rspu replay``: the background image the worker saves
    (``DIR/background.png``, written atomically by the worker) plus its record in the store
    (camera fingerprint, image size), and any other named entry (``store``).

    At start a background learned under another camera config, of another size or unreadable is
    set aside (``background.png.bad-<ts>``) with one WARNING: the unit bootstraps instead."""

    def __init__(self, directory: str | Path, cfg: Any) -> None:
        self.dir = Path(directory)
        self.cfg = cfg
        self.store = StateStore(self.dir, camera_fingerprint(cfg))
        self.background_path = str(self.dir / BACKGROUND)

    def check_at_start(self) -> bool:
        """True if a usable background is there (kept for the worker to start from)."""
        p = Path(self.background_path)
        meta = self.store.get("background")  # a mismatched record is set aside by the store
        if not p.exists():
            return False
        cam = self.cfg.camera
        why = ""
        if meta is None and self.store.set_aside:
            why = "its record was learned under another camera config"
        else:
            from .images import read_image

            try:
                img = read_image(str(p))
            except Exception as e:  # noqa: BLE001 - any decoder failure = unusable
                img, why = None, f"unreadable ({e})"
            if img is None:
                why = why or "unreadable (truncated or not an image)"
            elif img.shape[:2] != (cam.height, cam.width):
                why = f"it is {img.shape[1]}x{img.shape[0]}, the camera {cam.width}x{cam.height}"
        if why:
            ts = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
            bad = p.with_name(f"{p.name}.bad-{ts}")
            try:
                os.replace(p, bad)
                log.warning("state %s set aside as %s: %s; bootstrapping the background", p.name,
                            bad.name, why)
            except OSError as e:
                log.warning("state %s unusable (%s) and cannot be set aside (%s)", p.name, why, e)
            self.store.delete("background")
            return False
        if meta is None:  # a background from before the state record existed: adopt it
            self.saved()
        return True

    def saved(self) -> None:
        """The worker wrote background.png: record what it belongs to."""
        cam = self.cfg.camera
        self.store.put("background", {"file": BACKGROUND, "width": cam.width,
                                      "height": cam.height, "saved_ns": time.time_ns()})
