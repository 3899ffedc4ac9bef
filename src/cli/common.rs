//! What several commands share: model and weight flags, "auto" values resolved with the model, progress bars.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::ValueEnum;
use indicatif::{ProgressBar, ProgressStyle};
use lernr::map::{LatentMap, VlMode};
use lernr::query::ScoreMode;
use lernr::vl::imagenet::{BridgeSource, BRIDGE_DENSE_TEMPERATURE};
use lernr::vl::{VisionLanguage, VlSource, DEFAULT_BRIDGE_WEIGHT};

#[derive(Clone, Copy, ValueEnum)]
pub(super) enum FusionArg {
    /// Exact per-cell mean of all pixel latents (default).
    Mean,
    /// RNR-Map's embed_obs arithmetic, pseudo-count quirk included.
    RnrCompat,
}

#[derive(Clone, Copy, ValueEnum)]
pub(super) enum VlModeArg {
    /// The model's own (`VisionLanguage::default_vl_mode`): dense for the household model, global for CLIP.
    Auto,
    /// One embedding per frame into every cell it sees (Le-RNR-Map).
    Global,
    /// Per-pixel dense (MaskCLIP) features.
    Dense,
}

pub(super) fn resolve_vl_mode(arg: VlModeArg, vl: &dyn VisionLanguage) -> VlMode {
    match arg {
        VlModeArg::Auto => vl.default_vl_mode(),
        VlModeArg::Global => VlMode::Global,
        VlModeArg::Dense => VlMode::Dense,
    }
}

/// `--negatives auto`: the backend's own default negatives ([`VisionLanguage::default_negatives`]).
pub(super) const AUTO_NEGATIVES: &str = "auto";

/// What `--negatives TEXT` asks for: `None` for `auto` (the model's own, which
/// [`lernr::query::QueryConfig::for_model`] decides), else the comma-separated list (possibly empty).
pub(super) fn negatives_arg(text: &str) -> Option<Vec<String>> {
    let given = lernr::query::split_list(text);
    (!(given.len() == 1 && given[0] == AUTO_NEGATIVES)).then_some(given)
}

#[derive(Clone, Copy, ValueEnum)]
pub(super) enum ScoreArg {
    /// The model's own (`VisionLanguage::default_text_score`: CLIP and household v2 joint, household v3 cosine).
    Auto,
    Joint,
    Pairwise,
    /// Plain cosine with the query (negatives unused).
    Cosine,
}

impl ScoreArg {
    /// The score mode asked for: `None` for `auto` (the model's own, which
    /// [`lernr::query::QueryConfig::for_model`] decides).
    pub(super) fn mode(self) -> Option<ScoreMode> {
        match self {
            ScoreArg::Auto => None,
            ScoreArg::Joint => Some(ScoreMode::Joint),
            ScoreArg::Pairwise => Some(ScoreMode::Pairwise),
            ScoreArg::Cosine => Some(ScoreMode::Cosine),
        }
    }
}

/// How `go` and `eval --previews` turn the final view towards the object.
#[derive(clap::Args, Clone, Copy)]
pub(super) struct OrientationArgs {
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
    /// Render fast previews: half the rays per side, upsampled (~4x faster than the exact render, ~35-38 dB
    /// PSNR against it: docs/performance.md#fast-previews).
    #[arg(long)]
    fast_render: bool,
}

impl OrientationArgs {
    /// The default go settings with these orientation flags.
    pub(super) fn go_config(self) -> lernr::tasks::go::GoConfig {
        lernr::tasks::go::GoConfig {
            heading_window_deg: self.heading_window,
            search_pitch: self.pitch_search,
            view_planning: !self.no_view_planning,
            render: if self.fast_render {
                lernr::map::render::RenderMode::Fast
            } else {
                lernr::map::render::RenderMode::Exact
            },
            ..Default::default()
        }
    }
}

/// How `locate` and `eval --image-queries` search.
#[derive(clap::Args, Clone)]
pub(super) struct LocateSearchArgs {
    /// Headings tried at every cell, evenly over 360° (the best are then refined at --refine-step).
    #[arg(long, default_value_t = lernr::query::locate::DEFAULT_HEADINGS)]
    headings: usize,
    /// Query cells farther than this from the camera are left out, metres.
    #[arg(long, default_value_t = lernr::query::locate::DEFAULT_QUERY_RANGE_M)]
    query_range: f64,
    /// Heading step of the refinement, degrees (0: none).
    #[arg(long, default_value_t = lernr::query::locate::DEFAULT_REFINE_STEP_DEG)]
    refine_step: f64,
    /// Answers scoring below this are marked as low confidence (the picture may be from elsewhere); default:
    /// the localizer's own (training-free 0.47; the learned one's config).
    #[arg(long)]
    min_confidence: Option<f32>,
    /// The learned localizer's folder (locator.safetensors, config.json); default: models/locator/ when it
    /// holds weights.
    #[arg(long)]
    locator: Option<PathBuf>,
    /// Use the training-free localizer only (no learned encoders).
    #[arg(long, conflicts_with = "locator")]
    training_free: bool,
}

impl LocateSearchArgs {
    /// The locator settings with `candidates` candidates.
    pub(super) fn config_with(&self, candidates: usize) -> lernr::query::locate::LocateConfig {
        lernr::query::locate::LocateConfig {
            headings: self.headings,
            query_range_m: self.query_range,
            candidates,
            refine_step_deg: self.refine_step,
            min_confidence: self.min_confidence,
            ..Default::default()
        }
    }

    /// The locator settings with the default number of candidates.
    pub(super) fn config(&self) -> lernr::query::locate::LocateConfig {
        self.config_with(lernr::query::locate::DEFAULT_LOCATE_CANDIDATES)
    }

    /// The learned localizer: `--locator`, else the default folder's when it has weights; none with
    /// `--training-free`.
    pub(super) fn learned(&self) -> Result<Option<lernr::models::locator::LocatorNet>> {
        use lernr::models::locator::LocatorNet;
        if self.training_free {
            return Ok(None);
        }
        Ok(match &self.locator {
            Some(dir) => Some(LocatorNet::load(dir)?),
            None => LocatorNet::load_default()?,
        })
    }
}

/// Which vision-language model: lernr's household model by default, CLIP with --clip.
#[derive(clap::Args, Clone)]
pub(super) struct ClipArgs {
    /// CLIP model folder (model.safetensors, config.json, tokenizer.json) — Hugging Face CLIPModel layout.
    /// Without it, lernr's household model is used.
    #[arg(long = "clip")]
    pub(super) clip_dir: Option<PathBuf>,
    /// Household model folder (image_tower.safetensors, config.json); default models/household-vl, or the
    /// folder recorded in the map.
    #[arg(long)]
    pub(super) household: Option<PathBuf>,
    /// all-MiniLM-L6-v2 folder (the household model's text tower).
    #[arg(long, default_value = lernr::models::minilm::DEFAULT_MINILM_DIR)]
    pub(super) minilm: PathBuf,
    /// Weight of the training-free ImageNet bridge in the household model's image embeddings, 0 to 1: 0 is
    /// the simulator-trained heads alone, 1 the bridge alone (the backbone's ImageNet classes as MiniLM
    /// words: what knows real photographs; docs/imagenet-bridge.md). Default: 0 for new embeddings (best on the
    /// simulated apartments), the map's own for a map. Real photographs and recordings: 1.
    #[arg(long, value_name = "WEIGHT")]
    pub(super) bridge: Option<f32>,
    /// Temperature of the ImageNet bridge's per-cell softmax in dense features (map cells). Default: 1 for
    /// new embeddings, the map's own for a map.
    #[arg(long, value_name = "T")]
    pub(super) bridge_temperature: Option<f32>,
    /// A confidence gate for the bridge: only patches the trained heads are less sure of than this (their
    /// top label's probability, 0–1) take the bridge, and a global embedding takes it by the share of such
    /// patches. Default: none (every patch at --bridge), the map's own for a map.
    #[arg(long, value_name = "CONFIDENCE")]
    pub(super) bridge_gate: Option<f32>,
    /// Folder of the ImageNet class names (scripts/fetch-imagenet-labels.sh).
    #[arg(long, value_name = "DIR", default_value = lernr::vl::imagenet::DEFAULT_IMAGENET_LABELS_DIR)]
    pub(super) imagenet_labels: PathBuf,
    /// CLIP tokenizer.json, when the model folder has none.
    #[arg(long)]
    pub(super) tokenizer: Option<PathBuf>,
    /// Input side for dense features (a multiple of the patch size; default the model's image size).
    #[arg(long)]
    pub(super) dense_size: Option<usize>,
}

impl ClipArgs {
    /// CLIP when --clip is given, else the household model.
    pub(super) fn source(&self) -> VlSource {
        let bridge_flags = self.bridge.is_some()
            || self.bridge_temperature.is_some()
            || self.bridge_gate.is_some();
        if self.clip_dir.is_some() && bridge_flags {
            tracing::warn!("--bridge, --bridge-temperature and --bridge-gate are the household model's: ignored with --clip");
        }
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
                bridge: Some(self.bridge_source(
                    self.bridge.unwrap_or(DEFAULT_BRIDGE_WEIGHT),
                    self.bridge_temperature.unwrap_or(BRIDGE_DENSE_TEMPERATURE),
                    self.bridge_gate,
                )),
            },
        }
    }

    fn bridge_source(
        &self,
        weight: f32,
        dense_temperature: f32,
        gate: Option<f32>,
    ) -> BridgeSource {
        BridgeSource {
            weight,
            labels_dir: self.imagenet_labels.clone(),
            dense_temperature,
            gate,
        }
    }

    /// What the flags ask for, if anything (otherwise the map's record decides).
    pub(super) fn preferred(&self) -> Option<VlSource> {
        let default_minilm = Path::new(lernr::models::minilm::DEFAULT_MINILM_DIR);
        // The bridge flags choose no model: `vl_for_map` applies them to the map's own.
        (self.clip_dir.is_some() || self.household.is_some() || self.minilm != default_minilm)
            .then(|| self.source())
    }
}

pub(super) fn load_vl(source: &VlSource) -> Result<Box<dyn VisionLanguage>> {
    source.load().with_context(|| match source {
        VlSource::Clip { dir, .. } => format!("loading CLIP from {}", dir.display()),
        VlSource::Household {
            dir,
            minilm_dir,
            bridge,
        } => format!(
            "loading the household model from {} and {}{} (pass --clip DIR for CLIP)",
            dir.display(),
            minilm_dir.display(),
            match bridge {
                Some(b) if b.weight > 0.0 => format!(
                    " with the ImageNet bridge at weight {} (class names in {}; --bridge 0 turns it off)",
                    b.weight,
                    b.labels_dir.display()
                ),
                _ => String::new(),
            }
        ),
    })
}

/// The backend that built the map: the flags' model if of the same backend, else the recorded one.
pub(super) fn vl_for_map(map: &LatentMap, args: &ClipArgs) -> Result<Box<dyn VisionLanguage>> {
    let Some(v) = &map.vl else {
        bail!("the map has no vision-language channels: rebuild it without --no-vl");
    };
    let mut source = VlSource::for_identity(&v.identity, args.preferred().as_ref())?;
    // Without --bridge / --bridge-temperature / --bridge-gate, the map's own blend (with the class names from
    // --imagenet-labels).
    if let VlSource::Household { bridge, .. } = &mut source {
        let recorded = v.identity.bridge.as_ref();
        let weight = args.bridge.or(recorded.map(|b| b.weight)).unwrap_or(0.0);
        let temperature = args
            .bridge_temperature
            .or(recorded.map(|b| b.dense_temperature))
            .unwrap_or(BRIDGE_DENSE_TEMPERATURE);
        let gate = args.bridge_gate.or(recorded.and_then(|b| b.gate));
        *bridge = Some(args.bridge_source(weight, temperature, gate));
    }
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

/// A progress bar on stderr: "`what` [=====>   ] pos/len `unit`, rate, eta".
pub(super) fn progress(len: u64, what: &str, unit: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{msg}} [{{bar:40}}] {{pos}}/{{len}} {unit}, {{per_sec}}, eta {{eta}}"
        ))
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// `f()`, with its stages timed when `on` (`--profile`).
pub(super) fn maybe_profile<R>(
    on: bool,
    f: impl FnOnce() -> R,
) -> (R, Option<lernr::core::profile::Profile>) {
    if on {
        let (r, p) = lernr::core::profile::record(f);
        (r, Some(p))
    } else {
        (f(), None)
    }
}

/// Prints a `--profile` table with milliseconds per `n` `unit`s, and the CPU it ran on.
pub(super) fn print_profile(profile: Option<lernr::core::profile::Profile>, n: usize, unit: &str) {
    let Some(profile) = profile else { return };
    println!(
        "\nwhere the time went ({}; {} threads):\n{}",
        lernr::core::cpu::describe(),
        rayon::current_num_threads(),
        profile.table(Some((n as u64, unit)))
    );
}

/// Where frames come from: a `lernr-trajectory/1` folder, or a recording in another dataset's layout read
/// directly (`--format`), with the readers' options (shared by `build` and `import`).
#[derive(clap::Args, Clone)]
pub(super) struct RecordingArgs {
    /// Frame selection: keep every N-th usable frame.
    #[arg(long, default_value_t = 1)]
    every: usize,
    /// Frame selection: at most this many frames (after --every).
    #[arg(long)]
    max_frames: Option<usize>,
    /// Depth readings beyond this many metres become "no reading".
    #[arg(long)]
    max_depth: Option<f64>,
    /// Camera intrinsics `fx,fy,cx,cy` in pixels of the frames as loaded (default: the recording's own).
    #[arg(long, value_parser = parse_intrinsics)]
    intrinsics: Option<[f64; 4]>,
    /// TUM RGB-D only: the benchmark's published calibration of camera fr1, fr2 or fr3 (default: from the
    /// folder name when it names the sequence, else 525/525/319.5/239.5 with a warning).
    #[arg(long)]
    camera: Option<lernr::core::datasets::TumCamera>,
}

impl RecordingArgs {
    pub(super) fn read_options(&self) -> lernr::core::datasets::ReadOptions {
        lernr::core::datasets::ReadOptions {
            every: self.every,
            max_frames: self.max_frames,
            max_depth_m: self.max_depth,
            intrinsics: self.intrinsics,
            tum_camera: self.camera,
        }
    }

    /// True when any reader option was given (they only apply to `--format` recordings).
    pub(super) fn any_given(&self) -> bool {
        self.every != 1
            || self.max_frames.is_some()
            || self.max_depth.is_some()
            || self.intrinsics.is_some()
            || self.camera.is_some()
    }
}

pub(super) fn parse_intrinsics(text: &str) -> std::result::Result<[f64; 4], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| format!("'{text}': {e}; expected fx,fy,cx,cy in pixels"))?;
    match values[..] {
        [fx, fy, cx, cy] if values.iter().all(|v| v.is_finite()) && fx > 0.0 && fy > 0.0 => {
            Ok([fx, fy, cx, cy])
        }
        _ => Err(format!(
            "'{text}': expected four numbers fx,fy,cx,cy in pixels (fx, fy > 0)"
        )),
    }
}

/// Prints what a dataset reader read and skipped.
pub(super) fn print_read_report(report: &lernr::core::datasets::ReadReport) {
    println!(
        "{}: {} of {} frames read (intrinsics: {})",
        report.format, report.read, report.listed, report.intrinsics_source
    );
    for (why, n) in &report.skipped {
        println!("  skipped {n}: {why}");
    }
    for w in &report.warnings {
        println!("  warning: {w}");
    }
}

/// Opens frames for `build`: the trajectory folder, or with `format` the recording read in place.
pub(super) fn open_frames(
    source: &Path,
    format: Option<lernr::core::datasets::DatasetFormat>,
    recording: &RecordingArgs,
) -> Result<lernr::core::trajectory::Trajectory> {
    match format {
        None => {
            if recording.any_given() {
                bail!("--every, --max-frames, --max-depth, --intrinsics and --camera read recordings of other layouts: give --format tum|replica|scannet (or use them with lernr import)");
            }
            Ok(lernr::core::trajectory::Trajectory::open(source)?)
        }
        Some(format) => {
            let (trajectory, report) =
                lernr::core::datasets::read_recording(format, source, &recording.read_options())?;
            print_read_report(&report);
            Ok(trajectory)
        }
    }
}

/// Prints how world up was decided.
pub(super) fn print_world_up(up: &lernr::map::WorldUp) {
    use lernr::core::up::up_name;
    match &up.estimate {
        None => tracing::info!("world up {}", up_name(&up.up)),
        Some(e) => println!(
            "world up {} estimated from the floor: normal ({:.4}, {:.4}, {:.4}){}, {} of {} points on it, RMS {:.1} mm, \
             {:.1}° from the cameras' mean up; first camera {:.2} m above it",
            up_name(&up.up),
            e.floor_normal[0],
            e.floor_normal[1],
            e.floor_normal[2],
            if e.snapped_by_deg > 0.0 {
                format!(", snapped to the axis by {:.2}°", e.snapped_by_deg)
            } else {
                String::new()
            },
            e.inliers,
            e.points,
            1000.0 * e.residual_m,
            e.tilt_from_cameras_deg,
            e.first_camera_height_m
        ),
    }
}

/// Training-only furniture to add to Sweet Home 3D's (`sim`, `classes`, `train-vl`).
#[derive(clap::Args, Clone, Default)]
pub(super) struct FurnitureArgs {
    /// Other furniture libraries, comma-separated: almond, homedecor, ufoai (fetched by
    /// scripts/fetch-furniture.sh; training apartments only: held-out scenes never use them).
    #[arg(long, value_delimiter = ',')]
    pub(super) furniture: Vec<lernr::sim::sources::ExtraLibrary>,
    /// Procedural pieces generated per class (training apartments only).
    #[arg(long, default_value_t = 0)]
    pub(super) procedural: usize,
}

impl FurnitureArgs {
    pub(super) fn sources(&self) -> lernr::sim::sources::FurnitureSources {
        lernr::sim::sources::FurnitureSources {
            libraries: self.furniture.clone(),
            procedural_per_class: self.procedural,
        }
    }
}
