//! Medians of the household vision-language model's speed figures (issue 5's targets): one 128 × 128 frame's
//! dense + global embedding, the same per frame in a batch of 8, and a short phrase's text embedding — for
//! the trained heads alone and blended with the ImageNet bridge (`lernr::vl::imagenet`, issue 38's ≤ 2 ms a
//! frame), measured in turns in the same run. Medians of many short runs resist a shared machine's bursts
//! better than a mean.
//!
//! `cargo run --release --example vl_speed -- [ITERATIONS]` (default 300; models/household-vl,
//! models/minilm and models/imagenet-labels, see scripts/fetch-*.sh). Run with `RAYON_NUM_THREADS=2` for the
//! 2-core figure.

use std::time::Instant;

use lernr::models::household::DEFAULT_HOUSEHOLD_DIR;
use lernr::models::minilm::DEFAULT_MINILM_DIR;
use lernr::vl::imagenet::{BridgeSource, DEFAULT_IMAGENET_LABELS_DIR};
use lernr::vl::HouseholdVl;
use lernr::vl::VisionLanguage;

fn median_ms(mut times: Vec<f64>) -> (f64, f64, f64) {
    times.sort_by(f64::total_cmp);
    let at = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize] * 1e3;
    (at(0.25), at(0.5), at(0.75))
}

fn time<T>(iterations: usize, mut f: impl FnMut() -> T) -> Vec<f64> {
    for _ in 0..iterations / 10 + 1 {
        std::hint::black_box(f());
    }
    (0..iterations)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64()
        })
        .collect()
}

fn main() -> anyhow::Result<()> {
    let iterations: usize = match std::env::args().nth(1) {
        Some(n) => n.parse()?,
        None => 300,
    };
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let heads = HouseholdVl::load(
        &root.join(DEFAULT_HOUSEHOLD_DIR),
        &root.join(DEFAULT_MINILM_DIR),
    )?;
    let bridge_source = BridgeSource {
        labels_dir: root.join(DEFAULT_IMAGENET_LABELS_DIR),
        ..BridgeSource::with_weight(0.5)
    };
    let bridged = HouseholdVl::load_with_bridge(
        &root.join(DEFAULT_HOUSEHOLD_DIR),
        &root.join(DEFAULT_MINILM_DIR),
        Some(&bridge_source),
    )?;
    let frame: Vec<f32> = (0..3 * 128 * 128)
        .map(|i| ((i * 37) % 255) as f32 / 255.0)
        .collect();
    let frames: Vec<&[f32]> = (0..8).map(|_| frame.as_slice()).collect();
    println!(
        "{} threads, {iterations} iterations: quartiles (25 % / median / 75 %), ms",
        rayon::current_num_threads()
    );
    // Turns: each round times both models, so drift on a shared machine falls on both alike.
    let (mut one, mut batch) = ([Vec::new(), Vec::new()], [Vec::new(), Vec::new()]);
    for _ in 0..5 {
        for (k, vl) in [&heads, &bridged].into_iter().enumerate() {
            one[k].extend(time(iterations / 5 + 1, || {
                vl.embed_frames_both(&[frame.as_slice()], 128, 128)
            }));
            batch[k].extend(
                time(iterations / 20 + 1, || {
                    vl.embed_frames_both(&frames, 128, 128)
                })
                .into_iter()
                .map(|t| t / 8.0),
            );
        }
    }
    for (k, name) in ["heads alone", "heads + bridge 0.5"].iter().enumerate() {
        let (q1, m, q3) = median_ms(one[k].clone());
        println!("{name:18} 1 frame, dense + global:   {q1:.2} / {m:.2} / {q3:.2}");
        let (q1, m, q3) = median_ms(batch[k].clone());
        println!("{name:18} batch of 8, per frame:     {q1:.2} / {m:.2} / {q3:.2}");
    }
    let (q1, m, q3) = median_ms(time(iterations, || heads.embed_texts(&["a cup of coffee"])));
    println!("text, \"a cup of coffee\":   {q1:.2} / {m:.2} / {q3:.2}");
    Ok(())
}
