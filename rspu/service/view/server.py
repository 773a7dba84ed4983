"""The live view's web server (aiohttp, on the daemon's own asyncio loop).

Where the pictures come from: the frame a batch was computed from is still in its shared-memory
ring slot when the batch arrives (the supervisor keeps the last result's slot untouched). The view
*pins* that slot so no new frame is written there, has the encoder process (``encoder.py``, which
attaches to the same ring) draw and encode it straight from shared memory, and unpins it: no
frame is copied between processes, pickled or touched by the worker for the view, and no drawing
runs under the daemon's GIL. Masks exist only inside the worker: when a page shows the mask tint, the
next job asks for it (``Job.want_mask``) and the worker copies its labels into a second ring
after it has sent the batch (off the latency path), then says so (``Masked``).

Each MJPEG part carries its batch's ``seq`` (``X-Rspu-Seq``): the page reads the stream itself
and draws the picture and that batch on the map together, so both show the same frame.

The encoder runs only while a video stream is open, at most ``[view] fps``, once per frame per
distinct set of overlays, whatever the number of viewers. Every client is fed newest-first: a
slow one skips frames, one whose socket accepts nothing for ``STALL_S`` is dropped, so a stalled
reader holds at most one frame.
"""

from __future__ import annotations

import asyncio
import json
import logging
import socket
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import resources
from typing import Protocol

import msgspec
from aiohttp import web

from ...geometry.camera import FisheyeCamera
from ...config import VIEW_LAYERS, Config
from ...messages import TrackBatch
from ..metrics import Metrics
from .auth import Gate, tls_context
from .draw import Overlay, build_overlay
from .encoder import EncodeJob, EncoderProcess

log = logging.getLogger("rspu.view")

STALL_S = 3.0  # a client whose socket took nothing for this long is dropped
# the kernel's send buffer per client: fixed (no autotuning to megabytes), so a reader that
# stops shows up as a write that does not finish within STALL_S, not as buffered video
SNDBUF = 256 * 1024
ENCODER_RETRY_S = 10.0  # a failed encoder process is replaced no sooner than this
MASK_WAIT_S = 0.3  # how long a frame waits for its mask before it is drawn without
BOUNDARY = "rspu-frame"
# each JPEG part names the batch it was drawn from: the page shows the picture and draws that
# batch on the map in one step (an <img> fed the stream lagged the map's newest batch by frames)
SEQ_HEADER = "X-Rspu-Seq"


class ViewError(Exception):
    """The page cannot be served (address in use, unreadable certificate)."""


class FrameSource(Protocol):
    """What the view needs of the supervisor: the ring, the last result's slot, pins."""

    ring: object | None
    masks: object | None
    learned: bytes

    @property
    def last_slot(self) -> int | None: ...

    def pin(self, slot: int) -> bool: ...

    def unpin(self, slot: int) -> None: ...


@dataclass
class Latest:
    slot: int
    batch: TrackBatch
    masked: bool = False


class Newest:
    """The newest value and a way to wait for a newer one (no queue: waiters see only the last)."""

    def __init__(self) -> None:
        self.id = 0
        self.value: object = None
        self._ev = asyncio.Event()

    def put(self, value: object) -> None:
        self.id += 1
        self.value = value
        ev, self._ev = self._ev, asyncio.Event()
        ev.set()

    async def after(self, seen: int) -> tuple[int, object]:
        while self.id <= seen:
            await self._ev.wait()
        return self.id, self.value


def parse_layers(q: str | None, default: list[str]) -> frozenset[str]:
    if q is None:
        return frozenset(default)
    got = frozenset(x for x in q.split(",") if x)
    bad = sorted(got - set(VIEW_LAYERS))
    if bad:
        raise web.HTTPBadRequest(text=f"unknown layer(s) {', '.join(bad)}; known: "
                                      f"{', '.join(VIEW_LAYERS)}\n")
    return got


class View:
    def __init__(self, cfg: Config, metrics: Metrics, status: Callable[[], dict],
                 source: FrameSource) -> None:
        self.cfg, self.vc = cfg, cfg.view
        self.metrics, self._status, self.source = metrics, status, source
        self.cam = FisheyeCamera.from_config(cfg.camera)
        self.overlay: Overlay | None = None
        self.gate = Gate(self.vc)
        self.latest: Latest | None = None
        self._results = Newest()  # a new batch (or its mask) arrived
        self._frames: dict[frozenset[str], Newest] = {}  # encoded JPEG per overlay set
        self._streams: dict[frozenset[str], int] = {}  # open video streams per overlay set
        self._ws: set[_WsClient] = set()
        self._wake = asyncio.Event()  # the set of streams changed
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="rspu-view")
        self._snapshot_lock = asyncio.Lock()
        self._mask_until = 0.0  # monotonic: ask the worker for masks until then
        self._next_frame = 0.0  # monotonic: the encoder's next slot at [view] fps
        self._learned_seen: bytes | None = None
        self._enc: EncoderProcess | None = None  # started at the first frame someone wants
        self._small_ring_warned = False
        self._enc_retry_at = 0.0
        self._runner: web.AppRunner | None = None
        self._encoder: asyncio.Task | None = None
        self._closing = False
        self._page = resources.files(__package__).joinpath("index.html").read_text("utf-8")
        self.analytics = None  # rspu.service.analytics.LiveAnalytics (set by the daemon)

    # ------------------------------------------------------------------ daemon side (loop)
    def on_batch(self, batch: TrackBatch, slot: int) -> None:
        """A published batch; its frame is in ``slot``. Cheap: no drawing here."""
        self.latest = Latest(slot, batch)
        self._results.put(None)
        if self._ws:
            data = msgspec.json.encode(batch).decode()  # once for every page
            for c in self._ws:
                c.offer(data)

    def on_masked(self, slot: int, seq: int) -> None:
        lt = self.latest
        if lt is not None and lt.slot == slot and lt.batch.seq == seq:
            lt.masked = True
            self._results.put(None)

    def wants_mask(self) -> bool:
        """Should the next frame's job ask the worker for its labels? Only while someone looks at
        the mask tint, and only around the encoder's next slot."""
        now = time.monotonic()
        if now < self._mask_until:
            return True
        if not any("mask" in k for k in self._streams):
            return False
        return now >= self._next_frame - 1.5 / self.cfg.source.fps

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> tuple[str, int]:
        loop = asyncio.get_running_loop()
        self.overlay = await loop.run_in_executor(self._pool, build_overlay, self.cfg, self.cam)
        app = web.Application(middlewares=[self.gate.middleware], client_max_size=4096)
        app.router.add_get("/", self._index)
        app.router.add_get("/stream.mjpeg", self._stream)
        app.router.add_get("/snapshot.png", self._snapshot)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/health", self._health)
        app.router.add_get("/analytics", self._analytics)
        app.router.add_post("/zones/{zone}/test", self._test_call)
        host, _, port_s = self.vc.listen.rpartition(":")
        host = host.strip("[]")
        try:
            ssl_ctx = tls_context(self.vc)
        except (OSError, ValueError) as e:
            raise ViewError(f"view.tls_certificate: cannot load the TLS files: {e}") from None
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False,
                                    shutdown_timeout=0.2)
        await self._runner.setup()
        site = web.TCPSite(self._runner, host, int(port_s), ssl_context=ssl_ctx,
                           reuse_address=True)
        try:
            await site.start()
        except OSError as e:
            await self._runner.cleanup()
            self._runner = None
            raise ViewError(f"view.listen {self.vc.listen}: cannot bind "
                            f"({e.strerror or e})") from None
        self._encoder = loop.create_task(self._encode_loop())
        addr = self._runner.addresses[0]
        return addr[0], addr[1]

    async def stop(self) -> None:
        """Before the ring goes: the encoder is done with every pinned slot when this returns."""
        self._closing = True
        for nw in self._frames.values():
            nw.put(None)
        for c in list(self._ws):
            c.offer(None)
        self._results.put(None)
        self._wake.set()
        if self._encoder is not None:
            try:
                await asyncio.wait_for(self._encoder, 1.0)
            except (asyncio.TimeoutError, asyncio.CancelledError):
                pass
        if self._runner is not None:
            try:
                await asyncio.wait_for(self._runner.cleanup(), 1.0)
            except asyncio.TimeoutError:
                log.warning("view: clients did not close within 1 s")
            self._runner = None
        try:
            await asyncio.wait_for(asyncio.get_running_loop().run_in_executor(
                self._pool, self._stop_encoder), 2.0)
        except asyncio.TimeoutError:
            log.warning("view: encoder did not stop within 2 s")
        self._pool.shutdown(wait=False)

    # ------------------------------------------------------------------ encoder
    async def _encode_loop(self) -> None:
        seen = 0
        while not self._closing:
            keys = [k for k, n in self._streams.items() if n > 0]
            if not keys:  # nobody watches: no work at all
                self._wake.clear()
                await self._wake.wait()
                continue
            now = time.monotonic()
            if now < self._next_frame:
                await asyncio.sleep(self._next_frame - now)
                continue
            seen, _ = await self._results.after(seen)
            lt = self.latest
            if lt is None or self._closing:
                continue
            if any("mask" in k for k in keys) and not lt.masked:
                lt = await self._wait_mask(lt)
            self._next_frame = time.monotonic() + 1.0 / self.vc.fps
            out = await self._render(lt, keys, "jpeg")
            if out is None:
                continue
            for k, data in out.items():  # with its batch's seq: the page's map draws that batch
                self._frames.setdefault(k, Newest()).put((lt.batch.seq, data))

    async def _wait_mask(self, lt: Latest) -> Latest:
        end = time.monotonic() + MASK_WAIT_S
        seen = self._results.id
        while not lt.masked and time.monotonic() < end:
            try:
                seen, _ = await asyncio.wait_for(self._results.after(seen),
                                                 end - time.monotonic())
            except asyncio.TimeoutError:
                break
            if self.latest is not None and self.latest.masked:
                return self.latest
        return lt

    async def _render(self, lt: Latest, keys: list[frozenset[str]], fmt: str
                      ) -> dict[frozenset[str], bytes] | None:
        """Pin the batch's slot, have the encoder process draw + encode it, unpin."""
        src = self.source
        if src.ring is None or src.last_slot != lt.slot:
            return None  # the slot no longer holds this batch's frame (worker restarted)
        if not src.pin(lt.slot):
            if not self._small_ring_warned:
                self._small_ring_warned = True
                log.warning("view: worker.ring_slots = %d leaves no slot to show a frame from "
                            "(needs >= 3); the page shows the map and the health only",
                            src.ring.slots)  # type: ignore[attr-defined]
            return None
        learned = getattr(src, "learned", b"")
        fresh = b""
        if learned and learned is not self._learned_seen:
            self._learned_seen, fresh = learned, learned
        job = EncodeJob(lt.slot, lt.masked, lt.batch, [sorted(k) for k in keys], fmt, fresh)
        try:
            out = await asyncio.get_running_loop().run_in_executor(self._pool, self._encode, job)
        finally:
            src.unpin(lt.slot)
        if out is None:
            return None
        if fmt == "jpeg":
            self.metrics.view_frames_encoded.inc(len(keys))
            self.metrics.view_encode.observe(out.seconds)
        return dict(zip(keys, out.images))

    def _start_encoder(self) -> None:
        """On the view's thread; once there is a ring (the first client's page load starts it,
        so the process is ready by the time its video is asked for). After a failure the next
        one starts ENCODER_RETRY_S later at the earliest: a failing encoder never loops."""
        if self._enc is not None and self._enc.alive():
            return
        if self.source.ring is None or time.monotonic() < self._enc_retry_at:
            raise TimeoutError("no encoder yet")
        assert self.overlay is not None
        self._enc_retry_at = time.monotonic() + ENCODER_RETRY_S
        self._enc = EncoderProcess(msgspec.msgpack.encode(self.cfg),
                                   msgspec.msgpack.encode(self.overlay.pixels()),
                                   self.source.ring, self.source.masks)  # type: ignore[arg-type]

    def _warm(self) -> None:
        if self._enc is None and self.source.ring is not None and not self._closing:
            asyncio.get_running_loop().run_in_executor(self._pool, self._start_quietly)

    def _start_quietly(self) -> None:
        try:
            self._start_encoder()
        except (OSError, EOFError, TimeoutError) as e:
            log.debug("view: encoder not started yet: %s", e)

    def _encode(self, job: EncodeJob):  # the view's thread: blocks on the pipe, not on the GIL
        try:
            self._start_encoder()
            assert self._enc is not None
            out = self._enc.encode(job)
        except (OSError, EOFError, TimeoutError) as e:
            if self._enc is not None:
                log.warning("view: encoder failed (%s); a new one in %.0f s at the earliest", e,
                            ENCODER_RETRY_S)
            self._stop_encoder()
            return None
        if out.error:
            log.warning("view: frame %d not drawn: %s", job.batch.seq, out.error)
            return None
        return out

    def _stop_encoder(self) -> None:
        if self._enc is not None:
            self._enc.stop()
            self._enc = None

    # ------------------------------------------------------------------ handlers
    async def _index(self, request: web.Request) -> web.Response:
        self._warm()
        ov = self.overlay
        site = {"site": self.cfg.site.id, "fps": self.vc.fps, "trail_s": self.vc.trail_s,
                "layers": list(VIEW_LAYERS), "default_layers": list(self.vc.layers),
                "range_m": ov.range_m if ov else 60.0, "roi_enu": ov.roi_enu if ov else [],
                "lanes_enu": ov.lanes_enu if ov else [],
                "pole_enu": [float(v) for v in self.cam.pole_foot[:2]],
                "width": self.cfg.camera.width, "height": self.cfg.camera.height}
        body = self._page.replace("{{SITE_JSON}}", json.dumps(site).replace("</", "<\\/"))
        return web.Response(text=body, content_type="text/html",
                            headers={"Cache-Control": "no-store",
                                     "Content-Security-Policy": _CSP,
                                     "X-Content-Type-Options": "nosniff",
                                     "Referrer-Policy": "no-referrer"})

    async def _stream(self, request: web.Request) -> web.StreamResponse:
        key = parse_layers(request.query.get("layers"), self.vc.layers)
        resp = web.StreamResponse(headers={
            "Content-Type": f"multipart/x-mixed-replace; boundary={BOUNDARY}",
            "Cache-Control": "no-store", "X-Content-Type-Options": "nosniff"})
        _bound_send_buffer(request)
        await resp.prepare(request)
        nw = self._frames.setdefault(key, Newest())
        self._streams[key] = self._streams.get(key, 0) + 1
        self._count_clients()
        self._wake.set()
        seen = nw.id if nw.value is None else nw.id - 1  # the current frame at once
        try:
            while not self._closing:
                seen, item = await nw.after(seen)
                if item is None:
                    continue
                seq, data = item  # type: ignore[misc]
                part = (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: "
                        f"{len(data)}\r\n{SEQ_HEADER}: {seq}\r\n\r\n").encode() + data + b"\r\n"
                if not await _write_or_drop(request, resp.write(part), self.metrics, "stream"):
                    break
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            self._streams[key] -= 1
            if not self._streams[key]:  # the last viewer of these overlays: keep no old frame
                del self._streams[key]
                self._frames.pop(key, None)
            self._count_clients()
        return resp

    async def _snapshot(self, request: web.Request) -> web.Response:
        key = parse_layers(request.query.get("layers"), self.vc.layers)
        async with self._snapshot_lock:  # one PNG at a time, whoever asks
            lt = self.latest
            if "mask" in key:
                self._mask_until = time.monotonic() + 2 * MASK_WAIT_S + 2.0 / self.cfg.source.fps
                seen = self._results.id
                end = time.monotonic() + 2.0
                while time.monotonic() < end and not (self.latest and self.latest.masked):
                    try:
                        seen, _ = await asyncio.wait_for(self._results.after(seen),
                                                         end - time.monotonic())
                    except asyncio.TimeoutError:
                        break
                lt = self.latest
            out = await self._render(lt, [key], "png") if lt is not None else None
        if out is None:
            raise web.HTTPServiceUnavailable(text="no frame processed yet\n")
        assert lt is not None
        name = f"rspu-{self.cfg.site.id}-{lt.batch.seq}.png"
        return web.Response(body=out[key], content_type="image/png", headers={
            "Content-Disposition": f'attachment; filename="{name}"', "Cache-Control": "no-store"})

    async def _websocket(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=1024)
        _bound_send_buffer(request)
        await ws.prepare(request)
        c = _WsClient()
        if self.latest is not None:
            c.offer(msgspec.json.encode(self.latest.batch).decode())
        self._ws.add(c)
        self._count_clients()
        sender = asyncio.get_running_loop().create_task(c.send_loop(request, ws, self.metrics))
        try:
            async for _ in ws:  # read-only: what a page sends is ignored
                pass
        finally:
            self._ws.discard(c)
            self._count_clients()
            sender.cancel()
        return ws

    async def _health(self, request: web.Request) -> web.Response:
        s = self._status()
        lt = self.latest
        s["frame_age_s"] = None if lt is None else round(
            max(time.time_ns() - lt.batch.capture_ns, 0) / 1e9, 3)
        s["view"] = {"streams": sum(self._streams.values()), "websockets": len(self._ws),
                     "fps": self.vc.fps}
        return web.json_response(s, headers={"Cache-Control": "no-store"})

    async def _analytics(self, request: web.Request) -> web.Response:
        an = self.analytics
        body = {"enabled": an is not None} | (an.snapshot() if an is not None else {})
        return web.json_response(body, headers={"Cache-Control": "no-store"})

    async def _test_call(self, request: web.Request) -> web.Response:
        """The page's one action (the gate let it through: authenticated, same origin)."""
        an = self.analytics
        zone = request.match_info["zone"]
        if an is None:
            raise web.HTTPNotFound(text="no zones configured\n")
        try:
            st = an.test_call(zone)
        except KeyError:
            raise web.HTTPNotFound(text=f"no zone {zone!r}\n") from None
        log.info("view: test call on zone %s from %s", zone, request.remote)
        return web.json_response(msgspec.to_builtins(st), headers={"Cache-Control": "no-store"})

    def _count_clients(self) -> None:
        self.metrics.view_clients.labels(kind="stream").set(sum(self._streams.values()))
        self.metrics.view_clients.labels(kind="websocket").set(len(self._ws))


class _WsClient:
    """One page's WebSocket: the newest batch waits to be sent, older ones are replaced."""

    def __init__(self) -> None:
        self.pending: str | None = None
        self.closed = False
        self.ev = asyncio.Event()

    def offer(self, data: str | None) -> None:
        if data is None:
            self.closed = True
        self.pending = data
        self.ev.set()

    async def send_loop(self, request: web.Request, ws: web.WebSocketResponse,
                        metrics: Metrics) -> None:
        try:
            while True:
                await self.ev.wait()
                self.ev.clear()
                data, self.pending = self.pending, None
                if self.closed:
                    await ws.close()
                    return
                if data is not None and not await _write_or_drop(
                        request, ws.send_str(data), metrics, "websocket"):
                    return
        except (ConnectionError, RuntimeError):
            pass


def _bound_send_buffer(request: web.Request) -> None:
    sock = request.transport.get_extra_info("socket") if request.transport else None
    if sock is not None:
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SNDBUF)
        except OSError:
            pass


async def _write_or_drop(request: web.Request, write, metrics: Metrics, kind: str) -> bool:
    """Write, or drop a client that took nothing for STALL_S (its socket buffer is full)."""
    try:
        await asyncio.wait_for(write, STALL_S)
        return True
    except asyncio.TimeoutError:
        metrics.view_clients_dropped.inc()
        log.info("view: %s client %s dropped (took nothing for %.0f s)", kind, request.remote,
                 STALL_S)
        if request.transport is not None:
            request.transport.abort()
        return False


_CSP = ("default-src 'none'; img-src 'self' blob: data:; connect-src 'self'; "
        "style-src 'unsafe-inline'; script-src 'unsafe-inline'; base-uri 'none'; "
        "form-action 'none'; frame-ancestors 'none'")
