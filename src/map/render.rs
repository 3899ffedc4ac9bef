//! Rendering views from a latent map with the RNR-Map decoder.

use candle_core::{Device, Tensor};

use crate::core::error::{Error, Result};
use crate::core::geometry::pose::{validate_rigid, Pose};
use crate::core::geometry::Intrinsics;
use crate::core::profile::stage;
use crate::map::LatentMap;
use crate::models::rnr::decoder::{march_rays, CellLatents, Ray, SurfaceHint};
pub use crate::models::rnr::decoder::{Sampling, FAST_SAMPLING};

/// How a view is rendered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RenderMode {
    /// RNR-Map's render: every ray, every sample (`render_view`).
    #[default]
    Exact,
    /// A preview: every other ray in each direction, each sampled as the exact render samples it, and the RGB,
    /// depth and opacity bilinearly upsampled to the asked resolution (a quarter of the exact render's rays and
    /// MLP samples; below 4 rays a side, the exact render). Its quality against the exact render is in
    /// `docs/performance.md#fast-previews`: what it loses is what half-resolution rays miss.
    Fast,
}
use crate::models::RnrModel;

/// A rendered view.
#[derive(Debug, Clone)]
pub struct RenderedView {
    /// `[3, rgb_res, rgb_res]` in [0, 1].
    pub rgb: Vec<f32>,
    pub rgb_res: usize,
    /// `[rays_res, rays_res]` expected planar depth, metres.
    pub depth_m: Vec<f32>,
    /// `[rays_res, rays_res]` accumulated opacity.
    pub opacity: Vec<f32>,
    pub rays_res: usize,
    /// Samples that went through the radiance MLP (at most `rays_res² × 64`; [`Sampling::Exact`] stops a ray once
    /// it is opaque).
    pub samples_evaluated: usize,
}

/// Rays per side of a render by default: RNR-Map's render resolution for the large model (its RGB is 64 px,
/// the small model's 128).
pub const DEFAULT_RAYS_RES: usize = 64;

/// Rays of a square 90°-HFOV camera (the camera RNR-Map renders with) at `camera_to_map`.
pub fn camera_rays(camera_to_map: &Pose, rays_res: usize) -> Vec<Ray> {
    let r: [[f32; 3]; 3] =
        std::array::from_fn(|i| std::array::from_fn(|j| camera_to_map[(i, j)] as f32));
    let origin: [f32; 3] = std::array::from_fn(|i| camera_to_map[(i, 3)] as f32);
    Intrinsics::square_90deg(rays_res as u32)
        .camera_rays()
        .into_iter()
        .map(|d| Ray {
            origin,
            direction: std::array::from_fn(|i| d[0] * r[i][0] + d[1] * r[i][1] + d[2] * r[i][2]),
        })
        .collect()
}

/// Renders the view of a square 90°-HFOV camera at `camera_to_map` with `rays_res × rays_res` rays (RGB at
/// `rays_res` for the large model, `2·rays_res` for the small one), exactly as RNR-Map does. Checks that the
/// map was built with the same weights.
pub fn render_view(
    model: &RnrModel,
    map: &LatentMap,
    camera_to_map: &Pose,
    rays_res: usize,
) -> Result<RenderedView> {
    render_view_with(model, map, camera_to_map, rays_res, Sampling::Exact)
}

/// [`render_view`] in `mode`: the exact render, or the fast preview ([`RenderMode::Fast`]) at the same
/// resolution.
pub fn render_view_mode(
    model: &RnrModel,
    map: &LatentMap,
    camera_to_map: &Pose,
    rays_res: usize,
    mode: RenderMode,
) -> Result<RenderedView> {
    match mode {
        RenderMode::Exact => render_view(model, map, camera_to_map, rays_res),
        RenderMode::Fast if rays_res < 4 => render_view(model, map, camera_to_map, rays_res),
        RenderMode::Fast => {
            // Exact sampling per ray: since it stops opaque rays it takes fewer samples a view on average than
            // coarse to fine ([`FAST_SAMPLING`]) and misses no thin surface (docs/performance.md#fast-previews).
            let half = rays_res.div_ceil(2);
            let v = render_view(model, map, camera_to_map, half)?;
            let rgb_res = v.rgb_res * rays_res / half;
            let up = |data: &[f32], c: usize, from: usize, to: usize| {
                crate::core::image::resize_bilinear(data, c, from, from, to, to)
            };
            Ok(RenderedView {
                rgb: up(&v.rgb, 3, v.rgb_res, rgb_res),
                rgb_res,
                depth_m: up(&v.depth_m, 1, half, rays_res),
                opacity: up(&v.opacity, 1, half, rays_res),
                rays_res,
                samples_evaluated: v.samples_evaluated,
            })
        }
    }
}

/// [`render_view`] with the samples along each ray placed by `sampling` ([`FAST_SAMPLING`]: about as many
/// samples as the exact render, which stops opaque rays; its quality is in `docs/performance.md#fast-previews`).
/// Coarse to fine, each ray's fine samples start no later than one coarse step before it enters a cell where the
/// map saw depth points between floor level and robot height (walls, furniture), so that a surface thinner than
/// the coarse step there is not stepped over.
pub fn render_view_with(
    model: &RnrModel,
    map: &LatentMap,
    camera_to_map: &Pose,
    rays_res: usize,
    sampling: Sampling,
) -> Result<RenderedView> {
    validate_rigid(camera_to_map)?;
    if rays_res == 0 || rays_res > 1024 {
        return Err(Error::Config(format!(
            "render resolution must be in 1..=1024, got {rays_res}"
        )));
    }
    if let Some(w) = &map.rnr_weights {
        if w.tensors_sha256 != model.weights.tensors_sha256 {
            return Err(Error::ModelMismatch(format!(
                "the map was built with RNR weights {} (tensors sha256 {}), but the decoder loaded {} \
                 (tensors sha256 {}): render with the weights that built the map",
                w.path.display(),
                &w.tensors_sha256[..12.min(w.tensors_sha256.len())],
                model.weights.path.display(),
                &model.weights.tensors_sha256[..12.min(model.weights.tensors_sha256.len())]
            )));
        }
    }
    if map.latent_dim != model.config.latent_dim {
        return Err(Error::ModelMismatch(format!(
            "map has {}-d codes, the decoder expects {}",
            map.latent_dim, model.config.latent_dim
        )));
    }
    let cells = map.rnr_cell_major();
    let grid = CellLatents {
        size_cells: map.grid.size_cells,
        channels: map.latent_dim,
        data: &cells,
        half_extent_m: map.grid.half_extent_m() as f32,
    };
    // Coarse to fine: a surface may lie in any cell with depth points between floor level and robot height
    // (walls, furniture), at any height; the fine samples start one coarse step before a ray enters one.
    let (spec, obstacles) = (map.grid, &map.heights.obstacle_count);
    let surface_at = |p: &[f32; 3]| {
        spec.cell_of(p[0], p[2])
            .is_some_and(|(r, q)| obstacles[r * spec.size_cells + q] > 0)
    };
    render_rays_grid(
        model,
        &grid,
        camera_to_map,
        rays_res,
        sampling,
        Some(&surface_at),
    )
}

/// Renders from a cell-major latent grid (see [`render_view`]); `hint` guides coarse-to-fine sampling
/// ([`SurfaceHint`]).
pub(crate) fn render_rays_grid(
    model: &RnrModel,
    grid: &CellLatents,
    camera_to_map: &Pose,
    rays_res: usize,
    sampling: Sampling,
    hint: Option<SurfaceHint<'_>>,
) -> Result<RenderedView> {
    let rays = camera_rays(camera_to_map, rays_res);
    let (out, samples_evaluated) = stage("render: march rays (radiance MLP)", || {
        march_rays(&model.mlp, &model.config, grid, &rays, sampling, hint)
    });
    let ch = model.mlp.feature_dim();
    // [R·R, C] → [C, R, R]
    let feats = Tensor::from_vec(out.features, (rays_res * rays_res, ch), &Device::Cpu)?
        .t()?
        .reshape((ch, rays_res, rays_res))?
        .contiguous()?;
    let rgb = stage("render: RGB head", || model.head.forward(&feats))?;
    let rgb_res = rgb.dim(1)?;
    Ok(RenderedView {
        rgb: rgb.flatten_all()?.to_vec1::<f32>()?,
        rgb_res,
        depth_m: out.depth_m,
        opacity: out.opacity,
        rays_res,
        samples_evaluated,
    })
}
