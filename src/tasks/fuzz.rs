//! Byte-level entry points into every parser lernr owns, for fuzzing (`fuzz/` drives them with libFuzzer, see
//! `docs/fuzzing.md`) and for the regression tests that replay what the fuzzers found (`tests/fuzz_regressions/`).
//! Not part of the stable API.
//!
//! Each entry takes arbitrary bytes and must return without panicking, hanging or allocating without bound:
//! a parser's error is a normal outcome, a panic is a bug. Inputs that hold several files are split on
//! [`SEPARATOR`]; the seed corpora (`scripts/fuzz-seeds.py`) are real files joined the same way. The files are
//! written to a scratch folder of the process's own under the system's temporary folder.

use std::path::{Path, PathBuf};

use crate::core::datasets::{read_recording, DatasetFormat, ReadOptions};
use crate::core::geometry::pose::PoseArg;
use crate::core::trajectory::{load_instance_png, load_rgbd_files, Trajectory};
use crate::map::file::{map_to_bytes, read_map_bytes};
use crate::models::rnr::checkpoint::load_tensors;
use crate::query::affordance::{parse_answer, reply_content};
use crate::sim::catalog::{parse_properties, read_furniture_catalog, FurnitureEntry};
use crate::sim::mesh::{load_furniture_mesh, TextureCache};
use crate::sim::sources::homedecor::{read_lua_registrations, Tile};
use crate::sim::sources::ModelFormat;
use crate::vl::imagenet::read_imagenet_names;

/// Splits an input that holds several files.
pub const SEPARATOR: &[u8] = b"\n--lernr-fuzz-file--\n";

/// A fuzz entry point: takes any bytes, must return without panicking.
pub type Target = fn(&[u8]);

/// The fuzz targets by name, as `fuzz/fuzz_targets/<name>.rs` and `tests/fuzz_regressions/<name>/` call them.
pub const TARGETS: &[(&str, Target)] = &[
    ("map_file", map_file),
    ("frames", frames),
    ("datasets", datasets),
    ("checkpoint", checkpoint),
    ("furniture", furniture),
    ("text", text),
    ("gguf", gguf),
];

/// `data` cut at every [`SEPARATOR`].
pub fn segments(data: &[u8]) -> Vec<&[u8]> {
    let mut out = Vec::new();
    let mut rest = data;
    while let Some(at) = rest.windows(SEPARATOR.len()).position(|w| w == SEPARATOR) {
        out.push(&rest[..at]);
        rest = &rest[at + SEPARATOR.len()..];
    }
    out.push(rest);
    out
}

/// Joins files into one input (the inverse of [`segments`]).
pub fn join(files: &[&[u8]]) -> Vec<u8> {
    files.join(SEPARATOR)
}

/// An emptied scratch folder `name` of this process's own.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir()
        .join(format!("lernr-fuzz-{}", std::process::id()))
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("the scratch folder can be created");
    dir
}

/// Writes `bytes` to `dir/name`, creating folders.
fn put(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let path = dir.join(name);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).expect("scratch folders can be created");
    }
    std::fs::write(&path, bytes).expect("scratch files can be written");
    path
}

/// A small valid 8-bit RGB PNG and 16-bit depth PNG, for the dataset layouts' image files (encoded once).
fn tiny_images() -> &'static (Vec<u8>, Vec<u8>) {
    static IMAGES: std::sync::OnceLock<(Vec<u8>, Vec<u8>)> = std::sync::OnceLock::new();
    IMAGES.get_or_init(encode_tiny_images)
}

fn encode_tiny_images() -> (Vec<u8>, Vec<u8>) {
    use std::io::Cursor;
    let mut rgb = Vec::new();
    image::RgbImage::from_fn(4, 3, |x, y| image::Rgb([x as u8 * 60, y as u8 * 80, 7]))
        .write_to(&mut Cursor::new(&mut rgb), image::ImageFormat::Png)
        .expect("PNG encodes");
    let mut depth = Vec::new();
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(4, 3, |x, y| {
        image::Luma([1000 + (x + y) as u16])
    })
    .write_to(&mut Cursor::new(&mut depth), image::ImageFormat::Png)
    .expect("PNG encodes");
    (rgb, depth)
}

/// A map file's bytes: read and validated; a map that loads must save, and load again to the same bytes.
pub fn map_file(data: &[u8]) {
    let path = Path::new("fuzz.lernr");
    let Ok(map) = read_map_bytes(path, data) else {
        return;
    };
    let bytes = map_to_bytes(&map, path).expect("a map that loads saves");
    let again = read_map_bytes(path, &bytes).expect("a saved map loads");
    let bytes_again = map_to_bytes(&again, path).expect("a reloaded map saves");
    assert!(bytes == bytes_again, "a saved map reloads to other bytes");
}

/// A trajectory folder: `trajectory.json`, then two files written under several names each (`a.png`,
/// `a.jpg`, `a.npy`; `b.png`, `b.npy`) for the JSON to name. Opens it and loads its first frames (headers,
/// colour, depth), and reads the two files as a `lernr locate` picture with its depth and as an instance image.
pub fn frames(data: &[u8]) {
    let parts = segments(data);
    let dir = scratch("frames");
    put(&dir, "trajectory.json", parts[0]);
    let a = parts.get(1).copied().unwrap_or_default();
    let b = parts.get(2).copied().unwrap_or_default();
    let (a_png, _, _) = (
        put(&dir, "a.png", a),
        put(&dir, "a.jpg", a),
        put(&dir, "a.npy", a),
    );
    let (b_png, b_npy) = (put(&dir, "b.png", b), put(&dir, "b.npy", b));
    if let Ok(trajectory) = Trajectory::open(&dir) {
        for index in 0..trajectory.len().min(3) {
            let _ = trajectory.check_frame_headers(index);
            if let Ok(frame) = trajectory.load_frame(index) {
                frame.validate().expect("a loaded frame is valid");
            }
        }
    }
    for depth in [&b_png, &b_npy] {
        if let Ok(frame) = load_rgbd_files(&a_png, depth, 1000.0) {
            frame
                .validate()
                .expect("a loaded picture and depth are valid");
        }
    }
    let _ = load_instance_png(&b_png);
}

/// A recording of one of the public layouts; the first byte picks it (`tum`, `replica`, `scannet`), the rest is
/// its text files in order (TUM: `rgb.txt`, `depth.txt`, `groundtruth.txt`; Replica: `traj.txt`,
/// `cam_params.json`; ScanNet: `pose/0.txt`, `pose/1.txt`, `intrinsic/intrinsic_depth.txt`,
/// `intrinsic/intrinsic_color.txt`). Valid small images sit where each layout expects them
/// (TUM: `rgb/N.png`, `depth/N.png` for N in 0–2). Reads it and loads the first frames.
pub fn datasets(data: &[u8]) {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let parts = segments(rest);
    let dir = scratch("datasets");
    let (rgb, depth) = tiny_images();
    // The layout's text files (filled from the input, in order), and its colour and depth image of frame n.
    type ImagePaths = fn(usize) -> [String; 2];
    let (format, texts, images, frames): (DatasetFormat, &[&str], ImagePaths, usize) =
        match pick % 3 {
            0 => (
                DatasetFormat::Tum,
                &["rgb.txt", "depth.txt", "groundtruth.txt"],
                |n| [format!("rgb/{n}.png"), format!("depth/{n}.png")],
                3,
            ),
            1 => (
                DatasetFormat::Replica,
                &["traj.txt", "cam_params.json"],
                |n| {
                    [
                        format!("results/frame{n:06}.jpg"),
                        format!("results/depth{n:06}.png"),
                    ]
                },
                3,
            ),
            _ => (
                DatasetFormat::Scannet,
                &[
                    "pose/0.txt",
                    "pose/1.txt",
                    "intrinsic/intrinsic_depth.txt",
                    "intrinsic/intrinsic_color.txt",
                ],
                |n| [format!("color/{n}.jpg"), format!("depth/{n}.png")],
                2,
            ),
        };
    for (name, text) in texts.iter().zip(&parts) {
        put(&dir, name, text);
    }
    for n in 0..frames {
        let [rgb_name, depth_name] = images(n);
        put(&dir, &rgb_name, rgb);
        put(&dir, &depth_name, depth);
    }
    if let Ok((trajectory, _)) = read_recording(format, &dir, &ReadOptions::default()) {
        for index in 0..trajectory.len().min(2) {
            if let Ok(frame) = trajectory.load_frame(index) {
                frame.validate().expect("a loaded frame is valid");
            }
        }
    }
}

/// A weights file: the first byte picks how it is named (even: `.safetensors`, odd: a PyTorch `.pt`
/// checkpoint), the rest is the file.
pub fn checkpoint(data: &[u8]) {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let dir = scratch("checkpoint");
    let name = if pick % 2 == 0 {
        "w.safetensors"
    } else {
        "w.pt"
    };
    let _ = load_tensors(&put(&dir, name, rest));
}

/// A furniture piece: the first byte picks the reader (0: Sweet Home 3D OBJ + MTL + texture; 1: GLB; 2: MD2 +
/// skin; 3: Minetest OBJ + a tile texture; 4: a furniture catalogue `.properties` whose entries are then
/// loaded), the rest is its files in that order. The OBJ names `model.mtl`, the MTL `tex.png`; the catalogue's
/// models may name `model.obj`.
pub fn furniture(data: &[u8]) {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let parts = segments(rest);
    let part = |i: usize| parts.get(i).copied().unwrap_or_default();
    let dir = scratch("furniture");
    let entry = |model_path: PathBuf, format: ModelFormat| FurnitureEntry {
        library: "fuzz".into(),
        id: "fuzz#piece".into(),
        name: "piece".into(),
        category: "Misc".into(),
        tags: Vec::new(),
        model_path,
        width_cm: 50.0,
        height_cm: 80.0,
        depth_cm: 40.0,
        elevation_cm: 0.0,
        model_rotation: None,
        door_or_window: false,
        creator: String::new(),
        license: String::new(),
        format,
        class: None,
    };
    let mut textures = TextureCache::default();
    match pick % 5 {
        0 => {
            let obj = put(&dir, "model.obj", part(0));
            put(&dir, "model.mtl", part(1));
            put(&dir, "tex.png", part(2));
            let _ = load_furniture_mesh(&entry(obj, ModelFormat::SweetHome3d), &mut textures);
        }
        1 => {
            let glb = put(&dir, "model.glb", part(0));
            let _ =
                load_furniture_mesh(&entry(glb, ModelFormat::Glb { unit_m: 1.0 }), &mut textures);
        }
        2 => {
            let md2 = put(&dir, "model.md2", part(0));
            let skin = put(&dir, "skin.png", part(1));
            let format = ModelFormat::Md2 { skin: Some(skin) };
            let _ = load_furniture_mesh(&entry(md2, format), &mut textures);
        }
        3 => {
            let obj = put(&dir, "model.obj", part(0));
            let tex = put(&dir, "tex.png", part(1));
            let tiles = vec![
                Tile {
                    texture: Some(tex),
                    colour: [1.0; 3],
                },
                Tile {
                    texture: None,
                    colour: [0.5; 3],
                },
            ];
            let format = ModelFormat::Minetest {
                tiles,
                wallmounted: part(2).first().is_some_and(|b| b % 2 == 1),
            };
            let _ = load_furniture_mesh(&entry(obj, format), &mut textures);
        }
        _ => {
            let catalogue = put(&dir, "PluginFurnitureCatalog.properties", part(0));
            put(&dir, "model.obj", part(1));
            put(&dir, "model.mtl", part(2));
            if let Ok(entries) = read_furniture_catalog(&catalogue, &dir, "fuzz") {
                for e in entries.iter().take(3) {
                    let _ = load_furniture_mesh(e, &mut textures);
                }
            }
        }
    }
}

/// A GGUF file handed to `lernr ask --llm-model`: candle's GGUF reader, then lernr's model loading (architecture,
/// tokenizer from the metadata, weights).
pub fn gguf(data: &[u8]) {
    let dir = scratch("gguf");
    let _ = crate::models::llm::LocalLlm::load(&put(&dir, "model.gguf", data));
}

/// Text a user or another program hands lernr; the first byte picks the reader (0: an LLM's answer; 1: a
/// chat-completions reply body; 2: a command-line pose; 3: Java properties; 4: a Minetest mod's Lua source;
/// 5: the ImageNet class-name files, two segments).
pub fn text(data: &[u8]) {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let text = String::from_utf8_lossy(rest);
    match pick % 6 {
        0 => {
            let items = parse_answer(&text);
            assert!(items.len() <= 8, "at most 8 items");
        }
        1 => {
            let _ = reply_content(&text);
        }
        2 => {
            let _ = PoseArg::parse(&text);
        }
        3 => {
            let _ = parse_properties(&text);
        }
        4 => {
            let _ = read_lua_registrations(&text);
        }
        _ => {
            let parts = segments(rest);
            let dir = scratch("imagenet");
            put(&dir, crate::vl::imagenet::IMAGENET_NAMES_FILE, parts[0]);
            put(
                &dir,
                crate::vl::imagenet::IMAGENET_WORDNET_FILE,
                parts.get(1).copied().unwrap_or_default(),
            );
            let _ = read_imagenet_names(&dir);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_split_and_join_round_trip() {
        let files: [&[u8]; 3] = [b"one", b"", b"three"];
        let joined = join(&files);
        assert_eq!(segments(&joined), files.to_vec());
        assert_eq!(segments(b"plain"), vec![b"plain".as_slice()]);
    }

    #[test]
    fn every_target_takes_empty_and_garbage_input() {
        for (_, target) in TARGETS {
            for input in [&b""[..], b"\x00", b"\x01\xff\xfe", &[7u8; 300]] {
                target(input);
            }
        }
    }
}
