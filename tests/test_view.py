"""The live view against a real daemon: ``rspu run`` / ``rspu demo`` subprocesses serving the page,
real HTTP and WebSocket clients, real TLS with certificates from deploy/zenoh/make-certs.sh, and
Debian's chromium loading the page."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import socket
import ssl
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import aiohttp
import cv2
import numpy as np
import pytest
import zenoh

from rspu.messages import from_msgpack
from tests.helpers import browser
from tests.helpers.daemon import scrape, start_daemon, write_config
from tests.helpers.net import free_port, wait_for
from tests.helpers.video import make_video
from tests.helpers.zenoh_conf import zconf

pytestmark = pytest.mark.service

REPO = Path(__file__).resolve().parents[1]
TOKEN = "0123456789abcdef-test-token"


# ----------------------------------------------------------------------------- helpers
def view_daemon(d: Path, *, view: dict | None = None, size: int = 320, secs: float = 20.0,
                detector: str = "contour"):
    """A daemon on a looped clip of a moving rectangle, with the view on a free port."""
    video = d / "clip.mp4"
    if not video.exists():
        make_video(video, size, secs)
    vp, mp = free_port(), free_port()
    cfg = write_config(d, video, size, zenoh_sec={"mode": "peer", "listen":
                                                   [f"tcp/127.0.0.1:{free_port()}"]},
                       metrics=f"127.0.0.1:{mp}", source={"loop": True},
                       extra={"view": {"listen": f"127.0.0.1:{vp}", **(view or {})},
                              "background": {"bootstrap_frames": 5},
                              "detection": {"method": detector}})
    proc = start_daemon(cfg, d / "daemon.log")
    return proc, vp, mp


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def get(url: str, headers: dict | None = None, ctx: ssl.SSLContext | None = None,
        method: str = "GET", read: int = -1) -> tuple[int, dict, bytes]:
    req = urllib.request.Request(url, headers=headers or {}, method=method)
    try:
        with urllib.request.urlopen(req, timeout=20, context=ctx) as r:
            return r.status, dict(r.headers), r.read(read) if read >= 0 else r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def first_jpeg(url: str, headers: dict | None = None, ctx: ssl.SSLContext | None = None,
               timeout: float = 20.0) -> bytes | None:
    """The first JPEG part of an MJPEG stream (None if the stream refuses us)."""
    req = urllib.request.Request(url, headers=headers or {})
    try:
        r = urllib.request.urlopen(req, timeout=timeout, context=ctx)
    except urllib.error.HTTPError:
        return None
    with r:
        assert r.headers["Content-Type"].startswith("multipart/x-mixed-replace")
        buf = b""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            buf += r.read1(65536)
            a = buf.find(b"\xff\xd8")
            b = buf.find(b"\xff\xd9", a + 2)
            if a >= 0 and b > a:
                return buf[a:b + 2]
    return None


def ready(vp: int, mp: int) -> bool:
    try:
        return scrape(mp).get('rspu_frames_total{outcome="processed"}', 0) >= 10
    except OSError:
        return False


def rss_kb(pid: int) -> int:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


# ----------------------------------------------------------------------------- config / startup
def test_non_loopback_listen_without_token_exits_2_with_the_reason(tmp_path):
    video = make_video(tmp_path / "clip.mp4", 160, 2.0)
    good = write_config(tmp_path, video, 160, zenoh_sec={"mode": "peer", "listen": []},
                        metrics="").read_text()
    assert good.count('listen = "127.0.0.1:8088"') == 1  # [view] listen, the default
    cfgp = tmp_path / "open.toml"
    cfgp.write_text(good.replace('listen = "127.0.0.1:8088"', 'listen = "0.0.0.0:8088"'))
    r = subprocess.run([sys.executable, "-m", "rspu", "run", "--config", str(cfgp)],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2, r.stderr
    assert "view.listen" in r.stderr and "token" in r.stderr and "0.0.0.0:8088" in r.stderr


# ----------------------------------------------------------------------------- the page, no auth
def test_page_stream_snapshot_ws_health_and_no_work_without_viewers(tmp_path, detector):
    """With each detector: the mask layer comes from the worker's labels (with the learned
    detector they failed every frame: no shadow mask to read)."""
    proc, vp, mp = view_daemon(tmp_path, detector=detector)
    base = f"http://127.0.0.1:{vp}"
    try:
        assert wait_for(lambda: ready(vp, mp), 60), (tmp_path / "daemon.log").read_text()
        time.sleep(1.0)
        # nobody watched yet: not one frame was drawn or encoded
        assert scrape(mp)["rspu_view_frames_encoded_total"] == 0
        st, hdr, body = get(base + "/")
        assert st == 200 and hdr["Content-Type"].startswith("text/html")
        assert b'id="map"' in body and b"{{SITE_JSON}}" not in body and b'"site": "t1"' in body
        h = json.loads(get(base + "/health")[2])
        assert h["worker"]["state"] == "ready" and h["frame_age_s"] is not None
        assert h["publishers"] == {"tracks": True, "cpm": False, "ros2": False}
        assert {"peers", "subscribers"} <= set(h["zenoh"])
        jpg = first_jpeg(base + "/stream.mjpeg?layers=tracks,roi,grid")
        img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (320, 320, 3)
        st, hdr, png = get(base + "/snapshot.png?layers=tracks,mask")
        assert st == 200 and hdr["Content-Type"] == "image/png" and png[:8] == b"\x89PNG\r\n\x1a\n"
        assert "attachment" in hdr["Content-Disposition"]
        snap = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        if detector == "contour":  # (the network finds no vehicle in a red rectangle)
            # the mask tint (vehicle pixels blended with green) is where the rectangle drives
            b_, g_, r_ = (snap[..., i].astype(int) for i in range(3))
            assert ((g_ - r_ > 40) & (g_ - b_ > 40)).sum() > 50
        assert "mask failed" not in (tmp_path / "daemon.log").read_text()
        assert get(base + "/snapshot.png?layers=bogus")[0] == 400

        async def ws_batches(n: int) -> list[dict]:
            async with aiohttp.ClientSession() as s:
                async with s.ws_connect(base.replace("http", "ws") + "/ws") as ws:
                    await ws.send_str('{"set": "anything"}')  # ignored: read-only
                    return [json.loads((await ws.receive(timeout=10)).data) for _ in range(n)]
        got = asyncio.run(ws_batches(5))
        assert [b["schema"] for b in got] == ["rspu.tracks/1"] * 5
        assert all(b2["seq"] > b1["seq"] for b1, b2 in zip(got, got[1:]))
        assert set(got[-1]) == {"schema", "site", "seq", "capture_ns", "publish_ns", "objects"}
        assert get(base + "/", method="POST")[0] == 405
    finally:
        stop(proc)
    assert proc.returncode == 0
    log = (tmp_path / "daemon.log").read_text()
    assert "mask failed" not in log and "Traceback" not in log, log
    if detector == "learned":  # nothing learned, nothing saved: no line may say otherwise
        assert "no background model" in log and "background saved" not in log, log
        assert not (tmp_path / "bg.png").exists()


def test_five_viewers_share_one_encode_per_frame(tmp_path):
    """Five pages streaming the same overlays cost one encode per frame, not five."""
    proc, vp, mp = view_daemon(tmp_path, view={"fps": 5.0})
    base = f"http://127.0.0.1:{vp}"

    async def watch(secs: float) -> list[int]:
        async def one(s: aiohttp.ClientSession) -> int:
            n = 0
            async with s.get(base + "/stream.mjpeg") as r:
                end = time.monotonic() + secs
                while time.monotonic() < end:
                    chunk = await r.content.readany()
                    n += chunk.count(b"Content-Type: image/jpeg")
            return n

        async with aiohttp.ClientSession() as s:
            return await asyncio.gather(*(one(s) for _ in range(5)))

    try:
        assert wait_for(lambda: ready(vp, mp), 60)
        assert first_jpeg(base + "/stream.mjpeg")  # the encoder process is up
        e0 = scrape(mp)["rspu_view_frames_encoded_total"]
        counts = asyncio.run(watch(6.0))
        encoded = scrape(mp)["rspu_view_frames_encoded_total"] - e0
        assert min(counts) >= 10, counts  # every viewer got the video (~5 FPS)
        assert encoded <= max(counts) + 2, (encoded, counts)  # one encode served all five
        assert encoded <= 6.0 * 5 + 3  # never above [view] fps
    finally:
        stop(proc)


def test_stalled_clients_are_dropped_without_growing_memory(tmp_path):
    proc, vp, mp = view_daemon(tmp_path)
    socks: list[socket.socket] = []
    try:
        assert wait_for(lambda: ready(vp, mp), 60)
        assert first_jpeg(f"http://127.0.0.1:{vp}/stream.mjpeg")  # warm: encoder, pools
        time.sleep(1.0)
        rss0 = rss_kb(proc.pid)
        for path in ("/stream.mjpeg", "/stream.mjpeg?layers=tracks", "/stream.mjpeg", "/ws"):
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            s.connect(("127.0.0.1", vp))
            hdr = f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{vp}\r\n"
            if path == "/ws":
                hdr += ("Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
                        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n")
            s.sendall((hdr + "\r\n").encode())
            socks.append(s)  # and never read from again
        peak = rss0
        dropped = 0.0
        end = time.monotonic() + 25
        while time.monotonic() < end:
            time.sleep(0.5)
            peak = max(peak, rss_kb(proc.pid))
            dropped = scrape(mp)["rspu_view_clients_dropped_total"]
            if dropped >= 3:  # the three video streams; a WebSocket of small batches may drain
                break
        assert dropped >= 3, (tmp_path / "daemon.log").read_text()[-2000:]
        assert "dropped (took nothing for" in (tmp_path / "daemon.log").read_text()
        # a stalled reader holds at most about one frame: no queue grows
        assert peak - rss0 < 20_000, (rss0, peak)
        # and the service went on: batches kept coming, a fresh viewer still gets frames
        n0 = scrape(mp)['rspu_frames_total{outcome="processed"}']
        assert wait_for(lambda: scrape(mp)['rspu_frames_total{outcome="processed"}'] > n0 + 5, 10)
        assert first_jpeg(f"http://127.0.0.1:{vp}/stream.mjpeg")
    finally:
        for s in socks:
            s.close()
        stop(proc)


# ----------------------------------------------------------------------------- authentication
def test_token_no_frame_without_it(tmp_path):
    proc, vp, mp = view_daemon(tmp_path, view={"token": TOKEN})
    base = f"http://127.0.0.1:{vp}"
    try:
        assert wait_for(lambda: ready(vp, mp), 60)
        for path in ("/", "/stream.mjpeg", "/snapshot.png", "/health", "/ws", "/?token=wrong"):
            st, _, body = get(base + path)
            assert st == 401, (path, st)
            assert b"\xff\xd8" not in body and b"PNG" not in body
        st, _, _ = get(base + "/stream.mjpeg", {"Authorization": "Bearer not-the-token-at-all"})
        assert st == 401
        # the bearer header opens everything
        assert first_jpeg(base + "/stream.mjpeg", {"Authorization": f"Bearer {TOKEN}"})
        # ?token= once: a cookie derived from it (not the token itself), then a redirect to /
        opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor())
        with opener.open(base + f"/?token={TOKEN}", timeout=5) as r:
            assert r.status == 200 and r.geturl() == base + "/"
        cookie = [c for c in opener.handlers if isinstance(c, urllib.request.HTTPCookieProcessor)
                  ][0].cookiejar
        (c,) = list(cookie)
        assert c.name == "rspu_view" and TOKEN not in c.value
        with opener.open(base + "/snapshot.png", timeout=10) as r:
            assert r.read(8) == b"\x89PNG\r\n\x1a\n"

        async def ws_status(headers: dict) -> int:
            async with aiohttp.ClientSession() as s:
                try:
                    async with s.ws_connect(base.replace("http", "ws") + "/ws", headers=headers):
                        return 101
                except aiohttp.WSServerHandshakeError as e:
                    return e.status
        assert asyncio.run(ws_status({})) == 401
        auth = {"Authorization": f"Bearer {TOKEN}"}
        assert asyncio.run(ws_status(auth)) == 101
        assert asyncio.run(ws_status({**auth, "Origin": "http://evil.example"})) == 403
        # another Host (DNS rebinding) is refused even with the token
        assert get(base + "/", {**auth, "Host": "evil.example"})[0] == 403
        assert TOKEN not in (tmp_path / "daemon.log").read_text()
    finally:
        stop(proc)


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    if not shutil.which("openssl"):
        pytest.skip("openssl not installed")
    d = tmp_path_factory.mktemp("certs")
    subprocess.run(["sh", str(REPO / "deploy/zenoh/make-certs.sh"), "-H", "localhost", str(d)],
                   check=True, capture_output=True)
    return d


def test_tls_client_certificates(tmp_path, certs):
    proc, vp, mp = view_daemon(tmp_path, view={
        "tls_certificate": str(certs / "view.pem"), "tls_private_key": str(certs / "view.key"),
        "tls_client_ca": str(certs / "ca.pem")})
    base = f"https://localhost:{vp}"

    def ctx(who: str | None) -> ssl.SSLContext:
        c = ssl.create_default_context(cafile=str(certs / "ca.pem"))
        if who:
            c.load_cert_chain(str(certs / f"{who}.pem"), str(certs / f"{who}.key"))
        return c

    try:
        assert wait_for(lambda: ready(vp, mp), 60)
        with pytest.raises((ssl.SSLError, urllib.error.URLError, ConnectionError)):
            get(base + "/stream.mjpeg", ctx=ctx(None), read=100)  # no certificate: no TLS
        # a certificate from another CA is refused in the handshake too
        other = tmp_path / "other"
        subprocess.run(["sh", str(REPO / "deploy/zenoh/make-certs.sh"), str(other)], check=True,
                       capture_output=True)
        foreign = ssl.create_default_context(cafile=str(certs / "ca.pem"))
        foreign.load_cert_chain(str(other / "viewer.pem"), str(other / "viewer.key"))
        with pytest.raises((ssl.SSLError, urllib.error.URLError, ConnectionError)):
            get(base + "/stream.mjpeg", ctx=foreign, read=100)
        # the CA's vehicle certificate is not a viewer's
        st, _, body = get(base + "/stream.mjpeg", ctx=ctx("vehicle"), read=100)
        assert st == 403 and b"\xff\xd8" not in body
        assert first_jpeg(base + "/stream.mjpeg", ctx=ctx("viewer"))
    finally:
        stop(proc)


# ----------------------------------------------------------------------------- the real browser
@pytest.fixture(scope="module")
def demo_scene(tmp_path_factory):
    from rspu.sim import cache as scenes

    root = tmp_path_factory.mktemp("scenes")
    return root, scenes.scene("default", 12.0, 7, prefix="demo", root=root)


@pytest.mark.slow
@pytest.mark.skipif(not browser.available(), reason="Debian chromium not installed "
                                                     "(.ci/install-system-deps.sh)")
def test_chromium_shows_the_frame_and_as_many_vehicles_as_the_batch(tmp_path, demo_scene):
    root, _ = demo_scene
    vp, mp, zp = free_port(), free_port(), free_port()
    log = open(tmp_path / "demo.log", "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "rspu", "demo", "--cache", str(root), "--seconds", "12",
         "--view", f"127.0.0.1:{vp}", "--metrics", f"127.0.0.1:{mp}",
         "--zenoh-listen", f"tcp/127.0.0.1:{zp}"],
        stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    seen: dict[int, int] = {}  # seq -> vehicles in the batch, as Zenoh delivered it
    b = None
    try:
        with zenoh.open(zconf("peer", connect=[f"tcp/127.0.0.1:{zp}"])) as z:
            z.declare_subscriber("rspu/sim-default/tracks", lambda s: seen.__setitem__(
                (bt := from_msgpack(s.payload.to_bytes())).seq, len(bt.objects)))
            assert wait_for(lambda: any(n > 0 for n in seen.values()), 90), \
                (tmp_path / "demo.log").read_text()[-3000:]
            b = browser.Browser(1500, 900)
            b.goto(f"http://127.0.0.1:{vp}/")
            assert b.wait_js('document.body.dataset.frame === "1"', 30), "no video frame shown"
            state = b.wait_js('(() => { const c = document.getElementById("map");'
                              ' return Number(c.dataset.drawn) > 1 ? {seq: Number(c.dataset.seq),'
                              ' drawn: Number(c.dataset.drawn)} : null })()', 30)
            assert state, "no tracks on the map"
            assert wait_for(lambda: state["seq"] in seen, 5)
            assert state["drawn"] == seen[state["seq"]], (state, seen.get(state["seq"]))
            # one batch drives the picture and the map: both name the same frame and count
            same = b.wait_js('(() => { const g = (i) => document.getElementById(i).textContent;'
                             ' return g("cam-seq") !== "\u2013" && g("cam-seq") === g("map-seq")'
                             ' && g("cam-count") === g("map-count") })()', 15)
            assert same, "the camera pane and the map name different frames"
            assert b.wait_js('document.getElementById("h-worker").textContent === "ready"', 10)
            # the picture for the README once the service runs at its rate (a loaded machine
            # starts slowly); the checks above do not depend on it
            b.wait_js('Number(document.getElementById("h-fps").textContent) >= 8', 20)
            shot = tmp_path / "view.png"
            b.screenshot(shot)
    finally:
        if b is not None:
            b.close()
        stop(proc)
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[1] == 1500 and img.std() > 20
    if os.environ.get("RSPU_WRITE_DOCS"):
        shutil.copy(shot, REPO / "docs" / "view.png")
