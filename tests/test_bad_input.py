"""Bad input, one line per case: each case runs the real command (``python -m rspu ...`` in a
subprocess, on real files; a real RTSP server, a real daemon) and must answer as its line says.

A case is ``Case(rule, command, exit code, what stderr says, ...)``. The command is a template:

    {t}                    the case's own folder (a fresh copy of the workspace below)
    {v}                    a 160x160 H.264-free mp4v clip of a car crossing the disc (20 frames)
    {png}                  its first frame as PNG
    {site}                 a site config for the clip; {site:KEY=VALUE;KEY=VALUE} with overrides
                           (TOML values: strings quoted), e.g. {site:detection.contour.morph_close_px=9}
    {live} / {live:...}    a config for ``rspu run`` on the clip (looped, free ports) + overrides
    {scene}                a scored scene (gt.jsonl, site.toml, video.mp4, tracks.jsonl) ...
    {scene:gt-nan}, {scene:gt-empty}, {scene:troi-bad}   ... with a defect
    {tracks}, {tracks:empty|shifted|partial|junk}       its tracks, or a defective copy
    {gcps}, {gcps:dup|nan|inf}                          ground control points for {site}
    {ro}                   a folder nobody may write (the case runs without CAP_DAC_OVERRIDE)
    {old}                  an earlier result that must survive the case byte for byte
    {hardlink:X} {symlink:X}   another name of file X of the workspace
    {rtsp:401|digest401|noauth|404|timeout|ok}  a real RTSP server (camera user "cam", password
                           PASSWORD) answering that way, {rtsp:refused}, {rtsp:nohost}
    {port}                 a free TCP port
    {dev:full} {dev:null}  a character device node (mknod: a copy of /dev/full, /dev/null)
    {fifo} {fifo:read}     a FIFO nobody reads / one a reader drains; {sock} a Unix socket
    {small}                a 100x100 PNG (a background of the wrong size); {jpg} the frame as JPEG
    {imgs:bad}             a folder of three images, one of them not an image
    {twins}                two folders, each with an image x.png (two arguments)
    {zjson:bad}            a Zenoh JSON5 file with a syntax error
    {bom} {utf16}          {site} with a UTF-8 byte-order mark / encoded as UTF-16

Every case also checks what holds for all of them: no traceback, every file that existed before
is unchanged (no input and no earlier result destroyed), every device, FIFO, socket and
symbolic link is still one, no temporary file left behind, the camera password never printed,
no leaked shared memory, no worker crash logged. ``run`` cases
(``until=``) run until stderr says ``says``; ``sig=`` sends a signal (``@group``: to the process
group) when ``at`` is reached (seconds, or a log line + seconds). The table's size and answers
are the README's "bad input" reliability row (RSPU_RELIABILITY_JSON).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import select
import shutil
import signal
import json
import socket
import stat
import subprocess
import sys
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import cv2
import msgspec
import pytest

from rspu import config
from tests.helpers.eval_scene import write_scene
from tests.helpers.net import free_port
from tests.helpers.reliability import write_reliability
from tests.helpers.rtsp import RtspServer, rtsp_unavailable_reason
from tests.helpers.video import make_video

ROOT = Path(__file__).resolve().parent.parent
PASSWORD = "s3cret-PW"
SIZE = 160


@dataclass(frozen=True)
class Case:
    rule: str  # the rule: 1 input kept, 2 config runs, 3 camera, 4 signals, 5 scores, ...
    cmd: str  # rspu command line (template, see the module docstring)
    rc: int  # expected exit code
    says: str  # regex that stderr (or stdout) must match
    until: bool = False  # long-running: wait for `says`, then stop with SIGTERM
    sig: str = ""  # "HUP", "TERM@group", ...: send this at `at`
    at: str = ""  # "0.2" (s after start), "handlers" (as soon as they are set), "LINE+S"
    then: str = ""  # a file that must exist afterwards (template)
    timeout: float = 90.0
    absent: str = ""  # regex that stderr/stdout must NOT match (FFmpeg's own log lines, ...)
    changes: str = ""  # regex of workspace files this (successful) case may change
    mode: str = ""  # a file (template) that must have the mode a new file gets (0666 & ~umask)
    fsize: int = 0  # RLIMIT_FSIZE bytes: the disk fills up (writes fail with EFBIG, as ENOSPC)
    needs: str = ""  # "no-torch": runs only where PyTorch is not installed


STOPPED = r"stopped \(SIG\w+\) before the service started|stop requested"
CASES: list[Case] = [
    # 1. never destroy input or earlier results -------------------------------------------------
    Case("1", "replay {v} --config {site} --out {v}", 2, r"--out .*v\.mp4: is the input \(VIDEO\)"),
    Case("1", "replay {v} --config {site} --out {t}/t.jsonl --cpm {v}", 2, r"--cpm .*is the input"),
    Case("1", "replay {v} --config {site} --out {site}", 2, r"is the input \(--config\)"),
    Case("1", "replay {v} --config {site} --out {hardlink:v.mp4}", 2, r"is the input .*v\.mp4"),
    Case("1", "replay {v} --config {site} --out {symlink:v.mp4}", 2, r"is the input"),
    Case("1", "replay {scene}/video.mp4 --config {site} --out {scene}/gt.jsonl", 2,
         r"gt\.jsonl: is the input .*the scene"),
    Case("1", "replay {scene}/video.mp4 --config {site} --out {t}/t.jsonl "
         "--masks {scene}/groundtruth", 2, r"--masks .*is the input folder"),
    Case("1", "replay {v} --config {site:camera.width=320;camera.height=320} --out {old}", 2,
         r"nothing processed: all 20 frames rejected"),
    Case("1", "replay {v} --config {site} --out {t}/a.jsonl --cpm {t}/a.jsonl", 2,
         r"two outputs cannot share a path"),
    Case("1", "masks {scene} --out {scene}/groundtruth", 2, r"is the input folder"),
    Case("1", "masks {v} --out {t}/m --save-background {v}", 2, r"--save-background .*input"),
    Case("1", "eval --gt {scene} --tracks {tracks} --json {tracks}", 2, r"--json .*is the input"),
    Case("1", "eval --gt {scene} --tracks {tracks} --json {scene}/gt.jsonl", 2, r"is the input"),
    Case("1", "calibrate check --config {site} --image {png} --out {png}", 2, r"is the input"),
    Case("1", "calibrate pose --config {site} --gcps {gcps} --json {gcps}", 2, r"is the input"),
    Case("1", "calibrate pose --config {site} --gcps {gcps} --out {site}", 2, r"is the input"),
    Case("1", "simulate --out {scene} --seconds 1", 2, r"already holds a scene"),
    Case("1", "bench --scene {scene} --json {scene}/site.toml", 2, r"is the input"),
    # ... a device, FIFO or socket is written directly or refused, never renamed over
    Case("1", "replay {v} --config {site} --out {dev:full}", 2,
         r"cannot write .*dev-full: No space left on device \(nothing there was replaced"),
    Case("1", "replay {v} --config {site} --out {t}/t.jsonl --save-background {dev:full}", 2,
         r"cannot write .*dev-full: No space left on device"),
    Case("1", "detect {png} --top-down 0.05 --out {dev:null}", 0, r"^$"),
    Case("1", "replay {v} --config {site} --out {sock}", 2,
         r"--out .*s\.sock: is a socket: rspu writes regular files"),
    Case("1", "replay {v} --config {site} --out {fifo}", 2, r"fifo-nobody: a FIFO with no reader"),
    Case("1", "detect {png} --top-down 0.05 --out {fifo:read}", 0, r"^$"),
    Case("1", "detect {png} --top-down 0.05 --out {symlink:old.jsonl}", 0, r"^$",
         changes=r"^old\.jsonl$"),
    # ... `detect` through the same output plan: inputs and the config are never outputs
    Case("1", "detect {png} --top-down 0.05 --out {png}", 2, r"--out .*frame\.png: is the input \(IMAGE\)"),
    Case("1", "detect {png} --config {site} --out {site}", 2, r"is the input \(--config\)"),
    Case("1", "detect {t} --top-down 0.05 --out {hardlink:frame.png}", 2, r"is the input .*frame\.png"),
    Case("1", "detect {png} --top-down 0.05 --labels {t} --out {t}/old.jsonl", 2,
         r"is the input \(--labels\)"),
    Case("1", "detect {imgs:bad} --top-down 0.05 --out {old}", 2,
         r"imgs-bad/2\.png: not an image OpenCV can read \(one of 3 images; nothing was processed\)"),
    Case("1", "detect {png} {jpg} {t}/old.jsonl --top-down 0.05 --out {t}/d.jsonl", 2,
         r"old\.jsonl: not an image OpenCV can read"),
    Case("1", "detect {png} --top-down 0.05 --out {old}", 2,
         r"cannot write .*old\.jsonl: File too large \(nothing there was replaced", fsize=16),
    Case("1", "replay {v} --config {site} --out {old}", 2,
         r"cannot write .*old\.jsonl: File too large", fsize=1000),
    Case("1", "detect {png} --top-down 0.05 --draw {old}", 2, r"--draw .*old\.jsonl: exists and is not a directory"),
    Case("1", "detect {png} --top-down 0.05 --draw {ro}/d", 2, r"--draw .*cannot write in"),
    Case("1", "detect {twins} --top-down 0.05 --draw {t}/d", 2,
         r"--draw .*d/x\.png: would be the drawing of both .*a/x\.png and .*b/x\.png"),
    Case("1", "detect {png} {jpg} --top-down 0.05 --draw {t}/d", 2,
         r"would be the drawing of both .*frame\.png and .*frame\.jpg"),
    Case("1", "detect {png} --top-down 0.05 --draw {t}", 2, r"--draw .*is the folder of the input"),
    Case("1", "calibrate pose --config {site} --gcps {gcps} --out {t}/new.toml", 0,
         r"wrote \[camera\] rvec/tvec to .*new\.toml", mode="{t}/new.toml"),
    # 2. a config check-config accepts must run (the class: tests/test_config_fuzz.py) ----------
    Case("2", "check-config {site:metrics.listen=\"127.0.0.1:99999\"}", 2,
         r"metrics\.listen: port 99999 is not in 1-65535"),
    Case("2", "run --config {live:metrics.listen=\"127.0.0.1:99999\"}", 2, r"metrics\.listen: port"),
    Case("2", "check-config {site:zenoh.listen=[\"tcp/127.0.0.1:70000\"]}", 2,
         r"zenoh\.listen: \[0\] 'tcp/127\.0\.0\.1:70000': port 70000"),
    Case("2", "check-config {site:zenoh.connect=[\"127.0.0.1:7447\"]}", 2,
         r"zenoh\.connect: .*expected PROTOCOL/ADDRESS"),
    Case("2", "check-config {site:roi.polygons_enu=[[]]}", 2,
         r"roi\.polygons_enu\[0\]: a polygon needs at least 3 points"),
    Case("2", "replay {v} --config {site:roi.polygons_enu=[[]]} --out {t}/t.jsonl", 2,
         r"roi\.polygons_enu\[0\]"),
    Case("2", "check-config {site:roi.polygons_px=[[[0,0],[500,0],[0,90]]]}", 2,
         r"roi\.polygons_px\[0\]\[1\]: point \(500, 0\) is outside the 160x160 image"),
    Case("2", "check-config {site:roi.polygons_enu=[[[0,0],[90,0],[0,9]]]}", 2,
         r"roi\.polygons_enu\[0\]\[1\]: .*outside the scored disc"),
    Case("2", "check-config {site:detection.contour.morph_close_px=100000}", 2,
         r"detection\.contour\.morph_close_px: Expected `int` <= 255"),
    Case("2", "replay {v} --config {site:detection.contour.morph_close_px=100000} --out {t}/t.jsonl", 2,
         r"detection\.contour\.morph_close_px"),
    Case("2", "check-config {site:detection.contour.morph_close_px=40}", 2,
         r"40 px is more than 1/8 of the 160x160 frame"),
    Case("2", "check-config {site:background.cascade.morph_px=100000}", 2,
         r"background\.cascade\.morph_px: Expected `int` <= 255"),
    Case("2", "replay {v} --config {site:background.cascade.morph_px=100000} --out {t}/t.jsonl", 2,
         r"background\.cascade\.morph_px"),
    Case("2", "check-config {site:background.cascade.gain_sigma_cells=1e7}", 2, r"<= 32"),
    Case("2", "check-config {site:detection.contour.min_area_m2=70.0}", 2,
         r"detection\.contour\.max_area_m2: 60 is not above detection\.contour\.min_area_m2 = 70"),
    Case("2", "check-config {site:localisation.h_min_m=2.5}", 2, r"localisation\.h_max_m: 1\.8 is below"),
    Case("2", "check-config {site:background.shadow.ratio_max=0.0}", 2,
         r"background\.shadow\.ratio_max: 0 is not above"),
    Case("2", "check-config {site:interpret.range_m=400.0;interpret.cell_m=0.05}", 2,
         r"interpret\.range_m: .*16000 cells"),
    Case("2", "check-config {site:interpret.sun_enu=[1.0,2.0]}", 2, r"interpret\.sun_enu: expected 3"),
    Case("2", "check-config {site:source.open_timeout_s=1e7}", 2, r"source\.open_timeout_s: .*<= 600"),
    Case("2", "check-config {site:background.save_path=\"bg.txt\"}", 2,
         r"background\.save_path: 'bg\.txt': \.txt is not an image format"),
    Case("2", "run --config {live:background.save_path=\"{t}/bg.txt\"}", 2,
         r"background\.save_path"),
    # ... the files a config names are opened by check-config, as `run` would
    Case("2", "check-config {site:zenoh.config_file=\"/nonexistent/z.json5\"}", 2,
         r"zenoh\.config_file: '/nonexistent/z\.json5': file not found"),
    Case("2", "check-config {site:zenoh.config_file=\"{zjson:bad}\"}", 2,
         r"zenoh\.config_file: .*bad\.json5': Zenoh cannot use it: line 1, column 9"),
    Case("2", "check-config {site:zenoh.config_file=\"{t}\"}", 2,
         r"zenoh\.config_file: .*is a directory"),
    Case("2", "run --config {live:zenoh.config_file=\"/nonexistent/z.json5\"}", 2,
         r"zenoh\.config_file: .*file not found"),
    Case("2", "echo x --zenoh-config /nonexistent/z.json5 --timeout 1", 2,
         r"--zenoh-config /nonexistent/z\.json5: file not found"),
    Case("2", "status x --zenoh-config {zjson:bad} --timeout 1", 2,
         r"--zenoh-config .*Zenoh cannot use it: line 1, column 9"),
    Case("2", "check-config {site:output.preview_path=\"{t}/nodir/p.jpg\"}", 2,
         r"output\.preview_path .*nodir does not exist"),
    Case("2", "check-config {site:output.preview_path=\"{ro}/p.jpg\"}", 2,
         r"output\.preview_path .*cannot write in"),
    Case("2", "check-config {site:background.image=\"{small}\"}", 2,
         r"background\.image: .*small\.png': 100x100, but the camera .* is 160x160"),
    Case("2", "check-config {site:roi.png=\"{t}/nope.png\"}", 2, r"roi\.png: .*file not found"),
    Case("2", "check-config {site:view.tls_certificate=\"{t}/c.pem\";view.tls_private_key=\"{t}/k.pem\";"
         "view.tls_client_ca=\"{t}/ca.pem\"}", 2, r"view\.tls_certificate: cannot load the TLS files"),
    Case("2", "check-config {site:source.fps=0.001}", 2, r"source\.fps: Expected `float` >= 1\.0"),
    Case("2", "check-config {site:source.fps=240.0}", 2, r"source\.fps: Expected `float` <= 120"),
    Case("2", "run --config {live:source.fps=0.5}", 2, r"source\.fps: Expected `float` >= 1\.0"),
    Case("2", "check-config {site:source.url=\"rtps://cam:PASSWORD@10.0.0.9/live\"}", 2,
         r"source\.url: unknown scheme rtps:// \(did you mean rtsp://\?\)"),
    Case("2", "check-config {site:source.url=\"rtsp:/cam:PASSWORD@10.0.0.9/live\"}", 2,
         r"source\.url: lacks the '//' after 'rtsp:'"),
    Case("2", "run --config {live:source.url=\"htp://10.0.0.9/live\"}", 2,
         r"source\.url: unknown scheme htp:// \(did you mean http://\?\)"),
    Case("2", "check-config {bom}", 0, r"site-bom\.toml: OK"),
    Case("2", "replay {v} --config {bom} --out {t}/t.jsonl --quiet", 0, r"replay: 20 frames"),
    Case("2", "check-config {utf16}", 2, r"is UTF-16 text .*save it as UTF-8"),
    # 3. a physically absurd camera is an error, not zero tracks -----------------------------------
    Case("3", "check-config {site:camera.tvec=[0.0,0.0,10000.0]}", 2,
         r"camera\.tvec: the camera centre is 10000\.0 m above the road.*--force"),
    Case("3", "replay {v} --config {site:camera.tvec=[0.0,0.0,10000.0]} --out {t}/t.jsonl", 2,
         r"camera\.tvec: .*10000\.0 m"),
    Case("3", "run --config {live:camera.tvec=[0.0,0.0,10000.0]}", 2, r"camera\.tvec: .*10000\.0 m"),
    Case("3", "check-config {site:camera.K=[[1e-9,0.0,79.5],[0.0,1e-9,79.5],[0.0,0.0,1.0]]}", 2,
         r"camera\.K: fx = 1e-09 px"),
    Case("3", "check-config {site:camera.K=[[1e9,0.0,79.5],[0.0,1e9,79.5],[0.0,0.0,1.0]]}", 2,
         r"camera\.K: fx = 1e\+09 px"),
    Case("3", "check-config {site:camera.rvec=[0.0,0.0,0.0];camera.tvec=[0.0,0.0,-9.5]}", 2,
         r"camera\.rvec: the optical axis is 180\.0 deg from straight down: the camera looks "
         r"at the sky"),
    Case("3", "check-config {site:camera.D=[10.0,10.0,10.0,10.0]}", 2, r"camera\.D: .*not a lens"),
    Case("3", "check-config {site:camera.D=[-0.2,0.0,0.0,0.0]}", 2,
         r"camera\.D: r\(theta\) stops increasing at 73\.9 deg"),
    Case("3", "check-config {site:camera.tvec=[0.0,0.0,10000.0]} --force", 0,
         r"warning \(--force\): camera\.tvec"),
    Case("3", "replay {v} --config {site:camera.tvec=[0.0,0.0,60.0]} --out {t}/t.jsonl --force", 0,
         r"warning \(--force\): camera\.tvec: .*60\.0 m"),
    # 6. fail before the work, not after it ----------------------------------------------------
    Case("6", "replay {v} --config {site} --out {t}/t.jsonl --save-background {t}/bg.txt", 2,
         r"OpenCV cannot write \.txt images"),
    Case("6", "replay {v} --config {site} --out {t}/t.jsonl --save-background {t}/bg", 2,
         r"without an extension"),
    Case("6", "replay {v} --config {site} --out {ro}/t.jsonl", 2, r"cannot write in .*ro"),
    Case("6", "replay {v} --config {site} --out {t}/nodir/t.jsonl", 2, r"nodir does not exist"),
    Case("6", "replay {v} --config {site} --out {t}", 2, r"is a directory"),
    Case("6", "replay {v} --config {site} --out {t}/t.jsonl --masks {ro}/m", 2, r"cannot write"),
    Case("6", "replay {v} --config {site} --out {t}/t.jsonl --masks {v}", 2, r"not a directory"),
    Case("6", "replay {v} --config {site} --out {t}/t.jsonl --cpm {ro}/c.hex", 2, r"cannot write"),
    Case("6", "eval --gt {scene} --tracks {tracks} --json {t}/nodir/x.json", 2, r"does not exist"),
    Case("6", "eval --gt {scene} --tracks {tracks} --plot {t}/x.xyz", 2, r"cannot write \.xyz"),
    Case("6", "eval --gt {scene} --tracks {tracks} --plot {ro}/x.png", 2, r"cannot write in"),
    Case("6", "masks {v} --out {ro}/m", 2, r"cannot write in"),
    Case("6", "masks {v} --out {t}/m --save-background {t}/bg.jsonl", 2, r"cannot write \.jsonl"),
    Case("6", "calibrate check --config {site} --image {png} --out {t}/o.txt", 2, r"\.txt images"),
    Case("6", "calibrate pose --config {site} --gcps {gcps} --json {ro}/p.json", 2, r"cannot write"),
    Case("6", "simulate --out {ro}/s --seconds 1", 2, r"cannot write in"),
    Case("6", "simulate --out {t}/s --seconds 1 --sample-png {t}/s.txt", 2, r"\.txt images"),
    Case("6", "bench --scene {scene} --json {ro}/b.json", 2, r"cannot write in"),
    Case("6", "latency {v} --config {site} --json {t}/nodir/l.json", 2, r"does not exist"),
    Case("6", "run --config {live:output.preview_path=\"{ro}/p.jpg\"}", 2,
         r"output\.preview_path .*cannot write in"),
    Case("6", "run --config {live:output.preview_path=\"{t}/nodir/p.jpg\"}", 2,
         r"output\.preview_path .*nodir does not exist"),
    # 5. scores that cannot be right -----------------------------------------------------------
    Case("5", "eval --gt {scene} --tracks {tracks:empty}", 2, r"tracks-empty\.jsonl: no track batches"),
    Case("5", "eval --gt {scene} --tracks {tracks:shifted}", 2, r"share no frame"),
    Case("5", "eval --gt {scene:gt-nan} --tracks {tracks}", 2, r"gt\.jsonl:3: .*non-finite position"),
    Case("5", "eval --gt {scene:gt-empty} --tracks {tracks}", 2, r"no ground-truth frames"),
    Case("5", "eval --gt {scene} --tracks {tracks:junk}", 2, r"tracks-junk\.jsonl:2: not an rspu"),
    Case("5", "eval --gt {scene} --tracks {tracks} --gate -1", 2, r"--gate -1: must be > 0"),
    Case("5", "eval --gt {scene} --tracks {tracks} --gate 0", 2, r"--gate 0: must be > 0"),
    Case("5", "eval --gt {scene} --tracks {tracks} --gate nan", 2, r"--gate nan"),
    Case("5", "eval --gt {scene} --tracks {tracks} --range 0", 2, r"--range 0: must be > 0"),
    Case("5", "eval --gt {scene} --tracks {tracks} --stopped-s -3", 2, r"--stopped-s"),
    Case("5", "eval --gt {scene} --tracks {tracks} --first-seq -1", 2, r"--first-seq"),
    Case("5", "eval --gt {scene} --tracks {tracks} --first-seq 500", 2, r"no ground-truth frame at or after"),
    Case("5", "eval --gt {scene} --tracks {tracks:partial}", 0,
         r"(?s)(?=.*rspu eval: warning: scored 20 ground-truth frames \(0-19\); 10 of them have "
         r"a track batch).*  COVERAGE: scored 20 ground-truth frames"),
    Case("5", "eval --gt {scene} --tracks {tracks:dup}", 2,
         r"tracks-dup\.jsonl:21: seq 0 again \(first at line 1\): two runs' tracks in one file"),
    Case("5", "eval --gt {scene:gt-dup} --tracks {tracks}", 2,
         r"gt\.jsonl:21: seq 0 again \(first at line 1\)"),
    Case("5", "eval --gt {scene} --tracks {tracks:othersite}", 2,
         r"tracks-othersite\.jsonl:5: a batch of site 'other', but line 1 is of site"),
    Case("5", "eval --gt {scene} --tracks {tracks:blank}", 0,
         r"warning: .*tracks-blank\.jsonl: 2 blank line\(s\) skipped \(line 11, 22\)"),
    Case("5", "eval --gt {scene} --tracks {tracks} --range 1e9", 2,
         r"--range 1e\+09: must be > 0 and <= 1000"),
    Case("5", "eval --gt {scene} --tracks {tracks} --gate 1e6", 2, r"--gate 1e\+06: .*<= 50"),
    Case("5", "eval --gt {scene} --tracks {tracks} --dark-luma 1000", 2, r"--dark-luma 1000: .*<= 255"),
    Case("5", "eval --gt {scene} --tracks {tracks} --steady-from 1e12", 2, r"--steady-from"),
    Case("5", "eval --gt {scene} --tracks {tracks} --first-seq 1e3", 2, r"--first-seq: invalid int value"),
    Case("5", "eval --gt {scene:troi-bad} --masks {scene}/groundtruth", 2, r"temporalROI\.txt"),
    # 7. say what is wrong with the camera, never its password -----------------------------------
    Case("7", "run --config {live:source.url=\"{rtsp:401}\"}", 0, r"camera refused the credentials",
         until=True),
    Case("7", "run --config {live:source.url=\"{rtsp:digest401}\"}", 0,
         r"camera refused the credentials", until=True),
    Case("7", "run --config {live:source.url=\"{rtsp:noauth}\"}", 0,
         r"camera requires credentials .*has none", until=True),
    Case("7", "run --config {live:source.url=\"{rtsp:404}\"}", 0, r"has no stream at /nope",
         until=True),
    Case("7", "run --config {live:source.url=\"{rtsp:refused}\"}", 0, r"refused the connection",
         until=True),
    Case("7", "run --config {live:source.url=\"{rtsp:nohost}\"}", 0, r"host camera\.invalid not found",
         until=True),
    Case("7", "run --config {live:source.url=\"{rtsp:timeout}\"}", 0, r"sent no RTSP answer",
         until=True),
    # FFmpeg's and OpenCV's own lines for a camera that is down: silenced, rspu's policy stays
    Case("7", "run --config {live:source.url=\"{rtsp:refused}\"}", 0, r"refused the connection",
         sig="TERM", at="refused the connection+3", absent=r"\[(tcp|rtsp) @ 0x|\[ WARN:"),
    Case("7", "run --config {live:source.url=\"{rtsp:401}\"}", 0, r"refused the credentials",
         sig="TERM", at="refused the credentials+3", absent=r"\[(tcp|rtsp) @ 0x|\[ WARN:"),
    Case("7", "check-config {site:source.url=\"rtsp://cam:PASSWORD@10.0.0.9/live\"} --explain", 0,
         r"url = \"rtsp://\*\*\*@10\.0\.0\.9/live\""),
    Case("7", "check-config {site:source.url=\"rtsp://cam:PASSWORD@10.0.0.9/x?token=PASSWORD\"} "
         "--explain", 0, r"token=\*\*\*"),
    Case("7", "check-config {site:view.token=\"PASSWORD-view-token\"} --explain", 0,
         r"token = \"\*\*\*\""),
    # 4. signals and stops keep what was learned ---------------------------------------------------
    Case("4", "run --config {live} --state {t}/state", 0, STOPPED, sig="TERM",
         at="handlers"),
    Case("4", "run --config {live} --state {t}/state", 0, STOPPED, sig="HUP", at="0.2"),
    Case("4", "run --config {live} --state {t}/state", 0, STOPPED, sig="TERM", at="0.2"),
    Case("4", "run --config {live} --state {t}/state", 0, STOPPED, sig="INT", at="1.0"),
    Case("4", "run --config {live} --state {t}/state", 0, STOPPED, sig="TERM@group",
         at="2.5"),
    Case("4", "run --config {live} --state {t}/state", 0, r"background saved", sig="HUP",
         at="first batch published+1.5", then="{t}/state/background.png"),
    Case("4", "run --config {live} --state {t}/state", 0, r"background saved", sig="TERM@group",
         at="first batch published+1.5", then="{t}/state/background.png"),
    Case("4", "run --config {live} --state {t}/state", 0, r"background saved", sig="INT@group",
         at="first batch published+1.5", then="{t}/state/background.png"),
    Case("4", "run --config {live} --state {t}/state", 0, r"background saved", sig="HUP@group",
         at="first batch published+1.5", then="{t}/state/background.png"),
    # 8. small things a newcomer meets -------------------------------------------------------------
    Case("8", "echo ''", 2, r"'' is not a site id"),
    Case("8", "echo 'a*b'", 2, r"is not a site id"),
    Case("8", "echo 'a$b'", 2, r"is not a site id"),
    Case("8", "echo 'x?y'", 2, r"is not a site id"),
    Case("8", "echo a/b", 2, r"is not a site id"),
    Case("8", "echo x --count -1 --timeout 2", 2, r"--count/-n: must be >= 0"),
    Case("8", "echo x --count 5 --timeout 1.5 --connect tcp/127.0.0.1:{port}", 3,
         r"timeout: 0 of 5 batch"),
    Case("8", "status x --timeout 1 --connect tcp/127.0.0.1:{port}", 3, r"no unit answered"),
    Case("8", "calibrate pose --config {site} --gcps {gcps:dup}", 2, r"data rows 2 and 5 have the same"),
    Case("8", "calibrate pose --config {site} --gcps {gcps:nan}", 2, r"data row 3: u not a finite"),
    Case("8", "calibrate pose --config {site} --gcps {gcps:inf}", 2, r"data row 1: lat not a finite"),
    Case("8", "replay {v} --config {site} --out {t}/t.jsonl --max-frames -1", 2, r"must be >= 0"),
    Case("8", "simulate --out {t}/s --seconds nan", 2, r"--seconds: must be a finite number"),
    Case("8", "bench --seed -1", 2, r"--seed: must be >= 0"),
    Case("8", "demo --seconds 0", 2, r"--seconds: must be > 0"),
    Case("8", "demo --preset nope", 2, r"invalid choice: 'nope' \(choose from .*default"),
    Case("8", "cpm-bench --repeat 0", 2, r"--repeat: must be > 0"),
    # ... every `rspu train` option bounded, checked before PyTorch is imported
    Case("8", "train --epochs 0", 2, r"--epochs 0: must be 1-10000"),
    Case("8", "train --batch 0", 2, r"--batch 0: must be 1-1024"),
    Case("8", "train --samples-per-epoch 8", 2, r"--samples-per-epoch 8: below --batch 16"),
    Case("8", "train --sites 0", 2, r"--sites 0: must be 1-10000"),
    Case("8", "train --grid 0", 2, r"--grid 0: must be 32-2048"),
    Case("8", "train --grid 100", 2, r"--grid 100: must be a multiple of 16"),
    Case("8", "train --crop 480", 2, r"--crop 480: larger than --grid 320"),
    Case("8", "train --widths 16,32", 2, r"--widths 16,32: expected 4 values"),
    Case("8", "train --drone-val-groups 4,5", 2, r"group 4 is in both: a group that measures"),
    Case("8", "train --first-site 100", 2, r"--first-site 100: must be 121-.*seeds 1-120 are"),
    Case("8", "train --val-sites 1001", 2, r"--val-sites: site 1001 is also a training site"),
    Case("8", "train --lr nan", 2, r"--lr nan: must be"),
    Case("8", "train --threads 0", 2, r"--threads 0: must be 1-256"),
    Case("8", "train --epochs 1.5", 2, r"--epochs: not an integer: '1\.5'"),
    Case("8", "train --out {old}", 2, r"--out .*old\.jsonl: exists and is not a directory"),
    Case("8", "train --out {t}/tr", 2, r"needs PyTorch .*Install its CPU build: pip install "
         r"torch==2\.13\.0", needs="no-torch"),
    Case("8", "train --cache {old}", 2, r"--cache .*old\.jsonl: exists and is not a directory"),
    # ... every other number bounded by its meaning (an hour of clip, a score in 0-1, ...)
    Case("8", "simulate --out {t}/s --seconds 1e9", 2, r"--seconds: must be <= 3600"),
    Case("8", "demo --seconds 1e9", 2, r"--seconds: must be <= 3600"),
    Case("8", "bench --n 1000 --suite unseen", 2, r"--n: must be <= 100"),
    Case("8", "detect {png} --top-down 0.05 --threshold 5", 2, r"--threshold: must be <= 1"),
    Case("8", "ros2-bench --repeat 0", 2, r"--repeat: must be >= 1"),
    Case("8", "calibrate check --config {site} --image {png} --out {t}/o.png --range-m 1e9", 2,
         r"--range-m: must be <= 1000"),
    Case("8", "status x --timeout 1e9", 2, r"--timeout/-t: must be <= 3600"),
    # ... calibrate pose names what no pose can explain, before fitting
    Case("8", "calibrate pose --config {site} --gcps {gcps:outside2}", 2,
         r"2 of 6 GCPs are outside the 160x160 image: a \(400, 40\), f \(-60, 100\)"),
    Case("8", "calibrate pose --config {site} --gcps {gcps:outside}", 2,
         r"6 of 6 GCPs are outside the 160x160 image"),
    Case("8", "calibrate pose --config {site:camera.D=[-0.2,0.0,0.0,0.0]} --gcps {gcps}", 2,
         r"4 of 6 GCPs are outside the lens' image circle .*behind the lens.*: a \(40, 40\)"),
    Case("8", "calibrate pose --config {site} --gcps {gcps:bom}", 0, r"6 GCPs, 6 inliers"),
    # ... help a newcomer reads says what the command does
    Case("8", "demo --help", 0, r"rspu\s+echo\s+SITE\s+--connect\s+ENDPOINT[\s\S]*SITE\s+is\s+sim-\s*PRESET",
         absent=r"demo-\.\.\.|the\s+config\s+default"),
    Case("8", "check-config --help", 0, r"--force\s+report\s+the\s+\[camera\]\s+physical",
         absent=r"run\s+even\s+if"),
    Case("8", "calibrate pose --help", 0, r"--sigma-px SIGMA_PX\s+expected\s+pixel\s+noise",
         absent=r"1\.0\)[^-]*\(default: 1\.0\)"),
    Case("8", "bench --help", 0, r"detection\s+methods\s+side\s+by\s+side",
         absent=r"background\s+methods"),
    Case("8", "train --help", 0, r"at\s+least\s+121", absent=r"never\s+1-120"),
    # 9. what the numbers mean is checked, not assumed --------------------------------------------
    Case("9", "replay {v} --config {site:source.fps=2.0} --out {t}/t.jsonl --quiet", 0,
         r"warning: .*v\.mp4 reports 10 fps but \[source\] fps = 2: published speeds would be "
         r"0\.2x the truth"),
    Case("9", "run --config {live:source.fps=2.0} --status-line", 0,
         r"source rate: the file reports 10 fps but \[source\] fps = 2", until=True),
    Case("9", "run --config {live:source.fps=50.0}", 0,
         r"WARNING .*the file reports 10 fps but \[source\] fps = 50", until=True),
    Case("9", "replay {v} --config {site} --out {t}/t.jsonl --background {small}", 2,
         r"--background .*small\.png: 100x100, but the camera of .* is 160x160"),
    Case("9", "replay {v} --config {site:background.image=\"{small}\"} --out {t}/t.jsonl", 2,
         r"background\.image .*small\.png: 100x100, but the camera"),
    Case("9", "masks {v} --out {t}/m --config {site:background.image=\"{small}\"}", 2,
         r"background\.image .*small\.png: 100x100, but the frames of .* are 160x160"),
    Case("9", "run --config {live:background.image=\"{small}\"}", 2,
         r"background\.image: .*100x100, but the camera"),
    Case("9", "detect {png} --top-down 1000", 2,
         r"--top-down 1000: 1000 m per pixel is coarser than the model can use"),
    Case("9", "detect {png} --top-down 20", 2, r"--top-down 20: .*coarser than the model can use"),
    Case("9", "detect {png} --top-down 0.001", 2,
         r"160x160 px at 0\.001 m/px is 0\.16 x 0\.16 m: the model needs at least"),
    Case("9", "detect {png} --top-down 1e-300", 2, r"the model needs at least"),
]


# --------------------------------------------------------------------------- the workspace
@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """Everything the templates refer to, built once; each case gets a copy."""
    w = tmp_path_factory.mktemp("ws")
    make_video(w / "v.mp4", SIZE, 2.0)
    cap = cv2.VideoCapture(str(w / "v.mp4"))
    ok, frame = cap.read()
    cap.release()
    assert ok
    cv2.imwrite(str(w / "frame.png"), frame)
    (w / "site.toml").write_text(config.to_toml(site_config()))
    gt = [[{"id": 1, "x_m": 5.0 + k, "y_m": 0.0}] for k in range(20)]
    tracks = [[(7, 5.0 + k, 0.1)] for k in range(20)]
    write_scene(w / "scene", gt, tracks)
    shutil.copy(w / "v.mp4", w / "scene" / "video.mp4")
    (w / "scene" / "groundtruth").mkdir()
    cv2.imwrite(str(w / "scene" / "groundtruth" / "gt000001.png"), frame[:, :, 0] * 0)
    (w / "old.jsonl").write_text('{"an": "earlier result"}\n')
    (w / "gcps.csv").write_text(GCP_HEADER + "".join(GCP_ROWS))
    cv2.imwrite(str(w / "small.png"), frame[:100, :100])
    cv2.imwrite(str(w / "frame.jpg"), frame)
    return w


GCP_HEADER = "u,v,lat,lon,name\n"
GCP_ROWS = ["40.0,40.0,33.97570,-117.32805,a\n", "120.0,40.0,33.97570,-117.32789,b\n",
            "120.0,120.0,33.97554,-117.32789,c\n", "40.0,120.0,33.97554,-117.32805,d\n",
            "80.0,80.0,33.97562,-117.32797,e\n", "60.0,100.0,33.97558,-117.32801,f\n"]


def site_config(**sections) -> config.Config:
    raw = msgspec.to_builtins(config.Config())
    s = SIZE / 960
    raw["site"]["id"] = "bi"
    raw["camera"].update(width=SIZE, height=SIZE, K=[[310.0 * s, 0.0, (SIZE - 1) / 2],
                                                    [0.0, 310.0 * s, (SIZE - 1) / 2],
                                                    [0.0, 0.0, 1.0]])
    raw["background"]["bootstrap_frames"] = 5
    for sec, vals in sections.items():
        raw[sec].update(vals)
    return config.from_dict(raw)


def _with(raw: dict, overrides: str) -> dict:
    """``a.b=1;c.d="x"`` applied to a plain config dict (values are TOML)."""
    for item in filter(None, (x.strip() for x in _split(overrides))):
        key, _, value = item.partition("=")
        v = tomllib.loads(f"v = {value}")["v"]
        *head, last = key.strip().split(".")
        d = raw
        for k in head:
            d = d.setdefault(k, {})
        d[last] = v
    return raw


def _split(s: str) -> list[str]:
    """Split on ';' outside quotes and brackets."""
    out, cur, depth, q = [], "", 0, ""
    for ch in s:
        if q:
            q = "" if ch == q else q
        elif ch in "\"'":
            q = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == ";" and depth == 0:
            out.append(cur)
            cur = ""
            continue
        cur += ch
    return out + [cur]


class Resolver:
    """Turns a template's {placeholders} into real files, servers and ports for one case."""

    def __init__(self, ws: Path) -> None:
        self.ws = ws
        self.n = 0
        self.servers: list[RtspServer] = []
        self.ports = {"metrics": free_port(), "zenoh": free_port()}
        self.special: dict[Path, int] = {}  # device/FIFO/socket -> its S_IFMT: must stay one
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._socks: list[socket.socket] = []
        self._dirs: list[str] = []

    def close(self) -> None:
        for s in self.servers:
            with contextlib.suppress(Exception):
                s.thaw()
            s.kill()
        self._stop.set()
        for t in self._threads:
            t.join(5)
        for so in self._socks:
            so.close()
        for d in self._dirs:
            shutil.rmtree(d, ignore_errors=True)

    def specials_changed(self) -> list[str]:
        """Special files that are no longer what they were (replaced by a regular file)."""
        out = []
        for p, fmt in self.special.items():
            try:
                now = stat.S_IFMT(os.lstat(p).st_mode)
            except OSError:
                now = 0
            if now != fmt:
                out.append(f"{p} was {stat.filemode(fmt)[0]}, is now "
                           f"{stat.filemode(now)[0] if now else 'gone'}")
        return out

    def _special(self, name: str, arg: str) -> str:
        w = self.ws
        if name == "dev":
            p = w / f"dev-{arg}"
            try:
                os.mknod(p, 0o666 | stat.S_IFCHR, os.makedev(1, {"full": 7, "null": 3}[arg]))
            except PermissionError:
                pytest.skip("cannot make a device node here (mknod needs CAP_MKNOD)")
            os.chmod(p, 0o666)
        elif name == "fifo":
            p = w / f"fifo-{arg or 'nobody'}"
            os.mkfifo(p)
            if arg == "read":  # a reader that drains it (O_RDWR: open never blocks)
                fd = os.open(p, os.O_RDWR | os.O_NONBLOCK)

                def drain() -> None:
                    try:
                        while not self._stop.is_set():
                            r, _, _ = select.select([fd], [], [], 0.05)
                            if r:
                                with contextlib.suppress(BlockingIOError):
                                    os.read(fd, 65536)
                    finally:
                        os.close(fd)
                t = threading.Thread(target=drain, daemon=True)
                t.start()
                self._threads.append(t)
        else:  # a Unix socket (its path must be short: in its own /tmp folder)
            import tempfile

            d = tempfile.mkdtemp(prefix="rspu-s")
            self._dirs.append(d)
            p = Path(d) / "s.sock"
            so = socket.socket(socket.AF_UNIX)
            so.bind(str(p))
            self._socks.append(so)
        self.special[p] = stat.S_IFMT(os.lstat(p).st_mode)
        return str(p)

    def _new(self, stem: str, suffix: str) -> Path:
        self.n += 1
        return self.ws / f"{stem}-{self.n}{suffix}"

    def expand(self, template: str) -> str:
        s = template.replace("PASSWORD", PASSWORD)
        while True:  # innermost first: {live:source.url="{rtsp:401}"}
            m = re.search(r"\{([a-z0-9]+)(?::([^{}]*))?\}", s)
            if not m:
                return s
            s = s[:m.start()] + self.value(m.group(1), m.group(2) or "") + s[m.end():]

    def value(self, name: str, arg: str) -> str:
        w = self.ws
        simple = {"t": w, "v": w / "v.mp4", "png": w / "frame.png", "scene": w / "scene",
                  "old": w / "old.jsonl", "gcps": w / "gcps.csv"}
        if name in simple and not arg:
            return str(simple[name])
        if name == "port":
            return str(free_port())
        if name in ("dev", "fifo", "sock"):
            return self._special(name, arg)
        if name in ("small", "jpg"):
            return str(w / ("small.png" if name == "small" else "frame.jpg"))
        if name == "imgs":  # a folder with one file that is not an image (between two that are)
            d = w / "imgs-bad"
            d.mkdir()
            shutil.copy(w / "frame.png", d / "1.png")
            (d / "2.png").write_text("not an image\n")
            shutil.copy(w / "frame.png", d / "3.png")
            return str(d)
        if name == "twins":
            for sub_ in ("a", "b"):
                (w / "twins" / sub_).mkdir(parents=True)
                shutil.copy(w / "frame.png", w / "twins" / sub_ / "x.png")
            return f"{w / 'twins' / 'a'} {w / 'twins' / 'b'}"
        if name == "zjson":
            p = w / "bad.json5"
            p.write_text("{ mode: 'peer', listen\n")
            return str(p)
        if name in ("bom", "utf16"):
            p = w / f"site-{name}.toml"
            text = (w / "site.toml").read_text()
            p.write_bytes(b"\xef\xbb\xbf" + text.encode() if name == "bom"
                          else text.encode("utf-16"))
            return str(p)
        if name == "site":
            p = self._new("site", ".toml") if arg else w / "site.toml"
            raw = _with(tomllib.loads((w / "site.toml").read_text()), arg)
            p.write_text(config.dumps_toml(raw))
            return str(p)
        if name == "live":
            raw = tomllib.loads((w / "site.toml").read_text())
            raw["source"].update(url=str(w / "v.mp4"), loop=True, realtime=True,
                                 reconnect_min_s=0.2, reconnect_max_s=0.5, open_timeout_s=1.0)
            raw["metrics"]["listen"] = f"127.0.0.1:{self.ports['metrics']}"
            raw["zenoh"].update(mode="peer", listen=[f"tcp/127.0.0.1:{self.ports['zenoh']}"],
                                connect=[], multicast_scouting=False)
            p = self._new("live", ".toml")
            p.write_text(config.dumps_toml(_with(raw, arg)))
            return str(p)
        if name == "ro":
            d = w / "ro"
            d.mkdir(exist_ok=True)
            d.chmod(0o555)
            return str(d)
        if name in ("hardlink", "symlink"):
            p = self._new(name, Path(arg).suffix)
            (os.link if name == "hardlink" else os.symlink)(w / arg, p)
            return str(p)
        if name == "tracks":
            src = w / "scene" / "tracks.jsonl"
            if not arg:
                return str(src)
            lines = src.read_text().splitlines(keepends=True)
            p = w / f"tracks-{arg}.jsonl"
            if arg == "empty":
                p.write_text("")
            elif arg == "partial":
                p.write_text("".join(lines[:10]))
            elif arg == "junk":
                p.write_text(lines[0] + "not json\n")
            elif arg == "shifted":
                p.write_text("".join(ln.replace('"seq":', '"seq":100', 1) for ln in lines))
            elif arg == "dup":  # a second run appended to the first
                p.write_text("".join(lines + lines[:3]))
            elif arg == "blank":
                p.write_text("".join(lines[:10]) + "\n" + "".join(lines[10:]) + "\n")
            elif arg == "othersite":
                d = json.loads(lines[4])
                d["site"] = "other"
                p.write_text("".join(lines[:4]) + json.dumps(d) + "\n" + "".join(lines[5:]))
            return str(p)
        if name == "scene":
            d = w / f"scene-{arg}"
            shutil.copytree(w / "scene", d)
            gt = d / "gt.jsonl"
            if arg == "gt-nan":
                lines = gt.read_text().splitlines(keepends=True)
                lines[2] = lines[2].replace('"x_m": 7.0', '"x_m": NaN')
                gt.write_text("".join(lines))
            elif arg == "gt-empty":
                gt.write_text("\n")
            elif arg == "troi-bad":
                (d / "temporalROI.txt").write_text("first last\n")
            elif arg == "gt-dup":
                lines = gt.read_text().splitlines(keepends=True)
                gt.write_text("".join(lines + lines[:1]))
            return str(d)
        if name == "gcps":
            rows = list(GCP_ROWS)
            if arg == "dup":
                rows[4] = rows[1].replace(",b", ",b2")
            elif arg == "nan":
                rows[2] = "nan" + rows[2][rows[2].index(","):]
            elif arg == "inf":
                rows[0] = rows[0].replace("33.97570", "inf", 1)
            elif arg == "outside2":  # two of six clicked outside the 160x160 image
                rows[0] = rows[0].replace("40.0,40.0", "400.0,40.0", 1)
                rows[5] = rows[5].replace("60.0,100.0", "-60.0,100.0", 1)
            elif arg == "outside":  # every click 500 px off
                rows = [f"{float(r.split(',')[0]) + 500:g},{r.split(',', 1)[1]}" for r in rows]
            p = w / f"gcps-{arg}.csv"
            if arg == "bom":  # saved by a spreadsheet
                p.write_bytes(b"\xef\xbb\xbf" + (GCP_HEADER + "".join(rows)).encode())
                return str(p)
            p.write_text(GCP_HEADER + "".join(rows))
            return str(p)
        if name == "rtsp":
            return self.rtsp(arg)
        raise KeyError(f"unknown placeholder {{{name}}}")

    def rtsp(self, kind: str) -> str:
        if kind == "refused":
            return f"rtsp://cam:{PASSWORD}@127.0.0.1:{free_port()}/cam"
        if kind == "nohost":
            return f"rtsp://cam:{PASSWORD}@camera.invalid/cam"
        reason = rtsp_unavailable_reason()
        if reason:
            pytest.skip(reason)
        port = free_port()
        srv = RtspServer(port, user="cam", password=PASSWORD,
                         extra=["--digest"] if kind == "digest401" else None)
        srv.start()
        self.servers.append(srv)
        base = f"127.0.0.1:{port}"
        if kind == "timeout":
            srv.freeze()  # accepts connections (the kernel does), answers nothing
        return {"401": f"rtsp://cam:wrong-{PASSWORD}@{base}/cam",
                "digest401": f"rtsp://cam:wrong-{PASSWORD}@{base}/cam",
                "noauth": f"rtsp://{base}/cam", "404": f"rtsp://cam:{PASSWORD}@{base}/nope",
                "timeout": f"rtsp://cam:{PASSWORD}@{base}/cam",
                "ok": f"rtsp://cam:{PASSWORD}@{base}/cam"}[kind]


# --------------------------------------------------------------------------- running a case
def _snapshot(d: Path) -> dict[str, str]:
    out = {}
    for p in d.rglob("*"):
        if p.is_file() and not p.is_symlink():
            out[str(p.relative_to(d))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _unprivileged(cmd: list[str]) -> list[str]:
    """As the unit runs: root without CAP_DAC_OVERRIDE sees a read-only folder as read-only."""
    if os.geteuid() == 0 and shutil.which("setpriv"):
        return ["setpriv", "--bounding-set", "-dac_override,-dac_read_search", *cmd]
    return cmd


def _handlers_set(pid: int) -> bool:
    """SIGHUP caught: rspu's stop handlers are in place (Python itself leaves SIGHUP alone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) & (1 << (signal.SIGHUP - 1)))
    except OSError:
        pass
    return False


def _argv(cmd: str) -> list[str]:
    import shlex

    return shlex.split(cmd)


def _symlinks(d: Path) -> set[str]:
    return {str(p.relative_to(d)) for p in d.rglob("*") if p.is_symlink()}


def _limit(fsize: int):
    """A full disk: writes past ``fsize`` bytes fail (EFBIG; Python ignores SIGXFSZ)."""
    if not fsize:
        return None
    import resource

    return lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))


def run_case(case: Case, ws: Path) -> tuple[int, str, dict]:
    if case.needs == "no-torch":
        import importlib.util

        if importlib.util.find_spec("torch") is not None:
            pytest.skip("PyTorch is installed: the case is what a machine without it says")
    res = Resolver(ws)
    info: dict = {}
    try:
        cmd = res.expand(case.cmd)
        argv = _unprivileged([sys.executable, "-m", "rspu", *_argv(cmd)])
        env = dict(os.environ, PYTHONUNBUFFERED="1",
                   PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        before = _snapshot(ws)
        links = _symlinks(ws)
        t0 = time.monotonic()
        if not (case.until or case.sig):
            r = subprocess.run(argv, capture_output=True, text=True, timeout=case.timeout,
                               env=env, cwd=ws, preexec_fn=_limit(case.fsize))
            out = r.stdout + r.stderr
            rc = r.returncode
        else:
            rc, out = _run_live(case, argv, env, ws, t0, info)
        info["seconds"] = round(time.monotonic() - t0, 2)
        after = _snapshot(ws)
        info["changed"] = sorted(k for k in before if after.get(k) != before[k]
                                 and not (case.changes and re.search(case.changes, k)))
        info["specials"] = res.specials_changed() + [
            f"{k}: no longer a symbolic link" for k in sorted(links - _symlinks(ws))]
        info["temporaries"] = sorted(k for k in after if re.search(r"\.tmp-\d+$|\.rspu-write-test-",
                                                                   k))
        info["then"] = res.expand(case.then) if case.then else ""
        info["mode"] = res.expand(case.mode) if case.mode else ""
        return rc, out, info
    finally:
        res.close()
        ro = ws / "ro"
        if ro.exists():
            ro.chmod(0o755)


def _run_live(case: Case, argv: list[str], env: dict, ws: Path, t0: float,
              info: dict) -> tuple[int, str]:
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, cwd=ws, start_new_session=True, bufsize=1)
    out = ""
    sent = False
    sig_name, _, whom = case.sig.partition("@")
    line, _, extra = case.at.partition("+")
    deadline = t0 + case.timeout
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            r, _, _ = select.select([proc.stdout], [], [], 0.02)
            if r:
                chunk = proc.stdout.readline()
                out += chunk
            now = time.monotonic() - t0
            if case.sig and not sent:
                due = False
                if case.at == "handlers":
                    due = _handlers_set(proc.pid)
                elif re.fullmatch(r"[\d.]+", case.at):  # and the handlers are set: before,
                    # the interpreter is still starting (not ours; measured in signal_at_s)
                    due = now >= float(case.at) and _handlers_set(proc.pid)
                elif line in out:
                    info.setdefault("line_at", now)
                    due = now >= info["line_at"] + float(extra or 0)
                if due:
                    info["signal_at_s"] = round(now, 3)
                    info["handlers_set"] = _handlers_set(proc.pid)
                    s = getattr(signal, f"SIG{sig_name}")
                    (os.killpg if whom == "group" else os.kill)(proc.pid, s)
                    sent = True
            if case.until and not sent and re.search(case.says, out):
                proc.send_signal(signal.SIGTERM)
                sent = True
        if proc.poll() is None and not sent:
            proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=20)
        return proc.returncode, out + rest
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


FORBIDDEN = [(r"Traceback \(most recent call last\)", "a traceback"),
             (r"leaked shared_memory", "leaked shared memory"),
             (r"restarting the worker|worker process (exited|died)", "a worker crash logged")]
RESULTS: dict[str, list] = {}
SIGNALS: list[dict] = []


def _params():
    """Each case as a test: ``service`` (it runs rspu), ``rtsp`` too when it needs the server."""
    for i, c in enumerate(CASES):
        server = re.search(r"\{rtsp:(?!refused|nohost)", c.cmd)
        marks = [pytest.mark.service] + ([pytest.mark.rtsp] if server else [])
        yield pytest.param(c, marks=marks, id=f"r{c.rule}-{i:02d}-{c.cmd.split()[0]}")


@pytest.mark.parametrize("case", list(_params()))
def test_bad_input(case: Case, workspace: Path, tmp_path: Path) -> None:
    ws = tmp_path / "ws"
    shutil.copytree(workspace, ws, symlinks=True)
    rc, out, info = run_case(case, ws)
    _record(case, rc, out, info)
    where = f"\n$ rspu {case.cmd}\n{out[-3000:]}"
    assert rc == case.rc, f"exit {rc}, expected {case.rc}{where}"
    assert re.search(case.says, out), f"does not say /{case.says}/{where}"
    for rx, what in FORBIDDEN:
        assert not re.search(rx, out), f"{what}{where}"
    assert PASSWORD not in out, f"the camera password was printed{where}"
    assert not info["changed"], f"files changed by a failed or refused run: {info['changed']}{where}"
    assert not info["temporaries"], f"temporary files left: {info['temporaries']}{where}"
    assert not info["specials"], f"special files replaced: {info['specials']}{where}"
    if case.absent:
        m = re.search(case.absent, out)
        assert not m, f"says /{case.absent}/: {m.group(0)!r}{where}"
    if info["then"]:
        assert Path(info["then"]).is_file(), f"{info['then']} was not written{where}"
    if info["mode"]:
        umask = os.umask(0)
        os.umask(umask)
        got = stat.S_IMODE(Path(info["mode"]).stat().st_mode)
        assert got == 0o666 & ~umask, f"{info['mode']}: mode {got:o}, not {0o666 & ~umask:o}{where}"


def _record(case: Case, rc: int, out: str, info: dict) -> None:
    """The README's "bad input" row: cases per rule and how each class answered."""
    RESULTS.setdefault(case.rule, []).append(rc == case.rc and bool(re.search(case.says, out)))
    if case.sig and "signal_at_s" in info:
        SIGNALS.append({"sig": case.sig, "at": case.at, "sent_at_s": info["signal_at_s"],
                        "rc": rc})
    write_reliability("badinput", {"cases": len(CASES), "signals": SIGNALS,
                                   "by_rule": {r: {"tried": len(v), "answered": sum(v)}
                                               for r, v in sorted(RESULTS.items())}}, merge=False)


@pytest.mark.unit
def test_table_is_the_readme_count() -> None:
    """Every rule of the issue has cases (a rule without is untested)."""
    rules = {c.rule for c in CASES}
    assert {"1", "2", "3", "4", "5", "6", "7", "8", "9"} <= rules, rules
    ids = [c.cmd for c in CASES if not c.sig]
    assert len(ids) == len(set(ids)), "a case listed twice"


# --------------------------------------------------------------------------- the rules, in-process
@pytest.mark.unit
def test_atomic_writes_keep_modes_links_and_special_files(tmp_path):
    """The one writer: a replaced file keeps its mode, a new one gets the umask's, a symbolic
    link is followed (and stays a link), a FIFO is written in place, a socket is refused."""
    from rspu.io.atomic import AtomicFile, WriteError, write_bytes_atomic

    umask = os.umask(0)
    os.umask(umask)
    p = tmp_path / "site.toml"
    write_bytes_atomic(p, b"a")
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask
    p.chmod(0o640)
    write_bytes_atomic(p, b"b")
    assert stat.S_IMODE(p.stat().st_mode) == 0o640 and p.read_bytes() == b"b"
    link = tmp_path / "current.toml"
    link.symlink_to(p.name)
    with AtomicFile(link) as f:
        f.write(b"c")
    assert link.is_symlink() and p.read_bytes() == b"c"
    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    fd = os.open(fifo, os.O_RDWR | os.O_NONBLOCK)
    try:
        write_bytes_atomic(fifo, b"to the reader")
        assert os.read(fd, 100) == b"to the reader" and stat.S_ISFIFO(os.lstat(fifo).st_mode)
    finally:
        os.close(fd)
    so = socket.socket(socket.AF_UNIX)
    import tempfile

    d = tempfile.mkdtemp(prefix="rspu-s")
    try:
        so.bind(f"{d}/s")
        with pytest.raises(WriteError, match="is a socket"):
            write_bytes_atomic(f"{d}/s", b"x")
        assert stat.S_ISSOCK(os.lstat(f"{d}/s").st_mode)
    finally:
        so.close()
        shutil.rmtree(d)
    assert not [q for q in tmp_path.iterdir() if ".tmp-" in q.name]


@pytest.mark.unit
def test_frame_rate_disagreement_is_a_status_problem_and_overrun_a_warning():
    """[source] fps against the reported rate (10 % tolerance; implausible reports ignored); in
    the health JSON a disagreement is a problem (not healthy), a p99 over 90 ms a warning."""
    from rspu.io.rate import rate_problem
    from rspu.service.health import Health, WorkerView
    from rspu.service.metrics import Metrics
    from rspu.service.source import SourceStats

    assert rate_problem(10.0, 10.9) == "" and rate_problem(90000.0, 10.0) == ""
    assert rate_problem(None, 10.0) == "" and "5x" in rate_problem(10.0, 2.0)
    h = Health("bi", "v.mp4", Metrics())
    ready = WorkerView("ready", 0, 1, "")
    st = h.status(SourceStats(state="up"), ready)
    assert st["healthy"] and st["warnings"] == []
    bad = h.status(SourceStats(state="up", rate_problem=rate_problem(10.0, 2.0, "the file")),
                   ready)
    assert not bad["healthy"] and bad["problems"][0].startswith("source rate: the file reports")
    for _ in range(100):
        h.published(0.308, 3)
    h.refresh(None, ready)
    over = h.status(SourceStats(state="up"), ready)
    assert over["healthy"] and over["warnings"] == ["latency p99 308 ms over the 90 ms budget"]


@pytest.mark.unit
def test_newcomer_docs_say_what_the_code_does():
    """The README's eval synopsis (--tracks optional, --first-seq), its training section (the
    CPU build's command), the [train] extra without torch, the example config on loopback."""
    readme = (ROOT / "README.md").read_text()
    assert "`rspu eval --gt DIR [--tracks T] [--masks DIR] [--first-seq N]" in readme
    assert "### Training the detector" in readme and "    pip install torch==2.13.0\n" in readme
    extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]["train"]
    assert not [r for r in extra if r.lower().startswith("torch")], extra
    ex = tomllib.loads((ROOT / "configs" / "site.example.toml").read_text())
    assert ex["zenoh"]["listen"] == config.Config().zenoh.listen == ["tcp/127.0.0.1:7447"]
    from rspu.cmd.train import TORCH_INSTALL

    assert TORCH_INSTALL == "pip install torch==2.13.0"
