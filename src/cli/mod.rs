//! Command-line interface: `lernr build | render | info | convert`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use lernr::core::geometry::pose::{yaw_of, PoseArg};
use lernr::core::geometry::GridSpec;
use lernr::core::trajectory::Trajectory;
use lernr::map::render::render_view;
use lernr::map::{load_map, save_map, FusionMode, LatentMap, MapBuilder, NavConfig, VlMode};
use lernr::models::RnrModel;
use lernr::query::{QueryConfig, QueryResult, ScoreMode, Searcher};
use lernr::vl::{VisionLanguage, VlSource};
use rayon::prelude::*;

/// Environment variable naming the default RNR-Map weights file.
const WEIGHTS_ENV: &str = "LERNR_RNR_WEIGHTS";

#[derive(Parser)]
#[command(
    name = "lernr",
    version,
    about = "Le-RNR-Map in pure Rust: renderable neural radiance maps from RGB-D trajectories"
)]
struct Cli {
    /// More log output (-v info, -vv debug).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Worker threads (default: all cores, or RAYON_NUM_THREADS).
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum FusionArg {
    /// Exact per-cell mean of all pixel latents (default).
    Mean,
    /// RNR-Map's embed_obs arithmetic, pseudo-count quirk included.
    RnrCompat,
}

#[derive(Clone, Copy, ValueEnum)]
enum VlModeArg {
    /// The model's own (`VisionLanguage::default_vl_mode`): dense for the household model, global for CLIP.
    Auto,
    /// One embedding per frame into every cell it sees (Le-RNR-Map).
    Global,
    /// Per-pixel dense (MaskCLIP) features.
    Dense,
}

fn resolve_vl_mode(arg: VlModeArg, vl: &dyn VisionLanguage) -> VlMode {
    match arg {
        VlModeArg::Auto => vl.default_vl_mode(),
        VlModeArg::Global => VlMode::Global,
        VlModeArg::Dense => VlMode::Dense,
    }
}

/// `--negatives auto`: the backend's own default negatives ([`VisionLanguage::default_negatives`]).
const AUTO_NEGATIVES: &str = "auto";

/// The negatives to use: the backend's defaults for `auto`, else the list given.
fn resolve_negatives(given: &[String], vl: &dyn VisionLanguage) -> Vec<String> {
    if given.len() == 1 && given[0] == AUTO_NEGATIVES {
        vl.default_negatives()
    } else {
        given.to_vec()
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum LlmArg {
    Local,
    Openai,
}

#[derive(Clone, Copy, ValueEnum)]
enum ScoreArg {
    /// The model's own (`VisionLanguage::default_text_score`: CLIP and household v2 joint, household v3 cosine).
    Auto,
    Joint,
    Pairwise,
    /// Plain cosine with the query (negatives unused).
    Cosine,
}

/// The score mode an argument asks for, `auto` resolved with the model.
fn resolve_score(arg: ScoreArg, vl: &dyn VisionLanguage) -> ScoreMode {
    match arg {
        ScoreArg::Auto => vl.default_text_score(),
        ScoreArg::Joint => ScoreMode::Joint,
        ScoreArg::Pairwise => ScoreMode::Pairwise,
        ScoreArg::Cosine => ScoreMode::Cosine,
    }
}

/// How `go` and `eval --previews` turn the final view towards the object.
#[derive(clap::Args, Clone, Copy)]
struct OrientationArgs {
    /// Orientation search window around the bearing of the object found on the map, degrees: 0 faces it (no
    /// search), 360 is the paper's full turn.
    #[arg(long, default_value_t = lernr::tasks::go::DEFAULT_HEADING_WINDOW_DEG)]
    heading_window: f64,
    /// Also try the pitches 0°, −20°, −40° at the chosen heading and keep the view whose centre matches the
    /// query best (default: look down at the object's height as the map has it).
    #[arg(long)]
    pitch_search: bool,
    /// Choose the path's end and the final view by distance alone (facing the object's centre at its aim
    /// height), without predicting on the map how much of the view the object fills.
    #[arg(long)]
    no_view_planning: bool,
}

impl OrientationArgs {
    /// The default go settings with these orientation flags.
    fn go_config(self) -> lernr::tasks::go::GoConfig {
        lernr::tasks::go::GoConfig {
            heading_window_deg: self.heading_window,
            search_pitch: self.pitch_search,
            view_planning: !self.no_view_planning,
            ..Default::default()
        }
    }
}

/// Which vision-language model: lernr's household model by default, CLIP with --clip.
#[derive(clap::Args, Clone)]
struct ClipArgs {
    /// CLIP model folder (model.safetensors, config.json, tokenizer.json) — Hugging Face CLIPModel layout.
    /// Without it, lernr's household model is used.
    #[arg(long = "clip")]
    clip_dir: Option<PathBuf>,
    /// Household model folder (image_tower.safetensors, config.json); default models/household-vl, or the
    /// folder recorded in the map.
    #[arg(long)]
    household: Option<PathBuf>,
    /// all-MiniLM-L6-v2 folder (the household model's text tower).
    #[arg(long, default_value = lernr::models::minilm::DEFAULT_MINILM_DIR)]
    minilm: PathBuf,
    /// CLIP tokenizer.json, when the model folder has none.
    #[arg(long)]
    tokenizer: Option<PathBuf>,
    /// Input side for dense features (a multiple of the patch size; default the model's image size).
    #[arg(long)]
    dense_size: Option<usize>,
}

#[derive(Subcommand)]
enum ClipCommand {
    /// Text embeddings: cosine similarities printed, or `text_embeds` written with -o.
    Text {
        #[command(flatten)]
        clip: ClipArgs,
        texts: Vec<String>,
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
    /// Image embeddings (`image_embeds`) or dense features (`dense` [N, H, W, D]) of pictures; with --text,
    /// cosine similarities to those texts.
    Image {
        #[command(flatten)]
        clip: ClipArgs,
        images: Vec<PathBuf>,
        #[arg(long)]
        dense: bool,
        /// Input side for --dense (default the model's image size).
        #[arg(long)]
        size: Option<usize>,
        /// Texts to compare with.
        #[arg(long)]
        text: Vec<String>,
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum Command {
    /// Build a latent map from a lernr-trajectory/1 folder.
    Build {
        /// Trajectory folder (holding trajectory.json).
        trajectory: PathBuf,
        /// Output map file (safetensors).
        #[arg(short, long)]
        output: PathBuf,
        /// RNR-Map weights (.ckpt or .safetensors); default: $LERNR_RNR_WEIGHTS, then models/rnr/autoenc_large.*
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Grid cells per side.
        #[arg(long, default_value_t = 128)]
        grid_size: usize,
        /// Cell size in metres (the decoder was trained with 0.25).
        #[arg(long, default_value_t = 0.25)]
        cell_size: f64,
        /// Frames encoded per batch.
        #[arg(long, default_value_t = 8)]
        batch: usize,
        /// How frames are merged into cells.
        #[arg(long, value_enum, default_value_t = FusionArg::Mean)]
        fusion: FusionArg,
        /// Camera height above the floor, metres (navigation statistics).
        #[arg(long, default_value_t = 1.25)]
        camera_height: f64,
        /// Robot height, metres: points between floor and this height are obstacles.
        #[arg(long, default_value_t = 1.5)]
        robot_height: f64,
        #[command(flatten)]
        clip: ClipArgs,
        /// How vision-language codes enter the map.
        #[arg(long, value_enum, default_value_t = VlModeArg::Auto)]
        vl_mode: VlModeArg,
        /// Build RNR-Map codes only (no language search).
        #[arg(long)]
        no_vl: bool,
    },
    /// Find things on a map by words ("couch"; "chair, couch" searches in order) or by a picture.
    Query {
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
    },
    /// Embed texts or images with the vision-language model (household by default, CLIP with --clip), to debug prompts.
    #[command(subcommand)]
    Clip(ClipCommand),
    /// Render RGB (and depth) of a pose from a map.
    Render {
        /// Map file.
        map: PathBuf,
        /// Camera pose: 'x,z,yaw_deg' in the map frame, or 16 numbers (row-major camera_to_world in the
        /// trajectory's world frame).
        #[arg(long, allow_hyphen_values = true)]
        pose: String,
        /// Output RGB PNG.
        #[arg(short, long)]
        output: PathBuf,
        /// Also write depth as a 16-bit PNG in millimetres.
        #[arg(long)]
        depth: Option<PathBuf>,
        /// Also write depth as a colour-mapped PNG for viewing.
        #[arg(long)]
        depth_preview: Option<PathBuf>,
        /// Also write rgb, depth and opacity as safetensors.
        #[arg(long)]
        raw: Option<PathBuf>,
        /// Rays per side (64 is RNR-Map's render resolution for the large model).
        #[arg(long, default_value_t = 64)]
        res: usize,
        /// RNR-Map weights; default: those recorded in the map, then the default search.
        #[arg(long)]
        weights: Option<PathBuf>,
    },
    /// Describe a map file.
    Info {
        map: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Convert a PyTorch RNR-Map checkpoint to safetensors.
    Convert {
        checkpoint: PathBuf,
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Simulate a furnished apartment and an exploration walk through it: writes a lernr-trajectory/1
    /// folder (RGB, depth, instance ids), scene.json (ground truth) and scene.png (top-down picture).
    Sim {
        /// Layout and walk seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Furniture models to use: train, or the held-out eval models.
        #[arg(long, default_value = "train")]
        split: lernr::sim::classes::Split,
        /// Output folder.
        #[arg(short, long)]
        output: PathBuf,
        /// Number of frames of the walk.
        #[arg(long, default_value_t = 300)]
        frames: usize,
        /// Image side in pixels (90° field of view).
        #[arg(long, default_value_t = 128)]
        size: u32,
        /// Asset folder from scripts/fetch-assets.sh; default: $LERNR_ASSETS, then ~/.cache/lernr/sweethome3d.
        #[arg(long)]
        assets: Option<PathBuf>,
    },
    /// Show the way to something on the map: a path from the robot (or --from), views rendered along it as
    /// a GIF, the final heading that best shows the query, and its saliency. "chair, couch" chains legs.
    Go {
        map: PathBuf,
        /// What to go to; commas separate items visited one after another.
        query: String,
        /// Start pose 'x,z,yaw_deg' in the map frame (or 16 numbers, world frame); default: the last frame.
        #[arg(long, allow_hyphen_values = true)]
        from: Option<String>,
        /// One preview per candidate, for ambiguous queries (single item only).
        #[arg(long, default_value_t = 1)]
        candidates: usize,
        #[command(flatten)]
        clip: ClipArgs,
        /// Negative prompts (goal scores and saliency), comma-separated; `auto`: the model's own.
        #[arg(long, default_value = AUTO_NEGATIVES)]
        negatives: String,
        /// RNR-Map weights; default: those recorded in the map, then the default search.
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Rays per side of each render.
        #[arg(long, default_value_t = 64)]
        res: usize,
        #[command(flatten)]
        orientation: OrientationArgs,
        /// Output folder: path.gif, topdown.png, saliency.png, summary.json, frames/.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Affordance search: an LLM lists places or objects for a request ("where can I wash my hands?"),
    /// each is matched to the model's vocabulary and searched on the map, most relevant to the request first.
    Ask {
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
    },
    /// Evaluate object-goal search on simulated apartments like Le-RNR-Map's Table 1: success and
    /// distance-to-success of the map query (with and without negatives) and of baselines.
    Eval {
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
    },
    /// Train the household vision-language image tower on simulated train-split scenes (feature `train`).
    #[cfg(feature = "train")]
    TrainVl {
        /// Output weights (safetensors).
        #[arg(short, long)]
        output: PathBuf,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Number of training scenes (seeds 1000, 1001, …).
        #[arg(long, default_value_t = 12)]
        scenes: usize,
        /// Walk length per training scene; every third frame is used.
        #[arg(long, default_value_t = 300)]
        frames: usize,
        /// Object-centred views per object and training scene (class balance, many sides of each model).
        #[arg(long, default_value_t = 3)]
        views: usize,
        #[arg(long, default_value_t = 4)]
        epochs: usize,
        #[arg(long, default_value_t = 16)]
        batch: usize,
        #[arg(long, default_value_t = 2e-3)]
        lr: f64,
        /// AdamW's decoupled weight decay (0.05: the shipped recipe).
        #[arg(long, default_value_t = 0.05)]
        weight_decay: f64,
        /// Probability that an object crop's background is replaced by a random training frame (0: the shipped
        /// recipe; 0.5 measured worse, see the model card).
        #[arg(long, default_value_t = 0.0, value_parser = probability)]
        background_swap: f64,
        /// Also train the dense head on the object crops (the object's patches labelled with its class), so it
        /// sees objects at crop scale too.
        #[arg(long)]
        crop_patches: bool,
        /// Probability that a piece of furniture of a training apartment is shown in other colours (a random hue
        /// rotation, saturation and brightness, the same in all its frames), so that shape rather than colour
        /// decides (0: the shipped recipe; 0.5 measured no better, see the model card).
        #[arg(long = "recolour", default_value_t = 0.0, value_parser = probability)]
        recolour_prob: f64,
        /// Largest per-axis scale factor of the training furniture against its catalogue size: width, height
        /// and depth of every piece each scaled by a factor drawn log-uniformly in [1/s, s], so the model sees
        /// other proportions than the catalogue's (1: catalogue sizes; evaluation scenes always use them).
        #[arg(long, default_value_t = 1.0, value_parser = stretch_factor)]
        stretch: f64,
        /// Share of each class's training models the training apartments draw from, in (0, 1]: the first
        /// ⌈share · n⌉ (at least one) of the class's n models (1: all of them, the shipped recipe; an ablation
        /// of how held-out accuracy grows with the number of distinct models per class; evaluation scenes
        /// always draw from all).
        #[arg(long, default_value_t = 1.0, value_parser = model_share, allow_negative_numbers = true)]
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
        /// Train heads on a frozen pretrained backbone instead of the from-scratch CNN (v3; `efficientnet-lite0`,
        /// fetched by scripts/fetch-efficientnet.sh): the backbone's features are computed once per augmented
        /// copy, then `--epochs` passes over the labelled patches train both heads.
        #[arg(long, value_parser = ["efficientnet-lite0"], conflicts_with = "model_config")]
        backbone: Option<String>,
        /// With --backbone: hidden width of the heads' MLP (0: linear heads).
        #[arg(long, default_value_t = 512, requires = "backbone")]
        head_hidden: usize,
        /// With --backbone: fine-tune the backbone's blocks from this one on (stride-1 blocks after the tap:
        /// 12–15 for EfficientNet-Lite0) and its head convolution together with the heads; their weights are
        /// saved with the heads.
        #[arg(long, requires = "backbone")]
        tune_from: Option<usize>,
        /// Learning rate of the fine-tuned backbone blocks (--tune-from).
        #[arg(long, default_value_t = 1e-4)]
        backbone_lr: f64,
        /// MiniLM folder.
        #[arg(long, default_value = lernr::models::minilm::DEFAULT_MINILM_DIR)]
        minilm: PathBuf,
        #[arg(long)]
        assets: Option<PathBuf>,
    },
    /// List the simulator's object classes and how many catalogue models each has per split.
    Classes {
        /// Asset folder (as for `sim`).
        #[arg(long)]
        assets: Option<PathBuf>,
        /// Also list every model: class, split, catalogue id, name and size, and the held-out models left out
        /// of eval scenes with the reason.
        #[arg(long)]
        models: bool,
    },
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

/// Entry point: runs the command and reports errors with their causes.
pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let level = match cli.verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| level.into()),
        )
        .with_writer(std::io::stderr)
        .init();
    if let Some(n) = cli.threads {
        if let Err(e) = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
        {
            eprintln!("error: cannot set {n} threads: {e}");
            return std::process::ExitCode::FAILURE;
        }
    }
    match run(cli.command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Build {
            trajectory,
            output,
            weights,
            grid_size,
            cell_size,
            batch,
            fusion,
            camera_height,
            robot_height,
            clip,
            vl_mode,
            no_vl,
        } => {
            let grid = GridSpec::new(grid_size, cell_size)?;
            let nav = NavConfig {
                camera_height_m: camera_height,
                robot_height_m: robot_height,
                ..NavConfig::default()
            };
            let fusion = match fusion {
                FusionArg::Mean => FusionMode::Mean,
                FusionArg::RnrCompat => FusionMode::RnrCompat,
            };
            let vl = if no_vl {
                None
            } else {
                Some(load_vl(&clip.source())?)
            };
            build(
                &trajectory,
                &output,
                weights,
                grid,
                nav,
                fusion,
                batch,
                vl.as_deref().map(|v| (v, resolve_vl_mode(vl_mode, v))),
            )
        }
        Command::Query {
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
        } => {
            let cfg = QueryConfig {
                negatives: lernr::query::split_list(&negatives),
                // Resolved with the map's model in run_query.
                mode: ScoreMode::Joint,
                suppress_radius_m: radius,
                // Resolved with the score mode in run_query.
                threshold: lernr::query::DEFAULT_THRESHOLD,
                max_candidates: candidates.max(1),
            };
            run_query(
                &map,
                query.as_deref(),
                image.as_deref(),
                &clip,
                cfg,
                score,
                threshold,
                output.as_deref(),
                json,
            )
        }
        Command::Clip(cmd) => run_clip(cmd),
        Command::Go {
            map,
            query,
            from,
            candidates,
            clip,
            negatives,
            weights,
            res,
            orientation,
            output,
        } => run_go(
            &map,
            &query,
            from.as_deref(),
            candidates,
            &clip,
            &negatives,
            weights,
            &lernr::tasks::go::GoConfig {
                render_res: res,
                ..orientation.go_config()
            },
            &output,
        ),
        Command::Ask {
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
        } => run_ask(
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
        ),
        Command::Eval {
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
        } => {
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
        Command::Render {
            map,
            pose,
            output,
            depth,
            depth_preview,
            raw,
            res,
            weights,
        } => render(
            &map,
            &pose,
            &output,
            depth.as_deref(),
            depth_preview.as_deref(),
            raw.as_deref(),
            res,
            weights,
        ),
        Command::Info { map, json } => info(&map, json),
        Command::Sim {
            seed,
            split,
            output,
            frames,
            size,
            assets,
        } => simulate(seed, split, &output, frames, size, assets),
        #[cfg(feature = "train")]
        Command::TrainVl {
            output,
            seed,
            scenes,
            frames,
            views,
            epochs,
            batch,
            lr,
            weight_decay,
            background_swap,
            crop_patches,
            recolour_prob,
            stretch,
            model_share,
            eval_scenes,
            eval_frames: eval_walk_frames,
            eval_seed,
            eval_split,
            eval_views,
            fresh_scenes,
            evaluate_only,
            epoch_evals,
            model_config,
            backbone,
            head_hidden,
            tune_from,
            backbone_lr,
            minilm,
            assets,
        } => {
            use lernr::sim::classes::Split;
            use lernr::tasks::train::household::*;
            keep_freed_memory();
            let dir = assets.unwrap_or_else(lernr::sim::catalog::default_assets_dir);
            let library = lernr::sim::catalog::AssetLibrary::open(&dir)?;
            let text = lernr::models::minilm::MiniLmTextTower::load(&minilm)?;
            use lernr::models::household::HouseholdVlConfig;
            let config_path = output.with_file_name("config.json");
            let weights_dir = output
                .parent()
                .map(std::path::Path::to_path_buf)
                .unwrap_or_default();
            // With --backbone the backbone is loaded once and its file hashed once (the hash goes into the
            // config); a config naming a backbone loads it through the checked path.
            let (model, backbone_net) = match (&model_config, &backbone) {
                (None, Some(_)) => {
                    let net = lernr::models::efficientnet_lite::EfficientNetLite::load(
                        &lernr::models::household::backbone_dir(&weights_dir),
                    )?;
                    let sha = lernr::core::fsutil::sha256_file(&net.weights)?;
                    let mut model = HouseholdVlConfig::efficientnet_lite0(head_hidden, Some(sha));
                    if let (Some(b), Some(from)) = (model.backbone.as_mut(), tune_from) {
                        lernr::models::efficientnet_lite::EfficientNetLite::check_tunable(
                            &net.config,
                            from,
                        )?;
                        b.tuned_from_block = Some(from);
                    }
                    (model, Some(std::sync::Arc::new(net)))
                }
                _ => {
                    let model = match &model_config {
                        Some(path) => HouseholdVlConfig::from_json_file(path)?,
                        None if evaluate_only && config_path.is_file() => {
                            HouseholdVlConfig::from_json_file(&config_path)?
                        }
                        None => HouseholdVlConfig::default(),
                    };
                    let net = match &model.backbone {
                        Some(b) => Some(std::sync::Arc::new(
                            lernr::models::household::load_backbone(&weights_dir, b)?,
                        )),
                        None => None,
                    };
                    (model, net)
                }
            };
            let device = candle_core::Device::Cpu;
            let labels = label_embeddings(&text, &device)?;
            let t0 = std::time::Instant::now();
            // Augmentations (recolouring, stretching) apply to the training data only.
            let data =
                |split, first_seed, scenes, frames, views_per_object, train: bool| DataConfig {
                    split,
                    first_seed,
                    scenes,
                    frames_per_scene: frames,
                    frame_stride: 3,
                    views_per_object,
                    recolour_prob: if train { recolour_prob } else { 0.0 },
                    furniture_stretch: if train { stretch } else { 1.0 },
                    model_share: if train { model_share } else { 1.0 },
                };
            let (eval_frames, eval_crops) = collect_samples(
                &library,
                &data(
                    eval_split,
                    eval_seed,
                    eval_scenes,
                    eval_walk_frames,
                    eval_views,
                    false,
                ),
                &model,
            )?;
            let (tower, train_counts, train_seconds) = if evaluate_only {
                let vb = lernr::models::weights::mmap_var_builder(&output)?;
                let mut tower =
                    lernr::models::household::HouseholdImageTower::new(vb.clone(), &model)
                        .with_context(|| {
                            format!(
                                "{} is not an image tower of the configured architecture",
                                output.display()
                            )
                        })?;
                if let (Some(net), Some(b)) = (&backbone_net, &model.backbone) {
                    let mut net = (**net).clone();
                    lernr::models::household::apply_tuned_top(&mut net, b, &vb, &output)?;
                    tower = tower.with_backbone(std::sync::Arc::new(net));
                }
                (tower, (0, 0), 0.0)
            } else {
                let (train_frames, train_crops) = collect_samples(
                    &library,
                    &data(
                        Split::Train,
                        train_scene_seed(0, 0),
                        scenes,
                        frames,
                        views,
                        true,
                    ),
                    &model,
                )?;
                let epoch_data = |epoch: usize| {
                    let t = std::time::Instant::now();
                    let first = train_scene_seed(epoch, 0);
                    let samples = collect_samples(
                        &library,
                        &data(Split::Train, first, scenes, frames, views, true),
                        &model,
                    )?;
                    eprintln!(
                        "epoch {epoch} data: {} frames + {} crops from scenes {first}…{} ({:.1} s)",
                        samples.0.len(),
                        samples.1.len(),
                        first + scenes as u64 - 1,
                        t.elapsed().as_secs_f64()
                    );
                    Ok(samples)
                };
                let fresh_data: Option<EpochData> = fresh_scenes.then_some(&epoch_data);
                println!(
                    "data: {} train frames + {} crops, {} eval frames + {} crops ({:.1} s)",
                    train_frames.len(),
                    train_crops.len(),
                    eval_frames.len(),
                    eval_crops.len(),
                    t0.elapsed().as_secs_f64()
                );
                let cfg = TrainConfig {
                    seed,
                    epochs,
                    batch,
                    learning_rate: lr,
                    weight_decay,
                    backbone_learning_rate: backbone_lr,
                    background_swap,
                    crop_patches,
                };
                if let Some(dir) = output.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir)
                        .with_context(|| format!("cannot create {}", dir.display()))?;
                }
                std::fs::write(&config_path, serde_json::to_string_pretty(&model)? + "\n")
                    .with_context(|| format!("cannot write {}", config_path.display()))?;
                if let Some(net) = &backbone_net {
                    let t1 = std::time::Instant::now();
                    let bar = progress(0, "training heads");
                    let (vm, tower) = train_heads(
                        &train_frames,
                        &train_crops,
                        &labels,
                        &model,
                        &cfg,
                        net.clone(),
                        &|patches, crops| {
                            eprintln!(
                                "backbone features: {patches} labelled patches, {crops} crop copies ({:.0} s)",
                                t1.elapsed().as_secs_f64()
                            )
                        },
                        &|epoch, step, total, loss| {
                            bar.set_length(total as u64);
                            bar.inc(1);
                            bar.set_message(format!("epoch {epoch} loss {loss:.3}"));
                            if bar.is_hidden() && step % 100 == 0 {
                                eprintln!(
                                    "step {step}/{total} (epoch {epoch}) loss {loss:.3}, {:.0} s",
                                    t1.elapsed().as_secs_f64()
                                );
                            }
                        },
                    )?;
                    bar.finish_and_clear();
                    let secs = t1.elapsed().as_secs_f64();
                    println!("trained the heads in {secs:.0} s (features included)");
                    save(&vm, &output)?;
                    (tower, (train_frames.len(), train_crops.len()), secs)
                } else {
                    let steps = planned_steps(&train_frames, &train_crops, &cfg);
                    let bar = progress(steps as u64, "training");
                    let t1 = std::time::Instant::now();
                    let (vm, tower) = train(
                        &train_frames,
                        &train_crops,
                        fresh_data,
                        &labels,
                        &model,
                        &cfg,
                        &|epoch, step, loss| {
                            bar.inc(1);
                            bar.set_message(format!("epoch {epoch} loss {loss:.3}"));
                            if bar.is_hidden() && step % 50 == 0 {
                                eprintln!(
                                    "step {step}/{steps} (epoch {epoch}) loss {loss:.3}, {:.0} s",
                                    t1.elapsed().as_secs_f64()
                                );
                            }
                        },
                        &|epoch, vars| {
                            save(vars, &output)?;
                            eprintln!("epoch {epoch} done, saved {}", output.display());
                            if epoch_evals {
                                let kept =
                                    output.with_extension(format!("epoch{epoch}.safetensors"));
                                save(vars, &kept)?;
                                let vb = candle_nn::VarBuilder::from_varmap(
                                    vars,
                                    candle_core::DType::F32,
                                    &device,
                                );
                                let tower =
                                    lernr::models::household::HouseholdImageTower::new(vb, &model)?;
                                let acc = evaluate(&tower, &eval_frames, &eval_crops, &labels)?;
                                println!(
                                "epoch {epoch} eval: crop top-1 {:.3}, patch accuracy {:.3} (object patches \
                                 {:.3}); weights kept as {}",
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
                    let secs = t1.elapsed().as_secs_f64();
                    println!("trained {steps} steps in {secs:.0} s");
                    save(&vm, &output)?;
                    (tower, (train_frames.len(), train_crops.len()), secs)
                }
            };
            let acc = evaluate(&tower, &eval_frames, &eval_crops, &labels)?;
            let syn = evaluate(
                &tower,
                &eval_frames,
                &eval_crops,
                &synonym_embeddings(&text, &device)?,
            )?;
            let report = serde_json::json!({ "class_names": &acc, "synonyms": &syn,
                "train_frames": train_counts.0, "train_crops": train_counts.1,
                "eval_frames": eval_frames.len(), "eval_crops": eval_crops.len(),
                "eval_scenes": eval_scenes, "eval_views_per_object": eval_views,
                "train_seconds": train_seconds });
            let report_path = if evaluate_only {
                output.with_extension(format!(
                    "eval-{}{eval_seed}-{eval_scenes}x{eval_views}.json",
                    eval_split.name()
                ))
            } else {
                output.with_extension("eval.json")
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
        Command::Classes { assets, models } => {
            let dir = assets.unwrap_or_else(lernr::sim::catalog::default_assets_dir);
            let library = lernr::sim::catalog::AssetLibrary::open(&dir)?;
            let vocab = lernr::sim::classes::Vocabulary::new(&library.furniture);
            println!(
                "{} catalogue models in {}",
                library.furniture.len(),
                dir.display()
            );
            println!("{:<16} {:>5} {:>5}", "class", "train", "eval");
            for (class, train, eval) in vocab.counts() {
                println!("{:<16} {train:>5} {eval:>5}", class.name());
            }
            println!(
                "{} held-out models left out of eval scenes (shaped like another class; `--models` lists them and why)",
                vocab.left_out.len()
            );
            if models {
                let line = |m: &lernr::sim::classes::ClassModel| {
                    let e = &m.entry;
                    format!(
                        "{:<16} {:<5} {:<44} {:<28} {:>4.0} x {:>4.0} x {:>4.0} cm",
                        m.class.name(),
                        m.split.name(),
                        e.id,
                        e.name,
                        e.width_cm,
                        e.depth_cm,
                        e.height_cm
                    )
                };
                println!(
                    "\n{:<16} {:<5} {:<44} {:<28} width x depth x height",
                    "class", "split", "id", "name"
                );
                for m in &vocab.models {
                    println!("{}", line(m));
                }
                println!("\nheld-out models left out of eval scenes:");
                for (m, reason) in &vocab.left_out {
                    println!("{}  ({reason})", line(m));
                }
            }
            Ok(())
        }
        Command::Convert { checkpoint, output } => {
            let n = lernr::models::rnr::checkpoint::convert_to_safetensors(&checkpoint, &output)?;
            println!("wrote {n} tensors to {}", output.display());
            Ok(())
        }
    }
}

fn str_refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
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

/// The RNR weights for a map: the flag, those recorded in the map if present, then the default search.
fn weights_for_map(map: &LatentMap, flag: Option<PathBuf>) -> Result<PathBuf> {
    match flag {
        Some(w) => Ok(w),
        None => match &map.rnr_weights {
            Some(w) if w.path.is_file() => Ok(w.path.clone()),
            _ => resolve_weights(None),
        },
    }
}

#[allow(clippy::too_many_arguments)]
fn run_go(
    map_path: &Path,
    query: &str,
    from: Option<&str>,
    candidates: usize,
    clip: &ClipArgs,
    negatives: &str,
    weights: Option<PathBuf>,
    go_cfg: &lernr::tasks::go::GoConfig,
    output: &Path,
) -> Result<()> {
    let started = Instant::now();
    let map = load_map(map_path)?;
    let vl = vl_for_map(&map, clip)?;
    go_on_map(
        started,
        map_path,
        &map,
        vl.as_ref(),
        query,
        from,
        candidates,
        negatives,
        weights,
        go_cfg,
        output,
    )
}

/// `lernr go` on a loaded map and model (`ask --preview` reuses those it searched with); `started` times the
/// whole command.
#[allow(clippy::too_many_arguments)]
fn go_on_map(
    started: Instant,
    map_path: &Path,
    map: &LatentMap,
    vl: &dyn VisionLanguage,
    query: &str,
    from: Option<&str>,
    candidates: usize,
    negatives: &str,
    weights: Option<PathBuf>,
    go_cfg: &lernr::tasks::go::GoConfig,
    output: &Path,
) -> Result<()> {
    use lernr::planning::{occupancy_picture, Occupancy};
    use lernr::tasks::go::*;
    let model = RnrModel::load(&weights_for_map(map, weights)?)?;
    let items = lernr::query::split_list(query);
    if items.is_empty() {
        bail!("the query is empty");
    }
    if items.len() > 1 && candidates > 1 {
        bail!(
            "--candidates applies to a single item; \"{query}\" has {}",
            items.len()
        );
    }
    let cfg = QueryConfig {
        negatives: resolve_negatives(&lernr::query::split_list(negatives), vl),
        mode: vl.default_text_score(),
        threshold: lernr::query::default_threshold(vl.default_text_score()),
        max_candidates: candidates.max(1),
        ..QueryConfig::default()
    };
    let searcher = Searcher::new(vl, cfg.clone())?;
    let negative_refs: Vec<&str> = cfg.negatives.iter().map(String::as_str).collect();
    let negative_embeddings = vl.embed_texts(&negative_refs)?;
    let start = match from {
        Some(text) => {
            let p = PoseArg::parse(text)?.camera_to_map(&map.map_to_world);
            (p[(0, 3)], p[(2, 3)])
        }
        None => map
            .frame_poses
            .last()
            .map(|p| (p[(0, 3)], p[(2, 3)]))
            .context("the map has no frames")?,
    };
    let occupancy = Occupancy::from_map(map, go_cfg.occupancy);
    std::fs::create_dir_all(output)
        .with_context(|| format!("cannot create {}", output.display()))?;
    // Legs: one per candidate (single item) or one per item, chained.
    let mut legs = Vec::new();
    let mut from_m = start;
    for item in &items {
        let result = searcher.search_text(map, item, from_m)?;
        if result.candidates.is_empty() {
            bail!("nothing on the map matches \"{item}\" (no observed cell)");
        }
        let embedding = vl.embed_texts(&[item.as_str()])?.remove(0);
        let targets: Vec<_> = if items.len() == 1 {
            result.candidates.clone()
        } else {
            result.candidates[..1].to_vec()
        };
        for (k, goal) in targets.iter().enumerate() {
            let leg = go_to(
                &model,
                map,
                &occupancy,
                vl,
                item,
                &embedding,
                &negative_embeddings,
                &result.scores,
                from_m,
                goal.cell,
                go_cfg,
            )
            .with_context(|| format!("planning to \"{item}\" candidate {}", k + 1))?;
            if items.len() > 1 {
                from_m = *leg.path.points_m.last().unwrap_or(&from_m);
            }
            legs.push((goal.clone(), leg));
        }
    }
    // Pictures: top-down with every path, per leg a GIF, frames and saliency.
    let marks: Vec<_> = legs
        .iter()
        .map(|(_, leg)| (&leg.path, Some(&leg.object)))
        .collect();
    let topdown = occupancy_picture(&occupancy, &marks, None, 6);
    let save = |img: &image::RgbImage, path: &Path| -> Result<()> {
        img.save(path)
            .with_context(|| format!("cannot write {}", path.display()))
    };
    save(&topdown, &output.join("topdown.png"))?;
    let mut summary_legs = Vec::new();
    let mut chained_frames = Vec::new();
    for (i, (goal, leg)) in legs.iter().enumerate() {
        let dir = if legs.len() == 1 {
            output.to_path_buf()
        } else if items.len() == 1 {
            output.join(format!("candidate-{}", i + 1))
        } else {
            output.join(format!("leg-{}", i + 1))
        };
        std::fs::create_dir_all(dir.join("frames"))
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let mut frames = Vec::new();
        for (k, view) in leg.views.iter().enumerate() {
            let p = leg.poses_map[k];
            let robot = map.grid.cell_of(p[3] as f32, p[11] as f32);
            let td = occupancy_picture(&occupancy, &[(&leg.path, Some(&leg.object))], robot, 6);
            let img = lernr::core::image::rgb_to_image(view, leg.view_res, leg.view_res);
            save(&img, &dir.join(format!("frames/{k:03}.png")))?;
            let caption = if k + 1 == leg.views.len() {
                format!("{}: facing it", leg.query)
            } else {
                format!(
                    "{}: {:.1} of {:.1} m",
                    leg.query,
                    (k as f64 * go_cfg.step_m).min(leg.path.length_m),
                    leg.path.length_m
                )
            };
            frames.push(preview_frame(&img, &td, &caption));
        }
        write_gif(&frames, &dir.join("path.gif"), 250)?;
        chained_frames.extend(frames);
        let (gh, gw) = leg.saliency_grid;
        save(
            &saliency_picture(&leg.final_view, leg.view_res, &leg.saliency, gh, gw, 256),
            &dir.join("saliency.png"),
        )?;
        summary_legs.push(serde_json::json!({
            "query": leg.query,
            "goal": goal,
            "path_length_m": leg.path.length_m,
            "path_end_to_goal_m": leg.path.end_to_goal_m,
            "views": leg.views.len(),
            "heading_yaw_deg": leg.heading.yaw_rad.to_degrees(),
            "heading_score": leg.heading.score,
            "heading_pitch_deg": leg.heading.pitch_rad.to_degrees(),
            "headings_tried": leg.heading.tried.len(),
            "planned_view_coverage": leg.path.end_view.coverage,
            "timings_s": leg.timings,
            "folder": dir,
            "leg": leg,
        }));
        println!(
            "{}: goal cell {:?} (score {:.3}), path {:.1} m ({} views), ends {:.2} m from the goal, facing {:.0}° pitched {:.0}° at the object ({} map cells, aim {:.2} m above the floor; the map expects the planned view to have it in {:.0} % of its centre; score {:.3}); {}",
            leg.query,
            goal.cell,
            goal.score,
            leg.path.length_m,
            leg.views.len(),
            leg.path.end_to_goal_m,
            leg.heading.yaw_rad.to_degrees(),
            leg.heading.pitch_rad.to_degrees(),
            leg.object.cells.len(),
            leg.object.aim_height_m,
            100.0 * leg.path.end_view.coverage,
            leg.heading.score,
            dir.join("path.gif").display()
        );
    }
    if legs.len() > 1 && items.len() > 1 {
        write_gif(&chained_frames, &output.join("path.gif"), 250)?;
        if let Some((_, last)) = legs.last() {
            let (gh, gw) = last.saliency_grid;
            save(
                &saliency_picture(&last.final_view, last.view_res, &last.saliency, gh, gw, 256),
                &output.join("saliency.png"),
            )?;
        }
    }
    let summary = serde_json::json!({
        "map": map_path,
        "query": query,
        "start_m": start,
        "legs": summary_legs,
        "seconds": started.elapsed().as_secs_f64(),
    });
    let path = output.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    println!(
        "done in {:.1} s: {}",
        started.elapsed().as_secs_f64(),
        output.display()
    );
    Ok(())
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

fn simulate(
    seed: u64,
    split: lernr::sim::classes::Split,
    output: &Path,
    frames: usize,
    size: u32,
    assets: Option<PathBuf>,
) -> Result<()> {
    use lernr::sim::scene::{prepare, write_simulation, SimConfig};
    let dir = assets.unwrap_or_else(lernr::sim::catalog::default_assets_dir);
    let library = lernr::sim::catalog::AssetLibrary::open(&dir)?;
    let mut config = SimConfig {
        seed,
        split,
        size_px: size,
        ..SimConfig::default()
    };
    config.walk.frames = frames;
    let t0 = std::time::Instant::now();
    let sim = prepare(&library, &config)?;
    tracing::info!(
        "seed {seed}: {:.1} x {:.1} m, {} rooms, {} objects, {} triangles, prepared in {:.2} s",
        sim.layout.size_m[0],
        sim.layout.size_m[1],
        sim.layout.rooms.len(),
        sim.layout.objects.len(),
        sim.world.triangle_count(),
        t0.elapsed().as_secs_f64()
    );
    let bar = progress(sim.states.len() as u64, "rendering");
    let report = write_simulation(&sim, output, &|done| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    println!(
        "wrote {} frames ({}x{}) of a {:.1} x {:.1} m apartment with {} objects to {} ({:.0} frames/s rendering)",
        report.frames,
        size,
        size,
        sim.layout.size_m[0],
        sim.layout.size_m[1],
        sim.layout.objects.len(),
        output.display(),
        report.frames_per_second
    );
    Ok(())
}

/// The weights to use: the flag, then $LERNR_RNR_WEIGHTS, then models/rnr/autoenc_large.{safetensors,ckpt}.
fn resolve_weights(flag: Option<PathBuf>) -> Result<PathBuf> {
    if let Some(p) = flag {
        return Ok(p);
    }
    if let Some(p) = std::env::var_os(WEIGHTS_ENV) {
        return Ok(PathBuf::from(p));
    }
    for candidate in [
        "models/rnr/autoenc_large.safetensors",
        "models/rnr/autoenc_large.ckpt",
    ] {
        if Path::new(candidate).is_file() {
            return Ok(PathBuf::from(candidate));
        }
    }
    bail!(
        "no RNR-Map weights found: pass --weights, set {WEIGHTS_ENV}, or run scripts/setup.sh to place \
         autoenc_large.ckpt in models/rnr/ (download it from the pretrained/ folder of github.com/rllab-snu/RNR-Map)"
    )
}

fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} frames, {per_sec}, eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

#[allow(clippy::too_many_arguments)]
fn build(
    trajectory: &Path,
    output: &Path,
    weights: Option<PathBuf>,
    grid: GridSpec,
    nav: NavConfig,
    fusion: FusionMode,
    batch: usize,
    vl: Option<(&dyn VisionLanguage, VlMode)>,
) -> Result<()> {
    if batch == 0 {
        bail!("--batch must be at least 1");
    }
    let traj = Trajectory::open(trajectory)?;
    let weights = resolve_weights(weights)?;
    let model = RnrModel::load(&weights)?;
    tracing::info!(
        "{} frames, {:?} model from {}",
        traj.len(),
        model.config.variant,
        weights.display()
    );
    let started = Instant::now();
    let mut builder = MapBuilder::new(
        &model,
        traj.intrinsics,
        &traj.frames[0].camera_to_world,
        grid,
        nav,
        fusion,
    )?;
    if let Some((vl, mode)) = vl {
        builder = builder.with_vision_language(vl, mode)?;
    }
    let bar = progress(traj.len() as u64, "building");
    let indices: Vec<usize> = (0..traj.len()).collect();
    for chunk in indices.chunks(batch) {
        let frames = chunk
            .par_iter()
            .map(|&i| Ok((traj.load_frame(i)?, traj.frames[i].camera_to_world)))
            .collect::<lernr::Result<Vec<_>>>()?;
        builder.add_frames(&frames)?;
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();
    let map = builder.finish();
    save_map(&map, output).with_context(|| format!("writing {}", output.display()))?;
    let secs = started.elapsed().as_secs_f64();
    println!(
        "built {} from {} frames in {secs:.1} s ({:.1} ms/frame): {} of {} cells observed",
        output.display(),
        traj.len(),
        1000.0 * secs / traj.len() as f64,
        map.observed_cells(),
        map.grid.num_cells()
    );
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn render(
    map_path: &Path,
    pose: &str,
    output: &Path,
    depth: Option<&Path>,
    preview: Option<&Path>,
    raw: Option<&Path>,
    res: usize,
    weights: Option<PathBuf>,
) -> Result<()> {
    let map = load_map(map_path)?;
    let weights = match weights {
        Some(w) => w,
        None => match &map.rnr_weights {
            Some(w) if w.path.is_file() => w.path.clone(),
            _ => resolve_weights(None)?,
        },
    };
    let model = RnrModel::load(&weights)?;
    let camera_to_map = PoseArg::parse(pose)?.camera_to_map(&map.map_to_world);
    let started = Instant::now();
    let view = render_view(&model, &map, &camera_to_map, res)?;
    tracing::info!(
        "rendered {res}x{res} rays in {:.2} s",
        started.elapsed().as_secs_f64()
    );
    lernr::core::image::save_rgb_png(output, &view.rgb, view.rgb_res, view.rgb_res)?;
    println!(
        "wrote {} ({}x{} RGB)",
        output.display(),
        view.rgb_res,
        view.rgb_res
    );
    if let Some(p) = depth {
        lernr::core::image::save_depth_png(p, &view.depth_m, view.rays_res, view.rays_res, 1000.0)?;
        println!("wrote {} (16-bit depth, millimetres)", p.display());
    }
    if let Some(p) = preview {
        lernr::core::image::save_depth_preview_png(
            p,
            &view.depth_m,
            view.rays_res,
            view.rays_res,
            model.config.far_m as f32,
        )?;
        println!(
            "wrote {} (depth preview, 0-{} m)",
            p.display(),
            model.config.far_m
        );
    }
    if let Some(p) = raw {
        write_raw(p, &view, &camera_to_map)?;
    }
    Ok(())
}

fn write_raw(
    path: &Path,
    view: &lernr::map::render::RenderedView,
    camera_to_map: &lernr::core::geometry::Pose,
) -> Result<()> {
    let pose: Vec<f32> = lernr::core::geometry::pose::pose_to_row_major(camera_to_map)
        .iter()
        .map(|v| *v as f32)
        .collect();
    let (r, q) = (view.rgb_res, view.rays_res);
    write_f32_tensors(
        path,
        &[
            ("rgb", vec![3, r, r], view.rgb.clone()),
            ("depth", vec![q, q], view.depth_m.clone()),
            ("opacity", vec![q, q], view.opacity.clone()),
            ("camera_to_map", vec![4, 4], pose),
        ],
    )
}

fn info(path: &Path, json: bool) -> Result<()> {
    let map = load_map(path)?;
    let summary = MapSummary::of(&map);
    if json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(());
    }
    println!("{}: {}", path.display(), lernr::map::MAP_FORMAT);
    println!(
        "  grid         {} x {} cells of {} m ({} m across)",
        map.grid.size_cells,
        map.grid.size_cells,
        map.grid.cell_size_m,
        2.0 * map.grid.half_extent_m()
    );
    println!("  frames       {}", map.frame_poses.len());
    println!(
        "  observed     {} cells ({:.1} m²)",
        summary.observed_cells, summary.observed_area_m2
    );
    if let Some([xmin, xmax, zmin, zmax]) = summary.observed_extent_m {
        println!(
            "  extent       x {xmin:.2} .. {xmax:.2} m, z {zmin:.2} .. {zmax:.2} m (map frame)"
        );
    }
    println!("  fusion       {:?}", map.fusion);
    match &map.rnr_weights {
        Some(w) => println!(
            "  rnr weights  {} ({:?}, sha256 {})",
            w.path.display(),
            w.variant,
            w.sha256
        ),
        None => println!("  rnr weights  unknown"),
    }
    match &map.vl {
        Some(v) => println!(
            "  language     {:?} {}-d codes ({:?} patch weighting) from {} {} in {} cells",
            v.mode,
            v.dim(),
            v.weighting,
            v.identity.backend,
            v.identity.weights.display(),
            v.count.iter().filter(|&&c| c > 0).count()
        ),
        None => println!("  language     none (built with --no-vl)"),
    }
    println!(
        "  obstacles    {} cells with points between floor and robot height",
        summary.obstacle_cells
    );
    if let Some(last) = &summary.last_pose_x_z_yaw_deg {
        println!(
            "  last pose    {:.3},{:.3},{:.1}  (x,z,yaw_deg in the map frame)",
            last[0], last[1], last[2]
        );
    }
    Ok(())
}

#[derive(serde::Serialize)]
struct VlSummary {
    mode: VlMode,
    weighting: lernr::vl::PatchWeighting,
    identity: lernr::vl::VlIdentity,
    observed_cells: usize,
}

#[derive(serde::Serialize)]
struct MapSummary {
    format: &'static str,
    grid: GridSpec,
    frames: usize,
    observed_cells: usize,
    observed_area_m2: f64,
    /// [x_min, x_max, z_min, z_max] of observed cells, metres, map frame.
    observed_extent_m: Option<[f64; 4]>,
    obstacle_cells: usize,
    fusion: FusionMode,
    rnr_weights: Option<lernr::models::WeightsInfo>,
    vl: Option<VlSummary>,
    map_to_world: [f64; 16],
    last_pose_x_z_yaw_deg: Option<[f64; 3]>,
}

impl MapSummary {
    fn of(map: &LatentMap) -> Self {
        let s = map.grid.size_cells;
        let mut extent: Option<[f64; 4]> = None;
        for (cell, &n) in map.rnr_count.iter().enumerate() {
            if n == 0 {
                continue;
            }
            let (x0, z0) = map.grid.cell_corner_m(cell / s, cell % s);
            let (x1, z1) = (x0 + map.grid.cell_size_m, z0 + map.grid.cell_size_m);
            extent = Some(match extent {
                None => [x0, x1, z0, z1],
                Some([a, b, c, d]) => [a.min(x0), b.max(x1), c.min(z0), d.max(z1)],
            });
        }
        let observed = map.observed_cells();
        let last = map
            .frame_poses
            .last()
            .map(|p| [p[(0, 3)], p[(2, 3)], yaw_of(p).to_degrees()]);
        MapSummary {
            format: lernr::map::MAP_FORMAT,
            grid: map.grid,
            frames: map.frame_poses.len(),
            observed_cells: observed,
            observed_area_m2: observed as f64 * map.grid.cell_size_m * map.grid.cell_size_m,
            observed_extent_m: extent,
            obstacle_cells: map.nav.obstacle_count.iter().filter(|&&c| c > 0).count(),
            fusion: map.fusion,
            rnr_weights: map.rnr_weights.clone(),
            vl: map.vl.as_ref().map(|v| VlSummary {
                mode: v.mode,
                weighting: v.weighting,
                identity: v.identity.clone(),
                observed_cells: v.count.iter().filter(|&&c| c > 0).count(),
            }),
            map_to_world: lernr::core::geometry::pose::pose_to_row_major(&map.map_to_world),
            last_pose_x_z_yaw_deg: last,
        }
    }
}

impl ClipArgs {
    /// CLIP when --clip is given, else the household model.
    fn source(&self) -> VlSource {
        match &self.clip_dir {
            Some(dir) => VlSource::Clip {
                dir: dir.clone(),
                tokenizer: self.tokenizer.clone(),
                dense_size: self.dense_size,
            },
            None => VlSource::Household {
                dir: self
                    .household
                    .clone()
                    .unwrap_or_else(|| lernr::models::household::DEFAULT_HOUSEHOLD_DIR.into()),
                minilm_dir: self.minilm.clone(),
            },
        }
    }

    /// What the flags ask for, if anything (otherwise the map's record decides).
    fn preferred(&self) -> Option<VlSource> {
        let default_minilm = Path::new(lernr::models::minilm::DEFAULT_MINILM_DIR);
        (self.clip_dir.is_some() || self.household.is_some() || self.minilm != default_minilm)
            .then(|| self.source())
    }
}

fn load_vl(source: &VlSource) -> Result<Box<dyn VisionLanguage>> {
    source.load().with_context(|| match source {
        VlSource::Clip { dir, .. } => format!("loading CLIP from {}", dir.display()),
        VlSource::Household { dir, minilm_dir } => format!(
            "loading the household model from {} and {} (pass --clip DIR for CLIP)",
            dir.display(),
            minilm_dir.display()
        ),
    })
}

/// The backend that built the map: the flags' model if of the same backend, else the recorded one.
fn vl_for_map(map: &LatentMap, args: &ClipArgs) -> Result<Box<dyn VisionLanguage>> {
    let Some(v) = &map.vl else {
        bail!("the map has no vision-language channels: rebuild it without --no-vl");
    };
    let mut source = VlSource::for_identity(&v.identity, args.preferred().as_ref())?;
    // --tokenizer / --dense-size apply to the recorded CLIP folder too.
    if let VlSource::Clip {
        tokenizer,
        dense_size,
        ..
    } = &mut source
    {
        if args.tokenizer.is_some() {
            tokenizer.clone_from(&args.tokenizer);
        }
        if args.dense_size.is_some() {
            *dense_size = args.dense_size;
        }
    }
    load_vl(&source)
}

#[allow(clippy::too_many_arguments)]
fn run_query(
    map_path: &Path,
    query: Option<&str>,
    image: Option<&Path>,
    clip: &ClipArgs,
    cfg: QueryConfig,
    score: ScoreArg,
    threshold: Option<f32>,
    output: Option<&Path>,
    json: bool,
) -> Result<()> {
    let map = load_map(map_path)?;
    let vl = vl_for_map(&map, clip)?;
    let mode = resolve_score(score, vl.as_ref());
    let cfg = QueryConfig {
        negatives: resolve_negatives(&cfg.negatives, vl.as_ref()),
        mode,
        threshold: threshold.unwrap_or_else(|| lernr::query::default_threshold(mode)),
        ..cfg
    };
    let searcher = Searcher::new(vl.as_ref(), cfg)?;
    let start = map
        .frame_poses
        .last()
        .map(|p| (p[(0, 3)], p[(2, 3)]))
        .unwrap_or((0.0, 0.0));
    let results: Vec<QueryResult> = match (image, query) {
        (Some(img_path), label) => {
            let img = image::open(img_path)
                .with_context(|| format!("reading {}", img_path.display()))?
                .to_rgb8();
            let label = label
                .map(str::to_string)
                .unwrap_or_else(|| img_path.display().to_string());
            vec![searcher.search_image(&map, &label, &img, start)?]
        }
        (None, Some(q)) => searcher.search_sequence(&map, q, start)?,
        (None, None) => bail!("give a query (words) or --image PICTURE"),
    };
    if let Some(out) = output {
        let observed = &map.vl.as_ref().expect("checked by the searcher").count;
        for (i, r) in results.iter().enumerate() {
            let stars: Vec<(usize, usize)> = r.candidates.iter().map(|g| g.cell).collect();
            let img = lernr::map::picture::score_heatmap(
                &map,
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

fn numbered(path: &Path, n: usize) -> PathBuf {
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

fn write_f32_tensors(path: &Path, items: &[(&str, Vec<usize>, Vec<f32>)]) -> Result<()> {
    use safetensors::tensor::TensorView;
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = items
        .iter()
        .map(|(n, s, v)| {
            (
                n.to_string(),
                s.clone(),
                v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            )
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(n, s, b)| {
            Ok((
                n.clone(),
                TensorView::new(safetensors::Dtype::F32, s.clone(), b)?,
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    lernr::core::fsutil::write_atomic(path, &safetensors::serialize(views, None)?)?;
    println!("wrote {}", path.display());
    Ok(())
}

fn print_similarities(rows: &[String], cols: &[String], a: &[Vec<f32>], b: &[Vec<f32>]) {
    let width = rows.iter().map(|r| r.len()).max().unwrap_or(0).min(40);
    for (i, r) in rows.iter().enumerate() {
        let label: String = r.chars().take(40).collect();
        print!("{label:<width$}");
        for (j, _) in cols.iter().enumerate() {
            let c: f32 = a[i].iter().zip(&b[j]).map(|(x, y)| x * y).sum();
            print!("  {c:+.4}");
        }
        println!();
    }
    println!("(cosine similarities; columns: {})", cols.join(" | "));
}

fn run_clip(cmd: ClipCommand) -> Result<()> {
    match cmd {
        ClipCommand::Text {
            clip,
            texts,
            output,
        } => {
            let vl = load_vl(&clip.source())?;
            if texts.is_empty() {
                bail!("give at least one text");
            }
            let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
            let e = vl.embed_texts(&refs)?;
            match output {
                Some(p) => {
                    write_f32_tensors(&p, &[("text_embeds", vec![e.len(), vl.dim()], e.concat())])
                }
                None => {
                    print_similarities(&texts, &texts, &e, &e);
                    Ok(())
                }
            }
        }
        ClipCommand::Image {
            clip,
            images,
            dense,
            size,
            text,
            output,
        } => {
            let args = ClipArgs {
                dense_size: size.or(clip.dense_size),
                ..clip
            };
            let vl = load_vl(&args.source())?;
            if images.is_empty() {
                bail!("give at least one image");
            }
            let imgs = images
                .iter()
                .map(|p| {
                    Ok(image::open(p)
                        .with_context(|| format!("reading {}", p.display()))?
                        .to_rgb8())
                })
                .collect::<Result<Vec<_>>>()?;
            let names: Vec<String> = images.iter().map(|p| p.display().to_string()).collect();
            if dense {
                let s = args.dense_size.unwrap_or(224);
                let frames: Vec<Vec<f32>> = imgs
                    .iter()
                    .map(|im| {
                        let small = image::imageops::resize(
                            im,
                            s as u32,
                            s as u32,
                            image::imageops::FilterType::Triangle,
                        );
                        let n = s * s;
                        let mut v = vec![0f32; 3 * n];
                        for (i, p) in small.pixels().enumerate() {
                            for c in 0..3 {
                                v[c * n + i] = p[c] as f32 / 255.0;
                            }
                        }
                        v
                    })
                    .collect();
                let refs: Vec<&[f32]> = frames.iter().map(|f| f.as_slice()).collect();
                let d = vl.dense_frames(&refs, s, s)?;
                let (gh, gw, dim) = (d[0].grid_h, d[0].grid_w, d[0].dim);
                let flat: Vec<f32> = d.iter().flat_map(|f| f.data.iter().copied()).collect();
                match output {
                    Some(p) => {
                        write_f32_tensors(&p, &[("dense", vec![d.len(), gh, gw, dim], flat)])
                    }
                    None => {
                        println!("dense features: {} images x {gh} x {gw} patches x {dim} (use -o to save)", d.len());
                        Ok(())
                    }
                }
            } else {
                let e = imgs
                    .iter()
                    .map(|im| vl.embed_image(im))
                    .collect::<lernr::Result<Vec<_>>>()?;
                if !text.is_empty() {
                    let refs: Vec<&str> = text.iter().map(String::as_str).collect();
                    let t = vl.embed_texts(&refs)?;
                    print_similarities(&names, &text, &e, &t);
                }
                match output {
                    Some(p) => write_f32_tensors(
                        &p,
                        &[("image_embeds", vec![e.len(), vl.dim()], e.concat())],
                    ),
                    None if text.is_empty() => {
                        print_similarities(&names, &names, &e, &e);
                        Ok(())
                    }
                    None => Ok(()),
                }
            }
        }
    }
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
