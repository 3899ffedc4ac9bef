//! `lernr build` as a pipeline: a trajectory (a folder, or a recording read by [`crate::core::datasets`]) into a
//! map, frames loaded and encoded in batches; and `lernr build --extend`, more frames into an existing map.

use rayon::prelude::*;

use crate::core::error::{Error, Result};
use crate::core::geometry::GridSpec;
use crate::core::profile::stage;
use crate::core::trajectory::Trajectory;
use crate::core::up::{estimate_world_up, resolve_up, UpChoice, UP_ESTIMATE_FRAMES};
use crate::map::{EncoderFraming, FusionMode, HeightConfig, LatentMap, MapBuilder, VlMode};
use crate::models::RnrModel;
use crate::vl::VisionLanguage;

/// Frames encoded per batch by default.
pub const DEFAULT_BATCH: usize = 8;

/// How [`build_map`] builds.
#[derive(Debug, Clone, Copy)]
pub struct BuildConfig {
    pub grid: GridSpec,
    pub heights: HeightConfig,
    pub fusion: FusionMode,
    /// Frames loaded (in parallel) and encoded per batch.
    pub batch: usize,
    /// World up: `None` takes the trajectory's (`world_up`, else +y); [`UpChoice::Auto`] estimates it.
    pub up: Option<UpChoice>,
    /// How non-square frames enter the encoder.
    pub framing: EncoderFraming,
    /// Take the camera height above the floor (`heights.camera_height_m`) from the floor found in the first
    /// frames' depth ([`estimate_world_up`]) instead of the given one: for recordings whose camera height is
    /// not known (a hand-held camera).
    pub camera_height_from_floor: bool,
}

impl Default for BuildConfig {
    fn default() -> Self {
        BuildConfig {
            grid: GridSpec::default(),
            heights: HeightConfig::default(),
            fusion: FusionMode::Mean,
            batch: DEFAULT_BATCH,
            up: None,
            framing: EncoderFraming::default(),
            camera_height_from_floor: false,
        }
    }
}

/// Every frame of `trajectory` fused into a map with `model` (and with `vl`'s codes in `vl_mode`, when
/// given); `progress(done, total)` after each batch. The map frame is the first frame's camera, y along world
/// up ([`BuildConfig::up`]), yaw about it.
pub fn build_map(
    trajectory: &Trajectory,
    model: &RnrModel,
    vl: Option<(&dyn VisionLanguage, VlMode)>,
    cfg: &BuildConfig,
    progress: &dyn Fn(usize, usize),
) -> Result<LatentMap> {
    let first = trajectory.frames.first().ok_or_else(|| Error::Trajectory {
        path: trajectory.root.clone(),
        msg: "no frames".into(),
    })?;
    let (up, estimate) = resolve_up(cfg.up, trajectory)?;
    let mut heights = cfg.heights;
    if cfg.camera_height_from_floor {
        let floor = match estimate {
            Some(e) => e,
            None => estimate_world_up(trajectory, UP_ESTIMATE_FRAMES)?,
        };
        let agree = floor
            .floor_normal
            .iter()
            .zip(&up)
            .map(|(a, b)| a * b)
            .sum::<f64>();
        if agree < 5f64.to_radians().cos() {
            return Err(Error::Input(format!(
                "the floor found in the first frames is tilted {:.1}° from the world up given, so the camera \
                 height above it means nothing: check --up, or give --camera-height in metres",
                agree.clamp(-1.0, 1.0).acos().to_degrees()
            )));
        }
        heights.camera_height_m = floor.first_camera_height_m;
    }
    let mut builder = MapBuilder::new(
        model,
        trajectory.intrinsics,
        &first.camera_to_world,
        cfg.grid,
        heights,
        cfg.fusion,
    )?
    .with_world_up(up, estimate)?
    .with_encoder_framing(cfg.framing)?;
    if let Some((vl, mode)) = vl {
        builder = builder.with_vision_language(vl, mode)?;
    }
    add_trajectory(&mut builder, trajectory, cfg.batch, progress)?;
    Ok(builder.finish())
}

/// `map` with every frame of `trajectory` added (same grid, map frame, fusion, framing and world up; the
/// trajectory's poses must be in the world frame of the frames that built the map); `vl` must be the model
/// that built its vision-language channels. Refuses a map built with other RNR weights.
pub fn extend_map(
    map: LatentMap,
    trajectory: &Trajectory,
    model: &RnrModel,
    vl: Option<&dyn VisionLanguage>,
    batch: usize,
    progress: &dyn Fn(usize, usize),
) -> Result<LatentMap> {
    // The new frames must be in the map's world: a trajectory that records another world up is not.
    if let Some(up) = trajectory.world_up {
        let have = map.world_up.up;
        let cos = up.iter().zip(&have).map(|(a, b)| a * b).sum::<f64>();
        if cos < 1f64.to_radians().cos() {
            return Err(Error::Input(format!(
                "{} records world up {}, the map was built with {}: its poses are in another world frame than \
                 the map's frames",
                trajectory.root.display(),
                crate::core::up::up_name(&up),
                crate::core::up::up_name(&have)
            )));
        }
    }
    let mut builder = MapBuilder::resume(model, trajectory.intrinsics, map, vl)?;
    add_trajectory(&mut builder, trajectory, batch, progress)?;
    Ok(builder.finish())
}

fn add_trajectory(
    builder: &mut MapBuilder,
    trajectory: &Trajectory,
    batch: usize,
    progress: &dyn Fn(usize, usize),
) -> Result<()> {
    if batch == 0 {
        return Err(Error::Config("--batch must be at least 1".into()));
    }
    if trajectory.is_empty() {
        return Ok(());
    }
    let indices: Vec<usize> = (0..trajectory.len()).collect();
    let load = |chunk: &[usize]| {
        stage("read and decode frames", || {
            chunk
                .par_iter()
                .map(|&i| {
                    Ok((
                        trajectory.load_frame(i)?,
                        trajectory.frames[i].camera_to_world,
                    ))
                })
                .collect::<Result<Vec<_>>>()
        })
    };
    // The next batch is read and decoded on its own thread while this one is encoded and fused.
    std::thread::scope(|scope| {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        let chunks: Vec<&[usize]> = indices.chunks(batch).collect();
        let loader = scope.spawn(move || {
            for chunk in chunks {
                let frames = load(chunk);
                let failed = frames.is_err();
                if tx.send((chunk.len(), frames)).is_err() || failed {
                    break;
                }
            }
        });
        let mut done = 0;
        let result = (|| {
            for (n, frames) in rx.iter() {
                builder.add_frames(&frames?)?;
                done += n;
                progress(done, trajectory.len());
            }
            Ok(())
        })();
        // Unblock the loader when the builder stopped early (an error): dropping the receiver ends it.
        drop(rx);
        // A loader that panicked ended the channel early: never return a map short of frames as if complete.
        if let Err(panic) = loader.join() {
            std::panic::resume_unwind(panic);
        }
        result
    })
}
