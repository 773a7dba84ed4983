"""Frictions found by trying rspu as a new user would (issue 11 item 8), each now a test."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def test_eval_plot_without_matplotlib_exits_2_with_the_install_hint(monkeypatch, capsys, tmp_path):
    from rspu.cmd import eval as evaluate

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as after a plain `pip install .`
    called = []
    monkeypatch.setattr(evaluate, "run_eval", lambda a: called.append(a))
    args = argparse.Namespace(plot=str(tmp_path / "x.png"))
    assert evaluate.main(args) == 2
    err = capsys.readouterr().err
    assert "rspu[eval]" in err and "matplotlib" in err
    assert not called  # said before the scoring, not after it


def test_demo_help_documents_every_option_with_defaults():
    r = subprocess.run([sys.executable, "-m", "rspu", "demo", "--help"], capture_output=True,
                       text=True, timeout=60, cwd=ROOT)
    out = " ".join(r.stdout.split())
    for opt, words in (("--seed", "random seed"), ("--zenoh-listen", "endpoint"),
                       ("--cache", "reused")):
        assert opt in out and words in out, (opt, out)
    assert "(default: 7)" in out and "(default: tcp/127.0.0.1:7447)" in out


def test_preview_labels_drawn_once_and_a_legend():
    from rspu.geometry.camera import FisheyeCamera
    from rspu.messages import TrackBatch
    from rspu.service.preview import annotate

    K = np.array([[100.0, 0, 159.5], [0, 100.0, 159.5], [0, 0, 1]])
    cam = FisheyeCamera(K, np.zeros(4), np.diag([1.0, -1.0, -1.0]), np.array([0, 0, 9.5]), 320,
                        320)
    frame = np.full((320, 320, 3), 128, np.uint8)
    b = TrackBatch(site="t", seq=1, capture_ns=1, publish_ns=2, objects=[])
    img = annotate(frame, b, cam)
    legend = img[320 - 60:, :160]
    assert (legend == (0, 0, 255)).all(axis=2).any()  # the "stopped" swatch
    assert (legend == (0, 255, 255)).all(axis=2).any()  # the "moving" swatch
