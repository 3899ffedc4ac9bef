//! `lernr query`: find things on a map by words or a picture.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::common::*;
use lernr::map::load_map;
use lernr::map::LatentMap;
use lernr::query::{QueryConfig, QueryResult, Searcher};
use lernr::vl::VisionLanguage;

#[derive(clap::Args)]
pub(super) struct QueryArgs {
    map: PathBuf,
    /// What to look for; commas separate items searched one after another.
    query: Option<String>,
    /// A picture as the query instead of words.
    #[arg(long)]
    image: Option<PathBuf>,
    #[command(flatten)]
    clip: ClipArgs,
    /// Negative prompts, comma-separated; `auto`: the model's own (CLIP: Le-RNR-Map's; household: floor, wall, ceiling).
    #[arg(long, default_value = AUTO_NEGATIVES)]
    negatives: String,
    /// Score: the model's own (auto), Le-RNR-Map's joint softmax, LERF's pairwise form, or plain cosine.
    #[arg(long, value_enum, default_value_t = ScoreArg::Auto)]
    score: ScoreArg,
    /// Report up to this many candidates (ambiguous queries), best first.
    #[arg(long, default_value_t = 1)]
    candidates: usize,
    /// Further candidates need a score above this; default Le-RNR-Map's 0.6 for the softmax scores, none
    /// for cosine (cosines are not probabilities: up to --candidates are reported).
    #[arg(long)]
    threshold: Option<f32>,
    /// Cells within this radius of a candidate are suppressed before the next, metres.
    #[arg(long, default_value_t = lernr::query::DEFAULT_SUPPRESS_RADIUS_M)]
    radius: f64,
    /// Heatmap PNG (one per item: NAME.png, NAME-2.png, …).
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub(super) fn run(args: QueryArgs) -> Result<()> {
    let QueryArgs {
        map,
        query,
        image,
        clip,
        negatives,
        score,
        candidates,
        threshold,
        radius,
        output,
        json,
    } = args;
    let map_path = &map;
    let map = load_map(map_path)?;
    let vl = vl_for_map(&map, &clip)?;
    let defaults = QueryConfig::for_model(vl.as_ref(), negatives_arg(&negatives), score.mode());
    let cfg = QueryConfig {
        suppress_radius_m: radius,
        threshold: threshold.unwrap_or(defaults.threshold),
        max_candidates: candidates.max(1),
        ..defaults
    };
    run_query(
        map_path,
        &map,
        vl.as_ref(),
        query.as_deref(),
        image.as_deref(),
        cfg,
        output.as_deref(),
        json,
    )
}

#[allow(clippy::too_many_arguments)]
fn run_query(
    _map_path: &Path,
    map: &LatentMap,
    vl: &dyn VisionLanguage,
    query: Option<&str>,
    image: Option<&Path>,
    cfg: QueryConfig,
    output: Option<&Path>,
    json: bool,
) -> Result<()> {
    let searcher = Searcher::new(vl, cfg)?;
    let start = lernr::planning::start_position_m(map, None)?;
    let results: Vec<QueryResult> = match (image, query) {
        (Some(img_path), label) => {
            let img = lernr::core::image::open_image(img_path)
                .map_err(anyhow::Error::msg)
                .with_context(|| format!("reading {}", img_path.display()))?
                .to_rgb8();
            let label = label
                .map(str::to_string)
                .unwrap_or_else(|| img_path.display().to_string());
            vec![searcher.search_image(map, &label, &img, start)?]
        }
        (None, Some(q)) => searcher.search_sequence(map, q, start)?,
        (None, None) => bail!("give a query (words) or --image PICTURE"),
    };
    if let Some(out) = output {
        let observed = &map.vl.as_ref().expect("checked by the searcher").count;
        for (i, r) in results.iter().enumerate() {
            let stars: Vec<(usize, usize)> = r.candidates.iter().map(|g| g.cell).collect();
            let img = lernr::map::picture::score_heatmap(
                map,
                &r.scores,
                observed,
                &stars,
                &format!("\"{}\"", r.query),
            );
            let path = if i == 0 {
                out.to_path_buf()
            } else {
                numbered(out, i + 1)
            };
            img.save(&path)
                .with_context(|| format!("writing {}", path.display()))?;
            if !json {
                println!("wrote {}", path.display());
            }
        }
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    } else {
        for r in &results {
            println!(
                "\"{}\" (from x={:.2}, z={:.2} m):",
                r.query, r.from_m.0, r.from_m.1
            );
            for (i, g) in r.candidates.iter().enumerate() {
                println!(
                    "  #{} cell ({}, {})  x={:.2} z={:.2} m (map frame)  score {:.3}",
                    i + 1,
                    g.cell.0,
                    g.cell.1,
                    g.position_m.0,
                    g.position_m.1,
                    g.score
                );
            }
        }
    }
    Ok(())
}

pub(super) fn numbered(path: &Path, n: usize) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_string())
        .unwrap_or_else(|| "png".into());
    path.with_file_name(format!("{stem}-{n}.{ext}"))
}
