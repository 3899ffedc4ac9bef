//! Showing the way without moving the robot: views rendered along a path, the heading at its end that best
//! matches the query (coarse-to-fine orientation search), MaskCLIP-style saliency of the final view, and the
//! pictures and GIFs made of them.

use std::path::Path;

use serde::Serialize;

use crate::vl::{DenseFeatures, VisionLanguage};
use crate::{Error, Result};

/// Camera pitches tried at the best heading with [`GoConfig::search_pitch`], degrees (negative: looking down).
/// Low furniture (beds, toilets, tables) lies below the horizon of a level camera at 1.25 m, seen from the
/// 0.5–1 m standoff.
pub const FINAL_PITCHES_DEG: [f64; 3] = [0.0, -20.0, -40.0];

/// Default width of the heading window, degrees, centred on the bearing of the object found near the goal
/// ([`crate::planning::ObjectEstimate`]) from the path's end: 0, face it (renders only make the final view).
/// Measured with `lernr eval --previews` on validation apartments 8000–8001 when the robot still faced the goal
/// cell: facing it saw the target in 3 of 8 previews, a render search over a 60° window in 1 of 8 (and over
/// 120° in 1 of 7 on 7000–7001) — the household model on the blurry RNR renders cannot steer the heading, the
/// map (codes fused from real frames, obstacle cells) can. 360 gives the paper's full-turn search.
pub const DEFAULT_HEADING_WINDOW_DEG: f64 = 0.0;

pub use crate::core::geometry::pose::look_pose;

/// Result of a heading search.
#[derive(Debug, Clone, Serialize)]
pub struct HeadingSearch {
    /// Best heading, lernr's yaw in radians, in (-π, π].
    pub yaw_rad: f64,
    /// Camera pitch of the final view, radians (0 level, negative looking down): down at the object's aim
    /// height ([`crate::planning::ObjectEstimate::pitch_from`]), or with [`GoConfig::search_pitch`] the best of that
    /// and [`FINAL_PITCHES_DEG`] at the best heading.
    pub pitch_rad: f64,
    /// Renders spent on the pitch (after the headings in `tried`).
    pub pitches_tried: usize,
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
    score: impl FnMut(f64) -> Result<f32>,
    coarse: usize,
    levels: usize,
) -> Result<HeadingSearch> {
    coarse_to_fine_within(score, 0.0, std::f64::consts::TAU, coarse, levels)
}

/// [`coarse_to_fine`] over the window of `width_rad` centred on `centre_rad` (a full turn when `width_rad`
/// ≥ 2π): `coarse` headings at the centres of equal parts of the window, then `levels` refinements.
pub fn coarse_to_fine_within(
    mut score: impl FnMut(f64) -> Result<f32>,
    centre_rad: f64,
    width_rad: f64,
    coarse: usize,
    levels: usize,
) -> Result<HeadingSearch> {
    if coarse == 0 {
        return Err(Error::Config(
            "at least one coarse heading is needed".into(),
        ));
    }
    if !(width_rad.is_finite() && width_rad > 0.0) {
        return Err(Error::Config(format!(
            "the heading window must be a positive angle, got {width_rad} rad"
        )));
    }
    let full = width_rad >= std::f64::consts::TAU - 1e-9;
    let step0 = width_rad.min(std::f64::consts::TAU) / coarse as f64;
    let first = if full {
        0.0
    } else {
        centre_rad - width_rad / 2.0 + step0 / 2.0
    };
    let mut tried = Vec::new();
    for k in 0..coarse {
        let yaw = wrap(first + k as f64 * step0);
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
        pitch_rad: 0.0,
        pitches_tried: 0,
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
        pitch_rad: 0.0,
        pitches_tried: 0,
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

/// How much the query stands out in the very middle of a view: the mean [`saliency`] of the central quarter
/// of the grid in each direction (at least one patch; 2 × 2 of the household model's 8 × 8), so that the
/// score peaks when the object is straight ahead and discounts views that look like floor or wall.
pub fn centre_saliency(
    dense: &DenseFeatures,
    query: &[f32],
    negatives: &[Vec<f32>],
    logit_scale: f32,
) -> f32 {
    let sal = saliency(dense, query, negatives, logit_scale);
    let (gh, gw) = (dense.grid_h, dense.grid_w);
    let span = |n: usize| {
        let k = n.div_ceil(4).max(1);
        let lo = (n - k) / 2;
        lo..lo + k
    };
    let (mut sum, mut n) = (0.0, 0);
    for r in span(gh) {
        for c in span(gw) {
            sum += sal[r * gw + c];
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
    let view = crate::core::image::rgb_to_image(rgb, res, res);
    let view =
        image::imageops::resize(&view, out_px, out_px, image::imageops::FilterType::Triangle);
    let n = out_px as usize;
    let up = upsample_grid(saliency_grid, gh, gw, n, n);
    let mut overlay = view.clone();
    for (i, p) in overlay.pixels_mut().enumerate() {
        let s = up[i].clamp(0.0, 1.0);
        let c = crate::core::draw::colormap(s);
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
    crate::core::draw::draw_text(&mut out, 2, 3, caption, 2, [0, 0, 0]);
    out
}

/// Writes frames as a looping animated GIF, `delay_ms` per frame.
pub fn write_gif(frames: &[image::RgbImage], path: &Path, delay_ms: u32) -> Result<()> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    let gif_err = |e: image::ImageError| Error::Image {
        path: path.into(),
        msg: format!("cannot encode GIF: {e}"),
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
    fn windowed_search_stays_in_its_window() {
        // Two peaks: the global one at 2.5 rad, a local one at 0.3 rad; the window ±60° around 0 finds the
        // local one, with 4 coarse headings (at ±15°, ±45°) and 4 refinements.
        let score = |yaw: f64| {
            Ok((2.0 * (-(wrap(yaw - 2.5)).powi(2) * 8.0).exp()
                + (-(wrap(yaw - 0.3)).powi(2) * 8.0).exp()) as f32)
        };
        let s = coarse_to_fine_within(score, 0.0, 120f64.to_radians(), 4, 4).unwrap();
        assert_eq!(s.tried.len(), 4 + 8);
        assert!((s.tried[0].0 + 45f64.to_radians()).abs() < 1e-9);
        assert!((s.yaw_rad - 0.3).abs() < 0.04, "{}", s.yaw_rad);
        let full = coarse_to_fine_within(score, 0.0, std::f64::consts::TAU, 12, 5).unwrap();
        assert!((full.yaw_rad - 2.5).abs() < 0.04, "{}", full.yaw_rad);
        assert!(coarse_to_fine_within(score, 0.0, 0.0, 4, 1).is_err());
    }

    #[test]
    fn look_pose_pitches_the_viewing_direction() {
        // Yaw 0 looks along -z; 30° down tilts the -z axis towards -y.
        let p = look_pose(1.0, 2.0, 3.0, 0.0, -30f64.to_radians());
        let forward = -p.fixed_view::<3, 1>(0, 2).into_owned();
        assert!((forward.y + 0.5).abs() < 1e-9 && (forward.z + 0.75f64.sqrt()).abs() < 1e-9);
        assert_eq!(p[(0, 3)], 1.0);
        assert!((crate::core::geometry::pose::yaw_of(&p)).abs() < 1e-9);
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
    fn centre_saliency_reads_the_middle_patches() {
        // 8 × 8 grid, 2-d features: the central 2 × 2 patches (3..5) along +x, the others along +y.
        let mut data = Vec::new();
        for r in 0..8 {
            for c in 0..8 {
                let centre = (3..5).contains(&r) && (3..5).contains(&c);
                data.extend_from_slice(if centre { &[1.0, 0.0] } else { &[0.0, 1.0] });
            }
        }
        let dense = DenseFeatures {
            grid_h: 8,
            grid_w: 8,
            dim: 2,
            data,
        };
        // softmax(20 · [1, 0])₀ = 1 / (1 + e^-20) in the centre, whatever the rest shows.
        let want = 1.0 / (1.0 + (-20.0f32).exp());
        let x = centre_saliency(&dense, &[1.0, 0.0], &[vec![0.0, 1.0]], 20.0);
        assert!((x - want).abs() < 1e-6, "{x}");
        let y = centre_saliency(&dense, &[0.0, 1.0], &[vec![1.0, 0.0]], 20.0);
        assert!(y < 1e-6, "{y}");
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
    /// Width of the heading window around the bearing of the object near the goal (with
    /// [`GoConfig::view_planning`]: the planned heading), degrees (360: a full turn; 0: face it without a
    /// search); the coarse headings are spread over it in proportion
    /// (`coarse_headings · width / 360`, at least 3). A full turn is searched when the path ends on it.
    pub heading_window_deg: f64,
    /// Also try the pitches [`FINAL_PITCHES_DEG`] at the chosen heading and keep the view whose centre
    /// matches the query best (off: look down at the object's aim height, [`crate::planning::ObjectEstimate`]).
    pub search_pitch: bool,
    pub occupancy: crate::planning::OccupancyConfig,
    /// Plan the path's end and the final view on the map ([`crate::planning::ViewPlanner`]): end where the object
    /// is predicted to fill the middle of the view, and face the heading and pitch that predict it best (where
    /// the map predicts any of it there; off: the nearest end by distance alone, facing the object's centre and
    /// looking at its aim height).
    pub view_planning: bool,
    /// Render the views along the path (off: only the orientation search and the final view).
    pub render_path: bool,
}

impl Default for GoConfig {
    fn default() -> Self {
        GoConfig {
            step_m: 0.25,
            render_res: crate::map::render::DEFAULT_RAYS_RES,
            coarse_headings: 12,
            refine_levels: 4,
            heading_window_deg: DEFAULT_HEADING_WINDOW_DEG,
            search_pitch: false,
            occupancy: crate::planning::OccupancyConfig::default(),
            view_planning: true,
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
    pub path: crate::planning::PlannedPath,
    /// The object the final view looks at.
    pub object: crate::planning::ObjectEstimate,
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

/// Plans from `start_m` to `goal_cell`, renders the views along the path, turns the final view to the object
/// there ([`crate::planning::ObjectEstimate`] from the map and the query's per-cell `scores`; empty: unweighted) —
/// to the heading and pitch planned on the map with [`GoConfig::view_planning`] —, searches the heading and
/// pitch around it for `query_embedding` as `cfg` says, and computes the final view's saliency against
/// `negatives`.
#[allow(clippy::too_many_arguments)]
pub fn go_to(
    model: &crate::models::RnrModel,
    map: &crate::map::LatentMap,
    occupancy: &crate::planning::Occupancy,
    vl: &dyn VisionLanguage,
    query: &str,
    query_embedding: &[f32],
    negatives: &[Vec<f32>],
    scores: &[f32],
    start_m: (f64, f64),
    goal_cell: (usize, usize),
    cfg: &GoConfig,
) -> Result<GoLeg> {
    use crate::core::geometry::pose::pose_to_row_major;
    use crate::map::render::{render_view, RenderedView};
    if !(cfg.heading_window_deg.is_finite() && cfg.heading_window_deg >= 0.0) {
        return Err(Error::Config(format!(
            "the heading window must be 0 (face the object) or a positive number of degrees, got {}",
            cfg.heading_window_deg
        )));
    }
    let mut timings = GoTimings::default();
    let t = std::time::Instant::now();
    let object = crate::planning::ObjectEstimate::locate(map, occupancy, scores, goal_cell);
    let path = crate::planning::plan_path(
        map,
        occupancy,
        start_m,
        goal_cell,
        &object,
        cfg.view_planning,
    )?;
    let mut poses = crate::planning::poses_along(&path.points_m, cfg.step_m);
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

    // Orientation search at the end of the path: headings in a window around the object's bearing, looking
    // down at it, then (optionally) the fixed pitches at the best heading.
    let t = std::time::Instant::now();
    let (ex, ez) = *path.points_m.last().unwrap_or(&start_m);
    let (gx, gz) = object.centre_m;
    let (dx, dz) = (gx - ex, gz - ez);
    let planned = path.end_view;
    let mut aim_pitch = object.pitch_from(dx.hypot(dz), map.height_config.camera_height_m);
    let (mut bearing, width) = if dx.hypot(dz) > 1e-6 {
        ((-dx).atan2(-dz), cfg.heading_window_deg.to_radians())
    } else {
        (0.0, std::f64::consts::TAU)
    };
    if cfg.view_planning && planned.coverage > 0.0 {
        (bearing, aim_pitch) = (planned.yaw_rad, planned.pitch_rad);
    }
    let coarse = if width >= std::f64::consts::TAU - 1e-9 {
        cfg.coarse_headings
    } else {
        ((cfg.coarse_headings as f64 * width / std::f64::consts::TAU).round() as usize).max(3)
    };
    // Every view scored, with its render and dense features: the best becomes the final view (no re-render).
    let view_score =
        |pose: &crate::core::geometry::Pose| -> Result<(f32, RenderedView, DenseFeatures)> {
            let v = render_view(model, map, pose, cfg.render_res)?;
            let dense = dense_of(vl, &v.rgb, v.rgb_res)?;
            let s = centre_saliency(&dense, query_embedding, negatives, vl.logit_scale());
            Ok((s, v, dense))
        };
    let mut level_views: Vec<(f64, RenderedView, DenseFeatures)> = Vec::new();
    let mut score_heading = |yaw: f64| -> Result<f32> {
        let (s, v, dense) = view_score(&look_pose(ex, 0.0, ez, yaw, aim_pitch))?;
        level_views.push((yaw, v, dense));
        Ok(s)
    };
    let mut heading = if width == 0.0 {
        // Face the object: one render, for the score.
        let s = score_heading(bearing)?;
        HeadingSearch {
            yaw_rad: bearing,
            pitch_rad: aim_pitch,
            pitches_tried: 0,
            score: s,
            tried: vec![(bearing, s)],
        }
    } else {
        HeadingSearch {
            pitch_rad: aim_pitch,
            ..coarse_to_fine_within(
                &mut score_heading,
                bearing,
                width,
                coarse,
                cfg.refine_levels,
            )?
        }
    };
    let mut final_pose = look_pose(ex, 0.0, ez, heading.yaw_rad, aim_pitch);
    let (mut final_view, mut final_dense) = match level_views
        .into_iter()
        .find(|(yaw, _, _)| *yaw == heading.yaw_rad)
    {
        Some((_, v, dense)) => (v, dense),
        None => {
            let v = render_view(model, map, &final_pose, cfg.render_res)?;
            let dense = dense_of(vl, &v.rgb, v.rgb_res)?;
            (v, dense)
        }
    };
    if cfg.search_pitch {
        for pitch_deg in FINAL_PITCHES_DEG {
            let pose = look_pose(ex, 0.0, ez, heading.yaw_rad, pitch_deg.to_radians());
            let (s, v, dense) = view_score(&pose)?;
            heading.pitches_tried += 1;
            if s > heading.score {
                heading.score = s;
                heading.pitch_rad = pitch_deg.to_radians();
                final_pose = pose;
                final_view = v;
                final_dense = dense;
            }
        }
    }
    timings.orientation_s = t.elapsed().as_secs_f64();

    let t = std::time::Instant::now();
    let sal = saliency(&final_dense, query_embedding, negatives, vl.logit_scale());
    timings.saliency_s = t.elapsed().as_secs_f64();
    poses.push(final_pose);
    views.push(final_view.rgb.clone());
    Ok(GoLeg {
        query: query.to_string(),
        path,
        object,
        poses_map: poses.iter().map(pose_to_row_major).collect(),
        views,
        view_res: view_res.max(final_view.rgb_res),
        heading,
        final_view: final_view.rgb,
        saliency: sal,
        saliency_grid: (final_dense.grid_h, final_dense.grid_w),
        timings,
    })
}

/// What [`go`] found and planned: one leg per candidate of a single item, or one per item, chained.
#[derive(Debug, Clone)]
pub struct GoPlan {
    /// The items searched, in order ("chair, couch" → two).
    pub items: Vec<String>,
    /// Where the first leg starts, map frame (x, z) metres.
    pub start_m: (f64, f64),
    /// The occupancy every leg was planned on.
    pub occupancy: crate::planning::Occupancy,
    /// Each leg with the goal it went to.
    pub legs: Vec<(crate::query::Goal, GoLeg)>,
}

/// `lernr go` as a pipeline: searches `query` (comma-separated items visited one after another) on `map`
/// from `start_m` ([`crate::planning::start_position_m`]) and plans a leg to each goal with [`go_to`] — to each
/// of the first `candidates` goals of a single item (ambiguous queries), or to the best goal of every item,
/// each leg starting where the last one ended. `query_cfg` scores the cells and gives the negatives of the
/// saliency ([`crate::query::QueryConfig::for_model`]; its `max_candidates` is set from `candidates`).
/// `progress(done, total)` is called after each leg.
#[allow(clippy::too_many_arguments)]
pub fn go(
    model: &crate::models::RnrModel,
    map: &crate::map::LatentMap,
    vl: &dyn VisionLanguage,
    query: &str,
    start_m: (f64, f64),
    candidates: usize,
    query_cfg: &crate::query::QueryConfig,
    cfg: &GoConfig,
    progress: &dyn Fn(usize, usize),
) -> Result<GoPlan> {
    let items = crate::core::text::split_list(query);
    if items.is_empty() {
        return Err(Error::Input("the query is empty".into()));
    }
    if items.len() > 1 && candidates > 1 {
        return Err(Error::Config(format!(
            "--candidates applies to a single item; \"{query}\" has {}",
            items.len()
        )));
    }
    let query_cfg = crate::query::QueryConfig {
        max_candidates: candidates.max(1),
        ..query_cfg.clone()
    };
    let searcher = crate::query::Searcher::new(vl, query_cfg.clone())?;
    let negative_refs: Vec<&str> = query_cfg.negatives.iter().map(String::as_str).collect();
    let negative_embeddings = vl.embed_texts(&negative_refs)?;
    let occupancy = crate::planning::Occupancy::from_map(map, cfg.occupancy);
    let total = if items.len() == 1 {
        candidates.max(1)
    } else {
        items.len()
    };
    let mut legs = Vec::new();
    let mut from_m = start_m;
    for item in &items {
        let result = searcher.search_text(map, item, from_m)?;
        if result.candidates.is_empty() {
            return Err(Error::Input(format!(
                "nothing on the map matches \"{item}\" (no observed cell)"
            )));
        }
        let embedding = vl.embed_texts(&[item.as_str()])?.remove(0);
        let targets: Vec<_> = if items.len() == 1 {
            result.candidates.clone()
        } else {
            result.candidates[..1].to_vec()
        };
        for (k, goal) in targets.iter().enumerate() {
            let leg = go_to(
                model,
                map,
                &occupancy,
                vl,
                item,
                &embedding,
                &negative_embeddings,
                &result.scores,
                from_m,
                goal.cell,
                cfg,
            )
            .map_err(|e| e.context(format!("planning to \"{item}\" candidate {}", k + 1)))?;
            if items.len() > 1 {
                from_m = *leg.path.points_m.last().unwrap_or(&from_m);
            }
            legs.push((goal.clone(), leg));
            progress(legs.len(), total.max(legs.len()));
        }
    }
    Ok(GoPlan {
        items,
        start_m,
        occupancy,
        legs,
    })
}

impl GoPlan {
    /// The top-down picture of the occupancy with every leg's path and object.
    pub fn topdown(&self) -> image::RgbImage {
        let marks: Vec<_> = self
            .legs
            .iter()
            .map(|(_, leg)| (&leg.path, Some(&leg.object)))
            .collect();
        crate::planning::occupancy_picture(&self.occupancy, &marks, None, 6)
    }

    /// Where leg `i`'s files go, relative to the output folder: the folder itself for a single leg, else
    /// `candidate-K` (candidates of one item) or `leg-K` (items).
    pub fn leg_folder(&self, i: usize) -> Option<String> {
        if self.legs.len() == 1 {
            None
        } else if self.items.len() == 1 {
            Some(format!("candidate-{}", i + 1))
        } else {
            Some(format!("leg-{}", i + 1))
        }
    }

    /// Leg `i`'s rendered views as pictures (RGB), and as the frames of its GIF: each view beside the top-down
    /// picture with the robot's cell, captioned with the distance walked (`step_m` apart) or "facing it".
    pub fn leg_frames(
        &self,
        map: &crate::map::LatentMap,
        i: usize,
        step_m: f64,
    ) -> (Vec<image::RgbImage>, Vec<image::RgbImage>) {
        let leg = &self.legs[i].1;
        let (mut views, mut frames) = (Vec::new(), Vec::new());
        for (k, view) in leg.views.iter().enumerate() {
            let p = leg.poses_map[k];
            let robot = map.grid.cell_of(p[3] as f32, p[11] as f32);
            let td = crate::planning::occupancy_picture(
                &self.occupancy,
                &[(&leg.path, Some(&leg.object))],
                robot,
                6,
            );
            let img = crate::core::image::rgb_to_image(view, leg.view_res, leg.view_res);
            let caption = if k + 1 == leg.views.len() {
                format!("{}: facing it", leg.query)
            } else {
                format!(
                    "{}: {:.1} of {:.1} m",
                    leg.query,
                    (k as f64 * step_m).min(leg.path.length_m),
                    leg.path.length_m
                )
            };
            frames.push(preview_frame(&img, &td, &caption));
            views.push(img);
        }
        (views, frames)
    }

    /// Leg `i`'s final view with its saliency overlaid, `out_px` wide.
    pub fn leg_saliency_picture(&self, i: usize, out_px: u32) -> image::RgbImage {
        let leg = &self.legs[i].1;
        let (gh, gw) = leg.saliency_grid;
        saliency_picture(&leg.final_view, leg.view_res, &leg.saliency, gh, gw, out_px)
    }
}
