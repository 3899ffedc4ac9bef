//! `lernr train-vl`: train the household image tower (cargo feature `train`).

use std::path::PathBuf;

use anyhow::{Context, Result};

use super::common::*;
use lernr::sim::catalog::AssetLibrary;
use lernr::tasks::train::household::*;
use lernr::tasks::train::{eval_data, TrainRecipe};

#[derive(clap::Args)]
pub(super) struct TrainVlArgs {
    /// Output weights (safetensors).
    #[arg(short, long)]
    output: PathBuf,
    #[arg(long, default_value_t = TrainRecipe::default().seed)]
    seed: u64,
    /// Number of training scenes (seeds 1000, 1001, …).
    #[arg(long, default_value_t = TrainRecipe::default().scenes)]
    scenes: usize,
    /// Walk length per training scene; every third frame is used.
    #[arg(long, default_value_t = TrainRecipe::default().frames)]
    frames: usize,
    /// Object-centred views per object and training scene (class balance, many sides of each model).
    #[arg(long, default_value_t = TrainRecipe::default().views)]
    views: usize,
    #[arg(long, default_value_t = TrainRecipe::default().epochs)]
    epochs: usize,
    #[arg(long, default_value_t = TrainRecipe::default().batch)]
    batch: usize,
    #[arg(long, default_value_t = TrainRecipe::default().learning_rate)]
    lr: f64,
    /// AdamW's decoupled weight decay (0.05: the shipped recipe).
    #[arg(long, default_value_t = TrainRecipe::default().weight_decay)]
    weight_decay: f64,
    /// Probability that an object crop's background is replaced by a random training frame (0: the shipped
    /// recipe; 0.5 measured worse, see the model card).
    #[arg(long, default_value_t = TrainRecipe::default().background_swap, value_parser = probability)]
    background_swap: f64,
    /// Also train the dense head on the object crops (the object's patches labelled with its class), so it
    /// sees objects at crop scale too.
    #[arg(long)]
    crop_patches: bool,
    /// Probability that a piece of furniture of a training apartment is shown in other colours (a random hue
    /// rotation, saturation and brightness, the same in all its frames), so that shape rather than colour
    /// decides (0: the shipped recipe; 0.5 measured no better, see the model card).
    #[arg(long = "recolour", default_value_t = TrainRecipe::default().recolour_prob, value_parser = probability)]
    recolour_prob: f64,
    /// Largest per-axis scale factor of the training furniture against its catalogue size: width, height
    /// and depth of every piece each scaled by a factor drawn log-uniformly in [1/s, s], so the model sees
    /// other proportions than the catalogue's (1: catalogue sizes; evaluation scenes always use them).
    #[arg(long, default_value_t = TrainRecipe::default().furniture_stretch, value_parser = stretch_factor)]
    stretch: f64,
    /// Share of each class's training models the training apartments draw from, in (0, 1]: the first
    /// ⌈share · n⌉ (at least one) of the class's n models (1: all of them, the shipped recipe; an ablation
    /// of how held-out accuracy grows with the number of distinct models per class; evaluation scenes
    /// always draw from all).
    #[arg(long, default_value_t = TrainRecipe::default().model_share, value_parser = model_share, allow_negative_numbers = true)]
    model_share: f64,
    /// Evaluation scenes (seeds --eval-seed, --eval-seed + 1, …).
    #[arg(long, default_value_t = 8)]
    eval_scenes: usize,
    /// Walk length per evaluation scene; every third frame is used.
    #[arg(long, default_value_t = 300)]
    eval_frames: usize,
    /// First layout seed of the evaluation scenes.
    #[arg(long, default_value_t = 5000)]
    eval_seed: u64,
    /// Split of the evaluation scenes' furniture: `eval` (held-out models) or `train` (the training
    /// models in other apartments, e.g. `--eval-seed 1100`: the generalisation gap).
    #[arg(long, default_value = "eval")]
    eval_split: lernr::sim::classes::Split,
    /// Object-centred views per object in the evaluation scenes too (crops of every class present), on
    /// top of the walk frames.
    #[arg(long, default_value_t = 0)]
    eval_views: usize,
    /// Render new training apartments for every epoch after the first (same count, walks and views;
    /// layout seeds `train_scene_seed`) instead of showing the first epoch's images again.
    #[arg(long)]
    fresh_scenes: bool,
    /// Evaluate the weights at --output instead of training them.
    #[arg(long)]
    evaluate_only: bool,
    /// After every epoch: evaluate on the evaluation scenes (printed) and keep that epoch's weights as
    /// `OUTPUT.epochK.safetensors` (learning curves; `--evaluate-only` on a kept file scores it on other
    /// scenes).
    #[arg(long)]
    epoch_evals: bool,
    /// The tower's architecture (a household VL `config.json`); default: the shipped architecture when
    /// training, the `config.json` beside --output when evaluating. Training writes it beside --output.
    #[arg(long)]
    model_config: Option<PathBuf>,
    /// Train heads on a pretrained backbone instead of the from-scratch CNN (v3 on: `efficientnet-lite0`;
    /// `-lite1`, `-lite2` are larger; fetched by scripts/fetch-efficientnet.sh [--variant lite1|lite2], read
    /// from the folder of that name beside --output's folder or $LERNR_EFFICIENTNET): the backbone's features
    /// are computed once per augmented copy, then `--epochs` passes over the labelled patches train the heads.
    #[arg(
        long,
        value_parser = lernr::models::efficientnet_lite::EFFICIENTNET_LITE_NAMES,
        conflicts_with = "model_config"
    )]
    backbone: Option<String>,
    /// With --backbone: hidden width of the heads' MLP (0: linear heads).
    #[arg(long, default_value_t = TrainRecipe::default().head_hidden, requires = "backbone")]
    head_hidden: usize,
    /// With --backbone: fine-tune the backbone's blocks from this one on (stride-1 blocks after the tap:
    /// 12–15 for EfficientNet-Lite0, 16–20 for Lite1 / Lite2) and its head convolution together with the
    /// heads; their weights are saved with the heads.
    #[arg(long, requires = "backbone")]
    tune_from: Option<usize>,
    /// Learning rate of the fine-tuned backbone blocks (--tune-from).
    #[arg(long, default_value_t = TrainRecipe::default().backbone_learning_rate)]
    backbone_lr: f64,
    /// Write the recipe these flags describe (`recipe.json` beside --output, as training does) and stop.
    #[arg(long, conflicts_with = "evaluate_only")]
    recipe_only: bool,
    /// MiniLM folder.
    #[arg(long, default_value = lernr::models::minilm::DEFAULT_MINILM_DIR)]
    minilm: PathBuf,
    #[arg(long)]
    assets: Option<PathBuf>,
    #[command(flatten)]
    furniture: FurnitureArgs,
}

pub(super) fn run(args: TrainVlArgs) -> Result<()> {
    let recipe = TrainRecipe {
        seed: args.seed,
        scenes: args.scenes,
        frames: args.frames,
        views: args.views,
        epochs: args.epochs,
        batch: args.batch,
        learning_rate: args.lr,
        weight_decay: args.weight_decay,
        background_swap: args.background_swap,
        crop_patches: args.crop_patches,
        recolour_prob: args.recolour_prob,
        furniture_stretch: args.stretch,
        model_share: args.model_share,
        fresh_scenes: args.fresh_scenes,
        backbone: args.backbone.clone(),
        head_hidden: args.head_hidden,
        tune_from: args.tune_from,
        backbone_learning_rate: args.backbone_lr,
        furniture: args.furniture.sources(),
    };
    let output = &args.output;
    let weights_dir = output
        .parent()
        .map(std::path::Path::to_path_buf)
        .unwrap_or_default();
    if args.recipe_only {
        create_dir(&weights_dir)?;
        let path = recipe.write(&weights_dir)?;
        println!("wrote {}", path.display());
        return Ok(());
    }
    keep_freed_memory();
    let dir = args
        .assets
        .clone()
        .unwrap_or_else(lernr::sim::catalog::default_assets_dir);
    let library = AssetLibrary::open_with(&dir, &recipe.furniture)?;
    if !recipe.furniture.is_empty() {
        println!(
            "training furniture: {} ({} training-only pieces)",
            recipe.furniture.describe(),
            library.extra.len()
        );
    }
    let text = lernr::models::minilm::MiniLmTextTower::load(&args.minilm)?;
    let (model, backbone_net) = recipe.tower_config(
        args.model_config.as_deref(),
        args.evaluate_only,
        &weights_dir,
    )?;
    let device = candle_core::Device::Cpu;
    let labels = label_embeddings(&text, &device)?;
    let t0 = std::time::Instant::now();
    let eval = eval_data(
        args.eval_split,
        args.eval_seed,
        args.eval_scenes,
        args.eval_frames,
        args.eval_views,
    );
    let (eval_frames, eval_crops) = collect_samples(&library, &eval, &model)?;
    let trained = if args.evaluate_only {
        let tower = lernr::tasks::train::load_tower(output, &model, backbone_net.as_ref())?;
        Trained {
            tower,
            frames: 0,
            crops: 0,
            seconds: 0.0,
        }
    } else {
        let (train_frames, train_crops) = collect_samples(&library, &recipe.train_data(0), &model)?;
        println!(
            "data: {} train frames + {} crops, {} eval frames + {} crops ({:.1} s)",
            train_frames.len(),
            train_crops.len(),
            eval_frames.len(),
            eval_crops.len(),
            t0.elapsed().as_secs_f64()
        );
        create_dir(&weights_dir)?;
        let config_path = output.with_file_name("config.json");
        std::fs::write(&config_path, serde_json::to_string_pretty(&model)? + "\n")
            .with_context(|| format!("cannot write {}", config_path.display()))?;
        recipe.write(&weights_dir)?;
        let samples = Samples {
            train: (&train_frames, &train_crops),
            eval: (&eval_frames, &eval_crops),
            labels: &labels,
        };
        match &backbone_net {
            Some(net) => train_on_backbone(&recipe, &model, net, &samples, output)?,
            None => train_from_scratch(
                &recipe,
                &model,
                &library,
                &samples,
                output,
                args.epoch_evals,
            )?,
        }
    };
    let synonyms = synonym_embeddings(&text, &device)?;
    report(
        &args,
        &trained,
        (&eval_frames, &eval_crops),
        &labels,
        &synonyms,
    )
}

/// A trained (or read back) tower, with the counts and time it was trained with.
struct Trained {
    tower: lernr::models::household::HouseholdImageTower,
    frames: usize,
    crops: usize,
    seconds: f64,
}

/// The samples a training run works on: training and evaluation frames and crops, the label embeddings.
struct Samples<'a> {
    train: (&'a [Sample], &'a [Sample]),
    eval: (&'a [Sample], &'a [Sample]),
    labels: &'a candle_core::Tensor,
}

/// The record of a tower trained on `samples` in `seconds`.
fn trained(
    tower: lernr::models::household::HouseholdImageTower,
    samples: &Samples,
    seconds: f64,
) -> Trained {
    Trained {
        tower,
        frames: samples.train.0.len(),
        crops: samples.train.1.len(),
        seconds,
    }
}

fn create_dir(dir: &std::path::Path) -> Result<()> {
    if !dir.as_os_str().is_empty() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    Ok(())
}

/// Heads on a frozen (or partly fine-tuned) backbone: features computed once per augmented copy, then the
/// recipe's passes; the weights saved to `output`.
fn train_on_backbone(
    recipe: &TrainRecipe,
    model: &lernr::models::household::HouseholdVlConfig,
    net: &std::sync::Arc<lernr::models::efficientnet_lite::EfficientNetLite>,
    samples: &Samples,
    output: &std::path::Path,
) -> Result<Trained> {
    let t1 = std::time::Instant::now();
    let bar = progress(0, "training heads", "steps");
    let (frames, crops) = samples.train;
    let (vm, tower) = train_heads(
        frames,
        crops,
        samples.labels,
        model,
        &recipe.train_config(),
        net.clone(),
        &|patches, crops| {
            eprintln!(
                "backbone features: {patches} labelled patches, {crops} crop copies ({:.0} s)",
                t1.elapsed().as_secs_f64()
            )
        },
        &|epoch, step, total, loss| {
            bar.set_length(total as u64);
            log_step(&bar, t1, (epoch, step, total), loss, 100);
        },
    )?;
    bar.finish_and_clear();
    let seconds = t1.elapsed().as_secs_f64();
    println!("trained the heads in {seconds:.0} s (features included)");
    save(&vm, output)?;
    Ok(trained(tower, samples, seconds))
}

/// The from-scratch CNN: the recipe's epochs (on new apartments each epoch with `fresh_scenes`), the weights
/// saved after each (and with `epoch_evals` kept per epoch and evaluated).
fn train_from_scratch(
    recipe: &TrainRecipe,
    model: &lernr::models::household::HouseholdVlConfig,
    library: &AssetLibrary,
    samples: &Samples,
    output: &std::path::Path,
    epoch_evals: bool,
) -> Result<Trained> {
    let (frames, crops) = samples.train;
    let cfg = recipe.train_config();
    let epoch_data = |epoch: usize| {
        let t = std::time::Instant::now();
        let data = recipe.train_data(epoch);
        let samples = collect_samples(library, &data, model)?;
        eprintln!(
            "epoch {epoch} data: {} frames + {} crops from scenes {}…{} ({:.1} s)",
            samples.0.len(),
            samples.1.len(),
            data.first_seed,
            data.first_seed + recipe.scenes as u64 - 1,
            t.elapsed().as_secs_f64()
        );
        Ok(samples)
    };
    let fresh_data: Option<EpochData> = recipe.fresh_scenes.then_some(&epoch_data);
    let steps = planned_steps(frames, crops, &cfg);
    let bar = progress(steps as u64, "training", "steps");
    let t1 = std::time::Instant::now();
    let (vm, tower) = train(
        frames,
        crops,
        fresh_data,
        samples.labels,
        model,
        &cfg,
        &|epoch, step, loss| log_step(&bar, t1, (epoch, step, steps), loss, 50),
        &|epoch, vars| {
            save(vars, output)?;
            eprintln!("epoch {epoch} done, saved {}", output.display());
            if epoch_evals {
                let kept = output.with_extension(format!("epoch{epoch}.safetensors"));
                save(vars, &kept)?;
                let vb = candle_nn::VarBuilder::from_varmap(
                    vars,
                    candle_core::DType::F32,
                    &candle_core::Device::Cpu,
                );
                let tower = lernr::models::household::HouseholdImageTower::new(vb, model)?;
                let (eval_frames, eval_crops) = samples.eval;
                let acc = evaluate(&tower, eval_frames, eval_crops, samples.labels)?;
                println!(
                    "epoch {epoch} eval: crop top-1 {:.3}, patch accuracy {:.3} (object patches {:.3}); \
                     weights kept as {}",
                    acc.crop_top1,
                    acc.patch,
                    acc.object_patch,
                    kept.display()
                );
            }
            Ok(())
        },
    )?;
    bar.finish_and_clear();
    let seconds = t1.elapsed().as_secs_f64();
    println!("trained {steps} steps in {seconds:.0} s");
    save(&vm, output)?;
    Ok(trained(tower, samples, seconds))
}

/// One training step on the progress bar, and every `every` steps a line on stderr when the bar is hidden (not
/// a terminal).
fn log_step(
    bar: &indicatif::ProgressBar,
    started: std::time::Instant,
    (epoch, step, total): (usize, usize, usize),
    loss: f32,
    every: usize,
) {
    bar.inc(1);
    bar.set_message(format!("epoch {epoch} loss {loss:.3}"));
    if bar.is_hidden() && step % every == 0 {
        eprintln!(
            "step {step}/{total} (epoch {epoch}) loss {loss:.3}, {:.0} s",
            started.elapsed().as_secs_f64()
        );
    }
}

/// Evaluates the tower on the evaluation samples (class names and synonyms), writes the report beside the
/// weights and prints it with each class's most frequent confusion.
fn report(
    args: &TrainVlArgs,
    trained: &Trained,
    (eval_frames, eval_crops): (&[Sample], &[Sample]),
    labels: &candle_core::Tensor,
    synonyms: &candle_core::Tensor,
) -> Result<()> {
    let acc = evaluate(&trained.tower, eval_frames, eval_crops, labels)?;
    let syn = evaluate(&trained.tower, eval_frames, eval_crops, synonyms)?;
    let report = serde_json::json!({ "class_names": &acc, "synonyms": &syn,
        "train_frames": trained.frames, "train_crops": trained.crops,
        "eval_frames": eval_frames.len(), "eval_crops": eval_crops.len(),
        "eval_scenes": args.eval_scenes, "eval_views_per_object": args.eval_views,
        "train_seconds": trained.seconds });
    let report_path = if args.evaluate_only {
        args.output.with_extension(format!(
            "eval-{}{}-{}x{}.json",
            args.eval_split.name(),
            args.eval_seed,
            args.eval_scenes,
            args.eval_views
        ))
    } else {
        args.output.with_extension("eval.json")
    };
    std::fs::write(&report_path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("cannot write {}", report_path.display()))?;
    for (what, acc) in [("class names", &acc), ("synonyms", &syn)] {
        println!(
            "eval ({what}): crop top-1 {:.3}, patch accuracy {:.3} (object patches {:.3})",
            acc.crop_top1, acc.patch, acc.object_patch
        );
    }
    for (k, ((name, cc, ct, pc, pt), (_, sc, _, spc, _))) in
        acc.per_class.iter().zip(&syn.per_class).enumerate()
    {
        // The class this one's crops are most often mistaken for.
        let confused = acc
            .crop_confusion
            .get(k)
            .and_then(|row| {
                row.iter()
                    .enumerate()
                    .filter(|&(j, &n)| j != k && n > 0)
                    .max_by_key(|&(j, &n)| (n, std::cmp::Reverse(j)))
            })
            .map(|(j, n)| format!(", most often taken for {} ({n})", acc.per_class[j].0))
            .unwrap_or_default();
        println!("  {name:<16} crops {cc:>4}/{ct:<4} (synonym {sc:>4}) patches {pc:>5}/{pt:<5} (synonym {spc:>5}){confused}");
    }
    Ok(())
}

/// A number in `range` (clap value parsers); `what` names it in the error ("a probability").
#[cfg(feature = "train")]
fn number_in(
    s: &str,
    range: std::ops::RangeInclusive<f64>,
    what: &str,
) -> std::result::Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|e| format!("{s:?} is not a number: {e}"))?;
    if range.contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "{v} is not {what} in [{}, {}]",
            range.start(),
            range.end()
        ))
    }
}

/// A probability in [0, 1] (clap value parser).
#[cfg(feature = "train")]
fn probability(s: &str) -> std::result::Result<f64, String> {
    number_in(s, 0.0..=1.0, "a probability")
}

/// A furniture stretch factor for `train-vl --stretch`: in [1, MAX_FURNITURE_STRETCH].
#[cfg(feature = "train")]
fn stretch_factor(s: &str) -> std::result::Result<f64, String> {
    number_in(
        s,
        1.0..=lernr::sim::layout::MAX_FURNITURE_STRETCH,
        "a stretch factor",
    )
}

/// A share of each class's models for `train-vl --model-share`: in (0, 1].
#[cfg(feature = "train")]
fn model_share(s: &str) -> std::result::Result<f64, String> {
    number_in(s, 0.0..=1.0, "a share of the models")
        .ok()
        .filter(|&v| v > 0.0)
        .ok_or_else(|| format!("{s} is not a share of the models in (0, 1] (1: all of them)"))
}

/// Training allocates and frees many large tensors per step: keep freed memory in the heap instead of returning
/// it to the kernel, whose page faults on reuse cost a third of a fine-tuning step. Blocks over glibc's mmap
/// threshold were unmapped at every free (from block 14: 1.3 → 0.8 s per step with `MALLOC_MMAP_THRESHOLD_` set),
/// and the heap's top was trimmed whenever a step freed more than the trim threshold (from block 12 a step frees
/// 1.7 GB: with a 1 GiB threshold 125,000 page faults per CPU-second, with trimming off 1,700). Elsewhere a no-op.
#[cfg(feature = "train")]
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; called before the training allocates.
    unsafe {
        // 32 MiB: glibc's largest mmap threshold (a step's tensors are up to 12 MB).
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        // Never trim (-1): a fine-tuning step from block 12 frees 1.7 GB at its end, and regrowing the heap
        // page by page cost a third of the step; any finite threshold only moves that to bigger steps.
        libc::mallopt(libc::M_TRIM_THRESHOLD, -1);
    }
}
