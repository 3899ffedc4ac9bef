//! `lernr build` as a pipeline: a trajectory folder into a map, frames loaded and encoded in batches.

use rayon::prelude::*;

use crate::core::error::{Error, Result};
use crate::core::geometry::GridSpec;
use crate::core::trajectory::Trajectory;
use crate::map::{FusionMode, HeightConfig, LatentMap, MapBuilder, VlMode};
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
}

impl Default for BuildConfig {
    fn default() -> Self {
        BuildConfig {
            grid: GridSpec::default(),
            heights: HeightConfig::default(),
            fusion: FusionMode::Mean,
            batch: DEFAULT_BATCH,
        }
    }
}

/// Every frame of `trajectory` fused into a map with `model` (and with `vl`'s codes in `vl_mode`, when
/// given); `progress(done, total)` after each batch. The map frame is the first frame's camera (yaw only).
pub fn build_map(
    trajectory: &Trajectory,
    model: &RnrModel,
    vl: Option<(&dyn VisionLanguage, VlMode)>,
    cfg: &BuildConfig,
    progress: &dyn Fn(usize, usize),
) -> Result<LatentMap> {
    if cfg.batch == 0 {
        return Err(Error::Config("--batch must be at least 1".into()));
    }
    let first = trajectory.frames.first().ok_or_else(|| Error::Trajectory {
        path: trajectory.root.clone(),
        msg: "no frames".into(),
    })?;
    let mut builder = MapBuilder::new(
        model,
        trajectory.intrinsics,
        &first.camera_to_world,
        cfg.grid,
        cfg.heights,
        cfg.fusion,
    )?;
    if let Some((vl, mode)) = vl {
        builder = builder.with_vision_language(vl, mode)?;
    }
    let indices: Vec<usize> = (0..trajectory.len()).collect();
    let mut done = 0;
    for chunk in indices.chunks(cfg.batch) {
        let frames = chunk
            .par_iter()
            .map(|&i| {
                Ok((
                    trajectory.load_frame(i)?,
                    trajectory.frames[i].camera_to_world,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        builder.add_frames(&frames)?;
        done += chunk.len();
        progress(done, trajectory.len());
    }
    Ok(builder.finish())
}
