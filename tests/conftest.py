"""Every test says what it needs with a marker (declared in pyproject.toml): ``unit`` (nothing but
this process, quick: ``pytest -m unit`` runs in under a minute), ``service`` (starts rspu or another
program as a process), ``netns``, ``rtsp``, ``slow`` (long, e.g. a rendered scene; runs in the
default run). A test without one, or ``unit`` together with another, fails collection."""

import pytest

KINDS = ("unit", "service", "netns", "rtsp", "slow")


def pytest_collection_modifyitems(config, items):
    bad = []
    for it in items:
        kinds = [k for k in KINDS if it.get_closest_marker(k)]
        if not kinds or ("unit" in kinds and len(kinds) > 1):
            bad.append(f"{it.nodeid} ({', '.join(kinds) or 'no marker'})")
    if bad:
        raise pytest.UsageError("each test needs a marker saying what it needs (one of "
                                f"{', '.join(KINDS)}; unit alone): " + "; ".join(bad[:20]))


@pytest.fixture(params=["contour", "learned"])
def detector(request) -> str:
    """Each footprint detector in turn (``[detection] method``; rspu.pipeline.registry.DETECTORS
    lists them: a test of the worker, the view, ``--state`` or the latency runs with both)."""
    from rspu.pipeline import DETECTORS

    assert set(DETECTORS) == {"contour", "learned"}  # a new detector joins the params here
    return request.param
