"""Credential scrubbing for camera URLs.

Why: camera URLs carry ``user:password@`` or ``?token=`` and end up in logs, metrics labels and
events. Everything rspu prints about a source goes through ``redact`` first.
"""

from __future__ import annotations

import re
from urllib.parse import urlsplit, urlunsplit

__all__ = ["redact", "redact_text", "SECRET_KEYS"]

# Query parameters whose values are secrets (compared case-insensitively).
SECRET_KEYS = frozenset(
    {
        "password", "pass", "passwd", "pwd", "token", "access_token", "auth", "authorization",
        "key", "api_key", "apikey", "secret", "signature", "sig", "user", "username", "login",
    }
)
_MASK = "***"
_QUERY_RE = re.compile(r"(?P<k>[^&;=]+)=(?P<v>[^&;]*)")
_URL_RE = re.compile(r"\b[a-zA-Z][a-zA-Z0-9+.\-]*://[^\s'\"<>]+")


def _redact_query(q: str) -> str:
    def sub(m: re.Match[str]) -> str:
        k = m.group("k")
        return f"{k}={_MASK}" if k.strip().lower() in SECRET_KEYS else m.group(0)

    return _QUERY_RE.sub(sub, q)


def redact(url: str) -> str:
    """Return ``url`` without credentials: ``rtsp://u:p@host/x?token=t`` -> ``rtsp://***@host/x?token=***``.

    Never raises; a string that is not a URL is returned with any ``user:pass@`` masked anyway.
    """
    if not url:
        return url
    try:
        parts = urlsplit(url)
    except ValueError:
        return re.sub(r"//[^/@\s]*@", f"//{_MASK}@", url)
    netloc = parts.netloc
    if "@" in netloc:
        netloc = f"{_MASK}@" + netloc.rpartition("@")[2]
    query = _redact_query(parts.query) if parts.query else parts.query
    # ";key=value" path parameters (some cameras) and fragments get the same treatment.
    path = _redact_query(parts.path) if "=" in parts.path else parts.path
    frag = _redact_query(parts.fragment) if "=" in parts.fragment else parts.fragment
    out = urlunsplit((parts.scheme, netloc, path, query, frag))
    # Belt and braces: urlsplit keeps odd inputs (e.g. "@" in the path when the password has
    # an unescaped "/") in the path; mask anything that still looks like credentials.
    return re.sub(r"^([a-zA-Z][a-zA-Z0-9+.\-]*://)[^\s]*@", rf"\1{_MASK}@", out) if "@" in out else out


# ``scheme://user:pass@`` that the URL pass above might leave (a password with spaces or quotes)
_CRED_RE = re.compile(r"(?P<scheme>[A-Za-z][A-Za-z0-9+.\-]*://)(?P<cred>[^/@\s:]+(?::[^/@\s]*)?)@")


def redact_text(text: str) -> str:
    """Redact every URL found inside free text (a log line, an error message, a config dump).

    The one function everything rspu prints about a URL goes through: logs (the filter in
    rspu.service.logs), the status JSON, command errors (rspu.cli) and ``check-config
    --explain``."""
    if not text or "://" not in text:
        return text
    text = _URL_RE.sub(lambda m: redact(m.group(0)), text)
    return _CRED_RE.sub(lambda m: f"{m.group('scheme')}{_MASK}@", text)
