#!/usr/bin/env bash
# Fetches the Sweet Home 3D furniture libraries and default textures from Debian into a cache folder
# (outside git) for `lernr sim`:
#   apt-get download sweethome3d-furniture sweethome3d   (no install; dpkg-deb -x unpacks them)
# Layout written (what `lernr sim --assets DIR` reads):
#   DIR/furniture/<Library>/PluginFurnitureCatalog.properties + models   (the five .sh3f zips, unpacked)
#   DIR/sweethome3d/com/eteks/sweethome3d/io/...                          (catalogues + textures from the jar)
# DIR: first argument, else $LERNR_ASSETS, else ${XDG_CACHE_HOME:-~/.cache}/lernr/sweethome3d.
# Licences: the furniture is CC0 / CC-BY 3.0 (creator and licence kept per model in every scene.json);
# the jar's textures are GPL-2+ / CC-BY 3.0 by eTeks.
set -euo pipefail
dest=${1:-${LERNR_ASSETS:-${XDG_CACHE_HOME:-$HOME/.cache}/lernr/sweethome3d}}
if [ -f "$dest/.complete" ]; then
  echo "assets already in $dest"
  exit 0
fi
command -v apt-get >/dev/null || { echo "apt-get not found: this script needs a Debian-based system" >&2; exit 1; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cd "$work"
if ! apt-get download sweethome3d-furniture sweethome3d >/dev/null 2>&1; then
  echo "==> apt-get download failed; running apt-get update once and retrying"
  apt-get update -qq >/dev/null 2>&1 || true
  apt-get download sweethome3d-furniture sweethome3d
fi
for deb in sweethome3d-furniture_*.deb sweethome3d_*.deb; do
  dpkg-deb -x "$deb" root
done
mkdir -p "$dest/furniture" "$dest/sweethome3d"
# Unzip with Python's zipfile (always present with python3; `unzip` may not be).
python3 - "$work/root/usr/share/sweethome3d" "$dest" <<'PY'
import sys, zipfile, pathlib
src, dest = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
for lib in sorted((src / "furniture").glob("*.sh3f")):
    out = dest / "furniture" / lib.stem
    with zipfile.ZipFile(lib) as z:
        z.extractall(out)
    print(f"  {lib.stem}: {sum(1 for n in zipfile.ZipFile(lib).namelist() if n.lower().endswith('.obj'))} models")
with zipfile.ZipFile(src / "sweethome3d.jar") as z:
    names = [n for n in z.namelist() if n.startswith("com/eteks/sweethome3d/io/")
             and (n.endswith(".properties") or "/textures/" in n or n.endswith((".obj", ".mtl")) or "/resources/" in n)]
    z.extractall(dest / "sweethome3d", names)
    print(f"  default catalogue: {len(names)} files")
PY
cp /dev/null "$dest/.complete"
echo "assets in $dest ($(du -sh "$dest" | cut -f1))"
