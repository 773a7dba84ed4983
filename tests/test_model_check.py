"""A learned-detector model that cannot run is a config error of ``detection.learned.model``
(exit 2, the file and the reason named) in ``check-config`` and at the start of ``replay`` and
``run``: checked once, before the first frame, never an error per frame (issue 27 item 2)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from rspu import config
from rspu.config import LearnedDetectionConfig
from rspu.detector.load import load_model
from rspu.detector.model import ModelError

from .helpers.onnx_tiny import conv_model, write_model

ROOT = Path(__file__).resolve().parents[1]


def _site(tmp_path: Path, model: str, url: str = "") -> Path:
    raw = {"site": {"id": "t", "latitude": 52.0, "longitude": 13.0},
           "camera": {"width": 64, "height": 64, "K": [[30, 0, 31.5], [0, 30, 31.5], [0, 0, 1]],
                      "D": [0, 0, 0, 0], "rvec": [3.14159, 0, 0], "tvec": [0, 0, 9]},
           "roi": {"max_range_m": 10.0},
           "detection": {"method": "learned", "learned": {"model": model}}}
    if url:
        raw["source"] = {"url": url}
    p = tmp_path / "site.toml"
    p.write_text(config.dumps_toml(raw))
    return p


def _bad_models(tmp_path: Path) -> dict[str, tuple[str, str]]:
    """name -> (model path, what the reason must say)."""
    d = tmp_path / "adir.onnx"
    d.mkdir()
    text = tmp_path / "text.onnx"
    write_model(text, b"this is not a model\n", 64)
    wrong_out = write_model(tmp_path / "nine.onnx", conv_model(6, 9, 64), 64)  # 9 outputs, not 11
    wrong_in = write_model(tmp_path / "four.onnx", conv_model(4, 11, 64), 64)  # 4 input channels
    wrong_desc = write_model(tmp_path / "desc.onnx", conv_model(6, 9, 64), 64, outputs=9)
    return {"missing": (str(tmp_path / "gone.onnx"), "not found"),
            "directory": (str(d), "is a directory"),
            "text file": (str(text), "OpenCV cannot load"),
            "wrong output shape": (str(wrong_out), "output is (9, 16, 16)"),
            "wrong input shape": (str(wrong_in), "does not run"),
            "description of another version": (str(wrong_desc), "outputs/classes")}


@pytest.mark.unit
def test_every_unusable_model_is_a_model_error_naming_the_key(tmp_path):
    for name, (path, why) in _bad_models(tmp_path).items():
        with pytest.raises(ModelError) as e:
            load_model(LearnedDetectionConfig(model=path))
        assert e.value.path == "detection.learned.model", name
        assert why in e.value.reason and Path(path).stem in e.value.reason, (name, e.value.reason)


@pytest.mark.unit
def test_a_model_of_the_described_shape_loads_once_per_process(tmp_path):
    good = write_model(tmp_path / "ok.onnx", conv_model(6, 11, 64), 64)
    a = load_model(LearnedDetectionConfig(model=str(good)))
    assert a.spec.output_shape == (11, 16, 16)
    assert load_model(LearnedDetectionConfig(model=str(good))) is a  # not loaded again


def _rspu(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rspu", *args], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)


@pytest.mark.unit
def test_check_config_refuses_each_unusable_model_and_accepts_a_good_one(tmp_path):
    for name, (path, why) in _bad_models(tmp_path).items():
        cfg = _site(tmp_path, path)
        r = _rspu("check-config", str(cfg))
        assert r.returncode == 2, (name, r.stdout, r.stderr)
        assert "detection.learned.model" in r.stderr and why in r.stderr, (name, r.stderr)
        assert "Traceback" not in r.stderr, name
    good = write_model(tmp_path / "ok.onnx", conv_model(6, 11, 64), 64)
    r = _rspu("check-config", str(_site(tmp_path, str(good))))
    assert r.returncode == 0, r.stderr
    assert "detection learned" in r.stdout


@pytest.mark.unit
def test_replay_and_run_refuse_a_wrong_shape_model_at_start(tmp_path):
    """A wrong-shape model with a matching .json: exit 2 before the first frame (it used to die
    in replay with an IndexError and exit 134, and fail every frame in run)."""
    bad = write_model(tmp_path / "nine.onnx", conv_model(6, 9, 64), 64)
    vid = tmp_path / "v.avi"
    cfg = _site(tmp_path, str(bad), str(vid))
    w = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 64))
    for _ in range(3):
        w.write(np.zeros((64, 64, 3), np.uint8))
    w.release()
    out = tmp_path / "t.jsonl"
    r = _rspu("replay", str(vid), "--config", str(cfg), "--out", str(out))
    assert r.returncode == 2, r.stderr
    assert "detection.learned.model" in r.stderr and "output is (9, 16, 16)" in r.stderr
    assert "Traceback" not in r.stderr and not out.exists()
    r = _rspu("run", "--config", str(cfg))
    assert r.returncode == 2, r.stderr
    assert "detection.learned.model" in r.stderr and "Traceback" not in r.stderr
