"""Ground control points: CSV ``u,v,lat,lon[,alt_m][,name]`` -> pixels + local ENU metres."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry.geo import LocalFrame


class GcpError(ValueError):
    """A problem with the GCP file or layout (the CLI turns it into exit code 2)."""


@dataclass
class Gcps:
    names: list[str]
    uv: np.ndarray  # (N,2) measured pixels
    lat: np.ndarray
    lon: np.ndarray
    alt: np.ndarray  # ellipsoidal height used (site altitude when the column is missing/empty)
    enu: np.ndarray  # (N,3) local ENU metres

    def __len__(self) -> int:
        return len(self.names)


def read_gcps(path: str | Path, site) -> Gcps:
    """Parse the CSV (header row required) and convert to the site's ENU frame.

    A missing or empty ``alt_m`` means the point is on the road at the origin's altitude
    (``[site] altitude_m``); rows without a ``name`` are named ``#<row>`` (1 = first data row).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")  # a spreadsheet's byte-order mark is no column
    except FileNotFoundError:
        raise GcpError(f"{p}: file not found") from None
    except IsADirectoryError:
        raise GcpError(f"{p}: is a directory, not a CSV file") from None
    except UnicodeDecodeError as e:
        raise GcpError(f"{p}: not UTF-8 text (byte {e.start}): save the CSV as UTF-8") from None
    rows = list(csv.reader([ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]))
    if not rows:
        raise GcpError(f"{p}: empty file")
    header = [h.strip().lower() for h in rows[0]]
    for col in ("u", "v", "lat", "lon"):
        if col not in header:
            raise GcpError(f"{p}: header row must name columns u,v,lat,lon[,alt_m][,name]; "
                           f"missing {col!r} (got {rows[0]})")
    ix = {h: i for i, h in enumerate(header)}
    names, uv, lat, lon, alt = [], [], [], [], []
    for r, row in enumerate(rows[1:], start=1):
        def cell(c: str) -> str:
            i = ix.get(c)
            return row[i].strip() if i is not None and i < len(row) else ""
        try:
            uv.append((float(cell("u")), float(cell("v"))))
            lat.append(float(cell("lat")))
            lon.append(float(cell("lon")))
            a = cell("alt_m")
            alt.append(float(a) if a else float(site.altitude_m))
        except ValueError:
            raise GcpError(f"{p}: data row {r}: cannot parse numbers in {row}") from None
        vals = {"u": uv[-1][0], "v": uv[-1][1], "lat": lat[-1], "lon": lon[-1], "alt_m": alt[-1]}
        bad = [k for k, x in vals.items() if not math.isfinite(x)]
        if bad:  # float() takes "nan" and "inf"; a pose fitted through them is garbage
            raise GcpError(f"{p}: data row {r}: {', '.join(bad)} not a finite number ({row})")
        if not (-90 <= lat[-1] <= 90 and -180 <= lon[-1] <= 180):
            raise GcpError(f"{p}: data row {r}: lat/lon out of range")
        names.append(cell("name") or f"#{r}")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise GcpError(f"{p}: duplicate GCP names {dup}")
    _no_duplicate_points(p, uv, lat, lon, alt)
    lat_a, lon_a, alt_a = np.array(lat, float), np.array(lon, float), np.array(alt, float)
    if len(names):
        e, n, u = LocalFrame.from_site(site).to_enu(lat_a, lon_a, alt_a)
        enu = np.stack([np.asarray(e), np.asarray(n), np.asarray(u)], axis=1).astype(float)
    else:
        enu = np.zeros((0, 3))
    return Gcps(names, np.array(uv, float).reshape(-1, 2), lat_a, lon_a, alt_a, enu)


def _no_duplicate_points(p: Path, uv: list, lat: list, lon: list, alt: list) -> None:
    """The same pixel, or the same surveyed point, twice: a copy-paste slip that would count one
    point twice (and hide it from the outlier test, which leaves one point out at a time)."""
    seen_px: dict[tuple[float, float], int] = {}
    seen_geo: dict[tuple[float, float, float], int] = {}
    for r, (px, la, lo, al) in enumerate(zip(uv, lat, lon, alt), start=1):
        kp = (round(px[0], 2), round(px[1], 2))
        kg = (round(la, 9), round(lo, 9), round(al, 3))  # 1e-9 deg ~ 0.1 mm
        for key, seen, what in ((kp, seen_px, "pixel"), (kg, seen_geo, "lat/lon/alt")):
            if key in seen:
                raise GcpError(f"{p}: data rows {seen[key]} and {r} have the same {what} "
                               f"{key}: a duplicated row? (each GCP once)")
            seen[key] = r


def write_gcps(path: str | Path, names, uv, lat, lon, alt=None) -> None:
    """Write a GCP CSV (used by tests and `simulate`-style tools)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["u", "v", "lat", "lon"] + (["alt_m"] if alt is not None else []) + ["name"])
        for i, nm in enumerate(names):
            row = [repr(float(uv[i][0])), repr(float(uv[i][1])), repr(float(lat[i])), repr(float(lon[i]))]
            if alt is not None:
                row.append(repr(float(alt[i])))
            w.writerow(row + [nm])
