#!/usr/bin/env bash
# End-to-end timing of `lernr import tum` on a synthetic 1,000-frame TUM RGB-D recording (640 × 480 PNG colour,
# 16-bit depth, ground truth at 100 Hz), against `cp -r` of the same folder: the disk-bound reference.
#   scripts/bench-import.sh [FRAMES] [WORK_DIR]       (needs target/release/lernr and python3)
set -euo pipefail
cd "$(dirname "$0")/.."
frames="${1:-1000}"
work="${2:-$(mktemp -d)}"
src="$work/rgbd_dataset_freiburg1_bench"
lernr=target/release/lernr
[ -x "$lernr" ] || { echo "build it first: cargo build --release" >&2; exit 1; }
python3 - "$src" "$frames" <<'PY'
import os, struct, sys, zlib, random
src, n = sys.argv[1], int(sys.argv[2])
os.makedirs(f"{src}/rgb", exist_ok=True); os.makedirs(f"{src}/depth", exist_ok=True)
def png(path, w, h, depth16, rows):
    def chunk(t, d): return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xffffffff)
    ihdr = struct.pack(">IIBBBBB", w, h, 16 if depth16 else 8, 0 if depth16 else 2, 0, 0, 0)
    raw = b"".join(b"\x00" + r for r in rows)
    open(path, "wb").write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
random.seed(0)
w, h = 640, 480
# A textured colour frame and a smooth depth frame, about the sizes of TUM's (≈ 0.5 MB and 0.1–0.2 MB).
rgb_rows = [bytes((x * 3 + y + random.randrange(48)) & 255 for x in range(w * 3)) for y in range(h)]
# The camera 1.3 m above a floor, looking level at a wall 4 m away (fr1's calibration): the floor fills the lower
# rows, so --up auto has one to find.
def depth_m(y):
    return min(4.0, 1.3 * 516.5 / (y - 255.3)) if y > 255.3 + 1 else 4.0
depth_rows = [b"".join(struct.pack(">H", round(5000 * depth_m(y)) + random.randrange(3)) for x in range(w)) for y in range(h)]
png(f"{src}/_rgb.png", w, h, False, rgb_rows); png(f"{src}/_depth.png", w, h, True, depth_rows)
t0 = 1305031102.175304
with open(f"{src}/rgb.txt", "w") as r, open(f"{src}/depth.txt", "w") as d:
    r.write("# color images\n# timestamp filename\n"); d.write("# depth maps\n# timestamp filename\n")
    for i in range(n):
        t = t0 + i / 30
        open(f"{src}/rgb/{t:.6f}.png", "wb").write(open(f"{src}/_rgb.png", "rb").read())
        open(f"{src}/depth/{t + 0.004:.6f}.png", "wb").write(open(f"{src}/_depth.png", "rb").read())
        r.write(f"{t:.6f} rgb/{t:.6f}.png\n"); d.write(f"{t + 0.004:.6f} depth/{t + 0.004:.6f}.png\n")
with open(f"{src}/groundtruth.txt", "w") as g:
    g.write("# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n")
    k = 0
    while t0 - 0.05 + k * 0.01 < t0 + n / 30 + 0.05:
        t = t0 - 0.05 + k * 0.01
        # z-up world; the OpenCV camera looks along +x, its y (down) along -z: q = (qx qy qz qw).
        g.write(f"{t:.4f} {0.001 * k:.4f} 0.0 1.3 -0.5 0.5 -0.5 0.5\n"); k += 1
os.remove(f"{src}/_rgb.png"); os.remove(f"{src}/_depth.png")
PY
du -sh "$src"
sync
echo "cp -r (the disk-bound reference):"
/usr/bin/time -f "  %e s" cp -r "$src" "$work/copy"
rm -rf "$work/copy"; sync
echo "lernr import tum --up +z:"
/usr/bin/time -f "  %e s" "$lernr" import tum "$src" -o "$work/imported" --up +z | sed 's/^/  /'
rm -rf "$work/imported"; sync
echo "lernr import tum (default --up auto: the floor in the first 10 frames):"
/usr/bin/time -f "  %e s" "$lernr" import tum "$src" -o "$work/imported" | sed 's/^/  /'
bytes=$(du -sb "$src" | cut -f1)
echo "  source: $bytes bytes in $frames frames"
lscpu | grep -E "Model name" | sed 's/^/  /'
rm -rf "$work/imported"
