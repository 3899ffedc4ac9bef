//! Training the heads on a frozen backbone's cached features.

use candle_core::{DType, Device, Tensor, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};

#[allow(unused_imports)]
use super::*;
use crate::core::error::{Error, Result};
use crate::core::rng::SimRng;
use crate::models::household::{HouseholdImageTower, HouseholdVlConfig, SeededDropout};
use crate::sim::classes::ObjectClass;
use rayon::prelude::*;

/// Augmented copies of every sample whose backbone features [`train_heads`] caches: frames, crops (the
/// original is always one of them).
pub(crate) const HEAD_COPIES: (usize, usize) = (2, 4);
/// Patch rows per step of [`train_heads`] (each step also takes [`HEAD_CROP_BATCH`] crops).
pub(crate) const HEAD_PATCH_BATCH: usize = 1024;
/// Crop rows per step of [`train_heads`].
pub(crate) const HEAD_CROP_BATCH: usize = 128;
/// Dropout on the heads' standardised input while training.
pub(crate) const HEAD_DROPOUT: f32 = 0.2;
/// [`SimRng`] stream of the heads' dropout masks.
pub(super) const HEAD_DROPOUT_STREAM: u64 = 19;

/// Running per-feature sums of rows, for the heads' standardisation.
#[derive(Debug, Clone)]
pub(super) struct Moments {
    n: f64,
    sum: Vec<f64>,
    sq: Vec<f64>,
}

impl Moments {
    pub(super) fn new(f: usize) -> Self {
        Self {
            n: 0.0,
            sum: vec![0.0; f],
            sq: vec![0.0; f],
        }
    }

    /// Adds one row, given as consecutive parts (e.g. tap features, then head features).
    pub(super) fn add(&mut self, parts: &[&[f32]]) {
        let values = parts.iter().flat_map(|p| p.iter());
        for ((s, q), v) in self.sum.iter_mut().zip(self.sq.iter_mut()).zip(values) {
            *s += *v as f64;
            *q += (*v as f64) * (*v as f64);
        }
        self.n += 1.0;
    }

    pub(super) fn merge(mut self, other: &Self) -> Self {
        self.n += other.n;
        self.sum
            .iter_mut()
            .zip(&other.sum)
            .for_each(|(a, b)| *a += b);
        self.sq.iter_mut().zip(&other.sq).for_each(|(a, b)| *a += b);
        self
    }

    /// Per-feature `(mean, 1 / std)` (std floored at 1e-3).
    pub(super) fn finish(&self) -> (Vec<f32>, Vec<f32>) {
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
pub(super) fn feature_stats(rows: &[f32], f: usize) -> (Vec<f32>, Vec<f32>) {
    let mut m = Moments::new(f);
    rows.chunks_exact(f).for_each(|row| m.add(&[row]));
    m.finish()
}

/// Trains a backbone tower's heads ([`HouseholdVlConfig::backbone`]; the backbone stays frozen). Every sample's
/// backbone features are computed once per copy (`HEAD_COPIES`: the original, then `augment`ed ones, each
/// sample with its own seeded generator so the result does not depend on threads), the feature statistics of
/// the training set become the heads' standardisation, and AdamW trains both heads together for `cfg.epochs`
/// passes over the labelled patches: per step `HEAD_PATCH_BATCH` patches (cross-entropy of `τ · cos` over
/// all labels, weighted by 1/√frequency as in [`train`]) plus `HEAD_CROP_BATCH` class-balanced crops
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
pub(super) fn augmented_copies(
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
pub(super) fn crop_copies(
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
pub(super) fn cos_logits(x: &Tensor, targets: &Tensor) -> candle_core::Result<Tensor> {
    normalize(x)?.matmul(&targets.t()?)? * LOGIT_SCALE
}

/// The heads' patch loss: cross-entropy of [`cos_logits`] of the dense head on `x [N, F]` over all labels,
/// each row weighted by its label's `label_weight`, averaged by the weights (dropout on).
pub(super) fn patch_loss(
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
pub(super) fn crop_loss(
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
pub(super) fn set_norms_and_trainable(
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
pub(super) fn label_weights(patch_labels: impl Iterator<Item = u32>, n_labels: usize) -> Vec<f32> {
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
pub(super) fn crops_by_class(crop_classes: &[u32]) -> (Vec<Vec<usize>>, Vec<usize>) {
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
pub(super) fn draw_crops(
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
