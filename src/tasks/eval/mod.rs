//! Object-goal evaluation on simulated apartments, as Le-RNR-Map's Table 1 (official `evaluation.py`, see
//! `rnr-reference.md` §5.5): every object class present in a scene is queried by its name on the map built
//! from the scene's exploration walk, and the goal is scored against the class's ground-truth footprints.
//!
//! Metric: the footprints are dilated by `GOAL_DILATION_M`; `d = 0` inside the dilated footprints, else the
//! distance to them (metres, on the floor plane); success when `d <` `SUCCESS_THRESHOLD_M` (so within 2 m
//! of the object); DTS = `max(0, d − 1)`. The official code rasterises the footprints at 5 cm; lernr measures
//! the same distance exactly on the axis-aligned footprints.
//!
//! Methods scored on the same episodes: the map query with and without negative prompts, a random observed
//! cell, frame retrieval without a map, and the oracle (ground-truth instance ids splatted into the map).

mod image_queries;
mod previews;
mod report;
mod run;
#[cfg(test)]
mod tests;

pub use image_queries::*;
pub use previews::*;
pub use report::*;
pub use run::*;

use rayon::prelude::*;
use serde::Serialize;

use crate::core::geometry::pose::{rigid_inverse, Pose};
use crate::core::geometry::GridSpec;
use crate::core::rng::SimRng;
use crate::map::{FusionMode, HeightConfig, LatentMap, MapBuilder, VlMode};
use crate::models::RnrModel;
use crate::query::{QueryConfig, ScoreMode, Searcher};
use crate::sim::catalog::AssetLibrary;
use crate::sim::classes::{ObjectClass, Split};
use crate::sim::layout::{Layout, Rect};
use crate::sim::raster::{render_all, RenderedFrame, ID_FLOOR, ID_NONE};
use crate::sim::scene::{prepare, to_rgbd, SimConfig, Simulation};
use crate::vl::VisionLanguage;
use crate::Result;

/// Dilation of the ground-truth footprints, metres (official `object_boundary`).
pub(crate) const GOAL_DILATION_M: f64 = 1.0;
/// Success threshold on `d`, metres (official `success_th`).
pub(crate) const SUCCESS_THRESHOLD_M: f64 = 1.0;
/// Candidate counts of the ambiguity study (success if any of the first N candidates succeeds).
pub(crate) const CANDIDATE_COUNTS: [usize; 4] = [1, 2, 3, 5];

/// Distance on the floor plane from `(x, z)` to an axis-aligned rectangle (0 inside), metres.
pub(crate) fn distance_to_rect(point: [f64; 2], rect: &Rect) -> f64 {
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
pub(crate) fn goal_distance(point: [f64; 2], footprints: &[Rect]) -> f64 {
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
    /// Success with the first N candidates, N in `CANDIDATE_COUNTS` (map methods; else as N = 1).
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

/// A simulated walk and the map built on it.
struct WalkAndMap {
    sim: Simulation,
    /// `camera_to_world` of every frame.
    poses: Vec<Pose>,
    rendered: Vec<RenderedFrame>,
    rgbd: Vec<crate::core::trajectory::RgbdFrame>,
    map: LatentMap,
}

/// Simulates scene `seed`'s walk and builds its map, `cfg.batch` frames at a time.
fn walk_and_map(
    library: &AssetLibrary,
    model: &RnrModel,
    vl: &dyn VisionLanguage,
    cfg: &EvalConfig,
    seed: u64,
) -> Result<WalkAndMap> {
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
        HeightConfig {
            camera_height_m: sim.config.walk.camera_height_m,
            ..HeightConfig::default()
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
    Ok(WalkAndMap {
        sim,
        poses,
        rendered,
        rgbd,
        map,
    })
}

/// The frame whose global embedding matches `query` best (frame retrieval without a map).
fn best_frame(frame_globals: &[Vec<f32>], query: &[f32]) -> Option<usize> {
    frame_globals
        .iter()
        .enumerate()
        .map(|(i, g)| (i, g.iter().zip(query).map(|(a, b)| a * b).sum::<f32>()))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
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
    let WalkAndMap {
        sim,
        poses,
        rendered,
        rgbd,
        map,
    } = walk_and_map(library, model, vl, cfg, seed)?;

    let mut classes: Vec<ObjectClass> = sim.layout.objects.iter().map(|o| o.class).collect();
    classes.sort();
    classes.dedup();
    let max_n = *CANDIDATE_COUNTS.last().unwrap_or(&1);
    // Every candidate up to the ambiguity study's largest N, whatever its score.
    let query_cfg = |negatives: Vec<String>, mode| QueryConfig {
        threshold: f32::NEG_INFINITY,
        max_candidates: max_n,
        ..QueryConfig::for_model(vl, Some(negatives), Some(mode))
    };
    let with_neg = Searcher::new(vl, query_cfg(cfg.negatives.clone(), cfg.score))?;
    // Cosine ignores negatives, but one is kept: the similarities come from one GEMM over [query, negatives],
    // and a product of another row count may round the query's row differently (the published figures were
    // computed so).
    let no_neg = Searcher::new(vl, query_cfg(vec!["things".into()], ScoreMode::Cosine))?;
    let start = crate::planning::start_position_m(&map, None)?;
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
        let retrieval = best_frame(&frame_globals, &query_embedding)
            .map(|i| frame_centre_point(&rendered[i], &sim, &poses[i]));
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
