//! Building a map frame by frame.

use rayon::prelude::*;

#[allow(unused_imports)]
use super::*;
use crate::core::error::{Error, Result};
use crate::core::geometry::pose::{map_frame_with_up, rigid_inverse, validate_rigid, Pose};
use crate::core::geometry::{GridSpec, Intrinsics};
use crate::core::image::resize_depth;
use crate::core::profile::{stage, StageGuard};
use crate::core::trajectory::RgbdFrame;
use crate::core::up::UpEstimate;
use crate::models::RnrModel;
use crate::vl::{PatchWeighting, VisionLanguage};

/// Builds a [`LatentMap`] from frames with an RNR-Map model, one frame at a time (a robot) or in batches.
pub struct MapBuilder<'m> {
    model: &'m RnrModel,
    intrinsics: Intrinsics,
    map: LatentMap,
    vl: Option<&'m dyn VisionLanguage>,
    /// The pose the map frame was taken from (re-read when world up is set).
    first_camera_to_world: Pose,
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
        let map_to_world = map_frame_with_up(first_camera_to_world, &[0.0, 1.0, 0.0]);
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
            first_camera_to_world: *first_camera_to_world,
        })
    }

    /// Continues `map` with frames of a camera with `intrinsics`, in the same world frame as the frames that
    /// built it (`lernr build --extend`): same grid, map frame, fusion and world up; `vl` must be the model
    /// that built its vision-language channels (and is required when the map has them). Refuses a map built
    /// with other RNR weights, or a confidence-weighted map written without its weight sums.
    pub fn resume(
        model: &'m RnrModel,
        intrinsics: Intrinsics,
        map: LatentMap,
        vl: Option<&'m dyn VisionLanguage>,
    ) -> Result<Self> {
        intrinsics.validate()?;
        match &map.rnr_weights {
            Some(w) if w.tensors_sha256 == model.weights.tensors_sha256 => {}
            Some(w) => {
                return Err(Error::ModelMismatch(format!(
                    "the map was built with RNR weights {} (tensors sha256 {}), these are {} ({}): extend it with \
                     the weights that built it",
                    w.path.display(),
                    short(&w.tensors_sha256),
                    model.weights.path.display(),
                    short(&model.weights.tensors_sha256)
                )))
            }
            None => {
                return Err(Error::ModelMismatch(
                    "the map does not record the RNR weights that built it, so frames added now could not be \
                     told apart from its own: rebuild it"
                        .into(),
                ))
            }
        }
        if map.latent_dim != model.config.latent_dim {
            return Err(Error::ModelMismatch(format!(
                "the map holds {}-channel codes, the model makes {}",
                map.latent_dim, model.config.latent_dim
            )));
        }
        match (&map.vl, vl) {
            (None, None) => {}
            (None, Some(_)) => {
                return Err(Error::ModelMismatch(
                    "the map has no vision-language channels to extend: build it again with a \
                     vision-language model, or extend it with --no-vl"
                        .into(),
                ))
            }
            (Some(channels), None) => {
                return Err(Error::ModelMismatch(format!(
                    "the map has {} vision-language channels; extend them with the model that built them",
                    channels.identity.backend
                )))
            }
            (Some(channels), Some(vl)) => {
                channels.identity.check_model(vl.identity(), "extend the map")?;
                if channels.weighting != PatchWeighting::Uniform
                    && channels.weight_sum.len() != map.grid.num_cells()
                {
                    return Err(Error::MapFile {
                        path: "(the map)".into(),
                        msg: "its confidence-weighted vision-language channels were written without their \
                              weight sums (tensor vl_weight; lernr before 0.x), so they cannot be extended: rebuild it"
                            .into(),
                    });
                }
            }
        }
        let first_camera_to_world = map
            .frame_poses
            .first()
            .map_or(map.map_to_world, |p| map.map_to_world * p);
        Ok(MapBuilder {
            model,
            intrinsics,
            map,
            vl,
            first_camera_to_world,
        })
    }

    /// Sets world up (a unit vector in world coordinates; +y by default) and with it the map frame: origin at
    /// the first camera, y along `up`, the first camera's yaw about it. `estimate` records what `--up auto`
    /// found. Before the first frame.
    pub fn with_world_up(mut self, up: [f64; 3], estimate: Option<UpEstimate>) -> Result<Self> {
        if !self.map.frame_poses.is_empty() {
            return Err(Error::Config("set world up before the first frame".into()));
        }
        let up = crate::core::trajectory::unit_up(up)
            .map_err(|m| Error::Config(format!("world up: {m}")))?;
        self.map.map_to_world = map_frame_with_up(&self.first_camera_to_world, &up);
        self.map.world_up = WorldUp { up, estimate };
        Ok(self)
    }

    /// How non-square frames enter the encoder ([`EncoderFraming`]). Before the first frame.
    pub fn with_encoder_framing(mut self, framing: EncoderFraming) -> Result<Self> {
        if !self.map.frame_poses.is_empty() {
            return Err(Error::Config(
                "set the encoder framing before the first frame".into(),
            ));
        }
        self.map.encoder_framing = framing;
        Ok(self)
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
        self.map.vl = Some(VlChannels {
            mode,
            identity: vl.identity().clone(),
            weighting,
            data: vec![0.0; vl.dim() * cells],
            count: vec![0; cells],
            weight_sum: if weighting == PatchWeighting::Uniform {
                Vec::new()
            } else {
                vec![0.0; cells]
            },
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
        if let Some(vlc) = &self.map.vl {
            if vlc.weighting != PatchWeighting::Uniform && vlc.weight_sum.len() != vlc.count.len() {
                return Err(Error::Input(format!(
                    "confidence-weighted vision-language channels need a weight sum per cell ({}), they have {}",
                    vlc.count.len(),
                    vlc.weight_sum.len()
                )));
            }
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
        // What the encoder (and the vision-language model, whose patches land where the latents do) sees:
        // the whole frame, or its centred square.
        let window = self.map.encoder_framing.window(
            self.intrinsics.width as usize,
            self.intrinsics.height as usize,
        );
        let cropped: Vec<RgbdFrame> = match window {
            Some(win) => frames.par_iter().map(|(f, _)| crop_frame(f, win)).collect(),
            None => Vec::new(),
        };
        let seen = |i: usize| -> &RgbdFrame { cropped.get(i).unwrap_or(&frames[i].0) };
        let seen_intrinsics = match window {
            Some((col, row, side)) => Intrinsics {
                width: side as u32,
                height: side as u32,
                cx: self.intrinsics.cx - col as f64,
                cy: self.intrinsics.cy - row as f64,
                ..self.intrinsics
            },
            None => self.intrinsics,
        };
        let inputs: Vec<f32> = stage("encoder input (resize, normalise)", || {
            (0..frames.len())
                .into_par_iter()
                .map(|i| encoder_input(seen(i), res, cfg.depth_max_m))
                .flatten_iter()
                .collect()
        });
        let (latents, lr, _) = stage("RNR encoder", || {
            self.model
                .encoder
                .encode_planar(&inputs, frames.len(), res, res)
        });
        let per_frame = cfg.latent_dim * lr * lr;
        let latent_intrinsics = seen_intrinsics.scaled_to(lr as u32, lr as u32);
        let world_to_map = rigid_inverse(&self.map.map_to_world);
        let (h, w) = (
            seen_intrinsics.height as usize,
            seen_intrinsics.width as usize,
        );
        let rgbs: Vec<&[f32]> = (0..frames.len()).map(|i| seen(i).rgb.as_slice()).collect();
        let vl_mode = self.map.vl.as_ref().map(|v| v.mode);
        let weighting = self.map.vl.as_ref().map(|v| v.weighting);
        let vl = self.vl;
        let map = &self.map;
        // The vision-language model runs while this thread finds the cells each frame's latent pixels land in
        // (which needs one thread only): the other core is not left idle meanwhile. Nothing in the map changes
        // until both have succeeded, so a failed batch leaves the map as it was.
        let (vl_out, hits_per_frame) = rayon::join(
            || -> Result<_> {
                let (globals, dense) = match (vl, vl_mode) {
                    (Some(vl), Some(VlMode::Global)) => stage("vision-language model", || {
                        Ok::<_, Error>((Some(vl.embed_frames(&rgbs, h, w)?), None))
                    })?,
                    (Some(vl), Some(VlMode::Dense)) => stage("vision-language model", || {
                        Ok::<_, Error>((None, Some(vl.dense_frames(&rgbs, h, w)?)))
                    })?,
                    _ => (None, None),
                };
                let outputs = match (&globals, &dense) {
                    (Some(g), _) => g.len(),
                    (_, Some(dn)) => dn.len(),
                    _ => frames.len(),
                };
                if outputs != frames.len() {
                    return Err(Error::Input(format!(
                        "the vision-language model gave {outputs} outputs for {} frames",
                        frames.len()
                    )));
                }
                // Per frame, each latent pixel's weight: that of the patch it lies in (weighted maps only).
                let pixel_weights = match (vl, &dense, weighting) {
                    (Some(vl), Some(dense), Some(wt)) if wt != PatchWeighting::Uniform => Some(
                        dense
                            .iter()
                            .map(|dn| pixel_weights(vl, dn, lr))
                            .collect::<Result<Vec<_>>>()?,
                    ),
                    _ => None,
                };
                Ok((globals, dense, pixel_weights))
            },
            || -> Vec<Vec<(usize, usize)>> {
                stage("splat RNR latents", || {
                    frames
                        .iter()
                        .enumerate()
                        .map(|(i, (_, camera_to_world))| {
                            let camera_to_map = world_to_map * camera_to_world;
                            let depth_latent = resize_depth(&seen(i).depth_m, h, w, lr, lr);
                            map.frame_hits(&depth_latent, &latent_intrinsics, &camera_to_map)
                        })
                        .collect()
                })
            },
        );
        let (globals, dense, pixel_weights) = vl_out?;
        for (i, ((f, camera_to_world), hits)) in frames.iter().zip(&hits_per_frame).enumerate() {
            let camera_to_map = world_to_map * camera_to_world;
            stage("splat RNR latents", || {
                self.map.splat_latent_hits(
                    &latents[i * per_frame..(i + 1) * per_frame],
                    hits,
                    &camera_to_map,
                )
            });
            stage("height and colour statistics", || {
                self.map.accumulate_points(
                    &f.depth_m,
                    Some(&f.rgb),
                    &self.intrinsics,
                    &camera_to_map,
                )
            });
        }
        let Some(vlc) = self.map.vl.as_mut() else {
            return Ok(());
        };
        let _fusion = StageGuard::new("fuse vision-language codes");
        let d = vlc.dim();
        if let Some(g) = &globals {
            for (hits, e) in hits_per_frame.iter().zip(g) {
                let add = |_: usize, c0: usize, sum: &mut [f32]| {
                    sum.iter_mut().zip(&e[c0..]).for_each(|(m, v)| *m += v);
                };
                merge_frame(hits, d, add, &mut vlc.data, &mut vlc.count);
            }
        } else if let Some(dense) = &dense {
            // The dense codes at latent resolution, every frame of the batch in parallel (pixel-major: each
            // hit pixel's code is one contiguous run).
            let upsampled: Vec<Vec<f32>> = dense
                .par_iter()
                .map(|dn| upsample_dense_pixel_major(dn, lr, lr))
                .collect();
            for (i, (hits, up)) in hits_per_frame.iter().zip(&upsampled).enumerate() {
                let code = |p: usize| &up[p * d..(p + 1) * d];
                if let Some(weights) = &pixel_weights {
                    merge_frame_weighted(hits, d, code, &weights[i], vlc);
                } else {
                    let add = |p: usize, c0: usize, sum: &mut [f32]| {
                        sum.iter_mut()
                            .zip(&code(p)[c0..])
                            .for_each(|(m, v)| *m += v);
                    };
                    merge_frame(hits, d, add, &mut vlc.data, &mut vlc.count);
                }
            }
            upsampled
                .into_iter()
                .for_each(crate::kernels::buffers::recycle);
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

/// The `(column, row, side)` square of `frame`.
fn crop_frame(frame: &RgbdFrame, (col, row, side): (usize, usize, usize)) -> RgbdFrame {
    let (w, h) = (frame.width, frame.height);
    let n = side * side;
    let mut rgb = Vec::with_capacity(3 * n);
    for c in 0..3 {
        for y in row..row + side {
            let start = c * w * h + y * w + col;
            rgb.extend_from_slice(&frame.rgb[start..start + side]);
        }
    }
    let mut depth_m = Vec::with_capacity(n);
    for y in row..row + side {
        depth_m.extend_from_slice(&frame.depth_m[y * w + col..y * w + col + side]);
    }
    RgbdFrame {
        width: side,
        height: side,
        rgb,
        depth_m,
    }
}

fn short(sha: &str) -> &str {
    sha.get(..12).unwrap_or(sha)
}
