//! Object-goal evaluation on simulated apartments, as Le-RNR-Map's Table 1 (official `evaluation.py`, see
//! `rnr-reference.md` §5.5): every object class present in a scene is queried by its name on the map built
//! from the scene's exploration walk, and the goal is scored against the class's ground-truth footprints.
//!
//! Metric: the footprints are dilated by [`GOAL_DILATION_M`]; `d = 0` inside the dilated footprints, else the
//! distance to them (metres, on the floor plane); success when `d <` [`SUCCESS_THRESHOLD_M`] (so within 2 m
//! of the object); DTS = `max(0, d − 1)`. The official code rasterises the footprints at 5 cm; lernr measures
//! the same distance exactly on the axis-aligned footprints.
//!
//! Methods scored on the same episodes: the map query with and without negative prompts, a random observed
//! cell, frame retrieval without a map, and the oracle (ground-truth instance ids splatted into the map).

use rayon::prelude::*;
use serde::Serialize;

use crate::core::geometry::pose::{rigid_inverse, Pose};
use crate::core::geometry::GridSpec;
use crate::core::rng::SimRng;
use crate::map::{FusionMode, LatentMap, MapBuilder, NavConfig, VlMode};
use crate::models::RnrModel;
use crate::query::{QueryConfig, ScoreMode, Searcher};
use crate::sim::catalog::AssetLibrary;
use crate::sim::classes::{ObjectClass, Split};
use crate::sim::layout::{Layout, PlacedObject, Rect};
use crate::sim::raster::{render_all, RenderedFrame, ID_FLOOR, ID_NONE};
use crate::sim::scene::{prepare, to_rgbd, SimConfig, Simulation};
use crate::vl::VisionLanguage;
use crate::Result;

/// Dilation of the ground-truth footprints, metres (official `object_boundary`).
pub const GOAL_DILATION_M: f64 = 1.0;
/// Success threshold on `d`, metres (official `success_th`).
pub const SUCCESS_THRESHOLD_M: f64 = 1.0;
/// Candidate counts of the ambiguity study (success if any of the first N candidates succeeds).
pub const CANDIDATE_COUNTS: [usize; 4] = [1, 2, 3, 5];

/// Distance on the floor plane from `(x, z)` to an axis-aligned rectangle (0 inside), metres.
pub fn distance_to_rect(point: [f64; 2], rect: &Rect) -> f64 {
    let dx = (rect.min[0] - point[0])
        .max(point[0] - rect.max[0])
        .max(0.0);
    let dz = (rect.min[1] - point[1])
        .max(point[1] - rect.max[1])
        .max(0.0);
    dx.hypot(dz)
}

/// The official `d`: 0 inside the footprints dilated by [`GOAL_DILATION_M`], else the distance to them;
/// infinite when there is no footprint.
pub fn goal_distance(point: [f64; 2], footprints: &[Rect]) -> f64 {
    footprints
        .iter()
        .map(|f| (distance_to_rect(point, f) - GOAL_DILATION_M).max(0.0))
        .fold(f64::INFINITY, f64::min)
}

/// Success and distance-to-success of one goal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GoalScore {
    /// `d`, metres.
    pub distance_m: f64,
    pub success: bool,
    /// `max(0, d − 1)`, metres.
    pub dts_m: f64,
}

/// Scores a goal position (world `(x, z)`) against the footprints of the queried class.
pub fn score_goal(point: [f64; 2], footprints: &[Rect]) -> GoalScore {
    let d = goal_distance(point, footprints);
    GoalScore {
        distance_m: d,
        success: d < SUCCESS_THRESHOLD_M,
        dts_m: (d - SUCCESS_THRESHOLD_M).max(0.0),
    }
}

/// The ways a goal is found, all scored on the same episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The map query with negative prompts.
    Map,
    /// The map query without negatives (cosine similarity).
    MapNoNegatives,
    /// A uniformly random observed cell.
    RandomCell,
    /// No map: the frame whose global embedding best matches the query; the point its centre pixel sees.
    FrameRetrieval,
    /// Ground-truth instance ids splatted into the map: the cell with the largest share of the class.
    Oracle,
}

impl Method {
    pub const ALL: [Method; 5] = [
        Method::Map,
        Method::MapNoNegatives,
        Method::RandomCell,
        Method::FrameRetrieval,
        Method::Oracle,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Method::Map => "map (model's score, negatives)",
            Method::MapNoNegatives => "map, cosine (no negatives)",
            Method::RandomCell => "random observed cell",
            Method::FrameRetrieval => "frame retrieval (no map)",
            Method::Oracle => "oracle labels",
        }
    }
}

/// One query of one scene by one method.
#[derive(Debug, Clone, Serialize)]
pub struct Episode {
    pub seed: u64,
    pub class: ObjectClass,
    pub method: Method,
    /// Goal, world `(x, z)` metres (where the walk ended when the method has none).
    pub goal_xz: Option<[f64; 2]>,
    /// Whether any pixel of the walk saw an object of the class (else no method can find it).
    pub class_observed: bool,
    pub score: GoalScore,
    /// Success with the first N candidates, N in [`CANDIDATE_COUNTS`] (map methods; else as N = 1).
    pub success_at: [bool; 4],
}

/// Evaluation settings.
#[derive(Debug, Clone)]
pub struct EvalConfig {
    pub scenes: usize,
    pub first_seed: u64,
    pub split: Split,
    /// Walk length per scene.
    pub frames: usize,
    pub vl_mode: VlMode,
    /// Negatives of the [`Method::Map`] query.
    pub negatives: Vec<String>,
    /// Score of the [`Method::Map`] query (joint or pairwise).
    pub score: ScoreMode,
    pub grid: GridSpec,
    /// Frames per encoder batch.
    pub batch: usize,
}

/// Everything measured on one scene.
#[derive(Debug, Clone, Serialize)]
pub struct SceneResult {
    pub seed: u64,
    pub frames: usize,
    pub objects: usize,
    pub classes: Vec<ObjectClass>,
    pub episodes: Vec<Episode>,
    pub seconds: f64,
    /// The maps' scores per queried class (method Map), for pictures; not serialised.
    #[serde(skip)]
    pub heatmaps: Vec<(ObjectClass, Vec<f32>)>,
    #[serde(skip)]
    pub map: Option<LatentMap>,
    #[serde(skip)]
    pub layout: Option<Layout>,
}

/// Footprints of every object of `class` in `layout`.
pub fn class_footprints(layout: &Layout, class: ObjectClass) -> Vec<Rect> {
    layout
        .objects
        .iter()
        .filter(|o| o.class == class)
        .map(|o| o.footprint())
        .collect()
}

fn world_xz_of_cell(map: &LatentMap, cell: usize) -> [f64; 2] {
    let s = map.grid.size_cells;
    let (x, z) = map.grid.cell_center_m(cell / s, cell % s);
    let p = map.map_to_world * nalgebra::Vector4::new(x, 0.0, z, 1.0);
    [p[0], p[2]]
}

/// Success with the first N candidates for N in [`CANDIDATE_COUNTS`]: whether any of the first N goals
/// succeeds (all N when there are fewer goals).
fn success_at(scores: &[GoalScore]) -> [bool; 4] {
    CANDIDATE_COUNTS.map(|n| scores.iter().take(n).any(|s| s.success))
}

/// The oracle's cell for label `k` of [`oracle_counts`]' per-cell counts: among cells where the label was seen,
/// the one with the largest share of the label among the cell's object pixels (`counts[k] / Σ counts`), ties to
/// the larger count of the label, then to the later cell.
fn oracle_cell(counts: &[Vec<u32>], k: usize) -> Option<usize> {
    counts
        .iter()
        .enumerate()
        .filter(|(_, c)| c[k] > 0)
        .max_by(|a, b| {
            let share = |c: &Vec<u32>| c[k] as f64 / c.iter().sum::<u32>().max(1) as f64;
            share(a.1).total_cmp(&share(b.1)).then(a.1[k].cmp(&b.1[k]))
        })
        .map(|(cell, _)| cell)
}

/// Per cell and label: pixels of the walk's instance images landing in the cell (labels as
/// [`crate::sim::dataset::label_of`]); `[cells][classes]` counts of object classes and the total.
fn oracle_counts(
    map: &LatentMap,
    sim: &Simulation,
    frames: &[RenderedFrame],
    poses: &[Pose],
) -> (Vec<Vec<u32>>, Vec<u32>) {
    let n_cells = map.grid.num_cells();
    let n_classes = ObjectClass::ALL.len();
    let mut counts = vec![vec![0u32; n_classes]; n_cells];
    let mut total = vec![0u32; n_cells];
    let intrinsics = sim.config.intrinsics();
    let world_to_map = rigid_inverse(&map.map_to_world);
    for (frame, pose) in frames.iter().zip(poses) {
        let hits = map.frame_hits(&frame.depth_m, &intrinsics, &(world_to_map * pose));
        for (cell, p) in hits {
            let id = frame.instance[p];
            total[cell] += 1;
            if id != ID_NONE && id < ID_FLOOR {
                if let Some(o) = sim.layout.objects.get(id as usize - 1) {
                    let k = ObjectClass::ALL
                        .iter()
                        .position(|c| *c == o.class)
                        .unwrap_or(0);
                    counts[cell][k] += 1;
                }
            }
        }
    }
    (counts, total)
}

/// The world `(x, z)` the centre of a frame sees (the valid pixel nearest the centre), else the camera's.
fn frame_centre_point(frame: &RenderedFrame, sim: &Simulation, pose: &Pose) -> [f64; 2] {
    let (w, h) = (frame.width, frame.height);
    let rays = sim.config.intrinsics().camera_rays();
    let mut best: Option<(usize, usize)> = None;
    for y in 0..h {
        for x in 0..w {
            let p = y * w + x;
            if frame.depth_m[p] > 0.0 {
                let d2 = (2 * x).abs_diff(w).pow(2) + (2 * y).abs_diff(h).pow(2);
                if best.is_none_or(|(b, _)| d2 < b) {
                    best = Some((d2, p));
                }
            }
        }
    }
    match best {
        Some((_, p)) => {
            let r = rays[p];
            let d = frame.depth_m[p] as f64;
            let c = nalgebra::Vector4::new(r[0] as f64 * d, r[1] as f64 * d, r[2] as f64 * d, 1.0);
            let wpt = pose * c;
            [wpt[0], wpt[2]]
        }
        None => [pose[(0, 3)], pose[(2, 3)]],
    }
}

/// Simulates scene `seed`, builds its map and scores every present class by every method.
pub fn evaluate_scene(
    library: &AssetLibrary,
    model: &RnrModel,
    vl: &dyn VisionLanguage,
    cfg: &EvalConfig,
    seed: u64,
) -> Result<SceneResult> {
    let t0 = std::time::Instant::now();
    let mut sim_cfg = SimConfig {
        seed,
        split: cfg.split,
        ..SimConfig::default()
    };
    sim_cfg.walk.frames = cfg.frames;
    let sim = prepare(library, &sim_cfg)?;
    let poses: Vec<Pose> = sim
        .states
        .iter()
        .map(|s| s.camera_to_world(sim.config.walk.camera_height_m))
        .collect();
    let rendered = render_all(
        &sim.world,
        &poses,
        &sim.config.intrinsics(),
        sim.config.max_depth_m,
    );
    let mut builder = MapBuilder::new(
        model,
        sim.config.intrinsics(),
        &poses[0],
        cfg.grid,
        NavConfig {
            camera_height_m: sim.config.walk.camera_height_m,
            ..NavConfig::default()
        },
        FusionMode::Mean,
    )?
    .with_vision_language(vl, cfg.vl_mode)?;
    let rgbd: Vec<_> = rendered.par_iter().map(to_rgbd).collect();
    for (chunk_frames, chunk_poses) in rgbd
        .chunks(cfg.batch.max(1))
        .zip(poses.chunks(cfg.batch.max(1)))
    {
        let batch: Vec<_> = chunk_frames
            .iter()
            .cloned()
            .zip(chunk_poses.iter().copied())
            .collect();
        builder.add_frames(&batch)?;
    }
    let map = builder.finish();

    let mut classes: Vec<ObjectClass> = sim.layout.objects.iter().map(|o| o.class).collect();
    classes.sort();
    classes.dedup();
    let max_n = *CANDIDATE_COUNTS.last().unwrap_or(&1);
    let query_cfg = |negatives: Vec<String>, mode| QueryConfig {
        negatives,
        mode,
        threshold: f32::NEG_INFINITY,
        max_candidates: max_n,
        ..QueryConfig::default()
    };
    // The no-negatives query still needs a negative to construct; cosine scores ignore it.
    let with_neg = Searcher::new(vl, query_cfg(cfg.negatives.clone(), cfg.score))?;
    let no_neg = Searcher::new(vl, query_cfg(vec!["things".into()], ScoreMode::Cosine))?;
    let start = (
        map.frame_poses.last().map(|p| p[(0, 3)]).unwrap_or(0.0),
        map.frame_poses.last().map(|p| p[(2, 3)]).unwrap_or(0.0),
    );
    let last = poses.last().copied().unwrap_or_else(Pose::identity);
    let start_world = [last[(0, 3)], last[(2, 3)]];
    let frame_refs: Vec<&[f32]> = rgbd.iter().map(|f| f.rgb.as_slice()).collect();
    let (h, w) = (rgbd[0].height, rgbd[0].width);
    let frame_globals = vl.embed_frames(&frame_refs, h, w)?;
    let (oracle, _) = oracle_counts(&map, &sim, &rendered, &poses);
    let observed: Vec<usize> = (0..map.grid.num_cells())
        .filter(|&c| map.rnr_count[c] > 0)
        .collect();
    let mut rng = SimRng::new(seed, 23);
    let mut episodes = Vec::new();
    let mut heatmaps = Vec::new();
    for &class in &classes {
        let footprints = class_footprints(&sim.layout, class);
        let k = ObjectClass::ALL
            .iter()
            .position(|c| *c == class)
            .unwrap_or(0);
        let class_observed = oracle.iter().any(|c| c[k] > 0);
        let phrase = class.phrase();
        let query_embedding = vl.embed_texts(&[phrase.as_str()])?.remove(0);
        let mut push = |method, mut goals: Vec<[f64; 2]>| {
            // No goal (nothing observed): the robot stays where it is.
            if goals.is_empty() {
                goals.push(start_world);
            }
            let scores: Vec<GoalScore> =
                goals.iter().map(|g| score_goal(*g, &footprints)).collect();
            let first = scores[0];
            let success_at = success_at(&scores);
            episodes.push(Episode {
                seed,
                class,
                method,
                goal_xz: Some(goals[0]),
                class_observed,
                score: first,
                success_at,
            });
        };
        for (method, searcher) in [(Method::Map, &with_neg), (Method::MapNoNegatives, &no_neg)] {
            let mode = if method == Method::Map {
                cfg.score
            } else {
                ScoreMode::Cosine
            };
            let result = searcher.search_embedding(&map, &phrase, &query_embedding, mode, start)?;
            let goals = result
                .candidates
                .iter()
                .map(|g| [g.goal_pose_world[3], g.goal_pose_world[11]])
                .collect();
            push(method, goals);
            if method == Method::Map {
                heatmaps.push((class, result.scores));
            }
        }
        let random = (!observed.is_empty())
            .then(|| world_xz_of_cell(&map, observed[rng.index(observed.len())]));
        push(Method::RandomCell, random.into_iter().collect());
        let best_frame = frame_globals
            .iter()
            .enumerate()
            .map(|(i, g)| {
                (
                    i,
                    g.iter()
                        .zip(&query_embedding)
                        .map(|(a, b)| a * b)
                        .sum::<f32>(),
                )
            })
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i);
        let retrieval = best_frame.map(|i| frame_centre_point(&rendered[i], &sim, &poses[i]));
        push(Method::FrameRetrieval, retrieval.into_iter().collect());
        let oracle_goal = oracle_cell(&oracle, k).map(|cell| world_xz_of_cell(&map, cell));
        push(Method::Oracle, oracle_goal.into_iter().collect());
    }
    Ok(SceneResult {
        seed,
        frames: sim.states.len(),
        objects: sim.layout.objects.len(),
        classes,
        episodes,
        seconds: t0.elapsed().as_secs_f64(),
        heatmaps,
        map: Some(map),
        layout: Some(sim.layout),
    })
}

/// Mean success, mean DTS and success at N candidates of a set of episodes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Summary {
    pub episodes: usize,
    pub success: f64,
    pub dts_m: f64,
    pub success_at: [f64; 4],
}

/// Summarises episodes.
pub fn summarize<'a>(episodes: impl IntoIterator<Item = &'a Episode>) -> Summary {
    let list: Vec<&Episode> = episodes.into_iter().collect();
    let n = list.len();
    if n == 0 {
        return Summary::default();
    }
    let dts = list.iter().map(|e| e.score.dts_m).sum::<f64>();
    Summary {
        episodes: n,
        success: list.iter().filter(|e| e.score.success).count() as f64 / n as f64,
        dts_m: dts / n as f64,
        success_at: std::array::from_fn(|k| {
            list.iter().filter(|e| e.success_at[k]).count() as f64 / n as f64
        }),
    }
}

/// The goal picture for one episode: the map's scores (viridis), the class's footprints (white) and their
/// 1 m dilation (light outline), the goal (red star, or yellow when it succeeded).
pub fn episode_picture(
    map: &LatentMap,
    scores: &[f32],
    footprints: &[Rect],
    goal_xz: Option<[f64; 2]>,
    success: bool,
    title: &str,
) -> image::RgbImage {
    let s = map.grid.size_cells;
    let observed: Vec<usize> = (0..s * s).filter(|&c| map.rnr_count[c] > 0).collect();
    let (mut r0, mut r1, mut q0, mut q1) = (s, 0, s, 0);
    for &c in &observed {
        r0 = r0.min(c / s);
        r1 = r1.max(c / s);
        q0 = q0.min(c % s);
        q1 = q1.max(c % s);
    }
    if observed.is_empty() {
        (r0, r1, q0, q1) = (0, s - 1, 0, s - 1);
    }
    let (r0, q0, r1, q1) = (
        r0.saturating_sub(4),
        q0.saturating_sub(4),
        (r1 + 4).min(s - 1),
        (q1 + 4).min(s - 1),
    );
    let px = 8u32;
    let (w, h) = ((r1 - r0 + 1) as u32 * px, (q1 - q0 + 1) as u32 * px);
    let header = 20;
    let mut img = image::RgbImage::from_pixel(w.max(200), h + header, image::Rgb([255, 255, 255]));
    let max = scores.iter().cloned().fold(0f32, f32::max).max(1e-6);
    let world_to_map = rigid_inverse(&map.map_to_world);
    let sub = px as usize;
    for q in q0..=q1 {
        for r in r0..=r1 {
            let cell = r * s + q;
            let base = if map.rnr_count[cell] == 0 {
                [45, 45, 45]
            } else {
                crate::core::draw::colormap(scores.get(cell).copied().unwrap_or(0.0) / max)
            };
            for dy in 0..sub {
                for dx in 0..sub {
                    // Sub-cell sample position in the map frame → world.
                    let (cx, cz) = map.grid.cell_corner_m(r, q);
                    let x = cx + (dx as f64 + 0.5) / sub as f64 * map.grid.cell_size_m;
                    let z = cz + (dy as f64 + 0.5) / sub as f64 * map.grid.cell_size_m;
                    let p = map.map_to_world * nalgebra::Vector4::new(x, 0.0, z, 1.0);
                    let d = footprints
                        .iter()
                        .map(|f| distance_to_rect([p[0], p[2]], f))
                        .fold(f64::INFINITY, f64::min);
                    let colour = if d == 0.0 {
                        [255, 255, 255]
                    } else if (d - GOAL_DILATION_M).abs() < 0.06 {
                        [230, 230, 230]
                    } else {
                        base
                    };
                    img.put_pixel(
                        (r - r0) as u32 * px + dx as u32,
                        header + (q - q0) as u32 * px + dy as u32,
                        image::Rgb(colour),
                    );
                }
            }
        }
    }
    if let Some([gx, gz]) = goal_xz {
        let m = world_to_map * nalgebra::Vector4::new(gx, 0.0, gz, 1.0);
        let (c0x, c0z) = map.grid.cell_corner_m(r0, q0);
        let fx = ((m[0] - c0x) / map.grid.cell_size_m) as f32 * px as f32;
        let fy = header as f32 + ((m[2] - c0z) / map.grid.cell_size_m) as f32 * px as f32;
        let colour = if success {
            [255, 220, 0]
        } else {
            [230, 30, 30]
        };
        crate::core::draw::draw_star(&mut img, fx, fy, 7.0, colour);
    }
    crate::core::draw::draw_text(&mut img, 4, 4, title, 2, [0, 0, 0]);
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(x0: f64, z0: f64, x1: f64, z1: f64) -> Rect {
        Rect::new(x0, z0, x1, z1)
    }

    #[test]
    fn distance_inside_on_border_and_far() {
        let r = rect(0.0, 0.0, 2.0, 1.0);
        assert_eq!(distance_to_rect([1.0, 0.5], &r), 0.0);
        assert_eq!(distance_to_rect([2.0, 0.5], &r), 0.0);
        assert!((distance_to_rect([5.0, 0.5], &r) - 3.0).abs() < 1e-12);
        // Diagonal from the corner (2, 1): (3, 4) away → 5 m.
        assert!((distance_to_rect([5.0, 5.0], &r) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn official_metric_by_hand() {
        let fp = [rect(0.0, 0.0, 1.0, 1.0)];
        // Inside the object and inside the 1 m dilation: d = 0, success, DTS 0.
        assert_eq!(score_goal([0.5, 0.5], &fp).distance_m, 0.0);
        let s = score_goal([1.8, 0.5], &fp);
        assert_eq!((s.distance_m, s.success, s.dts_m), (0.0, true, 0.0));
        // 1.5 m from the object: d = 0.5, success, DTS 0.
        let s = score_goal([2.5, 0.5], &fp);
        assert!((s.distance_m - 0.5).abs() < 1e-12 && s.success && s.dts_m == 0.0);
        // Exactly 2 m from the object: d = 1.0 is not < 1.0 → failure, DTS 0.
        let s = score_goal([3.0, 0.5], &fp);
        assert!(!s.success && s.dts_m.abs() < 1e-12);
        // 4.5 m away: d = 3.5, DTS 2.5.
        let s = score_goal([5.5, 0.5], &fp);
        assert!(!s.success && (s.dts_m - 2.5).abs() < 1e-12);
    }

    #[test]
    fn nearest_of_several_instances_counts() {
        let fps = [rect(0.0, 0.0, 1.0, 1.0), rect(10.0, 0.0, 11.0, 1.0)];
        let s = score_goal([8.5, 0.5], &fps);
        assert!((s.distance_m - 0.5).abs() < 1e-12 && s.success);
        assert_eq!(score_goal([0.0, 0.0], &[]).distance_m, f64::INFINITY);
    }

    #[test]
    fn summaries_average_episodes() {
        let ep = |success, dts_m, at: [bool; 4]| Episode {
            seed: 0,
            class: ObjectClass::Chair,
            method: Method::Map,
            goal_xz: Some([0.0, 0.0]),
            class_observed: true,
            score: GoalScore {
                distance_m: dts_m + 1.0,
                success,
                dts_m,
            },
            success_at: at,
        };
        let eps = [
            ep(true, 0.0, [true; 4]),
            ep(false, 2.0, [false, false, true, true]),
        ];
        let s = summarize(&eps);
        assert_eq!(s.episodes, 2);
        assert_eq!(s.success, 0.5);
        assert_eq!(s.dts_m, 1.0);
        assert_eq!(s.success_at, [0.5, 0.5, 1.0, 1.0]);
    }

    fn object(
        instance_id: u16,
        class: ObjectClass,
        center: [f64; 2],
        size_m: [f64; 3],
    ) -> PlacedObject {
        PlacedObject {
            instance_id,
            class,
            model: 0,
            room: 0,
            center,
            elevation_m: 0.0,
            size_m,
            stretch: [1.0; 3],
            yaw_quarters: 0,
            on: None,
        }
    }

    /// The oracle picks the cell where the class has the largest share of object pixels (not the most pixels),
    /// ties to the larger count; cells without the class never.
    #[test]
    fn oracle_cell_takes_the_largest_share_of_the_class() {
        // Labels [chair, table]: cell 0 has most chair pixels but a share of 0.5; cell 2 is all chair.
        let counts = vec![vec![10, 10], vec![0, 7], vec![3, 0], vec![1, 0], vec![0, 0]];
        assert_eq!(oracle_cell(&counts, 0), Some(2));
        assert_eq!(oracle_cell(&counts, 1), Some(1));
        assert_eq!(oracle_cell(&[vec![0, 4], vec![0, 0]], 0), None);
    }

    /// `success_at[i]` is whether one of the first `CANDIDATE_COUNTS[i]` goals succeeds.
    #[test]
    fn success_at_looks_at_the_first_n_candidates() {
        let goal = |success| GoalScore {
            distance_m: 0.0,
            success,
            dts_m: 0.0,
        };
        assert_eq!(CANDIDATE_COUNTS, [1, 2, 3, 5]);
        let at = |ok: &[bool]| success_at(&ok.iter().map(|&s| goal(s)).collect::<Vec<_>>());
        assert_eq!(at(&[true]), [true; 4]);
        assert_eq!(at(&[false, true]), [false, true, true, true]);
        assert_eq!(
            at(&[false, false, false, false, true]),
            [false, false, false, true]
        );
        assert_eq!(at(&[false, false, false, false, false, true]), [false; 4]);
        assert_eq!(at(&[false, false, true, true]), [false, false, true, true]);
    }

    /// The oracle's inputs on a hand-made frame: `oracle_counts` puts each object pixel's class (instance
    /// id − 1 into the layout) in the cell its depth point lands in, counts floor, wall and unknown-id pixels
    /// only in the total and skips pixels without depth or outside the map; the class's cell, taken to the
    /// world by `world_xz_of_cell` (a rotated, shifted map frame), lies on the object and scores as success.
    #[test]
    fn oracle_counts_the_instance_pixels_and_its_cell_lands_on_the_object() {
        use crate::sim::raster::ID_WALL;
        // Map: 16 × 16 cells of 0.5 m; map (x, z) → world (10 + z, 5 − x) (a quarter turn, then a shift).
        let map_to_world =
            crate::core::geometry::pose::yaw_pose(10.0, 0.0, 5.0, std::f64::consts::FRAC_PI_2);
        let map = LatentMap::new(
            GridSpec::new(16, 0.5).unwrap(),
            8,
            map_to_world,
            NavConfig::default(),
        )
        .unwrap();
        // Cell (8, 5) has centre map (0.25, −1.25), world (8.75, 4.75): the chair's centre; cell (0, 0)
        // map (−3.75, −3.75), world (6.25, 8.75): the table's.
        let chair = object(1, ObjectClass::Chair, [8.75, 4.75], [0.4, 0.8, 0.4]);
        let table = object(2, ObjectClass::DiningTable, [6.25, 8.75], [1.0, 0.75, 0.6]);
        let sim = Simulation {
            config: SimConfig {
                size_px: 8,
                ..SimConfig::default()
            },
            vocabulary: Default::default(),
            layout: Layout {
                seed: 0,
                split: Split::Eval,
                size_m: [20.0, 20.0],
                wall_height_m: 2.5,
                rooms: Vec::new(),
                doors: Vec::new(),
                walls: Vec::new(),
                objects: vec![chair, table],
            },
            grid: crate::sim::nav::NavGrid {
                cell_m: 0.25,
                robot_radius_m: 0.2,
                rows: 0,
                cols: 0,
                free: Vec::new(),
            },
            states: Vec::new(),
            world: Default::default(),
            texture_credits: Vec::new(),
        };
        // The camera at the map origin, axes as the map's: pixel (u, v) at depth d lands on map
        // x = (u − 4) / 4 · d, z = −d (8 × 8 px, f = 4), so cell row ⌊2x + 8⌋, column ⌊2z + 8⌋.
        let (mut depth, mut instance) = (vec![0f32; 64], vec![ID_NONE; 64]);
        let mut px = |u: usize, v: usize, d: f32, id: u16| {
            depth[v * 8 + u] = d;
            instance[v * 8 + u] = id;
        };
        for v in 3..6 {
            px(5, v, 1.2, 1); // chair: x = 0.3, z = −1.2 → cell (8, 5)
        }
        px(5, 6, 1.2, ID_FLOOR); // floor in the same cell: total only
        px(5, 7, 1.2, ID_WALL); // wall in the same cell: total only
        px(0, 4, 3.8, 2); // table: x = z = −3.8 → cell (0, 0)
        px(2, 4, 1.2, 5); // no such object: x = −0.6, z = −1.2 → cell (6, 5), total only
        px(6, 4, 0.0, 1); // no depth: nothing
        px(7, 4, 10.0, 1); // beyond the map (z = −10): nothing
        let frame = RenderedFrame {
            width: 8,
            height: 8,
            rgb: vec![[0.0; 3]; 64],
            depth_m: depth,
            instance,
        };
        let (counts, total) = oracle_counts(&map, &sim, &[frame], &[map_to_world]);
        let chair_k = 0;
        let table_k = ObjectClass::ALL
            .iter()
            .position(|c| *c == ObjectClass::DiningTable)
            .unwrap();
        let (chair_cell, table_cell, odd_cell) = (8 * 16 + 5, 0, 6 * 16 + 5);
        for c in 0..256 {
            let mut expected = vec![0u32; ObjectClass::ALL.len()];
            let expected_total = match c {
                _ if c == chair_cell => {
                    expected[chair_k] = 3;
                    5
                }
                _ if c == table_cell => {
                    expected[table_k] = 1;
                    1
                }
                _ if c == odd_cell => 1,
                _ => 0,
            };
            assert_eq!(counts[c], expected, "cell {c}");
            assert_eq!(total[c], expected_total, "cell {c}");
        }
        // The oracle goal for the chair: its only cell, which lies inside the chair; the table's cell does not
        // find the chair, nor would the cell's map-frame position taken for a world one.
        let chairs = class_footprints(&sim.layout, ObjectClass::Chair);
        let goal = world_xz_of_cell(&map, chair_cell);
        assert!(
            (goal[0] - 8.75).abs() < 1e-9 && (goal[1] - 4.75).abs() < 1e-9,
            "{goal:?}"
        );
        let s = score_goal(goal, &chairs);
        assert!(s.success && s.distance_m == 0.0 && s.dts_m == 0.0, "{s:?}");
        let table_goal = world_xz_of_cell(&map, table_cell);
        assert!((table_goal[0] - 6.25).abs() < 1e-9 && (table_goal[1] - 8.75).abs() < 1e-9);
        assert!(!score_goal(table_goal, &chairs).success);
        assert!(
            score_goal(
                table_goal,
                &class_footprints(&sim.layout, ObjectClass::DiningTable)
            )
            .success
        );
        assert!(!score_goal([0.25, -1.25], &chairs).success);
    }

    /// `summarize` and `EvalReport::new` turn per-episode `success_at` flags (first success at rank 1, 2,
    /// 3, 4 or 5 of N ∈ {1, 2, 3, 5}, none, two successes) into the hand-computed fractions overall, per
    /// class and per scene, and the report's ambiguity table prints them for the map methods only.
    #[test]
    fn success_at_fractions_follow_the_first_successful_rank() {
        // A 1 m chair at the origin: inside succeeds, 4 m off d = 3 (DTS 2), 6 m off d = 5 (DTS 4).
        let fp = [rect(0.0, 0.0, 1.0, 1.0)];
        let (hit, miss, far) = ([0.5, 0.5], [5.0, 0.5], [7.0, 0.5]);
        // Flags of a candidate list whose first success is at `rank` (1-based; 0: none) for N = 1, 2, 3, 5.
        let flags = |rank: usize| -> [bool; 4] {
            match rank {
                0 => [false; 4],
                1 => [true; 4],
                2 => [false, true, true, true],
                3 => [false, false, true, true],
                4 | 5 => [false, false, false, true],
                _ => unreachable!(),
            }
        };
        let ep = |seed, class, method, first: [f64; 2], rank| Episode {
            seed,
            class,
            method,
            goal_xz: Some(first),
            class_observed: true,
            score: score_goal(first, &fp),
            success_at: flags(rank),
        };
        use ObjectClass::{Bed, Chair};
        let scene = |seed, episodes| SceneResult {
            seed,
            frames: 1,
            objects: 2,
            classes: vec![Chair, Bed],
            episodes,
            seconds: 0.0,
            heatmaps: Vec::new(),
            map: None,
            layout: None,
        };
        let scenes = vec![
            scene(
                1,
                vec![
                    ep(1, Chair, Method::Map, hit, 1),
                    ep(1, Bed, Method::Map, miss, 3),
                    ep(1, Chair, Method::MapNoNegatives, miss, 2),
                    ep(1, Chair, Method::RandomCell, hit, 1),
                ],
            ),
            scene(
                2,
                vec![
                    ep(2, Chair, Method::Map, miss, 5),
                    ep(2, Bed, Method::Map, far, 0),
                    // Candidates 2 and 3 both succeed: the first success counts.
                    ep(2, Chair, Method::Map, miss, 2),
                    ep(2, Bed, Method::MapNoNegatives, miss, 4),
                ],
            ),
        ];
        let cfg = EvalConfig {
            scenes: 2,
            first_seed: 1,
            split: Split::Eval,
            frames: 1,
            vl_mode: VlMode::Dense,
            negatives: vec!["things".into()],
            score: ScoreMode::Joint,
            grid: GridSpec::default(),
            batch: 1,
        };
        let report = EvalReport::new(&cfg, "test", scenes, 0.0);
        let overall = |m: Method| report.overall.iter().find(|(mm, _)| *mm == m).unwrap().1;
        let map = overall(Method::Map);
        assert_eq!(map.episodes, 5);
        assert_eq!(map.success, 0.2);
        // DTS: 0, 2, 2, 4, 2 over 5.
        assert_eq!(map.dts_m, 2.0);
        assert_eq!(map.success_at, [0.2, 0.4, 0.6, 0.8]);
        let cosine = overall(Method::MapNoNegatives);
        assert_eq!((cosine.episodes, cosine.success), (2, 0.0));
        assert_eq!(cosine.success_at, [0.0, 0.5, 0.5, 1.0]);
        assert_eq!(overall(Method::RandomCell).success_at, [1.0; 4]);
        assert_eq!(overall(Method::Oracle), Summary::default());
        let per_class = |c: ObjectClass| {
            report
                .per_class
                .iter()
                .find(|(m, cc, _)| *m == Method::Map && *cc == c)
                .unwrap()
                .2
        };
        let third = 1.0 / 3.0;
        assert_eq!(per_class(Chair).episodes, 3);
        assert_eq!(
            per_class(Chair).success_at,
            [third, 2.0 / 3.0, 2.0 / 3.0, 1.0]
        );
        assert_eq!(per_class(Chair).dts_m, 4.0 / 3.0);
        assert_eq!(per_class(Bed).success_at, [0.0, 0.0, 0.5, 0.5]);
        assert_eq!(per_class(Bed).dts_m, 3.0);
        let per_scene = |seed: u64| {
            report
                .per_scene
                .iter()
                .find(|(m, s, _)| *m == Method::Map && *s == seed)
                .unwrap()
                .2
        };
        assert_eq!(per_scene(1).success_at, [0.5, 0.5, 1.0, 1.0]);
        assert_eq!(per_scene(2).success_at, [0.0, third, third, 2.0 / 3.0]);
        let md = report.markdown();
        let ambiguity = md
            .split("## Ambiguity")
            .nth(1)
            .and_then(|t| t.split("## Per class").next())
            .unwrap();
        assert!(
            ambiguity
                .contains("| map (model's score, negatives) | 0.200 | 0.400 | 0.600 | 0.800 |"),
            "{ambiguity}"
        );
        assert!(
            ambiguity.contains("| map, cosine (no negatives) | 0.000 | 0.500 | 0.500 | 1.000 |"),
            "{ambiguity}"
        );
        assert!(
            !ambiguity.contains(Method::RandomCell.name()),
            "{ambiguity}"
        );
    }
}

/// The whole evaluation: per-scene results and summaries.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub backend: String,
    pub vl_mode: VlMode,
    /// How the maps weighed the dense patches (the backend's [`VisionLanguage::patch_weighting`]).
    pub patch_weighting: crate::vl::PatchWeighting,
    pub score: ScoreMode,
    pub negatives: Vec<String>,
    pub split: Split,
    pub seeds: Vec<u64>,
    /// Per method, over all episodes.
    pub overall: Vec<(Method, Summary)>,
    /// Per method and class.
    pub per_class: Vec<(Method, ObjectClass, Summary)>,
    /// Per method and scene seed.
    pub per_scene: Vec<(Method, u64, Summary)>,
    pub scenes: Vec<SceneResult>,
    /// Path previews checked against the simulator (with `--previews`).
    pub previews: Vec<PreviewCheck>,
    pub seconds: f64,
}

impl EvalReport {
    /// Summaries of finished scenes.
    pub fn new(cfg: &EvalConfig, backend: &str, scenes: Vec<SceneResult>, seconds: f64) -> Self {
        let all: Vec<&Episode> = scenes.iter().flat_map(|s| &s.episodes).collect();
        let overall = Method::ALL
            .iter()
            .map(|&m| (m, summarize(all.iter().copied().filter(|e| e.method == m))))
            .collect();
        let mut classes: Vec<ObjectClass> = all.iter().map(|e| e.class).collect();
        classes.sort();
        classes.dedup();
        let per_class = Method::ALL
            .iter()
            .flat_map(|&m| classes.iter().map(move |&c| (m, c)))
            .map(|(m, c)| {
                let s = summarize(
                    all.iter()
                        .copied()
                        .filter(|e| e.method == m && e.class == c),
                );
                (m, c, s)
            })
            .collect();
        let per_scene = Method::ALL
            .iter()
            .flat_map(|&m| scenes.iter().map(move |s| (m, s.seed)))
            .map(|(m, seed)| {
                let s = summarize(
                    all.iter()
                        .copied()
                        .filter(|e| e.method == m && e.seed == seed),
                );
                (m, seed, s)
            })
            .collect();
        EvalReport {
            backend: backend.to_string(),
            vl_mode: cfg.vl_mode,
            patch_weighting: scenes
                .iter()
                .find_map(|s| s.map.as_ref()?.vl.as_ref().map(|v| v.weighting))
                .unwrap_or_default(),
            score: cfg.score,
            negatives: cfg.negatives.clone(),
            split: cfg.split,
            seeds: scenes.iter().map(|s| s.seed).collect(),
            overall,
            per_class,
            per_scene,
            scenes,
            previews: Vec::new(),
            seconds,
        }
    }

    /// The report as Markdown tables: overall, success at N candidates, per class, per scene.
    pub fn markdown(&self) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "# lernr eval: {} scenes ({} split, seeds {}), {} backend, {:?} VL codes ({:?} patch weighting), {:?} score\n",
            self.seeds.len(),
            self.split.name(),
            match (self.seeds.first(), self.seeds.last()) {
                (Some(a), Some(b)) => format!("{a}–{b}"),
                _ => "none".into(),
            },
            self.backend,
            self.vl_mode,
            self.patch_weighting,
            self.score
        );
        let unused = if self.score == ScoreMode::Cosine {
            " (unused by the cosine score, which compares cells with the query alone: the two map rows are the \
             same query; `--score joint` or `pairwise` uses them)"
        } else {
            ""
        };
        let _ = writeln!(out, "Negatives: {}{unused}\n", self.negatives.join(", "));
        let queries: Vec<&Episode> = self
            .scenes
            .iter()
            .flat_map(|s| &s.episodes)
            .filter(|e| e.method == Method::Map)
            .collect();
        let seen = queries.iter().filter(|e| e.class_observed).count();
        let _ = writeln!(
            out,
            "{} queries (every class present in a scene, by its name); the walk saw the class in {seen} of them.\n",
            queries.len()
        );
        let _ = writeln!(
            out,
            "| method | episodes | success | DTS (m) |\n|---|---:|---:|---:|"
        );
        for (m, s) in &self.overall {
            let _ = writeln!(
                out,
                "| {} | {} | {:.3} | {:.2} |",
                m.name(),
                s.episodes,
                s.success,
                s.dts_m
            );
        }
        let _ = writeln!(
            out,
            "\n## Ambiguity: success if any of the first N candidates succeeds\n\n| method | N = 1 | N = 2 | N = 3 | N = 5 |\n|---|---:|---:|---:|---:|"
        );
        for (m, s) in self
            .overall
            .iter()
            .filter(|(m, _)| matches!(m, Method::Map | Method::MapNoNegatives))
        {
            let a = s.success_at;
            let _ = writeln!(
                out,
                "| {} | {:.3} | {:.3} | {:.3} | {:.3} |",
                m.name(),
                a[0],
                a[1],
                a[2],
                a[3]
            );
        }
        let mut classes: Vec<ObjectClass> = self.per_class.iter().map(|(_, c, _)| *c).collect();
        classes.sort();
        classes.dedup();
        let class_rows: Vec<(String, ObjectClass)> =
            classes.iter().map(|c| (c.phrase(), *c)).collect();
        breakdown_table(&mut out, "Per class", "class", &class_rows, &self.per_class);
        let scene_rows: Vec<(String, u64)> =
            self.seeds.iter().map(|s| (s.to_string(), *s)).collect();
        breakdown_table(&mut out, "Per scene", "seed", &scene_rows, &self.per_scene);
        if !self.previews.is_empty() {
            let p = &self.previews;
            let n = p.len() as f64;
            let clean = p.iter().filter(|c| c.cells_in_obstacles == 0).count();
            let near = p.iter().filter(|c| c.end_to_goal_m < 1.0).count();
            let sees = p.iter().filter(|c| c.sees_target).count();
            let could = p.iter().filter(|c| c.best_centre_box_share >= 0.5).count();
            let _ = writeln!(
                out,
                "\n## Path previews (successful queries of the six ObjectNav classes)\n\n\
                 {} previews: paths clear of true obstacles (no path cell's centre in a wall or under a piece of furniture's \
                 mesh below robot height) {clean} ({:.0} %), ending within 1 m of the goal cell \
                 {near} ({:.0} %), final view sees the target (it covers ≥ 50 % of the \
                 image centre region, the central box of a quarter of each side) {sees} ({:.0} %), the best true view \
                 at the same spot would {could} ({:.0} %); {:.1} renders and {:.1} s per preview on average.\n",
                p.len(),
                100.0 * clean as f64 / n,
                100.0 * near as f64 / n,
                100.0 * sees as f64 / n,
                100.0 * could as f64 / n,
                p.iter().map(|c| c.renders as f64).sum::<f64>() / n,
                p.iter().map(|c| c.seconds).sum::<f64>() / n,
            );
            let bounds: Vec<f64> = p.iter().filter_map(|c| c.best_end_box_share).collect();
            if bounds.len() == p.len() {
                let could = bounds.iter().filter(|&&b| b >= 0.5).count();
                let _ = writeln!(
                    out,
                    "The best true view from any end the path could have taken (map cells the start reaches within 1 m \
                     of the goal cell, facing each object of the class) would see the target in {could} ({:.0} %).\n",
                    100.0 * could as f64 / n
                );
            }
            let _ = writeln!(out, "| seed | class | path (m) | cells in obstacles | end to goal (m) | heading (°) | pitch (°) | centre region covered | best true view | best end | middle half covered | best true view |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
            for c in p {
                let _ = writeln!(
                    out,
                    "| {} | {} | {:.1} | {} | {:.2} | {:.0} | {:.0} | {:.2} | {:.2} | {} | {:.2} | {:.2} |",
                    c.seed,
                    c.class.phrase(),
                    c.path_length_m,
                    c.cells_in_obstacles,
                    c.end_to_goal_m,
                    c.heading_deg,
                    c.pitch_deg,
                    c.centre_box_share,
                    c.best_centre_box_share,
                    c.best_end_box_share
                        .map_or_else(|| "–".to_string(), |b| format!("{b:.2}")),
                    c.centre_share,
                    c.best_centre_share
                );
            }
        }
        out
    }
}

/// A Markdown table of `summaries` (method, key, summary): one row per `(label, key)` of `rows`, one column
/// per method, cells "success / DTS".
fn breakdown_table<K: PartialEq>(
    out: &mut String,
    title: &str,
    key_name: &str,
    rows: &[(String, K)],
    summaries: &[(Method, K, Summary)],
) {
    use std::fmt::Write as _;
    let _ = write!(
        out,
        "\n## {title} (success / DTS m)\n\n| {key_name} | episodes |"
    );
    for m in Method::ALL {
        let _ = write!(out, " {} |", m.name());
    }
    let _ = write!(out, "\n|---|---:|");
    for _ in Method::ALL {
        let _ = write!(out, "---:|");
    }
    let _ = writeln!(out);
    for (label, key) in rows {
        let n = summaries
            .iter()
            .find(|(_, k, _)| k == key)
            .map(|x| x.2.episodes)
            .unwrap_or(0);
        let _ = write!(out, "| {label} | {n} |");
        for m in Method::ALL {
            if let Some((_, _, s)) = summaries.iter().find(|(mm, k, _)| *mm == m && k == key) {
                let _ = write!(out, " {:.2} / {:.2} |", s.success, s.dts_m);
            }
        }
        let _ = writeln!(out);
    }
}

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
pub const BEST_VIEW_PITCHES_DEG: [f64; 5] = [0.0, -15.0, -30.0, -45.0, -60.0];

/// Headings tried around each object's bearing for [`PreviewCheck::best_end_box_share`], degrees.
pub const BOUND_YAW_OFFSETS_DEG: [f64; 9] = [-20.0, -15.0, -10.0, -5.0, 0.0, 5.0, 10.0, 15.0, 20.0];

/// Objects of the class farther than this from a candidate end are not tried for
/// [`PreviewCheck::best_end_box_share`], metres (the centre box holds little of them from there).
pub const BOUND_REACH_M: f64 = 3.0;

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
    /// The largest such share of 36 true headings × [`BEST_VIEW_PITCHES_DEG`] at the same spot
    /// (what a perfect search finds).
    pub best_centre_share: f64,
    /// Share of the image centre region — the central box with a quarter of each side (1/16 of the area,
    /// 22.5° of the 90° field of view) — covered by objects of the class.
    pub centre_box_share: f64,
    /// The largest `centre_box_share` of the 36 × pitches true views at the same spot.
    pub best_centre_box_share: f64,
    /// The final view sees the target: `centre_box_share ≥ 0.5`.
    pub sees_target: bool,
    /// With the bound on ([`check_previews`]): the largest `centre_box_share` of true views from any end the
    /// path could have taken ([`crate::planning::end_candidates`]: map cells the start reaches, within 1 m of the
    /// goal cell, their centre outside true obstacles), facing each object of the class within
    /// [`BOUND_REACH_M`] (headings [`BOUND_YAW_OFFSETS_DEG`] around its bearing) at [`BEST_VIEW_PITCHES_DEG`]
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
pub fn check_previews(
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
    let start = map
        .frame_poses
        .last()
        .map(|p| (p[(0, 3)], p[(2, 3)]))
        .unwrap_or((0.0, 0.0));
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
            model, map, &occupancy, vl, &phrase, &q, &negatives, scores, start, goal_cell, go_cfg,
        )?;
        // Map-frame (x, z) on the floor plane to world (x, z).
        let to_world = |(x, z): (f64, f64)| {
            let w = map.map_to_world * nalgebra::Vector4::new(x, 0.0, z, 1.0);
            (w[0], w[2])
        };
        let in_obstacles: Vec<((f64, f64), Obstacle)> = leg
            .path
            .points_m
            .iter()
            .filter_map(|&p| {
                let (x, z) = to_world(p);
                obstacle_at(
                    layout,
                    &sim.world,
                    [x, z],
                    crate::map::NavConfig::default().robot_height_m,
                )
                .map(|o| ((x, z), o))
            })
            .collect();
        let cells_in_obstacles = in_obstacles.len();
        // The true view at the final pose.
        let final_map = leg.poses_map.last().copied().unwrap_or([0.0; 16]);
        let final_map = Pose::from_row_slice(&final_map);
        let mut world = map.map_to_world * final_map;
        world[(1, 3)] = sim.config.walk.camera_height_m;
        // Shares of two centre boxes of the true view covered by objects of the class: [the middle half of
        // each side (a quarter of the area), the middle quarter of each side (1/16 of the area)].
        let share_at = |pose: &Pose| {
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
                                hit += (o.class == e.class) as usize;
                            }
                        }
                    }
                }
                hit as f64 / total.max(1) as f64
            })
        };
        let [centre_share, centre_box_share] = share_at(&world);
        // The best any view at that spot could do (36 true headings × the searched pitches): what the search
        // could have found; with the heading and pitch of the best centre-region view, for the debug log.
        let (best, best_box_view) = (0..36)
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
            });
        // The preview's own time, without the bound's renders.
        let seconds = t.elapsed().as_secs_f64();
        // The bound: every end the planner may choose, facing each object of the class near it.
        let best_end_box_share = if bound {
            let s = map.grid.size_cells;
            let start_cell = crate::planning::start_cell(map, &occupancy, start)?;
            let ends: Vec<(f64, f64)> =
                crate::planning::end_candidates(&occupancy, start_cell, goal_cell)
                    .into_iter()
                    .map(|c| to_world(map.grid.cell_center_m(c / s, c % s)))
                    .filter(|&(x, z)| {
                        obstacle_at(
                            layout,
                            &sim.world,
                            [x, z],
                            crate::map::NavConfig::default().robot_height_m,
                        )
                        .is_none()
                    })
                    .collect();
            let eye_y = world[(1, 3)];
            let floor_y = eye_y - sim.config.walk.camera_height_m;
            let targets: Vec<&PlacedObject> = layout
                .objects
                .iter()
                .filter(|o| o.class == e.class)
                .collect();
            let views: Vec<((f64, f64), (f64, f64))> = ends
                .iter()
                .flat_map(|&eye| {
                    bound_views(&targets, eye, eye_y, floor_y)
                        .into_iter()
                        .map(move |view| (eye, view))
                })
                .collect();
            Some(
                views
                    .par_iter()
                    .map(|&((x, z), (yaw, pitch))| {
                        share_at(&crate::tasks::go::look_pose(x, eye_y, z, yaw, pitch))[1]
                    })
                    .reduce(|| 0.0, f64::max)
                    .max(best[1])
                    .max(centre_box_share),
            )
        } else {
            None
        };
        let yaw_world = crate::core::geometry::pose::yaw_of(&world);
        tracing::debug!(
            "preview {} {}: final yaw {:.0}° pitch {:.0}°, best true view yaw {:.0}° pitch {:.0}°, end {:?}, object estimate centre {:?} ({} cells, top {:?} m, aim {:.2} m), goal {:?}, true objects {:?}, path points in obstacles {:?}",
            scene.seed,
            phrase,
            yaw_world.to_degrees(),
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
                .filter(|o| o.class == e.class)
                .map(|o| (o.center, o.elevation_m, o.elevation_m + o.size_m[1], o.size_m))
                .collect::<Vec<_>>(),
            in_obstacles
        );
        tracing::debug!(
            "preview {} {}: aim cells (world x, z, weight) {:?}, planned view coverage {:.2}",
            scene.seed,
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
