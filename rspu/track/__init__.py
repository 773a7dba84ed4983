"""Ground-plane multi-vehicle tracking (IMM Kalman + cascaded Hungarian)."""

from rspu.track.tracker import Tracker

__all__ = ["Tracker"]
