"""The one atomic file write: a reader sees the old file or the new one, never a torn one."""

from __future__ import annotations

import os
from pathlib import Path


def write_bytes_atomic(path: str | Path, data: bytes, *, durable: bool = False,
                       mode: int = 0o644) -> None:
    """Write ``data`` to a temporary file next to ``path`` and rename it over ``path``.

    A full disk raises OSError (ENOSPC) from the write and leaves no temporary behind.
    ``durable``: fsync the file before the rename and the directory after it (state that must
    survive a power cut)."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, mode)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            if durable:
                os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    if durable:
        try:
            dfd = os.open(p.parent, os.O_RDONLY | os.O_DIRECTORY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:  # some filesystems cannot fsync a directory
            pass


class AtomicFile:
    """A file written beside ``path`` and renamed over it only by ``commit()``.

    For outputs that stream (tracks, CPM lines): a run that fails, is interrupted or produced
    nothing calls ``discard()`` (or leaves the ``with`` block by an exception) and the file that
    was there before is untouched."""

    def __init__(self, path: str | Path, mode: str = "wb") -> None:
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self.file = open(self.tmp, mode)
        self.done = False

    def write(self, data) -> int:
        return self.file.write(data)

    def commit(self) -> None:
        if self.done:
            return
        self.done = True
        self.file.close()
        os.replace(self.tmp, self.path)

    def discard(self) -> None:
        if self.done:
            return
        self.done = True
        try:
            self.file.close()
        finally:
            try:
                os.unlink(self.tmp)
            except OSError:
                pass

    def __enter__(self) -> "AtomicFile":
        return self

    def __exit__(self, exc_type, *_: object) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()
