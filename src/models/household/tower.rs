//! The image tower: the from-scratch CNN or the heads on a backbone, as candle computes it (training and tests).

use candle_core::{Module, Tensor, D};
use candle_nn::{
    batch_norm, conv2d, linear, BatchNorm, BatchNormConfig, Conv2d, Conv2dConfig, Linear, ModuleT,
    VarBuilder,
};
use rayon::prelude::*;

use std::sync::Arc;

#[allow(unused_imports)]
use super::*;
use crate::models::efficientnet_lite::EfficientNetLite;

/// The from-scratch CNN's layers.
#[derive(Debug, Clone)]
pub(super) struct ScratchParts {
    pub(super) convs: Vec<Conv2d>,
    /// With [`HouseholdVlConfig::batch_norm`]: one per convolution.
    pub(super) norms: Vec<BatchNorm>,
    pub(super) patch_proj: Conv2d,
    pub(super) global_proj: Linear,
    pub(super) context_proj: Option<Linear>,
    /// `[1, 1, grid, grid]` [`HouseholdVlConfig::pooling_weights`], with centre-weighted pooling.
    centre_pooling: Option<Tensor>,
}

/// The trained heads of a backbone tower (v3), differentiable: standardised backbone features → (optionally a
/// hidden ReLU layer) → embedding, one head per patch and one on the patches' mean. Tensors
/// `dense_norm.mean/inv_std`, `global_norm.mean/inv_std` (`[F]`: feature statistics of the training set, fixed
/// before training), `dense1`, `dense2`, `global1`, `global2` (`dense2`/`global2` only with a hidden layer).
#[derive(Debug, Clone)]
pub struct BackboneHeads {
    pub(super) dense: Vec<Linear>,
    pub(super) global: Vec<Linear>,
    pub(super) dense_norm: (Tensor, Tensor),
    pub(super) global_norm: (Tensor, Tensor),
}

/// Names of the feature statistics (not trained: excluded from the optimiser).
pub const BACKBONE_NORM_TENSORS: [&str; 4] = [
    "dense_norm.mean",
    "dense_norm.inv_std",
    "global_norm.mean",
    "global_norm.inv_std",
];

impl BackboneHeads {
    fn new(
        vb: &VarBuilder,
        features: usize,
        hidden: usize,
        embed: usize,
    ) -> candle_core::Result<Self> {
        let mlp = |name: &str| -> candle_core::Result<Vec<Linear>> {
            if hidden == 0 {
                Ok(vec![linear(features, embed, vb.pp(format!("{name}1")))?])
            } else {
                Ok(vec![
                    linear(features, hidden, vb.pp(format!("{name}1")))?,
                    linear(hidden, embed, vb.pp(format!("{name}2")))?,
                ])
            }
        };
        let norm = |name: &str| -> candle_core::Result<(Tensor, Tensor)> {
            Ok((
                vb.get_with_hints(
                    features,
                    &format!("{name}.mean"),
                    candle_nn::Init::Const(0.0),
                )?,
                vb.get_with_hints(
                    features,
                    &format!("{name}.inv_std"),
                    candle_nn::Init::Const(1.0),
                )?,
            ))
        };
        Ok(Self {
            dense: mlp("dense")?,
            global: mlp("global")?,
            dense_norm: norm("dense_norm")?,
            global_norm: norm("global_norm")?,
        })
    }

    fn run(
        layers: &[Linear],
        norm: &(Tensor, Tensor),
        x: &Tensor,
        dropout: Option<&mut SeededDropout>,
    ) -> candle_core::Result<Tensor> {
        let mut x = x.broadcast_sub(&norm.0)?.broadcast_mul(&norm.1)?;
        if let Some(dropout) = dropout {
            x = dropout.apply(&x)?;
        }
        for (i, layer) in layers.iter().enumerate() {
            if i > 0 {
                x = x.relu()?;
            }
            x = layer.forward(&x)?;
        }
        Ok(x)
    }

    /// Patch embeddings `[N, embed]` of per-patch backbone features `[N, F]`, not normalised; `dropout` on the
    /// standardised input (training; `None` at inference).
    pub(crate) fn dense_t(
        &self,
        features: &Tensor,
        dropout: Option<&mut SeededDropout>,
    ) -> candle_core::Result<Tensor> {
        Self::run(&self.dense, &self.dense_norm, features, dropout)
    }

    /// Global embeddings `[B, embed]` of the patch-mean backbone features `[B, F]`, not normalised.
    pub(crate) fn global_t(
        &self,
        pooled: &Tensor,
        dropout: Option<&mut SeededDropout>,
    ) -> candle_core::Result<Tensor> {
        Self::run(&self.global, &self.global_norm, pooled, dropout)
    }
}

/// Inverted dropout whose masks come from a seeded generator, so that a seeded training run repeats exactly:
/// candle's random tensors cannot be seeded on the CPU (`Device::set_seed` fails there), and with
/// `candle_nn::ops::dropout` two runs of the same recipe trained different weights.
pub(crate) struct SeededDropout {
    /// Probability of zeroing an element, in [0, 1); kept elements are scaled by `1 / (1 − p)`.
    p: f32,
    rng: crate::core::rng::SimRng,
}

impl SeededDropout {
    /// Dropout with probability `p` (in [0, 1)) drawing its masks from `rng`.
    #[cfg_attr(not(feature = "train"), allow(dead_code))] // training and tests
    pub fn new(p: f32, rng: crate::core::rng::SimRng) -> candle_core::Result<Self> {
        if !(0.0..1.0).contains(&p) {
            candle_core::bail!("dropout probability has to be in [0, 1), got {p}");
        }
        Ok(Self { p, rng })
    }

    /// `x` with each element zeroed with probability `p`, the others scaled by `1 / (1 − p)`.
    pub fn apply(&mut self, x: &Tensor) -> candle_core::Result<Tensor> {
        if self.p == 0.0 {
            return Ok(x.clone());
        }
        let (p, scale) = (self.p as f64, 1.0 / (1.0 - self.p));
        let mask: Vec<f32> = (0..x.elem_count())
            .map(|_| if self.rng.chance(p) { 0.0 } else { scale })
            .collect();
        x * Tensor::from_vec(mask, x.shape(), x.device())?
    }
}

/// The backbone's two feature maps of one frame, as the heads read them (interleaved `[h, w, c]`).
pub(super) struct BackboneMaps {
    /// The tap block's output: one row of `tap_channels` per patch.
    pub(super) tap: Vec<f32>,
    pub(super) tap_channels: usize,
    grid_w: usize,
    /// The head convolution's output: one row of `head_channels` per stride-32 cell.
    pub(super) head: Vec<f32>,
    pub(super) head_channels: usize,
    pub(super) head_h: usize,
    pub(super) head_w: usize,
    /// The output of the block asked for by `keep_block` (`([h, w, c], h, w)`), if one was.
    pub(super) kept: Option<(Vec<f32>, usize, usize)>,
}

impl BackboneMaps {
    /// The maps of one frame; with `keep_block`, also that block's output (which may be the tap block).
    pub(super) fn of(
        net: &EfficientNetLite,
        config: &HouseholdVlConfig,
        rgb: &[f32],
        threads: usize,
        keep_block: Option<usize>,
    ) -> Self {
        let tap_block = config.backbone.as_ref().map_or(10, |b| b.tap_block);
        let s = config.image_size;
        let mut blocks = vec![tap_block];
        blocks.extend(keep_block.filter(|&b| b != tap_block));
        blocks.sort_unstable();
        let f = net.features(rgb, s, s, &blocks, true, threads);
        // `features` returns the taps in ascending block order, as `blocks` lists them.
        let mut tap = None;
        let mut kept = None;
        for (block, (x, channels, h, w)) in blocks.into_iter().zip(f.taps) {
            if keep_block == Some(block) {
                kept = Some((x.clone(), h, w));
            }
            if block == tap_block {
                tap = Some((x, channels, w));
            }
        }
        let (tap, tap_channels, grid_w) = tap.unwrap_or((Vec::new(), 1, 0));
        let (head, head_h, head_w) = f.head.unwrap_or((Vec::new(), 0, 0));
        Self {
            tap,
            tap_channels,
            grid_w,
            head,
            head_channels: net.config.head_channels,
            head_h,
            head_w,
            kept,
        }
    }

    pub(super) fn patches(&self) -> usize {
        self.tap.len() / self.tap_channels.max(1)
    }

    /// The stride-32 cell containing patch `p` (nearest upsampling ×2).
    pub(super) fn cell_of(&self, p: usize) -> usize {
        patch_cell(p, self.grid_w, self.head_h, self.head_w)
    }

    pub(super) fn tap_row(&self, p: usize) -> &[f32] {
        &self.tap[p * self.tap_channels..(p + 1) * self.tap_channels]
    }

    pub(super) fn head_row(&self, cell: usize) -> &[f32] {
        &self.head[cell * self.head_channels..(cell + 1) * self.head_channels]
    }
}

/// The stride-32 cell (row-major in `head_h × head_w`) that contains stride-16 patch `p` of a grid `grid_w`
/// patches wide: the head features are upsampled ×2, nearest.
pub(crate) fn patch_cell(p: usize, grid_w: usize, head_h: usize, head_w: usize) -> usize {
    let (y, x) = (p / grid_w, p % grid_w);
    (y / 2).min(head_h.saturating_sub(1)) * head_w + (x / 2).min(head_w.saturating_sub(1))
}

/// Per-patch backbone features of one planar RGB frame `[3, S, S]` in [0, 1]: `[grid², F]` row-major, each
/// row the tap block's vector of that patch followed by the head convolution's vector of the stride-32 cell
/// that contains it (nearest upsampling ×2).
pub(crate) fn backbone_patch_features(
    net: &EfficientNetLite,
    config: &HouseholdVlConfig,
    rgb: &[f32],
    threads: usize,
) -> Vec<f32> {
    let maps = BackboneMaps::of(net, config, rgb, threads, None);
    let n = maps.patches();
    let mut out = Vec::with_capacity(n * (maps.tap_channels + maps.head_channels));
    for p in 0..n {
        out.extend_from_slice(maps.tap_row(p));
        out.extend_from_slice(maps.head_row(maps.cell_of(p)));
    }
    out
}

/// The mean over patches of [`backbone_patch_features`] `[grid², F]`: the global head's input `[F]`.
pub(crate) fn pooled_features(patch_features: &[f32], features: usize) -> Vec<f32> {
    let n = patch_features.len() / features.max(1);
    let mut pooled = vec![0f32; features];
    for row in patch_features.chunks_exact(features) {
        pooled.iter_mut().zip(row).for_each(|(a, v)| *a += v);
    }
    pooled.iter_mut().for_each(|v| *v /= n.max(1) as f32);
    pooled
}

/// The image tower: the from-scratch CNN, or trained heads on a frozen backbone
/// ([`HouseholdVlConfig::backbone`]).
#[derive(Debug, Clone)]
pub struct HouseholdImageTower {
    pub config: HouseholdVlConfig,
    pub(super) scratch: Option<ScratchParts>,
    pub(super) heads: Option<BackboneHeads>,
    pub(super) backbone: Option<Arc<EfficientNetLite>>,
}

impl HouseholdImageTower {
    /// Tensors: `conv{i}.weight/bias`, `patch_proj.weight/bias` (1 × 1), `global_proj.weight/bias`, and with
    /// [`HouseholdVlConfig::global_context`] `context_proj.weight`, with [`HouseholdVlConfig::batch_norm`]
    /// `bn{i}.weight/bias/running_mean/running_var`; with a backbone, those of [`BackboneHeads`] (and the
    /// backbone itself comes through [`Self::with_backbone`]).
    pub fn new(vb: VarBuilder, config: &HouseholdVlConfig) -> candle_core::Result<Self> {
        if let Some(b) = &config.backbone {
            crate::models::efficientnet_lite::EfficientNetLiteConfig::named(&b.name)
                .map_err(|e| candle_core::Error::Msg(format!("household VL config: {e}")))?;
            return Ok(Self {
                config: config.clone(),
                scratch: None,
                heads: Some(BackboneHeads::new(
                    &vb,
                    config.backbone_feature_dim(),
                    b.head_hidden,
                    config.embed_dim,
                )?),
                backbone: None,
            });
        }
        if config.channels.len() != config.strides.len() || config.channels.is_empty() {
            candle_core::bail!(
                "household VL config: channels and strides must have the same, non-zero length"
            );
        }
        let (mut convs, mut norms) = (Vec::new(), Vec::new());
        let mut in_ch = 3;
        for (i, (&out_ch, &stride)) in config.channels.iter().zip(&config.strides).enumerate() {
            let cfg = Conv2dConfig {
                padding: 1,
                stride,
                ..Default::default()
            };
            convs.push(conv2d(in_ch, out_ch, 3, cfg, vb.pp(format!("conv{i}")))?);
            if config.batch_norm {
                norms.push(batch_norm(
                    out_ch,
                    BatchNormConfig::default(),
                    vb.pp(format!("bn{i}")),
                )?);
            }
            in_ch = out_ch;
        }
        let scratch = ScratchParts {
            patch_proj: conv2d(
                in_ch,
                config.embed_dim,
                1,
                Conv2dConfig::default(),
                vb.pp("patch_proj"),
            )?,
            global_proj: linear(in_ch, config.embed_dim, vb.pp("global_proj"))?,
            context_proj: if config.global_context {
                Some(candle_nn::linear_no_bias(
                    in_ch,
                    config.embed_dim,
                    vb.pp("context_proj"),
                )?)
            } else {
                None
            },
            convs,
            norms,
            centre_pooling: match config.centre_pooling_sigma_patches {
                Some(_) => {
                    let g = config.grid();
                    Some(Tensor::from_vec(
                        config.pooling_weights(),
                        (1, 1, g, g),
                        vb.device(),
                    )?)
                }
                None => None,
            },
        };
        Ok(Self {
            config: config.clone(),
            scratch: Some(scratch),
            heads: None,
            backbone: None,
        })
    }

    /// Attaches the frozen backbone a backbone config's heads read (needed for [`Self::forward_rgb_t`] and
    /// inference).
    pub fn with_backbone(mut self, net: Arc<EfficientNetLite>) -> Self {
        self.backbone = Some(net);
        self
    }

    /// The trained heads, for a backbone config.
    pub fn heads(&self) -> Option<&BackboneHeads> {
        self.heads.as_ref()
    }

    /// `(patches [B, embed, grid, grid], global [B, embed])`, not normalised, for normalised pixels
    /// `[B, 3, S, S]` with S = `image_size` (inference: batch norms use their running statistics). From-scratch
    /// towers only (a backbone tower reads RGB: [`Self::forward_rgb_t`]).
    pub fn forward(&self, pixels: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
        self.forward_t(pixels, false)
    }

    /// As [`Self::forward`]; with `train` the batch norms normalise with the batch's statistics and update
    /// their running ones (training steps).
    pub fn forward_t(&self, pixels: &Tensor, train: bool) -> candle_core::Result<(Tensor, Tensor)> {
        let Some(parts) = &self.scratch else {
            candle_core::bail!("a backbone tower embeds RGB through forward_rgb_t");
        };
        let mut x = pixels.clone();
        for (i, conv) in parts.convs.iter().enumerate() {
            x = conv.forward(&x)?;
            if let Some(norm) = parts.norms.get(i) {
                x = norm.forward_t(&x, train)?;
            }
            x = x.relu()?;
        }
        let mut patches = parts.patch_proj.forward(&x)?;
        let pooled = match &parts.centre_pooling {
            None => x.mean(D::Minus1)?.mean(D::Minus1)?,
            Some(weights) => x.broadcast_mul(weights)?.sum(D::Minus1)?.sum(D::Minus1)?,
        };
        if let Some(context) = &parts.context_proj {
            patches =
                patches.broadcast_add(&context.forward(&pooled)?.unsqueeze(2)?.unsqueeze(3)?)?;
        }
        let global = parts.global_proj.forward(&pooled)?;
        Ok((patches, global))
    }

    /// `(patches [B, embed, grid, grid], global [B, embed])`, not normalised, of RGB `[B, 3, S, S]` in [0, 1]:
    /// either tower (the scratch CNN normalises with the configured statistics; a backbone tower runs its
    /// frozen backbone, then the heads). `train`: batch statistics in the scratch CNN's batch norms; a backbone
    /// tower's heads run without dropout either way (their trainer applies its own, seeded).
    pub fn forward_rgb_t(
        &self,
        rgb: &Tensor,
        train: bool,
    ) -> candle_core::Result<(Tensor, Tensor)> {
        let Some(heads) = &self.heads else {
            return self.forward_t(&self.normalize(rgb)?, train);
        };
        let Some(net) = &self.backbone else {
            candle_core::bail!(
                "backbone tower without its backbone (HouseholdImageTower::with_backbone)"
            );
        };
        let (b, _, s, _) = rgb.dims4()?;
        let flat: Vec<f32> = rgb.flatten_all()?.to_vec1()?;
        let f = self.config.backbone_feature_dim();
        let per: Vec<Vec<f32>> = flat
            .par_chunks(3 * s * s)
            .map(|px| backbone_patch_features(net, &self.config, px, 1))
            .collect();
        let g2 = per.first().map_or(0, |p| p.len() / f);
        let pooled: Vec<f32> = per.iter().flat_map(|p| pooled_features(p, f)).collect();
        let dev = rgb.device();
        let patch_in = Tensor::from_vec(per.concat(), (b * g2, f), dev)?;
        let pooled = Tensor::from_vec(pooled, (b, f), dev)?;
        let patches = heads.dense_t(&patch_in, None)?;
        let g = (g2 as f64).sqrt().round() as usize;
        let patches = patches
            .reshape((b, g, g, self.config.embed_dim))?
            .permute((0, 3, 1, 2))?;
        Ok((patches, heads.global_t(&pooled, None)?))
    }

    /// Normalises `[B, 3, S, S]` RGB in [0, 1] with the configured mean and std.
    pub fn normalize(&self, rgb: &Tensor) -> candle_core::Result<Tensor> {
        let dev = rgb.device();
        let mean = Tensor::new(&self.config.pixel_mean, dev)?.reshape((1, 3, 1, 1))?;
        let std = Tensor::new(&self.config.pixel_std, dev)?.reshape((1, 3, 1, 1))?;
        rgb.broadcast_sub(&mean)?.broadcast_div(&std)
    }
}
