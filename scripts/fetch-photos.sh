#!/usr/bin/env bash
# Fetches real photographs for the real-photo tests of the ImageNet bridge (tests/imagenet_bridge.rs) from
# PyPI's `scikit-image==0.25.2` wheel (the images are public domain or CC0, as `skimage/data/_fetchers.py`
# says of each; that file is kept beside them) into DIR (default $LERNR_PHOTOS, else
# ~/.cache/lernr/photos; outside git). Only the photographs of things are kept: the four that ../shared
# fixtures also hold (astronaut, chelsea, coffee, rocket) and camera, motorcycle_left, motorcycle_right,
# clock_motion, coins, moon. Needs python3 with pip.
set -euo pipefail
cd "$(dirname "$0")/.."
dest=${1:-${LERNR_PHOTOS:-${XDG_CACHE_HOME:-$HOME/.cache}/lernr/photos}}
photos="astronaut.png chelsea.png coffee.png rocket.jpg camera.png motorcycle_left.png motorcycle_right.png clock_motion.png coins.png moon.png"
if [ -f "$dest/.complete" ]; then
  echo "photographs already in $dest"
  exit 0
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python3 -m pip download --no-deps --quiet --only-binary=:all: --python-version 3.12 \
  --platform manylinux2014_x86_64 -d "$work" scikit-image==0.25.2
mkdir -p "$dest"
python3 - "$work" "$dest" $photos <<'PY'
import pathlib, sys, zipfile
work, dest, photos = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2]), sys.argv[3:]
wheel = next(work.glob("scikit_image-*.whl"))
with zipfile.ZipFile(wheel) as z:
    for name in photos + ["_fetchers.py"]:
        (dest / name).write_bytes(z.read(f"skimage/data/{name}"))
PY
touch "$dest/.complete"
echo "photographs in $dest ($(du -sh "$dest" | cut -f1))"
