"""Page clients without a browser, for measurements (``rspu latency --viewers N``): each one does
what the page does — reads the MJPEG stream, the batches WebSocket and /health once a second —
on a thread of its own, so the daemon under test sees real viewers. They stand for laptops at
the other end of a tunnel: on the unit their thread runs at nice 19, so what they spend parsing
video is not charged to the unit."""

from __future__ import annotations

import asyncio
import os
import threading
import time

import aiohttp


class Viewers:
    def __init__(self, base_url: str, n: int) -> None:
        self.base, self.n = base_url.rstrip("/"), n
        self.frames = [0] * n
        self.batches = [0] * n
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rspu-viewers", daemon=True)

    def start(self) -> "Viewers":
        if self.n:
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5)

    def _run(self) -> None:
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        except OSError:
            pass
        asyncio.run(self._main())

    async def _main(self) -> None:
        async with aiohttp.ClientSession(timeout=aiohttp.ClientTimeout(total=None)) as s:
            tasks = [t for i in range(self.n) for t in (self._stream(s, i), self._ws(s, i),
                                                        self._health(s))]
            await asyncio.gather(*tasks, return_exceptions=True)

    async def _stream(self, s: aiohttp.ClientSession, i: int) -> None:
        try:
            async with s.get(self.base + "/stream.mjpeg") as r:
                while not self._stop.is_set():
                    chunk = await r.content.readany()
                    if not chunk:
                        break
                    self.frames[i] += chunk.count(b"Content-Type: image/jpeg")
        except aiohttp.ClientError as e:
            self.errors.append(f"stream: {e}")

    async def _ws(self, s: aiohttp.ClientSession, i: int) -> None:
        try:
            async with s.ws_connect(self.base.replace("http", "ws", 1) + "/ws") as ws:
                while not self._stop.is_set():
                    try:
                        msg = await ws.receive(timeout=0.5)
                    except asyncio.TimeoutError:
                        continue
                    if msg.type != aiohttp.WSMsgType.TEXT:
                        break
                    self.batches[i] += 1
        except aiohttp.ClientError as e:
            self.errors.append(f"ws: {e}")

    async def _health(self, s: aiohttp.ClientSession) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                async with s.get(self.base + "/health") as r:
                    await r.read()
            except aiohttp.ClientError as e:
                self.errors.append(f"health: {e}")
            await asyncio.sleep(max(0.0, 1.0 - (time.monotonic() - t0)))
