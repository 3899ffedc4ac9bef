//! Trains [`HouseholdImageTower`] on simulated `train`-split frames against frozen all-MiniLM-L6-v2 text
//! embeddings, and evaluates it on `eval`-split scenes.
//!
//! Losses: per patch, cross-entropy of `τ · cos(patch, label)` over the label vocabulary (object classes and
//! surfaces, [`crate::sim::dataset::label_vocabulary`]), on labelled patches; per object crop (resized to the
//! input size), cross-entropy of `τ · cos(global, class)` over the object classes (with
//! [`TrainConfig::crop_patches`] the crop's object patches also count in the patch loss). Augmentation: horizontal
//! flips (labels flipped too), for half of the images RNR-render-like degradation (down to 64 px and back), and
//! for crops (with [`TrainConfig::background_swap`]) the background outside the object's mask replaced by
//! another training frame; with [`DataConfig::recolour_prob`] furniture is rendered in other colours, with
//! [`DataConfig::furniture_stretch`] in other proportions.

use candle_core::{DType, Device, Tensor, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};

use crate::core::error::{Error, Result};
use crate::core::image::resize_bilinear;
use crate::core::rng::SimRng;
use crate::models::household::{HouseholdImageTower, HouseholdVlConfig, SeededDropout};
use crate::models::minilm::MiniLmTextTower;
use crate::sim::catalog::AssetLibrary;
use crate::sim::classes::{ObjectClass, Split};
use crate::sim::dataset::{
    frame_labels, label_prompt, label_prompts, label_vocabulary, MIN_PATCH_PURITY,
};
use crate::sim::layout::LayoutOptions;
use crate::sim::raster::render;
use crate::sim::scene::{prepare, SimConfig, Simulation};
use crate::sim::walk::AgentState;
use rayon::prelude::*;

/// Logit scale of the cosine losses (the one the model is queried with).
pub const LOGIT_SCALE: f64 = crate::models::household::HOUSEHOLD_LOGIT_SCALE as f64;

/// One training or evaluation image: `[3, S, S]` RGB in [0, 1] and its targets.
#[derive(Debug, Clone)]
pub struct Sample {
    pub rgb: Vec<f32>,
    /// Row-major grid labels: frames from the instance ids; crops the object's class on the patches its mask
    /// covers at least half of (other patches unlabelled; used with [`TrainConfig::crop_patches`]).
    pub patch_labels: Vec<Option<u16>>,
    /// Object class index (crops).
    pub class: Option<u16>,
    /// Crops: which of the `S × S` pixels show the object itself (row-major), for background replacement;
    /// empty for frames (and where unknown: no replacement).
    pub object_mask: Vec<bool>,
}

/// Where the samples come from.
#[derive(Debug, Clone, Copy)]
pub struct DataConfig {
    pub split: Split,
    pub first_seed: u64,
    pub scenes: usize,
    pub frames_per_scene: usize,
    /// Keep every n-th frame of each walk.
    pub frame_stride: usize,
    /// Extra object-centred views per object (camera on a free cell 0.8–3 m away, looking at it): balance the
    /// classes and show each model from many sides. 0 for evaluation data (walk frames only).
    pub views_per_object: usize,
    /// Probability that a piece of furniture of a scene is shown in other colours in every frame of it
    /// ([`furniture_recolouring`]), aimed at held-out models that differ from the training ones in colour and
    /// texture (0.5 measured no better than 0, see the model card). 0 for evaluation data.
    pub recolour_prob: f64,
    /// Largest per-axis scale factor of the furniture against its catalogue size
    /// ([`LayoutOptions::furniture_stretch`]): models of other proportions than the training catalogue's,
    /// aimed at held-out models of other shapes. 1 (catalogue sizes) for evaluation data.
    pub furniture_stretch: f64,
    /// Share of each class's models the apartments draw from ([`LayoutOptions::model_share`]; 1: all, the
    /// shipped recipe and what evaluation data uses): the ablation of how many distinct models per class
    /// training needs.
    pub model_share: f64,
}

/// The square window `(x0, y0, side)` around `bbox` (a margin of 20 % of its longer side plus 4 px, clamped to
/// a `size × size` frame) that object crops are cut from.
pub fn crop_window(size: usize, bbox: [usize; 4]) -> (usize, usize, usize) {
    let [x0, y0, x1, y1] = bbox;
    let (cx, cy) = ((x0 + x1) as f64 / 2.0, (y0 + y1) as f64 / 2.0);
    let half = (((x1 - x0).max(y1 - y0) as f64) * 0.6 + 4.0).min(size as f64 / 2.0);
    let bx0 = (cx - half).clamp(0.0, size as f64 - 2.0 * half).round() as usize;
    let by0 = (cy - half).clamp(0.0, size as f64 - 2.0 * half).round() as usize;
    let side = ((2.0 * half).round() as usize).clamp(2, size - bx0.max(by0));
    (bx0, by0, side)
}

/// The [`crop_window`] around `bbox` of a `[3, size, size]` image, resized to `out × out`.
pub fn crop_resized(rgb: &[f32], size: usize, bbox: [usize; 4], out: usize) -> Vec<f32> {
    let (bx0, by0, side) = crop_window(size, bbox);
    let mut crop = vec![0f32; 3 * side * side];
    for c in 0..3 {
        for y in 0..side {
            let row = (c * size + by0 + y) * size + bx0;
            crop[(c * side + y) * side..(c * side + y + 1) * side]
                .copy_from_slice(&rgb[row..row + side]);
        }
    }
    resize_bilinear(&crop, 3, side, side, out, out)
}

/// Which pixels of the `out × out` [`crop_resized`] image show instance `id` of a `size × size` instance image
/// (nearest-neighbour resampling).
pub fn crop_mask(
    instance: &[u16],
    size: usize,
    bbox: [usize; 4],
    id: u16,
    out: usize,
) -> Vec<bool> {
    let (bx0, by0, side) = crop_window(size, bbox);
    let mut mask = Vec::with_capacity(out * out);
    for y in 0..out {
        let sy = by0 + ((y as f64 + 0.5) * side as f64 / out as f64) as usize;
        for x in 0..out {
            let sx = bx0 + ((x as f64 + 0.5) * side as f64 / out as f64) as usize;
            mask.push(instance[sy.min(size - 1) * size + sx.min(size - 1)] == id);
        }
    }
    mask
}

/// Renders the scenes and collects frame samples (with patch labels) and object-crop samples.
pub fn collect_samples(
    library: &AssetLibrary,
    data: &DataConfig,
    model: &HouseholdVlConfig,
) -> Result<(Vec<Sample>, Vec<Sample>)> {
    let size = model.image_size;
    let grid = model.grid();
    let (mut frames, mut crops) = (Vec::new(), Vec::new());
    for s in 0..data.scenes {
        let mut cfg = SimConfig {
            seed: data.first_seed + s as u64,
            split: data.split,
            size_px: size as u32,
            layout: LayoutOptions {
                furniture_stretch: data.furniture_stretch,
                model_share: data.model_share,
            },
            ..SimConfig::default()
        };
        cfg.walk.frames = data.frames_per_scene;
        let sim = prepare(library, &cfg)?;
        let mut poses: Vec<(AgentState, Option<u16>)> = (0..sim.states.len())
            .step_by(data.frame_stride.max(1))
            .map(|i| (sim.states[i], None))
            .collect();
        poses.extend(object_views(&sim, data.views_per_object, cfg.seed));
        let recolouring = furniture_recolouring(&sim, data.recolour_prob, cfg.seed);
        type Rendered = (Vec<f32>, Vec<u16>, crate::sim::dataset::FrameLabels);
        let rendered: Vec<Rendered> = poses
            .par_iter()
            .map(|(state, _)| {
                let pose = state.camera_to_world(sim.config.walk.camera_height_m);
                let mut frame = render(
                    &sim.world,
                    &pose,
                    &sim.config.intrinsics(),
                    sim.config.max_depth_m,
                );
                recolour(&mut frame, &recolouring);
                let labels = frame_labels(&sim.layout, &frame, grid, [state.x, state.z]);
                let rgb = crate::sim::scene::to_rgbd(&frame).rgb;
                (rgb, frame.instance, labels)
            })
            .collect();
        for ((rgb, instance, labels), (_, target)) in rendered.into_iter().zip(&poses) {
            for crop in &labels.crops {
                // An object-centred view gives the crop of its object only (others come from the walk).
                if target.is_some_and(|id| id != crop.instance_id) {
                    continue;
                }
                let class = class_index(crop.class);
                let object_mask = crop_mask(&instance, size, crop.bbox, crop.instance_id, size);
                crops.push(Sample {
                    rgb: crop_resized(&rgb, size, crop.bbox, size),
                    patch_labels: mask_patch_labels(&object_mask, size, grid, class),
                    class: Some(class),
                    object_mask,
                });
            }
            frames.push(Sample {
                rgb,
                patch_labels: labels.patch_labels,
                class: None,
                object_mask: Vec::new(),
            });
        }
    }
    Ok((frames, crops))
}

/// `label` on the patches of a `grid × grid` split of a `size × size` mask that the mask covers at least
/// [`MIN_PATCH_PURITY`] of (the frames' patch-label threshold: half), None elsewhere (row-major).
pub fn mask_patch_labels(mask: &[bool], size: usize, grid: usize, label: u16) -> Vec<Option<u16>> {
    let side = size / grid.max(1);
    (0..grid * grid)
        .map(|p| {
            let (py, px) = (p / grid, p % grid);
            let covered = (0..side)
                .flat_map(|y| (0..side).map(move |x| (py * side + y) * size + px * side + x))
                .filter(|&i| mask.get(i).copied().unwrap_or(false))
                .count();
            (covered as f32 >= MIN_PATCH_PURITY * (side * side) as f32).then_some(label)
        })
        .collect()
}

fn class_index(class: ObjectClass) -> u16 {
    ObjectClass::ALL
        .iter()
        .position(|c| *c == class)
        .expect("every class is in ObjectClass::ALL") as u16
}

/// Up to `per_object` camera states per object of the scene: on free cells of the object's room 0.8–3 m from
/// its centre, looking at it (±0.2 rad). Deterministic in `seed`.
pub fn object_views(
    sim: &Simulation,
    per_object: usize,
    seed: u64,
) -> Vec<(AgentState, Option<u16>)> {
    let mut rng = SimRng::new(seed, 11);
    let mut out = Vec::new();
    for object in &sim.layout.objects {
        let room = &sim.layout.rooms[object.room].rect;
        let [ox, oz] = object.center;
        let mut found = 0;
        for _ in 0..per_object * 20 {
            if found == per_object {
                break;
            }
            let dist = rng.range(0.8, 3.0);
            let angle = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
            let (x, z) = (ox + dist * angle.cos(), oz + dist * angle.sin());
            if !room.contains(x, z) {
                continue;
            }
            let Some((r, c)) = sim.grid.cell_of(x, z) else {
                continue;
            };
            if !sim.grid.is_free(r, c) {
                continue;
            }
            // The camera looks along (-sin yaw, -cos yaw).
            let yaw = (-(ox - x)).atan2(-(oz - z)) + rng.range(-0.2, 0.2);
            out.push((AgentState { x, z, yaw_rad: yaw }, Some(object.instance_id)));
            found += 1;
        }
    }
    out
}

/// A colour transform of linear RGB (row-major 3 × 3, applied as `M · rgb`).
pub type ColourMatrix = [[f32; 3]; 3];

/// `brightness · (P + saturation · (R(hue) − P))`: rotates hues by `hue_rad` about the grey axis (`R`, Rodrigues'
/// formula about `(1, 1, 1)/√3`), scales the colour's distance from grey by `saturation`, then its brightness;
/// `P` projects onto the grey axis, so greys stay grey (scaled by `brightness`).
pub fn colour_matrix(hue_rad: f64, saturation: f64, brightness: f64) -> ColourMatrix {
    let (s, c) = hue_rad.sin_cos();
    let k = 1.0 / 3f64.sqrt();
    // The cross-product matrix of the unit grey axis.
    let cross = [[0.0, -k, k], [k, 0.0, -k], [-k, k, 0.0]];
    std::array::from_fn(|r| {
        std::array::from_fn(|q| {
            let identity = if r == q { 1.0 } else { 0.0 };
            let grey = 1.0 / 3.0;
            let rotation = c * identity + s * cross[r][q] + (1.0 - c) * grey;
            (brightness * (grey + saturation * (rotation - grey))) as f32
        })
    })
}

/// Draws, for every piece of furniture of `sim` (indexed by instance id), with probability `prob` a random
/// [`colour_matrix`]: any hue rotation, saturation 0.3–1.3, brightness 0.75–1.2. Seeded by the scene's `seed`.
pub fn furniture_recolouring(sim: &Simulation, prob: f64, seed: u64) -> Vec<Option<ColourMatrix>> {
    let mut rng = SimRng::new(seed, RECOLOUR_STREAM);
    let ids = sim.layout.objects.iter().map(|o| o.instance_id as usize);
    let mut table = vec![None; ids.clone().max().map_or(0, |m| m + 1)];
    for id in ids {
        // Every object draws the same numbers whether or not it is recoloured: one object's chance does not
        // shift the others' colours.
        let recoloured = rng.chance(prob);
        let m = colour_matrix(
            rng.range(-std::f64::consts::PI, std::f64::consts::PI),
            rng.range(0.3, 1.3),
            rng.range(0.75, 1.2),
        );
        table[id] = recoloured.then_some(m);
    }
    table
}

const RECOLOUR_STREAM: u64 = 29;

/// Applies each pixel's instance's colour matrix from `table` (shading is a scalar factor of the material
/// colour, so this equals rendering recoloured materials); other pixels stay as they are.
pub fn recolour(frame: &mut crate::sim::raster::RenderedFrame, table: &[Option<ColourMatrix>]) {
    for (rgb, id) in frame.rgb.iter_mut().zip(&frame.instance) {
        if let Some(Some(m)) = table.get(*id as usize) {
            *rgb = apply_colour(m, *rgb);
        }
    }
}

/// `m · rgb`.
fn apply_colour(m: &ColourMatrix, rgb: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|r| m[r][0] * rgb[0] + m[r][1] * rgb[1] + m[r][2] * rgb[2])
}

/// L2-normalised MiniLM embeddings of the label prompts (`[labels, 384]`) — rows 0..20 are the object classes.
pub fn label_embeddings(text: &MiniLmTextTower, device: &Device) -> Result<Tensor> {
    prompt_embeddings(text, &label_prompts(), device)
}

/// As [`label_embeddings`] with every object class named by its [`ObjectClass::synonym`] instead (surfaces
/// unchanged): accuracy with words the model never saw in training.
pub fn synonym_embeddings(text: &MiniLmTextTower, device: &Device) -> Result<Tensor> {
    let prompts: Vec<String> = ObjectClass::ALL
        .iter()
        .map(|c| label_prompt(c.synonym()))
        .chain(
            label_vocabulary()[ObjectClass::ALL.len()..]
                .iter()
                .map(|l| label_prompt(l)),
        )
        .collect();
    prompt_embeddings(text, &prompts, device)
}

fn prompt_embeddings(
    text: &MiniLmTextTower,
    prompts: &[String],
    device: &Device,
) -> Result<Tensor> {
    let refs: Vec<&str> = prompts.iter().map(String::as_str).collect();
    let rows = text.embed_texts(&refs)?;
    let flat: Vec<f32> = rows.concat();
    Ok(Tensor::from_vec(flat, (rows.len(), rows[0].len()), device)?)
}

fn normalize(x: &Tensor) -> candle_core::Result<Tensor> {
    x.broadcast_div(&x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?.maximum(1e-6)?)
}

/// Patch logits `[B·g², labels]` and global logits `[B, classes]`; `train` for training steps (batch
/// statistics in the batch norms).
fn logits(
    tower: &HouseholdImageTower,
    pixels: &Tensor,
    labels: &Tensor,
    train: bool,
) -> candle_core::Result<(Tensor, Tensor)> {
    let (patches, global) = tower.forward_rgb_t(pixels, train)?;
    let (b, e, g, _) = patches.dims4()?;
    let p = normalize(&patches.permute((0, 2, 3, 1))?.reshape((b * g * g, e))?)?;
    let patch_logits = (p.matmul(&labels.t()?)? * LOGIT_SCALE)?;
    let classes = labels.narrow(0, 0, ObjectClass::ALL.len())?;
    let global_logits = (normalize(&global)?.matmul(&classes.t()?)? * LOGIT_SCALE)?;
    Ok((patch_logits, global_logits))
}

/// Training settings.
#[derive(Debug, Clone, Copy)]
pub struct TrainConfig {
    pub seed: u64,
    pub epochs: usize,
    pub batch: usize,
    pub learning_rate: f64,
    /// AdamW's decoupled weight decay (the shipped recipe: 0.05).
    pub weight_decay: f64,
    /// Learning rate of fine-tuned backbone blocks ([`crate::models::household::BackboneConfig::tuned_from_block`];
    /// no weight decay: they start from pretrained values, not from zero).
    pub backbone_learning_rate: f64,
    /// Probability that a crop's background (every pixel outside its object mask) is replaced by a random
    /// training frame: the class must then be told from the object, not from the room around it.
    pub background_swap: f64,
    /// Also train the dense head on object crops: their object's patches ([`Sample::patch_labels`]) count in
    /// the patch loss like a frame's, showing the dense head objects at crop scale.
    pub crop_patches: bool,
}

/// Augments one sample; `background` (a `[3, size, size]` frame) replaces the pixels outside a crop's object
/// mask.
fn augment(
    sample: &Sample,
    size: usize,
    grid: usize,
    background: Option<&[f32]>,
    rng: &mut SimRng,
) -> (Vec<f32>, Vec<Option<u16>>) {
    let mut rgb = sample.rgb.clone();
    let mut labels = sample.patch_labels.clone();
    if let Some(background) = background.filter(|_| sample.object_mask.len() == size * size) {
        for c in 0..3 {
            let plane = c * size * size..(c + 1) * size * size;
            for ((v, b), keep) in rgb[plane.clone()]
                .iter_mut()
                .zip(&background[plane])
                .zip(&sample.object_mask)
            {
                if !keep {
                    *v = *b;
                }
            }
        }
    }
    if rng.chance(0.5) {
        for c in 0..3 {
            for y in 0..size {
                rgb[(c * size + y) * size..(c * size + y + 1) * size].reverse();
            }
        }
        for row in labels.chunks_mut(grid) {
            row.reverse();
        }
    }
    if rng.chance(0.5) {
        let small = resize_bilinear(&rgb, 3, size, size, size / 2, size / 2);
        rgb = resize_bilinear(&small, 3, size / 2, size / 2, size, size);
    }
    let gain = rng.range(0.75, 1.25) as f32;
    for c in 0..3 {
        let g = gain * rng.range(0.9, 1.1) as f32;
        rgb[c * size * size..(c + 1) * size * size]
            .iter_mut()
            .for_each(|v| *v = (*v * g).clamp(0.0, 1.0));
    }
    (rgb, labels)
}

/// (classes with crops, crops drawn per class and epoch).
fn crop_balance(crops: &[Sample]) -> (usize, usize) {
    let mut seen = [false; ObjectClass::ALL.len()];
    for c in crops.iter().filter_map(|c| c.class) {
        seen[c as usize] = true;
    }
    let present = seen.iter().filter(|s| **s).count().max(1);
    (present, crops.len().div_ceil(present))
}

/// Optimiser steps [`train`] takes.
pub fn planned_steps(frames: &[Sample], crops: &[Sample], cfg: &TrainConfig) -> usize {
    let (present, per_class) = crop_balance(crops);
    let crops = if crops.is_empty() {
        0
    } else {
        present * per_class
    };
    cfg.epochs * (frames.len() + crops).div_ceil(cfg.batch)
}

/// Draws the tower's initial weights from `seed` (candle's own initialisers use an unseeded generator on the
/// CPU, which made reruns differ): every convolution and linear `weight` from Kaiming's normal distribution
/// (std √(2 / fan-in)), every `bias` uniform in ±1 / √fan-in; batch norms keep their identity start (scale 1,
/// shift 0, running mean 0, variance 1). Variables in name order, so the draw does not depend on hashing.
pub fn seeded_init(vm: &VarMap, seed: u64) -> Result<()> {
    let data = vm
        .data()
        .lock()
        .map_err(|_| Error::Training("variable map poisoned".into()))?;
    let mut names: Vec<&String> = data.keys().filter(|n| !n.starts_with("bn")).collect();
    names.sort();
    let mut rng = SimRng::new(seed, 13);
    let fan_in = |name: &str| -> Option<usize> {
        let prefix = name.rsplit_once('.')?.0;
        let w = data.get(&format!("{prefix}.weight"))?;
        Some(w.elem_count() / w.dims().first().copied()?.max(1))
    };
    for name in names {
        let var = &data[name];
        let n = var.elem_count();
        let fan = fan_in(name).unwrap_or(1).max(1) as f64;
        let values: Vec<f32> = if name.ends_with(".weight") {
            let std = (2.0 / fan).sqrt();
            (0..n)
                .map(|_| {
                    // Box–Muller.
                    let (u1, u2) = (1.0 - rng.unit(), rng.unit());
                    (std * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
                })
                .collect()
        } else if name.ends_with(".bias") {
            let bound = 1.0 / fan.sqrt();
            (0..n).map(|_| rng.range(-bound, bound) as f32).collect()
        } else {
            continue;
        };
        var.set(&Tensor::from_vec(values, var.shape(), var.device())?)?;
    }
    Ok(())
}

/// New `(frames, crops)` for an epoch ≥ 1 (see [`train`]).
pub type EpochData<'a> = &'a dyn Fn(usize) -> Result<(Vec<Sample>, Vec<Sample>)>;

/// The layout seed of training scene `scene` of `epoch`: seeds 1000, 1001, … in epoch 0 (and in every epoch of
/// a fixed dataset); with fresh scenes every epoch, epoch e ≥ 1 uses 100 000 + 1000 e + scene — away from the
/// evaluation (5000…), navigation-evaluation (7000…, 8000…) and gap-measurement (1100…) seeds.
pub fn train_scene_seed(epoch: usize, scene: usize) -> u64 {
    if epoch == 0 {
        1000 + scene as u64
    } else {
        100_000 + 1000 * epoch as u64 + scene as u64
    }
}

/// Trains a tower from scratch on `frames` and `crops`, or, with `fresh_data`, on new samples from
/// `fresh_data(epoch)` in every epoch after the first (never the same image twice: nothing to memorise).
/// `progress(epoch, step, loss)` after every step, `epoch_end(epoch, vars)` after every epoch (checkpoints).
/// Label weights and the learning-rate schedule follow the first epoch's data. Returns the trained variables.
#[allow(clippy::too_many_arguments)]
pub fn train(
    frames: &[Sample],
    crops: &[Sample],
    fresh_data: Option<EpochData>,
    labels: &Tensor,
    model: &HouseholdVlConfig,
    cfg: &TrainConfig,
    progress: &dyn Fn(usize, usize, f32),
    epoch_end: &dyn Fn(usize, &VarMap) -> Result<()>,
) -> Result<(VarMap, HouseholdImageTower)> {
    let device = labels.device().clone();
    let vm = VarMap::new();
    let tower = HouseholdImageTower::new(VarBuilder::from_varmap(&vm, DType::F32, &device), model)?;
    seeded_init(&vm, cfg.seed)?;
    let mut opt = AdamW::new(
        vm.all_vars(),
        ParamsAdamW {
            lr: cfg.learning_rate,
            weight_decay: cfg.weight_decay,
            ..Default::default()
        },
    )?;
    let (size, grid) = (model.image_size, model.grid());
    let mut rng = SimRng::new(cfg.seed, 7);
    // Patch losses are weighted by 1 / sqrt(label frequency).
    let n_labels = labels.dim(0)?;
    let mut label_counts = vec![1f64; n_labels];
    for f in frames {
        for l in f.patch_labels.iter().flatten() {
            label_counts[*l as usize] += 1.0;
        }
    }
    let mean_count = label_counts.iter().sum::<f64>() / n_labels as f64;
    let label_weight: Vec<f32> = label_counts
        .iter()
        .map(|c| ((mean_count / c).sqrt().clamp(0.1, 10.0)) as f32)
        .collect();
    let total_steps = planned_steps(frames, crops, cfg).max(1);
    let mut step = 0;
    let mut fresh: Option<(Vec<Sample>, Vec<Sample>)> = None;
    for epoch in 0..cfg.epochs {
        if let Some(data) = fresh_data.filter(|_| epoch > 0) {
            fresh = Some(data(epoch)?);
        }
        let (frames, crops) = match &fresh {
            Some((f, c)) => (f.as_slice(), c.as_slice()),
            None => (frames, crops),
        };
        // Class balance: every epoch draws the same number of crops of each class (cycling through a class's
        // crops in a fresh order).
        let mut by_class: Vec<Vec<usize>> = vec![Vec::new(); ObjectClass::ALL.len()];
        for (i, c) in crops.iter().enumerate() {
            if let Some(c) = c.class {
                by_class[c as usize].push(i);
            }
        }
        let (_, crops_per_class) = crop_balance(crops);
        let mut order: Vec<(bool, usize)> = (0..frames.len()).map(|i| (true, i)).collect();
        for members in by_class.iter_mut().filter(|v| !v.is_empty()) {
            rng.shuffle(members);
            order.extend((0..crops_per_class).map(|k| (false, members[k % members.len()])));
        }
        rng.shuffle(&mut order);
        for chunk in order.chunks(cfg.batch) {
            // Cosine learning-rate decay.
            let progress_frac = (step as f64 / total_steps as f64).min(1.0);
            let lr = cfg.learning_rate * 0.5 * (1.0 + (std::f64::consts::PI * progress_frac).cos());
            opt.set_learning_rate(lr);
            let mut pixels = Vec::with_capacity(chunk.len() * 3 * size * size);
            let (mut patch_rows, mut patch_targets, mut patch_weights) =
                (Vec::new(), Vec::new(), Vec::new());
            let (mut crop_rows, mut crop_targets) = (Vec::new(), Vec::new());
            for (b, &(is_frame, i)) in chunk.iter().enumerate() {
                let sample = if is_frame { &frames[i] } else { &crops[i] };
                // (No draw at all without swapping: recipes without it stay reproducible.)
                let swap = !is_frame
                    && !frames.is_empty()
                    && cfg.background_swap > 0.0
                    && rng.chance(cfg.background_swap);
                let background = swap.then(|| frames[rng.index(frames.len())].rgb.as_slice());
                let (rgb, labels_aug) = augment(sample, size, grid, background, &mut rng);
                pixels.extend_from_slice(&rgb);
                if is_frame || cfg.crop_patches {
                    for (k, l) in labels_aug.iter().enumerate() {
                        if let Some(l) = l {
                            patch_rows.push((b * grid * grid + k) as u32);
                            patch_targets.push(*l as u32);
                            patch_weights.push(label_weight[*l as usize]);
                        }
                    }
                }
                if let Some(c) = sample.class.filter(|_| !is_frame) {
                    crop_rows.push(b as u32);
                    crop_targets.push(c as u32);
                }
            }
            let x = Tensor::from_vec(pixels, (chunk.len(), 3, size, size), &device)?;
            let (patch_logits, global_logits) = logits(&tower, &x, labels, true)?;
            let mut loss = Tensor::zeros((), DType::F32, &device)?;
            if !patch_rows.is_empty() {
                let rows = Tensor::from_vec(patch_rows.clone(), patch_rows.len(), &device)?;
                let t = Tensor::from_vec(patch_targets, (patch_rows.len(), 1), &device)?;
                let w = Tensor::from_vec(patch_weights, patch_rows.len(), &device)?;
                let log_p =
                    candle_nn::ops::log_softmax(&patch_logits.index_select(&rows, 0)?, D::Minus1)?;
                let nll = log_p.gather(&t, 1)?.squeeze(1)?.neg()?;
                loss = (loss + ((nll * &w)?.sum_all()? / w.sum_all()?)?)?;
            }
            if !crop_rows.is_empty() {
                let rows = Tensor::from_vec(crop_rows.clone(), crop_rows.len(), &device)?;
                let t = Tensor::from_vec(crop_targets, crop_rows.len(), &device)?;
                loss = (loss
                    + candle_nn::loss::cross_entropy(&global_logits.index_select(&rows, 0)?, &t)?)?;
            }
            opt.backward_step(&loss)?;
            progress(epoch, step, loss.to_scalar::<f32>()?);
            step += 1;
        }
        epoch_end(epoch, &vm)?;
    }
    Ok((vm, tower))
}

/// Augmented copies of every sample whose backbone features [`train_heads`] caches: frames, crops (the
/// original is always one of them).
pub const HEAD_COPIES: (usize, usize) = (2, 4);
/// Patch rows per step of [`train_heads`] (each step also takes [`HEAD_CROP_BATCH`] crops).
pub const HEAD_PATCH_BATCH: usize = 1024;
/// Crop rows per step of [`train_heads`].
pub const HEAD_CROP_BATCH: usize = 128;
/// Dropout on the heads' standardised input while training.
pub const HEAD_DROPOUT: f32 = 0.2;
/// [`SimRng`] stream of the heads' dropout masks.
const HEAD_DROPOUT_STREAM: u64 = 19;

/// Running per-feature sums of rows, for the heads' standardisation.
#[derive(Debug, Clone)]
struct Moments {
    n: f64,
    sum: Vec<f64>,
    sq: Vec<f64>,
}

impl Moments {
    fn new(f: usize) -> Self {
        Self {
            n: 0.0,
            sum: vec![0.0; f],
            sq: vec![0.0; f],
        }
    }

    /// Adds one row, given as consecutive parts (e.g. tap features, then head features).
    fn add(&mut self, parts: &[&[f32]]) {
        let values = parts.iter().flat_map(|p| p.iter());
        for ((s, q), v) in self.sum.iter_mut().zip(self.sq.iter_mut()).zip(values) {
            *s += *v as f64;
            *q += (*v as f64) * (*v as f64);
        }
        self.n += 1.0;
    }

    fn merge(mut self, other: &Self) -> Self {
        self.n += other.n;
        self.sum
            .iter_mut()
            .zip(&other.sum)
            .for_each(|(a, b)| *a += b);
        self.sq.iter_mut().zip(&other.sq).for_each(|(a, b)| *a += b);
        self
    }

    /// Per-feature `(mean, 1 / std)` (std floored at 1e-3).
    fn finish(&self) -> (Vec<f32>, Vec<f32>) {
        let n = self.n.max(1.0);
        let mean = self.sum.iter().map(|s| (s / n) as f32).collect();
        let inv_std = self
            .sum
            .iter()
            .zip(&self.sq)
            .map(|(s, q)| {
                let var = (q / n - (s / n) * (s / n)).max(0.0);
                (1.0 / var.sqrt().max(1e-3)) as f32
            })
            .collect();
        (mean, inv_std)
    }
}

/// Per-feature `(mean, 1 / std)` of rows `[n, f]`.
fn feature_stats(rows: &[f32], f: usize) -> (Vec<f32>, Vec<f32>) {
    let mut m = Moments::new(f);
    rows.chunks_exact(f).for_each(|row| m.add(&[row]));
    m.finish()
}

/// Trains a backbone tower's heads ([`HouseholdVlConfig::backbone`]; the backbone stays frozen). Every sample's
/// backbone features are computed once per copy ([`HEAD_COPIES`]: the original, then `augment`ed ones, each
/// sample with its own seeded generator so the result does not depend on threads), the feature statistics of
/// the training set become the heads' standardisation, and AdamW trains both heads together for `cfg.epochs`
/// passes over the labelled patches: per step [`HEAD_PATCH_BATCH`] patches (cross-entropy of `τ · cos` over
/// all labels, weighted by 1/√frequency as in [`train`]) plus [`HEAD_CROP_BATCH`] class-balanced crops
/// (over the classes). `progress(epoch, step, total_steps, loss)` after every step.
#[allow(clippy::too_many_arguments)]
pub fn train_heads(
    frames: &[Sample],
    crops: &[Sample],
    labels: &Tensor,
    model: &HouseholdVlConfig,
    cfg: &TrainConfig,
    net: std::sync::Arc<crate::models::efficientnet_lite::EfficientNetLite>,
    features_done: &dyn Fn(usize, usize),
    progress: &dyn Fn(usize, usize, usize, f32),
) -> Result<(VarMap, HouseholdImageTower)> {
    use crate::models::household::{backbone_patch_features, pooled_features};
    let device = labels.device().clone();
    let (size, grid) = (model.image_size, model.grid());
    let f = model.backbone_feature_dim();
    let Some(backbone) = &model.backbone else {
        return Err(Error::Config("train_heads needs a backbone config".into()));
    };
    if let Some(from) = backbone.tuned_from_block {
        return train_heads_tuned(
            frames,
            crops,
            labels,
            model,
            cfg,
            net,
            from,
            features_done,
            progress,
        );
    }
    let copies = |sample: &Sample, index: usize, n: usize| {
        augmented_copies(sample, index, n, cfg.seed, size, grid)
    };
    // Dense rows: the labelled patches of every frame copy.
    let dense: Vec<(Vec<f32>, Vec<u32>)> = frames
        .par_iter()
        .enumerate()
        .flat_map_iter(|(i, s)| copies(s, i, HEAD_COPIES.0))
        .map(|(rgb, patch_labels)| {
            let x = backbone_patch_features(&net, model, &rgb, 1);
            let mut rows = Vec::new();
            let mut targets = Vec::new();
            for (p, l) in patch_labels.iter().enumerate() {
                if let Some(l) = l {
                    rows.extend_from_slice(&x[p * f..(p + 1) * f]);
                    targets.push(*l as u32);
                }
            }
            (rows, targets)
        })
        .collect();
    let crop_rows: Vec<(Vec<f32>, u32)> = crop_copies(crops, frames.len(), cfg.seed, size, grid)
        .map(|(rgb, c)| {
            let x = backbone_patch_features(&net, model, &rgb, 1);
            (pooled_features(&x, f), c as u32)
        })
        .collect();
    let patch_x: Vec<f32> = dense.iter().flat_map(|d| d.0.iter().copied()).collect();
    let patch_y: Vec<u32> = dense.iter().flat_map(|d| d.1.iter().copied()).collect();
    drop(dense);
    let crop_x: Vec<f32> = crop_rows.iter().flat_map(|c| c.0.iter().copied()).collect();
    let crop_y: Vec<u32> = crop_rows.iter().map(|c| c.1).collect();
    features_done(patch_y.len(), crop_y.len());
    if patch_y.is_empty() {
        return Err(Error::Training("no labelled patches to train on".into()));
    }

    let vm = VarMap::new();
    let tower = HouseholdImageTower::new(VarBuilder::from_varmap(&vm, DType::F32, &device), model)?
        .with_backbone(net.clone());
    seeded_init(&vm, cfg.seed)?;
    let trainable = set_norms_and_trainable(
        &vm,
        &[feature_stats(&patch_x, f), feature_stats(&crop_x, f)],
        &device,
    )?;
    let mut opt = AdamW::new(
        trainable,
        ParamsAdamW {
            lr: cfg.learning_rate,
            weight_decay: cfg.weight_decay,
            ..Default::default()
        },
    )?;
    let heads = tower
        .heads()
        .ok_or_else(|| Error::Training("backbone tower without heads".into()))?;
    let label_weight = label_weights(patch_y.iter().copied(), labels.dim(0)?);
    let classes = labels.narrow(0, 0, ObjectClass::ALL.len())?;
    let (by_class, present) = crops_by_class(&crop_y);
    let mut rng = SimRng::new(cfg.seed, 7);
    let mut dropout = SeededDropout::new(HEAD_DROPOUT, SimRng::new(cfg.seed, HEAD_DROPOUT_STREAM))?;
    let steps_per_epoch = patch_y.len().div_ceil(HEAD_PATCH_BATCH);
    let total = cfg.epochs * steps_per_epoch;
    let mut step = 0;
    for epoch in 0..cfg.epochs {
        let mut order: Vec<usize> = (0..patch_y.len()).collect();
        rng.shuffle(&mut order);
        for chunk in order.chunks(HEAD_PATCH_BATCH) {
            let frac = (step as f64 / total.max(1) as f64).min(1.0);
            opt.set_learning_rate(
                cfg.learning_rate * 0.5 * (1.0 + (std::f64::consts::PI * frac).cos()),
            );
            let xs: Vec<f32> = chunk
                .iter()
                .flat_map(|&i| patch_x[i * f..(i + 1) * f].iter().copied())
                .collect();
            let ys: Vec<u32> = chunk.iter().map(|&i| patch_y[i]).collect();
            let x = Tensor::from_vec(xs, (chunk.len(), f), &device)?;
            let mut loss = patch_loss(heads, &x, ys, &label_weight, labels, &mut dropout)?;
            if !present.is_empty() {
                let picks = draw_crops(&mut rng, &by_class, &present, HEAD_CROP_BATCH);
                let xs: Vec<f32> = picks
                    .iter()
                    .flat_map(|&i| crop_x[i * f..(i + 1) * f].iter().copied())
                    .collect();
                let ys: Vec<u32> = picks.iter().map(|&i| crop_y[i]).collect();
                let x = Tensor::from_vec(xs, (picks.len(), f), &device)?;
                loss = (loss + crop_loss(heads, &x, ys, &classes, &mut dropout)?)?;
            }
            opt.backward_step(&loss)?;
            progress(epoch, step, total, loss.to_scalar::<f32>()?);
            step += 1;
        }
    }
    Ok((vm, tower))
}

/// `n` copies of sample number `index` whose backbone features the head training caches: the original, then
/// [`augment`]ed ones from the sample's own seeded generator (so the copies do not depend on the thread count).
fn augmented_copies(
    sample: &Sample,
    index: usize,
    n: usize,
    seed: u64,
    size: usize,
    grid: usize,
) -> Vec<(Vec<f32>, Vec<Option<u16>>)> {
    let mut rng = SimRng::new(seed ^ (index as u64).wrapping_mul(0x9E37_79B9), 17);
    (0..n)
        .map(|k| {
            if k == 0 {
                (sample.rgb.clone(), sample.patch_labels.clone())
            } else {
                augment(sample, size, grid, None, &mut rng)
            }
        })
        .collect()
}

/// [`HEAD_COPIES`]`.1` augmented copies of every labelled crop, as `(rgb, class)`; crop `i` is sample number
/// `first_index + i` for [`augmented_copies`].
fn crop_copies(
    crops: &[Sample],
    first_index: usize,
    seed: u64,
    size: usize,
    grid: usize,
) -> impl ParallelIterator<Item = (Vec<f32>, u16)> + '_ {
    crops
        .par_iter()
        .enumerate()
        .filter_map(|(i, s)| s.class.map(|c| (i, s, c)))
        .flat_map_iter(move |(i, s, c)| {
            augmented_copies(s, first_index + i, HEAD_COPIES.1, seed, size, grid)
                .into_iter()
                .map(move |(rgb, _)| (rgb, c))
        })
}

/// `τ · cos(x, target)` logits `[N, targets]` of embeddings `x [N, E]` against unit targets `[T, E]`.
fn cos_logits(x: &Tensor, targets: &Tensor) -> candle_core::Result<Tensor> {
    normalize(x)?.matmul(&targets.t()?)? * LOGIT_SCALE
}

/// The heads' patch loss: cross-entropy of [`cos_logits`] of the dense head on `x [N, F]` over all labels,
/// each row weighted by its label's `label_weight`, averaged by the weights (dropout on).
fn patch_loss(
    heads: &crate::models::household::BackboneHeads,
    x: &Tensor,
    targets: Vec<u32>,
    label_weight: &[f32],
    labels: &Tensor,
    dropout: &mut SeededDropout,
) -> candle_core::Result<Tensor> {
    let (n, device) = (targets.len(), x.device());
    let w: Vec<f32> = targets.iter().map(|&l| label_weight[l as usize]).collect();
    let w = Tensor::from_vec(w, n, device)?;
    let y = Tensor::from_vec(targets, (n, 1), device)?;
    let log_p = candle_nn::ops::log_softmax(
        &cos_logits(&heads.dense_t(x, Some(dropout))?, labels)?,
        D::Minus1,
    )?;
    let nll = log_p.gather(&y, 1)?.squeeze(1)?.neg()?;
    (nll * &w)?.sum_all()? / w.sum_all()?
}

/// The heads' crop loss: cross-entropy of [`cos_logits`] of the global head on `x [N, F]` over the classes.
fn crop_loss(
    heads: &crate::models::household::BackboneHeads,
    x: &Tensor,
    targets: Vec<u32>,
    classes: &Tensor,
    dropout: &mut SeededDropout,
) -> candle_core::Result<Tensor> {
    let y = Tensor::from_vec(targets, x.dim(0)?, x.device())?;
    candle_nn::loss::cross_entropy(
        &cos_logits(&heads.global_t(x, Some(dropout))?, classes)?,
        &y,
    )
}

/// Sets the heads' feature statistics (`stats`: dense, global) in `vm` and returns the other variables, in
/// name order: what the heads' optimiser trains.
fn set_norms_and_trainable(
    vm: &VarMap,
    stats: &[(Vec<f32>, Vec<f32>); 2],
    device: &Device,
) -> Result<Vec<candle_core::Var>> {
    use crate::models::household::BACKBONE_NORM_TENSORS;
    let data = vm
        .data()
        .lock()
        .map_err(|_| Error::Training("variable map poisoned".into()))?;
    for (k, name) in BACKBONE_NORM_TENSORS.iter().enumerate() {
        let (mean, inv) = &stats[k / 2];
        let values = if k % 2 == 0 { mean } else { inv };
        data[*name].set(&Tensor::from_vec(values.clone(), values.len(), device)?)?;
    }
    let mut names: Vec<&String> = data
        .keys()
        .filter(|n| !BACKBONE_NORM_TENSORS.contains(&n.as_str()))
        .collect();
    names.sort();
    Ok(names.into_iter().map(|n| data[n].clone()).collect())
}

/// Per-label weights of the patch loss: 1/√(frequency relative to the mean), clamped to [0.1, 10].
fn label_weights(patch_labels: impl Iterator<Item = u32>, n_labels: usize) -> Vec<f32> {
    let mut counts = vec![1f64; n_labels];
    for l in patch_labels {
        counts[l as usize] += 1.0;
    }
    let mean_count = counts.iter().sum::<f64>() / n_labels as f64;
    counts
        .iter()
        .map(|c| ((mean_count / c).sqrt().clamp(0.1, 10.0)) as f32)
        .collect()
}

/// Crop indices per object class, and the classes that have any.
fn crops_by_class(crop_classes: &[u32]) -> (Vec<Vec<usize>>, Vec<usize>) {
    let mut by_class: Vec<Vec<usize>> = vec![Vec::new(); ObjectClass::ALL.len()];
    for (i, c) in crop_classes.iter().enumerate() {
        by_class[*c as usize].push(i);
    }
    let present = (0..by_class.len())
        .filter(|c| !by_class[*c].is_empty())
        .collect();
    (by_class, present)
}

/// `n` class-balanced crops: each a class drawn uniformly from `present`, then one of its crops.
fn draw_crops(
    rng: &mut SimRng,
    by_class: &[Vec<usize>],
    present: &[usize],
    n: usize,
) -> Vec<usize> {
    if present.is_empty() {
        return Vec::new();
    }
    (0..n)
        .map(|_| {
            let members = &by_class[present[rng.index(present.len())]];
            members[rng.index(members.len())]
        })
        .collect()
}

/// Frame copies per step of [`train_heads`] with a fine-tuned backbone top (all their labelled patches count).
pub const TUNED_FRAME_BATCH: usize = 16;

/// One cached frame copy for fine-tuning: the tap block's output `[grid², tap]`, the fine-tuned top's input
/// `[cells, c]` (interleaved), and the labelled patches.
struct TunedFrame {
    tap: Vec<f32>,
    top_in: Vec<f32>,
    labels: Vec<(usize, u32)>,
}

/// [`train_heads`] with the backbone's top (blocks `from..` and the head convolution) fine-tuned too: every
/// copy's tap features and the top's input are cached, each step runs the top ([`TunedTop`], candle) on
/// [`TUNED_FRAME_BATCH`] frame copies (their labelled patches form the patch loss) and [`HEAD_CROP_BATCH`]
/// class-balanced crop copies, and two AdamW optimisers step: the heads' (`learning_rate`, `weight_decay`) and
/// the top's (`backbone_learning_rate`, no decay), both on the cosine schedule. The heads' standardisation is
/// fixed from the pretrained features. An epoch is one pass over the frame copies.
#[allow(clippy::too_many_arguments)]
fn train_heads_tuned(
    frames: &[Sample],
    crops: &[Sample],
    labels: &Tensor,
    model: &HouseholdVlConfig,
    cfg: &TrainConfig,
    net: std::sync::Arc<crate::models::efficientnet_lite::EfficientNetLite>,
    from: usize,
    features_done: &dyn Fn(usize, usize),
    progress: &dyn Fn(usize, usize, usize, f32),
) -> Result<(VarMap, HouseholdImageTower)> {
    use crate::models::efficientnet_lite::{EfficientNetLite, TunedTop};
    use crate::models::household::{patch_cell, TUNED_BACKBONE_PREFIX};
    EfficientNetLite::check_tunable(&net.config, from)?;
    let tap_block = model.backbone.as_ref().map_or(10, |b| b.tap_block);
    if from <= tap_block {
        return Err(Error::Config(format!(
            "fine-tuning from block {from} would change the tap block {tap_block}'s features: tune from a \
             later block"
        )));
    }
    let device = labels.device().clone();
    let (size, grid) = (model.image_size, model.grid());
    let (tc, hc) = (
        net.config.channels_after(tap_block),
        net.config.head_channels,
    );
    let ci = net.config.channels_after(from - 1);
    let f = tc + hc;
    let copies = |sample: &Sample, index: usize, n: usize| {
        augmented_copies(sample, index, n, cfg.seed, size, grid)
    };
    // The two cached maps of a copy and the pretrained head map (for the statistics).
    let maps = |rgb: &[f32]| {
        let mut fs = net.features(rgb, size, size, &[tap_block, from - 1], false, 1);
        let (top_in, _, th, tw) = fs.taps.remove(1);
        let (tap, ..) = fs.taps.remove(0);
        let (head, ..) = net.head_from(&top_in, th, tw, from, 1);
        (tap, top_in, head)
    };
    // The top keeps block `from − 1`'s resolution (stride-1 blocks); "same" padding rounds each stride up.
    let head_side = size.div_ceil(net.config.stride_after(from - 1));
    let head_dims = (head_side, head_side);
    let cells = head_dims.0 * head_dims.1;
    let cell = |p: usize| patch_cell(p, grid, head_dims.0, head_dims.1);
    let frame_rows: Vec<(TunedFrame, Moments)> = frames
        .par_iter()
        .enumerate()
        .flat_map_iter(|(i, s)| copies(s, i, HEAD_COPIES.0))
        .map(|(rgb, patch_labels)| {
            let (tap, top_in, head) = maps(&rgb);
            let mut m = Moments::new(f);
            let labels: Vec<(usize, u32)> = patch_labels
                .iter()
                .enumerate()
                .filter_map(|(p, l)| l.map(|l| (p, l as u32)))
                .collect();
            for &(p, _) in &labels {
                let q = cell(p);
                m.add(&[&tap[p * tc..(p + 1) * tc], &head[q * hc..(q + 1) * hc]]);
            }
            (
                TunedFrame {
                    tap,
                    top_in,
                    labels,
                },
                m,
            )
        })
        .collect();
    let crop_rows: Vec<(Vec<f32>, Vec<f32>, u32, Moments)> =
        crop_copies(crops, frames.len(), cfg.seed, size, grid)
            .map(|(rgb, c)| {
                let (tap, top_in, head) = maps(&rgb);
                let tap_mean = pooled_mean(&tap, tc);
                let mut m = Moments::new(f);
                m.add(&[&tap_mean, &pooled_mean(&head, hc)]);
                (tap_mean, top_in, c as u32, m)
            })
            .collect();
    let dense_stats = frame_rows
        .iter()
        .fold(Moments::new(f), |a, (_, m)| a.merge(m))
        .finish();
    let global_stats = crop_rows
        .iter()
        .fold(Moments::new(f), |a, r| a.merge(&r.3))
        .finish();
    let frame_rows: Vec<TunedFrame> = frame_rows.into_iter().map(|(t, _)| t).collect();
    let crop_y: Vec<u32> = crop_rows.iter().map(|c| c.2).collect();
    let n_patches: usize = frame_rows.iter().map(|t| t.labels.len()).sum();
    features_done(n_patches, crop_y.len());
    if n_patches == 0 {
        return Err(Error::Training("no labelled patches to train on".into()));
    }

    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &device);
    let tower = HouseholdImageTower::new(vb.clone(), model)?;
    seeded_init(&vm, cfg.seed)?;
    let head_vars = set_norms_and_trainable(&vm, &[dense_stats, global_stats], &device)?;
    // The top's variables, created after the heads' initialisation and set to the pretrained weights.
    let top = TunedTop::new(vb.pp(TUNED_BACKBONE_PREFIX), &net.config, from)?;
    let top_vars = {
        let data = vm
            .data()
            .lock()
            .map_err(|_| Error::Training("variable map poisoned".into()))?;
        let mut vars = Vec::new();
        for (name, shape, values) in net.top_tensors(from) {
            let var = &data[&format!("{TUNED_BACKBONE_PREFIX}.{name}")];
            var.set(&Tensor::from_vec(values, shape, &device)?)?;
            vars.push(var.clone());
        }
        vars
    };
    let mut opt = AdamW::new(
        head_vars,
        ParamsAdamW {
            lr: cfg.learning_rate,
            weight_decay: cfg.weight_decay,
            ..Default::default()
        },
    )?;
    let mut opt_top = AdamW::new(
        top_vars,
        ParamsAdamW {
            lr: cfg.backbone_learning_rate,
            weight_decay: 0.0,
            ..Default::default()
        },
    )?;
    let heads = tower
        .heads()
        .ok_or_else(|| Error::Training("backbone tower without heads".into()))?;
    let label_weight = label_weights(
        frame_rows.iter().flat_map(|t| t.labels.iter().map(|l| l.1)),
        labels.dim(0)?,
    );
    let classes = labels.narrow(0, 0, ObjectClass::ALL.len())?;
    let (by_class, present) = crops_by_class(&crop_y);
    let mut rng = SimRng::new(cfg.seed, 7);
    let mut dropout = SeededDropout::new(HEAD_DROPOUT, SimRng::new(cfg.seed, HEAD_DROPOUT_STREAM))?;
    let steps_per_epoch = frame_rows.len().div_ceil(TUNED_FRAME_BATCH);
    let total = cfg.epochs * steps_per_epoch;
    let (hh, hw) = head_dims;
    let mut step = 0;
    for epoch in 0..cfg.epochs {
        let mut order: Vec<usize> = (0..frame_rows.len()).collect();
        rng.shuffle(&mut order);
        for chunk in order.chunks(TUNED_FRAME_BATCH) {
            let frac = (step as f64 / total.max(1) as f64).min(1.0);
            let decay = 0.5 * (1.0 + (std::f64::consts::PI * frac).cos());
            opt.set_learning_rate(cfg.learning_rate * decay);
            opt_top.set_learning_rate(cfg.backbone_learning_rate * decay);
            let picks = draw_crops(&mut rng, &by_class, &present, HEAD_CROP_BATCH);
            let (nf, nc) = (chunk.len(), picks.len());
            let top_in: Vec<f32> = chunk
                .iter()
                .map(|&i| &frame_rows[i].top_in)
                .chain(picks.iter().map(|&i| &crop_rows[i].1))
                .flat_map(|v| v.iter().copied())
                .collect();
            let top_in = Tensor::from_vec(top_in, (nf + nc, hh, hw, ci), &device)?;
            let head = top.forward(&top_in)?.reshape(((nf + nc) * cells, hc))?;
            // Patches: their tap rows beside their cells' head rows.
            let (mut taps, mut rows, mut ys) = (Vec::new(), Vec::new(), Vec::new());
            for (j, &i) in chunk.iter().enumerate() {
                let t = &frame_rows[i];
                for &(p, l) in &t.labels {
                    taps.extend_from_slice(&t.tap[p * tc..(p + 1) * tc]);
                    rows.push((j * cells + cell(p)) as u32);
                    ys.push(l);
                }
            }
            let n = ys.len();
            let mut loss = Tensor::zeros((), DType::F32, &device)?;
            if n > 0 {
                let x = Tensor::cat(
                    &[
                        Tensor::from_vec(taps, (n, tc), &device)?,
                        head.index_select(&Tensor::from_vec(rows, n, &device)?, 0)?,
                    ],
                    1,
                )?;
                loss = patch_loss(heads, &x, ys, &label_weight, labels, &mut dropout)?;
            }
            if nc > 0 {
                let tap_means: Vec<f32> = picks
                    .iter()
                    .flat_map(|&i| crop_rows[i].0.iter().copied())
                    .collect();
                let head_means = head
                    .narrow(0, nf * cells, nc * cells)?
                    .reshape((nc, cells, hc))?
                    .mean(1)?;
                let x = Tensor::cat(
                    &[Tensor::from_vec(tap_means, (nc, tc), &device)?, head_means],
                    1,
                )?;
                let ys = picks.iter().map(|&i| crop_y[i]).collect();
                loss = (loss + crop_loss(heads, &x, ys, &classes, &mut dropout)?)?;
            }
            let grads = loss.backward()?;
            opt.step(&grads)?;
            opt_top.step(&grads)?;
            progress(epoch, step, total, loss.to_scalar::<f32>()?);
            step += 1;
        }
    }
    // Inference reads the fine-tuned top through the network itself.
    let mut tuned = (*net).clone();
    tuned.replace_top(&vb.pp(TUNED_BACKBONE_PREFIX), from)?;
    Ok((vm, tower.with_backbone(std::sync::Arc::new(tuned))))
}

/// Mean over the rows of `[n, c]`.
fn pooled_mean(rows: &[f32], c: usize) -> Vec<f32> {
    let n = (rows.len() / c.max(1)).max(1) as f32;
    let mut mean = vec![0f32; c];
    for row in rows.chunks_exact(c) {
        mean.iter_mut().zip(row).for_each(|(a, v)| *a += v / n);
    }
    mean
}

/// Accuracy figures on a sample set.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Accuracy {
    /// Top-1 of object crops over the object classes.
    pub crop_top1: f64,
    /// Argmax label of labelled patches (objects and surfaces).
    pub patch: f64,
    /// Argmax label of patches whose ground truth is an object class.
    pub object_patch: f64,
    /// Per object class: (crop correct, crop total, patch correct, patch total).
    pub per_class: Vec<(String, usize, usize, usize, usize)>,
    /// Crop confusion counts, `[true class][predicted class]` over [`ObjectClass::ALL`].
    pub crop_confusion: Vec<Vec<usize>>,
}

/// Zero-shot accuracy against label embeddings (`labels` may come from other words than training's).
pub fn evaluate(
    tower: &HouseholdImageTower,
    frames: &[Sample],
    crops: &[Sample],
    labels: &Tensor,
) -> Result<Accuracy> {
    let size = tower.config.image_size;
    let n_classes = ObjectClass::ALL.len();
    let mut per = vec![(0usize, 0usize, 0usize, 0usize); labels.dim(0)?];
    let mut confusion = vec![vec![0usize; n_classes]; n_classes];
    let device = labels.device().clone();
    for chunk in frames.chunks(32) {
        let px: Vec<f32> = chunk.iter().flat_map(|s| s.rgb.iter().copied()).collect();
        let x = Tensor::from_vec(px, (chunk.len(), 3, size, size), &device)?;
        let (patch_logits, _) = logits(tower, &x, labels, false)?;
        let pred: Vec<u32> = patch_logits.argmax(D::Minus1)?.to_vec1()?;
        let g2 = tower.config.grid() * tower.config.grid();
        for (b, s) in chunk.iter().enumerate() {
            for (k, l) in s.patch_labels.iter().enumerate() {
                if let Some(l) = l {
                    per[*l as usize].3 += 1;
                    per[*l as usize].2 += (pred[b * g2 + k] == *l as u32) as usize;
                }
            }
        }
    }
    for chunk in crops.chunks(32) {
        let px: Vec<f32> = chunk.iter().flat_map(|s| s.rgb.iter().copied()).collect();
        let x = Tensor::from_vec(px, (chunk.len(), 3, size, size), &device)?;
        let (_, global_logits) = logits(tower, &x, labels, false)?;
        let pred: Vec<u32> = global_logits.argmax(D::Minus1)?.to_vec1()?;
        for (s, p) in chunk.iter().zip(pred) {
            if let Some(c) = s.class {
                per[c as usize].1 += 1;
                per[c as usize].0 += (p == c as u32) as usize;
                confusion[c as usize][p as usize] += 1;
            }
        }
    }
    let (cc, ct, pc, pt) = per.iter().fold((0, 0, 0, 0), |a, p| {
        (a.0 + p.0, a.1 + p.1, a.2 + p.2, a.3 + p.3)
    });
    let (oc, ot) = per[..n_classes]
        .iter()
        .fold((0, 0), |a, p| (a.0 + p.2, a.1 + p.3));
    let vocab = label_vocabulary();
    Ok(Accuracy {
        crop_top1: cc as f64 / ct.max(1) as f64,
        patch: pc as f64 / pt.max(1) as f64,
        object_patch: oc as f64 / ot.max(1) as f64,
        per_class: per
            .iter()
            .enumerate()
            .take(n_classes + 3)
            .map(|(i, p)| (vocab[i].clone(), p.0, p.1, p.2, p.3))
            .collect(),
        crop_confusion: confusion,
    })
}

/// Every variable of `vm` by name, in name order, as values: two trainings compare equal exactly when they
/// trained the same weights.
pub fn variable_values(vm: &VarMap) -> Result<Vec<(String, Vec<f32>)>> {
    let data = vm
        .data()
        .lock()
        .map_err(|_| Error::Training("the variables' lock is poisoned".into()))?;
    let mut all = data
        .iter()
        .map(|(k, v)| Ok((k.clone(), v.flatten_all()?.to_vec1()?)))
        .collect::<Result<Vec<(String, Vec<f32>)>>>()?;
    all.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(all)
}

/// Saves the trained tower's variables as safetensors, atomically ([`crate::core::fsutil::write_atomic`]: a crash
/// never leaves a half-written file, and the file gets the usual permissions, not a temporary file's 0600).
pub fn save(vm: &VarMap, path: &std::path::Path) -> Result<()> {
    let data = vm
        .data()
        .lock()
        .map_err(|_| Error::Training("the variables' lock is poisoned".into()))?;
    let bytes = safetensors::serialize(data.iter().map(|(k, v)| (k, v.as_tensor())), None)
        .map_err(|e| Error::Weights {
            path: path.into(),
            msg: format!("cannot serialise the weights: {e}"),
        })?;
    crate::core::fsutil::write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_close(a: [f32; 3], b: [f32; 3]) {
        assert!(
            a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-6),
            "{a:?} vs {b:?}"
        );
    }

    #[test]
    fn colour_matrices_rotate_hues_about_the_grey_axis() {
        let red = [1.0, 0.0, 0.0];
        assert_close(
            apply_colour(&colour_matrix(0.0, 1.0, 1.0), [0.2, 0.5, 0.9]),
            [0.2, 0.5, 0.9],
        );
        // A third of a turn about (1, 1, 1) takes red to green and green to blue.
        let third = colour_matrix(2.0 * std::f64::consts::FRAC_PI_3, 1.0, 1.0);
        assert_close(apply_colour(&third, red), [0.0, 1.0, 0.0]);
        assert_close(apply_colour(&third, [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]);
        // No saturation: the grey of the same mean, then scaled by the brightness; greys only scale.
        let m = colour_matrix(1.0, 0.0, 0.9);
        assert_close(apply_colour(&m, red), [0.3, 0.3, 0.3]);
        assert_close(
            apply_colour(&colour_matrix(2.5, 0.7, 0.8), [0.5; 3]),
            [0.4; 3],
        );
    }

    #[test]
    fn recolouring_changes_only_the_listed_instances() {
        let mut frame = crate::sim::raster::RenderedFrame {
            width: 3,
            height: 1,
            rgb: vec![[1.0, 0.0, 0.0]; 3],
            depth_m: vec![1.0; 3],
            instance: vec![0, 1, 2],
        };
        let third = colour_matrix(2.0 * std::f64::consts::FRAC_PI_3, 1.0, 1.0);
        recolour(&mut frame, &[None, Some(third)]);
        assert_close(frame.rgb[0], [1.0, 0.0, 0.0]);
        assert_close(frame.rgb[1], [0.0, 1.0, 0.0]);
        // Id 2 is past the table's end: unchanged.
        assert_close(frame.rgb[2], [1.0, 0.0, 0.0]);
    }

    #[test]
    fn seeded_init_is_reproducible_and_kaiming_scaled() {
        let model = HouseholdVlConfig {
            batch_norm: true,
            ..HouseholdVlConfig::default()
        };
        let init = |seed: u64| {
            let vm = VarMap::new();
            HouseholdImageTower::new(
                VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
                &model,
            )
            .unwrap();
            seeded_init(&vm, seed).unwrap();
            variable_values(&vm).unwrap()
        };
        let (a, b, c) = (init(5), init(5), init(6));
        assert_eq!(a, b, "same seed, same weights");
        assert_ne!(a, c, "another seed, other weights");
        let get = |name: &str| &a.iter().find(|(k, _)| k == name).unwrap().1;
        // conv2: 128 × 64 × 3 × 3, fan-in 576: std √(2 / 576) ≈ 0.0589.
        let w = get("conv2.weight");
        let std = (w.iter().map(|v| v * v).sum::<f32>() / w.len() as f32).sqrt();
        assert!((std - (2.0f32 / 576.0).sqrt()).abs() < 0.002, "std {std}");
        // Biases within ±1/√fan-in (global_proj: fan-in 192), batch norms at the identity.
        assert!(get("global_proj.bias")
            .iter()
            .all(|v| v.abs() <= 1.0 / 192f32.sqrt()));
        assert!(get("bn1.weight").iter().all(|v| *v == 1.0));
        assert!(get("bn1.running_var").iter().all(|v| *v == 1.0));
    }

    #[test]
    fn mask_patch_labels_need_half_a_patch() {
        // 8 × 8 mask, 2 × 2 grid of 4-px patches: the top-left patch fully covered, the top-right one half
        // (8 of 16 px), the bottom-left 7 of 16 px, the bottom-right empty.
        let size = 8;
        let mut mask = vec![false; size * size];
        let mut paint = |x0: usize, x1: usize, y0: usize, y1: usize| {
            for y in y0..y1 {
                for x in x0..x1 {
                    mask[y * size + x] = true;
                }
            }
        };
        paint(0, 4, 0, 4);
        paint(4, 8, 0, 2);
        paint(0, 4, 4, 5);
        paint(0, 3, 5, 6);
        assert_eq!(
            mask_patch_labels(&mask, size, 2, 7),
            vec![Some(7), Some(7), None, None]
        );
    }

    #[test]
    fn crop_mask_follows_the_crop_window() {
        // A 32 × 32 instance image with object 5 on x 8..=15, y 10..=13 (bbox [8, 10, 15, 13]).
        let size = 32;
        let mut instance = vec![0u16; size * size];
        for y in 10..=13 {
            for x in 8..=15 {
                instance[y * size + x] = 5;
            }
        }
        let bbox = [8, 10, 15, 13];
        // Longer side 7 px: half = 7 · 0.6 + 4 = 8.2, centre (11.5, 11.5) -> window x, y 3..=18 (side 16).
        let (x0, y0, side) = crop_window(size, bbox);
        assert_eq!((x0, y0, side), (3, 3, 16));
        // At the window's own resolution the mask is the object's pixels, shifted by the window origin.
        let mask = crop_mask(&instance, size, bbox, 5, side);
        for y in 0..side {
            for x in 0..side {
                let inside = (8..=15).contains(&(x + x0)) && (10..=13).contains(&(y + y0));
                assert_eq!(mask[y * side + x], inside, "pixel ({x}, {y})");
            }
        }
        // Resized to twice the side: every mask pixel doubles; other ids are not the object.
        let big = crop_mask(&instance, size, bbox, 5, 2 * side);
        assert_eq!(big.iter().filter(|m| **m).count(), 4 * 8 * 4);
        assert!(crop_mask(&instance, size, bbox, 6, side).iter().all(|m| !m));
        // The RGB crop is cut from the same window: a pixel painted at the window's corner lands at (0, 0).
        let mut rgb = vec![0f32; 3 * size * size];
        rgb[y0 * size + x0] = 1.0;
        assert_eq!(crop_resized(&rgb, size, bbox, side)[0], 1.0);
    }
}
