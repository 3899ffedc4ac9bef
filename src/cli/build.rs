//! `lernr build`: a trajectory folder (or a recording read in place) into a map file, or more frames into one.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};

use super::common::*;
use lernr::core::geometry::GridSpec;
use lernr::core::profile::stage;
use lernr::core::trajectory::Trajectory;
use lernr::map::{load_map, save_map, FusionMode, HeightConfig, LatentMap};
use lernr::models::RnrModel;
use lernr::tasks::build::{build_map, extend_map, BuildConfig, DEFAULT_BATCH};
use lernr::vl::VisionLanguage;

#[derive(clap::Args)]
pub(super) struct BuildArgs {
    /// Trajectory folder (holding trajectory.json), or with --format a recording in that dataset's layout.
    trajectory: PathBuf,
    /// Output map file (safetensors); with --extend, default: the extended map itself (replaced atomically).
    #[arg(short, long, required_unless_present = "extend")]
    output: Option<PathBuf>,
    /// Add the trajectory's frames to this map instead of starting a new one: same grid, map frame, models
    /// and settings; its poses must be in the world frame of the frames that built the map. Refuses a map
    /// built with other weights.
    #[arg(long, conflicts_with_all = ["grid_size", "cell_size", "fusion", "camera_height", "robot_height", "up", "encoder_framing", "vl_mode"])]
    extend: Option<PathBuf>,
    /// Read the trajectory argument as a recording in this layout (tum, replica, scannet) instead of a
    /// lernr-trajectory/1 folder (lernr import converts one once).
    #[arg(long)]
    format: Option<lernr::core::datasets::DatasetFormat>,
    #[command(flatten)]
    recording: RecordingArgs,
    /// World up: auto (the floor in the first frames' depth), or an axis of the trajectory's world: +x, -x, +y,
    /// -y, +z, -z. Default: the trajectory's world_up (absent: +y).
    #[arg(long)]
    up: Option<lernr::core::up::UpChoice>,
    /// How frames that are not square enter the encoder.
    #[arg(long, default_value = "stretch")]
    encoder_framing: lernr::map::EncoderFraming,
    /// RNR-Map weights (.ckpt or .safetensors); default: $LERNR_RNR_WEIGHTS, then models/rnr/autoenc_large.*
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Grid cells per side.
    #[arg(long, default_value_t = GridSpec::default().size_cells)]
    grid_size: usize,
    /// Cell size in metres (the decoder was trained with 0.25).
    #[arg(long, default_value_t = GridSpec::default().cell_size_m)]
    cell_size: f64,
    /// Frames encoded per batch.
    #[arg(long, default_value_t = DEFAULT_BATCH)]
    batch: usize,
    /// How frames are merged into cells.
    #[arg(long, value_enum, default_value_t = FusionArg::Mean)]
    fusion: FusionArg,
    /// Camera height above the floor, metres (navigation statistics), or auto: from the floor found in the
    /// first frames' depth (hand-held recordings).
    #[arg(long, default_value_t = HeightConfig::default().camera_height_m.to_string())]
    camera_height: String,
    /// Robot height, metres: points between floor and this height are obstacles.
    #[arg(long, default_value_t = HeightConfig::default().robot_height_m)]
    robot_height: f64,
    #[command(flatten)]
    clip: ClipArgs,
    /// How vision-language codes enter the map.
    #[arg(long, value_enum, default_value_t = VlModeArg::Auto)]
    vl_mode: VlModeArg,
    /// Build RNR-Map codes only (no language search).
    #[arg(long)]
    no_vl: bool,
    /// Print where the time went, stage by stage (decode, encoder and its layers, VL model, splat, fusion,
    /// statistics, writing).
    #[arg(long)]
    profile: bool,
}

pub(super) fn run(args: BuildArgs) -> Result<()> {
    let BuildArgs {
        trajectory,
        output,
        extend,
        format,
        recording,
        up,
        encoder_framing,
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
        profile,
    } = args;
    let traj = open_frames(&trajectory, format, &recording)?;
    // Recordings read in place have no recorded world up: estimate it unless told.
    let up = up.or(format.map(|_| lernr::core::up::UpChoice::Auto));
    let weights = lernr::models::rnr::find_weights(weights)?;
    let model = RnrModel::load(&weights)?;
    tracing::info!(
        "{} frames, {:?} model from {}",
        traj.len(),
        model.config.variant,
        weights.display()
    );
    if let Some(map_path) = extend {
        let map = load_map(&map_path)?;
        // The model that built the map's vision-language channels (as querying does).
        let vl = match (&map.vl, no_vl) {
            (Some(_), false) => Some(vl_for_map(&map, &clip)?),
            _ => None,
        };
        let output = output.unwrap_or_else(|| map_path.clone());
        return extend_existing(&map_path, map, &traj, &output, &model, vl.as_deref(), batch);
    }
    let output = output.expect("clap requires --output without --extend");
    let vl = if no_vl {
        None
    } else {
        Some(load_vl(&clip.source())?)
    };
    let cfg = BuildConfig {
        grid: GridSpec::new(grid_size, cell_size)?,
        heights: HeightConfig {
            camera_height_m: match camera_height.as_str() {
                "auto" => HeightConfig::default().camera_height_m,
                text => text
                    .parse()
                    .with_context(|| format!("--camera-height {text}: expected metres or auto"))?,
            },
            robot_height_m: robot_height,
            ..HeightConfig::default()
        },
        camera_height_from_floor: camera_height == "auto",
        fusion: match fusion {
            FusionArg::Mean => FusionMode::Mean,
            FusionArg::RnrCompat => FusionMode::RnrCompat,
        },
        batch,
        up,
        framing: encoder_framing,
    };
    let vl = vl.as_deref().map(|v| (v, resolve_vl_mode(vl_mode, v)));
    let started = Instant::now();
    let bar = progress(traj.len() as u64, "building", "frames");
    let (map, profiled) = maybe_profile(profile, || {
        let map = build_map(&traj, &model, vl, &cfg, &|done, _| {
            bar.set_position(done as u64)
        })?;
        stage("write the map file", || save_map(&map, &output))
            .with_context(|| format!("writing {}", output.display()))?;
        anyhow::Ok(map)
    });
    let map = map?;
    bar.finish_and_clear();
    print_world_up(&map.world_up);
    if camera_height == "auto" {
        println!(
            "camera {:.2} m above the floor found in the first frames",
            map.height_config.camera_height_m
        );
    }
    report_built(&output, traj.len(), started, &map, "built");
    print_profile(profiled, traj.len(), "frame");
    Ok(())
}

fn extend_existing(
    map_path: &Path,
    map: LatentMap,
    traj: &Trajectory,
    output: &Path,
    model: &RnrModel,
    vl: Option<&dyn VisionLanguage>,
    batch: usize,
) -> Result<()> {
    let before = map.frame_poses.len();
    let started = Instant::now();
    let bar = progress(traj.len() as u64, "extending", "frames");
    let map = extend_map(map, traj, model, vl, batch, &|done, _| {
        bar.set_position(done as u64)
    })
    .with_context(|| format!("extending {}", map_path.display()))?;
    bar.finish_and_clear();
    save_map(&map, output).with_context(|| format!("writing {}", output.display()))?;
    report_built(
        output,
        traj.len(),
        started,
        &map,
        &format!("extended {} ({before} frames) into", map_path.display()),
    );
    Ok(())
}

fn report_built(output: &Path, frames: usize, started: Instant, map: &LatentMap, what: &str) {
    let secs = started.elapsed().as_secs_f64();
    println!(
        "{what} {} with {frames} frames in {secs:.1} s ({:.1} ms/frame): {} of {} cells observed, {} frames in the map",
        output.display(),
        1000.0 * secs / frames as f64,
        map.observed_cells(),
        map.grid.num_cells(),
        map.frame_poses.len()
    );
}
