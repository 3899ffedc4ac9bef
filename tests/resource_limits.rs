//! Untrusted sizes are refused before anything of that size is allocated: a map file whose header claims 10¹²
//! elements, an image claiming 100,000 × 100,000 pixels, a `.npy` frame claiming more than its file holds, JSON
//! nesting a million deep (refused or skipped without recursing). A counting allocator checks that no call allocates more than a few megabytes on the
//! way to its error.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The system allocator, recording the largest single allocation since the last reset.
struct Counting;
static LARGEST: AtomicUsize = AtomicUsize::new(0);
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}
#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs `f`, asserting its largest allocation stays under 64 MB (tests in this file run one at a time: see
/// `SERIAL`), and returns its error text.
fn refused<T, E: std::fmt::Display>(what: &str, f: impl FnOnce() -> Result<T, E>) -> String {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    LARGEST.store(0, Ordering::Relaxed);
    let result = f();
    let largest = LARGEST.load(Ordering::Relaxed);
    assert!(
        largest < 64 << 20,
        "{what}: allocated {largest} bytes at once before refusing"
    );
    match result {
        Ok(_) => panic!("{what}: accepted"),
        Err(e) => e.to_string(),
    }
}
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// A PNG whose header claims `w × h` pixels of 8-bit RGB (or 16-bit grey), with a few bytes of image data.
fn png_claiming(w: u32, h: u32, depth16: bool) -> Vec<u8> {
    let chunk = |kind: &[u8], data: &[u8]| {
        let mut c = (data.len() as u32).to_be_bytes().to_vec();
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        c.extend_from_slice(&body);
        c.extend_from_slice(&crc32(&body).to_be_bytes());
        c
    };
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(if depth16 {
        &[16, 0, 0, 0, 0]
    } else {
        &[8, 2, 0, 0, 0]
    });
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(chunk(b"IHDR", &ihdr));
    // A zlib stream of zero-filled rows, cut short.
    png.extend(chunk(
        b"IDAT",
        &[0x78, 0x01, 0x01, 0x00, 0x01, 0xff, 0xfe, 0x00],
    ));
    png.extend(chunk(b"IEND", &[]));
    png
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn trajectory_json(width: u32, height: u32, rgb: &str, depth: &str) -> String {
    format!(
        r#"{{"format": "lernr-trajectory/1",
            "intrinsics": {{"width": {width}, "height": {height}, "fx": 64.0, "fy": 64.0, "cx": 64.0, "cy": 64.0}},
            "depth_scale": 1000.0,
            "frames": [{{"rgb": "{rgb}", "depth": "{depth}",
                         "camera_to_world": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]}}]}}"#
    )
}

#[test]
fn a_picture_claiming_100000_by_100000_pixels_is_refused_unread() {
    let dir = tempfile::tempdir().unwrap();
    let big = write(
        dir.path(),
        "big.png",
        &png_claiming(100_000, 100_000, false),
    );
    let big_depth = write(
        dir.path(),
        "big_depth.png",
        &png_claiming(100_000, 100_000, true),
    );
    let msg = refused("open_image", || lernr::core::image::open_image(&big));
    assert!(
        msg.contains("100000x100000") && msg.contains("16384"),
        "{msg}"
    );
    let msg = refused("load_rgbd_files", || {
        lernr::core::trajectory::load_rgbd_files(&big, &big_depth, 1000.0)
    });
    assert!(msg.contains("100000x100000"), "{msg}");

    // A trajectory whose frames claim it (the intrinsics say 128): refused on the header, before decoding.
    write(
        dir.path(),
        "trajectory.json",
        trajectory_json(128, 128, "big.png", "big_depth.png").as_bytes(),
    );
    let trajectory = lernr::Trajectory::open(dir.path()).unwrap();
    let msg = refused("load_frame", || trajectory.load_frame(0));
    assert!(
        msg.contains("100000x100000") && msg.contains("big.png"),
        "{msg}"
    );
    let msg = refused("check_frame_headers", || trajectory.check_frame_headers(0));
    assert!(msg.contains("100000x100000"), "{msg}");

    // Intrinsics claiming it: refused when the trajectory opens.
    write(
        dir.path(),
        "trajectory.json",
        trajectory_json(100_000, 100_000, "big.png", "big_depth.png").as_bytes(),
    );
    let msg = refused("Trajectory::open", || lernr::Trajectory::open(dir.path()));
    assert!(msg.contains("16384"), "{msg}");

    // The command line says which file.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lernr"))
        .args(["clip", "image", big.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("big.png") && stderr.contains("100000x100000"),
        "{stderr}"
    );
}

#[test]
fn a_npy_frame_claiming_more_than_its_file_is_refused_unread() {
    let dir = tempfile::tempdir().unwrap();
    // Intrinsics at the limit (16384 × 4096 = 64 Mpx) and a depth .npy whose header claims that, 256 MB of
    // float32, in a file of a hundred bytes.
    let header = "{'descr': '<f4', 'fortran_order': False, 'shape': (4096, 16384), }";
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    let pad = 64 - (10 + header.len() + 1) % 64;
    let header = format!("{header}{}\n", " ".repeat(pad));
    npy.extend_from_slice(&(header.len() as u16).to_le_bytes());
    npy.extend_from_slice(header.as_bytes());
    npy.extend_from_slice(&[0; 16]);
    write(dir.path(), "d.npy", &npy);
    write(dir.path(), "c.npy", &npy);
    write(
        dir.path(),
        "trajectory.json",
        trajectory_json(16384, 4096, "c.npy", "d.npy").as_bytes(),
    );
    let trajectory = lernr::Trajectory::open(dir.path()).unwrap();
    let msg = refused("load_depth", || trajectory.load_depth(0));
    assert!(msg.contains("truncated"), "{msg}");
}

#[test]
fn a_map_header_claiming_a_trillion_elements_is_refused_unread() {
    let dir = tempfile::tempdir().unwrap();
    let meta = |size_cells: usize, latent_dim: usize| {
        format!(
            r#"{{"format":"lernr-map/1","grid":{{"size_cells":{size_cells},"cell_size_m":0.25}},"latent_dim":{latent_dim},
            "map_to_world":[1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1],
            "nav":{{"camera_height_m":1.25,"floor_tolerance_m":0.1,"robot_height_m":1.5}},
            "rnr_weights":null,"fusion":"mean","frames":1,"created_by":"test"}}"#
        )
    };
    let file = |meta: String, rnr_shape: [u64; 2]| {
        let rnr_bytes = rnr_shape[0] * rnr_shape[1] * 4;
        let header = serde_json::json!({
            "__metadata__": {"lernr": meta},
            "rnr": {"dtype": "F32", "shape": rnr_shape, "data_offsets": [0, rnr_bytes]},
            "rnr_count": {"dtype": "U32", "shape": [2, 2], "data_offsets": [rnr_bytes, rnr_bytes + 16]},
        })
        .to_string();
        let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
        bytes.extend_from_slice(header.as_bytes());
        bytes.extend_from_slice(&[0; 32]);
        bytes
    };
    // A tensor claiming 10^12 elements of a map whose metadata is sound.
    let path = write(
        dir.path(),
        "huge.lernr",
        &file(meta(16, 1_000_000), [1_000_000, 1_000_000]),
    );
    let msg = refused("load_map", || lernr::load_map(&path));
    assert!(msg.contains("huge.lernr"), "{msg}");
    // Metadata claiming a grid of 10^12 cells (its tensors small and sound).
    let path = write(
        dir.path(),
        "huge-grid.lernr",
        &file(meta(1_000_000, 32), [2, 2]),
    );
    let msg = refused("load_map", || lernr::load_map(&path));
    assert!(
        msg.contains("huge-grid.lernr") && msg.contains("16384"),
        "{msg}"
    );

    // A header length claiming more than the file.
    let mut lying = (1u64 << 40).to_le_bytes().to_vec();
    lying.extend_from_slice(b"{}");
    let path = write(dir.path(), "lying.lernr", &lying);
    let msg = refused("load_map", || lernr::load_map(&path));
    assert!(msg.contains("lying.lernr"), "{msg}");
}

#[test]
fn json_nesting_a_million_deep_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let deep = format!("{}{}", "[".repeat(1_000_000), "]".repeat(1_000_000));
    // As the whole file (refused on its first bracket: a trajectory is an object) and in a field lernr does not
    // know (serde_json skips it without recursing, then the missing fields are reported).
    write(dir.path(), "trajectory.json", deep.as_bytes());
    refused("Trajectory::open", || lernr::Trajectory::open(dir.path()));
    let in_field = format!(r#"{{"unknown": {deep}, "format": "lernr-trajectory/1"}}"#);
    write(dir.path(), "trajectory.json", in_field.as_bytes());
    let msg = refused("Trajectory::open", || lernr::Trajectory::open(dir.path()));
    assert!(msg.contains("missing field"), "{msg}");

    // In a map's metadata.
    let header = serde_json::json!({"__metadata__": {"lernr": in_field}}).to_string();
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(header.as_bytes());
    let path = write(dir.path(), "deep.lernr", &bytes);
    let msg = refused("load_map", || lernr::load_map(&path));
    assert!(
        msg.contains("deep.lernr") && msg.contains("metadata"),
        "{msg}"
    );

    // As a whole safetensors header (parsed before lernr's metadata).
    let mut bytes = (deep.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(deep.as_bytes());
    let path = write(dir.path(), "deep-header.lernr", &bytes);
    refused("load_map", || lernr::load_map(&path));

    // A chat-completions reply (parsed as a JSON value: serde_json's recursion limit of 128 refuses it; the
    // fuzz entry returns without overflowing the stack).
    let reply = format!("{}{}", "{\"a\":".repeat(1_000_000), "}".repeat(1_000_000));
    let out = lernr::tasks::fuzz::TARGETS
        .iter()
        .find(|(n, _)| *n == "text")
        .unwrap()
        .1;
    let mut input = vec![1u8];
    input.extend_from_slice(reply.as_bytes());
    out(&input);
}
