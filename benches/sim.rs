//! Simulator speed: one 128 × 128 RGB-D + instance frame of a furnished apartment (single thread), and a
//! batch of 64 frames rendered in parallel (frames/s on all threads; run with RAYON_NUM_THREADS=2 for the
//! 2-core figure). Uses the real Sweet Home 3D assets when fetched (scripts/fetch-assets.sh; $LERNR_ASSETS),
//! else the tests' tiny box-model set (much lighter: say which one you report).

#[path = "../tests/common/tiny_assets.rs"]
mod tiny_assets;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use lernr::sim::catalog::{default_assets_dir, AssetLibrary};
use lernr::sim::raster::render_all;
use lernr::sim::scene::{prepare, SimConfig};

fn bench(c: &mut Criterion) {
    let dir = default_assets_dir();
    let _tmp;
    let (library, which) = match AssetLibrary::open(&dir) {
        Ok(l) => (l, "sweethome3d"),
        Err(_) => {
            let t = tempfile::tempdir().unwrap();
            tiny_assets::write_tiny_assets(t.path());
            let l = AssetLibrary::open(t.path()).unwrap();
            _tmp = t;
            (l, "tiny")
        }
    };
    let mut config = SimConfig::default();
    config.walk.frames = 64;
    let sim = prepare(&library, &config).unwrap();
    eprintln!(
        "assets: {which}; seed 0: {} objects, {} triangles",
        sim.layout.objects.len(),
        sim.world.triangle_count()
    );
    let poses: Vec<_> = sim
        .states
        .iter()
        .map(|s| s.camera_to_world(config.walk.camera_height_m))
        .collect();
    let intr = config.intrinsics();
    let mut group = c.benchmark_group(format!("sim_{which}"));
    group.sample_size(20);
    let mut i = 0;
    group.bench_function("frame_128_single_thread", |b| {
        b.iter(|| {
            i = (i + 1) % poses.len();
            lernr::sim::raster::render(&sim.world, &poses[i], &intr, 10.0)
        })
    });
    group.throughput(Throughput::Elements(poses.len() as u64));
    group.bench_function("walk_64_frames_parallel", |b| {
        b.iter(|| render_all(&sim.world, &poses, &intr, 10.0))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
