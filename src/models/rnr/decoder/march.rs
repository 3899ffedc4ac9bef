//! Ray marching through the latent grid: sampling latents, densities and colours along each ray.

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

/// `grid_sample(bilinear, align_corners=False, zeros)` of the latent grid at normalised point `(xn, zn)`
/// (grid x ← z/half → column, grid y ← x/half → row), accumulated into `out`.
#[inline]
pub(super) fn sample_latent(grid: &CellLatents, xn: f32, zn: f32, out: &mut [f32]) {
    out.iter_mut().for_each(|v| *v = 0.0);
    let s = grid.size_cells as f32;
    let ix = ((zn + 1.0) * s - 1.0) / 2.0;
    let iy = ((xn + 1.0) * s - 1.0) / 2.0;
    let ix0 = ix.floor();
    let iy0 = iy.floor();
    let (ix1, iy1) = (ix0 + 1.0, iy0 + 1.0);
    let taps = [
        (ix0, iy0, (ix1 - ix) * (iy1 - iy)),
        (ix1, iy0, (ix - ix0) * (iy1 - iy)),
        (ix0, iy1, (ix1 - ix) * (iy - iy0)),
        (ix1, iy1, (ix - ix0) * (iy - iy0)),
    ];
    let c = grid.channels;
    for (tx, ty, w) in taps {
        if tx >= 0.0 && ty >= 0.0 && tx < s && ty < s {
            let cell = (ty as usize * grid.size_cells + tx as usize) * c;
            for (o, v) in out.iter_mut().zip(&grid.data[cell..cell + c]) {
                *o += v * w;
            }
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

/// Volume-renders `rays` through the latent grid with RNR-Map's sampling (`samples_per_ray` uniform samples
/// on `[near, far]`, deterministic), in parallel over chunks of rays.
pub(crate) fn march_rays(
    mlp: &NerfMlp,
    cfg: &RnrConfig,
    grid: &CellLatents,
    rays: &[Ray],
) -> MarchOutput {
    let spr = cfg.samples_per_ray;
    let ch = mlp.feature_dim();
    let zd = mlp.z_dim;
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
    let mut features = vec![0f32; n_rays * ch];
    let mut depth_m = vec![0f32; n_rays];
    let mut opacity = vec![0f32; n_rays];
    features
        .par_chunks_mut(RAYS_PER_CHUNK * ch)
        .zip(depth_m.par_chunks_mut(RAYS_PER_CHUNK))
        .zip(opacity.par_chunks_mut(RAYS_PER_CHUNK))
        .enumerate()
        .for_each_init(
            || {
                (
                    mlp.scratch(RAYS_PER_CHUNK * spr),
                    vec![0f32; RAYS_PER_CHUNK * spr * zd],
                    vec![0f32; RAYS_PER_CHUNK * spr * ch],
                )
            },
            |(scratch, z, feat), (ci, ((f_out, d_out), o_out))| {
                let chunk_rays = &rays[ci * RAYS_PER_CHUNK..ci * RAYS_PER_CHUNK + d_out.len()];
                let n = chunk_rays.len() * spr;
                let mut coords = Vec::with_capacity(n);
                let mut dirs = Vec::with_capacity(n);
                for (ri, ray) in chunk_rays.iter().enumerate() {
                    let d = ray.direction;
                    let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    let view = [d[0] / norm, d[1] / norm, d[2] / norm];
                    for (si, &t) in t_vals.iter().enumerate() {
                        let p = [
                            ray.origin[0] + d[0] * t,
                            ray.origin[1] + d[1] * t,
                            ray.origin[2] + d[2] * t,
                        ];
                        let xn = p[0] / grid.half_extent_m;
                        let zn = p[2] / grid.half_extent_m;
                        let k = ri * spr + si;
                        sample_latent(grid, xn, zn, &mut z[k * zd..(k + 1) * zd]);
                        coords.push([
                            local_coordinate(xn, cells),
                            p[1] / y_scale,
                            local_coordinate(zn, cells),
                        ]);
                        dirs.push(view);
                    }
                }
                let mut alpha = vec![0f32; n];
                mlp.forward_into(
                    n,
                    &z[..n * zd],
                    &coords,
                    &dirs,
                    scratch,
                    &mut feat[..n * ch],
                    &mut alpha,
                );
                for (ri, ray) in chunk_rays.iter().enumerate() {
                    let d = ray.direction;
                    let dnorm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    let mut transmittance = 1f32;
                    let (mut depth, mut acc) = (0f32, 0f32);
                    let f_ray = &mut f_out[ri * ch..(ri + 1) * ch];
                    f_ray.iter_mut().for_each(|v| *v = 0.0);
                    for si in 0..spr {
                        let dist = if si + 1 < spr {
                            t_vals[si + 1] - t_vals[si]
                        } else {
                            1e10
                        } * dnorm;
                        let sigma = softplus(alpha[ri * spr + si]);
                        let a = 1.0 - (-sigma * dist).exp();
                        let w = a * transmittance;
                        transmittance *= 1.0 - a + 1e-10;
                        let k = ri * spr + si;
                        for (o, v) in f_ray.iter_mut().zip(&feat[k * ch..(k + 1) * ch]) {
                            *o += w * v;
                        }
                        depth += w * t_vals[si];
                        acc += w;
                    }
                    d_out[ri] = depth;
                    o_out[ri] = acc;
                }
            },
        );
    MarchOutput {
        features,
        depth_m,
        opacity,
    }
}
