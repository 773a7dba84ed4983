"""The installer's live view: a read-only web page served by the daemon (``[view]``).

``server.py`` the aiohttp app (page, MJPEG stream, snapshot, WebSocket of batches, health) and
how frames reach it from the shared-memory ring; ``encoder.py`` the process that draws and
encodes; ``draw.py`` the overlays; ``auth.py`` who may see it; ``index.html`` the page (plain
JS, no build step). Nothing is imported here, so the encoder process does not load aiohttp.
"""
