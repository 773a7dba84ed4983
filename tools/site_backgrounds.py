"""Write each camera's empty-road background (temporal median of 60 frames spread over its clip)
for site adaptation: ``python tools/site_backgrounds.py SRC_DIR OUT_DIR [CAMERA...]``.

SRC_DIR holds one frame folder (or video) per camera, e.g. ../shared/data/msight-state-ellsworth
(nw/, se/, sw/); OUT_DIR gets CAMERA.png. Never write the result into the repository: it is made
of the site's frames (the msight frames may not be copied into the project).
Library call: ``rspu.offline.site_background.site_background(source, n=60)``."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2

from rspu.offline.site_background import site_background


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    src, out = Path(argv[0]), Path(argv[1])
    if out.resolve() == src.resolve() or src.resolve() in out.resolve().parents:
        print("the output must not be inside the input folder", file=sys.stderr)
        return 2
    cams = argv[2:] or sorted(p.name for p in src.iterdir() if p.is_dir())
    out.mkdir(parents=True, exist_ok=True)
    for cam in cams:
        bg = site_background(src / cam)
        cv2.imwrite(str(out / f"{cam}.png"), bg)
        print(f"{cam}: {bg.shape[1]}x{bg.shape[0]} -> {out / (cam + '.png')}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
