#!/usr/bin/env bash
# System packages the test suite needs beyond pip:
#  - a real RTSP server for tests/helpers/rtsp_server.py (GStreamer + gst-rtsp-server, run with Debian's
#    /usr/bin/python3, which is the only interpreter with `gi`),
#  - ffmpeg (libx264) to make H.264 test clips like real cameras send,
#  - prometheus (Debian package) for the metrics scrape test,
#  - systemd (systemd-analyze verify), iproute2 (network namespaces), openssl (test
#    certificates), faketime (wall-clock jump test),
#  - chromium (headless) for the live view's browser test (driven over DevTools, no npm).
# Idempotent and quiet: does nothing when every package is already installed.
set -euo pipefail
export DEBIAN_FRONTEND=noninteractive

PKGS=(
  gir1.2-gst-rtsp-server-1.0
  python3-gi
  python3-gst-1.0
  gstreamer1.0-plugins-base
  gstreamer1.0-plugins-good
  gstreamer1.0-plugins-ugly
  gstreamer1.0-rtsp
  ffmpeg
  prometheus
  systemd
  iproute2
  openssl
  faketime
  chromium
)

missing=()
for p in "${PKGS[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ "${#missing[@]}" -eq 0 ]; then
  echo "system deps: all ${#PKGS[@]} packages already installed"
  exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

echo "system deps: installing ${missing[*]}"
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
# prometheus' postinst may start a service on :9090 where systemd exists; tests run their own.
echo "system deps: done"
