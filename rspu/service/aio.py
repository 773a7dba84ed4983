"""Two asyncio helpers the service's units share: a stoppable sleep and a bounded blocking step."""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable

log = logging.getLogger("rspu.daemon")


async def sleep_or_stop(stop: asyncio.Event, delay: float) -> bool:
    """Sleep ``delay`` s; True if ``stop`` was set meanwhile."""
    try:
        await asyncio.wait_for(stop.wait(), timeout=delay)
        return True
    except asyncio.TimeoutError:
        return False


async def bounded(fn: Callable[[], object], timeout: float) -> None:
    """Run a blocking shutdown step on a *daemon* thread, wait at most ``timeout``.

    Not the default executor: its threads are joined at exit, so one stuck call (a capture hung
    in FFmpeg, a Zenoh close on a dead link) would defeat the bound."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[BaseException | None] = loop.create_future()

    def run() -> None:
        err: BaseException | None = None
        try:
            fn()
        except Exception as e:  # noqa: BLE001 - shutdown goes on regardless
            err = e
        try:
            loop.call_soon_threadsafe(lambda: fut.done() or fut.set_result(err))
        except RuntimeError:
            pass

    threading.Thread(target=run, name="rspu-shutdown-step", daemon=True).start()
    name = getattr(fn, "__qualname__", str(fn))
    try:
        err = await asyncio.wait_for(fut, timeout)
        if err is not None:
            log.warning("%s failed: %s", name, err)
    except asyncio.TimeoutError:
        log.warning("%s did not finish within %.1f s; going on", name, timeout)
