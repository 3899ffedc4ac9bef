//! Ray marching through the latent grid: sampling latents, densities and colours along each ray.

use std::collections::HashMap;

use rayon::prelude::*;

#[allow(unused_imports)]
use super::*;
use crate::models::rnr::RnrConfig;

/// A latent grid laid out for lookups: `[S, S, C]` (cell-major, each cell's code contiguous).
pub(crate) struct CellLatents<'a> {
    pub size_cells: usize,
    pub channels: usize,
    pub data: &'a [f32],
    /// Half the side of the map, metres: points are normalised by it for the bilinear lookup.
    pub half_extent_m: f32,
}

/// One camera ray: origin and un-normalised direction (camera-frame z component −1, so `t` is planar depth).
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    pub origin: [f32; 3],
    pub direction: [f32; 3],
}

/// Per-ray results of volume rendering.
pub(crate) struct MarchOutput {
    /// `[rays × 128]` volume-rendered radiance features.
    pub features: Vec<f32>,
    /// Expected planar depth, metres.
    pub depth_m: Vec<f32>,
    /// Accumulated opacity `Σ wᵢ`.
    pub opacity: Vec<f32>,
}

/// PyTorch's `softplus` (β = 1, threshold 20).
#[inline]
pub(super) fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else {
        x.exp().ln_1p()
    }
}

/// `grid_sample(bilinear, align_corners=False, zeros)`'s taps on the latent grid at normalised point `(xn, zn)`
/// (grid x ← z/half → column, grid y ← x/half → row): per tap, the cell (`row · size + column`; `None` off the
/// map, where zero padding makes it contribute nothing) and its weight.
#[inline]
pub(super) fn latent_taps(grid: &CellLatents, xn: f32, zn: f32) -> [(Option<usize>, f32); TAPS] {
    let s = grid.size_cells as f32;
    let ix = ((zn + 1.0) * s - 1.0) / 2.0;
    let iy = ((xn + 1.0) * s - 1.0) / 2.0;
    let ix0 = ix.floor();
    let iy0 = iy.floor();
    let (ix1, iy1) = (ix0 + 1.0, iy0 + 1.0);
    [
        (ix0, iy0, (ix1 - ix) * (iy1 - iy)),
        (ix1, iy0, (ix - ix0) * (iy1 - iy)),
        (ix0, iy1, (ix1 - ix) * (iy - iy0)),
        (ix1, iy1, (ix - ix0) * (iy - iy0)),
    ]
    .map(|(tx, ty, w)| {
        let inside = tx >= 0.0 && ty >= 0.0 && tx < s && ty < s;
        (
            inside.then(|| ty as usize * grid.size_cells + tx as usize),
            w,
        )
    })
}

/// The latent at normalised point `(xn, zn)` ([`latent_taps`] blended), into `out`.
#[cfg(test)]
pub(super) fn sample_latent(grid: &CellLatents, xn: f32, zn: f32, out: &mut [f32]) {
    out.iter_mut().for_each(|v| *v = 0.0);
    let c = grid.channels;
    for (cell, w) in latent_taps(grid, xn, zn) {
        if let Some(cell) = cell {
            for (o, v) in out.iter_mut().zip(&grid.data[cell * c..(cell + 1) * c]) {
                *o += v * w;
            }
        }
    }
}

/// The distinct positions a batch of samples sits at and the distinct map cells they read, gathered into
/// small tables of latents ([`BlendedLatents`]; cell row 0 is the zero latent that off-map taps point to).
#[derive(Default)]
struct BatchLatents {
    /// Per map cell (`size_cells²`), its row in `latents`, 0 when not in the table (all 0 between batches).
    row_of_cell: Vec<u32>,
    /// The map cells in the table, in row order from row 1.
    cells: Vec<usize>,
    /// `[(1 + cells) × channels]`.
    latents: Vec<f32>,
    /// Per normalised point `(xn, zn)` (their bits), its position.
    position_of_point: HashMap<(u32, u32), u32>,
    index: Vec<[u32; TAPS]>,
    weight: Vec<[f32; TAPS]>,
    /// `[positions × channels]`.
    blended: Vec<f32>,
    position: Vec<u32>,
}

impl BatchLatents {
    fn begin(&mut self, grid: &CellLatents) {
        let cells = grid.size_cells * grid.size_cells;
        if self.row_of_cell.len() != cells {
            self.row_of_cell = vec![0; cells];
        }
        self.cells.clear();
        self.latents.clear();
        self.latents.resize(grid.channels, 0.0);
        self.position_of_point.clear();
        self.index.clear();
        self.weight.clear();
        self.blended.clear();
        self.position.clear();
    }

    /// Adds a sample at normalised point `(xn, zn)`.
    fn push(&mut self, grid: &CellLatents, xn: f32, zn: f32) {
        let next = self.index.len() as u32;
        let p = *self
            .position_of_point
            .entry((xn.to_bits(), zn.to_bits()))
            .or_insert(next);
        self.position.push(p);
        if p != next {
            return;
        }
        let c = grid.channels;
        let mut index = [0u32; TAPS];
        let mut weight = [0f32; TAPS];
        let start = self.blended.len();
        self.blended.resize(start + c, 0.0);
        for (t, (cell, w)) in latent_taps(grid, xn, zn).into_iter().enumerate() {
            let Some(cell) = cell else { continue };
            let latent = &grid.data[cell * c..(cell + 1) * c];
            let mut row = self.row_of_cell[cell];
            if row == 0 {
                self.cells.push(cell);
                row = self.cells.len() as u32;
                self.row_of_cell[cell] = row;
                self.latents.extend_from_slice(latent);
            }
            index[t] = row;
            weight[t] = w;
            for (o, v) in self.blended[start..].iter_mut().zip(latent) {
                *o += v * w;
            }
        }
        self.index.push(index);
        self.weight.push(weight);
    }

    /// The batch's latents; clears the cell lookup for the next batch.
    fn finish(&mut self) -> BlendedLatents<'_> {
        for &cell in &self.cells {
            self.row_of_cell[cell] = 0;
        }
        BlendedLatents {
            cells: &self.latents,
            n_cells: self.cells.len() + 1,
            index: &self.index,
            weight: &self.weight,
            blended: &self.blended,
            position: &self.position,
        }
    }
}

/// GSN's local coordinate: position inside the cell in [-1, 1] (`l - round(l - 0.5)`, half-to-even).
#[inline]
pub(super) fn local_coordinate(normalised: f32, cells: f32) -> f32 {
    let l = (normalised + 1.0) / 2.0 * cells;
    let l = l - (l - 0.5).round_ties_even();
    l * 2.0 - 1.0
}

/// Where a render puts its samples along each ray.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    /// RNR-Map's own: the `samples_per_ray` uniform samples on `[near, far]` (the parity renders), each ray up to
    /// where its transmittance falls below 10⁻⁶ (what lies behind could change its result by at most that much).
    #[default]
    Exact,
    /// Coarse to fine on the same samples: every `stride`-th sample first, which says where each ray's weight
    /// lies; then every sample from one coarse step before the first coarse sample of weight ≥ 0.02 % to one
    /// coarse step after the ray's transmittance falls below 0.01 %. In front of that window the coarse samples
    /// stand for the fine ones (their density over the whole coarse step); behind it the ray is opaque and
    /// the rest is dropped. Samples in the window are exact, so a ray whose surface the coarse pass sees is
    /// rendered as the exact render does; what it can miss is a surface thinner than the coarse step, in front
    /// of the first one it sees — unless a surface hint flags it (`lernr::map::render::render_view_with` passes
    /// the map's depth statistics: the window then opens at least one coarse step before the first map cell with
    /// depth points between floor level and robot height). Since [`Sampling::Exact`] stops opaque rays it is
    /// no longer cheaper: on the seed-11 map (docs/performance.md#fast-previews) stride 4 took 152,745 samples a
    /// 64² view against the exact render's 137,715. Kept for comparison (`examples/render_quality` STRIDE).
    CoarseToFine { stride: usize },
}

/// Coarse-to-fine sampling with a coarse stride of 4 (what `lernr go --fast-render` used per ray before its
/// previews switched to exact sampling at half resolution, which takes fewer samples a ray since the exact render
/// stops opaque rays).
pub const FAST_SAMPLING: Sampling = Sampling::CoarseToFine { stride: 4 };

/// Samples of a ray the exact render evaluates at a time, from the camera out (with [`RAYS_PER_CHUNK`] rays a
/// chunk, GEMMs of 256 rows; against 16 samples × 8 rays, opaque rays stop sooner and each position's modulation
/// serves 4× the samples: the benchmark's render ~20 % faster, docs/performance.md).
const EXACT_SEGMENT: usize = 8;
/// Transmittance below which the exact render stops a ray (after a whole segment): the samples behind it could
/// add at most this much weight, so features, opacity and depth change by at most this fraction of the largest
/// feature, of 1 and of the far plane (early ray termination; about 40 % of a room view's samples lie behind it).
const EXACT_TERMINATION_TRANSMITTANCE: f32 = 1e-6;
/// Weight of a coarse sample that opens the fine window.
const WINDOW_OPEN_WEIGHT: f32 = 2e-4;
/// Transmittance below which the ray counts as opaque.
const OPAQUE_TRANSMITTANCE: f32 = 1e-4;

/// Where a surface may lie, from outside the network (a map's depth points): `true` at a point (`x, y, z`, the
/// rays' frame) where one may. [`Sampling::CoarseToFine`] opens a ray's fine window no later than one coarse
/// step before the first of its samples this is true at, so a surface thinner than the coarse step is rendered
/// exactly there; [`Sampling::Exact`] ignores it.
pub(crate) type SurfaceHint<'a> = &'a (dyn Fn(&[f32; 3]) -> bool + Sync);

/// Volume-renders `rays` through the latent grid with RNR-Map's sampling (`samples_per_ray` uniform samples
/// on `[near, far]`, deterministic) or a coarse-to-fine subset of them ([`Sampling`], guided by `hint` where
/// given), in parallel over chunks of rays. Returns the results and how many samples went through the MLP.
pub(crate) fn march_rays(
    mlp: &NerfMlp,
    cfg: &RnrConfig,
    grid: &CellLatents,
    rays: &[Ray],
    sampling: Sampling,
    hint: Option<SurfaceHint<'_>>,
) -> (MarchOutput, usize) {
    let spr = cfg.samples_per_ray;
    let ch = mlp.feature_dim();
    // torch.linspace(0, 1, n) then near·(1 − t) + far·t
    let (near, far) = (cfg.near_m as f32, cfg.far_m as f32);
    let t_vals: Vec<f32> = (0..spr)
        .map(|i| {
            let step = 1.0 / (spr - 1) as f32;
            let t = if i < spr / 2 {
                i as f32 * step
            } else {
                1.0 - (spr - 1 - i) as f32 * step
            };
            near * (1.0 - t) + far * t
        })
        .collect();
    let y_scale = cfg.trained_half_extent_m as f32;
    let cells = grid.size_cells as f32;
    let n_rays = rays.len();
    // Rays with the same bearing (horizontal direction) pass over the same map cells: all of an image column's
    // when the camera is level, at the same sample positions. Batched in bearing order, a chunk's rays
    // (`RAYS_PER_CHUNK`) put their samples (an exact render's segment: 32 × 8 at 8 positions) on one ray's cells
    // (~90 for all 64 samples) instead of the ~210 cells of 8 side by side in an image row, and each layer's
    // modulation GEMM runs once per position (or cell: `ModLinear::forward`).
    // Ties keep the given order; results are put back in it at the end.
    let order = bearing_order(rays);
    let rays: Vec<Ray> = order.iter().map(|&i| rays[i]).collect();
    let rays = &rays[..];
    let mut features = vec![0f32; n_rays * ch];
    let mut depth_m = vec![0f32; n_rays];
    let mut opacity = vec![0f32; n_rays];
    let evaluated = std::sync::atomic::AtomicUsize::new(0);
    let marcher = Marcher {
        mlp,
        grid,
        t_vals: &t_vals,
        y_scale,
        cells,
        hint,
    };
    // The most samples one MLP call of a chunk takes: a segment of each ray (exact), or every sample of each ray
    // (coarse to fine, whose fine pass also needs buffers of its own).
    let (rows, fine_rows) = match sampling {
        Sampling::Exact => (RAYS_PER_CHUNK * EXACT_SEGMENT.min(spr), 0),
        Sampling::CoarseToFine { .. } => (RAYS_PER_CHUNK * spr, RAYS_PER_CHUNK * spr),
    };
    features
        .par_chunks_mut(RAYS_PER_CHUNK * ch)
        .zip(depth_m.par_chunks_mut(RAYS_PER_CHUNK))
        .zip(opacity.par_chunks_mut(RAYS_PER_CHUNK))
        .enumerate()
        .for_each_init(
            || ChunkBuffers {
                scratch: mlp.scratch(rows),
                latents: BatchLatents::default(),
                feat: vec![0f32; rows * ch],
                alpha: vec![0f32; rows],
                coords: Vec::with_capacity(rows),
                dirs: Vec::with_capacity(rows),
                fine_feat: vec![0f32; fine_rows * ch],
                fine_alpha: vec![0f32; fine_rows],
            },
            |buf, (ci, ((f_out, d_out), o_out))| {
                let chunk_rays = &rays[ci * RAYS_PER_CHUNK..ci * RAYS_PER_CHUNK + d_out.len()];
                let n = match sampling {
                    Sampling::Exact => marcher.exact(chunk_rays, buf, f_out, d_out, o_out),
                    Sampling::CoarseToFine { stride } => marcher.coarse_to_fine(
                        chunk_rays,
                        stride.clamp(1, spr.max(1)),
                        buf,
                        f_out,
                        d_out,
                        o_out,
                    ),
                };
                evaluated.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
            },
        );
    let mut out = MarchOutput {
        features: vec![0f32; n_rays * ch],
        depth_m: vec![0f32; n_rays],
        opacity: vec![0f32; n_rays],
    };
    for (k, &i) in order.iter().enumerate() {
        out.features[i * ch..(i + 1) * ch].copy_from_slice(&features[k * ch..(k + 1) * ch]);
        out.depth_m[i] = depth_m[k];
        out.opacity[i] = opacity[k];
    }
    (out, evaluated.into_inner())
}

/// The rays' indices sorted by bearing (the angle of the direction's horizontal `x, z` part), stably.
pub(super) fn bearing_order(rays: &[Ray]) -> Vec<usize> {
    let bearing: Vec<f32> = rays
        .iter()
        .map(|r| r.direction[0].atan2(r.direction[2]))
        .collect();
    let mut order: Vec<usize> = (0..rays.len()).collect();
    order.sort_by(|&a, &b| bearing[a].total_cmp(&bearing[b]));
    order
}

/// Per-thread buffers of [`march_rays`].
struct ChunkBuffers {
    scratch: MlpScratch,
    latents: BatchLatents,
    feat: Vec<f32>,
    alpha: Vec<f32>,
    coords: Vec<[f32; 3]>,
    dirs: Vec<[f32; 3]>,
    fine_feat: Vec<f32>,
    fine_alpha: Vec<f32>,
}

/// What every chunk of rays shares.
struct Marcher<'a> {
    mlp: &'a NerfMlp,
    grid: &'a CellLatents<'a>,
    t_vals: &'a [f32],
    y_scale: f32,
    cells: f32,
    hint: Option<SurfaceHint<'a>>,
}

fn norm3(d: [f32; 3]) -> f32 {
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

impl Marcher<'_> {
    /// [`Marcher::evaluate`] with `buf`'s buffers: results into `feat` / `alpha`, or with `fine` into
    /// `fine_feat` / `fine_alpha` (the coarse results stay).
    fn evaluate_into(
        &self,
        chunk_rays: &[Ray],
        samples: &[(usize, usize)],
        buf: &mut ChunkBuffers,
        fine: bool,
    ) {
        let (feat, alpha) = if fine {
            (&mut buf.fine_feat, &mut buf.fine_alpha)
        } else {
            (&mut buf.feat, &mut buf.alpha)
        };
        self.evaluate(
            chunk_rays,
            samples,
            &mut buf.latents,
            &mut buf.coords,
            &mut buf.dirs,
            &mut buf.scratch,
            feat,
            alpha,
        );
    }

    /// Runs the MLP on the samples `(ray, sample index)` of `chunk_rays`: features into `feat`, density
    /// logits into `alpha` (both in the order given).
    #[allow(clippy::too_many_arguments)]
    fn evaluate(
        &self,
        chunk_rays: &[Ray],
        samples: &[(usize, usize)],
        latents: &mut BatchLatents,
        coords: &mut Vec<[f32; 3]>,
        dirs: &mut Vec<[f32; 3]>,
        scratch: &mut MlpScratch,
        feat: &mut [f32],
        alpha: &mut [f32],
    ) {
        let ch = self.mlp.feature_dim();
        let n = samples.len();
        latents.begin(self.grid);
        coords.clear();
        dirs.clear();
        for &(ri, si) in samples {
            let ray = &chunk_rays[ri];
            let d = ray.direction;
            let norm = norm3(d);
            let t = self.t_vals[si];
            let p = [
                ray.origin[0] + d[0] * t,
                ray.origin[1] + d[1] * t,
                ray.origin[2] + d[2] * t,
            ];
            let xn = p[0] / self.grid.half_extent_m;
            let zn = p[2] / self.grid.half_extent_m;
            latents.push(self.grid, xn, zn);
            coords.push([
                local_coordinate(xn, self.cells),
                p[1] / self.y_scale,
                local_coordinate(zn, self.cells),
            ]);
            dirs.push([d[0] / norm, d[1] / norm, d[2] / norm]);
        }
        let latents = latents.finish();
        self.mlp.forward_into(
            n,
            &latents,
            coords,
            dirs,
            scratch,
            &mut feat[..n * ch],
            &mut alpha[..n],
        );
    }

    /// RNR-Map's samples of every ray, composited as RNR-Map does, in segments of [`EXACT_SEGMENT`] samples from
    /// the camera out: a ray whose transmittance is below [`EXACT_TERMINATION_TRANSMITTANCE`] after a segment takes
    /// no more (they could add at most that much weight). Returns the samples evaluated.
    fn exact(
        &self,
        chunk_rays: &[Ray],
        buf: &mut ChunkBuffers,
        f_out: &mut [f32],
        d_out: &mut [f32],
        o_out: &mut [f32],
    ) -> usize {
        let spr = self.t_vals.len();
        let ch = self.mlp.feature_dim();
        let n_rays = chunk_rays.len();
        // (transmittance, depth, opacity) of each ray so far.
        let mut state = vec![(1f32, 0f32, 0f32); n_rays];
        f_out[..n_rays * ch].iter_mut().for_each(|v| *v = 0.0);
        let mut samples = Vec::with_capacity(n_rays * EXACT_SEGMENT.min(spr));
        let mut evaluated = 0;
        for start in (0..spr).step_by(EXACT_SEGMENT) {
            let end = (start + EXACT_SEGMENT).min(spr);
            samples.clear();
            for (ri, &(transmittance, _, _)) in state.iter().enumerate() {
                if transmittance >= EXACT_TERMINATION_TRANSMITTANCE {
                    samples.extend((start..end).map(|si| (ri, si)));
                }
            }
            if samples.is_empty() {
                break;
            }
            self.evaluate_into(chunk_rays, &samples, buf, false);
            evaluated += samples.len();
            let seg = end - start;
            for (j, ray_samples) in samples.chunks_exact(seg).enumerate() {
                let ri = ray_samples[0].0;
                let dnorm = norm3(chunk_rays[ri].direction);
                let (transmittance, depth, acc) = &mut state[ri];
                let f_ray = &mut f_out[ri * ch..(ri + 1) * ch];
                for (&(_, si), k) in ray_samples.iter().zip(j * seg..) {
                    let dist = if si + 1 < spr {
                        self.t_vals[si + 1] - self.t_vals[si]
                    } else {
                        1e10
                    } * dnorm;
                    let sigma = softplus(buf.alpha[k]);
                    let a = 1.0 - (-sigma * dist).exp();
                    let w = a * *transmittance;
                    *transmittance *= 1.0 - a + 1e-10;
                    for (o, v) in f_ray.iter_mut().zip(&buf.feat[k * ch..(k + 1) * ch]) {
                        *o += w * v;
                    }
                    *depth += w * self.t_vals[si];
                    *acc += w;
                }
            }
        }
        for (ri, &(_, depth, acc)) in state.iter().enumerate() {
            d_out[ri] = depth;
            o_out[ri] = acc;
        }
        evaluated
    }

    /// [`Sampling::CoarseToFine`]. Returns the samples evaluated.
    fn coarse_to_fine(
        &self,
        chunk_rays: &[Ray],
        stride: usize,
        buf: &mut ChunkBuffers,
        f_out: &mut [f32],
        d_out: &mut [f32],
        o_out: &mut [f32],
    ) -> usize {
        let spr = self.t_vals.len();
        let ch = self.mlp.feature_dim();
        let coarse_idx: Vec<usize> = (0..spr).step_by(stride).collect();
        let nc = coarse_idx.len();
        let coarse: Vec<(usize, usize)> = (0..chunk_rays.len())
            .flat_map(|ri| coarse_idx.iter().map(move |&si| (ri, si)))
            .collect();
        self.evaluate_into(chunk_rays, &coarse, buf, false);
        // Each ray's fine window [lo, hi] (sample indices), from the coarse weights.
        let step = |si: usize| {
            if si + 1 < spr {
                self.t_vals[si + 1] - self.t_vals[si]
            } else {
                1e10
            }
        };
        let mut windows = Vec::with_capacity(chunk_rays.len());
        for (ri, ray) in chunk_rays.iter().enumerate() {
            let dnorm = norm3(ray.direction);
            let mut transmittance = 1f32;
            let (mut open, mut close) = (None, None);
            for (k, &si) in coarse_idx.iter().enumerate() {
                let span = coarse_span(self.t_vals, &coarse_idx, k) * dnorm;
                let a = 1.0 - (-softplus(buf.alpha[ri * nc + k]) * span).exp();
                if open.is_none() && a * transmittance >= WINDOW_OPEN_WEIGHT {
                    open = Some(si.saturating_sub(stride));
                }
                transmittance *= 1.0 - a + 1e-10;
                if transmittance < OPAQUE_TRANSMITTANCE {
                    close = Some((si + stride).min(spr - 1));
                    break;
                }
            }
            let hinted = self
                .hint
                .and_then(|surface_at| hinted_window_start(self.t_vals, ray, stride, surface_at));
            let open = match (open, hinted) {
                (Some(a), Some(b)) => Some(a.min(b)),
                (a, b) => a.or(b),
            };
            windows.push(match open {
                Some(lo) => (lo, close.unwrap_or(spr - 1)),
                // Nothing along the ray: the coarse samples stand for all of it.
                None => (spr, spr),
            });
        }
        let fine: Vec<(usize, usize)> = windows
            .iter()
            .enumerate()
            .flat_map(|(ri, &(lo, hi))| {
                (lo..=hi.min(spr - 1))
                    .filter(move |si| lo < spr && si % stride != 0)
                    .map(move |si| (ri, si))
            })
            .collect();
        if !fine.is_empty() {
            self.evaluate_into(chunk_rays, &fine, buf, true);
        }
        // Composite: coarse samples in front of the window (over their coarse span), every sample in it.
        let mut next_fine = 0;
        for (ri, ray) in chunk_rays.iter().enumerate() {
            let dnorm = norm3(ray.direction);
            let (lo, hi) = windows[ri];
            let mut transmittance = 1f32;
            let (mut depth, mut acc) = (0f32, 0f32);
            let f_ray = &mut f_out[ri * ch..(ri + 1) * ch];
            f_ray.iter_mut().for_each(|v| *v = 0.0);
            let mut add = |logit: f32, dist: f32, t: f32, feat: &[f32], transmittance: &mut f32| {
                let a = 1.0 - (-softplus(logit) * dist).exp();
                let w = a * *transmittance;
                *transmittance *= 1.0 - a + 1e-10;
                for (o, v) in f_ray.iter_mut().zip(feat) {
                    *o += w * v;
                }
                depth += w * t;
                acc += w;
            };
            for (k, &si) in coarse_idx.iter().enumerate() {
                if si >= lo {
                    break;
                }
                let span = coarse_span(self.t_vals, &coarse_idx, k) * dnorm;
                let c = ri * nc + k;
                add(
                    buf.alpha[c],
                    span,
                    self.t_vals[si],
                    &buf.feat[c * ch..(c + 1) * ch],
                    &mut transmittance,
                );
            }
            if lo < spr {
                for si in lo..=hi {
                    let (logit, feat) = if si % stride == 0 {
                        let c = ri * nc + si / stride;
                        (buf.alpha[c], &buf.feat[c * ch..(c + 1) * ch])
                    } else {
                        let f = next_fine;
                        next_fine += 1;
                        (buf.fine_alpha[f], &buf.fine_feat[f * ch..(f + 1) * ch])
                    };
                    add(
                        logit,
                        step(si) * dnorm,
                        self.t_vals[si],
                        feat,
                        &mut transmittance,
                    );
                }
            }
            d_out[ri] = depth;
            o_out[ri] = acc;
        }
        coarse.len() + fine.len()
    }
}

/// Where [`SurfaceHint`] opens a ray's fine window: the coarse sample (a multiple of `stride`, so that no coarse
/// span in front of the window reaches into it) at least one coarse step before the first sample (of `t_vals`,
/// at `origin + t · direction`) that `surface_at` is true at; `None` if it is true at none.
pub(super) fn hinted_window_start(
    t_vals: &[f32],
    ray: &Ray,
    stride: usize,
    surface_at: SurfaceHint<'_>,
) -> Option<usize> {
    let stride = stride.max(1);
    (0..t_vals.len())
        .find(|&si| {
            let t = t_vals[si];
            surface_at(&std::array::from_fn(|i| {
                ray.origin[i] + t * ray.direction[i]
            }))
        })
        .map(|si| si.saturating_sub(stride) / stride * stride)
}

/// The length along the ray that coarse sample `k` stands for: up to the next coarse sample (the last one:
/// to the end of the ray, then the exact render's open last interval).
fn coarse_span(t_vals: &[f32], coarse_idx: &[usize], k: usize) -> f32 {
    match coarse_idx.get(k + 1) {
        Some(&next) => t_vals[next] - t_vals[coarse_idx[k]],
        None => 1e10,
    }
}
