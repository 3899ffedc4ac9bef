//! `lernr ask` on simulated scenes: for each of the 20 affordance requests and each eval apartment that holds an
//! object of an acceptable class, the local LLM's answer is matched to the class vocabulary and its targets
//! ordered as `lernr ask` orders them (most relevant to the request first; `LERNR_LLM_ORDER=1`: the answer's
//! order, `lernr ask --llm-order`); success when the first goal is within the official success distance
//! (d < 1 m of the 1 m-dilated footprints) of an object of an acceptable class.
//!
//! `cargo run --release --example affordance_scenes -- [SCENES] [ASSETS] [RNR_WEIGHTS]`

use lernr::models::household::DEFAULT_HOUSEHOLD_DIR;
use lernr::models::llm::{LocalLlm, DEFAULT_LLM_PATH};
use lernr::models::minilm::DEFAULT_MINILM_DIR;
use lernr::query::affordance::{
    chatml_prompt, match_vocabulary, parse_answer, search_order, EVAL_REQUESTS,
};
use lernr::query::{QueryConfig, Searcher};
use lernr::sim::classes::{ObjectClass, Split};
use lernr::tasks::eval::{class_footprints, evaluate_scene, score_goal, EvalConfig};
use lernr::vl::HouseholdVl;
use lernr::vl::VisionLanguage;

fn main() -> lernr::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let scenes: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(3);
    let assets = args
        .get(2)
        .map(std::path::PathBuf::from)
        .unwrap_or_else(lernr::sim::catalog::default_assets_dir);
    let weights = args
        .get(3)
        .cloned()
        .unwrap_or_else(|| "models/rnr/autoenc_large.ckpt".into());
    let library = lernr::sim::catalog::AssetLibrary::open(&assets)?;
    let model = lernr::models::RnrModel::load(std::path::Path::new(&weights))?;
    let vl = HouseholdVl::load(DEFAULT_HOUSEHOLD_DIR.as_ref(), DEFAULT_MINILM_DIR.as_ref())?;
    let mut llm = LocalLlm::load(DEFAULT_LLM_PATH.as_ref())?;
    let vocabulary: Vec<String> = ObjectClass::ALL.iter().map(|c| c.phrase()).collect();
    let vocab_refs: Vec<&str> = vocabulary.iter().map(String::as_str).collect();
    let vocab_emb = vl.embed_texts(&vocab_refs)?;
    let llm_order = std::env::var("LERNR_LLM_ORDER").is_ok_and(|v| v == "1");
    // Answers once per request.
    let mut plans = Vec::new();
    for (request, accepted) in EVAL_REQUESTS {
        let answer = llm.complete(&chatml_prompt(request), 32, true)?;
        let items = parse_answer(&answer);
        let refs: Vec<&str> = items.iter().map(String::as_str).collect();
        let targets: Vec<String> = if items.is_empty() {
            Vec::new()
        } else {
            let emb = vl.embed_texts(&refs)?;
            let matched = match_vocabulary(&items, &emb, &vocabulary, &vocab_emb, 0.45);
            search_order(&vl, request, &matched, llm_order)?
                .into_iter()
                .map(|t| t.target)
                .collect()
        };
        let ok_classes: Vec<ObjectClass> = ObjectClass::ALL
            .into_iter()
            .filter(|c| accepted.contains(&c.phrase().as_str()) || accepted.contains(&c.synonym()))
            .collect();
        plans.push((request, answer.trim().to_string(), targets, ok_classes));
    }
    let cfg = EvalConfig {
        scenes: scenes as usize,
        first_seed: 7000,
        split: Split::Eval,
        frames: 500,
        vl_mode: lernr::map::VlMode::Dense,
        negatives: vl.default_negatives(),
        score: vl.default_text_score(),
        grid: lernr::core::geometry::GridSpec::new(128, 0.25)?,
        batch: 8,
    };
    let searcher = Searcher::new(
        &vl,
        QueryConfig {
            negatives: vl.default_negatives(),
            mode: vl.default_text_score(),
            max_candidates: 1,
            ..QueryConfig::default()
        },
    )?;
    let (mut tried, mut reached) = (0, 0);
    println!("| seed | request | answer | first item searched | reached an acceptable object |\n|---|---|---|---|---|");
    for seed in 7000..7000 + scenes {
        let scene = evaluate_scene(&library, &model, &vl, &cfg, seed)?;
        let (Some(map), Some(layout)) = (&scene.map, &scene.layout) else {
            continue;
        };
        let start = map
            .frame_poses
            .last()
            .map(|p| (p[(0, 3)], p[(2, 3)]))
            .unwrap_or((0.0, 0.0));
        for (request, answer, targets, ok_classes) in &plans {
            let footprints: Vec<_> = ok_classes
                .iter()
                .flat_map(|c| class_footprints(layout, *c))
                .collect();
            if footprints.is_empty() {
                continue;
            }
            tried += 1;
            let first = targets.first();
            let success = match first {
                Some(t) => {
                    let r = searcher.search_text(map, t, start)?;
                    r.goal()
                        .map(|g| {
                            score_goal([g.goal_pose_world[3], g.goal_pose_world[11]], &footprints)
                                .success
                        })
                        .unwrap_or(false)
                }
                None => false,
            };
            reached += success as usize;
            println!(
                "| {seed} | {request} | {answer} | {} | {} |",
                first.map(String::as_str).unwrap_or("–"),
                if success { "yes" } else { "no" }
            );
        }
        eprintln!("scene {seed} done");
    }
    println!(
        "\n{reached} of {tried} requests (whose acceptable classes exist in the scene) reached an acceptable object ({:.0} %)",
        100.0 * reached as f64 / tried.max(1) as f64
    );
    Ok(())
}
