"""``[view]``: the installer's live view page (rspu.service.view), served by the daemon."""

from __future__ import annotations

import re
from typing import Annotated, Literal

from msgspec import Meta, field

from .base import Section, doc

VIEW_LAYERS = ("tracks", "mask", "roi", "lanes", "grid")


def is_loopback_listen(listen: str) -> bool:
    """HOST:PORT names a loopback address (127.0.0.0/8, ::1, localhost); any other host name is
    treated as reachable from outside (it is not resolved here)."""
    host = listen.rpartition(":")[0].strip("[]")
    return host in ("localhost", "::1") or bool(re.fullmatch(r"127(\.\d{1,3}){3}", host))


class ViewConfig(Section):
    """The installer's live view (rspu.service.view): a read-only web page served by the
    daemon with the annotated video, the tracks on a map and the health."""

    enabled: Annotated[bool, doc("serve the page while `rspu run` / `rspu demo` runs")] = True
    listen: Annotated[str, doc("HOST:PORT of the page; anything but loopback needs token or the "
                               "tls_* client-certificate keys")] = "127.0.0.1:8088"
    fps: Annotated[float, Meta(gt=0.0, le=30.0),
                   doc("highest rate the annotated video is encoded at (only while someone "
                       "watches)")] = 5.0
    jpeg_quality: Annotated[int, Meta(ge=10, le=100), doc("MJPEG quality")] = 80
    layers: Annotated[list[Literal["tracks", "mask", "roi", "lanes", "grid"]],
                      doc("overlays drawn when the page does not choose (tracks, mask, roi, "
                          "lanes, grid)")] = field(default_factory=lambda: ["tracks", "roi",
                                                                            "lanes"])
    token: Annotated[str, Meta(max_length=256),
                     doc("shared secret (>= 16 characters): open http://HOST:PORT/?token=... once "
                         "(a cookie keeps it) or send Authorization: Bearer; \"\" = none",
                         secret=True)] = ""
    tls_certificate: Annotated[str, doc("PEM certificate of the page (HTTPS); with "
                                        "tls_private_key and tls_client_ca")] = ""
    tls_private_key: Annotated[str, doc("PEM private key of tls_certificate")] = ""
    tls_client_ca: Annotated[str, doc("CA whose client certificates may open the page "
                                      "(deploy/zenoh/make-certs.sh's ca.pem)")] = ""
    tls_client_names: Annotated[list[str], doc("client certificate common names allowed (empty = "
                                               "any the CA signed)")] = field(
        default_factory=lambda: ["rspu-viewer"])
    trail_s: Annotated[Annotated[float, Meta(ge=0.0, le=600.0)],
                       doc("recent path drawn behind each track on the map (s)")] = 20.0

    def __post_init__(self) -> None:
        if not re.fullmatch(r"\[?[0-9A-Za-z.:\-]*\]?:\d{1,5}", self.listen):
            raise ValueError("listen: expected HOST:PORT")
        if not 1 <= int(self.listen.rpartition(":")[2]) <= 65535:
            raise ValueError(f"listen: port {self.listen.rpartition(':')[2]} is not in 1-65535")
        if self.token and len(self.token) < 16:
            raise ValueError("token: too short to be a secret (>= 16 characters; `openssl rand "
                             "-hex 16` makes one)")
        tls = (self.tls_certificate, self.tls_private_key, self.tls_client_ca)
        if any(tls) and not all(tls):
            raise ValueError("tls_client_ca: client certificates need tls_certificate, "
                             "tls_private_key and tls_client_ca together")
        if self.enabled and not is_loopback_listen(self.listen) and not self.token \
                and not all(tls):
            raise ValueError(f"listen: {self.listen} is reachable from other hosts and the page "
                             "shows the camera's video: set [view] token, or tls_certificate, "
                             "tls_private_key and tls_client_ca (client certificates), or listen "
                             "on 127.0.0.1 and use an SSH tunnel")
