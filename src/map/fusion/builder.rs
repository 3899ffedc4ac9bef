//! Building a map frame by frame.

use rayon::prelude::*;

#[allow(unused_imports)]
use super::*;
use crate::core::error::{Error, Result};
use crate::core::geometry::pose::{
    map_frame_from_first_camera, rigid_inverse, validate_rigid, Pose,
};
use crate::core::geometry::{GridSpec, Intrinsics};
use crate::core::image::resize_depth;
use crate::core::trajectory::RgbdFrame;
use crate::models::RnrModel;
use crate::vl::{PatchWeighting, VisionLanguage};

/// Builds a [`LatentMap`] from frames with an RNR-Map model, one frame at a time (a robot) or in batches.
pub struct MapBuilder<'m> {
    model: &'m RnrModel,
    intrinsics: Intrinsics,
    map: LatentMap,
    vl: Option<&'m dyn VisionLanguage>,
    /// `[S, S]`: the weights fused into each cell so far, where the map's dense patches are weighted.
    vl_weight_sum: Vec<f32>,
}

impl<'m> MapBuilder<'m> {
    /// Starts a map whose frame is the first camera's pose (yaw only).
    pub fn new(
        model: &'m RnrModel,
        intrinsics: Intrinsics,
        first_camera_to_world: &Pose,
        grid: GridSpec,
        height_config: HeightConfig,
        fusion: FusionMode,
    ) -> Result<Self> {
        intrinsics.validate()?;
        validate_rigid(first_camera_to_world)?;
        let map_to_world = map_frame_from_first_camera(first_camera_to_world);
        let mut map = LatentMap::new(grid, model.config.latent_dim, map_to_world, height_config)?;
        map.rnr_weights = Some(model.weights.clone());
        map.fusion = fusion;
        if (grid.cell_size_m - model.config.trained_cell_size_m).abs() > 1e-9 {
            tracing::warn!(
                "grid cells of {} m differ from the {} m the RNR decoder was trained with: renders will be wrong",
                grid.cell_size_m,
                model.config.trained_cell_size_m
            );
        }
        Ok(MapBuilder {
            model,
            intrinsics,
            map,
            vl: None,
            vl_weight_sum: Vec::new(),
        })
    }

    /// Also fuses vision-language codes from `vl` (before any frame is added).
    pub fn with_vision_language(
        mut self,
        vl: &'m dyn VisionLanguage,
        mode: VlMode,
    ) -> Result<Self> {
        if !self.map.frame_poses.is_empty() {
            return Err(Error::Config(
                "add the vision-language model before the first frame".into(),
            ));
        }
        let cells = self.map.grid.num_cells();
        let weighting = match mode {
            VlMode::Dense => vl.patch_weighting(),
            VlMode::Global => PatchWeighting::Uniform,
        };
        if weighting != PatchWeighting::Uniform {
            self.vl_weight_sum = vec![0.0; cells];
        }
        self.map.vl = Some(VlChannels {
            mode,
            identity: vl.identity().clone(),
            weighting,
            data: vec![0.0; vl.dim() * cells],
            count: vec![0; cells],
        });
        self.vl = Some(vl);
        Ok(self)
    }

    /// The map built so far.
    pub fn map(&self) -> &LatentMap {
        &self.map
    }

    /// Encodes `frames` (one batch through the encoder) and fuses them in order.
    pub fn add_frames(&mut self, frames: &[(RgbdFrame, Pose)]) -> Result<()> {
        if frames.is_empty() {
            return Ok(());
        }
        let cfg = &self.model.config;
        let res = cfg.img_res;
        for (i, (f, pose)) in frames.iter().enumerate() {
            f.validate()
                .map_err(|e| Error::Input(format!("frame {} of the batch: {e}", i)))?;
            validate_rigid(pose)?;
            if (f.width, f.height)
                != (
                    self.intrinsics.width as usize,
                    self.intrinsics.height as usize,
                )
            {
                return Err(Error::Input(format!(
                    "frame {i} of the batch is {}x{}, the intrinsics say {}x{}",
                    f.width, f.height, self.intrinsics.width, self.intrinsics.height
                )));
            }
        }
        let inputs: Vec<f32> = frames
            .par_iter()
            .map(|(f, _)| encoder_input(f, res, cfg.depth_max_m))
            .flatten_iter()
            .collect();
        let (latents, lr, _) = self
            .model
            .encoder
            .encode_planar(&inputs, frames.len(), res, res);
        let per_frame = cfg.latent_dim * lr * lr;
        let latent_intrinsics = self.intrinsics.scaled_to(lr as u32, lr as u32);
        let world_to_map = rigid_inverse(&self.map.map_to_world);
        let (h, w) = (
            self.intrinsics.height as usize,
            self.intrinsics.width as usize,
        );
        let rgbs: Vec<&[f32]> = frames.iter().map(|(f, _)| f.rgb.as_slice()).collect();
        let (globals, dense) = match (self.vl, self.map.vl.as_ref().map(|v| v.mode)) {
            (Some(vl), Some(VlMode::Global)) => (Some(vl.embed_frames(&rgbs, h, w)?), None),
            (Some(vl), Some(VlMode::Dense)) => (None, Some(vl.dense_frames(&rgbs, h, w)?)),
            _ => (None, None),
        };
        // Per frame, each latent pixel's weight: that of the patch it lies in (weighted maps only).
        let pixel_weights = match (self.vl, &dense, &self.map.vl) {
            (Some(vl), Some(dense), Some(vlc)) if vlc.weighting != PatchWeighting::Uniform => Some(
                dense
                    .iter()
                    .map(|dn| pixel_weights(vl, dn, lr))
                    .collect::<Result<Vec<_>>>()?,
            ),
            _ => None,
        };
        for (i, (f, camera_to_world)) in frames.iter().enumerate() {
            let camera_to_map = world_to_map * camera_to_world;
            let depth_latent = resize_depth(&f.depth_m, h, w, lr, lr);
            let hits = self
                .map
                .frame_hits(&depth_latent, &latent_intrinsics, &camera_to_map);
            self.map.splat_latent_hits(
                &latents[i * per_frame..(i + 1) * per_frame],
                &hits,
                &camera_to_map,
            );
            self.map
                .accumulate_heights(&f.depth_m, &self.intrinsics, &camera_to_map);
            if let Some(vlc) = self.map.vl.as_mut() {
                let d = vlc.dim();
                if let Some(g) = &globals {
                    let e = &g[i];
                    merge_frame(&hits, d, |_, ch| e[ch], &mut vlc.data, &mut vlc.count);
                } else if let Some(dn) = &dense {
                    let up = upsample_dense(&dn[i], lr, lr);
                    let n = lr * lr;
                    if let Some(weights) = &pixel_weights {
                        merge_frame_weighted(
                            &hits,
                            d,
                            |p, ch| up[ch * n + p],
                            &weights[i],
                            vlc,
                            &mut self.vl_weight_sum,
                        );
                    } else {
                        merge_frame(
                            &hits,
                            d,
                            |p, ch| up[ch * n + p],
                            &mut vlc.data,
                            &mut vlc.count,
                        );
                    }
                }
            }
        }
        Ok(())
    }

    /// Encodes and fuses one frame.
    pub fn add_frame(&mut self, frame: RgbdFrame, camera_to_world: Pose) -> Result<()> {
        self.add_frames(&[(frame, camera_to_world)])
    }

    /// The finished map.
    pub fn finish(self) -> LatentMap {
        self.map
    }
}
