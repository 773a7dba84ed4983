"""The asyncio helpers the service's units share: a stoppable sleep, a bounded blocking step, and
a blocking start-up step a stop need not wait for."""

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


async def in_daemon_thread(fn: Callable[[], object]) -> object:
    """``await fn()`` run on a *daemon* thread (its result, or its exception).

    For start-up steps that can take seconds on a busy box (the forkserver importing the vision
    stack, a worker fork waiting for it): a stop meanwhile cancels the wait and the process exits
    at once, where the default executor would be joined at exit."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future = loop.create_future()

    def settle(ok: bool, value: object) -> None:
        if not fut.done():
            fut.set_result(value) if ok else fut.set_exception(value)  # type: ignore[arg-type]

    def run() -> None:
        try:
            out, ok = fn(), True
        except BaseException as e:  # noqa: BLE001 - handed to the awaiting task
            out, ok = e, False
        try:
            loop.call_soon_threadsafe(settle, ok, out)
        except RuntimeError:  # the loop is closed: nobody waits any more
            pass

    threading.Thread(target=run, name="rspu-start-step", daemon=True).start()
    return await fut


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
