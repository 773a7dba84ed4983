#!/bin/sh
# The real-camera measurement: every method on the three msight-state-ellsworth cameras against
# the dev labels (tests/data/msight-state-ellsworth-dev), per camera and overall, drawn frames.
#   tools/real_cameras.sh CONFIG_DIR OUT_DIR [METHOD...]      (methods: learned contour)
# CONFIG_DIR holds nw.toml, se.toml, sw.toml (e.g. the s25 self-calibration's
# configs/msight-state-ellsworth); OUT_DIR gets CAMERA-METHOD.{txt,json} and draw-METHOD/*.png.
# Extra flags for rspu detect go in $DETECT_FLAGS (e.g. "--model runs/x/footprint.onnx").
# Frames: $MSIGHT (default ../shared/data/msight-state-ellsworth). Runs niced: the machine is shared.
set -eu
[ $# -ge 2 ] || { sed -n 2,9p "$0"; exit 2; }
cfg=$1; out=$2; shift 2
methods=${*:-learned contour}
data=${MSIGHT:-../shared/data/msight-state-ellsworth}
labels=$(dirname "$0")/../tests/data/msight-state-ellsworth-dev
mkdir -p "$out"
for m in $methods; do
  for cam in nw se sw; do
    echo "== $cam $m" >&2
    # shellcheck disable=SC2086
    nice -n 10 rspu detect "$data/$cam" --config "$cfg/$cam.toml" --labels "$labels/$cam.json" \
      --method "$m" --draw "$out/draw-$m" --json "$out/$cam-$m.json" ${DETECT_FLAGS:-} \
      | tee "$out/$cam-$m.txt"
  done
  python "$(dirname "$0")/fisheye_table.py" "$m=$out/nw-$m.json" "$out/se-$m.json" \
    "$out/sw-$m.json" | tee "$out/overall-$m.txt"
done
