//! Where was this picture taken? Image localization on a map's RNR latents — the first task of Le-RNR-Map
//! (its §1) and RNR-Map's §3.2 (`rnr-reference.md` §4), training-free.
//!
//! The query RGB-D frame is encoded by the map's own RNR encoder and splatted with its depth, at the identity
//! pose, into a latent map of its own ([`QueryPatch`]): each observed query cell is an offset from the camera
//! (in cells, in the camera's frame) with its mean latent and the shares of its depth points at floor level,
//! in the obstacle band and elsewhere. Map and query cells are compared by these features, each channel
//! centred and scaled by the map's statistics (`features.rs`: the latents whitened, the three geometry
//! shares whitened and weighted by [`GEOMETRY_WEIGHT`]). For every candidate camera cell `p` of the map and
//! every heading `ψ` (36 by default, every 10°), the offsets are turned by `ψ` about the camera and rounded to
//! map cells `m_j = p + round(R(ψ)·g_j)`, and the pose is scored by the normalised cross-correlation of the
//! query's features `q_j` with the map's `w_m`:
//!
//! ```text
//! score(p, ψ) = Σ_j ⟨q_j, w_{m_j}⟩ / ( ‖q‖ · sqrt(Σ_j ‖w_{m_j}‖²) )
//! ```
//!
//! where query cells landing on unobserved map cells (or off the map) count in `‖q‖` (all query cells)
//! but add nothing to either sum: the score is at most the square root of the share of the query's energy
//! that lands on observed cells, so an empty or barely overlapping region cannot win. Exact and
//! deterministic; RNR-Map's rotated cross-correlation with the query patch is the same sum, with the patch
//! turned by nearest-neighbour rounding of each cell instead of image resampling. The best cells are then
//! refined over finer headings (default 1°) and their neighbouring cells.
//!
//! Conventions: map frame and grid as [`crate::LatentMap`] (rows ↔ x, columns ↔ z); yaw about +y with the
//! camera looking along `(−sin ψ, 0, −cos ψ)` ([`crate::core::geometry::pose::yaw_pose`]).

mod correlate;
mod features;
pub(crate) mod learned;
mod picture;
#[cfg(test)]
mod tests;

#[cfg(feature = "train")]
pub(crate) use correlate::{heading_yaw, rotate_offset};
pub use features::{GEOMETRY_CHANNELS, GEOMETRY_WEIGHT};
pub use picture::location_picture;

use serde::Serialize;

use crate::core::error::{Error, Result};
use crate::core::geometry::pose::{pose_to_row_major, yaw_pose, Pose};
use crate::core::geometry::Intrinsics;
use crate::core::trajectory::RgbdFrame;
use crate::map::{FusionMode, LatentMap, MapBuilder};
use crate::models::locator::LocatorNet;
use crate::models::RnrModel;

/// Headings tried at every cell (every 10°, as RNR-Map's localizer).
pub const DEFAULT_HEADINGS: usize = 36;
/// Query cells farther than this from the camera are left out, metres (RNR-Map's 32 × 32 cell patch reaches
/// 4 m to its sides).
pub const DEFAULT_QUERY_RANGE_M: f64 = 4.0;
/// Candidates reported.
pub const DEFAULT_LOCATE_CANDIDATES: usize = 5;
/// Candidates are at least this far apart, metres (the success radius of the evaluation).
pub const DEFAULT_MIN_SEPARATION_M: f64 = 1.0;
/// Heading step of the refinement around the best coarse headings, degrees.
pub const DEFAULT_REFINE_STEP_DEG: f64 = 1.0;
/// Below this score an answer of the training-free localizer is marked as low confidence: the score that 90% of
/// true queries exceed on the validation apartments (`docs/locate.md`). The learned localizer's is in its
/// config ([`LocatorNetConfig::min_confidence`](crate::models::locator::LocatorNetConfig)).
pub const DEFAULT_MIN_CONFIDENCE: f32 = 0.47;
/// The longest query range, metres (the simulated sensor's depth range; the Gram matrix grows with its square).
pub const MAX_QUERY_RANGE_M: f64 = 10.0;
/// Below this share of query cells landing on observed map cells an answer is marked as low confidence.
pub const MIN_OVERLAP: f32 = 0.5;

/// How [`Locator::locate`] searches.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LocateConfig {
    /// Headings of the full search, evenly spaced over 360°.
    pub headings: usize,
    /// Query cells farther than this from the camera are left out, metres.
    pub query_range_m: f64,
    /// Distinct candidates reported, best first.
    pub candidates: usize,
    /// Candidate positions are at least this far apart, metres.
    pub min_separation_m: f64,
    /// Heading step of the refinement, degrees (0: no refinement).
    pub refine_step_deg: f64,
    /// Answers whose best score is below this are marked as low confidence; `None`: the localizer's own
    /// ([`DEFAULT_MIN_CONFIDENCE`], or the learned localizer's config).
    pub min_confidence: Option<f32>,
}

impl Default for LocateConfig {
    fn default() -> Self {
        LocateConfig {
            headings: DEFAULT_HEADINGS,
            query_range_m: DEFAULT_QUERY_RANGE_M,
            candidates: DEFAULT_LOCATE_CANDIDATES,
            min_separation_m: DEFAULT_MIN_SEPARATION_M,
            refine_step_deg: DEFAULT_REFINE_STEP_DEG,
            min_confidence: None,
        }
    }
}

impl LocateConfig {
    fn validate(&self) -> Result<()> {
        if !(1..=3600).contains(&self.headings) {
            return Err(Error::Config(format!(
                "headings must be 1..=3600, got {}",
                self.headings
            )));
        }
        if !(self.query_range_m > 0.0 && self.query_range_m <= MAX_QUERY_RANGE_M) {
            return Err(Error::Config(format!(
                "the query range must be in (0, {MAX_QUERY_RANGE_M}] m, got {}",
                self.query_range_m
            )));
        }
        if self.candidates == 0 {
            return Err(Error::Config("ask for at least one candidate".into()));
        }
        if !(self.min_separation_m >= 0.0 && self.min_separation_m.is_finite()) {
            return Err(Error::Config(format!(
                "the candidate separation must be >= 0 m, got {}",
                self.min_separation_m
            )));
        }
        if !(self.refine_step_deg == 0.0 || (0.01..=180.0).contains(&self.refine_step_deg)) {
            return Err(Error::Config(format!(
                "the refinement step must be 0 (none) or 0.01..=180 degrees, got {}",
                self.refine_step_deg
            )));
        }
        Ok(())
    }
}

/// A query frame as a local latent map: its observed cells around the camera.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryPatch {
    /// Latent size.
    pub dim: usize,
    /// Per observed cell: its offset from the camera's cell in cells, `(along camera x (right), along camera z
    /// (backwards))` — the camera looks towards negative second components.
    pub offsets_cells: Vec<[i32; 2]>,
    /// `[n, dim]`: the mean unit-norm pixel latent of each cell.
    pub latents: Vec<f32>,
    /// Pixel latents fused into each cell.
    pub counts: Vec<u32>,
    /// `[n, 3]`: shares of the cell's depth points at floor level, in the obstacle band and elsewhere
    /// ([`GEOMETRY_CHANNELS`]).
    pub geometry: Vec<f32>,
}

impl QueryPatch {
    /// Number of observed query cells.
    pub fn len(&self) -> usize {
        self.offsets_cells.len()
    }

    /// Whether no cell was observed.
    pub fn is_empty(&self) -> bool {
        self.offsets_cells.is_empty()
    }

    /// Encodes `frame` (a camera with `intrinsics`) with `model` and splats it at the identity pose onto a grid
    /// like `map`'s (same cells, encoder framing and fusion), the camera at the centre of the middle cell;
    /// keeps the observed cells within `query_range_m` of the camera.
    pub fn from_frame(
        model: &RnrModel,
        map: &LatentMap,
        frame: &RgbdFrame,
        intrinsics: Intrinsics,
        query_range_m: f64,
    ) -> Result<Self> {
        let half_cell = map.grid.cell_size_m / 2.0;
        let mut builder = MapBuilder::new(
            model,
            intrinsics,
            &Pose::identity(),
            map.grid,
            map.height_config,
            FusionMode::Mean,
        )?
        .with_encoder_framing(map.encoder_framing)?;
        // The camera at the centre of cell (S/2, S/2), so that offsets are whole cells.
        builder.add_frame(frame.clone(), yaw_pose(half_cell, 0.0, half_cell, 0.0))?;
        Ok(Self::from_query_map(&builder.finish(), query_range_m))
    }

    /// The observed cells of a query map whose camera is at the centre of cell `(S/2, S/2)`, within
    /// `query_range_m` of it.
    pub(crate) fn from_query_map(query_map: &LatentMap, query_range_m: f64) -> Self {
        let s = query_map.grid.size_cells;
        let cells = query_map.grid.num_cells();
        let dim = query_map.latent_dim;
        let centre = (s / 2) as i32;
        let range_cells = query_range_m / query_map.grid.cell_size_m;
        let mut patch = QueryPatch {
            dim,
            offsets_cells: Vec::new(),
            latents: Vec::new(),
            counts: Vec::new(),
            geometry: Vec::new(),
        };
        for cell in 0..cells {
            let n = query_map.rnr_count[cell];
            if n == 0 {
                continue;
            }
            let (dr, dc) = ((cell / s) as i32 - centre, (cell % s) as i32 - centre);
            if ((dr * dr + dc * dc) as f64).sqrt() > range_cells {
                continue;
            }
            patch.offsets_cells.push([dr, dc]);
            patch
                .latents
                .extend((0..dim).map(|ch| query_map.rnr[ch * cells + cell]));
            patch.counts.push(n);
            patch
                .geometry
                .extend(features::geometry_of(&query_map.heights, cell));
        }
        patch
    }

    /// The raw features `[n, C + 3]` of the cells: latents, then geometry.
    pub(crate) fn raw_features(&self) -> Vec<f32> {
        let g = GEOMETRY_CHANNELS;
        let mut out = Vec::with_capacity(self.len() * (self.dim + g));
        for j in 0..self.len() {
            out.extend_from_slice(&self.latents[j * self.dim..(j + 1) * self.dim]);
            out.extend_from_slice(&self.geometry[j * g..(j + 1) * g]);
        }
        out
    }
}

/// One candidate camera pose.
#[derive(Debug, Clone, Serialize)]
pub struct PoseCandidate {
    /// The camera's cell `(row, column)`.
    pub cell: (usize, usize),
    /// The cell centre in the map frame, metres `(x, z)`.
    pub position_m: (f64, f64),
    /// Yaw in the map frame, radians in `(−π, π]` (looking along `(−sin ψ, 0, −cos ψ)`).
    pub yaw_rad: f64,
    /// The same in degrees.
    pub heading_deg: f64,
    /// Normalised cross-correlation, in `[−1, 1]`.
    pub score: f32,
    /// Share of the query cells landing on observed map cells.
    pub overlap: f32,
    /// `camera_to_world` (row-major) at the map plane's height.
    pub camera_to_world: [f64; 16],
}

/// The answer to one picture: where it was taken, how sure, and the other places it could be.
#[derive(Debug, Clone, Serialize)]
pub struct Location {
    /// Distinct candidates, best first: seeded at least `min_separation_m` apart, then each refined within one
    /// cell of its seed.
    pub candidates: Vec<PoseCandidate>,
    /// The best candidate's score (normalised cross-correlation).
    pub confidence: f32,
    /// The best score minus the second candidate's (0 with one candidate): how much the answer stands out.
    pub margin: f32,
    /// Why the answer should not be trusted, when it should not (a low score, little overlap).
    pub low_confidence: Option<String>,
    /// Observed query cells used.
    pub query_cells: usize,
    /// Per map cell, the best score over headings (`[S·S]`, `NEG_INFINITY` outside the searched area).
    #[serde(skip)]
    pub cell_scores: Vec<f32>,
    /// Per map cell, the yaw of that best score, radians.
    #[serde(skip)]
    pub cell_yaw_rad: Vec<f32>,
}

impl Location {
    /// The best candidate.
    pub fn best(&self) -> Option<&PoseCandidate> {
        self.candidates.first()
    }
}

/// Localizes query frames on one map; the map's latents are prepared once.
pub struct Locator<'m> {
    map: &'m LatentMap,
    cfg: LocateConfig,
    normalizer: features::Normalizer,
    /// The learned encoders, when the features are learned.
    net: Option<&'m LocatorNet>,
    index: correlate::MapIndex,
}

impl<'m> Locator<'m> {
    /// The training-free localizer on `map`: its cell features normalised (module docs). Refuses a map with
    /// no observed RNR cell.
    pub fn new(map: &'m LatentMap, cfg: LocateConfig) -> Result<Self> {
        Self::build(map, cfg, None)
    }

    /// The learned localizer on `map`: the normalised cell features of map and query through `net`'s key and
    /// query encoders ([`crate::models::locator`]), then the same correlation.
    pub fn learned(map: &'m LatentMap, cfg: LocateConfig, net: &'m LocatorNet) -> Result<Self> {
        let dim = map.latent_dim + GEOMETRY_CHANNELS;
        if let Some(cell) = net.config.cell_size_m {
            if (cell - map.grid.cell_size_m).abs() > 1e-9 {
                return Err(Error::ModelMismatch(format!(
                    "the localizer {} was trained on {cell} m cells, the map has {} m cells: use the \
                     training-free localizer (--training-free)",
                    net.path.display(),
                    map.grid.cell_size_m
                )));
            }
        }
        if let (Some(want), Some(w)) = (&net.config.rnr_tensors_sha256, &map.rnr_weights) {
            if *want != w.tensors_sha256 {
                return Err(Error::ModelMismatch(format!(
                    "the localizer {} was trained on latents of other RNR weights than the map's ({}): use \
                     the training-free localizer (--training-free)",
                    net.path.display(),
                    w.path.display()
                )));
            }
        }
        if net.config.in_channels != dim + 1 {
            return Err(Error::ModelMismatch(format!(
                "the localizer {} takes {} input channels per cell, this map gives {} ({} latents, {} geometry, \
                 the mask)",
                net.path.display(),
                net.config.in_channels,
                dim + 1,
                map.latent_dim,
                GEOMETRY_CHANNELS
            )));
        }
        Self::build(map, cfg, Some(net))
    }

    fn build(map: &'m LatentMap, cfg: LocateConfig, net: Option<&'m LocatorNet>) -> Result<Self> {
        cfg.validate()?;
        if map.rnr.len() != map.latent_dim * map.grid.num_cells() {
            return Err(Error::Input(format!(
                "the map's RNR latents hold {} values, its grid needs {} x {}: the map is damaged",
                map.rnr.len(),
                map.latent_dim,
                map.grid.num_cells()
            )));
        }
        if map.observed_cells() == 0 {
            return Err(Error::Input(
                "the map has no RNR latents (no cell was observed): build it from frames first"
                    .into(),
            ));
        }
        let (observed, raw) = features::raw_cell_features(map);
        let dim = map.latent_dim + GEOMETRY_CHANNELS;
        let normalizer = features::Normalizer::fit(&raw, dim);
        let index = match net {
            None => {
                correlate::MapIndex::new(map.grid.size_cells, dim, observed, normalizer.apply(&raw))
            }
            Some(net) => {
                let (observed, grid) = learned::map_grid(map, &normalizer);
                let keys = learned::key_features(net, &grid)?;
                correlate::MapIndex::new(
                    map.grid.size_cells,
                    net.config.out_channels,
                    observed,
                    keys,
                )
            }
        };
        Ok(Locator {
            map,
            cfg,
            normalizer,
            net,
            index,
        })
    }

    /// The full search alone for `query` (what training mines its hard negatives from): per heading of
    /// `cfg.headings`, the scores over the candidate area `[r0, r1, c0, c1]`, `[headings, rows, cols]`.
    #[cfg(feature = "train")]
    pub(crate) fn coarse_scores(&self, query: &QueryPatch) -> Result<([usize; 4], Vec<f32>)> {
        if query.is_empty() {
            return Err(Error::Input("the query has no cells".into()));
        }
        let features = self.query_features(query)?;
        let prepared = self.index.prepare_query(&query.offsets_cells, &features);
        let volume = self.index.coarse(&prepared, self.cfg.headings);
        Ok((volume.area, volume.score))
    }

    /// The features `[n, D]` the correlation compares the query's cells by.
    fn query_features(&self, query: &QueryPatch) -> Result<Vec<f32>> {
        match self.net {
            None => Ok(self.normalizer.apply(&query.raw_features())),
            Some(net) => {
                learned::query_features(net, &learned::query_grid(query, &self.normalizer))
            }
        }
    }

    /// The normalisation fitted on the map.
    #[cfg(feature = "train")]
    pub(crate) fn normalizer(&self) -> &features::Normalizer {
        &self.normalizer
    }

    /// The score below which answers are marked as low confidence.
    pub fn min_confidence(&self) -> f32 {
        self.cfg.min_confidence.unwrap_or(match self.net {
            Some(net) => net.config.min_confidence,
            None => DEFAULT_MIN_CONFIDENCE,
        })
    }

    /// Whether the features are learned ([`Locator::learned`]).
    pub fn is_learned(&self) -> bool {
        self.net.is_some()
    }

    /// The settings.
    pub fn config(&self) -> &LocateConfig {
        &self.cfg
    }

    /// Refuses a model other than the one that encoded the map (its latents would not be comparable).
    pub fn check_model(&self, model: &RnrModel) -> Result<()> {
        match &self.map.rnr_weights {
            Some(w) if w.tensors_sha256 == model.weights.tensors_sha256 => Ok(()),
            Some(w) => Err(Error::ModelMismatch(format!(
                "the map was built with RNR weights {} and the query would be encoded with {}: use the weights \
                 that built the map",
                w.path.display(),
                model.weights.path.display()
            ))),
            None => Err(Error::ModelMismatch(
                "the map does not record the RNR weights that built it, so a query cannot be encoded like it"
                    .into(),
            )),
        }
    }

    /// Encodes `frame` with `model` (which must be the map's, [`Locator::check_model`]) and localizes it.
    pub fn locate_frame(
        &self,
        model: &RnrModel,
        frame: &RgbdFrame,
        intrinsics: Intrinsics,
    ) -> Result<Location> {
        self.check_model(model)?;
        let patch =
            QueryPatch::from_frame(model, self.map, frame, intrinsics, self.cfg.query_range_m)?;
        self.locate(&patch)
    }

    /// Localizes a query patch: the full search over every cell of the observed area and every heading, the
    /// best distinct candidates refined. A patch without observed cells is refused; one that overlaps the map
    /// little, or scores low, is answered and marked `low_confidence`.
    pub fn locate(&self, query: &QueryPatch) -> Result<Location> {
        if query.dim != self.map.latent_dim {
            return Err(Error::ModelMismatch(format!(
                "the query has {}-channel latents, the map {}",
                query.dim, self.map.latent_dim
            )));
        }
        if query.geometry.len() != query.len() * GEOMETRY_CHANNELS
            || query.latents.len() != query.len() * query.dim
        {
            return Err(Error::Input(format!(
                "the query patch has {} cells but {} latent and {} geometry values",
                query.len(),
                query.latents.len(),
                query.geometry.len()
            )));
        }
        if query.is_empty() {
            return Err(Error::Input(format!(
                "the query has no depth reading within {} m of the camera: nothing to localize (is the depth \
                 image blank, or its scale wrong?)",
                self.cfg.query_range_m
            )));
        }
        let features = self.query_features(query)?;
        let prepared = self.index.prepare_query(&query.offsets_cells, &features);
        let volume = self.index.coarse(&prepared, self.cfg.headings);
        let (cell_scores, cell_heading) = volume.best_per_cell(self.map.grid.size_cells);
        let seeds = self.distinct(&cell_scores, &cell_heading);
        let cell_yaw_rad = cell_heading
            .iter()
            .map(|&h| correlate::heading_yaw(h, self.cfg.headings) as f32)
            .collect();
        let mut candidates: Vec<PoseCandidate> = seeds
            .into_iter()
            .map(|(cell, yaw)| {
                let (cell, yaw, score, overlap) = self.refine(&prepared, cell, yaw);
                self.candidate(cell, yaw, score, overlap)
            })
            .collect();
        candidates.sort_by(|a, b| b.score.total_cmp(&a.score));
        let confidence = candidates.first().map_or(0.0, |c| c.score);
        let margin = match candidates.as_slice() {
            [a, b, ..] => a.score - b.score,
            _ => 0.0,
        };
        let overlap = candidates.first().map_or(0.0, |c| c.overlap);
        let low_confidence = if overlap < MIN_OVERLAP {
            Some(format!(
                "only {:.0}% of the query's cells land on observed map cells at the best pose: the picture \
                 may show a place the map has not seen",
                100.0 * overlap
            ))
        } else if confidence < self.min_confidence() {
            Some(format!(
                "the best score {confidence:.2} is below {:.2}: the picture may not be from this map",
                self.min_confidence()
            ))
        } else {
            None
        };
        Ok(Location {
            candidates,
            confidence,
            margin,
            low_confidence,
            query_cells: query.len(),
            cell_scores,
            cell_yaw_rad,
        })
    }

    /// The best cells at least `min_separation_m` apart, with their best coarse yaw.
    fn distinct(&self, cell_scores: &[f32], cell_heading: &[usize]) -> Vec<(usize, f64)> {
        let s = self.map.grid.size_cells;
        let mut order: Vec<usize> = (0..cell_scores.len())
            .filter(|&c| cell_scores[c].is_finite())
            .collect();
        order.sort_by(|&a, &b| cell_scores[b].total_cmp(&cell_scores[a]).then(a.cmp(&b)));
        let sep = self.cfg.min_separation_m / self.map.grid.cell_size_m;
        let mut out: Vec<usize> = Vec::new();
        for cell in order {
            if out.len() >= self.cfg.candidates {
                break;
            }
            let far = out.iter().all(|&o| {
                let dr = (o / s) as f64 - (cell / s) as f64;
                let dc = (o % s) as f64 - (cell % s) as f64;
                dr.hypot(dc) >= sep
            });
            if far {
                out.push(cell);
            }
        }
        out.into_iter()
            .map(|c| {
                (
                    c,
                    correlate::heading_yaw(cell_heading[c], self.cfg.headings),
                )
            })
            .collect()
    }

    /// The best pose near `(cell, yaw)`: headings within half a coarse step at `refine_step_deg`, at the cell and
    /// its eight neighbours.
    fn refine(
        &self,
        query: &correlate::PreparedQuery,
        cell: usize,
        yaw: f64,
    ) -> (usize, f64, f32, f32) {
        let s = self.map.grid.size_cells;
        let (r, c) = ((cell / s) as i64, (cell % s) as i64);
        let (score, overlap) = self.index.score_at(query, r, c, yaw);
        let mut best = (cell, yaw, score, overlap);
        let step = self.cfg.refine_step_deg.to_radians();
        if step <= 0.0 {
            return best;
        }
        let half = std::f64::consts::PI / self.cfg.headings as f64;
        let k = (half / step).floor() as i64;
        for dk in -k..=k {
            let y = yaw + dk as f64 * step;
            for (dr, dc) in (-1..=1).flat_map(|a| (-1..=1).map(move |b| (a, b))) {
                let (rr, cc) = (r + dr, c + dc);
                if rr < 0 || cc < 0 || rr >= s as i64 || cc >= s as i64 {
                    continue;
                }
                let (sc, ov) = self.index.score_at(query, rr, cc, y);
                if sc > best.2 {
                    best = (rr as usize * s + cc as usize, y, sc, ov);
                }
            }
        }
        best
    }

    fn candidate(&self, cell: usize, yaw: f64, score: f32, overlap: f32) -> PoseCandidate {
        let s = self.map.grid.size_cells;
        let (r, c) = (cell / s, cell % s);
        let (x, z) = self.map.grid.cell_center_m(r, c);
        let yaw = wrap_angle(yaw);
        let world = self.map.map_to_world * yaw_pose(x, 0.0, z, yaw);
        PoseCandidate {
            cell: (r, c),
            position_m: (x, z),
            yaw_rad: yaw,
            heading_deg: yaw.to_degrees(),
            score,
            overlap,
            camera_to_world: pose_to_row_major(&world),
        }
    }
}

/// The full search of query features `[n, D]` at `offsets` against map features `[observed, D]` of the
/// `observed` cells (ascending) of a `size × size` grid: the candidate area and the scores
/// `[headings, rows, cols]` (what training mines its hard negatives from with the network being trained).
#[cfg(feature = "train")]
pub(crate) fn coarse_search(
    size: usize,
    observed: Vec<usize>,
    map_features: Vec<f32>,
    offsets: &[[i32; 2]],
    query_features: &[f32],
    headings: usize,
) -> ([usize; 4], Vec<f32>) {
    let dim = map_features.len() / observed.len().max(1);
    let index = correlate::MapIndex::new(size, dim, observed, map_features);
    let prepared = index.prepare_query(offsets, query_features);
    let volume = index.coarse(&prepared, headings);
    (volume.area, volume.score)
}

/// An angle in `(−π, π]`.
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w + t
    } else {
        w
    }
}

/// The absolute difference of two angles, radians in `[0, π]`.
pub fn angle_difference(a: f64, b: f64) -> f64 {
    wrap_angle(a - b).abs()
}
