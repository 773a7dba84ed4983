"""A scored scene written by hand: ground truth, tracks and site.toml, and ``rspu eval`` on it."""

from __future__ import annotations

import json
from pathlib import Path

from rspu import cli, config, messages


def write_scene(d: Path, gt: list[list[dict]], tracks: list[list[tuple[int, float, float]]],
                cfg: config.Config | None = None) -> tuple[Path, Path]:
    """gt[k] = objects of frame k (dicts with id, x_m, y_m, optional extras); tracks[k] =
    (track_id, x, y[, heading_deg, speed_mps]) of frame k (heading and speed 0 if not given).
    Writes gt.jsonl, site.toml and tracks.jsonl."""
    d.mkdir(parents=True, exist_ok=True)
    (d / "site.toml").write_text(config.to_toml(cfg or config.Config()))
    with open(d / "gt.jsonl", "w") as f:
        for k, objs in enumerate(gt):
            full = [{"cls": "car", "lat": 0.0, "lon": 0.0, "heading_deg": 0.0, "speed_mps": 5.0,
                     "length_m": 4.5, "width_m": 1.8, "height_m": 1.5, "stopped_s": 0.0,
                     "visible_px": 500, **o} for o in objs]
            f.write(json.dumps({"seq": k, "t_s": k / 10, "objects": full}) + "\n")
    tp = d / "tracks.jsonl"
    with open(tp, "wb") as f:
        for k, objs in enumerate(tracks):
            b = messages.TrackBatch(site="demo", seq=k, capture_ns=k, publish_ns=k, objects=[
                messages.TrackObject(track_id=t, lat=0.0, lon=0.0, x_m=x, y_m=y,
                                     speed_mps=hs[1] if len(hs) > 1 else 0.0,
                                     heading_deg=hs[0] if hs else 0.0, length_m=4.5, width_m=1.8,
                                     stopped=False, age_s=0.0, pos_sigma_m=0.3,
                                     bbox_px=[0, 0, 1, 1])
                for t, x, y, *hs in objs])
            f.write(messages.to_json(b) + b"\n")
    return d, tp


def run_cli(tmp: Path, *extra: str) -> tuple[int, dict]:
    out = tmp / "out.json"
    rc = cli.run(["eval", *extra, "--json", str(out)])
    return rc, (json.loads(out.read_text()) if rc == 0 else {})
