#!/usr/bin/env python3
"""Writes the seed corpora of lernr's fuzz targets into fuzz/corpus/<target>/ (git ignores it), from real files:
a simulated walk and the maps built from it (lernr's own output), the reference fixtures' images and weights, the
real furniture of every library the fetch scripts bring, and hand-written files of the public dataset layouts
(TUM RGB-D, Replica, ScanNet) in their documented formats. Each seed is laid out as its target's documentation in
src/tasks/fuzz.rs says (files joined by the separator, a leading selector byte where the target has one).

Needs a release build of lernr (LERNR_BIN, default target/release/lernr), the RNR-Map weights
(LERNR_RNR_WEIGHTS), the shared fixtures (LERNR_SHARED, default ../shared), the furniture caches of
scripts/fetch-assets.sh and scripts/fetch-furniture.sh (LERNR_ASSETS) and the ImageNet labels
(models/imagenet-labels). A source that is missing is reported and skipped, unless CI=true, where it is an error.

Run from the repository root: python3 scripts/fuzz-seeds.py
"""

import glob
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import zipfile
import pickle
import io
import types

SEP = b"\n--lernr-fuzz-file--\n"
ROOT = os.getcwd()
CORPUS = os.path.join(ROOT, "fuzz", "corpus")
CI = os.environ.get("CI") == "true"
LERNR = os.environ.get("LERNR_BIN", os.path.join(ROOT, "target", "release", "lernr"))
SHARED = os.environ.get("LERNR_SHARED", os.path.join(ROOT, "..", "shared"))
WEIGHTS = os.environ.get("LERNR_RNR_WEIGHTS", os.path.join(SHARED, "models", "rnr", "autoenc_large.ckpt"))
ASSETS = os.environ.get(
    "LERNR_ASSETS",
    os.path.join(os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "lernr", "sweethome3d"),
)
counts = {}


def missing(what):
    if CI:
        sys.exit(f"fuzz-seeds: {what} is missing (CI=true: every seed source is required)")
    print(f"fuzz-seeds: {what} is missing; its seeds are skipped", file=sys.stderr)


def seed(target, name, data):
    d = os.path.join(CORPUS, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)
    counts[target] = counts.get(target, 0) + 1


def read(path):
    with open(path, "rb") as f:
        return f.read()


def npy_f32(shape, values):
    """A little-endian float32 .npy (version 1.0) of `shape`, C order."""
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (%s), }" % "".join(f"{s}, " for s in shape)
    header = header.encode("latin1")
    pad = 64 - (10 + len(header) + 1) % 64
    header += b" " * pad + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + struct.pack(f"<{len(values)}f", *values)


def safetensors_without(data, drop):
    """A safetensors file with the tensors named in `drop` removed (what an older lernr wrote)."""
    n = struct.unpack("<Q", data[:8])[0]
    header = json.loads(data[8 : 8 + n])
    body = data[8 + n :]
    out_header, out_body = {}, b""
    for name, info in header.items():
        if name == "__metadata__":
            out_header[name] = info
            continue
        if name in drop:
            continue
        a, b = info["data_offsets"]
        chunk = body[a:b]
        info = dict(info, data_offsets=[len(out_body), len(out_body) + len(chunk)])
        out_header[name] = info
        out_body += chunk
    text = json.dumps(out_header).encode()
    text += b" " * ((8 - len(text) % 8) % 8)
    return struct.pack("<Q", len(text)) + text + out_body


def tiny_torch_checkpoint(nested):
    """A PyTorch zip checkpoint (the format torch.save writes, as the RNR-Map checkpoints are) of two small float
    tensors, made without torch: the pickle names torch's rebuild function and storage class, and the storages are
    the archive's data/ records."""
    torch = types.ModuleType("torch")
    utils = types.ModuleType("torch._utils")

    def _rebuild_tensor_v2(*args):
        raise RuntimeError("never called")

    class FloatStorage:
        pass

    _rebuild_tensor_v2.__module__ = "torch._utils"
    _rebuild_tensor_v2.__qualname__ = "_rebuild_tensor_v2"
    FloatStorage.__module__ = "torch"
    FloatStorage.__qualname__ = "FloatStorage"
    utils._rebuild_tensor_v2 = _rebuild_tensor_v2
    torch.FloatStorage = FloatStorage
    torch._utils = utils
    saved = {k: sys.modules.get(k) for k in ("torch", "torch._utils")}
    sys.modules["torch"], sys.modules["torch._utils"] = torch, utils
    try:
        class Tensor:
            def __init__(self, key, shape):
                self.key, self.shape = key, shape

            def __reduce__(self):
                stride = (self.shape[1], 1) if len(self.shape) == 2 else (1,)
                import collections
                return (_rebuild_tensor_v2, (StorageRef(self.key, self.shape), 0, self.shape, stride, False,
                                             collections.OrderedDict()))

        class StorageRef:
            def __init__(self, key, shape):
                self.key, self.numel = key, 1
                for s in shape:
                    self.numel *= s

        class Pickler(pickle.Pickler):
            def persistent_id(self, obj):
                if isinstance(obj, StorageRef):
                    return ("storage", FloatStorage, obj.key, "cpu", obj.numel)
                return None

        tensors = {"conv.weight": Tensor("0", (2, 3)), "conv.bias": Tensor("1", (2,))}
        obj = {"state_dict": tensors, "epoch": 3} if nested else tensors
        buf = io.BytesIO()
        Pickler(buf, protocol=2).dump(obj)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as z:
        z.writestr("archive/data.pkl", buf.getvalue())
        z.writestr("archive/data/0", struct.pack("<6f", *[0.5 * i for i in range(6)]))
        z.writestr("archive/data/1", struct.pack("<2f", 1.0, -1.0))
        z.writestr("archive/version", b"3\n")
    return out.getvalue()


def run(*args):
    subprocess.run([LERNR, *args], check=True, stdout=subprocess.DEVNULL)


def sim_and_maps(work):
    """A short simulated walk (32-px frames) and the maps lernr builds from it, with and without VL channels."""
    if not os.access(LERNR, os.X_OK):
        return missing(f"the lernr binary {LERNR} (cargo build --release)")
    if not os.path.isfile(WEIGHTS):
        return missing(f"the RNR-Map weights {WEIGHTS}")
    traj = os.path.join(work, "traj")
    run("sim", "--seed", "3", "--frames", "3", "--size", "32", "-o", traj)
    env_w = ["--weights", WEIGHTS]
    maps = {}
    for name, extra in [("plain", ["--no-vl", "--grid-size", "16"]), ("vl", ["--grid-size", "8"])]:
        out = os.path.join(work, f"{name}.lernr")
        try:
            run("build", traj, "-o", out, *env_w, *extra)
        except subprocess.CalledProcessError:
            if name == "vl":
                missing("the household VL model (scripts/fetch-minilm.sh, scripts/fetch-efficientnet.sh)")
                continue
            raise
        maps[name] = read(out)
    for name, data in maps.items():
        seed("map_file", f"{name}.lernr", data)
        seed("map_file", f"{name}-before-obstacle-bands.lernr",
             safetensors_without(data, {"nav_obstacle_top", "nav_obstacle_bottom"}))
    # Frames: the walk's trajectory.json pointing at the two segment files, with its real PNGs.
    tj = json.loads(read(os.path.join(traj, "trajectory.json")))
    frames = tj["frames"][:2]
    rgb = read(os.path.join(traj, frames[0]["rgb"]))
    depth = read(os.path.join(traj, frames[0]["depth"]))
    for kind, (a_name, b_name) in {"png": ("a.png", "b.png"), "npy": ("a.npy", "b.npy"),
                                   "jpg": ("a.jpg", "b.png")}.items():
        t = dict(tj, frames=[dict(f, rgb=a_name, depth=b_name) for f in frames])
        for f in t["frames"]:
            f.pop("instance", None)
        if kind == "npy":
            w, h = tj["intrinsics"]["width"], tj["intrinsics"]["height"]
            a = npy_f32((h, w, 3), [((i * 7) % 255) / 255.0 for i in range(h * w * 3)])
            b = npy_f32((h, w), [1.0 + (i % 5) * 0.25 for i in range(h * w)])
        elif kind == "jpg":
            jpgs = glob.glob(os.path.join(SHARED, "fixtures", "images", "*.jpg"))
            a = read(jpgs[0]) if jpgs else rgb
            b = depth
        else:
            a, b = rgb, depth
        seed("frames", f"sim-{kind}", json.dumps(t, indent=1).encode() + SEP + a + SEP + b)
    inst = frames[0].get("instance")
    if inst:
        seed("frames", "sim-instance", json.dumps(tj).encode() + SEP + rgb + SEP + read(os.path.join(traj, inst)))


def imported_tum(work, texts):
    """The TUM seed through `lernr import`: a recording converted into lernr's own trajectory format."""
    if not os.access(LERNR, os.X_OK):
        return
    src = os.path.join(work, "rgbd_dataset_freiburg1_xyz")
    for name, text in zip(["rgb.txt", "depth.txt", "groundtruth.txt"], texts):
        os.makedirs(src, exist_ok=True)
        with open(os.path.join(src, name), "w") as f:
            f.write(text)
    rgb_png, depth_png = tiny_pngs()
    for n in range(3):
        for sub, data in (("rgb", rgb_png), ("depth", depth_png)):
            os.makedirs(os.path.join(src, sub), exist_ok=True)
            with open(os.path.join(src, sub, f"{n}.png"), "wb") as f:
                f.write(data)
    out = os.path.join(work, "imported")
    run("import", "tum", src, "-o", out, "--up=-y", "--intrinsics", "2,2,1.5,1")
    tj = json.loads(read(os.path.join(out, "trajectory.json")))
    f0 = tj["frames"][0]
    a, b = read(os.path.join(out, f0["rgb"])), read(os.path.join(out, f0["depth"]))
    for f in tj["frames"]:
        f["rgb"], f["depth"] = "a.png", "b.png"
    seed("frames", "imported-tum", json.dumps(tj, indent=1).encode() + SEP + a + SEP + b)


def png(width, height, rows, bit_depth, colour_type):
    """A PNG of raw rows (no filter) from Python's standard library."""
    import zlib

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)

    raw = b"".join(b"\x00" + r for r in rows)
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


def tiny_pngs():
    """A 4 x 3 8-bit RGB PNG and a 16-bit depth PNG (millimetres), as the dataset target's fixed images."""
    rgb = png(4, 3, [b"".join(bytes([x * 60, y * 80, 7]) for x in range(4)) for y in range(3)], 8, 2)
    depth = png(4, 3, [b"".join(struct.pack(">H", 5000 + x + y) for x in range(4)) for y in range(3)], 16, 0)
    return rgb, depth


def datasets(work):
    """The three public layouts, written as their documentation and the public recordings have them."""
    tum_rgb = "# color images\n# file: 'rgbd_dataset_freiburg1_xyz.bag'\n# timestamp filename\n" + "".join(
        f"1305031102.{175304 + 33333 * n} rgb/{n}.png\n" for n in range(3))
    tum_depth = "# depth maps\n# timestamp filename\n" + "".join(
        f"1305031102.{160407 + 33333 * n} depth/{n}.png\n" for n in range(3))
    tum_gt = "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n" + "".join(
        f"1305031102.{170000 + 16000 * n} 1.3{n} 0.62 1.61 0.66 0.61 -0.29 -0.32\n" for n in range(7))
    seed("datasets", "tum", b"\x00" + SEP.join(s.encode() for s in (tum_rgb, tum_depth, tum_gt)))
    imported_tum(work, (tum_rgb, tum_depth, tum_gt))
    rows = []
    for n in range(3):
        m = [1, 0, 0, 0.1 * n, 0, 1, 0, 0, 0, 0, 1, 0.05 * n, 0, 0, 0, 1]
        rows.append(" ".join(f"{v:.18e}" for v in m))
    cam = {"camera": {"w": 4, "h": 3, "fx": 2.0, "fy": 2.0, "cx": 1.5, "cy": 1.0, "scale": 6553.5}}
    seed("datasets", "replica", b"\x01" + ("\n".join(rows) + "\n").encode() + SEP + json.dumps(cam).encode())
    pose = "1 0 0 0.5\n0 1 0 0.25\n0 0 1 1.5\n0 0 0 1\n"
    k = "2 0 1.5 0\n0 2 1 0\n0 0 1 0\n0 0 0 1\n"
    seed("datasets", "scannet", b"\x02" + SEP.join(s.encode() for s in (pose, pose.replace("0.5", "0.7"), k, k)))
    seed("datasets", "scannet-lost-tracking", b"\x02" + SEP.join(s.encode() for s in ("-inf -inf -inf -inf\n" * 4, pose, k)))


def checkpoints(work):
    seed("checkpoint", "torch-state-dict.pt", b"\x01" + tiny_torch_checkpoint(True))
    seed("checkpoint", "torch-flat.pt", b"\x01" + tiny_torch_checkpoint(False))
    if os.access(LERNR, os.X_OK):
        # The same checkpoint through `lernr convert`.
        pt, st = os.path.join(work, "tiny.pt"), os.path.join(work, "tiny.safetensors")
        with open(pt, "wb") as f:
            f.write(tiny_torch_checkpoint(True))
        run("convert", pt, "-o", st)
        seed("checkpoint", "converted.safetensors", b"\x00" + read(st))
    small = os.path.join(SHARED, "fixtures", "rnr", "small.safetensors")
    loc = glob.glob(os.path.join(ROOT, "models", "locator", "*.safetensors"))
    for path in [small] + loc:
        if os.path.isfile(path) and os.path.getsize(path) < 2_000_000:
            seed("checkpoint", os.path.basename(path), b"\x00" + read(path))


def furniture():
    base = os.path.join(ASSETS, "furniture")
    if not os.path.isdir(base):
        return missing(f"the Sweet Home 3D furniture ({base}: scripts/fetch-assets.sh)")
    objs = sorted(glob.glob(os.path.join(base, "**", "*.obj"), recursive=True), key=os.path.getsize)
    picked = 0
    for obj in objs:
        d = os.path.dirname(obj)
        mtls = glob.glob(os.path.join(d, "*.mtl"))
        texs = [p for p in glob.glob(os.path.join(d, "*")) if p.lower().endswith((".png", ".jpg"))
                and os.path.getsize(p) < 60_000]
        if not mtls or not texs or os.path.getsize(obj) > 30_000:
            continue
        text = read(obj)
        lines = [l for l in text.split(b"\n") if not l.startswith(b"mtllib")]
        mtl = read(mtls[0])
        tex_name = os.path.basename(texs[0]).encode()
        mtl = b"\n".join(l if not l.strip().startswith(b"map_Kd") else b"map_Kd tex.png" for l in mtl.split(b"\n"))
        seed("furniture", f"sh3d-{os.path.basename(obj)}", b"\x00" + b"mtllib model.mtl\n" + b"\n".join(lines)
             + SEP + mtl + SEP + read(texs[0]))
        picked += 1
        if picked == 3:
            break
    props = sorted(glob.glob(os.path.join(base, "*", "PluginFurnitureCatalog.properties")))
    if props:
        text = read(props[0]).split(b"\n")
        head = b"\n".join(text[:80])
        seed("furniture", "catalogue", b"\x04" + head + SEP + b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n" + SEP)
        seed("text", "properties", b"\x03" + head)
    extra = os.path.join(ASSETS, "extra")
    glbs = sorted(glob.glob(os.path.join(extra, "almond", "**", "*.glb"), recursive=True), key=os.path.getsize)
    if glbs:
        seed("furniture", "almond.glb", b"\x01" + read(glbs[0]))
    else:
        missing("the Almond library (scripts/fetch-furniture.sh)")
    hd = os.path.join(extra, "homedecor")
    hobjs = sorted(glob.glob(os.path.join(hd, "**", "*.obj"), recursive=True), key=os.path.getsize)
    pngs = sorted(glob.glob(os.path.join(hd, "**", "*.png"), recursive=True), key=os.path.getsize)
    if hobjs and pngs:
        for obj in hobjs[:2] + [o for o in hobjs if os.path.getsize(o) < 20_000][-1:]:
            seed("furniture", f"homedecor-{os.path.basename(obj)}", b"\x03" + read(obj) + SEP + read(pngs[len(pngs) // 2]) + SEP + b"\x01")
        luas = sorted(glob.glob(os.path.join(hd, "**", "*.lua"), recursive=True), key=os.path.getsize)
        for lua in [l for l in luas if os.path.getsize(l) < 12_000][-4:]:
            seed("text", f"lua-{os.path.basename(os.path.dirname(lua))}-{os.path.basename(lua)}", b"\x04" + read(lua))
    else:
        missing("the homedecor modpack (scripts/fetch-furniture.sh)")
    md2s = sorted(glob.glob(os.path.join(extra, "ufoai", "**", "*.md2"), recursive=True), key=os.path.getsize)
    if md2s:
        for md2 in md2s[:3]:
            d = os.path.dirname(md2)
            skins = [p for p in glob.glob(os.path.join(d, "*")) if p.lower().endswith((".png", ".jpg"))]
            skin = read(skins[0]) if skins and os.path.getsize(skins[0]) < 100_000 else b""
            seed("furniture", f"ufoai-{os.path.basename(md2)}", b"\x02" + read(md2) + SEP + skin)
    else:
        missing("the UFO:AI models (scripts/fetch-furniture.sh)")


def texts():
    for i, answer in enumerate(["sink, bathroom", "1. a couch\n2. the bed", "- toilet; sink and mirror or towel.",
                                "\n\nkitchen, oven, fridge, stove, microwave, sink, table, chair, cup"]):
        seed("text", f"answer-{i}", b"\x00" + answer.encode())
    reply = {"id": "chatcmpl-1", "object": "chat.completion", "model": "gpt-4o-mini",
             "choices": [{"index": 0, "message": {"role": "assistant", "content": "sink, bathroom"},
                          "finish_reason": "stop"}], "usage": {"prompt_tokens": 50, "completion_tokens": 3}}
    seed("text", "reply", b"\x01" + json.dumps(reply).encode())
    seed("text", "pose-map", b"\x02" + b"1.5,-2.25,90")
    seed("text", "pose-matrix", b"\x02" + b"1 0 0 0.5 0 1 0 0 0 0 1 2 0 0 0 1")
    labels = os.path.join(ROOT, "models", "imagenet-labels")
    names = [os.path.join(labels, f) for f in ("imagenet1k_clean_names.json", "imagenet1k_label_to_names.json")]
    if all(os.path.isfile(p) for p in names):
        seed("text", "imagenet-names", b"\x05" + read(names[0]) + SEP + read(names[1]))
    else:
        missing("the ImageNet labels (scripts/fetch-imagenet-labels.sh)")


GGUF_TYPES = {"u8": 0, "i8": 1, "u16": 2, "i16": 3, "u32": 4, "i32": 5, "f32": 6, "bool": 7, "str": 8, "arr": 9,
              "u64": 10, "i64": 11, "f64": 12}
GGUF_FIXED = {0: 1, 1: 1, 2: 2, 3: 2, 4: 4, 5: 4, 6: 4, 7: 1, 10: 8, 11: 8, 12: 8}


def gguf_header_end(data):
    """Where a GGUF v2/v3 file's tensor data starts (the header, metadata and tensor infos before it)."""
    pos = 8
    n_tensors, n_kv = struct.unpack_from("<QQ", data, pos)
    pos += 16

    def string(p):
        n = struct.unpack_from("<Q", data, p)[0]
        return p + 8 + n

    def value(p, t):
        if t in GGUF_FIXED:
            return p + GGUF_FIXED[t]
        if t == 8:
            return string(p)
        item, n = struct.unpack_from("<IQ", data, p)
        p += 12
        if item in GGUF_FIXED:
            return p + n * GGUF_FIXED[item]
        for _ in range(n):
            p = value(p, item)
        return p

    alignment = 32
    for _ in range(n_kv):
        key_end = string(pos)
        key = data[pos + 8:key_end].decode("utf8", "replace")
        t = struct.unpack_from("<I", data, key_end)[0]
        if key == "general.alignment":
            alignment = struct.unpack_from("<I", data, key_end + 4)[0]
        pos = value(key_end + 4, t)
    for _ in range(n_tensors):
        pos = string(pos)
        n_dims = struct.unpack_from("<I", data, pos)[0]
        pos += 4 + 8 * n_dims + 4 + 8
    return (pos + alignment - 1) // alignment * alignment


def tiny_gguf():
    """A GGUF v3 of a llama whose metadata is all there and whose one tensor is an f32 [2, 4]."""
    def s(text):
        b = text.encode()
        return struct.pack("<Q", len(b)) + b

    kv = [("general.architecture", "str", "llama"), ("llama.context_length", "u32", 64),
          ("llama.embedding_length", "u32", 4), ("llama.block_count", "u32", 1),
          ("llama.attention.head_count", "u32", 1), ("llama.attention.head_count_kv", "u32", 1),
          ("llama.rope.dimension_count", "u32", 4), ("llama.attention.layer_norm_rms_epsilon", "f32", 1e-5),
          ("tokenizer.ggml.model", "str", "gpt2")]
    out = b"GGUF" + struct.pack("<IQQ", 3, 1, len(kv) + 2)
    for key, t, v in kv:
        out += s(key) + struct.pack("<I", GGUF_TYPES[t])
        out += s(v) if t == "str" else struct.pack({"u32": "<I", "f32": "<f"}[t], v)
    tokens = ["<|im_end|>", "a", "b", "ab"]
    out += s("tokenizer.ggml.tokens") + struct.pack("<IIQ", 9, 8, len(tokens)) + b"".join(s(t) for t in tokens)
    out += s("tokenizer.ggml.merges") + struct.pack("<IIQ", 9, 8, 1) + s("a b")
    out += s("token_embd.weight") + struct.pack("<IQQIQ", 2, 4, 2, 0, 0)
    out += b"\x00" * ((32 - len(out) % 32) % 32)
    return out + struct.pack("<8f", *[0.1 * i for i in range(8)])


def ggufs():
    seed("gguf", "tiny-llama.gguf", tiny_gguf())
    real = os.path.join(ROOT, "models", "llm", "SmolLM2-135M-Instruct.Q4_1.gguf")
    if not os.path.isfile(real):
        return missing(f"the local LLM {real} (scripts/fetch-llm.sh)")
    with open(real, "rb") as f:
        head = f.read(8 << 20)
    # The start of its header and metadata (up to the first 64 kB: scripts/fuzz.sh caps this target's inputs there).
    end = gguf_header_end(head)
    seed("gguf", "smollm2-header.gguf", head[:min(end, 65536)])


def main():
    shutil.rmtree(CORPUS, ignore_errors=True)
    with tempfile.TemporaryDirectory() as work:
        sim_and_maps(work)
        datasets(work)
        checkpoints(work)
    furniture()
    texts()
    ggufs()
    for target, n in sorted(counts.items()):
        print(f"fuzz-seeds: {target}: {n} seeds")


if __name__ == "__main__":
    main()
