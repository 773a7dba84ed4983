import sys
from pathlib import Path

# test helpers (boxes.py, rtsp_fixture.py) import as plain modules
sys.path.insert(0, str(Path(__file__).parent))
