"""Logging setup for the long-running commands: plain text or one JSON object per line.

Every record passes a redaction filter, so a camera URL with credentials never reaches a log even
if a caller forgets to redact it. ``RateLimit`` keeps per-frame conditions (pipeline behind,
failed frames) to one line per interval with a count of what was suppressed.
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
from typing import TextIO

from .redact import redact_text as redact  # the one redaction function (rspu.service.redact)


class RedactFilter(logging.Filter):
    """Scrub credentials from the formatted message and from exception text."""

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            msg = record.getMessage()
        except Exception:  # noqa: BLE001 - a bad format string must not kill logging
            msg = str(record.msg)
        if "://" in msg:
            record.msg, record.args = redact(msg), None
        return True


_STD_ATTRS = set(vars(logging.LogRecord("", 0, "", 0, "", None, None))) | {"message", "asctime"}


class JsonFormatter(logging.Formatter):
    """One JSON object per line: ts (UTC ISO 8601), level, logger, msg, plus any ``extra=`` keys."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict = {
            "ts": _iso(record.created),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for k, v in vars(record).items():
            if k not in _STD_ATTRS and not k.startswith("_"):
                out[k] = v if isinstance(v, (str, int, float, bool, type(None))) else str(v)
        if record.exc_info:
            out["exc"] = redact(self.formatException(record.exc_info))
        return json.dumps(out, ensure_ascii=False)


class TextFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        s = f"{_iso(record.created)} {record.levelname:<7} {record.name}: {record.getMessage()}"
        if record.exc_info:
            s += "\n" + redact(self.formatException(record.exc_info))
        return s


def _iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + f".{int(t % 1 * 1000):03d}Z"


def setup(fmt: str = "text", level: str = "info", stream: TextIO | None = None) -> logging.Logger:
    """Configure the ``rspu`` logger (idempotent: replaces handlers set by an earlier call)."""
    log = logging.getLogger("rspu")
    for h in list(log.handlers):
        log.removeHandler(h)
    h = logging.StreamHandler(stream or sys.stderr)
    h.setFormatter(JsonFormatter() if fmt == "json" else TextFormatter())
    h.addFilter(RedactFilter())
    log.addHandler(h)
    log.setLevel(getattr(logging, level.upper(), logging.INFO))
    log.propagate = False
    return log


class RateLimit:
    """Allow one log line per ``interval_s``; count the events in between (thread-safe)."""

    def __init__(self, interval_s: float = 10.0) -> None:
        self.interval_s = interval_s
        self._last = -1e18
        self._suppressed = 0
        self._lock = threading.Lock()

    def hit(self, k: int = 1) -> int | None:
        """Record ``k`` events. Returns the number of events since the last line if a line is due."""
        now = time.monotonic()
        with self._lock:
            self._suppressed += k
            if now - self._last >= self.interval_s:
                n, self._suppressed, self._last = self._suppressed, 0, now
                return n
            return None
