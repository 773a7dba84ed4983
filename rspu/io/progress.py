"""A one-line progress display on stderr for long offline commands (rate-limited, no deps)."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int | None, label: str, every_s: float = 0.5, stream=None) -> None:
        self.total = total if total and total > 0 else None
        self.label = label
        self.every = every_s
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()
        self._last = 0.0
        self.n = 0
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def update(self, n: int = 1, extra: str = "") -> None:
        self.n += n
        now = time.perf_counter()
        if now - self._last < (self.every if self._tty else max(self.every, 5.0)):
            return
        self._last = now
        self._print(extra)

    def _print(self, extra: str, end: str | None = None) -> None:
        el = time.perf_counter() - self.t0
        fps = self.n / el if el > 0 else 0.0
        if self.total:
            eta = (self.total - self.n) / fps if fps > 0 else 0.0
            s = f"{self.label}: {self.n}/{self.total} ({100 * self.n / self.total:.0f}%) {fps:.1f} fps, eta {eta:.0f}s"
        else:
            s = f"{self.label}: {self.n} {fps:.1f} fps"
        if extra:
            s += f"  {extra}"
        if self._tty:
            self.stream.write("\r" + s.ljust(100)[:160] + ("" if end is None else end))
        else:
            self.stream.write(s + "\n")
        self.stream.flush()

    def close(self, extra: str = "") -> float:
        """Print the final line; returns the elapsed seconds."""
        self._print(extra, end="\n")
        return time.perf_counter() - self.t0
