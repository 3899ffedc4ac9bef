//! Training the heads with a fine-tuned backbone top.

use candle_core::{DType, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};

#[allow(unused_imports)]
use super::*;
use crate::core::error::{Error, Result};
use crate::core::rng::SimRng;
use crate::models::household::{HouseholdImageTower, HouseholdVlConfig, SeededDropout};
use crate::sim::classes::ObjectClass;
use rayon::prelude::*;

/// Frame copies per step of [`train_heads`] with a fine-tuned backbone top (all their labelled patches count).
pub const TUNED_FRAME_BATCH: usize = 16;

/// One cached frame copy for fine-tuning: the tap block's output `[grid², tap]`, the fine-tuned top's input
/// `[cells, c]` (interleaved), and the labelled patches.
pub(super) struct TunedFrame {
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
pub(super) fn train_heads_tuned(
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
    use crate::models::household::TUNED_BACKBONE_PREFIX;
    EfficientNetLite::check_tunable(&net.config, from)?;
    let tap_block = model.backbone.as_ref().map_or(10, |b| b.tap_block);
    if from <= tap_block {
        return Err(Error::Config(format!(
            "fine-tuning from block {from} would change the tap block {tap_block}'s features: tune from a \
             later block"
        )));
    }
    let device = labels.device().clone();
    let TunedCache {
        frame_rows,
        crop_rows,
        dense_stats,
        global_stats,
        head_dims,
        tc,
        hc,
        ci,
    } = cache_tuned(frames, crops, model, cfg, &net, from, tap_block);
    let grid = model.grid();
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
            let batch = TunedBatch {
                frame_rows: &frame_rows,
                crop_rows: &crop_rows,
                crop_y: &crop_y,
                head_dims,
                tc,
                hc,
                ci,
                grid,
            };
            let loss = batch.loss(
                &top,
                heads,
                chunk,
                &picks,
                (&label_weight, labels, &classes),
                &mut dropout,
            )?;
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

/// What [`train_heads_tuned`] caches of every augmented copy before training: frame copies with their tap
/// features, the top's input and labelled patches; crop copies as (pooled tap features, the top's input, class);
/// the feature statistics of both; the top's output size and the channel counts (tap, head, top input).
struct TunedCache {
    frame_rows: Vec<TunedFrame>,
    crop_rows: Vec<(Vec<f32>, Vec<f32>, u32, Moments)>,
    dense_stats: (Vec<f32>, Vec<f32>),
    global_stats: (Vec<f32>, Vec<f32>),
    head_dims: (usize, usize),
    tc: usize,
    hc: usize,
    ci: usize,
}

/// Runs the backbone once over every augmented copy of `frames` and `crops` ([`TunedCache`]).
fn cache_tuned(
    frames: &[Sample],
    crops: &[Sample],
    model: &HouseholdVlConfig,
    cfg: &TrainConfig,
    net: &crate::models::efficientnet_lite::EfficientNetLite,
    from: usize,
    tap_block: usize,
) -> TunedCache {
    use crate::models::household::patch_cell;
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
    TunedCache {
        frame_rows,
        crop_rows,
        dense_stats,
        global_stats,
        head_dims,
        tc,
        hc,
        ci,
    }
}

/// The cached copies one step of [`train_heads_tuned`] draws from, and the shapes it needs.
struct TunedBatch<'a> {
    frame_rows: &'a [TunedFrame],
    crop_rows: &'a [(Vec<f32>, Vec<f32>, u32, Moments)],
    crop_y: &'a [u32],
    head_dims: (usize, usize),
    tc: usize,
    hc: usize,
    ci: usize,
    grid: usize,
}

impl TunedBatch<'_> {
    /// The loss of one step: the fine-tuned top run on the frame copies `chunk` and the crop copies `picks`,
    /// the patch loss over the frames' labelled patches plus the crop loss (`targets`: label weights, label
    /// embeddings, class embeddings).
    fn loss(
        &self,
        top: &crate::models::efficientnet_lite::TunedTop,
        heads: &crate::models::household::BackboneHeads,
        chunk: &[usize],
        picks: &[usize],
        (label_weight, labels, classes): (&[f32], &Tensor, &Tensor),
        dropout: &mut SeededDropout,
    ) -> Result<Tensor> {
        let TunedBatch {
            frame_rows,
            crop_rows,
            crop_y,
            head_dims,
            tc,
            hc,
            ci,
            grid,
        } = *self;
        let device = labels.device().clone();
        let (hh, hw) = head_dims;
        let cells = hh * hw;
        let cell = |p: usize| crate::models::household::patch_cell(p, grid, hh, hw);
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
            loss = patch_loss(heads, &x, ys, label_weight, labels, dropout)?;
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
            loss = (loss + crop_loss(heads, &x, ys, classes, dropout)?)?;
        }
        Ok(loss)
    }
}

/// Mean over the rows of `[n, c]`.
pub(super) fn pooled_mean(rows: &[f32], c: usize) -> Vec<f32> {
    let n = (rows.len() / c.max(1)).max(1) as f32;
    let mut mean = vec![0f32; c];
    for row in rows.chunks_exact(c) {
        mean.iter_mut().zip(row).for_each(|(a, v)| *a += v / n);
    }
    mean
}
