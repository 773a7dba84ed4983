"""Number options with the bounds their meaning allows, checked by argparse (exit 2 naming the
option) before any work: ``--max-frames -1``, ``--seconds nan`` or ``--count -1`` would
otherwise run with a meaning nobody asked for (or never end)."""

from __future__ import annotations

import argparse
import math


def _number(kind: type, lo: float, strict: bool, hi: float | None = None):
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if kind is float and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if (v <= lo) if strict else (v < lo):
            op = ">" if strict else ">="
            raise argparse.ArgumentTypeError(f"must be {op} {lo:g}, got {text}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"must be <= {hi:g}, got {text}")
        return v

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


positive = _number(float, 0.0, True)  # seconds, metres, sigmas
non_negative = _number(float, 0.0, False)  # 0 = off
positive_int = _number(int, 0, True)  # counts that must be at least 1
non_negative_int = _number(int, 0, False)  # 0 = all / unlimited; seeds


def bounded(kind: type, lo: float, hi: float, strict: bool = False):
    """A number in [lo, hi] (``strict``: lo excluded)."""
    return _number(kind, lo, strict, hi)


clip_seconds = bounded(float, 0.0, 3600.0, strict=True)  # a clip: at most an hour (36,000
# frames at 10 FPS; --seconds 1e9 rendered for ever)


def site_id(text: str) -> str:
    """A ``[site] id`` (letters, digits, ``_``, ``-``), or ``*`` for every site: checked here,
    not by Zenoh's "Invalid Key Expr" deep in a session."""
    import re

    from ..config.site import SITE_ID_MAX, SITE_ID_PATTERN

    if text == "*" or (re.fullmatch(SITE_ID_PATTERN, text) and len(text) <= SITE_ID_MAX):
        return text
    raise argparse.ArgumentTypeError(
        f"{text!r} is not a site id: a site id is 1-{SITE_ID_MAX} letters, digits, '_' or '-' "
        "(the publisher's [site] id), or '*' for every site")
