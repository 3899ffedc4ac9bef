#!/usr/bin/env bash
# Fetches the furniture libraries beyond Sweet Home 3D's into the asset folder (outside git), for training data
# only (`lernr train-vl --furniture almond,homedecor,ufoai`, `lernr sim --furniture …`, `lernr classes`):
#   DIR/extra/almond/     PyPI almond-mcp==0.6.0 (wheel): 50 GLB pieces + their .almond.json contracts
#                         (CC BY 4.0, "Almond generated asset library", github.com/liangjunglj-cpu/almond-mcp)
#   DIR/extra/homedecor/  Debian minetest-mod-homedecor: the mods' OBJ models, PNG textures and Lua files that
#                         assign textures to OBJ groups (CC-BY-SA-4.0 / WTFPL per the package's copyright file)
#   DIR/extra/ufoai/      Debian ufoai-data: models/objects/{furniture,bathroom,vegi} from base/0models.pk3
#                         (Quake-2 MD2 + PNG/JPG skins; GPL-2+ or CC-BY-3.0 per file, the copyright file kept)
# Each library's own licence and copyright files are kept beside it. Nothing here is committed.
# DIR: first argument, else $LERNR_ASSETS, else ${XDG_CACHE_HOME:-~/.cache}/lernr/sweethome3d (the folder of
# scripts/fetch-assets.sh).
set -euo pipefail
dest=${1:-${LERNR_ASSETS:-${XDG_CACHE_HOME:-$HOME/.cache}/lernr/sweethome3d}}
extra="$dest/extra"
if [ -f "$extra/.complete" ]; then
  echo "extra furniture already in $extra"
  exit 0
fi
command -v apt-get >/dev/null || { echo "apt-get not found: this script needs a Debian-based system" >&2; exit 1; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cd "$work"
# The wheel declares Python >= 3.12 but is pure data here: download it for 3.12 whatever python3 is.
python3 -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.12 \
  -d "$work/pypi" almond-mcp==0.6.0
if ! apt-get download minetest-mod-homedecor ufoai-data >/dev/null 2>&1; then
  echo "==> apt-get download failed; running apt-get update once and retrying"
  apt-get update -qq >/dev/null 2>&1 || true
  apt-get download minetest-mod-homedecor ufoai-data
fi
dpkg-deb -x minetest-mod-homedecor_*.deb homedecor
dpkg-deb -x ufoai-data_*.deb ufoai
rm -rf "$extra"
mkdir -p "$extra"
python3 - "$work" "$extra" <<'PY'
import pathlib, shutil, sys, zipfile
work, extra = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
# Almond: the GLBs, contracts, README and licence notices.
wheel = next((work / "pypi").glob("almond_mcp-*.whl"))
out = extra / "almond"
with zipfile.ZipFile(wheel) as z:
    prefix = "almond_mcp/data/GeneratedAssetfiles/"
    for name in z.namelist():
        keep = name.startswith(prefix + "models/") or name in (prefix + "README.md", prefix + "manifest.json")
        notice = name.endswith(("licenses/LICENSE", "licenses/THIRD-PARTY-NOTICES.md"))
        if keep or notice:
            target = out / (name[len(prefix):] if keep else pathlib.Path(name).name)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(z.read(name))
print(f"  almond: {len(list((out / 'models').glob('*.glb')))} GLB models")
# Home decor: the modpack as Debian ships it, with its copyright file.
src = work / "homedecor/usr/share/games/minetest/mods/homedecor"
shutil.copytree(src, extra / "homedecor", dirs_exist_ok=True)
shutil.copy(work / "homedecor/usr/share/doc/minetest-mod-homedecor/copyright", extra / "homedecor/COPYRIGHT")
print(f"  homedecor: {len(list((extra / 'homedecor').rglob('*.obj')))} OBJ models")
# UFO:AI: the household object folders of the model pack, with the copyright file.
out = extra / "ufoai"
pk3 = work / "ufoai/usr/share/games/ufoai/base/0models.pk3"
folders = ("models/objects/furniture/", "models/objects/bathroom/", "models/objects/vegi/")
with zipfile.ZipFile(pk3) as z:
    names = [n for n in z.namelist() if n.startswith(folders) and not n.endswith("/")]
    z.extractall(out, names)
shutil.copy(work / "ufoai/usr/share/doc/ufoai-data/copyright", out / "COPYRIGHT")
print(f"  ufoai: {sum(1 for n in names if n.endswith('.md2'))} MD2 models")
PY
cp /dev/null "$extra/.complete"
echo "extra furniture in $extra ($(du -sh "$extra" | cut -f1))"
