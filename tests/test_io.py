"""rspu.io: the one image lister, atomic writes, and where a background model starts from."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from rspu import config
from rspu.io.frames import iter_frames
from rspu.io.images import list_images, read_image, write_image_atomic
from rspu.io.start import start_background, start_background_path

pytestmark = pytest.mark.unit


def _img(v: int) -> np.ndarray:
    return np.full((8, 8, 3), v, np.uint8)


def test_lister_cdnet_patterns_and_numbers(tmp_path: Path) -> None:
    d = tmp_path / "input"
    d.mkdir()
    for n in (3, 1, 2):
        cv2.imwrite(str(d / f"in{n:06d}.png"), _img(10 * n))
    cv2.imwrite(str(d / "ROI.bmp"), _img(255))  # CDnet folder: only the in*.png are frames
    assert [p.name for p in list_images(d)] == ["in000001.png", "in000002.png", "in000003.png"]
    assert list_images(d / "in%06d.png") == list_images(d)
    assert [n for n, _ in iter_frames(d)] == [1, 2, 3]
    other = tmp_path / "photos"
    other.mkdir()
    for name in ("b.tif", "a.jpg", "c.webp", "notes.txt"):
        (other / name).write_bytes(b"")
    assert [p.name for p in list_images(other)] == ["a.jpg", "b.tif", "c.webp"]


def test_atomic_write_and_start_background(tmp_path: Path) -> None:
    saved = tmp_path / "state" / "bg.png"
    write_image_atomic(saved, _img(7))
    assert not list(saved.parent.glob("*.tmp*")) and read_image(saved)[0, 0, 0] == 7
    image = tmp_path / "site-bg.png"
    write_image_atomic(image, _img(9))
    cfg = config.BackgroundConfig(image=str(image))
    # a saved state wins over background.image, which wins over bootstrapping
    assert start_background_path(cfg, str(saved)) == str(saved)
    assert start_background_path(cfg, str(tmp_path / "missing.png")) == str(image)
    assert start_background(cfg)[0, 0, 0] == 9
    assert start_background(config.BackgroundConfig()) is None
    assert start_background(cfg, shape=(4, 4)) is None  # another camera size: bootstrap
