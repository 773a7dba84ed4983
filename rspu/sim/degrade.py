"""What a real camera and its encoder do to a clean rendered frame: exposure, blur, noise and
H.264 compression, drawn per site and applied per frame or per short sequence.

A :class:`Degradation` is a plain record of the levels; :func:`draw` is the distribution the
random sites use (``rspu.sim.presets.random_preset`` stores one in ``Preset.extra``), so
training data and validation sites degrade alike. :class:`Degrader` applies one, deterministic
from its seed:

- ``frame(img)``: exposure (a slow auto-exposure wander plus per-frame jitter), gamma, optics
  blur and sensor noise; no compression.
- ``sequence(frames)``: the same per frame, then a real libx264 encode and decode of the whole
  sequence through ffmpeg (P-frames, the rate control's blocking and smearing), at the
  drawn bit rate. Without ffmpeg on PATH it raises; :func:`jpeg_approx` is the cheap
  stand-in per frame (intra-only) when a caller prefers speed.
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import asdict, dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Degradation:
    gain: float = 1.0  # exposure gain of the whole clip
    gain_jitter: float = 0.0  # per-frame exposure change (std of log gain)
    gain_wander: float = 0.0  # slow auto-exposure drift (amplitude of log gain over ~10 s)
    gamma: float = 1.0  # tone curve exponent (> 1 darker mid-tones)
    blur_sigma: float = 0.0  # optics / focus blur, Gaussian sigma in pixels
    noise_sigma: float = 0.0  # extra sensor noise, grey levels
    h264_kbps: float = 0.0  # libx264 bit rate for a 960x960 stream at 10 fps (0: none)

    @property
    def active(self) -> bool:
        return self != Degradation()

    def to_dict(self) -> dict:
        return asdict(self)


def draw(rng: np.random.Generator) -> Degradation:
    """The random sites' camera: exposure 0.7-1.3 with jitter and drift, some blur, noise, and
    H.264 from a starved 250 kbit/s to a generous 4 Mbit/s (log-uniform; real roadside
    cameras stream 0.5-4 Mbit/s, and the bit rate often is what a cellular link allows)."""
    return Degradation(
        gain=float(np.exp(rng.uniform(np.log(0.7), np.log(1.3)))),
        gain_jitter=float(rng.uniform(0.0, 0.04)),
        gain_wander=float(rng.uniform(0.0, 0.12)),
        gamma=float(rng.uniform(0.85, 1.2)),
        blur_sigma=float(rng.choice([0.0, rng.uniform(0.3, 1.4)], p=[0.35, 0.65])),
        noise_sigma=float(rng.uniform(0.0, 3.0)),
        h264_kbps=float(np.exp(rng.uniform(np.log(250.0), np.log(4000.0)))),
    )


def from_extra(extra: dict) -> Degradation:
    """The degradation a preset carries in ``extra["degrade"]`` (none if it has none)."""
    d = extra.get("degrade") if extra else None
    return Degradation(**d) if d else Degradation()


class Degrader:
    """Applies a :class:`Degradation`; the same seed gives the same frames."""

    def __init__(self, d: Degradation, seed: int, fps: float = 10.0) -> None:
        self.d, self.fps = d, float(fps)
        self.rng = np.random.default_rng([int(seed), 0xDE6])
        self.n = 0
        self._phase = float(self.rng.uniform(0, 2 * np.pi))
        self._lut_gamma: np.ndarray | None = None

    def _gain(self) -> float:
        d = self.d
        t = self.n / self.fps
        lg = d.gain_wander * np.sin(2 * np.pi * t / 11.0 + self._phase)
        lg += d.gain_jitter * float(self.rng.normal())
        return float(d.gain * np.exp(lg))

    def frame(self, img: np.ndarray) -> np.ndarray:
        """Exposure, gamma, blur and noise of the next frame (uint8 BGR in and out)."""
        d = self.d
        g = self._gain()
        self.n += 1
        x = np.arange(256, dtype=np.float64)
        lut = np.clip(255.0 * (np.clip(x * g, 0, 255) / 255.0) ** d.gamma, 0, 255)
        out = cv2.LUT(img, lut.astype(np.uint8))
        if d.blur_sigma > 0.05:
            out = cv2.GaussianBlur(out, (0, 0), d.blur_sigma)
        if d.noise_sigma > 0:
            nz = self.rng.normal(0.0, d.noise_sigma, out.shape).astype(np.float32)
            out = cv2.add(out, nz, dtype=cv2.CV_8U)
        return out

    def sequence(self, frames: list[np.ndarray]) -> list[np.ndarray]:
        """``frame`` on each, then one libx264 encode and decode of the sequence."""
        out = [self.frame(f) for f in frames]
        if self.d.h264_kbps > 0 and out:
            out = h264_roundtrip(out, self.d.h264_kbps, self.fps)
        return out


def h264_roundtrip(frames: list[np.ndarray], kbps: float, fps: float = 10.0) -> list[np.ndarray]:
    """Encode ``frames`` with libx264 (veryfast, no B-frames, a key frame every 2 s, rate
    control at ``kbps``, one thread so the result is deterministic) and decode them again."""
    if not shutil.which("ffmpeg"):
        raise RuntimeError("H.264 degradation needs ffmpeg on PATH (Debian: apt-get install "
                           "ffmpeg); jpeg_approx is the stand-in without it")
    h, w = frames[0].shape[:2]
    k = int(round(kbps))
    enc = subprocess.run(
        ["ffmpeg", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "bgr24", "-s", f"{w}x{h}",
         "-r", f"{fps:g}", "-i", "-", "-c:v", "libx264", "-preset", "veryfast", "-threads", "1",
         "-bf", "0", "-g", str(int(2 * fps)), "-b:v", f"{k}k", "-maxrate", f"{int(k * 1.5)}k",
         "-bufsize", f"{k}k", "-pix_fmt", "yuv420p", "-f", "h264", "-"],
        input=b"".join(np.ascontiguousarray(f).tobytes() for f in frames), capture_output=True,
        check=True)
    dec = subprocess.run(
        ["ffmpeg", "-loglevel", "error", "-threads", "1", "-f", "h264", "-i", "-", "-f",
         "rawvideo", "-pix_fmt", "bgr24", "-"],
        input=enc.stdout, capture_output=True, check=True)
    raw = np.frombuffer(dec.stdout, np.uint8)
    n = raw.size // (h * w * 3)
    if n != len(frames):
        raise RuntimeError(f"H.264 round trip returned {n} of {len(frames)} frames")
    return list(raw.reshape(n, h, w, 3).copy())


def jpeg_approx(img: np.ndarray, kbps: float) -> np.ndarray:
    """Intra-only stand-in for H.264 at ``kbps``: JPEG at a quality that loses about as much
    (``JPEG_Q`` maps bit rate to quality, measured by PSNR on rendered frames, see
    ``tools/degrade_calibrate.py``), after a 4:2:0 chroma round trip."""
    q = int(np.clip(np.interp(np.log(max(kbps, 1.0)), np.log(JPEG_Q[:, 0]), JPEG_Q[:, 1]), 5, 95))
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q,
                                         cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                                         cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


# bit rate (kbit/s at 960x960, 10 fps) -> JPEG quality of equal PSNR (tools/degrade_calibrate.py)
# (measured on dense seed 0: 33.2, 35.3, 36.5, 37.0, 37.4 dB)
JPEG_Q = np.array([[250.0, 20.0], [500.0, 45.0], [1000.0, 65.0], [2000.0, 75.0],
                   [4000.0, 80.0]])
