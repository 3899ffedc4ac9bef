//! `lernr eval` as a pipeline: the defaults, the request checks, every scene and the previews, the failure
//! pictures.

use rayon::prelude::*;

use super::*;
use crate::core::geometry::GridSpec;
use crate::models::RnrModel;
use crate::query::QueryConfig;
use crate::sim::catalog::AssetLibrary;
use crate::sim::classes::Split;
use crate::vl::VisionLanguage;
use crate::Result;

/// `lernr eval`'s defaults: scenes, the first layout seed (the test apartments; 8000 is the validation set),
/// walk length, scenes at a time.
pub const DEFAULT_EVAL_SCENES: usize = 10;
pub const DEFAULT_EVAL_FIRST_SEED: u64 = 7000;
pub const DEFAULT_EVAL_FRAMES: usize = 500;
pub const DEFAULT_PARALLEL_SCENES: usize = 2;

/// Frames per encoder batch of an evaluation's map builds.
pub(crate) const DEFAULT_EVAL_BATCH: usize = 8;

impl EvalConfig {
    /// `scenes` scenes from `first_seed` on, `frames` per walk, queried with `vl`'s own channel mode (dense for
    /// the household model, global for CLIP; `lernr eval --vl-mode` defaults to dense for both), negatives and score ([`crate::query::QueryConfig::for_model`]), on the default grid.
    pub fn for_model(
        vl: &dyn VisionLanguage,
        scenes: usize,
        first_seed: u64,
        split: Split,
        frames: usize,
    ) -> Self {
        let query = QueryConfig::for_model(vl, None, None);
        EvalConfig {
            scenes,
            first_seed,
            split,
            frames,
            vl_mode: vl.default_vl_mode(),
            negatives: query.negatives,
            score: query.mode,
            grid: GridSpec::default(),
            batch: DEFAULT_EVAL_BATCH,
        }
    }
}

/// Refuses an evaluation of no scene, of walks without frames, or with an empty list of negatives (`None`:
/// the model's own, not known yet) — before anything is loaded.
pub fn check_request(scenes: usize, frames: usize, negatives: Option<&[String]>) -> Result<()> {
    if scenes == 0 || frames == 0 {
        return Err(crate::Error::Config(
            "--scenes and --frames must be at least 1".into(),
        ));
    }
    if negatives.is_some_and(|n| n.is_empty()) {
        return Err(crate::Error::Config(
            "give at least one negative prompt (the no-negatives variant is always evaluated too)"
                .into(),
        ));
    }
    Ok(())
}

/// How [`evaluate`] runs beyond what each scene measures.
#[derive(Debug, Clone)]
pub struct EvalRun {
    /// Scenes evaluated at the same time (memory: ~0.5 GB each); each scene's own work uses the global pool.
    pub parallel: usize,
    /// Also plan paths to the successful ObjectNav-class goals and check them against the simulator
    /// (`check_previews`).
    pub previews: Option<crate::tasks::go::GoConfig>,
    /// With previews: also the best view from any end the path could have taken (an upper bound).
    pub preview_bound: bool,
}

/// Where [`evaluate`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalProgress {
    /// `done` of `total` scenes evaluated.
    Scenes { done: usize, total: usize },
    /// Previews of `done` of `total` scenes checked.
    Previews { done: usize, total: usize },
}

/// `lernr eval` as a pipeline: every scene of `cfg` simulated, mapped and queried ([`evaluate_scene`],
/// `run.parallel` at a time), then with `run.previews` the previews checked; the report of it all.
pub fn evaluate(
    library: &AssetLibrary,
    model: &RnrModel,
    vl: &dyn VisionLanguage,
    cfg: &EvalConfig,
    run: &EvalRun,
    progress: &(dyn Fn(EvalProgress) + Sync),
) -> Result<EvalReport> {
    use crate::Error;
    check_request(cfg.scenes, cfg.frames, Some(&cfg.negatives))?;
    let started = std::time::Instant::now();
    let seeds: Vec<u64> = (0..cfg.scenes as u64).map(|i| cfg.first_seed + i).collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(run.parallel.clamp(1, cfg.scenes))
        .build()
        .map_err(|e| Error::Config(format!("cannot start the scene threads: {e}")))?;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Result<SceneResult>> = pool.install(|| {
        seeds
            .par_iter()
            .map(|&seed| {
                let r = evaluate_scene(library, model, vl, cfg, seed);
                let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(EvalProgress::Scenes {
                    done: n,
                    total: cfg.scenes,
                });
                r
            })
            .collect()
    });
    let scenes = results
        .into_iter()
        .zip(&seeds)
        .map(|(r, seed)| r.map_err(|e| e.context(format!("scene {seed}"))))
        .collect::<Result<Vec<_>>>()?;
    let mut report = EvalReport::new(
        cfg,
        &vl.identity().backend,
        scenes,
        started.elapsed().as_secs_f64(),
    );
    if let Some(go_cfg) = &run.previews {
        let total = report.scenes.len();
        for (k, scene) in report.scenes.iter().enumerate() {
            let checks = check_previews(library, model, vl, cfg, go_cfg, scene, run.preview_bound)
                .map_err(|e| e.context(format!("previews of scene {}", scene.seed)))?;
            report.previews.extend(checks);
            progress(EvalProgress::Previews { done: k + 1, total });
        }
        report.seconds = started.elapsed().as_secs_f64();
    }
    Ok(report)
}

impl EvalReport {
    /// A picture of every failed map query (method [`Method::Map`]): the map's scores, the class's footprints
    /// and the goal, named `SEED-CLASS.png`.
    pub fn failure_pictures(&self) -> Vec<(String, image::RgbImage)> {
        let mut out = Vec::new();
        for scene in &self.scenes {
            let (Some(map), Some(layout)) = (&scene.map, &scene.layout) else {
                continue;
            };
            for e in scene
                .episodes
                .iter()
                .filter(|e| e.method == Method::Map && !e.score.success)
            {
                let Some((_, scores)) = scene.heatmaps.iter().find(|(c, _)| *c == e.class) else {
                    continue;
                };
                let title = format!(
                    "{} seed {} d {:.1} m",
                    e.class.phrase(),
                    scene.seed,
                    e.score.distance_m
                );
                let img = episode_picture(
                    map,
                    scores,
                    &class_footprints(layout, e.class),
                    e.goal_xz,
                    false,
                    &title,
                );
                out.push((format!("{}-{}.png", scene.seed, e.class.name()), img));
            }
        }
        out
    }
}
