//! `lernr eval --image-queries`: where was this picture taken? On held-out apartments, each map is built from
//! one walk and queried with frames of a second, independent walk through the same apartment (its own walk
//! seed) that the map never saw; success = position error < [`IMAGE_SUCCESS_POSITION_M`] and heading error
//! < [`IMAGE_SUCCESS_HEADING_DEG`].
//!
//! Methods on the same queries: the RNR-latent localizer ([`crate::query::locate`]), the vision-language
//! picture query (where things like the picture are; position only), the map frame whose global embedding is
//! nearest (its pose) and a random observed cell with a random heading. Foreign queries — the next
//! apartment's queries against this map — measure how well the confidence rejects pictures from elsewhere.

use rayon::prelude::*;
use serde::Serialize;

use super::*;
use crate::core::geometry::pose::yaw_of;
use crate::models::locator::LocatorNet;
use crate::query::locate::{
    angle_difference, location_picture, LocateConfig, Location, Locator, QueryPatch,
};
use crate::sim::walk::exploration_walk;

/// Position error below which a query is localized, metres.
pub const IMAGE_SUCCESS_POSITION_M: f64 = 1.0;
/// Heading error below which a query is localized, degrees.
pub const IMAGE_SUCCESS_HEADING_DEG: f64 = 30.0;
/// Queries per apartment.
pub const DEFAULT_IMAGE_QUERIES: usize = 10;
/// The query walk's seed is the layout seed plus this.
pub(crate) const QUERY_WALK_SEED_OFFSET: u64 = 1_000_003;
/// Frames of the query walk queries are drawn from.
pub(crate) const QUERY_WALK_FRAMES: usize = 400;
/// The query walk's first frames are not drawn: its first look around (36 turns) stands where the map's walk
/// started, and sees what the map saw from there.
pub(crate) const QUERY_SKIP_FRAMES: usize = 40;

/// The ways a picture is localized, all scored on the same queries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageMethod {
    /// Cross-correlation of the query's RNR latents (and geometry) with the map's, training-free.
    RnrLocator,
    /// The same correlation on features of the learned key and query encoders.
    LearnedLocator,
    /// The map's vision-language picture query (cosine): where things like the picture are; no heading.
    VlPictureQuery,
    /// The pose of the map frame whose global embedding matches the picture best.
    NearestFrame,
    /// A uniformly random observed cell, a uniformly random heading.
    RandomCell,
}

impl ImageMethod {
    pub const ALL: [ImageMethod; 5] = [
        ImageMethod::LearnedLocator,
        ImageMethod::RnrLocator,
        ImageMethod::VlPictureQuery,
        ImageMethod::NearestFrame,
        ImageMethod::RandomCell,
    ];
    pub fn name(self) -> &'static str {
        match self {
            ImageMethod::RnrLocator => "RNR latents, cross-correlation (training-free)",
            ImageMethod::LearnedLocator => "RNR latents, learned encoders + cross-correlation",
            ImageMethod::VlPictureQuery => "vision-language picture query (position only)",
            ImageMethod::NearestFrame => "nearest map frame by global embedding",
            ImageMethod::RandomCell => "random observed cell and heading",
        }
    }
}

/// One query answered by one method.
#[derive(Debug, Clone, Serialize)]
pub struct ImageEpisode {
    pub seed: u64,
    /// Frame of the query walk.
    pub frame: usize,
    pub method: ImageMethod,
    /// True camera `(x, z)` (map frame, metres) and yaw (radians).
    pub truth: (f64, f64, f64),
    /// Answer `(x, z)` and yaw (None: the method gives no heading).
    pub position_m: (f64, f64),
    pub yaw_rad: Option<f64>,
    pub position_error_m: f64,
    /// Degrees; None without a heading.
    pub heading_error_deg: Option<f64>,
    /// Position and heading within the thresholds.
    pub success: bool,
    /// Position within the threshold.
    pub position_success: bool,
    /// The method's confidence (locator: its score).
    pub confidence: Option<f32>,
}

/// Settings of the image-query evaluation.
#[derive(Debug, Clone)]
pub struct ImageEvalConfig {
    /// Scenes, seeds, split, map walk length, grid and batch as the object-goal evaluation.
    pub scenes: EvalConfig,
    /// Queries per apartment.
    pub queries: usize,
    pub locate: LocateConfig,
}

/// How one localizer's confidence separates true queries from foreign ones.
#[derive(Debug, Clone, Serialize)]
pub struct ConfidenceReport {
    pub method: ImageMethod,
    /// Scores of the true apartment's queries and of the next apartment's (foreign).
    pub true_queries: Quantiles,
    pub foreign_queries: Quantiles,
    /// Every foreign query's score.
    pub foreign_scores: Vec<f32>,
    /// The threshold: the localizer's `min_confidence`.
    pub threshold: f32,
    /// Shares of foreign and of true queries scoring below it.
    pub foreign_rejected: f64,
    pub true_rejected: f64,
    /// Median seconds of one query: encoding and search, and the search alone.
    pub median_locate_s: f64,
    pub median_search_s: f64,
}

/// Summary of one method.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ImageSummary {
    pub queries: usize,
    pub success: f64,
    pub position_success: f64,
    pub median_position_error_m: f64,
    /// None for methods without a heading.
    pub median_heading_error_deg: Option<f64>,
}

/// Quantiles of a distribution: 10, 25, 50, 75, 90 %.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Quantiles {
    pub count: usize,
    pub q10: f64,
    pub q25: f64,
    pub q50: f64,
    pub q75: f64,
    pub q90: f64,
}

/// What the image-query evaluation measured.
#[derive(Debug, Clone, Serialize)]
pub struct ImageEvalReport {
    pub seeds: Vec<u64>,
    pub split: Split,
    pub map_frames: usize,
    pub queries_per_scene: usize,
    pub locate: LocateConfig,
    pub episodes: Vec<ImageEpisode>,
    pub summary: Vec<(ImageMethod, ImageSummary)>,
    /// Per localizer: its confidence on true and foreign queries, and its speed.
    pub confidence: Vec<ConfidenceReport>,
    pub seconds: f64,
    /// Pictures of failed locator queries; not serialised.
    #[serde(skip)]
    pub failures: Vec<(String, image::RgbImage)>,
}

/// One apartment: the map (RNR channels only, for the foreign queries) and its encoded queries.
struct SceneQueries {
    map: LatentMap,
    queries: Vec<QueryPatch>,
    episodes: Vec<ImageEpisode>,
    /// Per localizer: seconds of each query (encoding and search), and of the search alone.
    timings: Vec<(ImageMethod, Vec<f64>, Vec<f64>)>,
    failures: Vec<(String, image::RgbImage)>,
}

/// The localizers evaluated: the training-free one, and the learned one when `net` is given.
fn localizers(net: Option<&LocatorNet>) -> Vec<(ImageMethod, Option<&LocatorNet>)> {
    let mut out = Vec::new();
    if let Some(net) = net {
        out.push((ImageMethod::LearnedLocator, Some(net)));
    }
    out.push((ImageMethod::RnrLocator, None));
    out
}

fn make_locator<'m>(
    map: &'m LatentMap,
    cfg: LocateConfig,
    net: Option<&'m LocatorNet>,
) -> Result<Locator<'m>> {
    match net {
        Some(net) => Locator::learned(map, cfg, net),
        None => Locator::new(map, cfg),
    }
}

fn quantiles(values: &[f64]) -> Quantiles {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return Quantiles::default();
    }
    let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    Quantiles {
        count: v.len(),
        q10: at(0.1),
        q25: at(0.25),
        q50: at(0.5),
        q75: at(0.75),
        q90: at(0.9),
    }
}

fn median(values: &[f64]) -> f64 {
    quantiles(values).q50
}

/// Runs the evaluation: every apartment of `cfg.scenes` (`parallel` at a time) mapped and queried, then the
/// foreign queries; `progress(done, total)` after each apartment.
pub fn evaluate_image_queries(
    library: &AssetLibrary,
    model: &RnrModel,
    vl: &dyn VisionLanguage,
    net: Option<&LocatorNet>,
    cfg: &ImageEvalConfig,
    parallel: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<ImageEvalReport> {
    use crate::Error;
    let sc = &cfg.scenes;
    check_request(sc.scenes, sc.frames, None)?;
    if cfg.queries == 0 {
        return Err(Error::Config("ask for at least one query per scene".into()));
    }
    let started = std::time::Instant::now();
    let seeds: Vec<u64> = (0..sc.scenes as u64).map(|i| sc.first_seed + i).collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(parallel.clamp(1, sc.scenes))
        .build()
        .map_err(|e| Error::Config(format!("cannot start the scene threads: {e}")))?;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Result<SceneQueries>> = pool.install(|| {
        seeds
            .par_iter()
            .map(|&seed| {
                let r = image_queries_scene(library, model, vl, net, cfg, seed)
                    .map_err(|e| e.context(format!("scene {seed}")));
                let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(n, sc.scenes);
                r
            })
            .collect()
    });
    let scenes = results.into_iter().collect::<Result<Vec<_>>>()?;
    // Foreign queries: the next apartment's pictures against each map; each localizer's own threshold.
    let mut foreign: Vec<(ImageMethod, f32, Vec<f32>)> = Vec::new();
    for (method, net) in localizers(net) {
        let mut scores = Vec::new();
        let mut threshold = None;
        for (i, scene) in scenes.iter().enumerate() {
            let locator = make_locator(&scene.map, cfg.locate, net)?;
            threshold.get_or_insert(locator.min_confidence());
            if scenes.len() > 1 {
                let other = &scenes[(i + 1) % scenes.len()];
                for q in other.queries.iter().filter(|q| !q.is_empty()) {
                    scores.push(locator.locate(q)?.confidence);
                }
            }
        }
        foreign.push((method, threshold.unwrap_or(f32::NAN), scores));
    }
    let mut episodes = Vec::new();
    let mut failures = Vec::new();
    let mut timings: Vec<(ImageMethod, Vec<f64>, Vec<f64>)> = Vec::new();
    for s in scenes {
        episodes.extend(s.episodes);
        failures.extend(s.failures);
        for (m, a, b) in s.timings {
            match timings.iter_mut().find(|t| t.0 == m) {
                Some(t) => {
                    t.1.extend(a);
                    t.2.extend(b);
                }
                None => timings.push((m, a, b)),
            }
        }
    }
    let summary = ImageMethod::ALL
        .iter()
        .filter(|&&m| episodes.iter().any(|e| e.method == m))
        .map(|&m| {
            let list: Vec<&ImageEpisode> = episodes.iter().filter(|e| e.method == m).collect();
            let n = list.len().max(1) as f64;
            let headings: Vec<f64> = list.iter().filter_map(|e| e.heading_error_deg).collect();
            let pos: Vec<f64> = list.iter().map(|e| e.position_error_m).collect();
            (
                m,
                ImageSummary {
                    queries: list.len(),
                    success: list.iter().filter(|e| e.success).count() as f64 / n,
                    position_success: list.iter().filter(|e| e.position_success).count() as f64 / n,
                    median_position_error_m: median(&pos),
                    median_heading_error_deg: (!headings.is_empty()).then(|| median(&headings)),
                },
            )
        })
        .collect();
    let confidence = foreign
        .into_iter()
        .map(|(method, threshold, foreign_scores)| {
            let true_scores: Vec<f64> = episodes
                .iter()
                .filter(|e| e.method == method)
                .filter_map(|e| e.confidence.map(f64::from))
                .collect();
            let foreign_f64: Vec<f64> = foreign_scores.iter().map(|&c| c as f64).collect();
            let below = |v: &[f64]| {
                v.iter().filter(|&&c| c < threshold as f64).count() as f64 / v.len().max(1) as f64
            };
            let (locate_s, search_s) = timings
                .iter()
                .find(|t| t.0 == method)
                .map(|t| (t.1.clone(), t.2.clone()))
                .unwrap_or_default();
            ConfidenceReport {
                method,
                true_queries: quantiles(&true_scores),
                foreign_queries: quantiles(&foreign_f64),
                threshold,
                foreign_rejected: below(&foreign_f64),
                true_rejected: below(&true_scores),
                foreign_scores,
                median_locate_s: median(&locate_s),
                median_search_s: median(&search_s),
            }
        })
        .collect();
    Ok(ImageEvalReport {
        seeds,
        split: sc.split,
        map_frames: sc.frames,
        queries_per_scene: cfg.queries,
        locate: cfg.locate,
        summary,
        confidence,
        episodes,
        seconds: started.elapsed().as_secs_f64(),
        failures,
    })
}

/// The frames of the query walk used as queries: `count` distinct frames drawn after its first look around.
pub(crate) fn query_frames(walk_len: usize, count: usize, seed: u64) -> Vec<usize> {
    let first = QUERY_SKIP_FRAMES.min(walk_len.saturating_sub(1));
    let mut pool: Vec<usize> = (first..walk_len).collect();
    let mut rng = SimRng::new(seed, 31);
    rng.shuffle(&mut pool);
    pool.truncate(count);
    pool.sort_unstable();
    pool
}

/// The queries of apartment `seed` of `sim`: `count` frames of its second walk (walk seed `seed +`
/// [`QUERY_WALK_SEED_OFFSET`], [`QUERY_WALK_FRAMES`] long, drawn by [`query_frames`]), as their frame indices,
/// `camera_to_world` poses and renders.
pub(crate) fn query_walk(
    sim: &Simulation,
    seed: u64,
    count: usize,
) -> (Vec<usize>, Vec<Pose>, Vec<RenderedFrame>) {
    let mut walk_cfg = sim.config.walk;
    walk_cfg.frames = QUERY_WALK_FRAMES;
    let walk = exploration_walk(
        &sim.layout,
        &sim.grid,
        seed + QUERY_WALK_SEED_OFFSET,
        &walk_cfg,
    );
    let picks = query_frames(walk.len(), count, seed);
    let poses: Vec<Pose> = picks
        .iter()
        .map(|&i| walk[i].camera_to_world(walk_cfg.camera_height_m))
        .collect();
    let rendered = render_all(
        &sim.world,
        &poses,
        &sim.config.intrinsics(),
        sim.config.max_depth_m,
    );
    (picks, poses, rendered)
}

fn image_queries_scene(
    library: &AssetLibrary,
    model: &RnrModel,
    vl: &dyn VisionLanguage,
    net: Option<&LocatorNet>,
    cfg: &ImageEvalConfig,
    seed: u64,
) -> Result<SceneQueries> {
    let WalkAndMap {
        sim,
        poses,
        rgbd,
        map,
        ..
    } = walk_and_map(library, model, vl, &cfg.scenes, seed)?;
    let world_to_map = rigid_inverse(&map.map_to_world);
    // The second walk: same apartment, its own seed.
    let (picks, query_poses, rendered) = query_walk(&sim, seed, cfg.queries);
    let intrinsics = sim.config.intrinsics();
    let frames: Vec<_> = rendered.par_iter().map(to_rgbd).collect();

    let methods = localizers(net);
    let locators: Vec<(ImageMethod, Locator)> = methods
        .iter()
        .map(|&(m, net)| Ok((m, make_locator(&map, cfg.locate, net)?)))
        .collect::<Result<_>>()?;
    let searcher = Searcher::new(
        vl,
        QueryConfig {
            threshold: f32::NEG_INFINITY,
            max_candidates: 1,
            ..QueryConfig::for_model(vl, None, Some(ScoreMode::Cosine))
        },
    )?;
    let frame_refs: Vec<&[f32]> = rgbd.iter().map(|f| f.rgb.as_slice()).collect();
    let (h, w) = (rgbd[0].height, rgbd[0].width);
    let frame_globals = vl.embed_frames(&frame_refs, h, w)?;
    let query_refs: Vec<&[f32]> = frames.iter().map(|f| f.rgb.as_slice()).collect();
    let query_globals = vl.embed_frames(&query_refs, h, w)?;
    let observed: Vec<usize> = (0..map.grid.num_cells())
        .filter(|&c| map.rnr_count[c] > 0)
        .collect();
    let mut rng = SimRng::new(seed, 37);
    let s = map.grid.size_cells;

    let mut episodes = Vec::new();
    let mut queries = Vec::new();
    let mut timings: Vec<(ImageMethod, Vec<f64>, Vec<f64>)> = methods
        .iter()
        .map(|&(m, _)| (m, Vec::new(), Vec::new()))
        .collect();
    let mut failures = Vec::new();
    for (k, (&frame_index, frame)) in picks.iter().zip(&frames).enumerate() {
        let camera_to_map = world_to_map * query_poses[k];
        let truth = (
            camera_to_map[(0, 3)],
            camera_to_map[(2, 3)],
            yaw_of(&camera_to_map),
        );
        let episode = |method, position_m: (f64, f64), yaw: Option<f64>, confidence| {
            let position_error_m = (position_m.0 - truth.0).hypot(position_m.1 - truth.1);
            let heading_error_deg = yaw.map(|y| angle_difference(y, truth.2).to_degrees());
            let position_success = position_error_m < IMAGE_SUCCESS_POSITION_M;
            ImageEpisode {
                seed,
                frame: frame_index,
                method,
                truth,
                position_m,
                yaw_rad: yaw,
                position_error_m,
                heading_error_deg,
                success: position_success
                    && heading_error_deg.is_some_and(|e| e < IMAGE_SUCCESS_HEADING_DEG),
                position_success,
                confidence,
            }
        };
        // The localizers: encoding and search timed (the encoding is the same for both).
        let t0 = std::time::Instant::now();
        let patch =
            QueryPatch::from_frame(model, &map, frame, intrinsics, cfg.locate.query_range_m)?;
        let encode_s = t0.elapsed().as_secs_f64();
        for (i, (method, locator)) in locators.iter().enumerate() {
            let t1 = std::time::Instant::now();
            let location: Option<Location> = if patch.is_empty() {
                None
            } else {
                Some(locator.locate(&patch)?)
            };
            let search_s = t1.elapsed().as_secs_f64();
            match location.as_ref().and_then(|l| l.best().map(|b| (l, b))) {
                Some((l, best)) => {
                    timings[i].1.push(encode_s + search_s);
                    timings[i].2.push(search_s);
                    let e = episode(
                        *method,
                        best.position_m,
                        Some(best.yaw_rad),
                        Some(l.confidence),
                    );
                    // Pictures of the better localizer's failures (the first listed).
                    if !e.success && i == 0 {
                        let title = format!(
                            "seed {seed} frame {frame_index}: {:.1} m, {:.0} deg, score {:.2}",
                            e.position_error_m,
                            e.heading_error_deg.unwrap_or(0.0),
                            l.confidence
                        );
                        failures.push((
                            format!("{seed}-{frame_index}.png"),
                            location_picture(&map, l, Some(&patch), Some(truth), &title),
                        ));
                    }
                    episodes.push(e);
                }
                // Nothing within range (a blank wall beyond it): the robot knows nothing better than where
                // the map started.
                None => episodes.push(episode(*method, (0.0, 0.0), Some(0.0), Some(0.0))),
            }
        }
        // The vision-language picture query.
        let label = format!("frame {frame_index}");
        let vl_result = searcher.search_embedding(
            &map,
            &label,
            &query_globals[k],
            ScoreMode::Cosine,
            (0.0, 0.0),
        )?;
        let vl_pos = vl_result.goal().map_or((0.0, 0.0), |g| g.position_m);
        episodes.push(episode(ImageMethod::VlPictureQuery, vl_pos, None, None));
        // The nearest map frame.
        let (nx, nz, nyaw) = match best_frame(&frame_globals, &query_globals[k]) {
            Some(i) => {
                let p = world_to_map * poses[i];
                (p[(0, 3)], p[(2, 3)], yaw_of(&p))
            }
            None => (0.0, 0.0, 0.0),
        };
        episodes.push(episode(
            ImageMethod::NearestFrame,
            (nx, nz),
            Some(nyaw),
            None,
        ));
        // A random observed cell and heading.
        let cell = observed[rng.index(observed.len())];
        let random_pos = map.grid.cell_center_m(cell / s, cell % s);
        let random_yaw = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
        episodes.push(episode(
            ImageMethod::RandomCell,
            random_pos,
            Some(random_yaw),
            None,
        ));
        queries.push(patch);
    }
    let mut map = map;
    map.vl = None;
    Ok(SceneQueries {
        map,
        queries,
        episodes,
        timings,
        failures,
    })
}

impl ImageEvalReport {
    /// The tables of `results.md`.
    pub fn markdown(&self) -> String {
        let mut md = String::new();
        md.push_str(&format!(
            "# Image-goal localization: {} apartments (seeds {}–{}, {} split), {} queries each from an independent walk\n\n",
            self.seeds.len(),
            self.seeds.first().copied().unwrap_or(0),
            self.seeds.last().copied().unwrap_or(0),
            self.split.name(),
            self.queries_per_scene
        ));
        md.push_str(&format!(
            "Maps from {}-frame walks; success = position error < {} m and heading error < {}°.\n\n",
            self.map_frames, IMAGE_SUCCESS_POSITION_M, IMAGE_SUCCESS_HEADING_DEG
        ));
        md.push_str("| method | queries | success | position < 1 m | median position error | median heading error |\n");
        md.push_str("|---|---:|---:|---:|---:|---:|\n");
        for (m, s) in &self.summary {
            md.push_str(&format!(
                "| {} | {} | {:.3} | {:.3} | {:.2} m | {} |\n",
                m.name(),
                s.queries,
                s.success,
                s.position_success,
                s.median_position_error_m,
                s.median_heading_error_deg
                    .map_or("—".to_string(), |h| format!("{h:.1}°"))
            ));
        }
        let q = |x: &Quantiles| {
            format!(
                "{} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3}",
                x.count, x.q10, x.q25, x.q50, x.q75, x.q90
            )
        };
        md.push_str("\n## Confidence of the localizers (their scores)\n\n");
        md.push_str("| localizer | queries | count | 10% | 25% | 50% | 75% | 90% |\n|---|---|---:|---:|---:|---:|---:|---:|\n");
        for c in &self.confidence {
            md.push_str(&format!(
                "| {} | from this apartment | {} |\n",
                c.method.name(),
                q(&c.true_queries)
            ));
            md.push_str(&format!(
                "| {} | from the next apartment (foreign) | {} |\n",
                c.method.name(),
                q(&c.foreign_queries)
            ));
        }
        md.push_str("\n| localizer | threshold | foreign rejected | true rejected | median query (encode + search) | search alone |\n|---|---:|---:|---:|---:|---:|\n");
        for c in &self.confidence {
            md.push_str(&format!(
                "| {} | {:.2} | {:.1}% | {:.1}% | {:.3} s | {:.3} s |\n",
                c.method.name(),
                c.threshold,
                100.0 * c.foreign_rejected,
                100.0 * c.true_rejected,
                c.median_locate_s,
                c.median_search_s
            ));
        }
        md.push_str(&format!(
            "\n{} headings, query range {} m.\n",
            self.locate.headings, self.locate.query_range_m
        ));
        md
    }
}
