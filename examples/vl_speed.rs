//! Medians of the household vision-language model's speed figures (issue 5's targets): one 128 × 128 frame's
//! dense + global embedding, the same per frame in a batch of 8, and a short phrase's text embedding.
//! Medians of many short runs resist a shared machine's bursts better than a mean.
//!
//! `cargo run --release --example vl_speed -- [ITERATIONS]` (default 300; models/household-vl and
//! models/minilm, see scripts/fetch-minilm.sh). Run with `RAYON_NUM_THREADS=2` for the 2-core figure.

use std::time::Instant;

use lernr::models::household::DEFAULT_HOUSEHOLD_DIR;
use lernr::models::minilm::DEFAULT_MINILM_DIR;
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
    let vl = HouseholdVl::load(
        &root.join(DEFAULT_HOUSEHOLD_DIR),
        &root.join(DEFAULT_MINILM_DIR),
    )?;
    let frame: Vec<f32> = (0..3 * 128 * 128)
        .map(|i| ((i * 37) % 255) as f32 / 255.0)
        .collect();
    let frames: Vec<&[f32]> = (0..8).map(|_| frame.as_slice()).collect();
    println!(
        "{} threads, {iterations} iterations: quartiles (25 % / median / 75 %), ms",
        rayon::current_num_threads()
    );
    let (q1, m, q3) = median_ms(time(iterations, || {
        vl.embed_frames_both(&[frame.as_slice()], 128, 128)
    }));
    println!("1 frame, dense + global:   {q1:.2} / {m:.2} / {q3:.2}");
    let per_frame = time(iterations / 4 + 1, || {
        vl.embed_frames_both(&frames, 128, 128)
    })
    .into_iter()
    .map(|t| t / 8.0)
    .collect();
    let (q1, m, q3) = median_ms(per_frame);
    println!("batch of 8, per frame:     {q1:.2} / {m:.2} / {q3:.2}");
    let (q1, m, q3) = median_ms(time(iterations, || vl.embed_texts(&["a cup of coffee"])));
    println!("text, \"a cup of coffee\":   {q1:.2} / {m:.2} / {q3:.2}");
    Ok(())
}
