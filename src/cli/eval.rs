//! `lernr eval`: object-goal search on simulated apartments, like the paper's Table 1.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use super::common::*;
use lernr::core::geometry::GridSpec;
use lernr::map::VlMode;
use lernr::models::RnrModel;
use lernr::query::ScoreMode;

#[derive(clap::Args)]
pub(super) struct EvalArgs {
    /// Number of scenes (seeds SEED, SEED + 1, …).
    #[arg(long, default_value_t = 10)]
    scenes: usize,
    #[arg(long, default_value_t = 7000)]
    seed: u64,
    /// Furniture models: eval (held out from training) or train.
    #[arg(long, default_value = "eval")]
    split: lernr::sim::classes::Split,
    /// Walk length per scene.
    #[arg(long, default_value_t = 500)]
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
    #[arg(long, default_value_t = 2)]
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
        assets,
        output,
    } = args;
    let cfg = lernr::tasks::eval::EvalConfig {
        scenes,
        first_seed: seed,
        split,
        frames,
        // Both resolved with the model in run_eval.
        vl_mode: VlMode::Dense,
        negatives: lernr::query::split_list(&negatives),
        score: ScoreMode::Joint,
        grid: GridSpec::new(128, 0.25)?,
        batch: 8,
    };
    let previews = previews.then_some(lernr::tasks::go::GoConfig {
        render_path: false,
        ..orientation.go_config()
    });
    run_eval(
        &cfg,
        vl_mode,
        score,
        weights,
        &clip,
        parallel,
        previews,
        preview_bound,
        assets,
        &output,
    )
}

#[allow(clippy::too_many_arguments)]
fn run_eval(
    cfg: &lernr::tasks::eval::EvalConfig,
    vl_mode: VlModeArg,
    score: ScoreArg,
    weights: Option<PathBuf>,
    clip: &ClipArgs,
    parallel: usize,
    previews: Option<lernr::tasks::go::GoConfig>,
    preview_bound: bool,
    assets: Option<PathBuf>,
    output: &Path,
) -> Result<()> {
    use lernr::tasks::eval::*;
    if cfg.scenes == 0 || cfg.frames == 0 {
        bail!("--scenes and --frames must be at least 1");
    }
    if cfg.negatives.is_empty() {
        bail!(
            "give at least one negative prompt (the no-negatives variant is always evaluated too)"
        );
    }
    let dir = assets.unwrap_or_else(lernr::sim::catalog::default_assets_dir);
    let library = lernr::sim::catalog::AssetLibrary::open(&dir)?;
    let model = RnrModel::load(&resolve_weights(weights)?)?;
    let vl = load_vl(&clip.source())?;
    let cfg = &lernr::tasks::eval::EvalConfig {
        vl_mode: resolve_vl_mode(vl_mode, vl.as_ref()),
        negatives: resolve_negatives(&cfg.negatives, vl.as_ref()),
        score: resolve_score(score, vl.as_ref()),
        ..cfg.clone()
    };
    std::fs::create_dir_all(output.join("failures"))
        .with_context(|| format!("cannot create {}", output.display()))?;
    let started = Instant::now();
    let bar = ProgressBar::new(cfg.scenes as u64);
    bar.set_style(
        ProgressStyle::with_template("evaluating [{bar:40}] {pos}/{len} scenes, eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let seeds: Vec<u64> = (0..cfg.scenes as u64).map(|i| cfg.first_seed + i).collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(parallel.clamp(1, cfg.scenes))
        .build()
        .context("cannot start the scene threads")?;
    // Scenes run `parallel` at a time; each scene's own work uses the global pool.
    let results: Vec<lernr::Result<SceneResult>> = pool.install(|| {
        seeds
            .par_iter()
            .map(|&seed| {
                let r = evaluate_scene(&library, &model, vl.as_ref(), cfg, seed);
                bar.inc(1);
                r
            })
            .collect()
    });
    bar.finish_and_clear();
    let scenes = results
        .into_iter()
        .zip(&seeds)
        .map(|(r, seed)| r.with_context(|| format!("scene {seed}")))
        .collect::<Result<Vec<_>>>()?;
    let mut report = EvalReport::new(
        cfg,
        &vl.identity().backend,
        scenes,
        started.elapsed().as_secs_f64(),
    );
    if let Some(go_cfg) = &previews {
        let bar = progress(report.scenes.len() as u64, "previews");
        for scene in &report.scenes {
            let checks = check_previews(
                &library,
                &model,
                vl.as_ref(),
                cfg,
                go_cfg,
                scene,
                preview_bound,
            )
            .with_context(|| format!("previews of scene {}", scene.seed))?;
            report.previews.extend(checks);
            bar.inc(1);
        }
        bar.finish_and_clear();
        report.seconds = started.elapsed().as_secs_f64();
    }
    for scene in &report.scenes {
        let (Some(map), Some(layout)) = (&scene.map, &scene.layout) else {
            continue;
        };
        for e in scene
            .episodes
            .iter()
            .filter(|e| e.method == Method::Map && !e.score.success)
        {
            let Some((_, scores)) = scene.heatmaps.iter().find(|(c, _)| *c == e.class) else {
                continue;
            };
            let title = format!(
                "{} seed {} d {:.1} m",
                e.class.phrase(),
                scene.seed,
                e.score.distance_m
            );
            let img = episode_picture(
                map,
                scores,
                &class_footprints(layout, e.class),
                e.goal_xz,
                false,
                &title,
            );
            let path = output.join(format!("failures/{}-{}.png", scene.seed, e.class.name()));
            img.save(&path)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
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
