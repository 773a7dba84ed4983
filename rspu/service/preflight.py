"""What a config names on disk, checked by ``rspu check-config`` and before ``rspu run`` starts.

Why: a config that check-config accepts must run. Its keys' bounds and the rules between them
are checked by ``rspu.config``; these are the files it names, which only exist on the machine:
``[zenoh] config_file`` (``/nonexistent/z.json5`` passed check-config and failed ``run``: the
file was opened only by the session), ``[output] preview_path`` (a missing directory failed
every second), the background it starts from and the ROI mask (an image of another size), the
live view's TLS files.
Each problem is a ConfigError naming the key, the path and the reason.
"""

from __future__ import annotations

import os
import re

from ..config import Config, ConfigError
from ..io.outputs import OutputPlan


def zenoh_file_problem(path: str) -> str:
    """Why Zenoh cannot use the config file ``path`` ("" if it can): read and parsed here, as the
    session would."""
    import zenoh

    if not os.path.exists(path):
        return "file not found"
    if os.path.isdir(path):
        return "is a directory, not a Zenoh config file"
    try:
        zenoh.Config.from_file(path)
    except Exception as e:  # noqa: BLE001 - zenoh.ZError: not JSON5, unknown keys, unreadable
        text = re.sub(r"\s+at /\S+\.rs:\d+\.?\s*$", "", str(e)).strip()
        where = re.search(r"-->\s*(\d+):(\d+)", text)
        what = re.search(r"^\s*=\s*(.+)$", text, re.M)
        if where and what:  # a JSON5 syntax error drawn over five lines: one line here
            text = f"line {where.group(1)}, column {where.group(2)}: {what.group(1).strip()}"
        return f"Zenoh cannot use it: {' '.join(text.split())}"
    return ""


def _image_size_problem(path: str, width: int, height: int) -> str:
    from ..io.images import read_image

    img = read_image(path)
    if img is None:
        return "not an image OpenCV can read"
    if img.shape[:2] != (height, width):
        return (f"{img.shape[1]}x{img.shape[0]}, but the camera ([camera] width/height) is "
                f"{width}x{height}")
    return ""


def check(cfg: Config, file: str | None, *, state_dir: str = "") -> None:
    """ConfigError (or OutputError for a path it writes; both exit 2) for the first file ``cfg``
    names that the unit could not use."""
    zf = cfg.zenoh.config_file
    if zf:
        why = zenoh_file_problem(zf)
        if why:
            raise ConfigError("zenoh.config_file", f"{zf!r}: {why}", file)
    if cfg.view.enabled and cfg.view.tls_certificate:  # the page's HTTPS: loaded as at start
        import ssl

        from .view.auth import tls_context

        try:
            tls_context(cfg.view)
        except (OSError, ssl.SSLError, ValueError) as e:
            raise ConfigError("view.tls_certificate", f"cannot load the TLS files "
                              f"(tls_certificate, tls_private_key, tls_client_ca): {e}",
                              file) from None
    cam = cfg.camera
    bg = cfg.background.image
    if bg and os.path.exists(bg):  # a missing one means bootstrapping (the service's own save)
        why = _image_size_problem(bg, cam.width, cam.height)
        if why:
            raise ConfigError("background.image", f"{bg!r}: {why}", file)
    if cfg.roi.png:
        why = ("file not found" if not os.path.exists(cfg.roi.png)
               else _image_size_problem(cfg.roi.png, cam.width, cam.height))
        if why:
            raise ConfigError("roi.png", f"{cfg.roi.png!r}: {why}", file)
    # what the unit writes all day: a preview it cannot write would fail every second (its own
    # background may replace background.image: that is what a saved background is for)
    plan = OutputPlan().read(file, "--config")
    plan.write(cfg.output.preview_path or None, "output.preview_path", image=True)
    save = cfg.background.save_path
    if save and not state_dir and os.path.isdir(os.path.dirname(os.path.abspath(save))):
        plan.write(save, "background.save_path", image=True)  # a missing folder is created
    plan.check()  # OutputError: "output.preview_path PATH: directory ... does not exist"
