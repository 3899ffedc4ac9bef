//! `lernr build`: a trajectory folder into a map file.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};

use super::common::*;
use lernr::core::geometry::GridSpec;
use lernr::core::trajectory::Trajectory;
use lernr::map::{save_map, FusionMode, HeightConfig, VlMode};
use lernr::models::RnrModel;
use lernr::tasks::build::{build_map, BuildConfig, DEFAULT_BATCH};
use lernr::vl::VisionLanguage;

#[derive(clap::Args)]
pub(super) struct BuildArgs {
    /// Trajectory folder (holding trajectory.json).
    trajectory: PathBuf,
    /// Output map file (safetensors).
    #[arg(short, long)]
    output: PathBuf,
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
    /// Camera height above the floor, metres (navigation statistics).
    #[arg(long, default_value_t = HeightConfig::default().camera_height_m)]
    camera_height: f64,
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
}

pub(super) fn run(args: BuildArgs) -> Result<()> {
    let BuildArgs {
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
    } = args;
    let grid = GridSpec::new(grid_size, cell_size)?;
    let nav = HeightConfig {
        camera_height_m: camera_height,
        robot_height_m: robot_height,
        ..HeightConfig::default()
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

#[allow(clippy::too_many_arguments)]
fn build(
    trajectory: &Path,
    output: &Path,
    weights: Option<PathBuf>,
    grid: GridSpec,
    nav: HeightConfig,
    fusion: FusionMode,
    batch: usize,
    vl: Option<(&dyn VisionLanguage, VlMode)>,
) -> Result<()> {
    if batch == 0 {
        bail!("--batch must be at least 1");
    }
    let traj = Trajectory::open(trajectory)?;
    let weights = lernr::models::rnr::find_weights(weights)?;
    let model = RnrModel::load(&weights)?;
    tracing::info!(
        "{} frames, {:?} model from {}",
        traj.len(),
        model.config.variant,
        weights.display()
    );
    let started = Instant::now();
    let bar = progress(traj.len() as u64, "building", "frames");
    let cfg = BuildConfig {
        grid,
        heights: nav,
        fusion,
        batch,
    };
    let map = build_map(&traj, &model, vl, &cfg, &|done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish_and_clear();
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
