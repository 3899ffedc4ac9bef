//! `lernr ask`: affordance search with an LLM.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::ValueEnum;

use super::common::*;
use super::go::go_on_map;
use lernr::map::load_map;
use lernr::query::{QueryConfig, Searcher};

#[derive(Clone, Copy, ValueEnum)]
enum LlmArg {
    Local,
    Openai,
}

#[derive(clap::Args)]
pub(super) struct AskArgs {
    map: PathBuf,
    request: String,
    /// Which LLM: the local GGUF model, or an OpenAI-compatible server ($OPENAI_BASE_URL, $OPENAI_MODEL,
    /// $OPENAI_API_KEY).
    #[arg(long, value_enum, default_value_t = LlmArg::Local)]
    llm: LlmArg,
    /// Local GGUF model (llama or qwen2 architecture).
    #[arg(long, default_value = lernr::models::llm::DEFAULT_LLM_PATH)]
    llm_model: PathBuf,
    #[command(flatten)]
    clip: ClipArgs,
    /// Negative prompts, comma-separated; `auto`: the model's own (CLIP: Le-RNR-Map's; household: floor, wall, ceiling).
    #[arg(long, default_value = AUTO_NEGATIVES)]
    negatives: String,
    /// Items whose best vocabulary match has a lower text cosine are searched as written.
    #[arg(long, default_value_t = 0.45)]
    min_match: f32,
    /// Search the items in the LLM's order (default: the targets most relevant to the request first, by
    /// the text model's cosine with it).
    #[arg(long)]
    llm_order: bool,
    /// Heatmap PNGs (one per item) in this folder.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Also show the way to the first target found (the most relevant one), as `lernr go` does: path.gif,
    /// topdown.png, saliency.png and summary.json in OUTPUT/go-TARGET.
    #[arg(long, requires = "output", conflicts_with = "json")]
    preview: bool,
    /// RNR-Map weights for --preview; default: those recorded in the map, then the default search.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Rays per side of the --preview renders.
    #[arg(long, default_value_t = 64)]
    res: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub(super) fn run(args: AskArgs) -> Result<()> {
    let AskArgs {
        map,
        request,
        llm,
        llm_model,
        clip,
        negatives,
        min_match,
        llm_order,
        output,
        preview,
        weights,
        res,
        json,
    } = args;
    run_ask(
        &map,
        &request,
        llm,
        &llm_model,
        &clip,
        &negatives,
        min_match,
        llm_order,
        output.as_deref(),
        preview.then_some((weights, res)),
        json,
    )
}

#[allow(clippy::too_many_arguments)]
fn run_ask(
    map_path: &Path,
    request: &str,
    llm: LlmArg,
    llm_model: &Path,
    clip: &ClipArgs,
    negatives: &str,
    min_match: f32,
    llm_order: bool,
    output: Option<&Path>,
    preview: Option<(Option<PathBuf>, usize)>,
    json: bool,
) -> Result<()> {
    use lernr::query::affordance::*;
    let map = load_map(map_path)?;
    let vl = vl_for_map(&map, clip)?;
    let t0 = Instant::now();
    let mut backend = match llm {
        LlmArg::Local => {
            AffordanceLlm::Local(Box::new(lernr::models::llm::LocalLlm::load(llm_model)?))
        }
        LlmArg::Openai => AffordanceLlm::OpenAi(OpenAiChat::from_env()),
    };
    let answer = backend.answer(request)?;
    let llm_s = t0.elapsed().as_secs_f64();
    let items = parse_answer(&answer);
    if !json {
        println!("LLM answer ({llm_s:.2} s): {}", answer.trim());
    }
    if items.is_empty() {
        bail!(
            "the LLM's answer names no place or object: \"{}\"",
            answer.trim()
        );
    }
    // The household model knows its training labels: match each item to the nearest object class by text.
    let vocabulary: Vec<String> = if vl.identity().backend == "household" {
        lernr::sim::classes::ObjectClass::ALL
            .iter()
            .map(|c| c.phrase())
            .collect()
    } else {
        Vec::new()
    };
    let matched = if vocabulary.is_empty() {
        items.iter().map(|i| (i.clone(), None)).collect()
    } else {
        let ie = vl.embed_texts(&str_refs(&items))?;
        let ve = vl.embed_texts(&str_refs(&vocabulary))?;
        match_vocabulary(&items, &ie, &vocabulary, &ve, min_match)
    };
    let ranked = search_order(vl.as_ref(), request, &matched, llm_order)?;
    let searcher = Searcher::new(
        vl.as_ref(),
        QueryConfig {
            negatives: resolve_negatives(&lernr::query::split_list(negatives), vl.as_ref()),
            mode: vl.default_text_score(),
            max_candidates: 1,
            ..QueryConfig::default()
        },
    )?;
    let mut from = map
        .frame_poses
        .last()
        .map(|p| (p[(0, 3)], p[(2, 3)]))
        .unwrap_or((0.0, 0.0));
    let mut report = Vec::new();
    let mut first_found: Option<String> = None;
    for RankedTarget {
        item,
        target,
        relevance,
    } in &ranked
    {
        let m = matched
            .iter()
            .find(|(i, _)| i == item)
            .and_then(|(_, m)| m.clone());
        let r = searcher.search_text(&map, target, from)?;
        if let (Some(dir), Some(_)) = (output, r.goal()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
            let stars: Vec<(usize, usize)> = r.candidates.iter().map(|g| g.cell).collect();
            let observed = &map.vl.as_ref().map(|v| v.count.clone()).unwrap_or_default();
            let img = lernr::map::picture::score_heatmap(
                &map,
                &r.scores,
                observed,
                &stars,
                &format!("{item} -> {target}"),
            );
            let path = dir.join(format!("{}.png", target.replace(' ', "_")));
            img.save(&path)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        if let Some(g) = r.goal() {
            if !json {
                println!(
                    "  {item:<20} -> {target:<16} (relevance {relevance:.2}) goal ({:.2}, {:.2}) m, cell {:?}, score {:.3}   preview: lernr go {} \"{target}\" -o go-{}",
                    g.position_m.0,
                    g.position_m.1,
                    g.cell,
                    g.score,
                    map_path.display(),
                    target.replace(' ', "_")
                );
            }
            from = g.position_m;
            first_found.get_or_insert_with(|| target.clone());
        }
        report.push(serde_json::json!({
            "item": item,
            "matched": m,
            "searched": target,
            "relevance": relevance,
            "goal": r.goal(),
        }));
    }
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "request": request,
                "answer": answer,
                "llm_seconds": llm_s,
                "items": report,
            }))?
        );
    }
    if let Some((weights, res)) = preview {
        let dir = output.context("--preview needs -o DIR")?;
        match &first_found {
            Some(target) => {
                println!("preview of the way to the {target}:");
                go_on_map(
                    Instant::now(),
                    map_path,
                    &map,
                    vl.as_ref(),
                    target,
                    None,
                    1,
                    negatives,
                    weights,
                    &lernr::tasks::go::GoConfig {
                        render_res: res,
                        ..Default::default()
                    },
                    &dir.join(format!("go-{}", target.replace(' ', "_"))),
                )?;
            }
            None => println!("no target was found on the map: nothing to preview"),
        }
    }
    Ok(())
}
