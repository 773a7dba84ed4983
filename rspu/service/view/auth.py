"""Who may see the live view: loopback by default; elsewhere a token or a client certificate.

A token is given once as ``/?token=...`` (the reply sets an HttpOnly cookie derived from it and
redirects to ``/`` so the token leaves the address bar) or on every request as
``Authorization: Bearer ...``. Client certificates: the TLS handshake already refuses a client
without one signed by ``tls_client_ca``; the common name must be one of ``tls_client_names``.
When both are configured both are required. The Host header must name a loopback host while the
page listens on loopback (a web page elsewhere cannot reach it by DNS rebinding), and a
WebSocket's Origin must be the page itself. The page's one action, a zone's test call (``POST
/zones/<zone>/test``), passes the same checks and must carry ``X-Rspu-Action: test-call`` (which
a cross-site form cannot send) and, if it has one, the page's own Origin.
"""

from __future__ import annotations

import hashlib
import hmac
import ssl
from urllib.parse import urlsplit

from aiohttp import web

from ...config import ViewConfig, is_loopback_listen

COOKIE = "rspu_view"
ACTION_HEADER = "X-Rspu-Action"


def is_action(path: str) -> bool:
    """The page's only action: ``POST /zones/<zone>/test`` (an operator's test call)."""
    parts = path.split("/")
    return len(parts) == 4 and parts[0] == "" and parts[1] == "zones" and parts[3] == "test" \
        and bool(parts[2])
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")


def tls_context(vc: ViewConfig) -> ssl.SSLContext | None:
    """HTTPS with required client certificates, or None (plain HTTP)."""
    if not vc.tls_certificate:
        return None
    ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH, cafile=vc.tls_client_ca)
    ctx.load_cert_chain(vc.tls_certificate, vc.tls_private_key)
    ctx.verify_mode = ssl.CERT_REQUIRED
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    return ctx


def _common_name(cert: dict | None) -> str:
    for rdn in (cert or {}).get("subject", ()):
        for k, v in rdn:
            if k == "commonName":
                return v
    return ""


class Gate:
    def __init__(self, vc: ViewConfig) -> None:
        self.token = vc.token.encode()
        self.cookie = hmac.new(self.token, b"rspu-view-cookie", hashlib.sha256).hexdigest() \
            if self.token else ""
        self.tls = bool(vc.tls_certificate)
        self.names = set(vc.tls_client_names)
        self.loopback = is_loopback_listen(vc.listen)

    def _token_ok(self, request: web.Request) -> bool:
        if not self.token:
            return True
        auth = request.headers.get("Authorization", "")
        if auth.startswith("Bearer ") and hmac.compare_digest(auth[7:].strip().encode(),
                                                              self.token):
            return True
        got = request.cookies.get(COOKIE, "")
        return bool(got) and hmac.compare_digest(got.encode(), self.cookie.encode())

    def _cert_ok(self, request: web.Request) -> bool:
        if not self.tls:
            return True
        peer = request.transport.get_extra_info("peercert") if request.transport else None
        if not peer:
            return False
        return not self.names or _common_name(peer) in self.names

    def _host_ok(self, request: web.Request) -> bool:
        if not self.loopback:
            return True
        host = urlsplit("//" + request.headers.get("Host", "")).hostname or ""
        return host in LOOPBACK_NAMES or host.startswith("127.")

    @web.middleware
    async def middleware(self, request: web.Request, handler):
        if not self._host_ok(request):
            return web.Response(status=403, text="Host header is not this unit's loopback "
                                                 "address\n")
        if not self._cert_ok(request):
            return web.Response(status=403, text="client certificate not allowed\n")
        action = request.method == "POST" and is_action(request.path)
        if request.method not in ("GET", "HEAD") and not action:
            return web.Response(status=405, text="the live view is read-only (its one action "
                                                 "is a zone's test call)\n",
                                headers={"Allow": "GET, HEAD"})
        if not self._token_ok(request):
            given = request.query.get("token", "")
            if request.path == "/" and given and hmac.compare_digest(given.encode(), self.token):
                resp = web.HTTPSeeOther("/")
                resp.set_cookie(COOKIE, self.cookie, httponly=True, samesite="Strict",
                                secure=self.tls, path="/")
                return resp
            return web.Response(status=401, text="token required: open /?token=... once, or "
                                                 "send Authorization: Bearer ...\n",
                                headers={"WWW-Authenticate": "Bearer"})
        if action:  # the page's own request: a custom header no cross-site form can send
            origin = request.headers.get("Origin")
            if request.headers.get(ACTION_HEADER, "") != "test-call" or (
                    origin and urlsplit(origin).netloc != request.headers.get("Host", "")):
                return web.Response(status=403, text=f"a test call needs the header "
                                                     f"{ACTION_HEADER}: test-call from the page "
                                                     "itself\n")
        origin = request.headers.get("Origin")
        if origin and request.headers.get("Upgrade", "").lower() == "websocket" \
                and urlsplit(origin).netloc != request.headers.get("Host", ""):
            return web.Response(status=403, text="cross-origin WebSocket refused\n")
        return await handler(request)
