//! The rotated cross-correlation of a query patch with a map, as a gather over one Gram matrix.
//!
//! Every score is a sum over query cells `j` of `G[j, m_j]` (`G = ⟨q_j, w_m⟩` of the features as given —
//! whitened, or learned — for every observed map cell `m`, computed once per query) and of the map energies `E[m_j]`; only the cell each query cell lands
//! on changes with the pose. The full search runs, per heading and query cell, over the whole candidate area
//! at once with a constant offset: contiguous rows that the compiler vectorises.

use rayon::prelude::*;

/// A map's cell features prepared for scoring.
pub(crate) struct MapIndex {
    size: usize,
    dim: usize,
    /// Observed cells, ascending.
    observed: Vec<usize>,
    /// `[observed, D]`: their features (already centred).
    features: Vec<f32>,
    /// `[S·S]`: `‖w‖²` of observed cells, 0 elsewhere.
    energy: Vec<f32>,
    /// `[S·S]`: 1 on observed cells, 0 elsewhere.
    seen: Vec<f32>,
    /// Candidate camera cells: rows `r0..=r1`, columns `c0..=c1` (the observed area and a margin).
    pub(crate) area: [usize; 4],
}

/// Candidate camera cells reach this many cells beyond the observed area.
const AREA_MARGIN_CELLS: usize = 2;

/// A query prepared against one map.
pub(crate) struct PreparedQuery {
    offsets: Vec<[i32; 2]>,
    /// `[n, S·S]`: `⟨q_j, w_m⟩`, 0 on unobserved cells.
    gram: Vec<f32>,
    /// `‖q‖` over all query cells.
    norm: f32,
}

/// The coarse search: per heading, scores and overlaps over the candidate area.
pub(crate) struct Volume {
    pub(crate) headings: usize,
    pub(crate) area: [usize; 4],
    /// `[headings, rows, cols]` of the area.
    pub(crate) score: Vec<f32>,
}

/// `offset` (cells, camera frame) turned by `yaw_rad` and rounded to whole cells: `x' = cos ψ·x + sin ψ·z`,
/// `z' = −sin ψ·x + cos ψ·z` (the yaw of [`crate::core::geometry::pose::yaw_pose`]).
#[inline]
pub(crate) fn rotate_offset(offset: [i32; 2], yaw_rad: f64) -> [i32; 2] {
    let (s, c) = yaw_rad.sin_cos();
    let (x, z) = (offset[0] as f64, offset[1] as f64);
    [
        (c * x + s * z).round() as i32,
        (-s * x + c * z).round() as i32,
    ]
}

/// The yaw of coarse heading `h` of `headings`, radians.
#[inline]
pub(crate) fn heading_yaw(h: usize, headings: usize) -> f64 {
    h as f64 * std::f64::consts::TAU / headings as f64
}

impl MapIndex {
    /// A `size × size` grid whose `observed` cells (ascending) have `features` `[observed, dim]`.
    pub(crate) fn new(size: usize, dim: usize, observed: Vec<usize>, features: Vec<f32>) -> Self {
        let s = size;
        let cells = s * s;
        let mut energy = vec![0f32; cells];
        let mut seen = vec![0f32; cells];
        let (mut r0, mut r1, mut c0, mut c1) = (s, 0, s, 0);
        for (k, &cell) in observed.iter().enumerate() {
            let row = &features[k * dim..(k + 1) * dim];
            energy[cell] = row.iter().map(|v| v * v).sum();
            seen[cell] = 1.0;
            let (r, c) = (cell / s, cell % s);
            (r0, r1, c0, c1) = (r0.min(r), r1.max(r), c0.min(c), c1.max(c));
        }
        if observed.is_empty() {
            (r0, r1, c0, c1) = (0, s - 1, 0, s - 1);
        }
        let area = [
            r0.saturating_sub(AREA_MARGIN_CELLS),
            (r1 + AREA_MARGIN_CELLS).min(s - 1),
            c0.saturating_sub(AREA_MARGIN_CELLS),
            (c1 + AREA_MARGIN_CELLS).min(s - 1),
        ];
        MapIndex {
            size: s,
            dim,
            observed,
            features,
            energy,
            seen,
            area,
        }
    }

    /// The query's Gram matrix with the map and its norm; `features` `[n, D]` of the query cells at `offsets`.
    pub(crate) fn prepare_query(&self, offsets: &[[i32; 2]], features: &[f32]) -> PreparedQuery {
        let (dim, cells) = (self.dim, self.size * self.size);
        let n = offsets.len();
        debug_assert_eq!(features.len(), n * dim);
        let norm = features.iter().map(|v| v * v).sum::<f32>().sqrt();
        let mut gram = vec![0f32; n * cells];
        gram.par_chunks_mut(cells).enumerate().for_each(|(j, row)| {
            let q = &features[j * dim..(j + 1) * dim];
            for (k, &cell) in self.observed.iter().enumerate() {
                let w = &self.features[k * dim..(k + 1) * dim];
                row[cell] = q.iter().zip(w).map(|(a, b)| a * b).sum();
            }
        });
        PreparedQuery {
            offsets: offsets.to_vec(),
            gram,
            norm,
        }
    }

    /// Score and overlap of the camera at cell `(r, c)` with yaw `yaw_rad`: the formula of the module docs,
    /// summed over query cells in order.
    pub(crate) fn score_at(
        &self,
        query: &PreparedQuery,
        r: i64,
        c: i64,
        yaw_rad: f64,
    ) -> (f32, f32) {
        let s = self.size as i64;
        let cells = (s * s) as usize;
        let (mut num, mut energy, mut hits) = (0f32, 0f32, 0f32);
        for (j, &offset) in query.offsets.iter().enumerate() {
            let [dr, dc] = rotate_offset(offset, yaw_rad);
            let (rr, cc) = (r + dr as i64, c + dc as i64);
            if rr < 0 || cc < 0 || rr >= s || cc >= s {
                continue;
            }
            let m = (rr * s + cc) as usize;
            num += query.gram[j * cells + m];
            energy += self.energy[m];
            hits += self.seen[m];
        }
        (
            normalised(num, energy, query.norm),
            hits / query.offsets.len().max(1) as f32,
        )
    }

    /// The full search over the candidate area and `headings` headings.
    pub(crate) fn coarse(&self, query: &PreparedQuery, headings: usize) -> Volume {
        let s = self.size;
        let cells = s * s;
        let [r0, r1, c0, c1] = self.area;
        let (rows, cols) = (r1 - r0 + 1, c1 - c0 + 1);
        let per = rows * cols;
        let mut score = vec![0f32; headings * per];
        score.par_chunks_mut(per).enumerate().for_each(|(h, out)| {
            let yaw = heading_yaw(h, headings);
            let mut num = vec![0f32; per];
            let mut energy = vec![0f32; per];
            for (j, &offset) in query.offsets.iter().enumerate() {
                let [dr, dc] = rotate_offset(offset, yaw);
                let g = &query.gram[j * cells..(j + 1) * cells];
                // Rows and columns of the area whose shifted cell lies on the grid.
                let lo_r = (r0 as i64).max(-(dr as i64));
                let hi_r = (r1 as i64).min(s as i64 - 1 - dr as i64);
                let lo_c = (c0 as i64).max(-(dc as i64));
                let hi_c = (c1 as i64).min(s as i64 - 1 - dc as i64);
                if lo_r > hi_r || lo_c > hi_c {
                    continue;
                }
                let width = (hi_c - lo_c + 1) as usize;
                for r in lo_r..=hi_r {
                    let src = ((r + dr as i64) * s as i64 + lo_c + dc as i64) as usize;
                    let dst = (r as usize - r0) * cols + (lo_c as usize - c0);
                    let (gs, es) = (&g[src..src + width], &self.energy[src..src + width]);
                    for ((n, e), (gv, ev)) in num[dst..dst + width]
                        .iter_mut()
                        .zip(&mut energy[dst..dst + width])
                        .zip(gs.iter().zip(es))
                    {
                        *n += gv;
                        *e += ev;
                    }
                }
            }
            for ((o, n), e) in out.iter_mut().zip(&num).zip(&energy) {
                *o = normalised(*n, *e, query.norm);
            }
        });
        Volume {
            headings,
            area: self.area,
            score,
        }
    }
}

/// `num / (norm · sqrt(energy))`, 0 when nothing landed on observed cells.
#[inline]
fn normalised(num: f32, energy: f32, norm: f32) -> f32 {
    if energy > 0.0 && norm > 0.0 {
        num / (norm * energy.sqrt())
    } else {
        0.0
    }
}

impl Volume {
    /// Per map cell of `S × S`, the best score over headings and the index of that heading (the first of equal
    /// scores); `NEG_INFINITY` outside the area.
    pub(crate) fn best_per_cell(&self, size: usize) -> (Vec<f32>, Vec<usize>) {
        let [r0, r1, c0, c1] = self.area;
        let cols = c1 - c0 + 1;
        let per = (r1 - r0 + 1) * cols;
        let mut best = vec![f32::NEG_INFINITY; size * size];
        let mut heading = vec![0usize; size * size];
        for r in r0..=r1 {
            for c in c0..=c1 {
                let k = (r - r0) * cols + (c - c0);
                let cell = r * size + c;
                for h in 0..self.headings {
                    let v = self.score[h * per + k];
                    if v > best[cell] {
                        best[cell] = v;
                        heading[cell] = h;
                    }
                }
            }
        }
        (best, heading)
    }
}
