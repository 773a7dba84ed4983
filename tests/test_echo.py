"""`rspu echo` as a newcomer meets it: it says what it waits for, and --timeout ends the wait."""

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.service

ROOT = Path(__file__).resolve().parent.parent


def test_echo_without_publisher_says_what_it_waits_for_and_times_out():
    r = subprocess.run([sys.executable, "-m", "rspu", "echo", "nobody", "-n", "1", "--timeout",
                        "6", "-e", "tcp/127.0.0.1:9"], capture_output=True, text=True, timeout=60,
                       cwd=ROOT)
    assert r.returncode == 3, r.stderr
    assert "waiting" in r.stderr and "rspu/nobody/alive" in r.stderr
    assert "timeout: 0 of 1 batch" in r.stderr and "Traceback" not in r.stderr
