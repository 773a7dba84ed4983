"""The process boundary: shared-memory ring, the spawned worker with the real Pipeline,
msgpack results, background save/restore, cleanup after a crash."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import msgspec
import numpy as np
import pytest

from rspu import config
from rspu.service.ring import FrameRing
from rspu.service.wire import ENCODER, FROM_WORKER, Masked, Ready, Result, Saved
from rspu.service.worker import write_labels
from rspu.service.worker_process import WorkerProcess


def small_cfg(size: int = 160, detector: str = "contour") -> config.Config:
    raw = msgspec.to_builtins(config.Config())
    raw["detection"]["method"] = detector
    s = size / 960
    raw["camera"].update(width=size, height=size,
                         K=[[310.0 * s, 0.0, (size - 1) / 2], [0.0, 310.0 * s, (size - 1) / 2],
                            [0.0, 0.0, 1.0]])
    raw["background"]["bootstrap_frames"] = 3
    return config.from_dict(raw)


@pytest.mark.unit
def test_ring_write_skips_busy_slots_and_unlinks() -> None:
    ring = FrameRing.create(3, (4, 5, 3))
    name = ring.name
    try:
        assert os.path.exists(f"/dev/shm/{name}")
        imgs = [np.full((4, 5, 3), i, np.uint8) for i in range(5)]
        assert ring.write(imgs[0]) == 0
        assert ring.write(imgs[1], busy={1}) == 2  # slot 1 is in use by the worker
        assert ring.write(imgs[2], busy={0, 2}) == 1
        assert (ring.view(2) == 1).all() and (ring.view(1) == 2).all()
        other = FrameRing.attach(name, 3, (4, 5, 3))
        assert (other.view(1) == 2).all()  # same memory, no copy
        other.close()  # a worker's close never unlinks
        assert os.path.exists(f"/dev/shm/{name}")
        with pytest.raises(RuntimeError):
            ring.write(imgs[3], busy={0, 1, 2})
    finally:
        ring.close()
    assert not os.path.exists(f"/dev/shm/{name}")


@pytest.mark.service
def test_ring_unlinked_after_owner_is_killed(tmp_path: Path) -> None:
    """The daemon dying with SIGKILL must not leak the segment (the resource tracker unlinks)."""
    code = ("import sys, time; from rspu.service.ring import FrameRing; "
            "r = FrameRing.create(2, (8, 8, 3)); print(r.name, flush=True); time.sleep(30)")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                         text=True)
    name = p.stdout.readline().strip()
    assert name and os.path.exists(f"/dev/shm/{name}")
    p.send_signal(signal.SIGKILL)
    p.wait()
    end = time.monotonic() + 5
    while os.path.exists(f"/dev/shm/{name}") and time.monotonic() < end:
        time.sleep(0.05)
    assert not os.path.exists(f"/dev/shm/{name}")


@pytest.mark.unit
def test_messages_roundtrip_numpy_scalars() -> None:
    from rspu.messages import TrackBatch, TrackObject

    obj = TrackObject(track_id=1, lat=np.float64(33.9), lon=-117.3, x_m=np.float32(1.5), y_m=0.0,
                      speed_mps=1.0, heading_deg=0.0, length_m=4.0, width_m=1.8, stopped=np.bool_(False),
                      age_s=0.0, pos_sigma_m=0.1, bbox_px=[np.int64(1), 2, 3, 4])
    r = Result(0, 5, 123, TrackBatch(site="a", seq=5, capture_ns=123, publish_ns=0, objects=[obj]),
               {"background": np.float64(0.01)}, 1, 1, 2)
    back = FROM_WORKER.decode(ENCODER.encode(r))
    assert isinstance(back, Result) and back.batch.objects[0].lat == pytest.approx(33.9)
    assert type(back.batch.objects[0].x_m) is float


class _Collector:
    def __init__(self) -> None:
        self.q: queue.Queue = queue.Queue()
        self.exit: queue.Queue = queue.Queue()

    def get(self, kind, timeout: float = 30.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                m = self.q.get(timeout=0.1)
            except queue.Empty:
                continue
            if isinstance(m, kind):
                return m
        raise AssertionError(f"no {kind.__name__} within {timeout} s")


@pytest.mark.service
def test_worker_process_real_pipeline(tmp_path: Path, detector: str) -> None:
    """With each detector: results, the live view's labels (``want_mask``), background saves
    that write only what the detector learns, and a restart that restores only that."""
    cfg = small_cfg(detector=detector)
    keeps = detector == "contour"  # the learned detector has no background model
    cfg_bytes = msgspec.msgpack.encode(cfg)
    ring = FrameRing.create(2, (160, 160, 3))
    masks = FrameRing.create(2, (160, 160, 1))
    col = _Collector()
    w = WorkerProcess(cfg_bytes, ring, "", col.q.put, col.exit.put, masks=masks)
    try:
        w.start()
        ready = col.get(Ready, 60)
        assert ready.pid == w.pid and not ready.background_loaded
        assert ready.keeps_background == keeps
        frame = np.full((160, 160, 3), 100, np.uint8)
        cv2.circle(frame, (80, 80), 70, (120, 120, 120), -1)
        for seq in range(6):
            f = frame.copy()
            if seq >= 4:
                cv2.rectangle(f, (40 + 5 * seq, 70), (60 + 5 * seq, 90), (20, 20, 200), -1)
            slot = ring.write(f)
            t = time.time_ns()
            assert w.submit(slot, seq, t, want_mask=True)
            r = col.get(Result, 10)
            assert r.seq == seq and r.slot == slot and r.capture_ns == t and not r.error
            assert r.batch is not None and r.batch.seq == seq and r.batch.publish_ns == 0
            assert {"detection", "tracking", "geo"} <= set(r.timings)
            assert ("background" in r.timings) == keeps
            if seq >= 1 and keeps:  # the previous frame's background update ran after its reply
                assert "learn" in r.timings
            m = col.get(Masked, 10)  # the view's labels of this frame (they failed every frame
            assert (m.slot, m.seq) == (slot, seq)  # with the learned detector before)
            assert set(np.unique(masks.view(slot))) <= {0, 128, 255}
        bg = tmp_path / "bg.png"
        assert w.save(str(bg))
        s = col.get(Saved, 10)
        assert s.ok and s.written == keeps and bg.exists() == keeps
        if keeps:
            assert cv2.imread(str(bg)).shape == (160, 160, 3)
        else:  # a background from an earlier contour run is never replaced by a blank one
            cv2.imwrite(str(bg), np.full((160, 160, 3), 90, np.uint8))
        assert w.stop()
        assert w.join(5.0) and w.exitcode == 0
        assert col.exit.get(timeout=5) == 0

        # a replacement worker starts from the saved background
        col2 = _Collector()
        w2 = WorkerProcess(cfg_bytes, ring, str(bg), col2.q.put, col2.exit.put)
        w2.start()
        assert col2.get(Ready, 60).background_loaded == keeps  # only what the detector uses
        # a bad frame (wrong shape can't happen through the ring; a killed worker can)
        w2.kill()
        assert col2.exit.get(timeout=5) not in (0, None)
        assert not w2.alive()
        assert not w2.submit(0, 0, 0) or True  # sending to a dead worker never raises
    finally:
        w.kill()
        ring.close()
        masks.close()


@pytest.mark.slow  # renders a frame of 8 cars: ~4 s
def test_learned_detector_masks_are_its_detections_boxes() -> None:
    """The live view's labels with the learned detector: the detections' 3-D boxes as the camera
    sees them (no shadow label), from what the frame's result carries."""
    from rspu.pipeline import Pipeline
    from tests.test_detector import _queue_scene

    sim, frame, _ = _queue_scene()
    cfg = config.with_overrides(sim.cfg,
                                {"detection": {"method": "learned"}})
    pipe = Pipeline(cfg)
    res = pipe.process(frame, 0, 0)
    assert res.raw_detections and res.shadow is None
    dst = np.zeros(frame.shape[:2] + (1,), np.uint8)
    write_labels(dst, res.mask, res.shadow)
    assert set(np.unique(dst)) == {0, 255}
    for d in res.raw_detections:  # every detection's footprint centre is tinted
        u, v = pipe.cam.world_to_pixel(np.array([[d.x, d.y, 0.0]]))[0]
        assert dst[int(v), int(u), 0] == 255
    assert res.view("heatmap").shape == (pipe.detector.net.spec.size // 4,) * 2


@pytest.mark.slow
def test_deferred_learning_gives_the_same_results(detector: str) -> None:
    """The worker publishes before the background update (``defer_learning``) and runs it after;
    replay runs it inline. Both must produce the same masks and tracks, frame by frame (the
    learned detector with the interpreter on: its background model runs for the labels)."""
    from rspu.pipeline import Pipeline

    cfg = small_cfg(320, detector)
    if detector == "learned":
        cfg = config.with_overrides(cfg, {"interpret": {"enabled": True}})
    base = np.full((320, 320, 3), 70, np.uint8)
    cv2.circle(base, (160, 160), 150, (120, 125, 120), -1)
    inline, deferred = Pipeline(cfg), Pipeline(cfg)
    n_obj = 0
    for seq in range(40):
        f = base.copy()
        if seq >= 5:
            x = 40 + 6 * (seq - 5)
            cv2.rectangle(f, (x, 150), (x + 30, 170), (40, 40, 200), -1)
        a = inline.process(f, seq, seq)
        b = deferred.process(f, seq, seq, defer_learning=True)
        assert "learn" in a.timings and "learn" not in b.timings
        assert np.array_equal(a.mask, b.mask), seq
        assert msgspec.json.encode(a.batch) == msgspec.json.encode(b.batch), seq
        n_obj += len(a.batch.objects)
        deferred.learn()
    if detector == "contour":  # (the network sees no vehicle in a red box)
        assert n_obj > 10  # the moving box was tracked, so the comparison covered tracks
