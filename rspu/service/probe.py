"""Why a camera could not be opened: the question FFmpeg's "cannot open" does not answer.

OpenCV's capture only says that opening failed. An operator needs to know which of a handful of
things it was, because each has a different fix: a name that does not resolve (typo, DNS), a
port nobody listens on (wrong port, RTSP service off), a host that does not answer (down, a
firewall), a camera that refuses the credentials, or a stream path that does not exist.
``diagnose`` finds out with one connection of its own: resolve, connect, and for ``rtsp://`` an
RTSP ``DESCRIBE`` (with the URL's credentials, Basic or Digest as the camera asks). It never
raises, and nothing it returns contains the credentials.
"""

from __future__ import annotations

import hashlib
import os
import re
import socket
import ssl
import time
from dataclasses import dataclass
from urllib.parse import unquote, urlsplit, urlunsplit

DEFAULT_PORTS = {"rtsp": 554, "rtsps": 322, "http": 80, "https": 443, "rtmp": 1935}


@dataclass(frozen=True)
class Diagnosis:
    reason: str  # a short code for events and metrics: auth_failed, host_not_found, ...
    text: str  # what the log says, e.g. "camera refused the credentials (401 Unauthorized)"


def diagnose(url: str, timeout: float = 3.0) -> Diagnosis:
    """Why ``url`` cannot be opened (see the module docstring); ``open_failed`` when the camera
    answers normally (then the stream itself is the problem: codec, transport)."""
    try:
        return _diagnose(url, max(0.2, timeout))
    except Exception as e:  # noqa: BLE001 - a diagnosis must never be the failure
        return Diagnosis("open_failed", f"cannot open the stream ({type(e).__name__})")


def _diagnose(url: str, timeout: float) -> Diagnosis:
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    host = parts.hostname or ""
    try:
        port = parts.port or DEFAULT_PORTS.get(scheme, 554)
    except ValueError:
        return Diagnosis("bad_url", "the URL's port is not a number in 1-65535")
    if not host:
        return Diagnosis("bad_url", "the URL names no host")
    try:
        addrs = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        return Diagnosis("host_not_found", f"host {host} not found ({e.strerror}): check the "
                         "name in source.url, or DNS")
    deadline = time.monotonic() + timeout
    sock = None
    err: OSError | None = None
    for fam, typ, proto, _, addr in addrs:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        s = socket.socket(fam, typ, proto)
        s.settimeout(left)
        try:
            s.connect(addr)
            sock = s
            break
        except OSError as e:
            err = e
            s.close()
    if sock is None:
        if isinstance(err, ConnectionRefusedError):
            return Diagnosis("connection_refused", f"{host}:{port} refused the connection "
                             "(nothing listens there: wrong port, or the camera's RTSP service "
                             "is off)")
        if err is None or isinstance(err, (socket.timeout, TimeoutError)):
            return Diagnosis("timeout", f"no answer from {host}:{port} within {timeout:g} s "
                             "(host down, or a firewall drops the packets)")
        return Diagnosis("unreachable", f"{host}:{port} unreachable ({err.strerror or err})")
    with sock:
        if scheme not in ("rtsp", "rtsps"):
            return Diagnosis("open_failed", f"{host}:{port} accepts connections but the stream "
                             "could not be opened")
        if scheme == "rtsps":
            ctx = ssl.create_default_context()
            ctx.check_hostname = False  # cameras use self-signed certificates; this only asks
            ctx.verify_mode = ssl.CERT_NONE
            try:
                sock = ctx.wrap_socket(sock, server_hostname=host)
            except (OSError, ssl.SSLError) as e:
                return Diagnosis("tls_failed", f"TLS handshake with {host}:{port} failed "
                                 f"({type(e).__name__})")
        return _describe(sock, parts, host, port, deadline, timeout)


def _describe(sock: socket.socket, parts, host: str, port: int, deadline: float,
              timeout: float) -> Diagnosis:
    user = unquote(parts.username) if parts.username else ""
    pw = unquote(parts.password) if parts.password else ""
    netloc = host if ":" not in host else f"[{host}]"
    if parts.port:
        netloc += f":{parts.port}"
    uri = urlunsplit((parts.scheme, netloc, parts.path or "/", parts.query, ""))
    auth = ""
    if user:
        import base64

        auth = "Basic " + base64.b64encode(f"{user}:{pw}".encode()).decode()
    for cseq in (1, 2):
        head = (f"DESCRIBE {uri} RTSP/1.0\r\nCSeq: {cseq}\r\nAccept: application/sdp\r\n"
                f"User-Agent: rspu-probe\r\n" + (f"Authorization: {auth}\r\n" if auth else "")
                + "\r\n")
        try:
            sock.settimeout(max(0.05, deadline - time.monotonic()))
            sock.sendall(head.encode())
            status, headers = _read_response(sock, deadline)
        except (socket.timeout, TimeoutError):
            return Diagnosis("timeout", f"{host}:{port} accepted the connection but sent no RTSP "
                             f"answer within {timeout:g} s (camera hung or overloaded)")
        except OSError as e:
            return Diagnosis("open_failed", f"{host}:{port} closed the connection "
                             f"({e.strerror or type(e).__name__})")
        if status is None:
            return Diagnosis("not_rtsp", f"{host}:{port} does not speak RTSP")
        if status == 401:
            challenge = headers.get("www-authenticate", "")
            if user and cseq == 1 and challenge.lower().startswith("digest"):
                auth = _digest(challenge, user, pw, uri)
                continue  # a camera that wants Digest: answer its challenge once
            if user:
                return Diagnosis("auth_failed", "camera refused the credentials (401 "
                                 "Unauthorized): check the user and password in source.url")
            return Diagnosis("auth_required", "camera requires credentials (401 Unauthorized) "
                             "and source.url has none (rtsp://USER:PASSWORD@host/...)")
        if status == 403:
            return Diagnosis("forbidden", "camera refused access (403 Forbidden): this user may "
                             "not open the stream")
        if status == 404:
            return Diagnosis("no_such_stream", f"camera has no stream at {parts.path or '/'} "
                             "(404 Not Found): check the path in source.url")
        if 200 <= status < 300:
            return Diagnosis("open_failed", "camera answers (RTSP 200) but the stream could not "
                             "be opened (codec, or try source.transport = \"udp\"/\"tcp\")")
        return Diagnosis(f"rtsp_{status}", f"camera answered RTSP {status}")
    return Diagnosis("auth_failed", "camera refused the credentials (401 Unauthorized)")


def _read_response(sock: socket.socket, deadline: float) -> tuple[int | None, dict[str, str]]:
    buf = b""
    while b"\r\n\r\n" not in buf and len(buf) < 65536:
        sock.settimeout(max(0.05, deadline - time.monotonic()))
        chunk = sock.recv(4096)
        if not chunk:
            break
        buf += chunk
    lines = buf.split(b"\r\n\r\n", 1)[0].decode("latin-1").split("\r\n")
    m = re.match(r"RTSP/\d\.\d (\d{3})", lines[0] if lines else "")
    if not m:
        if not buf:
            raise ConnectionResetError("no answer")
        return None, {}
    headers: dict[str, str] = {}
    for ln in lines[1:]:
        k, _, v = ln.partition(":")
        headers.setdefault(k.strip().lower(), v.strip())
    return int(m.group(1)), headers


def _digest(challenge: str, user: str, pw: str, uri: str) -> str:
    """RFC 2617 Digest (MD5) answer to a camera's challenge."""
    f = dict(re.findall(r'(\w+)="?([^",]*)"?', challenge[len("digest"):]))
    realm, nonce = f.get("realm", ""), f.get("nonce", "")

    def md5(s: str) -> str:
        return hashlib.md5(s.encode()).hexdigest()  # noqa: S324 - the protocol's hash

    ha1, ha2 = md5(f"{user}:{realm}:{pw}"), md5(f"DESCRIBE:{uri}")
    out = f'Digest username="{user}", realm="{realm}", nonce="{nonce}", uri="{uri}"'
    if "auth" in f.get("qop", "").split(","):
        cnonce, nc = os.urandom(8).hex(), "00000001"
        resp = md5(f"{ha1}:{nonce}:{nc}:{cnonce}:auth:{ha2}")
        out += f', qop=auth, nc={nc}, cnonce="{cnonce}"'
    else:
        resp = md5(f"{ha1}:{nonce}:{ha2}")
    if "opaque" in f:
        out += f', opaque="{f["opaque"]}"'
    return out + f', response="{resp}"'
