//! The machine's SGEMM rate through the `gemm` crate (what lernr's kernels and candle call), on the shapes of
//! lernr's networks and on a large square product, so a network's speed can be stated as a share of it.
//!
//! ```sh
//! RAYON_NUM_THREADS=2 cargo run --release --example sgemm_rate [-- THREADS]
//! ```
//! Prints GFLOP/s (2·m·n·k per product), medians of repeated runs. `scripts/sgemm-rate.py` measures the same
//! shapes with OpenBLAS (numpy) and MKL (torch) for comparison.

use std::time::Instant;

fn rate(m: usize, n: usize, k: usize, threads: usize) -> f64 {
    let a: Vec<f32> = (0..m * k).map(|i| ((i % 17) as f32 - 8.0) * 0.01).collect();
    let b: Vec<f32> = (0..k * n).map(|i| ((i % 13) as f32 - 6.0) * 0.01).collect();
    let mut c = vec![0f32; m * n];
    let flop = 2.0 * (m * n * k) as f64;
    // Enough repetitions for ~0.2 s per sample.
    let run = |c: &mut [f32]| unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            1,
            n as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            if threads > 1 {
                gemm::Parallelism::Rayon(threads)
            } else {
                gemm::Parallelism::None
            },
        )
    };
    run(&mut c);
    let t = Instant::now();
    run(&mut c);
    let once = t.elapsed().as_secs_f64().max(1e-7);
    let reps = ((0.2 / once) as usize).clamp(1, 100_000);
    let mut samples: Vec<f64> = (0..9)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..reps {
                run(&mut c);
            }
            flop * reps as f64 / t.elapsed().as_secs_f64() / 1e9
        })
        .collect();
    samples.sort_by(|x, y| x.total_cmp(y));
    samples[samples.len() / 2]
}

fn main() {
    let threads: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(rayon::current_num_threads);
    println!("{}", lernr::core::cpu::describe());
    println!("gemm crate, {threads} thread(s) for the square and CLIP shapes, 1 for the per-chunk shapes");
    println!("| product (m × n × k) | what | GFLOP/s |");
    println!("|---|---|---:|");
    let shapes: [(usize, usize, usize, &str, usize); 8] = [
        (2048, 2048, 2048, "large square", threads),
        (400, 2304, 768, "CLIP qkv, batch 8", threads),
        (400, 3072, 768, "CLIP MLP up, batch 8", threads),
        (400, 768, 3072, "CLIP MLP down, batch 8", threads),
        (2048, 2048, 2048, "large square, 1 thread", 1),
        (512, 128, 128, "render MLP layer, one chunk", 1),
        (512, 128, 32, "render modulation, one chunk", 1),
        (4096, 64, 576, "encoder 3×3 conv (im2col), 64² rows", 1),
    ];
    for (m, n, k, what, t) in shapes {
        println!("| {m} × {n} × {k} | {what} | {:.1} |", rate(m, n, k, t));
    }
}
