"""Frame ingest for the live service: RTSP/HTTP cameras, video files, image folders.

Why this shape:
- A camera must never take the service down: ``start()`` never raises for an unreachable
  camera, the reader reconnects forever with capped exponential backoff (reset after a frame).
- A camera that stops sending but keeps its TCP socket open blocks FFmpeg's ``read()``; a
  watchdog thread that never touches OpenCV notices the frame age, declares ``stalled`` and
  abandons the stuck capture (``release()`` from another thread while ``read()`` runs is not safe
  in OpenCV/FFmpeg). A fresh reader thread opens a new capture; the abandoned thread releases its
  capture and exits when its read finally returns (bounded by the FFmpeg read timeout).
- Latency must not grow when processing is slower than the camera: live (and ``realtime``) sources
  keep only the newest frame; overwritten frames are counted in ``stats.frames_dropped``.
  ``realtime=False`` files are read as fast as they are consumed, without drops.
- Timestamps are honest: ``capture_ns`` is ``time.time_ns()`` when the decoded frame arrived.

Process-global side effect: opening a live source sets the environment variable
``OPENCV_FFMPEG_CAPTURE_OPTIONS`` (OpenCV reads it inside ``VideoCapture.open``) to
``rtsp_transport;tcp|analyzeduration;...`` built from the config. A value set by the user before
the first open is respected and left alone. Opens are serialised by a module lock so two sources
with different options cannot race on the variable.
"""

from __future__ import annotations

import logging
import os
import random
import threading
import time
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable
from urllib.parse import unquote, urlsplit

import cv2
import numpy as np

from ..config import SourceConfig
from ..config.source import LIVE_SCHEMES
from ..io.images import list_images
from ..io.rate import rate_problem, usable_rate
from .redact import redact, redact_text

__all__ = ["Frame", "SourceStats", "Source", "open_source", "redact", "is_live_url"]

log = logging.getLogger("rspu.source")

EventCallback = Callable[[str, dict], None]

_LIVE_SCHEMES = LIVE_SCHEMES  # the config checks the same list (unknown schemes are named)
_ENV = "OPENCV_FFMPEG_CAPTURE_OPTIONS"
# FFmpeg's own log lines ("[tcp @ 0x..] Connection refused", two a second for a camera that is
# down) and OpenCV's ("[ WARN:..] global cap.cpp ... can't be used to capture by name") are
# silenced: rspu says why a camera is down itself, once, then a summary (LiveSource). A user's
# own OPENCV_FFMPEG_LOGLEVEL / OPENCV_LOG_LEVEL (debugging a camera) wins.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET, read at FFmpeg's first use
_QUIET_OPENCV = "OPENCV_LOG_LEVEL" not in os.environ
_env_lock = threading.Lock()
_env_user_value = os.environ.get(_ENV)  # a user's own setting wins over ours
_POLL_S = 0.05  # watchdog resolution
_EMA_ALPHA = 0.1
SUMMARY_S = 60.0  # a camera that stays down is summarised in the log at most this often


@dataclass
class Frame:
    """One decoded frame. ``seq`` gaps mean frames were dropped (overwritten before taken)."""

    seq: int  # 0-based index of frames produced by this source since start (monotonic)
    capture_ns: int  # time.time_ns() when the decoded frame arrived (after paced release for files)
    image: np.ndarray  # BGR uint8 HxWx3
    # time.monotonic() at the same instant: latency is measured on it, so a wall-clock jump
    # (NTP step, `date -s`) never shows up as an hour of latency
    capture_mono: float = 0.0


@dataclass
class SourceStats:
    """Snapshot of the source's counters (a copy: safe to keep)."""

    frames_read: int = 0  # frames decoded and offered to the consumer
    frames_dropped: int = 0  # overwritten before being taken by latest()
    reconnects: int = 0  # reconnect attempts (each "reconnecting" event)
    state: str = "connecting"  # connecting | up | stalled | down | eof
    last_frame_ns: int = 0  # capture_ns of the newest frame (0 = none yet)
    fps: float = 0.0  # EMA of the arrival rate
    url: str = ""  # redacted
    problem: str = ""  # why the camera cannot be opened (rspu.service.probe), while it cannot
    rate_problem: str = ""  # the connected source reports another rate than [source] fps


def is_live_url(url: str) -> bool:
    """True for network camera URLs (rtsp, rtsps, http(s), ...), False for files and folders."""
    scheme = url.split("://", 1)[0].lower() if "://" in url else ""
    return scheme in _LIVE_SCHEMES


def _local_path(url: str) -> str:
    if url.lower().startswith("file://"):
        return unquote(urlsplit(url).path)
    return url


def _as_bgr(img: np.ndarray) -> np.ndarray:
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(1.0, float(img.max())))
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return img


class Source:
    """Common delivery machinery: newest-frame slot (or a bounded FIFO), stats, events."""

    def __init__(self, cfg: SourceConfig, on_event: EventCallback | None = None) -> None:
        self.cfg = cfg
        self.url = redact(cfg.url)
        self._on_event = on_event
        self._cond = threading.Condition()
        self._slot: Frame | None = None  # newest-frame mode
        self._fifo: deque[Frame] = deque()  # ordered mode (realtime=False files)
        self._ordered = False
        self._fifo_max = 2
        self._seq = 0
        self._stats = SourceStats(url=self.url)
        self._ema_dt = 0.0
        self._last_mono = 0.0
        self._stop = threading.Event()
        self._eof = False
        self._started = False
        self._threads: list[threading.Thread] = []

    # -- consumer API -------------------------------------------------------------------------
    def start(self) -> None:
        """Spawn the reader thread(s). Never raises for an unreachable camera."""
        if self._started:
            return
        self._started = True
        self._spawn(self._run, "rspu-source")

    def latest(self, timeout: float) -> Frame | None:
        """Newest frame not yet returned (waits up to ``timeout`` s); None on timeout/EOF/stop.

        In ordered mode (``realtime=False`` file/folder) frames come in order without drops.
        """
        deadline = time.monotonic() + max(0.0, timeout)
        with self._cond:
            while True:
                if self._ordered:
                    if self._fifo:
                        f = self._fifo.popleft()
                        self._cond.notify_all()  # wake the blocked producer
                        return f
                elif self._slot is not None:
                    f, self._slot = self._slot, None
                    return f
                if self._eof or self._stop.is_set():
                    return None
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    @property
    def stats(self) -> SourceStats:
        with self._cond:
            snap = replace(self._stats)
            idle = time.monotonic() - self._last_mono if self._last_mono else 0.0
        if snap.fps > 0 and idle > max(2.0 / snap.fps, self.cfg.stall_timeout_s):
            snap.fps = 0.0  # no frames lately: report the rate as 0, not the last EMA
        return snap

    def _check_rate(self, reported: float | None, what: str) -> None:
        """The rate the file/camera reports against [source] fps (rspu.io.rate): a warning when
        they disagree, kept in the stats (a status problem) while this source is connected."""
        why = rate_problem(reported, self.cfg.fps, what)
        with self._cond:
            old, self._stats.rate_problem = self._stats.rate_problem, why
        if why and why != old:
            log.warning("source %s: %s", self.url, why)

    def _reset_rate(self) -> None:
        """Forget the arrival-rate history (a reconnect gap is not a frame interval)."""
        with self._cond:
            self._last_mono = 0.0
            self._ema_dt = 0.0

    @property
    def finished(self) -> bool:
        """True once a non-looping file/folder hit its end and every frame was taken."""
        with self._cond:
            return self._eof and self._slot is None and not self._fifo

    def stop(self) -> None:
        """Stop and join the reader (within ~1 s). A capture stuck in FFmpeg is abandoned."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        deadline = time.monotonic() + 1.0
        for t in list(self._threads):
            if t is threading.current_thread():
                continue
            t.join(max(0.0, deadline - time.monotonic()))
            if t.is_alive():
                log.warning("source %s: thread %s still blocked in the decoder; abandoned "
                            "(it releases its capture when the read returns)", self.url, t.name)

    def __enter__(self) -> "Source":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- producer helpers ---------------------------------------------------------------------
    def _run(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _spawn(self, fn: Callable[..., None], name: str, *args: object) -> threading.Thread:
        t = threading.Thread(target=fn, args=args, name=name, daemon=True)
        self._threads = [x for x in self._threads if x.is_alive()]
        self._threads.append(t)
        t.start()
        return t

    def _event(self, kind: str, **info: object) -> None:
        info["url"] = self.url
        if self._on_event is None:
            return
        try:
            self._on_event(kind, info)
        except Exception:  # a broken callback must not kill the reader
            log.exception("source %s: on_event(%r) raised", self.url, kind)

    def _set_state(self, state: str) -> None:
        with self._cond:
            self._stats.state = state

    def _deliver(self, image: np.ndarray, capture_ns: int, guard: Callable[[], bool] | None = None) -> bool:
        """Offer a frame. Returns False if it was discarded (stopping, or ``guard()`` false)."""
        image = _as_bgr(image)
        now = time.monotonic()
        with self._cond:
            if self._stop.is_set() or (guard is not None and not guard()):
                return False
            if self._ordered:
                while len(self._fifo) >= self._fifo_max and not self._stop.is_set():
                    self._cond.wait(0.1)
                if self._stop.is_set():
                    return False
            frame = Frame(self._seq, capture_ns, image, now)
            self._seq += 1
            if self._ordered:
                self._fifo.append(frame)
            else:
                if self._slot is not None:
                    self._stats.frames_dropped += 1
                self._slot = frame
            st = self._stats
            if st.state != "up":  # a frame arrived: the camera is up (files are "up" already)
                st.state = "up"
                st.problem = ""
            st.frames_read += 1
            st.last_frame_ns = capture_ns
            if self._last_mono:
                dt = now - self._last_mono
                self._ema_dt = dt if self._ema_dt == 0.0 else (1 - _EMA_ALPHA) * self._ema_dt + _EMA_ALPHA * dt
                st.fps = 1.0 / self._ema_dt if self._ema_dt > 0 else 0.0
            self._last_mono = now
            self._cond.notify_all()
        return True


# ---------------------------------------------------------------------------------------------
# Files and folders
# ---------------------------------------------------------------------------------------------
class _Reader:
    """Minimal frame iterator over a local video file or an image folder."""

    fps: float = 0.0  # the pace of a realtime file
    reported: float | None = None  # the rate the file states (None: it states none)

    def open(self) -> bool:
        raise NotImplementedError

    def read(self) -> np.ndarray | None:
        raise NotImplementedError

    def close(self) -> None:
        pass


class _VideoReader(_Reader):
    def __init__(self, path: str, fallback_fps: float) -> None:
        self.path, self.fallback_fps = path, fallback_fps
        self.cap: cv2.VideoCapture | None = None

    def open(self) -> bool:
        self.close()
        self.cap = cv2.VideoCapture(self.path, cv2.CAP_FFMPEG)
        if not self.cap.isOpened():
            self.cap = cv2.VideoCapture(self.path)  # any backend (e.g. image sequences)
        self.reported = usable_rate(float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0))
        self.fps = self.reported or self.fallback_fps
        return self.cap.isOpened()

    def read(self) -> np.ndarray | None:
        assert self.cap is not None
        ok, img = self.cap.read()
        return img if ok and img is not None else None

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()
            self.cap = None


class _FolderReader(_Reader):
    def __init__(self, path: str, fps: float) -> None:
        self.path, self.fps = path, fps
        self.files: list[Path] = []
        self.i = 0

    def open(self) -> bool:
        self.files = list_images(self.path)
        self.i = 0
        return bool(self.files)

    def read(self) -> np.ndarray | None:
        while self.i < len(self.files):
            f = self.files[self.i]
            self.i += 1
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is not None:
                return img
            log.warning("source: unreadable image %s skipped", f)
        return None


class FileSource(Source):
    """Video file or image folder. realtime: paced at the file's FPS; else ordered, no drops."""

    def __init__(self, cfg: SourceConfig, on_event: EventCallback | None, reader: _Reader) -> None:
        super().__init__(cfg, on_event)
        self._reader = reader
        self._ordered = not cfg.realtime

    def _run(self) -> None:
        r, cfg = self._reader, self.cfg
        try:
            # a file that cannot be opened (not a video, truncated before its first frame, being
            # copied in) is treated like a camera that is down: reported, retried, never "end
            # of file" (replay gives the same verdict: exit 2 with the reason)
            attempts = 0
            while not r.open():
                if attempts == 0:
                    log.warning("source %s: cannot open (not a video/image, or truncated before "
                                "its first frame); retrying every %.1f s", self.url,
                                cfg.reconnect_max_s)
                    self._set_state("down")
                    self._event("disconnected", reason="open_failed", frames=0)
                attempts += 1
                with self._cond:
                    self._stats.reconnects += 1
                if self._stop.wait(cfg.reconnect_max_s):
                    return
            if attempts:
                log.info("source %s: opened after %d failed attempts", self.url, attempts)
            fps = r.fps or cfg.fps
            period = 1.0 / fps
            self._check_rate(r.reported, "the file")
            self._set_state("up")
            log.info("source %s: opened (%.3g fps, realtime=%s, loop=%s)", self.url, fps,
                     cfg.realtime, cfg.loop)
            self._event("connected", fps=fps)
            t0 = time.monotonic()
            i = 0  # frames scheduled since t0 (continues across loops: no drift, no burst)
            in_pass = 0
            dec: list[float] = []  # recent decode times: decode starts just in time
            while not self._stop.is_set():
                if cfg.realtime and dec:
                    # decode the next frame just before it is due, not right after the last one
                    # was released: decoding then would compete with the worker for the CPU
                    # while it processes that frame (a camera's next frame is 1/fps away too)
                    lead = 1.5 * max(dec) + 0.003
                    early = t0 + i * period - lead - time.monotonic()
                    if early > 0 and self._stop.wait(early):
                        break
                td = time.monotonic()
                img = r.read()
                dec.append(time.monotonic() - td)
                del dec[:-20]
                if img is None:
                    if cfg.loop and in_pass > 0:
                        in_pass = 0
                        if r.open():
                            continue
                    break
                in_pass += 1
                if cfg.realtime:
                    target = t0 + i * period
                    wait = target - time.monotonic()
                    if wait > 0:
                        if self._stop.wait(wait):
                            break
                    elif -wait > max(1.0, 5 * period):  # decoding fell far behind: resync
                        t0, i = time.monotonic(), 0
                    i += 1
                self._deliver(img, time.time_ns())
            if not self._stop.is_set():
                self._finish()
        except Exception:
            log.exception("source %s: reader failed", self.url)
            self._finish()
        finally:
            r.close()

    def _finish(self) -> None:
        with self._cond:
            self._eof = True
            self._stats.state = "eof"
            self._cond.notify_all()
        log.info("source %s: end of input", self.url)
        self._event("eof", frames=self._stats.frames_read)


# ---------------------------------------------------------------------------------------------
# Live cameras
# ---------------------------------------------------------------------------------------------
class _Session:
    """One connection attempt: its own reader thread and capture object."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.phase = "opening"  # opening | reading | done
        self.abandoned = False
        self.result = ""  # open_failed | read_failed | stopped
        self.started = time.monotonic()
        self.opened = 0.0
        self.last_frame = 0.0
        self.frames = 0
        self.done = threading.Event()
        self.thread: threading.Thread | None = None


class LiveSource(Source):
    """RTSP/HTTP camera with reconnect, backoff and a frame-age watchdog."""

    _MAX_ABANDONED = 8  # stuck readers tolerated; beyond this wait for them before opening more

    def __init__(self, cfg: SourceConfig, on_event: EventCallback | None = None) -> None:
        super().__init__(cfg, on_event)
        self._ordered = False
        self._abandoned: list[_Session] = []
        self._rng = random.Random()
        # a camera that is down is logged once (WARNING) with the reason, then summarised at most
        # every SUMMARY_S; the attempts themselves are DEBUG (4 lines a second otherwise)
        self._down_since: float | None = None
        self._down_attempts = 0
        self._down_summary = 0.0

    # FFmpeg options ------------------------------------------------------------------------
    def ffmpeg_options(self) -> str:
        cfg = self.cfg
        opts = [f"rtsp_transport;{cfg.transport}"] if self.cfg.url.lower().startswith("rtsp") else []
        if cfg.probe_s > 0:
            us = int(cfg.probe_s * 1e6)
            opts += [f"analyzeduration;{us}", "probesize;500000"]
        if cfg.ffmpeg_options:
            opts.append(cfg.ffmpeg_options.strip("|"))
        return "|".join(opts)

    def _open_capture(self) -> cv2.VideoCapture | None:
        params = [
            cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(self.cfg.open_timeout_s * 1000),
            cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(self.cfg.read_timeout_s * 1000),
        ]
        if not _env_lock.acquire(timeout=self.cfg.open_timeout_s):
            return None
        try:
            if _QUIET_OPENCV:
                cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
            if _env_user_value is None:
                os.environ[_ENV] = self.ffmpeg_options()
            return cv2.VideoCapture(self.cfg.url, cv2.CAP_FFMPEG, params)
        finally:
            _env_lock.release()

    # Reader thread (one per session) ----------------------------------------------------------
    def _read_session(self, s: _Session) -> None:
        cap = None
        try:
            try:
                cap = self._open_capture()
            except cv2.error as e:
                (log.debug if self._down_since is not None else log.warning)(
                    "source %s: open error: %s", self.url, redact_text(str(e)))
                cap = None
            if cap is None or not cap.isOpened() or s.abandoned or self._stop.is_set():
                s.result = "open_failed" if not (s.abandoned or self._stop.is_set()) else "stopped"
                return
            s.opened = time.monotonic()
            s.phase = "reading"
            w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
            if self._down_since is not None:
                log.info("source %s: connected (%dx%d, %.3g fps) after %.1f s down, %d attempts",
                         self.url, w, h, fps, time.monotonic() - self._down_since,
                         self._down_attempts)
                self._down_since = None
            else:
                log.info("source %s: connected (%dx%d, %.3g fps, attempt %d)", self.url, w, h,
                         fps, s.n)
            self._reset_rate()
            self._check_rate(fps, "the camera")
            self._event("connected", width=w, height=h, fps=fps, session=s.n)
            while not (s.abandoned or self._stop.is_set()):
                ok, img = cap.read()
                t_ns = time.time_ns()
                if not ok or img is None:
                    s.result = "read_failed"
                    return
                if not self._deliver(img, t_ns, guard=lambda: not s.abandoned):
                    break
                s.last_frame = time.monotonic()
                s.frames += 1
            s.result = "stopped"
        except Exception as e:  # never let a decoder error escape the thread
            log.error("source %s: reader error: %s", self.url, redact_text(repr(e)))
            s.result = "read_failed"
        finally:
            if cap is not None:
                try:
                    cap.release()
                except Exception:
                    pass
            s.phase = "done"
            s.done.set()

    # Supervisor/watchdog thread: never calls OpenCV, so a blocked read cannot stop it ----------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._supervise()
                return
            except Exception:  # a bug here must not silently end ingest: log and start over
                log.exception("source %s: supervisor error; restarting it", self.url)
                self._stop.wait(self.cfg.reconnect_max_s)

    def _supervise(self) -> None:
        cfg = self.cfg
        attempt = 0  # consecutive failed attempts (reset after a frame)
        n = 0
        stalled = False
        log.info("source %s: connecting (transport=%s)", self.url, cfg.transport)
        while not self._stop.is_set():
            self._reap()
            if len(self._abandoned) >= self._MAX_ABANDONED:
                log.warning("source %s: %d readers stuck in the decoder; waiting for them",
                            self.url, len(self._abandoned))
                self._stop.wait(cfg.read_timeout_s)
                continue
            n += 1
            s = _Session(n)
            if not stalled:
                self._set_state("connecting")
            s.thread = self._spawn(self._read_session, f"rspu-source-read-{n}", s)
            outcome = self._watch(s)
            if self._stop.is_set() or outcome == "stopped":
                break
            if s.frames > 0:
                attempt = 0
            stalled = outcome == "stalled" or (stalled and s.frames == 0)
            if outcome == "stalled":
                age = time.monotonic() - (s.last_frame or s.opened)
                log.warning("source %s: stalled (no frame for %.2f s); reconnecting", self.url, age)
                with self._cond:
                    self._stats.state = "stalled"
                self._event("stalled", age_s=round(age, 3), frames=s.frames)
            elif s.frames > 0 or s.opened:
                log.warning("source %s: disconnected (%s after %d frames)", self.url,
                            outcome, s.frames)
                self._event("disconnected", reason=outcome, frames=s.frames)
            else:
                now = time.monotonic()
                if self._down_since is None:
                    self._down_since = self._down_summary = now
                    self._down_attempts = 0
                    why = self._diagnose(outcome)
                    log.warning("source %s: %s; retrying every <= %.1f s (summary every %.0f s)",
                                self.url, why, cfg.reconnect_max_s, SUMMARY_S)
                elif now - self._down_summary >= SUMMARY_S:
                    self._down_summary = now
                    why = self._diagnose(outcome)
                    log.warning("source %s: camera still not open after %.0f s, %d attempts "
                                "(last: %s)", self.url, now - self._down_since,
                                self._down_attempts + 1, why)
                else:
                    log.debug("source %s: cannot connect (%s)", self.url, outcome)
                self._down_attempts += 1
            if not stalled:
                self._set_state("down")
            attempt += 1
            base = min(cfg.reconnect_max_s, cfg.reconnect_min_s * 2.0 ** min(attempt - 1, 30))
            delay = base * (1.0 + 0.1 * self._rng.random())  # jitter: 0..10 %
            with self._cond:
                self._stats.reconnects += 1
            log.debug("source %s: reconnecting in %.2f s (attempt %d)", self.url, delay, attempt)
            self._event("reconnecting", attempt=attempt, delay_s=round(delay, 3))
            if self._stop.wait(delay):
                break
        self._set_state("down")

    def _diagnose(self, outcome: str) -> str:
        """What is wrong, in words (401, host not found, refused, timeout: rspu.service.probe);
        kept in the stats for the health JSON and sent as the "down" event's reason."""
        from .probe import diagnose

        d = diagnose(self.cfg.url, self.cfg.open_timeout_s)
        text = d.text if d.reason != "open_failed" else f"camera unreachable ({outcome}: {d.text})"
        with self._cond:
            self._stats.problem = text
        self._event("down", reason=d.reason, problem=text)
        return text

    def _watch(self, s: _Session) -> str:
        """Wait for the session to end or stall. Returns its outcome."""
        cfg = self.cfg
        open_limit = cfg.open_timeout_s + 2.0  # FFmpeg's own timeout should fire first
        while not self._stop.is_set():
            if s.done.wait(_POLL_S):
                return s.result or "read_failed"
            now = time.monotonic()
            if s.phase == "opening" and now - s.started > open_limit:
                self._abandon(s)
                return "open_timeout"
            if s.phase == "reading":
                age = now - (s.last_frame or s.opened)
                if age > cfg.stall_timeout_s:
                    self._abandon(s)
                    return "stalled"
        self._abandon(s)
        return "stopped"

    def _abandon(self, s: _Session) -> None:
        with self._cond:
            s.abandoned = True
        if not s.done.is_set():
            self._abandoned.append(s)

    def _reap(self) -> None:
        self._abandoned = [s for s in self._abandoned if not s.done.is_set()]


def open_source(cfg: SourceConfig, *, on_event: EventCallback | None = None) -> Source:
    """Build the source for ``cfg.url`` (not started). Raises ValueError for an empty URL and
    FileNotFoundError for a local path that does not exist (a config error, not a camera fault)."""
    url = cfg.url.strip()
    if not url:
        raise ValueError("source.url is empty")
    if is_live_url(url):
        return LiveSource(cfg, on_event)
    path = _local_path(url)
    if os.path.isdir(path) or "%" in Path(path).name or "*" in path:
        if not list_images(path):
            raise FileNotFoundError(f"no images in {redact(path)}")
        return FileSource(cfg, on_event, _FolderReader(path, cfg.fps))
    if not os.path.exists(path):
        raise FileNotFoundError(f"no such video file: {redact(path)}")
    return FileSource(cfg, on_event, _VideoReader(path, cfg.fps))
