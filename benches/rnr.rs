//! Criterion benchmarks of the RNR-Map hot paths (release build):
//! * `encode_splat_128`: encode one 128 × 128 RGB-D frame with the large model and splat it into the grid;
//! * `render_64_large`: one 64 × 64 render with the large model from a fused map; `pitched_64_large` the same
//!   view pitched 20° down (whose rays do not share sample positions column by column).
//!
//! Needs `../shared` (or `$LERNR_SHARED`) for the RNR-Map weights and fixture frames.
//! Run: `RAYON_NUM_THREADS=2 cargo bench --bench rnr`.

use std::path::PathBuf;

use criterion::{criterion_group, criterion_main, Criterion};
use lernr::core::geometry::pose::{rigid_inverse, Pose};
use lernr::core::geometry::{GridSpec, Intrinsics};
use lernr::core::trajectory::RgbdFrame;
use lernr::map::render::render_view;
use lernr::map::{FusionMode, HeightConfig, LatentMap, MapBuilder};
use lernr::models::RnrModel;

fn shared() -> PathBuf {
    std::env::var_os("LERNR_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"))
}

fn fixture_frames() -> Vec<(RgbdFrame, Pose)> {
    let bytes = std::fs::read(shared().join("fixtures/rnr/large.safetensors")).expect("fixture");
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let f32s = |n: &str| -> Vec<f32> {
        st.tensor(n)
            .unwrap()
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    };
    let (rgb, depth, rt) = (f32s("rgb"), f32s("depth"), f32s("Rt"));
    let n = 128 * 128;
    (0..4)
        .map(|i| {
            let frame = RgbdFrame {
                width: 128,
                height: 128,
                rgb: rgb[i * 3 * n..(i + 1) * 3 * n].to_vec(),
                depth_m: depth[i * n..(i + 1) * n].iter().map(|d| d * 10.0).collect(),
            };
            let world_to_camera = Pose::from_fn(|r, c| rt[i * 16 + r * 4 + c] as f64);
            (frame, rigid_inverse(&world_to_camera))
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let model = RnrModel::load(shared().join("models/rnr/autoenc_large.ckpt")).expect("weights");
    let frames = fixture_frames();
    let intr = Intrinsics::square_90deg(128);
    let new_builder = || {
        MapBuilder::new(
            &model,
            intr,
            &frames[0].1,
            GridSpec::default(),
            HeightConfig::default(),
            FusionMode::Mean,
        )
        .unwrap()
    };
    let mut builder = new_builder();
    c.bench_function("encode_splat_128", |b| {
        b.iter(|| builder.add_frames(&frames[..1]).unwrap())
    });
    let mut builder = new_builder();
    builder.add_frames(&frames).unwrap();
    let map: LatentMap = builder.finish();
    let mut group = c.benchmark_group("render");
    group.sample_size(10);
    group.bench_function("render_64_large", |b| {
        b.iter(|| render_view(&model, &map, &frames[1].1, 64).unwrap())
    });
    // the same view pitched 20° down: its rays no longer share their sample positions column by column
    let pitch =
        nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::x_axis(), -20f64.to_radians());
    let pitched = frames[1].1 * pitch.to_homogeneous();
    group.bench_function("pitched_64_large", |b| {
        b.iter(|| render_view(&model, &map, &pitched, 64).unwrap())
    });
    group.finish();
}

criterion_group!(rnr, benches);
criterion_main!(rnr);
