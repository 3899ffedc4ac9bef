//! Showing the way without moving the robot: views rendered along a path, the heading at its end that best
//! matches the query (coarse-to-fine orientation search), MaskCLIP-style saliency of the final view, and the
//! pictures and GIFs made of them.

use std::path::Path;

use serde::Serialize;

use crate::models::vl::{DenseFeatures, VisionLanguage};
use crate::{Error, Result};

/// Result of a heading search.
#[derive(Debug, Clone, Serialize)]
pub struct HeadingSearch {
    /// Best heading, lernr's yaw in radians, in (-π, π].
    pub yaw_rad: f64,
    pub score: f32,
    /// Every heading tried, in order, with its score.
    pub tried: Vec<(f64, f32)>,
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI + 1e-12 {
        std::f64::consts::PI
    } else {
        w
    }
}

/// Scores `coarse` evenly spaced headings, then refines `levels` times around the best: each level tries
/// the best ± half the previous spacing (12 coarse + 2 per level: 12 + 2·4 = 20 renders for 1.9° spacing,
/// against 360 for a per-degree sweep).
pub fn coarse_to_fine(
    mut score: impl FnMut(f64) -> Result<f32>,
    coarse: usize,
    levels: usize,
) -> Result<HeadingSearch> {
    if coarse == 0 {
        return Err(Error::InvalidArgument(
            "at least one coarse heading is needed".into(),
        ));
    }
    let mut tried = Vec::new();
    let step0 = std::f64::consts::TAU / coarse as f64;
    for k in 0..coarse {
        let yaw = wrap(k as f64 * step0);
        tried.push((yaw, score(yaw)?));
    }
    let mut best = best_of(&tried);
    let mut step = step0 / 2.0;
    for _ in 0..levels {
        let centre = best.0;
        for yaw in [wrap(centre - step), wrap(centre + step)] {
            let s = score(yaw)?;
            tried.push((yaw, s));
            if s > best.1 {
                best = (yaw, s);
            }
        }
        step /= 2.0;
    }
    Ok(HeadingSearch {
        yaw_rad: best.0,
        score: best.1,
        tried,
    })
}

/// Every one of `n` evenly spaced headings (the paper's per-degree search with n = 360).
pub fn full_sweep(mut score: impl FnMut(f64) -> Result<f32>, n: usize) -> Result<HeadingSearch> {
    let tried = (0..n.max(1))
        .map(|k| {
            let yaw = wrap(k as f64 * std::f64::consts::TAU / n.max(1) as f64);
            Ok((yaw, score(yaw)?))
        })
        .collect::<Result<Vec<_>>>()?;
    let best = best_of(&tried);
    Ok(HeadingSearch {
        yaw_rad: best.0,
        score: best.1,
        tried,
    })
}

fn best_of(tried: &[(f64, f32)]) -> (f64, f32) {
    tried.iter().copied().fold(
        (0.0, f32::NEG_INFINITY),
        |b, t| if t.1 > b.1 { t } else { b },
    )
}

/// How well a view shows the query in its middle: the mean cosine of the query with the dense features of
/// the central patches (the middle half of the grid in each direction).
pub fn centre_score(dense: &DenseFeatures, query: &[f32]) -> f32 {
    let (gh, gw, d) = (dense.grid_h, dense.grid_w, dense.dim);
    let (r0, r1) = (gh / 4, (gh * 3).div_ceil(4).max(gh / 4 + 1));
    let (c0, c1) = (gw / 4, (gw * 3).div_ceil(4).max(gw / 4 + 1));
    let mut sum = 0.0;
    let mut n = 0;
    for r in r0..r1 {
        for c in c0..c1 {
            let f = &dense.data[(r * gw + c) * d..(r * gw + c + 1) * d];
            sum += f.iter().zip(query).map(|(a, b)| a * b).sum::<f32>();
            n += 1;
        }
    }
    sum / n.max(1) as f32
}

/// MaskCLIP-style saliency per patch: the softmax probability of the query against the negatives at the
/// model's logit scale, `[grid_h · grid_w]` row-major.
pub fn saliency(
    dense: &DenseFeatures,
    query: &[f32],
    negatives: &[Vec<f32>],
    logit_scale: f32,
) -> Vec<f32> {
    let d = dense.dim;
    dense
        .data
        .chunks_exact(d)
        .map(|f| {
            let dot = |e: &[f32]| f.iter().zip(e).map(|(a, b)| a * b).sum::<f32>();
            let sims: Vec<f32> = std::iter::once(dot(query))
                .chain(negatives.iter().map(|n| dot(n)))
                .collect();
            crate::query::joint_score(&sims, logit_scale)
        })
        .collect()
}

/// Bilinear upsampling of a `[gh, gw]` grid to `[h, w]` (patch centres at their pixel centres).
pub fn upsample_grid(grid: &[f32], gh: usize, gw: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0f32; h * w];
    for y in 0..h {
        let fy = ((y as f32 + 0.5) * gh as f32 / h as f32 - 0.5).clamp(0.0, (gh - 1) as f32);
        let (y0, ty) = (fy.floor() as usize, fy - fy.floor());
        let y1 = (y0 + 1).min(gh - 1);
        for x in 0..w {
            let fx = ((x as f32 + 0.5) * gw as f32 / w as f32 - 0.5).clamp(0.0, (gw - 1) as f32);
            let (x0, tx) = (fx.floor() as usize, fx - fx.floor());
            let x1 = (x0 + 1).min(gw - 1);
            let top = grid[y0 * gw + x0] * (1.0 - tx) + grid[y0 * gw + x1] * tx;
            let bottom = grid[y1 * gw + x0] * (1.0 - tx) + grid[y1 * gw + x1] * tx;
            out[y * w + x] = top * (1.0 - ty) + bottom * ty;
        }
    }
    out
}

/// The view with the saliency overlaid (viridis, opacity growing with saliency), scaled to `out_px`, next to
/// the plain view.
pub fn saliency_picture(
    rgb: &[f32],
    res: usize,
    saliency_grid: &[f32],
    gh: usize,
    gw: usize,
    out_px: u32,
) -> image::RgbImage {
    let view = crate::imageops::rgb_to_image(rgb, res, res);
    let view =
        image::imageops::resize(&view, out_px, out_px, image::imageops::FilterType::Triangle);
    let n = out_px as usize;
    let up = upsample_grid(saliency_grid, gh, gw, n, n);
    let mut overlay = view.clone();
    for (i, p) in overlay.pixels_mut().enumerate() {
        let s = up[i].clamp(0.0, 1.0);
        let c = crate::viz::colormap(s);
        let a = 0.25 + 0.5 * s;
        for k in 0..3 {
            p[k] = (p[k] as f32 * (1.0 - a) + c[k] as f32 * a).round() as u8;
        }
    }
    let mut out = image::RgbImage::from_pixel(2 * out_px + 8, out_px, image::Rgb([255, 255, 255]));
    image::imageops::overlay(&mut out, &view, 0, 0);
    image::imageops::overlay(&mut out, &overlay, out_px as i64 + 8, 0);
    out
}

/// One frame of a path preview: the rendered view (scaled to the top-down picture's height, at least
/// 192 px) beside the top-down picture, with a caption.
pub fn preview_frame(
    view: &image::RgbImage,
    topdown: &image::RgbImage,
    caption: &str,
) -> image::RgbImage {
    let h = topdown.height().max(192);
    let v = image::imageops::resize(view, h, h, image::imageops::FilterType::Triangle);
    let td = if topdown.height() == h {
        topdown.clone()
    } else {
        let w = (topdown.width() as f64 * h as f64 / topdown.height().max(1) as f64).round() as u32;
        image::imageops::resize(topdown, w.max(1), h, image::imageops::FilterType::Nearest)
    };
    let header = 18;
    let mut out =
        image::RgbImage::from_pixel(h + 8 + td.width(), h + header, image::Rgb([255, 255, 255]));
    image::imageops::overlay(&mut out, &v, 0, header as i64);
    image::imageops::overlay(&mut out, &td, h as i64 + 8, header as i64);
    crate::viz::draw_text(&mut out, 2, 3, caption, 2, [0, 0, 0]);
    out
}

/// Writes frames as a looping animated GIF, `delay_ms` per frame.
pub fn write_gif(frames: &[image::RgbImage], path: &Path, delay_ms: u32) -> Result<()> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    let gif_err = |e: image::ImageError| {
        Error::InvalidArgument(format!("{}: cannot encode GIF: {e}", path.display()))
    };
    enc.set_repeat(Repeat::Infinite).map_err(gif_err)?;
    for f in frames {
        let rgba = image::DynamicImage::ImageRgb8(f.clone()).to_rgba8();
        let frame =
            image::Frame::from_parts(rgba, 0, 0, image::Delay::from_numer_denom_ms(delay_ms, 1));
        enc.encode_frame(frame).map_err(gif_err)?;
    }
    Ok(())
}

/// Dense features of RGB views `[3, res, res]` through `vl`.
pub fn dense_of(vl: &dyn VisionLanguage, rgb: &[f32], res: usize) -> Result<DenseFeatures> {
    Ok(vl.dense_frames(&[rgb], res, res)?.remove(0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coarse_to_fine_finds_a_smooth_peak() {
        let target = 1.234f64;
        let score = |yaw: f64| Ok((yaw - target).cos() as f32);
        let s = coarse_to_fine(score, 12, 5).unwrap();
        assert_eq!(s.tried.len(), 12 + 10);
        assert!((s.yaw_rad - target).abs() < 0.02, "{}", s.yaw_rad);
        let full = full_sweep(score, 360).unwrap();
        assert!((full.yaw_rad - s.yaw_rad).abs() < 0.02);
    }

    #[test]
    fn upsampling_keeps_constant_grids_and_corners() {
        let up = upsample_grid(&[1.0, 1.0, 1.0, 1.0], 2, 2, 8, 8);
        assert!(up.iter().all(|v| (v - 1.0).abs() < 1e-6));
        let up = upsample_grid(&[0.0, 1.0, 0.0, 1.0], 2, 2, 4, 4);
        assert_eq!(up[0], 0.0);
        assert_eq!(up[3], 1.0);
    }

    #[test]
    fn centre_score_reads_the_middle_patches() {
        // 4 × 4 grid, 2-d features: centre patches (1..3, 1..3) along +x, others along +y.
        let mut data = Vec::new();
        for r in 0..4 {
            for c in 0..4 {
                let centre = (1..3).contains(&r) && (1..3).contains(&c);
                data.extend_from_slice(if centre { &[1.0, 0.0] } else { &[0.0, 1.0] });
            }
        }
        let dense = DenseFeatures {
            grid_h: 4,
            grid_w: 4,
            dim: 2,
            data,
        };
        assert_eq!(centre_score(&dense, &[1.0, 0.0]), 1.0);
        assert_eq!(centre_score(&dense, &[0.0, 1.0]), 0.0);
    }
}

/// Settings of a path preview.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct GoConfig {
    /// Distance between rendered views along the path, metres.
    pub step_m: f64,
    /// Rays per side of each render (64: the large model's training resolution).
    pub render_res: usize,
    /// Coarse headings of the orientation search.
    pub coarse_headings: usize,
    /// Refinement levels of the orientation search.
    pub refine_levels: usize,
    pub occupancy: crate::nav::OccupancyConfig,
    /// Render the views along the path (off: only the orientation search and the final view).
    pub render_path: bool,
}

impl Default for GoConfig {
    fn default() -> Self {
        GoConfig {
            step_m: 0.25,
            render_res: 64,
            coarse_headings: 12,
            refine_levels: 4,
            occupancy: crate::nav::OccupancyConfig::default(),
            render_path: true,
        }
    }
}

/// Where the time of one leg went, seconds.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct GoTimings {
    pub planning_s: f64,
    pub path_renders_s: f64,
    pub orientation_s: f64,
    pub saliency_s: f64,
}

/// One leg of a preview: a path to a goal, its rendered views, the best final heading and the saliency.
#[derive(Debug, Clone, Serialize)]
pub struct GoLeg {
    pub query: String,
    pub path: crate::nav::PlannedPath,
    /// `camera_to_map` poses of the rendered views (row-major 4 × 4), the last one turned to `heading`.
    pub poses_map: Vec<[f64; 16]>,
    #[serde(skip)]
    pub views: Vec<Vec<f32>>,
    /// Side of the rendered RGB views, pixels.
    pub view_res: usize,
    pub heading: HeadingSearch,
    /// The final view, facing `heading`.
    #[serde(skip)]
    pub final_view: Vec<f32>,
    /// Per-patch saliency of the final view (`[grid_h · grid_w]`).
    pub saliency: Vec<f32>,
    pub saliency_grid: (usize, usize),
    pub timings: GoTimings,
}

/// Plans from `start_m` to `goal_cell`, renders the views along the path, searches the final heading for
/// `query_embedding` and computes the final view's saliency against `negatives`.
#[allow(clippy::too_many_arguments)]
pub fn go_to(
    model: &crate::models::RnrModel,
    map: &crate::map::LatentMap,
    occupancy: &crate::nav::Occupancy,
    vl: &dyn VisionLanguage,
    query: &str,
    query_embedding: &[f32],
    negatives: &[Vec<f32>],
    start_m: (f64, f64),
    goal_cell: (usize, usize),
    cfg: &GoConfig,
) -> Result<GoLeg> {
    use crate::geometry::pose::{pose_to_row_major, yaw_pose};
    use crate::render::render_view;
    let mut timings = GoTimings::default();
    let t = std::time::Instant::now();
    let path = crate::nav::plan_path(map, occupancy, start_m, goal_cell)?;
    let mut poses = crate::nav::poses_along(&path.points_m, cfg.step_m);
    timings.planning_s = t.elapsed().as_secs_f64();

    let t = std::time::Instant::now();
    let mut views = Vec::with_capacity(poses.len());
    let mut view_res = 0;
    for p in poses.iter().filter(|_| cfg.render_path) {
        let v = render_view(model, map, p, cfg.render_res)?;
        view_res = v.rgb_res;
        views.push(v.rgb);
    }
    timings.path_renders_s = t.elapsed().as_secs_f64();

    // Orientation search at the end of the path.
    let t = std::time::Instant::now();
    let (ex, ez) = *path.points_m.last().unwrap_or(&start_m);
    let heading = coarse_to_fine(
        |yaw| {
            let v = render_view(model, map, &yaw_pose(ex, 0.0, ez, yaw), cfg.render_res)?;
            Ok(centre_score(
                &dense_of(vl, &v.rgb, v.rgb_res)?,
                query_embedding,
            ))
        },
        cfg.coarse_headings,
        cfg.refine_levels,
    )?;
    let final_pose = yaw_pose(ex, 0.0, ez, heading.yaw_rad);
    let final_view = render_view(model, map, &final_pose, cfg.render_res)?;
    timings.orientation_s = t.elapsed().as_secs_f64();

    let t = std::time::Instant::now();
    let dense = dense_of(vl, &final_view.rgb, final_view.rgb_res)?;
    let sal = saliency(&dense, query_embedding, negatives, vl.logit_scale());
    timings.saliency_s = t.elapsed().as_secs_f64();
    poses.push(final_pose);
    views.push(final_view.rgb.clone());
    Ok(GoLeg {
        query: query.to_string(),
        path,
        poses_map: poses.iter().map(pose_to_row_major).collect(),
        views,
        view_res: view_res.max(final_view.rgb_res),
        heading,
        final_view: final_view.rgb,
        saliency: sal,
        saliency_grid: (dense.grid_h, dense.grid_w),
        timings,
    })
}
