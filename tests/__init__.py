"""The test suite: ``python -m pytest -q`` runs every test; the markers (pyproject.toml) say what
each needs (``-m unit``: no daemon, no network namespace, no RTSP server, not slow)."""
