"""``[source]``: frame ingest (part of the operator's contract)."""

from __future__ import annotations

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
    fps: Annotated[float, Meta(gt=0.0, le=240.0),
                   doc("camera frame rate: the tracker's clock (t = seq / fps); paces image "
                       "folders and files that state none")] = 10.0

    def __post_init__(self) -> None:
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s: must be >= reconnect_min_s")
