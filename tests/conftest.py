import sys
from pathlib import Path

# test helpers (boxes.py, rtsp_fixture.py) import as plain modules
sys.path.insert(0, str(Path(__file__).parent))

import os  # noqa: E402

import pytest  # noqa: E402


def pytest_collection_modifyitems(config, items):
    """`slow` tests (the soak) are skipped in the default run; `-m slow` or RSPU_RUN_SLOW=1 runs
    them."""
    if "slow" in (config.getoption("-m") or "") or os.environ.get("RSPU_RUN_SLOW"):
        return
    skip = pytest.mark.skip(reason="slow: run with -m slow (or RSPU_RUN_SLOW=1)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
