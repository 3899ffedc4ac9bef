//! `lernr eval`: object-goal search on simulated apartments, like the paper's Table 1.

use std::path::PathBuf;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use super::common::*;
use lernr::models::RnrModel;
use lernr::query::QueryConfig;
use lernr::tasks::eval::{
    evaluate, evaluate_image_queries, EvalConfig, EvalProgress, EvalRun, ImageEvalConfig,
};

#[derive(clap::Args)]
pub(super) struct EvalArgs {
    /// Number of scenes (seeds SEED, SEED + 1, …).
    #[arg(long, default_value_t = lernr::tasks::eval::DEFAULT_EVAL_SCENES)]
    scenes: usize,
    #[arg(long, default_value_t = lernr::tasks::eval::DEFAULT_EVAL_FIRST_SEED)]
    seed: u64,
    /// Furniture models: eval (held out from training) or train.
    #[arg(long, default_value = "eval")]
    split: lernr::sim::classes::Split,
    /// Walk length per scene.
    #[arg(long, default_value_t = lernr::tasks::eval::DEFAULT_EVAL_FRAMES)]
    frames: usize,
    /// RNR-Map weights (as for build).
    #[arg(long)]
    weights: Option<PathBuf>,
    #[command(flatten)]
    clip: ClipArgs,
    #[arg(long, value_enum, default_value_t = VlModeArg::Dense)]
    vl_mode: VlModeArg,
    /// Negative prompts of the map query, comma-separated; `auto`: the model's own.
    #[arg(long, default_value = AUTO_NEGATIVES)]
    negatives: String,
    /// Score of the map query: the model's own (auto), joint, pairwise or cosine.
    #[arg(long, value_enum, default_value_t = ScoreArg::Auto)]
    score: ScoreArg,
    /// Scenes evaluated at the same time (memory: ~0.5 GB each).
    #[arg(long, default_value_t = lernr::tasks::eval::DEFAULT_PARALLEL_SCENES)]
    parallel: usize,
    /// Also plan paths to the successful ObjectNav-class goals, search the final heading and check both
    /// against the simulator (about 2 s per query).
    #[arg(long)]
    previews: bool,
    /// With --previews: also find, from true renders, the best view from any end the path could have
    /// taken (every reachable map cell within 1 m of the goal cell, facing each object of the class): an
    /// upper bound of what planning could see (a few thousand renders per preview, ~10 s each).
    #[arg(long, requires = "previews")]
    preview_bound: bool,
    #[command(flatten)]
    orientation: OrientationArgs,
    /// Evaluate image-goal localization instead (`lernr locate`): queries from a second, independent walk
    /// through each apartment, against the map of the first; the baselines on the same queries.
    #[arg(long, conflicts_with_all = ["previews", "preview_bound"])]
    image_queries: bool,
    /// With --image-queries: queries per apartment.
    #[arg(long, default_value_t = lernr::tasks::eval::DEFAULT_IMAGE_QUERIES, requires = "image_queries")]
    queries: usize,
    #[command(flatten)]
    locate: LocateSearchArgs,
    /// Asset folder (as for `sim`).
    #[arg(long)]
    assets: Option<PathBuf>,
    /// Output folder: results.md, results.json, failures/*.png.
    #[arg(short, long)]
    output: PathBuf,
}

pub(super) fn run(args: EvalArgs) -> Result<()> {
    let EvalArgs {
        scenes,
        seed,
        split,
        frames,
        weights,
        clip,
        vl_mode,
        negatives,
        score,
        parallel,
        previews,
        preview_bound,
        orientation,
        image_queries,
        queries,
        locate,
        assets,
        output,
    } = args;
    lernr::tasks::eval::check_request(scenes, frames, negatives_arg(&negatives).as_deref())?;
    let library = lernr::sim::catalog::AssetLibrary::open(
        assets.unwrap_or_else(lernr::sim::catalog::default_assets_dir),
    )?;
    let model = RnrModel::load(&lernr::models::rnr::find_weights(weights)?)?;
    let vl = load_vl(&clip.source())?;
    let query = QueryConfig::for_model(vl.as_ref(), negatives_arg(&negatives), score.mode());
    let cfg = EvalConfig {
        vl_mode: resolve_vl_mode(vl_mode, vl.as_ref()),
        negatives: query.negatives,
        score: query.mode,
        ..EvalConfig::for_model(vl.as_ref(), scenes, seed, split, frames)
    };
    let run = EvalRun {
        parallel,
        previews: previews.then_some(lernr::tasks::go::GoConfig {
            render_path: false,
            ..orientation.go_config()
        }),
        preview_bound,
    };
    // The output folder first: a mistyped -o should not be found out after hours of scenes.
    std::fs::create_dir_all(output.join("failures"))
        .with_context(|| format!("cannot create {}", output.display()))?;
    if image_queries {
        let cfg = ImageEvalConfig {
            scenes: cfg,
            queries,
            locate: locate.config(),
        };
        let net = locate.learned()?;
        return run_image_queries(
            &library,
            &model,
            vl.as_ref(),
            net.as_ref(),
            &cfg,
            parallel,
            &output,
        );
    }
    let scene_bar = ProgressBar::new(cfg.scenes as u64);
    scene_bar.set_style(
        ProgressStyle::with_template("evaluating [{bar:40}] {pos}/{len} scenes, eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let preview_bar = progress(0, "previews", "scenes");
    preview_bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    let report = evaluate(&library, &model, vl.as_ref(), &cfg, &run, &|p| match p {
        EvalProgress::Scenes { done, .. } => {
            scene_bar.set_position(done as u64);
            if done == cfg.scenes {
                scene_bar.finish_and_clear();
            }
        }
        EvalProgress::Previews { done, total } => {
            if done == 1 {
                preview_bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
            }
            preview_bar.set_length(total as u64);
            preview_bar.set_position(done as u64);
        }
    })?;
    preview_bar.finish_and_clear();
    for (name, img) in report.failure_pictures() {
        let path = output.join("failures").join(name);
        img.save(&path)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let md = report.markdown();
    std::fs::write(output.join("results.md"), &md)
        .with_context(|| format!("cannot write {}", output.join("results.md").display()))?;
    std::fs::write(
        output.join("results.json"),
        serde_json::to_string_pretty(&report)?,
    )
    .with_context(|| format!("cannot write {}", output.join("results.json").display()))?;
    println!("{md}");
    println!(
        "{} scenes in {:.0} s; tables in {}",
        report.seeds.len(),
        report.seconds,
        output.join("results.md").display()
    );
    Ok(())
}

fn run_image_queries(
    library: &lernr::sim::catalog::AssetLibrary,
    model: &RnrModel,
    vl: &dyn lernr::vl::VisionLanguage,
    net: Option<&lernr::models::locator::LocatorNet>,
    cfg: &ImageEvalConfig,
    parallel: usize,
    output: &std::path::Path,
) -> Result<()> {
    let bar = progress(cfg.scenes.scenes as u64, "image queries", "scenes");
    let report = evaluate_image_queries(library, model, vl, net, cfg, parallel, &|done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish_and_clear();
    for (name, img) in &report.failures {
        let path = output.join("failures").join(name);
        img.save(&path)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let md = report.markdown();
    for (name, text) in [
        ("results.md", md.clone()),
        ("results.json", serde_json::to_string_pretty(&report)?),
    ] {
        std::fs::write(output.join(name), text)
            .with_context(|| format!("cannot write {}", output.join(name).display()))?;
    }
    println!("{md}");
    println!(
        "{} scenes in {:.0} s; tables in {}, failed queries drawn in {}",
        report.seeds.len(),
        report.seconds,
        output.join("results.md").display(),
        output.join("failures").display()
    );
    Ok(())
}
