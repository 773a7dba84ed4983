#!/bin/sh
# four-scene (+ held-out) bench with this tree: tools/bench4.sh TAG [presets...]
tag=$1; shift
set -- ${@:-default:1 cloudy:2 dusk:3 dense:1}
mkdir -p .bench
for ps in "$@"; do
  p=${ps%:*}; s=${ps#*:}
  PYTHONPATH=$PWD python -m rspu bench --preset $p --seconds 60 --seed $s --methods cascade \
    --json .bench/$tag-$p$s.json > .bench/$tag-$p$s.txt 2>&1
done
