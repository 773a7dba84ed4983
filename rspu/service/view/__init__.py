"""The installer's live view: a read-only web page served by the daemon (``[view]``).

``server.py`` the aiohttp app (page, MJPEG stream, snapshot, WebSocket of batches, health) and
how frames reach it from the shared-memory ring; ``draw.py`` the overlays; ``auth.py`` who may
see it; ``index.html`` the page (plain JS, no build step).
"""

from .server import View, ViewError

__all__ = ["View", "ViewError"]
