"""``calibrate auto``: the estimate as a site config (text with the uncertainties as comments)
and as summary lines. The run itself (source -> disc -> vehicles -> estimate) is
rspu.offline.selfcal.run."""

from __future__ import annotations

import math
import re
import sys
from datetime import datetime, timezone

import numpy as np

from .disc import CalibError
from .selfcal import Estimate

DEFAULT_FOV_DEG = 186.0
DEFAULT_MAX_FRAMES = 1200  # frames the contour path reads (a longer clip: runs of 300 spread over it)


def site_id_from(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_-]+", "-", name).strip("-_")[:48]
    return s or "site"


def summary_lines(est: Estimate) -> list[str]:
    """The estimate and its 1-sigma uncertainties, one fact a line (printed and in the config)."""
    s, st = est.sigma, est.stats
    out = [
        f"height {est.height_m:.2f} m +- {s.get('height_m', float('nan')):.2f} "
        f"(cars: {_f(st.get('height_from_cars_m'))} m, lanes: {_f(st.get('height_from_lanes_m'))} m)",
        f"tilt {est.tilt_deg:.2f} deg +- {s.get('tilt_deg', float('nan')):.2f}",
        f"f {est.f_px:.1f} px +- {s.get('f_px', float('nan')):.1f} (field of view {est.fov_deg:g} deg "
        f"at the disc edge), k1 {est.D[0]:+.4f} +- {s.get('k1', float('nan')):.4f}",
        f"principal point ({est.K[0, 2]:.1f}, {est.K[1, 2]:.1f}) px +- {s.get('cx_px', 0):.1f} "
        f"(disc centre; radius {est.disc.radius:.1f} px)",
        "position (1 sigma, from the above): " + ", ".join(
            f"{r:.0f} m: {v:.2f} m" for r, v in sorted(est.position_sigma.items())),
        f"evidence: {st.get('tracks', 0)} vehicle tracks, {st.get('straight_tracks', 0)} straight "
        f"({st.get('straight_rms_px', float('nan')):.1f} px off their lines), "
        f"{st.get('car_sightings', 0)} car footprints (median {st.get('car_length_median_m', float('nan')):.2f}"
        f" x {st.get('car_width_median_m', float('nan')):.2f} m), "
        f"lane width {st.get('lane_width_m', float('nan')):.2f} m from {st.get('lane_tracks', 0)} straight tracks",
    ]
    return out


def _f(x) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.2f}"


def site_toml(est: Estimate, source: str, site_id: str, fps: float, pole: tuple[float, float] | None,
              bearing_deg: float | None, altitude_m: float = 0.0, max_range_m: float = 60.0,
              extra_comments: list[str] | None = None, north_from: str = "given with --bearing"
              ) -> str:
    """A complete site config (validated by the caller through config.load)."""
    from .. import config
    from ..config.write import dumps_toml

    cam = est.camera(bearing_deg or 0.0)
    rvec = [float(x) for x in cam.rvec]
    tvec = [float(x) for x in cam.t]
    lat, lon = pole if pole else (0.0, 0.0)
    raw = {
        "site": {"id": site_id, "latitude": float(lat), "longitude": float(lon),
                 "altitude_m": float(altitude_m)},
        "camera": {"model": "fisheye", "width": est.width, "height": est.height,
                   "K": [[float(v) for v in r] for r in est.K], "D": [float(v) for v in est.D],
                   "rvec": rvec, "tvec": tvec},
        "roi": {"max_range_m": float(max_range_m)},
        "source": {"url": source, "fps": float(round(fps, 4))},
    }
    config.from_dict(raw)  # refuse to write what rspu would not read
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    head = [f"written by rspu calibrate auto from {source} ({now})",
            "self-calibration from the traffic (no GCPs, no checkerboard); 1 sigma:"]
    head += ["  " + x for x in summary_lines(est)]
    if pole:
        head.append(f"geo anchor: pole foot {lat:.7f}, {lon:.7f} "
                    f"({'given with --pole' if north_from.endswith('--bearing') else north_from})")
    else:
        head.append("geo anchor: NONE - a local frame at 0, 0: latitude/longitude are relative "
                    "(give --pole LAT,LON)")
    if bearing_deg is not None:
        head.append(f"north: the image's up direction faces {bearing_deg:g} deg ({north_from})")
    else:
        head.append("north: NONE - the image's up direction is taken as north (give --bearing DEG)")
    head += list(extra_comments or [])
    head += list(f"warning: {w}" for w in est.warnings)
    return "".join(f"# {x}\n" for x in head) + "\n" + dumps_toml(raw)


def print_err(msg: str) -> None:
    print(msg, file=sys.stderr)


__all__ = ["site_toml", "summary_lines", "CalibError", "math"]
