//! `lernr ask`: affordance search with an LLM.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::ValueEnum;

use super::common::*;
use super::go::go_on_map;
use lernr::map::load_map;
use lernr::query::QueryConfig;
use lernr::tasks::ask::{ask, AskConfig, DEFAULT_MIN_MATCH};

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
    #[arg(long, default_value_t = DEFAULT_MIN_MATCH)]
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
    #[arg(long, default_value_t = lernr::map::render::DEFAULT_RAYS_RES)]
    res: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub(super) fn run(args: AskArgs) -> Result<()> {
    use lernr::query::affordance::{AffordanceLlm, OpenAiChat};
    let map = load_map(&args.map)?;
    let vl = vl_for_map(&map, &args.clip)?;
    let mut llm = match args.llm {
        LlmArg::Local => AffordanceLlm::Local(Box::new(lernr::models::llm::LocalLlm::load(
            &args.llm_model,
        )?)),
        LlmArg::Openai => AffordanceLlm::OpenAi(OpenAiChat::from_env()),
    };
    let cfg = AskConfig {
        min_match: args.min_match,
        llm_order: args.llm_order,
        query: QueryConfig::for_model(vl.as_ref(), negatives_arg(&args.negatives), None),
    };
    let json = args.json;
    let outcome = ask(
        &map,
        vl.as_ref(),
        &mut llm,
        &args.request,
        &cfg,
        &|answer, secs| {
            if !json {
                println!("LLM answer ({secs:.2} s): {}", answer.trim());
            }
        },
    )?;
    let mut report = Vec::new();
    for t in &outcome.targets {
        let (item, target, r) = (&t.item, &t.searched, &t.result);
        if let (Some(dir), Some(_)) = (&args.output, r.goal()) {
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
        if let (Some(g), false) = (r.goal(), json) {
            println!(
                "  {item:<20} -> {target:<16} (relevance {:.2}) goal ({:.2}, {:.2}) m, cell {:?}, score {:.3}   preview: lernr go {} \"{target}\" -o go-{}",
                t.relevance,
                g.position_m.0,
                g.position_m.1,
                g.cell,
                g.score,
                args.map.display(),
                target.replace(' ', "_")
            );
        }
        report.push(serde_json::json!({
            "item": item,
            "matched": t.matched,
            "searched": target,
            "relevance": t.relevance,
            "goal": r.goal(),
        }));
    }
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "request": outcome.request,
                "answer": outcome.answer,
                "llm_seconds": outcome.llm_seconds,
                "items": report,
            }))?
        );
    }
    if args.preview {
        let dir = args.output.as_deref().context("--preview needs -o DIR")?;
        match outcome.first_found() {
            Some(t) => {
                let target = &t.searched;
                println!("preview of the way to the {target}:");
                go_on_map(
                    Instant::now(),
                    &args.map,
                    &map,
                    vl.as_ref(),
                    target,
                    lernr::planning::start_position_m(&map, None)?,
                    1,
                    &cfg.query,
                    args.weights,
                    &lernr::tasks::go::GoConfig {
                        render_res: args.res,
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
