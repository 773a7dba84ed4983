"""The one atomic file write: a reader sees the old file or the new one, never a torn one.

What is never destroyed (each was once): a device node, a FIFO or a socket at the target is not
a file to replace (``--out /dev/full`` as root renamed a regular file over the device node);
character devices (``/dev/null``, ``/dev/stdout``, a terminal) and FIFOs are written directly,
as a shell redirection would, because writing *to* them is what such a path means and there is
nothing there a rename could keep; sockets, block devices and directories are refused. A
symbolic link is followed: the file it points to is replaced and the link stays a link. A file
that is replaced keeps its permission bits (a 0644 config stays 0644, a 0600 one 0600); a new
file gets the usual ``0666 & ~umask``. Every failure is a :class:`WriteError` naming the target
(not the temporary), with no temporary left behind.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path


class WriteError(OSError):
    """Writing ``filename`` failed (full disk, read-only filesystem, quota, a FIFO without a
    reader, a target that is not a file); an earlier file there is unchanged."""


def target_kind(path: str | Path) -> str:
    """How ``path`` is written: ``"new"`` (nothing there), ``"file"`` (a regular file, replaced
    by rename), ``"direct"`` (a character device or FIFO, written in place) or ``"refuse:WHY"``
    (a socket, block device, directory or another special file). Symbolic links are followed."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return "new"
    except OSError as e:
        return f"refuse:cannot look at it ({e.strerror or e})"
    m = st.st_mode
    if stat.S_ISREG(m):
        return "file"
    if stat.S_ISCHR(m) or stat.S_ISFIFO(m):
        return "direct"
    what = ("a directory" if stat.S_ISDIR(m) else "a socket" if stat.S_ISSOCK(m)
            else "a block device" if stat.S_ISBLK(m) else "not a regular file")
    return (f"refuse:is {what}: rspu writes regular files (and writes character devices such "
            "as /dev/null and FIFOs directly), it never replaces anything else")


def _resolve(path: str | Path) -> Path:
    """The file a (chain of) symbolic link(s) names, when that is a regular file or nothing yet;
    the path itself otherwise (``/dev/stdout`` -> ``/proc/self/fd/1`` -> ``pipe:[..]`` is
    opened as given)."""
    p = Path(path)
    if not p.is_symlink():
        return p
    try:
        if not stat.S_ISREG(os.stat(p).st_mode):
            return p
    except FileNotFoundError:
        pass
    except OSError:
        return p
    return Path(os.path.realpath(p))


def _fail(e: OSError, target: Path) -> WriteError:
    return WriteError(e.errno or errno.EIO, e.strerror or str(e), str(target))


def _open_direct(p: Path) -> int:
    """A character device or FIFO opened for writing; a FIFO nobody reads is an error, not a
    hang."""
    try:
        fd = os.open(p, os.O_WRONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as e:
        if e.errno == errno.ENXIO:
            raise WriteError(errno.ENXIO, "a FIFO with no reader", str(p)) from None
        raise _fail(e, p) from None
    os.set_blocking(fd, True)
    return fd


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _new_mode(target: Path, kind: str, mode: int | None) -> int | None:
    """Bits for the replacement: ``mode`` if given, else the replaced file's; None = the
    umask's default (what ``open`` gives)."""
    if mode is not None:
        return mode
    if kind == "file":
        try:
            return stat.S_IMODE(os.stat(target).st_mode)
        except OSError:
            return None
    return None


def _check_kind(p: Path) -> str:
    kind = target_kind(p)
    if kind.startswith("refuse:"):
        raise WriteError(errno.EEXIST, kind[len("refuse:"):], str(p))
    return kind


def write_bytes_atomic(path: str | Path, data: bytes, *, durable: bool = False,
                       mode: int | None = None) -> None:
    """Write ``data`` to a temporary file next to ``path`` and rename it over ``path`` (a
    character device or FIFO is written directly, see the module docstring).

    A full disk raises WriteError (ENOSPC) and leaves no temporary behind. ``durable``: fsync
    the file before the rename and the directory after it (state that must survive a power
    cut). ``mode``: the new file's bits (default: the replaced file's, else 0666 & ~umask)."""
    p = _resolve(path)
    kind = _check_kind(p)
    if kind == "direct":
        fd = _open_direct(p)
        try:
            _write_all(fd, data)
        except OSError as e:
            raise _fail(e, p) from None
        finally:
            os.close(fd)
        return
    bits = _new_mode(p, kind, mode)
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o666)
        try:
            if bits is not None:
                os.fchmod(fd, bits)
            _write_all(fd, data)
            if durable:
                os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, p)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError) and not isinstance(e, WriteError):
            raise _fail(e, p) from None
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
    was there before is untouched. A character device or FIFO target is written directly
    (there is no earlier file to keep)."""

    def __init__(self, path: str | Path, mode: str = "wb") -> None:
        self.path = _resolve(path)
        self.kind = _check_kind(self.path)
        self.done = False
        if self.kind == "direct":
            self.tmp = None
            self.file = os.fdopen(_open_direct(self.path), mode)
            return
        bits = _new_mode(self.path, self.kind, None)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        try:
            self.file = open(self.tmp, mode)
            if bits is not None:
                os.fchmod(self.file.fileno(), bits)
        except OSError as e:
            self._unlink()
            raise _fail(e, self.path) from None

    def write(self, data) -> int:
        try:
            return self.file.write(data)
        except OSError as e:
            raise _fail(e, self.path) from None

    def flush(self) -> None:
        try:
            self.file.flush()
        except OSError as e:
            raise _fail(e, self.path) from None

    def _unlink(self) -> None:
        if self.tmp is not None:
            try:
                os.unlink(self.tmp)
            except OSError:
                pass

    def commit(self) -> None:
        """Close and rename over the target; on a write error (a full disk shows up at close)
        the temporary is removed, the target is untouched and WriteError is raised."""
        if self.done:
            return
        self.done = True
        try:
            self.file.close()
            if self.tmp is not None:
                os.replace(self.tmp, self.path)
        except OSError as e:
            self._unlink()
            raise _fail(e, self.path) from None

    def discard(self) -> None:
        if self.done:
            return
        self.done = True
        try:
            self.file.close()
        except OSError:
            pass
        finally:
            self._unlink()

    def __enter__(self) -> "AtomicFile":
        return self

    def __exit__(self, exc_type, *_: object) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


class AtomicFiles:
    """Several files that appear together or not at all: each is written to a temporary beside
    its target as it is made, and ``commit()`` renames them all (``discard()`` removes them).

    For outputs made one by one over a long run (``rspu detect --draw``): a run that fails at
    the 900th image leaves the drawings of an earlier run as they were."""

    def __init__(self) -> None:
        self.staged: list[tuple[Path, Path]] = []  # (temporary, target)
        self.direct = 0

    def add(self, path: str | Path, data: bytes) -> None:
        p = _resolve(path)
        kind = _check_kind(p)
        if kind == "direct":  # nothing to keep: written now
            write_bytes_atomic(p, data)
            self.direct += 1
            return
        bits = _new_mode(p, kind, None)
        tmp = p.with_name(f".{p.name}.{len(self.staged)}.tmp-{os.getpid()}")
        self.staged.append((tmp, p))
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o666)
            try:
                if bits is not None:
                    os.fchmod(fd, bits)
                _write_all(fd, data)
            finally:
                os.close(fd)
        except OSError as e:
            raise _fail(e, p) from None

    def commit(self) -> None:
        try:
            for tmp, p in self.staged:
                os.replace(tmp, p)
        except OSError as e:
            self.discard()
            raise _fail(e, p) from None
        self.staged = []

    def discard(self) -> None:
        for tmp, _ in self.staged:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        self.staged = []
