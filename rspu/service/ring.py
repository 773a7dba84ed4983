"""The frame ring: ``slots`` HxWx3 uint8 frames in one named shared-memory segment.

The supervisor creates it up front and copies each frame into a free slot; only the slot number
crosses the pipe (rspu.service.wire), and the worker runs the pipeline on the slot in place.
"""

from __future__ import annotations

import os
import secrets
from multiprocessing import shared_memory

import numpy as np


class FrameRing:
    """``slots`` frames of ``shape`` uint8 in one named shared-memory segment.

    The creator owns the segment and must ``close(unlink=True)`` it; the multiprocessing resource
    tracker also unlinks it if the creating process dies without doing so. Workers ``attach``
    without registering with the tracker, so a worker exit never removes the daemon's segment.
    """

    def __init__(self, shm: shared_memory.SharedMemory, slots: int, shape: tuple[int, int, int],
                 owner: bool) -> None:
        self.shm, self.slots, self.shape, self.owner = shm, slots, tuple(shape), owner
        self.frames = np.ndarray((slots, *shape), np.uint8, buffer=shm.buf)
        self._next = 0

    @classmethod
    def create(cls, slots: int, shape: tuple[int, int, int]) -> "FrameRing":
        size = int(slots * np.prod(shape))
        name = f"rspu-{os.getpid()}-{secrets.token_hex(4)}"
        return cls(shared_memory.SharedMemory(name=name, create=True, size=size), slots, shape, True)

    @classmethod
    def attach(cls, name: str, slots: int, shape: tuple[int, int, int]) -> "FrameRing":
        from multiprocessing import resource_tracker

        orig = resource_tracker.register
        resource_tracker.register = lambda *a, **k: None  # type: ignore[assignment]
        try:  # Python 3.11 has no track=False: keep the worker out of the tracker
            shm = shared_memory.SharedMemory(name=name)
        finally:
            resource_tracker.register = orig  # type: ignore[assignment]
        return cls(shm, slots, shape, False)

    @property
    def name(self) -> str:
        return self.shm.name

    def write(self, image: np.ndarray, busy: set[int] | frozenset[int] = frozenset()) -> int:
        """Copy ``image`` into the next slot not in ``busy``; return the slot index."""
        for _ in range(self.slots):
            slot = self._next
            self._next = (self._next + 1) % self.slots
            if slot not in busy:
                np.copyto(self.frames[slot], image, casting="no")
                return slot
        raise RuntimeError("no free slot in the frame ring")

    def view(self, slot: int) -> np.ndarray:
        return self.frames[slot]

    def close(self, unlink: bool | None = None) -> None:
        unlink = self.owner if unlink is None else unlink
        self.frames = None  # type: ignore[assignment]  # drop the exported buffer before close
        try:
            self.shm.close()
        except BufferError:
            pass
        if unlink:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass
