//! The 20 affordance requests through a local GGUF LLM: answers, whether each names an acceptable place or
//! object, and timings (load, then answer per request; medians).
//!
//! `cargo run --release --example affordance_eval -- [models/llm/SmolLM2-135M-Instruct.Q4_1.gguf]`

use lernr::models::llm::LocalLlm;
use lernr::query::affordance::{acceptable, chatml_prompt, parse_answer, EVAL_REQUESTS};

fn main() -> lernr::Result<()> {
    let path = std::env::args()
        .nth(1)
        .unwrap_or_else(|| lernr::models::llm::DEFAULT_LLM_PATH.into());
    let t = std::time::Instant::now();
    let mut llm = LocalLlm::load(std::path::Path::new(&path))?;
    let load_s = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    llm.complete(&chatml_prompt(EVAL_REQUESTS[0].0), 1, false)?;
    eprintln!("prompt only (1 token): {:.2} s", t.elapsed().as_secs_f64());
    println!("| request | answer | acceptable |\n|---|---|---|");
    let mut ok = 0;
    let mut times = Vec::new();
    for (request, accepted) in EVAL_REQUESTS {
        let t = std::time::Instant::now();
        let answer = llm.complete(&chatml_prompt(request), 32, true)?;
        times.push(t.elapsed().as_secs_f64());
        let items = parse_answer(&answer);
        let good = acceptable(&items, accepted);
        ok += good as usize;
        println!(
            "| {request} | {} | {} |",
            answer.trim(),
            if good { "yes" } else { "no" }
        );
    }
    times.sort_by(f64::total_cmp);
    println!(
        "\n{ok} of {} requests answered acceptably ({:.0} %); load {load_s:.2} s, answer median {:.2} s (max {:.2} s)",
        EVAL_REQUESTS.len(),
        100.0 * ok as f64 / EVAL_REQUESTS.len() as f64,
        times[times.len() / 2],
        times[times.len() - 1]
    );
    Ok(())
}
