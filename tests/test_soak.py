"""Soak: >= 36,000 frames (an hour at 10 FPS) through `rspu run` at full speed (ordered source,
every frame processed), daemon and worker RSS, open file descriptors and threads sampled.
After warm-up nothing may grow by more than 5 % (fds and threads: constant).

    RSPU_RUN_SOAK=1 RSPU_SOAK_FRAMES=36000 RSPU_SOAK_SIZE=320 nice -n 19 python -m pytest -s tests/test_soak.py

It runs only with RSPU_RUN_SOAK=1 (about 15 minutes): the README's test command skips it.

Figures are printed and, with RSPU_RELIABILITY_JSON=path, stored for the reliability table of
docs/results.md."""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest
import zenoh

from tests.helpers.daemon import Watcher, scrape, start_daemon, stop_daemon, write_config
from tests.helpers.net import free_port, wait_for
from tests.helpers.reliability import write_reliability
from tests.helpers.video import make_video
from tests.helpers.zenoh_conf import zconf

pytestmark = pytest.mark.service

FRAMES = int(os.environ.get("RSPU_SOAK_FRAMES", "36000"))
SIZE = int(os.environ.get("RSPU_SOAK_SIZE", "320"))
WARMUP = 0.2  # first fraction of the frames


def proc_sample(pid: int) -> dict[str, float]:
    st = {}
    for line in open(f"/proc/{pid}/status"):
        k, _, v = line.partition(":")
        if k in ("VmRSS", "Threads"):
            st[k] = float(v.split()[0])
    return {"rss_mb": st["VmRSS"] / 1024, "threads": st["Threads"],
            "fds": float(len(os.listdir(f"/proc/{pid}/fd")))}


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("RSPU_RUN_SOAK"), reason="the soak: RSPU_RUN_SOAK=1 runs it")
def test_soak_memory_fds_threads_flat(tmp_path):
    mport = free_port()
    ep = f"tcp/127.0.0.1:{free_port()}"
    video = make_video(tmp_path / "v.mp4", SIZE, 30.0)
    cfg = write_config(tmp_path, video, SIZE, metrics=f"127.0.0.1:{mport}", site="soak",
                       source={"loop": True, "realtime": False},
                       zenoh_sec={"mode": "peer", "listen": [ep], "connect": []})
    proc = start_daemon(cfg, tmp_path / "daemon.log")
    samples: list[dict] = []
    t0 = time.monotonic()
    try:
        with zenoh.open(zconf("peer", connect=[ep])) as sess:
            w = Watcher(sess, "soak")
            assert wait_for(lambda: len(w.samples) >= 5, 60), (tmp_path / "daemon.log").read_text()
            w.sub.undeclare()  # sampling only: do not keep every batch in this process
            st = w.status()
            wpid = st["worker"]["pid"]
            done = 0.0
            while done < FRAMES:
                time.sleep(5.0)
                assert proc.poll() is None, (tmp_path / "daemon.log").read_text()[-3000:]
                m = scrape(mport)
                done = m['rspu_frames_total{outcome="processed"}']
                s = {"t": time.monotonic() - t0, "frames": done,
                     "daemon": proc_sample(proc.pid), "worker": proc_sample(wpid)}
                samples.append(s)
            m = scrape(mport)
            st = w.status()
            assert st["worker"]["pid"] == wpid and m["rspu_worker_restarts_total"] == 0
            assert m['rspu_frames_total{outcome="failed"}'] == 0
            assert stop_daemon(proc, 10) < 5.0 and proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    post = [s for s in samples if s["frames"] >= WARMUP * FRAMES]
    assert len(post) >= 4, samples
    k = max(1, len(post) // 10)
    res = {"frames": int(samples[-1]["frames"]), "size": SIZE,
           "duration_s": round(samples[-1]["t"], 1),
           "fps": round(samples[-1]["frames"] / samples[-1]["t"], 1)}
    for who in ("daemon", "worker"):
        first = np.mean([s[who]["rss_mb"] for s in post[:k]])
        last = np.mean([s[who]["rss_mb"] for s in post[-k:]])
        res[f"{who}_rss_mb_after_warmup"] = round(float(first), 1)
        res[f"{who}_rss_mb_end"] = round(float(last), 1)
        res[f"{who}_rss_growth_pct"] = round(100 * (last / first - 1), 2)
        for q in ("fds", "threads"):
            vals = [s[who][q] for s in post]
            res[f"{who}_{q}"] = [min(vals), max(vals)]
    print("\nsoak:", json.dumps(res))
    (tmp_path / "soak.json").write_text(json.dumps({"result": res, "samples": samples}))
    write_reliability("soak", res, merge=False)
    assert res["frames"] >= FRAMES
    for who in ("daemon", "worker"):
        assert res[f"{who}_rss_growth_pct"] <= 5.0, res
        assert res[f"{who}_fds"][1] - res[f"{who}_fds"][0] <= 2, res
        assert res[f"{who}_threads"][1] - res[f"{who}_threads"][0] <= 2, res
