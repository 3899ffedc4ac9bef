//! Training the learned localizer (`lernr train-locator`): the key and query encoders of
//! [`crate::models::locator::LocatorNet`] on simulated training apartments.
//!
//! Data: per apartment (train split, layout seeds `first_seed…`), the map of one walk and queries from a
//! second, independent walk through the same apartment (its own walk seed, the first look around skipped, as
//! `lernr eval --image-queries`), each with its true cell and the nearest of the coarse headings.
//! Objective: for each query, a softmax over candidate poses — the true pose first, then the training-free
//! localizer's best wrong poses (hard negatives, mined once: more than 1 m or 30° from the truth) and random
//! poses over the observed area (drawn afresh every step) — of `temperature ×` the normalised
//! cross-correlation of the learned features ([`crate::query::locate`]'s score, differentiable here);
//! cross-entropy on the true pose. AdamW with cosine decay; one apartment's map and `batch` of its queries per
//! step.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Module, Tensor, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::core::error::{Error, Result};
use crate::core::geometry::pose::{rigid_inverse, yaw_of};
use crate::core::geometry::GridSpec;
use crate::core::rng::SimRng;
use crate::map::{FusionMode, HeightConfig, MapBuilder};
use crate::models::locator::{
    LocatorNet, LocatorNetConfig, LOCATOR_CONFIG_FILE, LOCATOR_WEIGHTS_FILE,
};
use crate::models::RnrModel;
use crate::query::locate::learned::{
    key_features, map_grid, query_features, query_grid, GridInput,
};
use crate::query::locate::{
    angle_difference, coarse_search, heading_yaw, rotate_offset, LocateConfig, Locator, QueryPatch,
};
use crate::sim::catalog::AssetLibrary;
use crate::sim::classes::Split;
use crate::sim::scene::{prepare, to_rgbd, SimConfig};
use crate::tasks::eval::query_walk;

/// The training record written beside the weights.
pub const LOCATOR_RECIPE_FILE: &str = "recipe.json";

/// Everything that decides what `lernr train-locator` trains (`Default`: the command's defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocatorRecipe {
    /// Seed of the initialisation and the batches.
    pub seed: u64,
    /// Training apartments: train-split layout seeds `first_seed`, `first_seed + 1`, …
    pub scenes: usize,
    pub first_seed: u64,
    /// Walk length of each training map.
    pub map_frames: usize,
    /// Queries per apartment (from the independent walk).
    pub queries: usize,
    pub epochs: usize,
    /// Queries per step (all from one apartment).
    pub batch: usize,
    pub learning_rate: f64,
    pub weight_decay: f64,
    /// Hard negatives per query (mined with the training-free localizer).
    pub hard_negatives: usize,
    /// Random negatives per query and step.
    pub random_negatives: usize,
    /// Every this many epochs the hard negatives are mined again with the network being trained (its own
    /// best wrong poses); 0: only the training-free localizer's, once.
    #[serde(default)]
    pub remine_every: usize,
    /// Scale of the scores in the softmax.
    pub temperature: f32,
    pub net: LocatorNetConfig,
    /// The search the localizer is trained for (headings, query range).
    pub headings: usize,
    pub query_range_m: f64,
}

impl Default for LocatorRecipe {
    fn default() -> Self {
        let locate = LocateConfig::default();
        LocatorRecipe {
            seed: 0,
            scenes: 24,
            first_seed: 20_000,
            map_frames: 500,
            queries: 40,
            epochs: 12,
            batch: 8,
            learning_rate: 2e-3,
            weight_decay: 1e-4,
            hard_negatives: 64,
            random_negatives: 64,
            remine_every: 3,
            temperature: 16.0,
            net: LocatorNetConfig::default(),
            headings: locate.headings,
            query_range_m: locate.query_range_m,
        }
    }
}

/// One training query.
struct TrainQuery {
    grid: GridInput,
    offsets: Vec<[i32; 2]>,
    /// True camera cell and coarse heading index.
    truth: (i64, i64, usize),
    /// Hard negatives `(row, col, heading)`.
    hard: Vec<(i64, i64, usize)>,
}

/// One training apartment: its map as the key encoder's grid and its queries.
pub struct LocatorScene {
    pub seed: u64,
    size: usize,
    cell_m: f64,
    map_grid: GridInput,
    /// Per grid cell of the map: its slot among the observed cells, or `None`.
    slot: Vec<Option<u32>>,
    observed: usize,
    /// Observed cells `(row, col)`, for random negatives.
    observed_cells: Vec<(i64, i64)>,
    /// The same as grid indices `row · S + col`, ascending.
    observed_index: Vec<usize>,
    queries: Vec<TrainQuery>,
}

impl LocatorScene {
    /// Number of queries.
    pub fn len(&self) -> usize {
        self.queries.len()
    }

    /// Whether it has no query.
    pub fn is_empty(&self) -> bool {
        self.queries.is_empty()
    }
}

/// Simulates, maps and queries training apartment `seed`.
pub fn locator_scene(
    library: &AssetLibrary,
    model: &RnrModel,
    recipe: &LocatorRecipe,
    seed: u64,
) -> Result<LocatorScene> {
    let mut sim_cfg = SimConfig {
        seed,
        split: Split::Train,
        ..SimConfig::default()
    };
    sim_cfg.walk.frames = recipe.map_frames;
    let sim = prepare(library, &sim_cfg)?;
    let frames = sim.camera_frames();
    let intrinsics = sim.config.intrinsics();
    let mut builder = MapBuilder::new(
        model,
        intrinsics,
        &frames[0].1,
        GridSpec::default(),
        HeightConfig {
            camera_height_m: sim.config.walk.camera_height_m,
            ..HeightConfig::default()
        },
        FusionMode::Mean,
    )?;
    for chunk in frames.chunks(8) {
        builder.add_frames(chunk)?;
    }
    let map = builder.finish();
    drop(frames);
    let locate = LocateConfig {
        headings: recipe.headings,
        query_range_m: recipe.query_range_m,
        ..LocateConfig::default()
    };
    let locator = Locator::new(&map, locate)?;
    let (observed, grid) = map_grid(&map, locator.normalizer());
    let s = map.grid.size_cells;
    let mut slot = vec![None; grid.rows * grid.cols];
    for (k, &local) in grid.cells.iter().enumerate() {
        slot[local] = Some(k as u32);
    }
    let observed_cells: Vec<(i64, i64)> = observed
        .iter()
        .map(|&c| ((c / s) as i64, (c % s) as i64))
        .collect();
    // The independent walk, as the evaluation draws it.
    let (_, poses, rendered) = query_walk(&sim, seed, recipe.queries);
    let world_to_map = rigid_inverse(&map.map_to_world);
    let mut queries = Vec::new();
    for (frame, pose) in rendered.iter().zip(&poses) {
        let patch = QueryPatch::from_frame(
            model,
            &map,
            &to_rgbd(frame),
            intrinsics,
            recipe.query_range_m,
        )?;
        if patch.is_empty() {
            continue;
        }
        let c2m = world_to_map * pose;
        let Some((r, c)) = map.grid.cell_of(c2m[(0, 3)] as f32, c2m[(2, 3)] as f32) else {
            continue;
        };
        let yaw = yaw_of(&c2m);
        let h = ((yaw / heading_yaw(1, recipe.headings)).round() as i64)
            .rem_euclid(recipe.headings as i64) as usize;
        let truth = (r as i64, c as i64, h);
        let (area, scores) = locator.coarse_scores(&patch)?;
        let hard = hard_negatives(&area, &scores, recipe, truth, map.grid.cell_size_m);
        queries.push(TrainQuery {
            grid: query_grid(&patch, locator.normalizer()),
            offsets: patch.offsets_cells.clone(),
            truth,
            hard,
        });
    }
    Ok(LocatorScene {
        seed,
        size: s,
        observed: observed.len(),
        cell_m: map.grid.cell_size_m,
        map_grid: grid,
        slot,
        observed_cells,
        observed_index: observed,
        queries,
    })
}

/// Whether pose `(r, c, h)` would count as a success for the truth (within 1 m and 30°).
fn near_truth(
    pose: (i64, i64, usize),
    truth: (i64, i64, usize),
    headings: usize,
    cell_m: f64,
) -> bool {
    let d = ((pose.0 - truth.0) as f64).hypot((pose.1 - truth.1) as f64) * cell_m;
    let a = angle_difference(
        heading_yaw(pose.2, headings),
        heading_yaw(truth.2, headings),
    );
    d < 1.0 && a.to_degrees() < 30.0
}

/// The best-scoring wrong poses of the training-free search.
fn hard_negatives(
    area: &[usize; 4],
    scores: &[f32],
    recipe: &LocatorRecipe,
    truth: (i64, i64, usize),
    cell_m: f64,
) -> Vec<(i64, i64, usize)> {
    let [r0, r1, c0, c1] = *area;
    let cols = c1 - c0 + 1;
    let per = (r1 - r0 + 1) * cols;
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    let mut out = Vec::new();
    for k in order {
        if out.len() >= recipe.hard_negatives {
            break;
        }
        let (h, rem) = (k / per, k % per);
        let pose = ((r0 + rem / cols) as i64, (c0 + rem % cols) as i64, h);
        if !near_truth(pose, truth, recipe.headings, cell_m) {
            out.push(pose);
        }
    }
    out
}

/// The training apartments, `parallel` at a time; `progress(done, total)` after each.
pub fn locator_data(
    library: &AssetLibrary,
    model: &RnrModel,
    recipe: &LocatorRecipe,
    parallel: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<LocatorScene>> {
    let seeds: Vec<u64> = (0..recipe.scenes as u64)
        .map(|i| recipe.first_seed + i)
        .collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(parallel.clamp(1, recipe.scenes.max(1)))
        .build()
        .map_err(|e| Error::Config(format!("cannot start the scene threads: {e}")))?;
    let done = std::sync::atomic::AtomicUsize::new(0);
    pool.install(|| {
        seeds
            .par_iter()
            .map(|&seed| {
                let r = locator_scene(library, model, recipe, seed)
                    .map_err(|e| e.context(format!("training scene {seed}")));
                let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(n, recipe.scenes);
                r
            })
            .collect()
    })
}

/// Per step: the mean loss and the share of queries whose true pose scored highest among the candidates.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LocatorStep {
    pub epoch: usize,
    pub step: usize,
    pub loss: f32,
    pub top1: f32,
}

/// Trains the encoders on `scenes`; `progress` after every step.
pub fn train_locator(
    scenes: &mut [LocatorScene],
    recipe: &LocatorRecipe,
    progress: &dyn Fn(&LocatorStep, usize),
) -> Result<(VarMap, LocatorNet, Vec<LocatorStep>)> {
    if scenes.iter().all(|s| s.is_empty()) {
        return Err(Error::Training("no training query".into()));
    }
    let device = Device::Cpu;
    let vm = VarMap::new();
    let net = LocatorNet::new(
        VarBuilder::from_varmap(&vm, DType::F32, &device),
        &recipe.net,
    )?;
    super::household::seeded_init(&vm, recipe.seed)?;
    let mut opt = AdamW::new(
        vm.all_vars(),
        ParamsAdamW {
            lr: recipe.learning_rate,
            weight_decay: recipe.weight_decay,
            ..Default::default()
        },
    )?;
    let mut rng = SimRng::new(recipe.seed, 41);
    // Steps: every apartment's queries in batches, apartments in a fresh order each epoch.
    let per_epoch: usize = scenes
        .iter()
        .map(|s| s.len().div_ceil(recipe.batch.max(1)))
        .sum();
    let total = (per_epoch * recipe.epochs).max(1);
    let mut log = Vec::with_capacity(total);
    let mut step = 0;
    for epoch in 0..recipe.epochs {
        if recipe.remine_every > 0 && epoch > 0 && epoch % recipe.remine_every == 0 {
            scenes
                .par_iter_mut()
                .try_for_each(|scene| remine(&net, scene, recipe))?;
        }
        let mut batches: Vec<(usize, Vec<usize>)> = Vec::new();
        for (i, s) in scenes.iter().enumerate() {
            let mut order: Vec<usize> = (0..s.len()).collect();
            rng.shuffle(&mut order);
            for chunk in order.chunks(recipe.batch.max(1)) {
                batches.push((i, chunk.to_vec()));
            }
        }
        rng.shuffle(&mut batches);
        for (scene, members) in batches {
            let frac = step as f64 / total as f64;
            opt.set_learning_rate(
                recipe.learning_rate * 0.5 * (1.0 + (std::f64::consts::PI * frac).cos()),
            );
            let (loss, top1) = batch_loss(&net, &scenes[scene], &members, recipe, &mut rng)?;
            opt.backward_step(&loss)?;
            let entry = LocatorStep {
                epoch,
                step,
                loss: loss.to_scalar::<f32>()?,
                top1,
            };
            progress(&entry, total);
            log.push(entry);
            step += 1;
        }
    }
    Ok((vm, net, log))
}

/// New hard negatives for every query of `scene`: the best wrong poses of the full search with `net`'s
/// features.
fn remine(net: &LocatorNet, scene: &mut LocatorScene, recipe: &LocatorRecipe) -> Result<()> {
    let keys = key_features(net, &scene.map_grid)?;
    for q in &mut scene.queries {
        let feats = query_features(net, &q.grid)?;
        let (area, scores) = coarse_search(
            scene.size,
            scene.observed_index.clone(),
            keys.clone(),
            &q.offsets,
            &feats,
            recipe.headings,
        );
        q.hard = hard_negatives(&area, &scores, recipe, q.truth, scene.cell_m);
    }
    Ok(())
}

/// The mean cross-entropy of `members`' queries of `scene` and their top-1 rate among the candidates.
fn batch_loss(
    net: &LocatorNet,
    scene: &LocatorScene,
    members: &[usize],
    recipe: &LocatorRecipe,
    rng: &mut SimRng,
) -> Result<(Tensor, f32)> {
    let device = Device::Cpu;
    let grid = &scene.map_grid;
    let keys = net.key.forward(&grid.tensor()?)?; // [1, D, rows, cols]
    let d = keys.dim(1)?;
    let keys = keys.squeeze(0)?.flatten_from(1)?.t()?.contiguous()?; // [rows·cols, D]
    let cells = Tensor::from_vec(
        grid.cells.iter().map(|&k| k as u32).collect::<Vec<_>>(),
        grid.cells.len(),
        &device,
    )?;
    // Observed cells' keys and a zero row for landings off the observed area.
    let keys = Tensor::cat(
        &[
            keys.index_select(&cells, 0)?,
            Tensor::zeros((1, d), DType::F32, &device)?,
        ],
        0,
    )?;
    let dummy = scene.observed as u32;
    let mut losses = Vec::with_capacity(members.len());
    let mut hits = 0usize;
    for &qi in members {
        let q = &scene.queries[qi];
        let out = net.query.forward(&q.grid.tensor()?)?;
        let qcells = Tensor::from_vec(
            q.grid.cells.iter().map(|&k| k as u32).collect::<Vec<_>>(),
            q.grid.cells.len(),
            &device,
        )?;
        let qf = out
            .squeeze(0)?
            .flatten_from(1)?
            .t()?
            .contiguous()?
            .index_select(&qcells, 0)?; // [n, D]
        let n = q.offsets.len();
        let mut candidates = Vec::with_capacity(1 + q.hard.len() + recipe.random_negatives);
        candidates.push(q.truth);
        candidates.extend_from_slice(&q.hard);
        let mut drawn = 0;
        while drawn < recipe.random_negatives && !scene.observed_cells.is_empty() {
            let (r, c) = scene.observed_cells[rng.index(scene.observed_cells.len())];
            let pose = (r, c, rng.index(recipe.headings));
            if !near_truth(pose, q.truth, recipe.headings, scene.cell_m) {
                candidates.push(pose);
            }
            drawn += 1;
        }
        let mut index = Vec::with_capacity(candidates.len() * n);
        for &(r, c, h) in &candidates {
            let yaw = heading_yaw(h, recipe.headings);
            for &g in &q.offsets {
                let [dr, dc] = rotate_offset(g, yaw);
                let (rr, cc) = (r + dr as i64, c + dc as i64);
                let (lr, lc) = (rr - grid.origin.0, cc - grid.origin.1);
                let slot = if rr < 0
                    || cc < 0
                    || rr >= scene.size as i64
                    || cc >= scene.size as i64
                    || lr < 0
                    || lc < 0
                    || lr >= grid.rows as i64
                    || lc >= grid.cols as i64
                {
                    None
                } else {
                    scene.slot[lr as usize * grid.cols + lc as usize]
                };
                index.push(slot.unwrap_or(dummy));
            }
        }
        let k = candidates.len();
        let index = Tensor::from_vec(index, k * n, &device)?;
        let w = keys.index_select(&index, 0)?.reshape((k, n, d))?;
        let num = w
            .broadcast_mul(&qf.unsqueeze(0)?)?
            .sum(D::Minus1)?
            .sum(D::Minus1)?; // [k]
        let energy = w.sqr()?.sum(D::Minus1)?.sum(D::Minus1)?;
        let qnorm = qf.sqr()?.sum_all()?.sqrt()?;
        let score = num.broadcast_div(&(energy + 1e-6)?.sqrt()?.broadcast_mul(&qnorm)?)?;
        let logits = (score * recipe.temperature as f64)?;
        let log_p = candle_nn::ops::log_softmax(&logits, 0)?;
        losses.push(log_p.get(0)?.neg()?);
        let values: Vec<f32> = logits.to_vec1()?;
        if values[1..].iter().all(|v| *v < values[0]) {
            hits += 1;
        }
    }
    let loss = (Tensor::stack(&losses, 0)?.mean_all())?;
    Ok((loss, hits as f32 / members.len().max(1) as f32))
}

/// Writes `locator.safetensors`, `config.json` and the recipe (with the training log) into `dir`.
pub fn save_locator(
    vm: &VarMap,
    recipe: &LocatorRecipe,
    log: &[LocatorStep],
    dir: &Path,
) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let weights = dir.join(LOCATOR_WEIGHTS_FILE);
    vm.save(&weights)?;
    let config = dir.join(LOCATOR_CONFIG_FILE);
    std::fs::write(
        &config,
        serde_json::to_string_pretty(&recipe.net)
            .map_err(|e| Error::Serialization(e.to_string()))?,
    )
    .map_err(|e| Error::io(&config, e))?;
    #[derive(Serialize)]
    struct Record<'a> {
        recipe: &'a LocatorRecipe,
        steps: &'a [LocatorStep],
    }
    let path = dir.join(LOCATOR_RECIPE_FILE);
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&Record { recipe, steps: log })
            .map_err(|e| Error::Serialization(e.to_string()))?,
    )
    .map_err(|e| Error::io(&path, e))?;
    Ok(weights)
}
