"""The model file and its sidecar description (read here; loaded and run by :mod:`.load`).

``<name>.onnx`` comes with ``<name>.json`` (written by ``rspu train``): the static input shape,
cell size, classes, the score threshold and the file's sha256. A missing, unreadable or
altered file is a :class:`ModelError` naming the path before the first frame, never an error
per frame.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from ..config import ConfigError
from .layout import CLASSES, IN_CH, N_OUT, STRIDE

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
DEFAULT_MODEL = MODELS_DIR / "footprint.onnx"


class ModelError(ConfigError):
    """The model file cannot be used: a config error of ``detection.learned.model`` (exit 2 in
    every command) whose reason names the file and why."""

    def __init__(self, reason: str, path: str = "detection.learned.model") -> None:
        super().__init__(path, reason)


@dataclass(frozen=True)
class ModelSpec:
    path: Path
    size: int  # input grid cells per side
    cell_m: float
    plane_m: float  # height of the grid's plane above the road
    threshold: float
    classes: tuple[str, ...]
    stride: int = STRIDE  # input cells per output cell

    @property
    def output_shape(self) -> tuple[int, int, int]:
        """What one forward pass must give (channels, rows, columns)."""
        return (N_OUT, self.size // self.stride, self.size // self.stride)


def resolve(path: str | Path | None) -> Path:
    return DEFAULT_MODEL if not path else Path(path).expanduser()


def load_spec(path: str | Path | None) -> ModelSpec:
    p = resolve(path)
    side = p.with_suffix(".json")
    if p.is_dir():
        raise ModelError(f"{p}: is a directory, not a model file")
    if not p.is_file():
        raise ModelError(f"{p}: model file not found")
    if not side.is_file():
        raise ModelError(f"{side}: the model's description (written by rspu train beside "
                         f"{p.name}) not found")
    try:
        d = json.loads(side.read_text())
        shape = [int(v) for v in d["input"]]
        cell = float(d["cell_m"])
        plane = float(d.get("plane_m", 0.0))
        want = d.get("sha256")
        classes = tuple(d.get("classes", CLASSES))
        thr = float(d.get("threshold", 0.3))
        stride = int(d.get("stride", STRIDE))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise ModelError(f"{side}: not a model description ({e})") from None
    if stride < 1 or len(shape) != 4 or shape[1] != IN_CH or shape[2] != shape[3] or shape[2] % 16:
        raise ModelError(f"{side}: input shape {shape} is not (1, {IN_CH}, S, S), S % 16 == 0")
    if int(d.get("outputs", N_OUT)) != N_OUT or classes != CLASSES:
        raise ModelError(f"{side}: outputs/classes ({d.get('outputs', N_OUT)}, {list(classes)}) "
                         f"do not match this rspu version's ({N_OUT}, {list(CLASSES)})")
    try:
        got = hashlib.sha256(p.read_bytes()).hexdigest()
    except OSError as e:
        raise ModelError(f"{p}: cannot read it ({e.strerror or e})") from None
    if want and got != want:
        raise ModelError(f"{p}: checksum {got[:12]}.. differs from {side.name}'s "
                         f"{str(want)[:12]}..: the file is damaged or not the described model")
    return ModelSpec(p, shape[2], cell, plane, thr, classes, stride)

