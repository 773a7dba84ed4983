"""Where a command writes, checked before it reads its first frame.

Why: a run that fails after the whole video (an extension OpenCV cannot encode, a read-only
directory, a missing folder) wastes the run, and an output path that is one of the inputs
destroys data (``--out v.mp4`` on ``v.mp4`` truncated the video before it was read). Every
command that writes declares its inputs and outputs in one :class:`OutputPlan` and calls
``check()`` before any work; the writes themselves go through ``rspu.io.atomic`` (temp file
beside the target, renamed at the end), so a failed run leaves an earlier file as it was. A
target that is no regular file is judged as the writer will treat it (``atomic.target_kind``):
a character device or FIFO is written in place (it must be writable), a socket or block device
is refused here, before the first frame.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from .atomic import target_kind

# the files a scene folder is made of (rspu simulate; a CDnet category folder): never outputs
SCENE_FILES = ("video.mp4", "site.toml", "scene.json", "gt.jsonl", "ROI.bmp", "temporalROI.txt")
SCENE_DIRS = ("groundtruth", "input")


class OutputError(Exception):
    """An output path that cannot or must not be written; the CLI exits 2 with the message."""

    def __init__(self, flag: str, path: str | Path, reason: str) -> None:
        self.flag, self.path, self.reason = flag, str(path), reason
        super().__init__(f"{flag} {path}: {reason}")


def is_scene_dir(d: str | Path) -> bool:
    p = Path(d)
    return p.is_dir() and any((p / n).exists() for n in ("gt.jsonl", "scene.json", "groundtruth"))


@dataclass
class _In:
    path: Path
    flag: str


@dataclass
class _Out:
    path: Path
    flag: str
    kind: str  # "file" | "dir"
    formats: tuple[str, ...] | None  # allowed suffixes (lower case, with the dot); None = any
    image: bool


@dataclass
class OutputPlan:
    """The inputs and outputs of one command; ``check()`` raises OutputError for the first
    output that is an input, collides with another output, or cannot be written."""

    inputs: list[_In] = field(default_factory=list)
    outputs: list[_Out] = field(default_factory=list)
    _dirs: list[_In] = field(default_factory=list)  # input folders: not an output folder

    # ------------------------------------------------------------------ declare
    def read(self, path: str | Path | None, flag: str) -> "OutputPlan":
        """An input: a file, or a folder whose files (frames) are all inputs."""
        if not path:
            return self
        p = Path(path)
        if p.is_dir():
            self._dirs.append(_In(p, flag))
            if is_scene_dir(p):
                self.scene(p, flag)
            for f in _files(p):
                self.inputs.append(_In(f, flag))
        else:
            self.inputs.append(_In(p, flag))
            if is_scene_dir(p.parent):  # a scene's video: the whole scene is input
                self.scene(p.parent, f"the scene of {flag}")
        return self

    def scene(self, d: str | Path, flag: str) -> "OutputPlan":
        """The scene folder's own files (ground truth, camera, video) are inputs."""
        d = Path(d)
        for n in SCENE_FILES:
            if (d / n).exists():
                self.inputs.append(_In(d / n, flag))
        for n in SCENE_DIRS:
            if (d / n).is_dir():
                self._dirs.append(_In(d / n, flag))
                self.inputs += [_In(f, flag) for f in _files(d / n)]
        return self

    def write(self, path: str | Path | None, flag: str, *, kind: str = "file",
              formats: tuple[str, ...] | None = None, image: bool = False) -> "OutputPlan":
        """An output file (``kind="file"``) or folder (``"dir"``, created if missing).
        ``image``: OpenCV must be able to encode its extension; ``formats``: allowed suffixes."""
        if path is not None and str(path) != "":
            self.outputs.append(_Out(Path(path), flag, kind, formats, image))
        elif path is not None:
            raise OutputError(flag, "''", "empty path")
        return self

    # ------------------------------------------------------------------ check
    def check(self) -> None:
        ids: dict[tuple[int, int], _In] = {}
        for i in self.inputs:
            key = _ident(i.path)
            if key is not None:
                ids.setdefault(key, i)
        dirs = {k: i for i in self._dirs if (k := _ident(i.path)) is not None}
        seen: dict[Path, _Out] = {}
        writable: dict[str, str] = {}
        for o in self.outputs:
            _check_one(o, ids, dirs, writable)
            real = Path(os.path.realpath(o.path))
            if real in seen:
                raise OutputError(o.flag, o.path, f"is also the {seen[real].flag} output: two "
                                  "outputs cannot share a path")
            seen[real] = o


def _files(d: Path) -> list[Path]:
    try:
        return [p for p in d.iterdir() if p.is_file()]
    except OSError:
        return []


def _ident(p: Path) -> tuple[int, int] | None:
    try:
        st = os.stat(p)
    except OSError:
        return None
    return st.st_dev, st.st_ino


def _check_one(o: _Out, inputs: dict, dirs: dict, writable: dict) -> None:
    p = o.path
    key = _ident(p)
    if o.kind == "file":
        if p.is_dir():
            raise OutputError(o.flag, p, "is a directory; give a file name")
        if key is not None and key in inputs:
            src = inputs[key]
            what = "the input" if src.path.resolve() == p.resolve() else f"the input {src.path}"
            raise OutputError(o.flag, p, f"is {what} ({src.flag}): writing it would destroy it; "
                              "choose another output path")
        kind = target_kind(p)
        if kind.startswith("refuse:"):
            raise OutputError(o.flag, p, kind[len("refuse:"):])
        if kind == "direct":  # /dev/null, /dev/stdout, a FIFO: written in place, never renamed
            if o.formats is not None:
                _check_format(o)
            if not os.access(p, os.W_OK):
                raise OutputError(o.flag, p, "is not writable by this user")
            return
        _check_format(o)
        real = Path(os.path.realpath(p)) if p.is_symlink() else p  # its target is replaced
        parent = real.parent if str(real.parent) else Path(".")
        if not parent.exists():
            raise OutputError(o.flag, p, f"directory {parent if p.is_symlink() else p.parent} "
                              "does not exist")
        if not parent.is_dir():
            raise OutputError(o.flag, p, f"{parent} is not a directory")
        _check_writable(o, parent, writable)
        if real.exists() and not os.access(real, os.W_OK):
            raise OutputError(o.flag, p, "exists and is read-only")
    else:
        if p.exists() and not p.is_dir():
            raise OutputError(o.flag, p, "exists and is not a directory")
        if key is not None and key in dirs:
            raise OutputError(o.flag, p, f"is the input folder of {dirs[key].flag}: its files "
                              "would be overwritten; choose another folder")
        anc = p
        while not anc.exists():
            if anc.parent == anc:
                break
            anc = anc.parent
        if not anc.is_dir():
            raise OutputError(o.flag, p, f"{anc} is a file, not a directory")
        _check_writable(o, anc, writable)


def _check_format(o: _Out) -> None:
    suf = o.path.suffix.lower()
    if o.formats is not None and suf not in o.formats:
        raise OutputError(o.flag, o.path, f"cannot write {suf or 'a file without extension'} "
                          f"here; use one of {', '.join(o.formats)}")
    if o.image:
        import cv2

        if not suf or not cv2.haveImageWriter(str(o.path)):
            what = f"{suf} images" if suf else "an image without an extension"
            raise OutputError(o.flag, o.path, f"OpenCV cannot write {what}; use .png, .jpg, "
                              ".bmp or .tif")


def _check_writable(o: _Out, d: Path, seen: dict | None = None) -> None:
    """Create and remove a file in ``d``: the only test that also sees read-only mounts, ACLs
    and a root without CAP_DAC_OVERRIDE (once per folder: a thousand drawings into one folder
    are one test)."""
    if seen is not None:
        key = os.path.realpath(d)
        if key in seen:
            if seen[key]:
                raise OutputError(o.flag, o.path, seen[key])
            return
    try:
        _probe(d)
    except OSError as e:
        why = f"cannot write in {d}: {e.strerror or e}"
        if seen is not None:
            seen[key] = why
        raise OutputError(o.flag, o.path, why) from None
    if seen is not None:
        seen[key] = ""


def _probe(d: Path) -> None:
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".rspu-write-test-")
    os.close(fd)
    os.unlink(tmp)
