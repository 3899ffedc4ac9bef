//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::PathBuf;

use lernr::core::geometry::pose::Pose;

/// Runs the `lernr` binary with `args` and asserts that it succeeds (printing its output when not).
pub fn lernr(args: &[&str]) -> std::process::Output {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lernr"))
        .args(args)
        .output()
        .expect("run lernr");
    assert!(
        out.status.success(),
        "lernr {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs the `lernr` binary with `args` and asserts that it fails with an error that contains `says`.
pub fn lernr_refuses(args: &[&str], says: &str) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lernr"))
        .args(args)
        .output()
        .expect("run lernr");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "lernr {args:?} succeeded");
    assert!(stderr.contains(says), "lernr {args:?}: {stderr}");
}

/// `../shared` beside the checkout (or `$LERNR_SHARED`). Returns `None` (the caller skips) when it is
/// missing outside CI; under CI (`CI=true`) a missing folder fails the test.
pub fn shared_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("LERNR_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    if dir.join("README.md").is_file() {
        return Some(dir);
    }
    if std::env::var("CI").map(|v| v == "true").unwrap_or(false) {
        panic!(
            "{} is missing: CI must have ../shared beside the checkout",
            dir.display()
        );
    }
    eprintln!("skipping: {} not found (set LERNR_SHARED)", dir.display());
    None
}

/// A model folder the tests need: `$env_var`, else `default` under the checkout, when `marker` is in it. Returns
/// `None` (the caller skips, saying so) when it is missing outside CI; under CI (`CI=true`) a missing folder fails.
pub fn model_dir(env_var: &str, default: &str, marker: &str, fetch_hint: &str) -> Option<PathBuf> {
    let dir = std::env::var_os(env_var)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(default));
    if dir.join(marker).is_file() {
        return Some(dir);
    }
    if std::env::var("CI").map(|v| v == "true").unwrap_or(false) {
        panic!(
            "{} is missing: .ci/run must fetch it ({fetch_hint})",
            dir.display()
        );
    }
    eprintln!("skipping: nothing in {} ({fetch_hint})", dir.display());
    None
}

/// The real Sweet Home 3D furniture that `scripts/fetch-assets.sh` unpacks (`$LERNR_ASSETS`, else the default
/// cache folder). Returns `None` (the caller skips, saying so) when it is missing outside CI; under CI
/// (`CI=true`, where `.ci/run` fetches it) a missing folder fails the test, so the real-furniture tests never
/// skip silently there.
pub fn real_assets_dir() -> Option<PathBuf> {
    complete_folder(
        lernr::sim::catalog::default_assets_dir(),
        "furniture",
        "scripts/fetch-assets.sh",
    )
}

/// The asset folder when the training-only libraries of `scripts/fetch-furniture.sh` are in it too (its
/// `extra/` folder); like [`real_assets_dir`], `None` outside CI and a failure under CI when missing.
pub fn real_extra_assets_dir() -> Option<PathBuf> {
    let dir = real_assets_dir()?;
    complete_folder(
        dir.join("extra"),
        "extra furniture",
        "scripts/fetch-furniture.sh",
    )?;
    Some(dir)
}

/// `dir` when its `.complete` marker is there; else `None` (saying so) outside CI, a panic under CI.
fn complete_folder(dir: PathBuf, what: &str, script: &str) -> Option<PathBuf> {
    if dir.join(".complete").is_file() {
        return Some(dir);
    }
    if std::env::var("CI").map(|v| v == "true").unwrap_or(false) {
        panic!(
            "no {what} in {}: .ci/run must fetch it ({script})",
            dir.display()
        );
    }
    eprintln!("skipping: no {what} in {} (run {script})", dir.display());
    None
}

/// A fixture's tensors as f32 vectors with shapes.
pub struct Fixture {
    pub tensors: HashMap<String, (Vec<usize>, Vec<f32>)>,
}

impl Fixture {
    pub fn load(path: &std::path::Path) -> Fixture {
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let st = safetensors::SafeTensors::deserialize(&bytes).expect("fixture is safetensors");
        let mut tensors = HashMap::new();
        for (name, view) in st.tensors() {
            let data: Vec<f32> = match view.dtype() {
                safetensors::Dtype::F32 => view
                    .data()
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
                safetensors::Dtype::I32 => view
                    .data()
                    .chunks_exact(4)
                    .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f32)
                    .collect(),
                other => panic!("unexpected dtype {other:?} for {name}"),
            };
            tensors.insert(name, (view.shape().to_vec(), data));
        }
        Fixture { tensors }
    }

    pub fn get(&self, name: &str) -> &[f32] {
        &self
            .tensors
            .get(name)
            .unwrap_or_else(|| panic!("fixture lacks {name}"))
            .1
    }

    pub fn shape(&self, name: &str) -> &[usize] {
        &self.tensors[name].0
    }

    /// The i-th 4x4 matrix of a [N,4,4] (or [4,4]) tensor.
    pub fn matrix(&self, name: &str, i: usize) -> Pose {
        let v = &self.get(name)[i * 16..(i + 1) * 16];
        Pose::from_fn(|r, c| v[r * 4 + c] as f64)
    }
}

pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}
pub mod tiny_assets;
pub mod viewer;

/// Writes frames `0..frames` of an RNR fixture (`rgb` `[N, 3, R, R]`, `depth` = metres / 10, `Rt` world-to-camera)
/// as a trajectory folder with square 90° intrinsics of `res`: PNGs (8-bit RGB, millimetre depth: quantised), or
/// with `lossless` float32 `.npy` frames that load back bit for bit.
pub fn write_fixture_trajectory(
    fx: &Fixture,
    res: usize,
    frames: usize,
    dir: &std::path::Path,
    lossless: bool,
) {
    use lernr::core::trajectory::{RgbdFrame, TrajectoryWriter};
    let n = res * res;
    let (rgb, depth) = (fx.get("rgb"), fx.get("depth"));
    let mut w = TrajectoryWriter::create(
        dir,
        lernr::core::geometry::Intrinsics::square_90deg(res as u32),
        1000.0,
    )
    .unwrap();
    if lossless {
        w = w.lossless();
    }
    for t in 0..frames {
        let frame = RgbdFrame {
            width: res,
            height: res,
            rgb: rgb[t * 3 * n..(t + 1) * 3 * n].to_vec(),
            depth_m: depth[t * n..(t + 1) * n].iter().map(|d| d * 10.0).collect(),
        };
        w.push(
            &frame,
            &lernr::core::geometry::pose::rigid_inverse(&fx.matrix("Rt", t)),
        )
        .unwrap();
    }
    w.finish().unwrap();
}
