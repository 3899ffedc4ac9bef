//! The map itself: latent and vision-language channels, height statistics, and splatting into cells.

use serde::{Deserialize, Serialize};

#[allow(unused_imports)]
use super::*;
use crate::core::error::{Error, Result};
use crate::core::geometry::pose::{validate_rigid, Pose};
use crate::core::geometry::{GridSpec, Intrinsics};
use crate::core::up::UpEstimate;
use crate::models::WeightsInfo;
pub use crate::vl::VlMode;
use crate::vl::{PatchWeighting, VlIdentity};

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

/// How a frame enters the 128 × 128 encoder when it is not square (square frames are only resized).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EncoderFraming {
    /// The whole frame resized to the square encoder input (anisotropically), intrinsics scaled per axis.
    #[default]
    Stretch,
    /// The centred square (side = the shorter side) cut out and resized, its intrinsics with the principal
    /// point shifted: the encoder sees undistorted pixels but not the frame's sides. Heights still read the
    /// whole depth frame.
    CenterCrop,
}

impl std::str::FromStr for EncoderFraming {
    type Err = Error;
    fn from_str(text: &str) -> Result<Self> {
        match text {
            "stretch" => Ok(EncoderFraming::Stretch),
            "center-crop" | "centre-crop" => Ok(EncoderFraming::CenterCrop),
            other => Err(Error::Config(format!(
                "encoder framing '{other}': expected stretch or center-crop"
            ))),
        }
    }
}

impl EncoderFraming {
    /// The square part of a `width × height` frame the encoder sees: `(column, row, side)` of its top-left
    /// corner and its side, pixels; `None` when the encoder sees the whole frame (stretching, or a square frame).
    pub fn window(self, width: usize, height: usize) -> Option<(usize, usize, usize)> {
        match self {
            EncoderFraming::CenterCrop if width != height => {
                let side = width.min(height);
                Some(((width - side) / 2, (height - side) / 2, side))
            }
            _ => None,
        }
    }
}

/// Which way world up is for a map, and how it was decided.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WorldUp {
    /// Unit vector in world coordinates (the map's +y).
    pub up: [f64; 3],
    /// What `--up auto` found (absent when up was given or read from the trajectory).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate: Option<UpEstimate>,
}

impl Default for WorldUp {
    fn default() -> Self {
        WorldUp {
            up: [0.0, 1.0, 0.0],
            estimate: None,
        }
    }
}

/// Vision-language channels of a map, with their own counts.
#[derive(Debug, Clone, PartialEq)]
pub struct VlChannels {
    pub mode: VlMode,
    pub identity: VlIdentity,
    /// How dense patches were weighed (`VisionLanguage::patch_weighting`; always uniform for global codes).
    pub weighting: PatchWeighting,
    /// `[D, S, S]`: mean of the unit-norm embeddings fused into each cell (weighted as `weighting` says; not
    /// re-normalised; 0 = unobserved).
    pub data: Vec<f32>,
    /// `[S, S]`: embedding samples (depth points) fused into each cell.
    pub count: Vec<u32>,
    /// `[S, S]`: the patch weights fused into each cell so far (weighted maps, so that frames can be added
    /// later with the same weighted mean); empty for uniform weighting.
    pub weight_sum: Vec<f32>,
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

/// The mean colour of the depth points of each cell below robot height (floor and furniture, not walls above the
/// robot or the ceiling): the floor plan in colour, for viewers. `[3, S, S]` planar, sRGB in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct CellColours {
    /// `[3, S, S]`, index `[channel, r, q]`: mean colour of the points counted in `count` (0 where none).
    pub mean_rgb: Vec<f32>,
    /// `[S, S]`: points whose colour was averaged into each cell.
    pub count: Vec<u32>,
}

impl CellColours {
    fn new(cells: usize) -> Self {
        CellColours {
            mean_rgb: vec![0.0; 3 * cells],
            count: vec![0; cells],
        }
    }

    /// The colour of cell `cell` (row-major index) as 8-bit sRGB, or `None` where no point fell.
    pub fn rgb8(&self, cell: usize) -> Option<[u8; 3]> {
        let cells = self.count.len();
        (self.count[cell] > 0).then(|| {
            std::array::from_fn(|ch| {
                (self.mean_rgb[ch * cells + cell].clamp(0.0, 1.0) * 255.0).round() as u8
            })
        })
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
    /// World up of the trajectory the map was built from (+y unless said otherwise).
    pub world_up: WorldUp,
    /// How non-square frames entered the encoder.
    pub encoder_framing: EncoderFraming,
    /// Mean colour per cell (the floor plan in colour); `None` in maps written before lernr kept it.
    pub colours: Option<CellColours>,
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
            world_up: WorldUp::default(),
            encoder_framing: EncoderFraming::default(),
            colours: Some(CellColours::new(cells)),
        })
    }

    /// Number of cells that received at least one latent.
    pub fn observed_cells(&self) -> usize {
        self.rnr_count.iter().filter(|&&c| c > 0).count()
    }

    /// The codes laid out cell-major, `[S, S, C]`, for lookups.
    pub(crate) fn rnr_cell_major(&self) -> Vec<f32> {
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
    pub(crate) fn frame_hits(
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
    pub(super) fn splat_latent_hits(
        &mut self,
        latents: &[f32],
        hits: &[(usize, usize)],
        camera_to_map: &Pose,
    ) {
        let n = latents.len() / self.latent_dim;
        merge_frame(
            hits,
            self.latent_dim,
            |p, c0, sum: &mut [f32]| {
                for (j, m) in sum.iter_mut().enumerate() {
                    *m += latents[(c0 + j) * n + p];
                }
            },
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

    /// Adds a frame's depth points to the height statistics and, where the map keeps colours and `rgb` (`[3, H, W]`
    /// in [0, 1], the depth's resolution) is given, the colours of those below robot height to the cells' means.
    pub(crate) fn accumulate_points(
        &mut self,
        depth_m: &[f32],
        rgb: Option<&[f32]>,
        intrinsics: &Intrinsics,
        camera_to_map: &Pose,
    ) {
        let pixels = depth_m.len();
        let rgb = rgb.filter(|c| c.len() == 3 * pixels);
        let floor = -self.height_config.camera_height_m as f32;
        let tol = self.height_config.floor_tolerance_m as f32;
        let top = floor + self.height_config.robot_height_m as f32;
        for (pixel, pt) in back_project(intrinsics, camera_to_map, depth_m)
            .into_iter()
            .enumerate()
        {
            let Some(pt) = pt else { continue };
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
            if let (Some(rgb), Some(colours), true) = (rgb, self.colours.as_mut(), y < top) {
                let cells = colours.count.len();
                colours.count[cell] += 1;
                let n = colours.count[cell] as f32;
                for ch in 0..3 {
                    let mean = &mut colours.mean_rgb[ch * cells + cell];
                    *mean += (rgb[ch * pixels + pixel] - *mean) / n;
                }
            }
        }
    }
}
