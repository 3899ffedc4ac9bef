//! Training the from-scratch CNN tower: label embeddings, losses, augmentation, the epoch loop.

use candle_core::{DType, Device, Tensor, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};

#[allow(unused_imports)]
use super::*;
use crate::core::error::{Error, Result};
use crate::core::image::resize_bilinear;
use crate::core::rng::SimRng;
use crate::models::household::{HouseholdImageTower, HouseholdVlConfig};
use crate::models::minilm::MiniLmTextTower;
use crate::sim::classes::ObjectClass;
use crate::sim::dataset::{label_prompt, label_prompts, label_vocabulary};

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

pub(super) fn prompt_embeddings(
    text: &MiniLmTextTower,
    prompts: &[String],
    device: &Device,
) -> Result<Tensor> {
    let refs: Vec<&str> = prompts.iter().map(String::as_str).collect();
    let rows = text.embed_texts(&refs)?;
    let flat: Vec<f32> = rows.concat();
    Ok(Tensor::from_vec(flat, (rows.len(), rows[0].len()), device)?)
}

pub(super) fn normalize(x: &Tensor) -> candle_core::Result<Tensor> {
    x.broadcast_div(&x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?.maximum(1e-6)?)
}

/// Patch logits `[B·g², labels]` and global logits `[B, classes]`; `train` for training steps (batch
/// statistics in the batch norms).
pub(super) fn logits(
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
pub(super) fn augment(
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
pub(super) fn crop_balance(crops: &[Sample]) -> (usize, usize) {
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
pub(crate) fn seeded_init(vm: &VarMap, seed: u64) -> Result<()> {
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
