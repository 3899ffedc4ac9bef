//! One leg of a preview: a path to a goal, its views, the final heading and the saliency.

use serde::Serialize;

#[allow(unused_imports)]
use super::*;
use crate::vl::{DenseFeatures, VisionLanguage};
use crate::{Error, Result};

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
    /// Also try the pitches `FINAL_PITCHES_DEG` at the chosen heading and keep the view whose centre
    /// matches the query best (off: look down at the object's aim height, [`crate::planning::ObjectEstimate`]).
    pub search_pitch: bool,
    pub occupancy: crate::planning::OccupancyConfig,
    /// Plan the path's end and the final view on the map (`crate::planning::ViewPlanner`): end where the object
    /// is predicted to fill the middle of the view, and face the heading and pitch that predict it best (where
    /// the map predicts any of it there; off: the nearest end by distance alone, facing the object's centre and
    /// looking at its aim height).
    pub view_planning: bool,
    /// Render the views along the path (off: only the orientation search and the final view).
    pub render_path: bool,
    /// How the views are rendered: exactly, or as fast previews (`lernr go --fast-render`,
    /// [`crate::map::render::RenderMode::Fast`]).
    pub render: crate::map::render::RenderMode,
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
            render: crate::map::render::RenderMode::Exact,
        }
    }
}

/// What a leg is doing, as its progress callback is told: rendering the views along the path (done of total)…
pub const PATH_STAGE: &str = "rendering the path";
/// … then turning toward the object at its end (renders so far of about how many the search takes).
pub const TURNING_STAGE: &str = "turning toward it";

/// How far [`go`] has got, as its progress callback is told.
#[derive(Debug, Clone, Copy)]
pub struct GoProgress {
    /// The leg being planned, 1-based.
    pub leg: usize,
    /// Legs in all (candidates of one item, or items).
    pub legs: usize,
    /// [`PATH_STAGE`], [`TURNING_STAGE`], or "done" after the leg.
    pub stage: &'static str,
    /// Renders done in this stage.
    pub done: usize,
    /// Renders this stage takes (for [`TURNING_STAGE`], an estimate).
    pub total: usize,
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
pub(crate) fn go_to(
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
    progress: &dyn Fn(&'static str, usize, usize),
) -> Result<GoLeg> {
    use crate::core::geometry::pose::pose_to_row_major;
    use crate::core::profile::stage;
    use crate::map::render::{render_view_mode, RenderedView};
    if !(cfg.heading_window_deg.is_finite() && cfg.heading_window_deg >= 0.0) {
        return Err(Error::Config(format!(
            "the heading window must be 0 (face the object) or a positive number of degrees, got {}",
            cfg.heading_window_deg
        )));
    }
    let mut timings = GoTimings::default();
    let t = std::time::Instant::now();
    let planning = crate::core::profile::StageGuard::new("go: object estimate and path");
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
    drop(planning);
    timings.planning_s = t.elapsed().as_secs_f64();

    let t = std::time::Instant::now();
    let (mut views, view_res) = stage("go: render the path", || {
        render_path(model, map, &poses, cfg, progress)
    })?;
    timings.path_renders_s = t.elapsed().as_secs_f64();

    // Orientation search at the end of the path: headings in a window around the object's bearing, looking
    // down at it, then (optionally) the fixed pitches at the best heading.
    let t = std::time::Instant::now();
    let turning = crate::core::profile::StageGuard::new("go: orientation search");
    let SearchWindow {
        eye_m: (ex, ez),
        bearing,
        width,
        coarse,
        aim_pitch,
    } = search_window(map, &path, &object, start_m, cfg);
    // Every view scored, with its render and dense features: the best becomes the final view (no re-render).
    let view_score =
        |pose: &crate::core::geometry::Pose| -> Result<(f32, RenderedView, DenseFeatures)> {
            let v = render_view_mode(model, map, pose, cfg.render_res, cfg.render)?;
            let dense = stage("go: VL model on the renders", || {
                dense_of(vl, &v.rgb, v.rgb_res)
            })?;
            let s = centre_saliency(&dense, query_embedding, negatives, vl.logit_scale());
            Ok((s, v, dense))
        };
    let mut level_views: Vec<(f64, RenderedView, DenseFeatures)> = Vec::new();
    // About how many renders the search takes (the coarse headings, two per refinement level).
    let expected = coarse + 2 * cfg.refine_levels;
    let mut tried = 0;
    let mut score_heading = |yaw: f64| -> Result<f32> {
        let (s, v, dense) = view_score(&look_pose(ex, 0.0, ez, yaw, aim_pitch))?;
        level_views.push((yaw, v, dense));
        tried += 1;
        progress(TURNING_STAGE, tried, expected.max(tried));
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
            let v = render_view_mode(model, map, &final_pose, cfg.render_res, cfg.render)?;
            let dense = stage("go: VL model on the renders", || {
                dense_of(vl, &v.rgb, v.rgb_res)
            })?;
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
    drop(turning);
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

/// The views along a path (none unless [`GoConfig::render_path`]) and their side in pixels.
fn render_path(
    model: &crate::models::RnrModel,
    map: &crate::map::LatentMap,
    poses: &[crate::core::geometry::Pose],
    cfg: &GoConfig,
    progress: &dyn Fn(&'static str, usize, usize),
) -> Result<(Vec<Vec<f32>>, usize)> {
    let mut views = Vec::with_capacity(poses.len());
    let mut view_res = 0;
    let total = if cfg.render_path { poses.len() } else { 0 };
    for p in poses.iter().filter(|_| cfg.render_path) {
        progress(PATH_STAGE, views.len(), total);
        let v = crate::map::render::render_view_mode(model, map, p, cfg.render_res, cfg.render)?;
        view_res = v.rgb_res;
        views.push(v.rgb);
    }
    Ok((views, view_res))
}

/// Where the orientation search at a path's end looks: from the path's end (map x, z), headings around
/// `bearing` over `width` radians (a full turn when the end is on the object) in `coarse` first steps, at
/// `aim_pitch` — the object's bearing and pitch, or the view planned on the map.
struct SearchWindow {
    eye_m: (f64, f64),
    bearing: f64,
    width: f64,
    coarse: usize,
    aim_pitch: f64,
}

/// The [`SearchWindow`] at the end of `path` for `object`.
fn search_window(
    map: &crate::map::LatentMap,
    path: &crate::planning::PlannedPath,
    object: &crate::planning::ObjectEstimate,
    start_m: (f64, f64),
    cfg: &GoConfig,
) -> SearchWindow {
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
    SearchWindow {
        eye_m: (ex, ez),
        bearing,
        width,
        coarse,
        aim_pitch,
    }
}
