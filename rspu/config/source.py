"""``[source]``: frame ingest (part of the operator's contract)."""

from __future__ import annotations

import difflib
import re
from typing import Annotated, Literal

from msgspec import Meta

from .base import Pos, Section, doc


class SourceConfig(Section):
    """Frame ingest (rspu.service.source): rtsp(s)/http camera URL, video file, or image folder."""

    url: Annotated[str, doc("rtsp://user:pass@host/path, a video file (or file://), or an image "
                            "folder")] = ""
    realtime: Annotated[bool, doc("files/folders: pace at their frame rate and keep only the "
                                  "newest frame")] = True
    loop: Annotated[bool, doc("files/folders: restart at the end (seq keeps increasing)")] = False
    # The backoff cap bounds how long after the camera comes back the first frame arrives
    # (<= cap + ~1 s to open and get a key frame).
    reconnect_min_s: Annotated[Pos, Meta(le=600.0),
                               doc("first reconnect delay (capped exponential backoff)")] = 0.5
    reconnect_max_s: Annotated[Pos, Meta(le=600.0), doc("largest reconnect delay")] = 1.0
    stall_timeout_s: Annotated[Pos, Meta(le=600.0),
                               doc("no frame for this long = camera stalled")] = 1.5
    open_timeout_s: Annotated[Pos, Meta(le=600.0),
                              doc("FFmpeg open timeout (CAP_PROP_OPEN_TIMEOUT_MSEC)")] = 3.0
    read_timeout_s: Annotated[Pos, Meta(le=600.0),
                              doc("FFmpeg read timeout (CAP_PROP_READ_TIMEOUT_MSEC)")] = 2.0
    transport: Annotated[Literal["tcp", "udp"], doc("RTSP transport")] = "tcp"
    probe_s: Annotated[float, Meta(ge=0.0, le=10.0),
                       doc("FFmpeg analyzeduration at open (s)")] = 0.5
    ffmpeg_options: Annotated[str, doc('extra "key;value|key;value" FFmpeg options for live '
                                       'sources')] = ""
    # 1-120: below 1 FPS a car at 50 km/h moves 14 m between frames (no track forms); no
    # roadside camera streams faster than 120
    fps: Annotated[float, Meta(ge=1.0, le=120.0),
                   doc("camera frame rate, 1-120: the tracker's clock (t = seq / fps); a file "
                       "or camera reporting another rate is a warning and a status problem; "
                       "paces image folders and files that state none")] = 10.0

    def __post_init__(self) -> None:
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s: must be >= reconnect_min_s")
        why = url_problem(self.url)
        if why:
            raise ValueError(f"url: {why}")


# what rspu reads: cameras through FFmpeg (rspu.service.source) and local files
LIVE_SCHEMES = ("rtsp", "rtsps", "rtmp", "http", "https", "udp", "tcp", "srt")
FILE_SCHEMES = ("file",)
_SCHEME_RE = re.compile(r"([A-Za-z][A-Za-z0-9+.-]+):(//)?")


def url_problem(url: str) -> str:
    """Why ``url`` names no source rspu can open ("" if it may): an unknown scheme
    (``rtps://``) was "no such video file", a scheme without ``//`` a missing file."""
    m = _SCHEME_RE.match(url.strip())
    if not m:
        return ""
    scheme = m.group(1).lower()
    known = LIVE_SCHEMES + FILE_SCHEMES
    if m.group(2) is None:
        if scheme in known:
            return f"lacks the '//' after '{scheme}:' (expected {scheme}://HOST/PATH)"
        return ""  # "name:with-colon.mp4" is a file name
    if scheme in known:
        return ""
    near = [k for k in known if sorted(k) == sorted(scheme)]  # rtps -> rtsp (swapped letters)
    near = near or difflib.get_close_matches(scheme, known, n=1, cutoff=0.5)
    hint = f" (did you mean {near[0]}://?)" if near else ""
    return (f"unknown scheme {scheme}://{hint}: rspu reads {', '.join(s + '://' for s in known)}"
            " or a local file/folder path")
