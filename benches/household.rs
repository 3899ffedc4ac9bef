//! The household vision-language model: dense 8 × 8 patch features + global embedding of one 128 × 128 frame
//! (one pass of the committed image tower), and a batch of 8 frames per frame. Needs models/household-vl
//! (committed) and models/minilm (scripts/fetch-minilm.sh); skipped without MiniLM.

use criterion::{criterion_group, criterion_main, Criterion};
use lernr::models::household::DEFAULT_HOUSEHOLD_DIR;
use lernr::models::minilm::DEFAULT_MINILM_DIR;
use lernr::vl::HouseholdVl;

fn bench(c: &mut Criterion) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let Ok(vl) = HouseholdVl::load(
        &root.join(DEFAULT_HOUSEHOLD_DIR),
        &root.join(DEFAULT_MINILM_DIR),
    ) else {
        eprintln!("skipping: no household model or MiniLM (run scripts/fetch-minilm.sh)");
        return;
    };
    let frame: Vec<f32> = (0..3 * 128 * 128)
        .map(|i| ((i * 37) % 255) as f32 / 255.0)
        .collect();
    c.bench_function("household_dense_global_1x128", |b| {
        b.iter(|| vl.embed_frames_both(&[frame.as_slice()], 128, 128).unwrap())
    });
    let frames: Vec<&[f32]> = (0..8).map(|_| frame.as_slice()).collect();
    c.bench_function("household_dense_global_8x128", |b| {
        b.iter(|| vl.embed_frames_both(&frames, 128, 128).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
