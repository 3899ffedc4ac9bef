//! `lernr eval --previews`: paths and final views of the successful goals checked against the simulator.

use rayon::prelude::*;
use serde::Serialize;

use crate::core::geometry::pose::{rigid_inverse, Pose};
use crate::models::RnrModel;
use crate::sim::catalog::AssetLibrary;
use crate::sim::classes::ObjectClass;
use crate::sim::layout::{Layout, PlacedObject};
use crate::sim::raster::{ID_FLOOR, ID_NONE};
use crate::sim::scene::{prepare, SimConfig};
use crate::vl::VisionLanguage;
use crate::Result;

use super::*;

/// What a world `(x, z)` lies inside of, if anything: a wall box reaching below `height_m`
/// ([`Obstacle::Wall`]), or an object whose mesh stands over the point below that height
/// ([`Obstacle::Object`]; [`crate::sim::raster::Instance::covers_floor_point`], the first such object in
/// placement order). Objects missing from `world` count by their box footprint.
pub fn obstacle_at(
    layout: &Layout,
    world: &crate::sim::raster::World,
    xz: [f64; 2],
    height_m: f64,
) -> Option<Obstacle> {
    let in_wall = layout.walls.iter().any(|w| {
        w.min[1] < height_m
            && (w.min[0]..=w.max[0]).contains(&xz[0])
            && (w.min[2]..=w.max[2]).contains(&xz[1])
    });
    if in_wall {
        return Some(Obstacle::Wall);
    }
    layout
        .objects
        .iter()
        .filter(|o| o.elevation_m < height_m && distance_to_rect(xz, &o.footprint()) == 0.0)
        .find(|o| {
            world
                .instance(o.instance_id)
                .is_none_or(|i| i.covers_floor_point(xz[0], xz[1], height_m))
        })
        .map(|o| Obstacle::Object(o.class))
}

/// A ground-truth obstacle that a point lies inside of ([`obstacle_at`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Obstacle {
    Wall,
    Object(ObjectClass),
}

/// Pitches of the true views that bound what a heading and pitch search could find at a path's end, degrees.
pub(crate) const BEST_VIEW_PITCHES_DEG: [f64; 5] = [0.0, -15.0, -30.0, -45.0, -60.0];

/// Headings tried around each object's bearing for [`PreviewCheck::best_end_box_share`], degrees.
pub(crate) const BOUND_YAW_OFFSETS_DEG: [f64; 9] =
    [-20.0, -15.0, -10.0, -5.0, 0.0, 5.0, 10.0, 15.0, 20.0];

/// Objects of the class farther than this from a candidate end are not tried for
/// [`PreviewCheck::best_end_box_share`], metres (the centre box holds little of them from there).
pub(crate) const BOUND_REACH_M: f64 = 3.0;

/// The views [`PreviewCheck::best_end_box_share`] tries from `eye` (world `(x, z)`, metres; the camera `eye_y`
/// and the floor `floor_y` high): toward each of `objects` within [`BOUND_REACH_M`], the headings
/// [`BOUND_YAW_OFFSETS_DEG`] around its bearing, each at [`BEST_VIEW_PITCHES_DEG`] and at the pitches to its middle
/// and top (kept within [−60°, 0°]); `(yaw, pitch)` in radians.
fn bound_views(
    objects: &[&PlacedObject],
    eye: (f64, f64),
    eye_y: f64,
    floor_y: f64,
) -> Vec<(f64, f64)> {
    let mut views = Vec::new();
    for o in objects {
        let (dx, dz) = (o.center[0] - eye.0, o.center[1] - eye.1);
        let along = dx.hypot(dz);
        if along > BOUND_REACH_M {
            continue;
        }
        let bearing = (-dx).atan2(-dz);
        let pitch_to = |y: f64| crate::planning::clamp_pitch((y - eye_y).atan2(along.max(1e-3)));
        let bottom = floor_y + o.elevation_m;
        let pitches: Vec<f64> = BEST_VIEW_PITCHES_DEG
            .iter()
            .map(|p| p.to_radians())
            .chain([
                pitch_to(bottom + 0.5 * o.size_m[1]),
                pitch_to(bottom + o.size_m[1]),
            ])
            .collect();
        for dy in BOUND_YAW_OFFSETS_DEG {
            views.extend(
                pitches
                    .iter()
                    .map(|&pitch| (bearing + dy.to_radians(), pitch)),
            );
        }
    }
    views
}

/// One path preview checked against the simulator's ground truth.
#[derive(Debug, Clone, Serialize)]
pub struct PreviewCheck {
    pub seed: u64,
    pub class: ObjectClass,
    pub path_length_m: f64,
    /// Path cells whose centre is inside a ground-truth obstacle ([`obstacle_at`]: walls, furniture meshes).
    pub cells_in_obstacles: usize,
    /// Distance from the path's end to the goal cell, metres.
    pub end_to_goal_m: f64,
    /// Share of the true view's middle box (the middle half of each side: a quarter of the image area)
    /// covered by objects of the class, at the end of the path facing the found heading and pitch.
    pub centre_share: f64,
    /// The largest such share of 36 true headings × `BEST_VIEW_PITCHES_DEG` at the same spot
    /// (what a perfect search finds).
    pub best_centre_share: f64,
    /// Share of the image centre region — the central box with a quarter of each side (1/16 of the area,
    /// 22.5° of the 90° field of view) — covered by objects of the class.
    pub centre_box_share: f64,
    /// The largest `centre_box_share` of the 36 × pitches true views at the same spot.
    pub best_centre_box_share: f64,
    /// The final view sees the target: `centre_box_share ≥ 0.5`.
    pub sees_target: bool,
    /// With the bound on (`check_previews`): the largest `centre_box_share` of true views from any end the
    /// path could have taken (`crate::planning::end_candidates`: map cells the start reaches, within 1 m of the
    /// goal cell, their centre outside true obstacles), facing each object of the class within
    /// `BOUND_REACH_M` (headings `BOUND_YAW_OFFSETS_DEG` around its bearing) at `BEST_VIEW_PITCHES_DEG`
    /// and at the pitches to its middle and top (and at least `best_centre_box_share` and `centre_box_share`):
    /// what a perfect choice of end and view could reach.
    pub best_end_box_share: Option<f64>,
    /// Share of the centre region the map expects the object to fill in the view planned from the path's end
    /// ([`crate::planning::PlannedPath::end_view`], [`crate::planning::PlannedView::coverage`]; the final view faces it
    /// unless view planning is off or a render search turns away).
    pub predicted_coverage: f64,
    pub heading_deg: f64,
    /// Pitch of the final view, degrees (negative: looking down).
    pub pitch_deg: f64,
    pub renders: usize,
    /// Time to plan, turn and check this preview, seconds (the bound's renders not included).
    pub seconds: f64,
}

/// For each successful map query of the six ObjectNav classes in `scene`: plans from the walk's last pose to
/// the object the map shows near the goal, turns to it as `go_cfg` says (set `render_path: false` to skip the
/// path renders), and checks the path and the final view against the simulator (`RUST_LOG=lernr::tasks::eval=debug`
/// logs the object estimate against the true objects). With `bound`, also what the best end and view could
/// have seen ([`PreviewCheck::best_end_box_share`]; a few thousand true renders per preview).
pub(crate) fn check_previews(
    library: &AssetLibrary,
    model: &RnrModel,
    vl: &dyn VisionLanguage,
    cfg: &EvalConfig,
    go_cfg: &crate::tasks::go::GoConfig,
    scene: &SceneResult,
    bound: bool,
) -> Result<Vec<PreviewCheck>> {
    let (Some(map), Some(layout)) = (&scene.map, &scene.layout) else {
        return Ok(Vec::new());
    };
    let mut sim_cfg = SimConfig {
        seed: scene.seed,
        split: cfg.split,
        ..SimConfig::default()
    };
    sim_cfg.walk.frames = cfg.frames;
    let sim = prepare(library, &sim_cfg)?;
    let occupancy = crate::planning::Occupancy::from_map(map, go_cfg.occupancy);
    let negatives =
        vl.embed_texts(&cfg.negatives.iter().map(String::as_str).collect::<Vec<_>>())?;
    let start = crate::planning::start_position_m(map, None)?;
    let mut out = Vec::new();
    for e in scene.episodes.iter().filter(|e| {
        e.method == Method::Map && e.score.success && ObjectClass::OBJECTNAV.contains(&e.class)
    }) {
        let t = std::time::Instant::now();
        let Some(gxz) = e.goal_xz else { continue };
        let gm =
            rigid_inverse(&map.map_to_world) * nalgebra::Vector4::new(gxz[0], 0.0, gxz[1], 1.0);
        let Some(goal_cell) = map.grid.cell_of(gm[0] as f32, gm[2] as f32) else {
            continue;
        };
        let phrase = e.class.phrase();
        let q = vl.embed_texts(&[phrase.as_str()])?.remove(0);
        // The query's per-cell scores, as the episode's search computed them.
        let scores = scene
            .heatmaps
            .iter()
            .find(|(c, _)| *c == e.class)
            .map_or(&[][..], |(_, s)| s.as_slice());
        let leg = crate::tasks::go::go_to(
            model,
            map,
            &occupancy,
            vl,
            &phrase,
            &q,
            &negatives,
            scores,
            start,
            goal_cell,
            go_cfg,
            &|_, _, _| {},
        )?;
        // Map-frame (x, z) on the floor plane to world (x, z).
        let to_world = |(x, z): (f64, f64)| {
            let w = map.map_to_world * nalgebra::Vector4::new(x, 0.0, z, 1.0);
            (w[0], w[2])
        };
        let in_obstacles = path_in_obstacles(&leg.path.points_m, layout, &sim, &to_world);
        let cells_in_obstacles = in_obstacles.len();
        // The true view at the final pose.
        let final_map = leg.poses_map.last().copied().unwrap_or([0.0; 16]);
        let final_map = Pose::from_row_slice(&final_map);
        let mut world = map.map_to_world * final_map;
        world[(1, 3)] = sim.config.walk.camera_height_m;
        let share_at = |pose: &Pose| class_shares(&sim, layout, e.class, pose);
        let [centre_share, centre_box_share] = share_at(&world);
        // The best any view at that spot could do (36 true headings × the searched pitches): what the search
        // could have found; with the heading and pitch of the best centre-region view, for the debug log.
        let (best, best_box_view) = best_true_view(&world, &share_at);
        // The preview's own time, without the bound's renders.
        let seconds = t.elapsed().as_secs_f64();
        // The bound: every end the planner may choose, facing each object of the class near it.
        let best_end_box_share = if bound {
            let ends = reachable_ends(map, &occupancy, &sim, layout, start, goal_cell, &to_world)?;
            Some(
                bound_share(&sim, layout, e.class, &ends, world[(1, 3)], &share_at)
                    .max(best[1])
                    .max(centre_box_share),
            )
        } else {
            None
        };
        let yaw_world = crate::core::geometry::pose::yaw_of(&world);
        log_preview(
            scene.seed,
            e.class,
            map,
            layout,
            &leg,
            &world,
            best_box_view,
            gxz,
            &in_obstacles,
        );
        out.push(PreviewCheck {
            seed: scene.seed,
            class: e.class,
            path_length_m: leg.path.length_m,
            cells_in_obstacles,
            end_to_goal_m: leg.path.end_to_goal_m,
            centre_share,
            best_centre_share: best[0],
            centre_box_share,
            best_centre_box_share: best[1],
            sees_target: centre_box_share >= 0.5,
            best_end_box_share,
            predicted_coverage: leg.path.end_view.coverage,
            heading_deg: yaw_world.to_degrees(),
            pitch_deg: leg.heading.pitch_rad.to_degrees(),
            renders: leg.heading.tried.len() + leg.heading.pitches_tried,
            seconds,
        });
    }
    Ok(out)
}

/// Shares of two centre boxes of the true view at `pose` covered by objects of `class`: [the middle half of each
/// side (a quarter of the area), the middle quarter of each side (1/16 of the area)].
fn class_shares(
    sim: &crate::sim::scene::Simulation,
    layout: &Layout,
    class: ObjectClass,
    pose: &Pose,
) -> [f64; 2] {
    let view = crate::sim::raster::render(
        &sim.world,
        pose,
        &sim.config.intrinsics(),
        sim.config.max_depth_m,
    );
    let (w, h) = (view.width, view.height);
    [(0.25, 0.75), (0.375, 0.625)].map(|(lo, hi): (f64, f64)| {
        let (mut hit, mut total) = (0usize, 0usize);
        let span = |n: usize| {
            (
                (n as f64 * lo).round() as usize,
                (n as f64 * hi).round() as usize,
            )
        };
        let ((y0, y1), (x0, x1)) = (span(h), span(w));
        for y in y0..y1 {
            for x in x0..x1 {
                total += 1;
                let id = view.instance[y * w + x];
                if id != ID_NONE && id < ID_FLOOR {
                    if let Some(o) = layout.objects.get(id as usize - 1) {
                        hit += (o.class == class) as usize;
                    }
                }
            }
        }
        hit as f64 / total.max(1) as f64
    })
}

/// Every end the planner may choose from `start` for `goal_cell` ([`crate::planning::end_candidates`]), in world
/// (x, z), that no true obstacle covers.
#[allow(clippy::too_many_arguments)]
fn reachable_ends(
    map: &LatentMap,
    occupancy: &crate::planning::Occupancy,
    sim: &crate::sim::scene::Simulation,
    layout: &Layout,
    start: (f64, f64),
    goal_cell: (usize, usize),
    to_world: &dyn Fn((f64, f64)) -> (f64, f64),
) -> Result<Vec<(f64, f64)>> {
    let s = map.grid.size_cells;
    let start_cell = crate::planning::start_cell(map, occupancy, start)?;
    Ok(
        crate::planning::end_candidates(occupancy, start_cell, goal_cell)
            .into_iter()
            .map(|c| to_world(map.grid.cell_center_m(c / s, c % s)))
            .filter(|&(x, z)| {
                obstacle_at(
                    layout,
                    &sim.world,
                    [x, z],
                    crate::map::HeightConfig::default().robot_height_m,
                )
                .is_none()
            })
            .collect(),
    )
}

/// The bound: the best centre-box share of any view from `ends` (at eye height `eye_y`) facing each object of
/// `class` ([`bound_views`]).
fn bound_share(
    sim: &crate::sim::scene::Simulation,
    layout: &Layout,
    class: ObjectClass,
    ends: &[(f64, f64)],
    eye_y: f64,
    share_at: &(dyn Fn(&Pose) -> [f64; 2] + Sync),
) -> f64 {
    let floor_y = eye_y - sim.config.walk.camera_height_m;
    let targets: Vec<&PlacedObject> = layout.objects.iter().filter(|o| o.class == class).collect();
    let views: Vec<((f64, f64), (f64, f64))> = ends
        .iter()
        .flat_map(|&eye| {
            bound_views(&targets, eye, eye_y, floor_y)
                .into_iter()
                .map(move |view| (eye, view))
        })
        .collect();
    views
        .par_iter()
        .map(|&((x, z), (yaw, pitch))| {
            share_at(&crate::tasks::go::look_pose(x, eye_y, z, yaw, pitch))[1]
        })
        .reduce(|| 0.0, f64::max)
}

/// The debug log of one preview: the final and the best true view, the object estimate against the true
/// objects, path points inside obstacles, the aim cells.
#[allow(clippy::too_many_arguments)]
fn log_preview(
    seed: u64,
    class: ObjectClass,
    map: &LatentMap,
    layout: &Layout,
    leg: &crate::tasks::go::GoLeg,
    world: &Pose,
    best_box_view: (f64, f64),
    gxz: [f64; 2],
    in_obstacles: &[((f64, f64), Obstacle)],
) {
    let to_world = |(x, z): (f64, f64)| {
        let w = map.map_to_world * nalgebra::Vector4::new(x, 0.0, z, 1.0);
        (w[0], w[2])
    };
    let phrase = class.phrase();
    tracing::debug!(
            "preview {} {}: final yaw {:.0}° pitch {:.0}°, best true view yaw {:.0}° pitch {:.0}°, end {:?}, object estimate centre {:?} ({} cells, top {:?} m, aim {:.2} m), goal {:?}, true objects {:?}, path points in obstacles {:?}",
            seed,
            phrase,
            crate::core::geometry::pose::yaw_of(world).to_degrees(),
            leg.heading.pitch_rad.to_degrees(),
            best_box_view.0,
            best_box_view.1,
            (world[(0, 3)], world[(2, 3)]),
            to_world(leg.object.centre_m),
            leg.object.cells.len(),
            leg.object.top_m,
            leg.object.aim_height_m,
            gxz,
            layout
                .objects
                .iter()
                .filter(|o| o.class == class)
                .map(|o| (o.center, o.elevation_m, o.elevation_m + o.size_m[1], o.size_m))
                .collect::<Vec<_>>(),
            in_obstacles
        );
    tracing::debug!(
        "preview {} {}: aim cells (world x, z, weight) {:?}, planned view coverage {:.2}",
        seed,
        phrase,
        leg.object
            .aim_cells
            .iter()
            .map(|&((r, q), w)| {
                let (x, z) = to_world(map.grid.cell_center_m(r, q));
                (
                    (x * 100.0).round() / 100.0,
                    (z * 100.0).round() / 100.0,
                    (w * 100.0).round() / 100.0,
                )
            })
            .collect::<Vec<_>>(),
        leg.path.end_view.coverage
    );
}

/// The best any view at `world`'s spot could do (36 true headings × [`BEST_VIEW_PITCHES_DEG`]): its two centre
/// shares, and the heading and pitch (degrees) of the best centre-region view, for the debug log.
fn best_true_view(world: &Pose, share_at: &dyn Fn(&Pose) -> [f64; 2]) -> ([f64; 2], (f64, f64)) {
    (0..36)
        .flat_map(|k| BEST_VIEW_PITCHES_DEG.map(|pitch| (k, pitch)))
        .map(|(k, pitch_deg)| {
            let yaw = k as f64 * std::f64::consts::TAU / 36.0;
            let shares = share_at(&crate::tasks::go::look_pose(
                world[(0, 3)],
                world[(1, 3)],
                world[(2, 3)],
                yaw,
                f64::to_radians(pitch_deg),
            ));
            (shares, (yaw.to_degrees(), pitch_deg))
        })
        .fold(([0.0f64; 2], (0.0, 0.0)), |(a, view), (b, b_view)| {
            let view = if b[1] > a[1] { b_view } else { view };
            ([a[0].max(b[0]), a[1].max(b[1])], view)
        })
}

/// The points of a path (map frame) that lie in a true obstacle, in world (x, z), with the obstacle.
fn path_in_obstacles(
    points_m: &[(f64, f64)],
    layout: &Layout,
    sim: &crate::sim::scene::Simulation,
    to_world: &dyn Fn((f64, f64)) -> (f64, f64),
) -> Vec<((f64, f64), Obstacle)> {
    points_m
        .iter()
        .filter_map(|&p| {
            let (x, z) = to_world(p);
            obstacle_at(
                layout,
                &sim.world,
                [x, z],
                crate::map::HeightConfig::default().robot_height_m,
            )
            .map(|o| ((x, z), o))
        })
        .collect()
}
