//! What a cell is compared by: its RNR latent and three geometry shares, normalised on the map.
//!
//! Per observed cell: the mean RNR latent (`C` channels) and, from the full-resolution depth points that fell
//! into it, the shares at floor level, in the obstacle band and elsewhere (walls above the robot, ceilings)
//! ([`crate::map::HeightStats`]; zeros where no point fell). Each channel is centred on the map's mean over
//! its observed cells and divided by its standard deviation there (a channel that does not vary is dropped);
//! the geometry channels are then weighted by [`GEOMETRY_WEIGHT`]. Query cells are normalised with the map's
//! statistics, so that a query and the map it is matched against share one scale.

use crate::map::{HeightStats, LatentMap};

/// Geometry channels per cell: shares of points at floor level, in the obstacle band, elsewhere.
pub const GEOMETRY_CHANNELS: usize = 3;
/// Weight of the (whitened) geometry channels against the (whitened) latent channels: chosen on the
/// validation apartments (`docs/locate.md`).
pub const GEOMETRY_WEIGHT: f32 = 3.0;

/// The geometry shares of `cell` (zeros where no depth point fell).
pub(crate) fn geometry_of(heights: &HeightStats, cell: usize) -> [f32; GEOMETRY_CHANNELS] {
    let n = heights.point_count[cell];
    if n == 0 {
        return [0.0; GEOMETRY_CHANNELS];
    }
    let floor = heights.floor_count[cell] as f32 / n as f32;
    let obstacle = heights.obstacle_count[cell] as f32 / n as f32;
    [floor, obstacle, (1.0 - floor - obstacle).max(0.0)]
}

/// The raw features `[C + 3]` of every observed cell of `map` (ascending), cell-major.
pub(crate) fn raw_cell_features(map: &LatentMap) -> (Vec<usize>, Vec<f32>) {
    let cells = map.grid.num_cells();
    let c = map.latent_dim;
    let observed: Vec<usize> = (0..cells).filter(|&k| map.rnr_count[k] > 0).collect();
    let mut out = Vec::with_capacity(observed.len() * (c + GEOMETRY_CHANNELS));
    for &cell in &observed {
        out.extend((0..c).map(|ch| map.rnr[ch * cells + cell]));
        out.extend(geometry_of(&map.heights, cell));
    }
    (observed, out)
}

/// Per-channel centring and scaling fitted on a map's observed cells.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Normalizer {
    pub(crate) mean: Vec<f32>,
    /// `1 / std` (× the geometry weight for the geometry channels); 0 for channels that do not vary.
    pub(crate) scale: Vec<f32>,
}

impl Normalizer {
    /// Fits the statistics of `features` `[n, dim]`, the last [`GEOMETRY_CHANNELS`] being geometry.
    pub(crate) fn fit(features: &[f32], dim: usize) -> Self {
        let n = (features.len() / dim.max(1)).max(1) as f64;
        let mut mean = vec![0f64; dim];
        for row in features.chunks_exact(dim) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += *v as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = vec![0f64; dim];
        for row in features.chunks_exact(dim) {
            for ((s, v), m) in var.iter_mut().zip(row).zip(&mean) {
                *s += (*v as f64 - m).powi(2);
            }
        }
        let geometry_from = dim.saturating_sub(GEOMETRY_CHANNELS);
        let scale = var
            .iter()
            .enumerate()
            .map(|(ch, v)| {
                let std = (v / n).sqrt();
                let w = if ch >= geometry_from {
                    GEOMETRY_WEIGHT as f64
                } else {
                    1.0
                };
                if std > 1e-6 {
                    (w / std) as f32
                } else {
                    0.0
                }
            })
            .collect();
        Normalizer {
            mean: mean.iter().map(|m| *m as f32).collect(),
            scale,
        }
    }

    /// `features` `[n, dim]` centred and scaled.
    pub(crate) fn apply(&self, features: &[f32]) -> Vec<f32> {
        let dim = self.mean.len();
        features
            .iter()
            .enumerate()
            .map(|(i, v)| (v - self.mean[i % dim]) * self.scale[i % dim])
            .collect()
    }
}
