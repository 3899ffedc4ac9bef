//! Fusion of RGB-D frames into the latent grid (RNR-Map's `calculate_mask_func` + `embed_obs`).
//!
//! Each frame is encoded to `L × L` unit-norm pixel latents (L = 64 for the large model); every latent pixel
//! is back-projected with the frame's depth (resized to `L × L` as RNR-Map does) and pose, and lands in the
//! cell under it. A cell holds the mean of every pixel latent that ever fell into it: per frame the cell mean,
//! merged with the count-weighted running mean `w ← (w_frame·n + w·N)/(N + n)`, exactly as `embed_obs` one
//! frame at a time. Unlike the original, pixels without a depth reading and points outside the grid are
//! skipped (the original piles them onto the camera cell and the border).
//!
//! Navigation statistics come from the full-resolution depth: per cell the number of points, the number at
//! floor level, the number between floor and robot height (obstacles), and min/max height.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::core::error::{Error, Result};
use crate::core::geometry::pose::{
    map_frame_from_first_camera, rigid_inverse, validate_rigid, Pose,
};
use crate::core::geometry::{GridSpec, Intrinsics};
use crate::core::image::{resize_bilinear, resize_depth};
use crate::core::trajectory::RgbdFrame;
use crate::models::{RnrModel, WeightsInfo};
pub use crate::vl::VlMode;
use crate::vl::{DenseFeatures, PatchWeighting, VisionLanguage, VlIdentity};

/// How frames are merged into the grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FusionMode {
    /// Each cell is the exact mean of every pixel latent that fell into it; `rnr_count` counts them
    /// (0 = never observed).
    #[default]
    Mean,
    /// RNR-Map's `embed_obs` arithmetic to the bit, including its quirk: whenever a frame is merged with a
    /// previous map, never-observed cells get a pseudo-count of 1 (`N[N == 0] = 1`), so a cell first seen
    /// later is damped by `n / (n + 1)`. For reproducing the original's maps.
    RnrCompat,
}

/// Vision-language channels of a map, with their own counts.
#[derive(Debug, Clone, PartialEq)]
pub struct VlChannels {
    pub mode: VlMode,
    pub identity: VlIdentity,
    /// How dense patches were weighed ([`VisionLanguage::patch_weighting`]; always uniform for global codes).
    pub weighting: PatchWeighting,
    /// `[D, S, S]`: mean of the unit-norm embeddings fused into each cell (weighted as `weighting` says; not
    /// re-normalised; 0 = unobserved).
    pub data: Vec<f32>,
    /// `[S, S]`: embedding samples (depth points) fused into each cell.
    pub count: Vec<u32>,
}

impl VlChannels {
    /// Embedding size.
    pub fn dim(&self) -> usize {
        self.identity.dim
    }
}

/// Height bands of the per-cell height statistics ([`HeightStats`]), metres: what counts as floor and as obstacle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeightConfig {
    /// Camera height above the floor (Habitat's agent: 1.25 m). The floor is at `y = -camera_height_m` in the
    /// map frame.
    pub camera_height_m: f64,
    /// Points within this distance of the floor count as floor.
    pub floor_tolerance_m: f64,
    /// Points between floor + tolerance and this height above the floor count as obstacles.
    pub robot_height_m: f64,
}

impl Default for HeightConfig {
    fn default() -> Self {
        HeightConfig {
            camera_height_m: 1.25,
            floor_tolerance_m: 0.1,
            robot_height_m: 1.5,
        }
    }
}

/// Per-cell height statistics of the depth points (what the planner reads occupancy from), each `[S, S]` row-major (index `r·S + q`).
#[derive(Debug, Clone, PartialEq)]
pub struct HeightStats {
    /// Depth points (full resolution) that fell into the cell.
    pub point_count: Vec<u32>,
    /// Of those, points at floor level.
    pub floor_count: Vec<u32>,
    /// Of those, points between floor level and robot height.
    pub obstacle_count: Vec<u32>,
    /// Lowest / highest point height `y` in the map frame, metres (0 where `point_count` is 0).
    pub height_min_m: Vec<f32>,
    pub height_max_m: Vec<f32>,
    /// Highest obstacle-band point (between floor level and robot height) per cell, map-frame `y` in metres;
    /// −∞ where the cell has none (and in maps written before lernr kept it): the top of the furniture there,
    /// which `height_max_m` (polluted by ceiling points seen from afar) is not.
    pub obstacle_top_m: Vec<f32>,
    /// Lowest obstacle-band point per cell, map-frame `y` in metres; +∞ where the cell has none, −∞ in maps
    /// written before lernr kept it (read as "from the floor"): above the floor where the object hangs (a TV on
    /// the wall, a shelf) and the robot saw under it.
    pub obstacle_bottom_m: Vec<f32>,
}

impl HeightStats {
    fn new(cells: usize) -> Self {
        HeightStats {
            point_count: vec![0; cells],
            floor_count: vec![0; cells],
            obstacle_count: vec![0; cells],
            height_min_m: vec![0.0; cells],
            height_max_m: vec![0.0; cells],
            obstacle_top_m: vec![f32::NEG_INFINITY; cells],
            obstacle_bottom_m: vec![f32::INFINITY; cells],
        }
    }
}

/// A latent map: RNR-Map codes per cell plus what navigation needs.
#[derive(Debug, Clone, PartialEq)]
pub struct LatentMap {
    pub grid: GridSpec,
    /// Latent code size (32 for RNR-Map).
    pub latent_dim: usize,
    /// `[C, S, S]`, index `[c, r, q]`: mean unit-norm pixel latent per cell (0 where never observed).
    pub rnr: Vec<f32>,
    /// `[S, S]`: pixel latents fused into each cell.
    pub rnr_count: Vec<u32>,
    pub heights: HeightStats,
    pub height_config: HeightConfig,
    /// The map frame in world coordinates (first camera, yaw only).
    pub map_to_world: Pose,
    /// `camera_to_map` of every fused frame, in order.
    pub frame_poses: Vec<Pose>,
    /// The encoder weights that built the codes.
    pub rnr_weights: Option<WeightsInfo>,
    /// How frames were merged.
    pub fusion: FusionMode,
    /// Vision-language channels, when the map was built with a vision-language model.
    pub vl: Option<VlChannels>,
}

impl LatentMap {
    /// An empty map.
    pub fn new(
        grid: GridSpec,
        latent_dim: usize,
        map_to_world: Pose,
        height_config: HeightConfig,
    ) -> Result<Self> {
        grid.validate()?;
        validate_rigid(&map_to_world)?;
        let cells = grid.num_cells();
        Ok(LatentMap {
            grid,
            latent_dim,
            rnr: vec![0.0; latent_dim * cells],
            rnr_count: vec![0; cells],
            heights: HeightStats::new(cells),
            height_config,
            map_to_world,
            frame_poses: Vec::new(),
            rnr_weights: None,
            fusion: FusionMode::Mean,
            vl: None,
        })
    }

    /// Number of cells that received at least one latent.
    pub fn observed_cells(&self) -> usize {
        self.rnr_count.iter().filter(|&&c| c > 0).count()
    }

    /// The codes laid out cell-major, `[S, S, C]`, for lookups.
    pub fn rnr_cell_major(&self) -> Vec<f32> {
        let cells = self.grid.num_cells();
        let c = self.latent_dim;
        let mut out = vec![0f32; cells * c];
        for ch in 0..c {
            for (cell, v) in self.rnr[ch * cells..(ch + 1) * cells].iter().enumerate() {
                out[cell * c + ch] = *v;
            }
        }
        out
    }

    /// The cells hit by the latent pixels of a frame: `(cell, pixel)` sorted by cell, skipping pixels without
    /// depth and points outside the grid.
    pub fn frame_hits(
        &self,
        depth_m: &[f32],
        intrinsics: &Intrinsics,
        camera_to_map: &Pose,
    ) -> Vec<(usize, usize)> {
        let mut hits: Vec<(usize, usize)> = back_project(intrinsics, camera_to_map, depth_m)
            .iter()
            .enumerate()
            .filter_map(|(p, pt)| {
                let pt = pt.as_ref()?;
                let (r, q) = self.grid.cell_of(pt[0], pt[2])?;
                Some((r * self.grid.size_cells + q, p))
            })
            .collect();
        hits.sort_unstable();
        hits
    }

    /// Splats one frame's latents: `latents` `[C, L·L]` (unit norm per pixel), `depth_m` `[L·L]` planar depth at
    /// the latent resolution (0 = no reading), `intrinsics` of the camera at that resolution. Records the pose
    /// in `frame_poses`.
    pub fn splat_latents(
        &mut self,
        latents: &[f32],
        depth_m: &[f32],
        intrinsics: &Intrinsics,
        camera_to_map: &Pose,
    ) -> Result<()> {
        let n = (intrinsics.width * intrinsics.height) as usize;
        let c = self.latent_dim;
        if latents.len() != c * n || depth_m.len() != n {
            return Err(Error::Input(format!(
                "splat needs {c}x{n} latents and {n} depths, got {} and {}",
                latents.len(),
                depth_m.len()
            )));
        }
        let hits = self.frame_hits(depth_m, intrinsics, camera_to_map);
        self.splat_latent_hits(latents, &hits, camera_to_map);
        Ok(())
    }

    /// [`LatentMap::splat_latents`] with the cells already assigned by [`LatentMap::frame_hits`]
    /// (`latents` `[C, n]` for the frame's `n` latent pixels).
    fn splat_latent_hits(
        &mut self,
        latents: &[f32],
        hits: &[(usize, usize)],
        camera_to_map: &Pose,
    ) {
        let n = latents.len() / self.latent_dim;
        merge_frame(
            hits,
            self.latent_dim,
            |p, ch| latents[ch * n + p],
            &mut self.rnr,
            &mut self.rnr_count,
        );
        if self.fusion == FusionMode::RnrCompat && !self.frame_poses.is_empty() {
            self.rnr_count
                .iter_mut()
                .filter(|c| **c == 0)
                .for_each(|c| *c = 1);
        }
        self.frame_poses.push(*camera_to_map);
    }

    /// Adds one frame's full-resolution depth to the navigation statistics.
    pub fn accumulate_heights(
        &mut self,
        depth_m: &[f32],
        intrinsics: &Intrinsics,
        camera_to_map: &Pose,
    ) {
        let floor = -self.height_config.camera_height_m as f32;
        let tol = self.height_config.floor_tolerance_m as f32;
        let top = floor + self.height_config.robot_height_m as f32;
        for pt in back_project(intrinsics, camera_to_map, depth_m)
            .into_iter()
            .flatten()
        {
            let Some((r, q)) = self.grid.cell_of(pt[0], pt[2]) else {
                continue;
            };
            let cell = r * self.grid.size_cells + q;
            let y = pt[1];
            let nav = &mut self.heights;
            if nav.point_count[cell] == 0 {
                nav.height_min_m[cell] = y;
                nav.height_max_m[cell] = y;
            } else {
                nav.height_min_m[cell] = nav.height_min_m[cell].min(y);
                nav.height_max_m[cell] = nav.height_max_m[cell].max(y);
            }
            nav.point_count[cell] += 1;
            if (y - floor).abs() <= tol {
                nav.floor_count[cell] += 1;
            } else if y > floor + tol && y < top {
                nav.obstacle_count[cell] += 1;
                nav.obstacle_top_m[cell] = nav.obstacle_top_m[cell].max(y);
                nav.obstacle_bottom_m[cell] = nav.obstacle_bottom_m[cell].min(y);
            }
        }
    }
}

/// Merges one frame into `[C, cells]` codes with their counts: per hit cell the frame mean of `value(pixel,
/// channel)` over its pixels, then the count-weighted running mean `w ← (w_frame·n + w·N)/(N + n)`.
fn merge_frame(
    hits: &[(usize, usize)],
    channels: usize,
    value: impl Fn(usize, usize) -> f32,
    codes: &mut [f32],
    counts: &mut [u32],
) {
    let cells = counts.len();
    let mut sum = vec![0f32; channels];
    let mut start = 0;
    while start < hits.len() {
        let cell = hits[start].0;
        let mut end = start;
        sum.iter_mut().for_each(|v| *v = 0.0);
        while end < hits.len() && hits[end].0 == cell {
            let p = hits[end].1;
            for (ch, m) in sum.iter_mut().enumerate() {
                *m += value(p, ch);
            }
            end += 1;
        }
        let nf = (end - start) as f32;
        let old = counts[cell];
        let (of, tf) = (old as f32, old as f32 + nf);
        for (ch, m) in sum.iter().enumerate() {
            let frame_mean = m / nf;
            let w = &mut codes[ch * cells + cell];
            *w = (frame_mean * nf + *w * of) / tf;
        }
        counts[cell] = old + (end - start) as u32;
        start = end;
    }
}

/// The weight of each of the `lr × lr` latent pixels of a frame: [`VisionLanguage::patch_confidences`] of
/// the patch it lies in.
fn pixel_weights(vl: &dyn VisionLanguage, dense: &DenseFeatures, lr: usize) -> Result<Vec<f32>> {
    let confidence = vl.patch_confidences(dense)?;
    let (gh, gw) = (dense.grid_h, dense.grid_w);
    if confidence.len() != gh * gw {
        return Err(Error::Input(format!(
            "{}: {} patch weights for a {gh} × {gw} patch grid",
            vl.identity().backend,
            confidence.len()
        )));
    }
    Ok((0..lr * lr)
        .map(|p| confidence[(p / lr) * gh / lr * gw + (p % lr) * gw / lr])
        .collect())
}

/// [`merge_frame`] for weighted samples: each cell becomes the weighted mean of what it held (weighing
/// `weight_sums[cell]`) and the frame's samples `value(p, ch)` landing in it (pixel `p` weighing
/// `weights[p]`); `counts` still count samples.
fn merge_frame_weighted(
    hits: &[(usize, usize)],
    channels: usize,
    value: impl Fn(usize, usize) -> f32,
    weights: &[f32],
    vl: &mut VlChannels,
    weight_sums: &mut [f32],
) {
    let cells = vl.count.len();
    for group in hits.chunk_by(|a, b| a.0 == b.0) {
        let cell = group[0].0;
        let old = weight_sums[cell];
        let added: f32 = group.iter().map(|&(_, p)| weights[p]).sum();
        let total = old + added;
        vl.count[cell] += group.len() as u32;
        if total <= 0.0 {
            continue;
        }
        for ch in 0..channels {
            let code = &mut vl.data[ch * cells + cell];
            let sum: f32 = group.iter().map(|&(_, p)| weights[p] * value(p, ch)).sum();
            *code = (*code * old + sum) / total;
        }
        weight_sums[cell] = total;
    }
}

/// Map-frame points of every pixel with a depth reading (RNR-Map's `o + d·depth` in f32, `d = R·d_cam`
/// summed in order), `None` where depth is 0.
fn back_project(
    intrinsics: &Intrinsics,
    camera_to_map: &Pose,
    depth_m: &[f32],
) -> Vec<Option<[f32; 3]>> {
    let r: [[f32; 3]; 3] =
        std::array::from_fn(|i| std::array::from_fn(|j| camera_to_map[(i, j)] as f32));
    let o: [f32; 3] = std::array::from_fn(|i| camera_to_map[(i, 3)] as f32);
    intrinsics
        .camera_rays()
        .iter()
        .zip(depth_m)
        .map(|(d, &depth)| {
            if depth <= 0.0 || !depth.is_finite() {
                return None;
            }
            let dw: [f32; 3] =
                std::array::from_fn(|i| d[0] * r[i][0] + d[1] * r[i][1] + d[2] * r[i][2]);
            Some(std::array::from_fn(|i| o[i] + dw[i] * depth))
        })
        .collect()
}

/// Dense features `[gh, gw, D]` bilinearly upsampled (`align_corners = False`) to `[D, out_h·out_w]` and
/// re-normalised per pixel.
pub fn upsample_dense(dense: &DenseFeatures, out_h: usize, out_w: usize) -> Vec<f32> {
    let (gh, gw, d) = (dense.grid_h, dense.grid_w, dense.dim);
    let mut planar = vec![0f32; d * gh * gw];
    for p in 0..gh * gw {
        for ch in 0..d {
            planar[ch * gh * gw + p] = dense.data[p * d + ch];
        }
    }
    let mut up = resize_bilinear(&planar, d, gh, gw, out_h, out_w);
    crate::kernels::normalize_pixels(&mut up, out_h * out_w);
    up
}

/// Input of the encoder for one frame: `[4, R, R]` = RGB in [0, 1] and depth / `depth_max_m` clamped to
/// [0, 1] (Habitat's normalised depth), resized bilinearly (PyTorch arithmetic) to the encoder resolution.
pub fn encoder_input(frame: &RgbdFrame, img_res: usize, depth_max_m: f64) -> Vec<f32> {
    let (h, w) = (frame.height, frame.width);
    let mut out = resize_bilinear(&frame.rgb, 3, h, w, img_res, img_res);
    let depth = if (h, w) == (img_res, img_res) {
        frame.depth_m.clone()
    } else {
        resize_depth(&frame.depth_m, h, w, img_res, img_res)
    };
    let dmax = depth_max_m as f32;
    out.extend(depth.iter().map(|d| (d / dmax).clamp(0.0, 1.0)));
    out
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weighted_merge_is_the_weighted_mean_over_frames() {
        let identity = VlIdentity {
            backend: "test".into(),
            weights: "none".into(),
            sha256: "0".into(),
            dim: 2,
            config_sha256: None,
        };
        let mut vl = VlChannels {
            mode: VlMode::Dense,
            weighting: PatchWeighting::Confidence,
            identity,
            data: vec![0.0; 2 * 3],
            count: vec![0; 3],
        };
        let mut sums = vec![0.0; 3];
        // Frame 1: pixels 0 and 1 land in cell 1 (weights 0.25 and 0.75), pixel 2 in cell 2 (weight 0.5).
        let values = [[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]];
        let hits = [(1, 0), (1, 1), (2, 2)];
        merge_frame_weighted(
            &hits,
            2,
            |p, ch| values[p][ch],
            &[0.25, 0.75, 0.5],
            &mut vl,
            &mut sums,
        );
        // Cell-major [D, S]: channel 0 of cells 0..3, then channel 1.
        assert_eq!(vl.data, vec![0.0, 0.25, 0.6, 0.0, 0.75, 0.8]);
        assert_eq!(
            (vl.count.clone(), sums.clone()),
            (vec![0, 2, 1], vec![0.0, 1.0, 0.5])
        );
        // Frame 2: one pixel of weight 1 in cell 1 holding (1, 0): (1 · (0.25, 0.75) + 1 · (1, 0)) / 2.
        merge_frame_weighted(
            &[(1, 0)],
            2,
            |_, ch| [1.0, 0.0][ch],
            &[1.0],
            &mut vl,
            &mut sums,
        );
        assert_eq!((vl.data[1], vl.data[4]), (0.625, 0.375));
        assert_eq!((vl.count[1], sums[1]), (3, 2.0));
    }

    #[test]
    fn nav_stats_keep_the_lowest_and_highest_obstacle_points_of_a_cell() {
        let mut map = LatentMap::new(
            GridSpec::new(8, 0.25).unwrap(),
            32,
            Pose::identity(),
            HeightConfig::default(),
        )
        .unwrap();
        // One pixel looking along −z: a point 1 m ahead at the camera's height, cell (4, 0).
        let intrinsics = Intrinsics {
            width: 1,
            height: 1,
            fx: 1.0,
            fy: 1.0,
            cx: 0.0,
            cy: 0.0,
        };
        let mut camera_to_map = Pose::identity();
        map.accumulate_heights(&[1.0], &intrinsics, &camera_to_map);
        // The same cell seen from 0.5 m lower (0.75 m above the floor), and its floor from 1.2 m lower.
        camera_to_map[(1, 3)] = -0.5;
        map.accumulate_heights(&[1.0], &intrinsics, &camera_to_map);
        camera_to_map[(1, 3)] = -1.2;
        map.accumulate_heights(&[1.0], &intrinsics, &camera_to_map);
        let cell = 4 * 8;
        assert_eq!(map.heights.point_count[cell], 3);
        assert_eq!(map.heights.floor_count[cell], 1);
        assert_eq!(map.heights.obstacle_count[cell], 2);
        assert_eq!(map.heights.obstacle_top_m[cell], 0.0);
        assert_eq!(map.heights.obstacle_bottom_m[cell], -0.5);
        // Cells without obstacle points: no top, no bottom.
        assert_eq!(map.heights.obstacle_top_m[cell + 1], f32::NEG_INFINITY);
        assert_eq!(map.heights.obstacle_bottom_m[cell + 1], f32::INFINITY);
    }
}
