#!/usr/bin/python3
"""A real RTSP server for tests (GStreamer gst-rtsp-server), run with Debian's /usr/bin/python3.

Why: the live source must be tested against a real camera-like server (reconnect after a kill,
stall detection after SIGSTOP), not a mock. Usage:

    /usr/bin/python3 tests/helpers/rtsp_server.py --port 8554 --mount /cam --pattern \
        [--width 320 --height 240 --fps 10] [--user U --password W [--digest]]
    /usr/bin/python3 tests/helpers/rtsp_server.py --port 8554 --mount /cam --file clip.mp4

--pattern: videotestsrc is-live=true ! x264enc tune=zerolatency (key frame every second so a
client joining a shared stream decodes within 1 s). --file: an H.264 mp4 is passed through
(qtdemux ! h264parse ! rtph264pay, no re-encode; the server has no H.264 decoder) and played
ONCE (looping via an RTSPMedia subclass did not work with PyGObject here); for long runs make a
long clip: `ffmpeg -stream_loop 20 -i in.mp4 -c copy long.mp4`, with a short GOP (-g 10) so
clients joining the shared stream decode quickly. Prints "READY rtsp://127.0.0.1:PORT/MOUNT" on stdout when
listening; exits 1 with a message if the port cannot be bound.
"""

from __future__ import annotations

import argparse
import signal
import sys

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402


def pattern_launch(width: int, height: int, fps: int, bitrate_kbps: int) -> str:
    """Live test pattern encoded like a camera: H.264 baseline-ish, 1 s GOP, no B-frames."""
    return (
        f"( videotestsrc is-live=true pattern=ball ! "
        f"video/x-raw,width={width},height={height},framerate={fps}/1,format=I420 ! "
        f"x264enc tune=zerolatency speed-preset=ultrafast key-int-max={fps} bframes=0 "
        f"bitrate={bitrate_kbps} threads=1 ! video/x-h264,profile=baseline ! "
        f"rtph264pay name=pay0 pt=96 config-interval=1 )"
    )


def file_launch(path: str) -> str:
    """Pass an H.264 mp4 through without re-encoding (no decoder needed on the server)."""
    loc = path.replace("\\", "\\\\").replace('"', '\\"')
    return (
        f'( filesrc location="{loc}" ! qtdemux ! h264parse config-interval=-1 ! '
        f"rtph264pay name=pay0 pt=96 config-interval=1 )"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--mount", default="/cam")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--file", help="H.264 mp4 to serve (passed through)")
    src.add_argument("--pattern", action="store_true", help="live test pattern (default)")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--fps", type=int, default=10)
    ap.add_argument("--bitrate", type=int, default=0, help="kbit/s (pattern); default from size")
    ap.add_argument("--user", default="")
    ap.add_argument("--password", default="")
    ap.add_argument("--digest", action="store_true",
                    help="with --user: ask for Digest authentication instead of Basic")
    ap.add_argument("--not-shared", action="store_true", help="one pipeline per client")
    args = ap.parse_args()

    Gst.init(None)
    loop = GLib.MainLoop()
    server = GstRtspServer.RTSPServer()
    server.set_address(args.host)
    server.set_service(str(args.port))

    if args.file:
        factory = GstRtspServer.RTSPMediaFactory()
        factory.set_launch(file_launch(args.file))
    else:
        factory = GstRtspServer.RTSPMediaFactory()
        kbps = args.bitrate or max(200, args.width * args.height * args.fps // 10000)
        factory.set_launch(pattern_launch(args.width, args.height, args.fps, kbps))
    factory.set_shared(not args.not_shared)
    factory.set_suspend_mode(GstRtspServer.RTSPSuspendMode.NONE)
    factory.set_eos_shutdown(False)

    if args.user:
        auth = GstRtspServer.RTSPAuth()
        token = GstRtspServer.RTSPToken()
        token.set_string("media.factory.role", args.user)
        if args.digest:
            gi.require_version("GstRtsp", "1.0")
            from gi.repository import GstRtsp

            auth.set_supported_methods(GstRtsp.RTSPAuthMethod.DIGEST)
            auth.add_digest(args.user, args.password, token)
        else:
            auth.add_basic(GstRtspServer.RTSPAuth.make_basic(args.user, args.password), token)
        server.set_auth(auth)
        perms = GstRtspServer.RTSPPermissions()
        perms.add_role_from_structure(
            Gst.Structure.new_from_string(
                f"{args.user}, media.factory.access=(boolean)true, "
                "media.factory.construct=(boolean)true"
            )
        )
        factory.set_permissions(perms)

    server.get_mount_points().add_factory(args.mount, factory)
    if server.attach(None) == 0:
        print(f"ERROR cannot listen on {args.host}:{args.port}", file=sys.stderr, flush=True)
        return 1

    def _quit(*_a) -> bool:
        loop.quit()
        return False

    GLib.unix_signal_add(GLib.PRIORITY_HIGH, signal.SIGTERM, _quit)
    GLib.unix_signal_add(GLib.PRIORITY_HIGH, signal.SIGINT, _quit)
    print(f"READY rtsp://{args.host}:{args.port}{args.mount}", flush=True)
    loop.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
