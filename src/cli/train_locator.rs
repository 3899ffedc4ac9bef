//! `lernr train-locator`: train the learned localizer's encoders on simulated apartments (feature `train`).

use std::path::PathBuf;

use anyhow::Result;

use super::common::*;
use lernr::models::RnrModel;
use lernr::tasks::train::locator::{locator_data, save_locator, train_locator, LocatorRecipe};

#[derive(clap::Args)]
pub(super) struct TrainLocatorArgs {
    /// Training apartments (train-split layout seeds SEED, SEED + 1, …).
    #[arg(long, default_value_t = LocatorRecipe::default().scenes)]
    scenes: usize,
    #[arg(long, default_value_t = LocatorRecipe::default().first_seed)]
    first_seed: u64,
    /// Queries per apartment, from an independent walk.
    #[arg(long, default_value_t = LocatorRecipe::default().queries)]
    queries: usize,
    #[arg(long, default_value_t = LocatorRecipe::default().epochs)]
    epochs: usize,
    #[arg(long, default_value_t = LocatorRecipe::default().learning_rate)]
    lr: f64,
    /// Seed of the initialisation and the batches.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Apartments simulated at the same time.
    #[arg(long, default_value_t = 2)]
    parallel: usize,
    /// RNR-Map weights (as for build).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Asset folder (as for `sim`).
    #[arg(long)]
    assets: Option<PathBuf>,
    /// Output folder: locator.safetensors, config.json, recipe.json (with the training log).
    #[arg(short, long)]
    output: PathBuf,
}

pub(super) fn run(args: TrainLocatorArgs) -> Result<()> {
    let recipe = LocatorRecipe {
        scenes: args.scenes,
        first_seed: args.first_seed,
        queries: args.queries,
        epochs: args.epochs,
        learning_rate: args.lr,
        seed: args.seed,
        ..LocatorRecipe::default()
    };
    if recipe.scenes == 0 || recipe.queries == 0 || recipe.epochs == 0 {
        anyhow::bail!("--scenes, --queries and --epochs must be at least 1");
    }
    std::fs::create_dir_all(&args.output)?;
    let library = lernr::sim::catalog::AssetLibrary::open(
        args.assets
            .unwrap_or_else(lernr::sim::catalog::default_assets_dir),
    )?;
    let model = RnrModel::load(&lernr::models::rnr::find_weights(args.weights)?)?;
    let mut recipe = recipe;
    recipe.net.cell_size_m = Some(lernr::GridSpec::default().cell_size_m);
    recipe.net.rnr_tensors_sha256 = Some(model.weights.tensors_sha256.clone());
    let t0 = std::time::Instant::now();
    let bar = progress(recipe.scenes as u64, "training apartments", "scenes");
    let mut scenes = locator_data(&library, &model, &recipe, args.parallel, &|done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish_and_clear();
    let queries: usize = scenes.iter().map(|s| s.len()).sum();
    println!(
        "{} apartments, {queries} queries in {:.0} s",
        scenes.len(),
        t0.elapsed().as_secs_f64()
    );
    let bar = progress(0, "training", "steps");
    let (vm, _net, log) = train_locator(&mut scenes, &recipe, &|s, total| {
        bar.set_length(total as u64);
        bar.set_position(s.step as u64 + 1);
        bar.set_message(format!(
            "epoch {} loss {:.3} top-1 {:.2}",
            s.epoch, s.loss, s.top1
        ));
    })?;
    bar.finish_and_clear();
    // Per epoch: mean loss and top-1 among the candidates.
    for epoch in 0..recipe.epochs {
        let steps: Vec<_> = log.iter().filter(|s| s.epoch == epoch).collect();
        let n = steps.len().max(1) as f32;
        println!(
            "epoch {epoch}: loss {:.3}, top-1 among candidates {:.3}",
            steps.iter().map(|s| s.loss).sum::<f32>() / n,
            steps.iter().map(|s| s.top1).sum::<f32>() / n
        );
    }
    let path = save_locator(&vm, &recipe, &log, &args.output)?;
    println!(
        "wrote {} in {:.0} s; its confidence threshold (min_confidence in config.json, now {}) is not \
         calibrated: set it to the score 90% of true validation queries exceed (lernr eval --image-queries \
         --seed 8000 --locator DIR)",
        path.display(),
        t0.elapsed().as_secs_f64(),
        recipe.net.min_confidence
    );
    Ok(())
}
